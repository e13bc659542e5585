r"""Elastic moduli: affine (Voigt) estimate from contacts, and small strain probes.

Both routes give the tangent stiffness :math:`C_{ijkl}` with
:math:`\delta\sigma_{ij} = C_{ijkl}\,\delta\varepsilon_{kl}` (stress and strain both
**positive in compression**, so C is the same as in the tension-positive convention).

**Affine (Voigt) estimate.** Each contact of normal :math:`n`, branch length :math:`l`,
normal stiffness :math:`k_n` and tangential stiffness :math:`k_t`, deformed affinely
(relative displacement :math:`\varepsilon\cdot l`), gives

.. math::

   C_{ijkl} = \frac1V \sum_c l^2 \left[(k_n - k_t)\, n_i n_j n_k n_l
   + k_t\, \delta_{ik} n_j n_l\right],

symmetrised in (i, j) and (k, l). Initial-stress (geometric) terms are neglected (they are
of order force/(k l) relative to these), as are particle rotations. The affine estimate is
exact for Bravais lattices whose contacts are in force and torque balance (square,
hexagonal, FCC) and an upper bound otherwise.

**Strain probes.** :func:`probe_stiffness` calls a user's ``apply_strain(strain) -> stress``
(strain relative to the reference state, both d x d, compression positive; the callable
deforms the reference state affinely, **relaxes** it to static balance at that strain, and
returns the stress) for ``+-amplitude`` along every independent strain component and takes
central differences: the error is O(amplitude^2) for a smooth response, and the amplitude
must stay small enough that no contact opens or slides (default ``1e-6``; DEM users should
check that halving it changes C by less than their tolerance, and relax until the kinetic
energy is below e.g. 1e-8 of the elastic energy). The DEM plugs in through a thin adapter in
:mod:`micromacro.app.probes` (not here: this module imports nothing of ours).
:class:`SpringNetwork` is such a callable for a harmonic contact network, solved exactly
with SciPy.

**Anisotropy** (lecture notes): in the eigen-system of a reference tensor (fabric or
stress), :func:`anisotropy_moduli` reports ``C1`` (smaller normal stiffness,
perpendicular), ``C2`` (larger, against shear in the biaxial sense), ``A = C2 - C1``,
the coupling ``C3`` and one shear modulus ``G``.
"""

from __future__ import annotations

from collections.abc import Callable
from itertools import product

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

StrainProbe = Callable[[np.ndarray], np.ndarray]


def _sym4(c: np.ndarray) -> np.ndarray:
    c = 0.5 * (c + c.transpose(1, 0, 2, 3))
    return 0.5 * (c + c.transpose(0, 1, 3, 2))


def affine_stiffness(branch, k_n, k_t, volume: float) -> np.ndarray:
    """Affine (Voigt) stiffness tensor of a contact network.

    Parameters
    ----------
    branch : array (C, d)
        Branch vectors of the pair contacts, each once (m). For a wall contact pass the
        half branch (centre -> contact point).
    k_n, k_t : float or array (C,)
        Normal and tangential contact stiffnesses (N/m).
    volume : float
        Volume (3D, m3) or area (2D, m2).

    Returns
    -------
    ndarray (d, d, d, d)
        C_ijkl in Pa (3D) or N/m (2D).
    """
    lvec = np.asarray(branch, float)
    if lvec.ndim != 2 or lvec.shape[1] not in (2, 3):
        raise ValueError(f"branch: expected shape (C, 2|3), got {lvec.shape}")
    if not volume > 0:
        raise ValueError(f"volume: must be positive, got {volume!r}")
    kn = np.broadcast_to(np.asarray(k_n, float), lvec.shape[:1])
    kt = np.broadcast_to(np.asarray(k_t, float), lvec.shape[:1])
    if np.any(kn < 0) or np.any(kt < 0):
        raise ValueError("k_n, k_t: stiffnesses must be non-negative")
    d = lvec.shape[1]
    l2 = np.einsum("ci,ci->c", lvec, lvec)
    n = lvec / np.sqrt(np.where(l2 > 0, l2, 1.0))[:, None]
    nnnn = np.einsum("c,ci,cj,ck,cl->ijkl", l2 * (kn - kt), n, n, n, n)
    nn = np.einsum("c,cj,cl->jl", l2 * kt, n, n)
    c = nnnn + np.einsum("ik,jl->ijkl", np.eye(d), nn)
    return _sym4(c) / volume


