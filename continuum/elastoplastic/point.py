"""The material-point driver: a constitutive model integrated on its own, under mixed
strain/stress control, and the lecture's scalar incremental model as a material.

Sign convention: **tension positive** (mechanics), Voigt ``[xx, yy, zz, xy]`` with
engineering shear, as in :mod:`continuum.elastoplastic.material`. The drivers of element
tests (``micromacro predict``) convert to the project's compression-positive convention.

Mixed control. Each :class:`Step` prescribes the total strain on some components (the others
are NaN); the free components move along m strain directions ``M`` (default: each free
component on its own) and meet m linear stress conditions ``P sigma = t`` (default: ``sigma_k =
stress_k`` on each free component k). Newton on the m amplitudes with the model's tangent,
``J = P D M^T``, solves them at the end of every step, from the converged state of the step
before. Directions tie components that symmetry makes equal (the two lateral strains of a
triaxial test, ``M = [[1, 1, 0, 0]]``), where a tangent of perfect plasticity leaves their
split undetermined.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from constitutive.card import CardError, MaterialCard


@dataclass(frozen=True)
class Step:
    """One increment of a mixed-control path (tension positive).

    Parameters
    ----------
    strain : array_like (4,)
        Total strain at the end of the step on the prescribed components, NaN on the free
        ones (1, engineering shear).
    stress : array_like (4,), optional
        Target stress on the free components (Pa); used when ``rows`` is not given.
    rows : array_like (k, 4), optional
        Rows ``P`` of the stress conditions ``P sigma = targets``, k = the number of free
        components (e.g. ``[1, 1, 0, 0]`` holds ``s_xx + s_yy``).
    targets : array_like (k,), optional
        Right-hand sides of ``rows`` (Pa).
    modes : array_like (k, 4), optional
        The directions the free strains move along (nonzero on free components only);
        default the unit vector of each free component. With ``modes`` give ``rows`` and
        ``targets``, one per mode.
    """

    strain: np.ndarray
    stress: np.ndarray | None = None
    rows: np.ndarray | None = None
    targets: np.ndarray | None = None
    modes: np.ndarray | None = None

    def directions(self):
        """The strain directions ``M`` (k, 4) of the free components."""
        free = ~np.isfinite(np.asarray(self.strain, dtype=float))
        if self.modes is None:
            return np.eye(4)[free]
        M = np.atleast_2d(np.asarray(self.modes, dtype=float))
        if M.shape[1] != 4 or np.any(M[:, ~free] != 0):
            raise ValueError(f"step modes {M.tolist()} must move free components only")
        return M

    def conditions(self):
        """``(free mask (4,), P (k, 4), t (k,), scale of the targets)``."""
        e = np.asarray(self.strain, dtype=float)
        if e.shape != (4,):
            raise ValueError(f"step strain must have 4 components, got {e.shape}")
        free = ~np.isfinite(e)
        k = self.directions().shape[0]
        if self.rows is not None:
            P = np.atleast_2d(np.asarray(self.rows, dtype=float))
            t = np.asarray(self.targets, dtype=float).reshape(-1)
            scale = np.abs(t).max() if t.size else 0.0
        else:
            s = np.zeros(4) if self.stress is None else np.asarray(self.stress, dtype=float)
            P, t = np.eye(4)[free], s[free]
            scale = np.abs(s).max()
        if P.shape != (k, 4) or t.shape != (k,):
            raise ValueError(
                f"step: {k} free strain directions need as many stress conditions, got "
                f"rows {P.shape} and targets {t.shape}"
            )
        return free, P, t, scale


@dataclass
class PointPath:
    """States after each step of :func:`drive` (tension positive): ``strain`` and
    ``stress`` (n_steps, 4), ``state`` (n_steps, nstate), Newton ``iterations`` (n_steps,)."""

    strain: np.ndarray
    stress: np.ndarray
    state: np.ndarray
    iterations: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))


def drive(
    model, steps, sigma0=None, tol: float = 1e-14, max_iter: int = 50, start=None
) -> PointPath:
    """Integrate ``model`` at one material point along ``steps``.

    Parameters
    ----------
    model : constitutive model with the state interface (``initial_state``, ``update``)
    steps : sequence of :class:`Step`
    sigma0 : array_like (4,), optional
        Initial stress at zero strain (Pa, tension positive).
    start : tuple of array_like, optional
        ``(strain (4,), state (nstate,))`` to continue from instead of zero strain and
        ``initial_state(1, sigma0)``: the last point of an earlier :class:`PointPath`
        (``path.strain[-1], path.state[-1]``), so that a path can be driven in parts; the
        strains of ``steps`` are totals from the same origin.
    tol : float
        Relative tolerance of the stress conditions (relative to the largest stress).
    max_iter : int
        Newton iterations per step.

    Returns
    -------
    PointPath

    Raises
    ------
    FloatingPointError
        A step whose stress conditions Newton does not meet within ``max_iter`` iterations
        (names the step).
    """
    if start is None:
        eps = np.zeros((1, 4))
        q = model.initial_state(1, sigma0)
    else:
        eps = np.asarray(start[0], dtype=float).reshape(1, 4).copy()
        q = np.asarray(start[1], dtype=float).reshape(1, -1).copy()
    out_e, out_s, out_q, its = [], [], [], []
    for k, step in enumerate(steps):
        free, P, t, t_scale = step.conditions()
        M = step.directions()
        eps = eps.copy()
        e_t = np.asarray(step.strain, dtype=float)
        eps[0, ~free] = e_t[~free]
        it = 0
        for it in range(max_iter):  # noqa: B007 - the count is reported
            sig, D, q_new = model.update(eps, q)
            r = P @ sig[0] - t
            scale = max(np.abs(sig).max(), t_scale, 1e-300)
            if np.all(np.abs(r) <= tol * scale):
                break
            if step.modes is None:
                eps[0, free] -= np.linalg.solve(P @ D[0][:, free], r)
            else:
                eps[0] -= np.linalg.solve(P @ D[0] @ M.T, r) @ M
        else:
            raise FloatingPointError(
                f"material point: mixed control did not converge at step {k} "
                f"(residual {np.abs(r).max():.3g} Pa after {max_iter} iterations)"
            )
        q = q_new
        out_e.append(eps[0].copy())
        out_s.append(sig[0].copy())
        out_q.append(q[0].copy())
        its.append(it)
    n = len(out_e)
    shape = lambda m: (n, m)
    return PointPath(
        np.array(out_e).reshape(shape(4)),
        np.array(out_s).reshape(shape(4)),
        np.array(out_q).reshape(shape(getattr(model, "nstate", q.shape[1]))),
        np.array(its, dtype=int),
    )


# --------------------------------------------------------------------------------------
# the scalar incremental model of the box as a material
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BoxIncremental:
    """The lecture's incremental model (:mod:`constitutive.incremental`) in the fixed axes
    of the biaxial (2D) or triaxial (3D) box, with the state interface.

    Compression positive inside (the model's own convention), with the axial axis the last
    in-plane one (y in 2D, z in 3D) and the lateral strain and stress the mean of the
    others::

        eps_V = e_a + (d - 1) e_l,   eps_D = e_a - e_l       (signed, box axes)
        sigma_V = (s_a + (d - 1) s_l) / d,   sigma_D = s_a - s_l
        d sigma_V = f (E d eps_V + A d eps_D)
        d sigma_D = f (A d eps_V + B (1 - s_D/s_max) d eps_D),   s_D = sigma_D/(d sigma_V)

    ``f = (sigma_V/p_ref)^n``. Each step is integrated by RK4 in ``substeps`` from the
    converged state (``constitutive.incremental.integrate``); the returned stress has the
    lateral stresses equal (``s_l``) and no shear. The tangent is a finite difference of the
    step (the model is a rate model: there is no closed-form algorithmic tangent).

    Only paths that stay in the box's axes are meaningful: a shear strain is refused.

    Parameters
    ----------
    E, A, B : float
        Incremental moduli (Pa; N/m in 2D).
    s_max : float
        Maximal deviatoric stress fraction (``inf``: no saturation).
    n, p_ref : float
        Pressure exponent of the moduli and its reference pressure.
    dim : {2, 3}
    substeps : int
        RK4 steps per call.

    State (nstate = 4): ``sigma_V``, ``sigma_D`` (compression positive) and the strains
    ``eps_V``, ``eps_D`` they belong to.
    """

    E: float
    A: float
    B: float
    s_max: float = math.inf
    n: float = 0.0
    p_ref: float = 1.0
    dim: int = 2
    substeps: int = 4

    nstate = 4

    def __post_init__(self):
        if self.dim not in (2, 3):
            raise ValueError(f"dim = {self.dim!r}: must be 2 or 3")

    @classmethod
    def from_card(cls, card: MaterialCard, dim: int, substeps: int = 4) -> BoxIncremental:
        """From the card's ``incremental_E``, ``incremental_A``, ``incremental_B`` when it has
        them; otherwise the isotropic identification of :mod:`constitutive.incremental`,
        ``E = bulk_modulus``, ``A = 0``, ``B = 2 shear_modulus``. ``s_max`` (required),
        ``bulk_modulus_exponent`` and ``reference_pressure`` (optional, n = 0 without
        them). :attr:`source` of the result says which."""
        keys = ("incremental_E", "incremental_A", "incremental_B")
        if all(k in card for k in keys):
            v = card.require(*keys, "s_max", model="incremental")
            E, A, B = (v[k] for k in keys)
            src = "card entries incremental_E, incremental_A, incremental_B, s_max"
        else:
            v = card.require("bulk_modulus", "shear_modulus", "s_max", model="incremental")
            E, A, B = v["bulk_modulus"], 0.0, 2.0 * v["shear_modulus"]
            src = "E = bulk_modulus, A = 0, B = 2 shear_modulus, s_max (card)"
        n, p_ref = 0.0, 1.0
        if "bulk_modulus_exponent" in card and "reference_pressure" in card:
            n, p_ref = card["bulk_modulus_exponent"], card["reference_pressure"]
            src += "; n = bulk_modulus_exponent, p_ref = reference_pressure"
        if not (E > 0 and B > 0):
            raise CardError(f"incremental model needs E > 0 and B > 0, got E={E!r}, B={B!r}")
        m = cls(E, A, B, v["s_max"], n, p_ref, int(dim), substeps)
        object.__setattr__(m, "source", src)
        return m

    # box axes ---------------------------------------------------------------------------
    def _axes(self):
        a = self.dim - 1
        lat = [k for k in range(self.dim) if k != a]
        return a, lat

    def _scalars(self, eps):
        """Tension-positive Voigt strain (n, 4) -> compression-positive (eps_V, eps_D)."""
        a, lat = self._axes()
        e = -eps
        e_l = e[:, lat].mean(axis=1)
        return e[:, a] + (self.dim - 1) * e_l, e[:, a] - e_l

    def _voigt(self, sV, sD):
        d = self.dim
        a, lat = self._axes()
        sig = np.zeros((sV.size, 4))
        sig[:, a] = -(sV + (d - 1) / d * sD)
        for k in lat:
            sig[:, k] = -(sV - sD / d)
        return sig

    def initial_state(self, n: int, sigma0=None) -> np.ndarray:
        """``sigma0`` (4,) Pa tension positive with equal lateral stresses and no shear."""
        q = np.zeros((int(n), 4))
        if sigma0 is None:
            return q
        s = -np.asarray(sigma0, dtype=float).reshape(-1, 4)
        a, lat = self._axes()
        uneven = np.ptp(s[:, lat], axis=1) > 1e-12 * np.abs(s).max()
        if np.any(np.abs(s[:, 3]) > 0) or np.any(uneven):
            raise ValueError(
                "incremental model: the initial stress must be axisymmetric in the box axes "
                f"(equal lateral stresses, no shear), got {(-s).tolist()} Pa"
            )
        s_l = s[:, lat].mean(axis=1)
        q[:, 0] = (s[:, a] + (self.dim - 1) * s_l) / self.dim
        q[:, 1] = s[:, a] - s_l
        return q

    def _step(self, eps, state):
        from constitutive.incremental import integrate

        eV, eD = self._scalars(eps)
        sV = np.empty(eV.size)
        sD = np.empty(eV.size)
        for i in range(eV.size):
            oV, oD = integrate(
                [state[i, 2], eV[i]],
                [state[i, 3], eD[i]],
                state[i, 0],
                state[i, 1],
                self.E,
                self.A,
                self.B,
                self.s_max,
                self.n,
                self.p_ref,
                self.dim,
                self.substeps,
            )
            sV[i], sD[i] = oV[-1], oD[-1]
        return sV, sD, eV, eD

    def update(self, eps, state):
        """Stress after the strain increment ``eps - (strain of state)``; see the class.

        Raises
        ------
        ValueError
            A shear strain (the model has no rotation of the box axes).
        """
        if np.any(eps[:, 3] != 0):
            raise ValueError(
                "incremental model: the path has a shear strain; the scalar model lives in "
                "the fixed eigen-system of the box and cannot follow rotating axes"
            )
        sV, sD, eV, eD = self._step(eps, state)
        sig = self._voigt(sV, sD)
        new = np.column_stack([sV, sD, eV, eD])
        D = np.zeros((eps.shape[0], 4, 4))
        h = 1e-7 * max(1.0, float(np.abs(eps).max()))
        for j in range(self.dim):
            e2 = eps.copy()
            e2[:, j] += h
            e1 = eps.copy()
            e1[:, j] -= h
            s2 = self._voigt(*self._step(e2, state)[:2])
            s1 = self._voigt(*self._step(e1, state)[:2])
            D[:, :, j] = (s2 - s1) / (2 * h)
        if self.dim == 2:
            D[:, 2, 2] = 1.0  # the out-of-plane strain is not a variable of the 2D model
        D[:, 3, 3] = 1.0
        return sig, D, new