def voigt_pairs(dim: int) -> list[tuple[int, int]]:
    """Voigt order: 2D (xx, yy, xy); 3D (xx, yy, zz, yz, xz, xy)."""
    return (
        [(0, 0), (1, 1), (0, 1)] if dim == 2 else [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]
    )


def to_voigt(c: np.ndarray) -> np.ndarray:
    """(d,d,d,d) stiffness -> Voigt matrix (engineering shear strains)."""
    pairs = voigt_pairs(c.shape[0])
    return np.array([[c[i, j, k, l] for (k, l) in pairs] for (i, j) in pairs])


def probe_stiffness(apply_strain: StrainProbe, dim: int, amplitude: float = 1e-6) -> np.ndarray:
    """Tangent stiffness by central-difference strain probes.

    Parameters
    ----------
    apply_strain : callable
        ``apply_strain(strain) -> stress``: strain (d, d), symmetric, relative to the
        reference state, positive in compression; returns the relaxed stress (d, d),
        positive in compression. It must restart from the reference state at every call.
    dim : int
        2 or 3.
    amplitude : float
        Probe strain (dimensionless), applied as +- amplitude per component.

    Returns
    -------
    ndarray (d, d, d, d)
        C_ijkl, symmetrised.
    """
    if dim not in (2, 3):
        raise ValueError(f"dim: must be 2 or 3, got {dim!r}")
    if not 0 < amplitude < 0.1:
        raise ValueError(f"amplitude: must be in (0, 0.1), got {amplitude!r}")
    c = np.zeros((dim,) * 4)
    for k, l in voigt_pairs(dim):
        e = np.zeros((dim, dim))
        e[k, l] = e[l, k] = amplitude
        sp_ = np.asarray(apply_strain(e), float)
        sm_ = np.asarray(apply_strain(-e), float)
        if sp_.shape != (dim, dim):
            raise ValueError(f"apply_strain: must return a ({dim}, {dim}) stress, got {sp_.shape}")
        ds = (sp_ - sm_) / (2.0 * amplitude)
        # e_kl = e_lk = a: d sigma = (C_ijkl + C_ijlk) a
        fac = 1.0 if k == l else 2.0
        c[:, :, k, l] = ds / fac
        c[:, :, l, k] = ds / fac
    return _sym4(c)


def isotropic_moduli(c: np.ndarray) -> dict:
    """Voigt-averaged bulk and shear moduli of a stiffness tensor.

    ``K = C_iijj / d^2``; ``G = (C_ijij - C_iijj / d) / ((d - 1)(d + 2))`` (for an
    isotropic C = lambda I x I + 2 mu II this gives lambda + 2 mu / d and mu exactly).
    """
    d = c.shape[0]
    iijj = np.einsum("iijj->", c)
    ijij = np.einsum("ijij->", c)
    k = iijj / d**2
    g = (ijij - iijj / d) / ((d - 1) * (d + 2))
    return {"bulk_modulus": float(k), "shear_modulus": float(g)}


def anisotropy_moduli(c: np.ndarray, reference: np.ndarray) -> dict:
    """Stiffness in the eigen-system of ``reference`` (e.g. fabric or stress).

    Returns ``C1`` (normal stiffness along the minor eigen-direction), ``C2`` (along the
    major one), ``A = C2 - C1``, ``C3`` (coupling between those two) and ``G`` (shear
    stiffness C_abab between them), plus the rotated tensor ``C_eig``.
    """
    d = c.shape[0]
    val, vec = np.linalg.eigh(np.asarray(reference, float))
    r = vec[:, np.argsort(val)]  # columns: minor ... major
    ce = np.einsum("ai,bj,ck,dl,ijkl->abcd", r.T, r.T, r.T, r.T, c)
    lo, hi = 0, d - 1
    return {
        "C1": float(ce[lo, lo, lo, lo]),
        "C2": float(ce[hi, hi, hi, hi]),
        "A": float(ce[hi, hi, hi, hi] - ce[lo, lo, lo, lo]),
        "C3": float(ce[lo, lo, hi, hi]),
        "G": float(ce[lo, hi, lo, hi]),
        "C_eig": ce,
    }


def linear_elastic_probe(lam: float, mu: float) -> StrainProbe:
    """Analytic stand-in: ``stress = lam tr(e) I + 2 mu e`` (compression positive)."""

    def apply_strain(e):
        e = np.asarray(e, float)
        return lam * np.trace(e) * np.eye(e.shape[0]) + 2.0 * mu * e

    return apply_strain


class SpringNetwork:
    """Harmonic contact network in a periodic orthorhombic cell, relaxed exactly (SciPy).

    Each contact is a linear normal spring k_n and tangential spring k_t acting on the
    relative displacement of the contact point, including particle rotations
    (``rotations=True``). Under a homogeneous strain the particles' fluctuating
    displacements and rotations are found by minimising the elastic energy (a sparse
    linear solve with one particle pinned); the stress follows from the contact forces.
    Reference forces are zero (springs at rest).

    Degrees of freedom that carry no stiffness are eliminated before the solve: the
    rotations when ``k_t = 0`` (a central-force network: they enter no spring, so the
    moduli are those of ``rotations=False``), and the displacements of particles without a
    contact. If the remaining network still has floppy modes (a central-force network
    below rigidity, e.g. a square lattice with ``k_t = 0``, or dangling particles), the
    solve falls back to the least-squares (minimum-norm) solution: the floppy modes cost
    no energy, so the contact forces and the stress are still unique, and the moduli
    along those modes are zero.

    Use as ``apply_strain`` in :func:`probe_stiffness`.

    Parameters
    ----------
    position : (N, d)
        Particle centres (m).
    radius : (N,)
        Particle radii (m); they enter only through the rotations.
    pairs : (C, 2) int
        Contacting particle indices (i, j), each contact once.
    branch : (C, d)
        Centre i -> centre j, minimum image (m).
    volume : float
        Cell volume (3D, m3) or area (2D, m2).
    k_n, k_t : float
        Normal and tangential spring stiffnesses (N/m), non-negative.
    rotations : bool
        Include particle rotations (ignored, as they carry no stiffness, when k_t = 0).
    """

    def __init__(self, position, radius, pairs, branch, volume, k_n, k_t, rotations=True):
        self.x = np.asarray(position, float)
        self.r = np.asarray(radius, float)
        self.pairs = np.asarray(pairs, int)
        self.l = np.asarray(branch, float)
        self.volume = float(volume)
        self.kn, self.kt = float(k_n), float(k_t)
        if not (np.isfinite(self.kn) and self.kn >= 0):
            raise ValueError(f"k_n: must be finite and non-negative, got {k_n!r}")
        if not (np.isfinite(self.kt) and self.kt >= 0):
            raise ValueError(f"k_t: must be finite and non-negative, got {k_t!r}")
        if not self.volume > 0:
            raise ValueError(f"volume: must be positive, got {volume!r}")
        # with k_t = 0 the rotations enter no spring: they are not degrees of freedom at all
        self.rotations = bool(rotations) and self.kt > 0.0
        n, d = self.x.shape
        self.d = d
        self.nrot = (1 if d == 2 else 3) if self.rotations else 0
        nd = d + self.nrot
        self.ndof = n * nd
        lnorm = np.linalg.norm(self.l, axis=1)
        self.n = self.l / lnorm[:, None]
        rows, cols, vals = [], [], []
        for c, (i, j) in enumerate(self.pairs):
            nvec = self.n[c]
            for a in range(d):
                row = c * d + a
                rows += [row, row]
                cols += [j * nd + a, i * nd + a]
                vals += [1.0, -1.0]
                if self.rotations:
                    # delta -= (r_i w_i + r_j w_j) x n
                    for p, rp in ((i, self.r[i]), (j, self.r[j])):
                        if d == 2:
                            cross = (-nvec[1], nvec[0])[a]  # z x n
                            rows.append(row)
                            cols.append(p * nd + d)
                            vals.append(-rp * cross)
                        else:
                            for b in range(3):
                                eb = np.zeros(3)
                                eb[b] = 1.0
                                cross = np.cross(eb, nvec)[a]
                                if cross != 0.0:
                                    rows.append(row)
                                    cols.append(p * nd + d + b)
                                    vals.append(-rp * cross)
        self.B = sp.csr_matrix((vals, (rows, cols)), shape=(len(self.pairs) * d, self.ndof))
        nn = self.n[:, :, None] * self.n[:, None, :]
        dmat = self.kn * nn + self.kt * (np.eye(d) - nn)
        self.D = sp.block_diag(list(dmat), format="csr")
        k = (self.B.T @ self.D @ self.B).tocsr()
        # pin the first particle with contacts (the rigid translation) and drop the
        # degrees of freedom without stiffness (particles without contacts)
        diag = k.diagonal()
        stiff = diag > 0.0
        anchor = int(np.flatnonzero(stiff)[0] // nd) if stiff.any() else 0
        pinned = np.zeros(self.ndof, bool)
        pinned[anchor * nd : anchor * nd + d] = True
        self.free = np.flatnonzero(stiff & ~pinned)
        self.K = k[self.free][:, self.free].tocsc()
        self.floppy = False  # set once a floppy mode is detected
        try:
            self._lu = spla.factorized(self.K)
        except RuntimeError:  # "Factor is exactly singular": floppy modes remain
            self.floppy = True

    def _solve(self, rhs):
        if not self.floppy:
            sol = self._lu(rhs)
            # a floppy mode that SuperLU did not catch as an exact zero pivot shows up as a
            # residual or as a displacement far beyond the affine scale
            scale = max(np.abs(rhs).max(), 1e-300)
            big = np.abs(sol).max() * np.abs(self.K.diagonal()).max() > 1e8 * scale
            if np.all(np.isfinite(sol)) and not big:
                res = np.abs(self.K @ sol - rhs).max()
                if res <= 1e-10 * scale:
                    return sol
            self.floppy = True
        # K = (D^1/2 B)^T (D^1/2 B) and rhs lies in its range: the minimum-norm solution
        # is exact and gives the unique contact forces
        sol = spla.lsqr(self.K, rhs, atol=1e-15, btol=1e-15, iter_lim=20 * self.K.shape[0])
        return sol[0]

    def apply_strain(self, strain) -> np.ndarray:
        """Relaxed stress (compression positive) at ``strain`` (compression positive)."""
        e = -np.asarray(strain, float)  # tension-positive strain
        affine = (self.l @ e.T).ravel()  # eps . l for each contact
        rhs = -(self.B.T @ (self.D @ affine))[self.free]
        u = np.zeros(self.ndof)
        u[self.free] = self._solve(rhs)
        delta = (self.B @ u + affine).reshape(-1, self.d)
        dmat = self.D @ delta.ravel()
        f = dmat.reshape(-1, self.d)  # force on i from j (extension pulls i toward j)
        return -np.einsum("ci,cj->ij", f, self.l) / self.volume

    __call__ = apply_strain


def lattice(kind: str, n: int, spacing: float = 1.0):
    """Periodic lattice of touching particles: ``"square"``, ``"hexagonal"`` (2D), ``"fcc"`` (3D).

    Returns position (N, d), cell (d, d), pairs (C, 2), branch (C, d) (minimum image), with
    ``n`` repetitions of the conventional cell per axis and nearest-neighbour distance
    ``spacing``.
    """
    if kind == "square":
        basis, a = np.array([[0.0, 0.0]]), np.array([1.0, 1.0])
    elif kind == "hexagonal":
        basis, a = np.array([[0.0, 0.0], [0.5, 0.5 * np.sqrt(3)]]), np.array([1.0, np.sqrt(3)])
    elif kind == "fcc":
        s = np.sqrt(2.0)
        basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]]) * s
        a = np.array([s, s, s])
    else:
        raise ValueError(f"kind: unknown lattice {kind!r} (square, hexagonal, fcc)")
    d = basis.shape[1]
    pos = []
    for idx in product(range(n), repeat=d):
        pos.extend(basis + np.asarray(idx) * a)
    pos = np.asarray(pos) * spacing
    box = a * n * spacing
    delta = pos[None, :, :] - pos[:, None, :]
    delta -= box * np.round(delta / box)
    dist = np.linalg.norm(delta, axis=2)
    i, j = np.nonzero(np.triu(np.abs(dist - spacing) < 1e-9 * spacing, 1))
    return pos, np.diag(box), np.stack([i, j], 1), delta[i, j]
