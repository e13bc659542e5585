r"""Averages over a representative volume (the periodic cell, or an axis-aligned box region).

Following the lecture notes, a quantity :math:`Q^p` of particle :math:`p` is averaged as
:math:`Q = \frac1V \sum_{p\in V} w_V^p V^p Q^p` with :math:`w_V^p = 1` for centres inside
the region. Per frame (:class:`micromacro.trajectory.Frame`):

* ``density`` :math:`\sum m_p / V`, ``volume_fraction`` :math:`\nu = \sum V_p / V`;
* ``kinetic_stress`` :math:`\frac1V \sum m_p v'_p \otimes v'_p` (fluctuations about the
  mass-weighted mean velocity and, in a deforming cell, about the cell's affine flow
  :math:`L_c (x - o)`: :math:`v' = v - L_c (x - o) - \langle v - L_c (x - o)\rangle`),
  ``contact_stress``
  :math:`-\frac1V \sum_p \sum_{c\ni p} f_{pc} \otimes (x_c - x_p)` (each contact gives
  :math:`-f\otimes l/2` to each of its particles; a wall contact to its one particle), both
  **positive in compression**; ``stress`` their sum, ``pressure`` = tr/d;
* ``fabric`` :math:`F = \frac1V \sum_p V_p \sum_{c\ni p} n_c \otimes n_c` over all pair
  contacts of the frame (tr F = nu Z), its deviator ``fabric_deviator``, and the fabric
  anisotropy ``anisotropy`` :math:`2 (F_1 - F_d) / \mathrm{tr} F` (principal values
  :math:`F_1 \ge \dots \ge F_d`; the definition of the element-test time series, in 2D the
  Rothenburg-Bathurst ``a``); ``fabric_nonrattler`` and ``anisotropy_nonrattler`` the same
  over the contacts between non-rattlers (zeros, anisotropy NaN, when all are rattlers).
  This is the *contact-direction* anisotropy, not the stiffness anisotropy
  :math:`A = C_2 - C_1` of :func:`micromacro.moduli.anisotropy_moduli`;
* ``coordination_number`` :math:`Z = \sum_p C_p / N` and ``coordination_number_nonrattler``
  with rattlers (:func:`find_rattlers`: fewer than d + 1 pair contacts without friction,
  fewer than 2 with friction, removed iteratively) excluded, and the ``rattler_fraction``;
* ``velocity_gradient``: the mass-weighted least-squares fit of :math:`v = v_0 + L x` to the
  particles (centres wrapped into the cell, velocities of the wrapped images: in a cell
  deforming with :math:`L_c` the velocity jumps by :math:`L_c h_a` across the boundary of cell
  vector :math:`h_a`), so an affine field :math:`u = L (x - o) + u_0` gives :math:`L` exactly,
  tilted cell or not; ``cell_velocity_gradient`` :math:`L_c` is the imposed one, which by the
  divergence theorem is the exact REV mean of :math:`\nabla u` over a fully periodic cell;
* ``spin_density`` :math:`\frac1V \sum V_p \omega_p`, the mean rotation
  :math:`\bar\omega` and ``eigen_rotation`` :math:`\omega^* = \bar\omega - W` with
  :math:`W` the rotation rate of the fitted mean velocity gradient;
* normal forces :math:`f_n = -f\cdot n` (positive repulsive): ``mean_repulsive_force``,
  ``mean_attractive_force`` (mean of the negative ones, a negative number), the
  distribution of :math:`f_n/\langle |f_n| \rangle` (``force_pdf`` on ``force_bin``) and
  ``principal_mean_force``: the mean normal force of the contacts whose normal lies within
  30 degrees of each principal stress direction (major first).

In 2D, volume is area (densities kg/m2, stresses N/m).
"""

from __future__ import annotations

import json

import numpy as np
import xarray as xr

from micromacro import __version__
from micromacro.trajectory import Frame

AXES = ("x", "y", "z")


def rattler_min_contacts(dim: int, frictional: bool) -> int:
    """Fewest contacts of a particle in mechanical equilibrium: ``dim + 1`` without friction,
    ``2`` with Coulomb friction.

    Frictionless forces are normal and pass through the centre: ``dim + 1`` repulsive forces
    in general position are the fewest that balance with none of them zero (O'Hern, Silbert,
    Liu, Nagel, Phys. Rev. E 68, 011306 (2003)). With friction one force still cannot balance
    (force balance makes it zero), but two can: equal and opposite along the line through
    both contact points, inside both Coulomb cones. Thornton's mechanical coordination number
    ``Z_m = (2C - N_1)/(N - N_0 - N_1)`` leaves out exactly the particles with zero or one
    contact (C. Thornton, Geotechnique 50(1), 43-53 (2000)). The frictionless rule applied to
    a frictional packing cascades through it (a sheared 2D packing at mu = 0.5, Z ~ 3.1,
    loses its whole network).
    """
    return 2 if frictional else int(dim) + 1


def find_rattlers(
    frame: Frame, min_contacts: int | None = None, *, frictional: bool = False
) -> np.ndarray:
    """Boolean mask of rattlers: particles with fewer than ``min_contacts`` contacts,
    removed iteratively (removing a rattler lowers its neighbours' counts).

    Parameters
    ----------
    frame : Frame
        Its contacts are taken as force-carrying.
    min_contacts : int, optional
        The threshold (>= 1); default from the contact law, :func:`rattler_min_contacts`.
    frictional : bool
        Whether the contact law of the trajectory has Coulomb friction (mu > 0): the
        threshold is then 2, else ``d + 1`` (the default, for frictionless packings). The
        trajectory contract does not say which law made it, so the caller does.

    Wall contacts count as contacts here, since a wall can hold a particle.
    """
    d = frame.dim
    kmin = rattler_min_contacts(d, frictional) if min_contacts is None else int(min_contacts)
    if kmin < 1:
        raise ValueError(f"min_contacts = {min_contacts!r}: must be >= 1")
    n = frame.n_particles
    ci, cj = frame.contact_i, frame.contact_j
    rattler = np.zeros(n, bool)
    while True:
        active = ~rattler[ci] & ((cj < 0) | ~rattler[np.maximum(cj, 0)])
        count = np.bincount(ci[active], minlength=n)
        pair = active & (cj >= 0)
        count += np.bincount(cj[pair], minlength=n)
        new = (count < kmin) & ~rattler
        if not new.any():
            return rattler
        rattler |= new


def trajectory_is_frictional(ds: xr.Dataset, tol: float = 1e-9) -> bool:
    """Whether the contact law behind a contract-1 trajectory has Coulomb friction, for the
    rattler rule of :func:`volume_average` (``frictional=``).

    A trajectory written by ``dem`` says it: its ``scene`` attribute holds the contact law
    (friction with ``mu > 0``). Without it (a dump of another code) the forces tell: a
    frictionless law has no tangential contact force, so the law is taken as frictional when
    some pair contact force of some frame has a component normal to its branch above ``tol``
    of its magnitude. A dump that records only the normal force of a frictional law (LAMMPS's
    ``pair/local force``, or ``fx fy fz`` of its granular styles, without ``ftx ...``) looks
    frictionless here: give the rule explicitly then.
    """
    scene = ds.attrs.get("scene")
    if scene:
        fr = (json.loads(scene).get("contact") or {}).get("friction")
        return bool(fr) and float(fr.get("mu") or 0.0) > 0.0
    if "contact_force" not in ds or ds.sizes.get("contact", 0) == 0:
        return False
    f = np.asarray(ds["contact_force"].values, float)
    b = np.asarray(ds["contact_branch"].values, float)
    j = np.asarray(ds["contact_j"].values) if "contact_j" in ds else np.zeros(f.shape[0])
    ok = np.all(np.isfinite(f), axis=1) & np.all(np.isfinite(b), axis=1) & (j >= 0)
    f, b = f[ok], b[ok]
    nb = np.linalg.norm(b, axis=1)
    keep = nb > 0
    n = b[keep] / nb[keep, None]
    f = f[keep]
    ft = f - np.sum(f * n, axis=1)[:, None] * n
    return bool(np.any(np.linalg.norm(ft, axis=1) > tol * np.linalg.norm(f, axis=1)))


def _region_mask(frame: Frame, region, position) -> tuple[np.ndarray, float]:
    if region is None:
        return np.ones(frame.n_particles, bool), frame.cell_volume
    lo, hi = (np.asarray(r, float) for r in region)
    if lo.shape != (frame.dim,) or hi.shape != (frame.dim,) or np.any(hi <= lo):
        raise ValueError(
            f"region: expected (lower, upper) with {frame.dim} values each, lower < upper"
        )
    inside = np.all((position >= lo) & (position < hi), axis=1)
    return inside, float(np.prod(hi - lo))


def volume_average(
    frame: Frame, region=None, *, force_bins: int = 20, frictional: bool = False
) -> xr.Dataset:
    """Averages of one frame over the periodic cell (``region=None``) or a box region.

    Parameters
    ----------
    frame : Frame
    region : (lower, upper), optional
        Axis-aligned box (m); particles whose centres lie inside are averaged, over the
        box volume. In a periodic cell the centres are first wrapped into the box
        ``[o, o + diag]`` of the cell's triangular basis (for a sheared cell, not the
        tilted cell itself), so a region anywhere in that box finds its particles.
    force_bins : int
        Bins of the normal-force distribution.
    frictional : bool
        The contact law has Coulomb friction (mu > 0): rattlers are the particles with fewer
        than 2 contacts (iteratively), else fewer than d + 1 (the default, frictionless; see
        :func:`rattler_min_contacts`). Only the ``*_nonrattler`` variables and
        ``rattler_fraction`` depend on it.

    Returns
    -------
    xarray.Dataset
        See the module docstring; tensors on dims ("i", "j"), stresses positive in compression.
    """
    d = frame.dim
    if region is None:
        position, velocity = frame.wrapped()
    else:  # an axis-aligned region lies in the box of the cell's triangular basis
        position, velocity = frame.wrapped_to_box()
    inside, vol = _region_mask(frame, region, position)
    m, v = frame.mass[inside], velocity[inside]
    vp = frame.particle_volume
    mass = m.sum()
    vmean = (m[:, None] * v).sum(0) / mass if mass > 0 else np.zeros(d)
    dv = v - (position[inside] - frame.origin) @ frame.cell_velocity_gradient.T
    dv -= (m[:, None] * dv).sum(0) / mass if mass > 0 else 0.0
    kin = (m[:, None, None] * dv[:, :, None] * dv[:, None, :]).sum(0) / vol

    ci, cj = frame.contact_i, frame.contact_j
    f, lvec = frame.contact_force, frame.contact_branch
    half = -0.5 * f[:, :, None] * lvec[:, None, :]
    pair = cj >= 0
    w_i = inside[ci].astype(float)
    w_j = np.where(pair, inside[np.maximum(cj, 0)], False).astype(float)
    con = ((w_i + w_j)[:, None, None] * half).sum(0) / vol
    stress = kin + con

    lnorm = np.linalg.norm(lvec, axis=1)
    nvec = lvec / np.where(lnorm > 0, lnorm, 1.0)[:, None]
    nn = nvec[:, :, None] * nvec[:, None, :]
    wfab = (vp[ci] * w_i + np.where(pair, vp[np.maximum(cj, 0)], 0.0) * w_j) * pair

    n_in = int(inside.sum())
    count = np.bincount(ci[pair], minlength=frame.n_particles) + np.bincount(
        cj[pair], minlength=frame.n_particles
    )
    z = count[inside].sum() / n_in if n_in else np.nan
    rattler = find_rattlers(frame, frictional=frictional)
    keep = inside & ~rattler
    both = pair & ~rattler[ci] & ~rattler[np.maximum(cj, 0)]
    count_nr = np.bincount(ci[both], minlength=frame.n_particles) + np.bincount(
        cj[both], minlength=frame.n_particles
    )
    z_nr = count_nr[keep].sum() / keep.sum() if keep.any() else np.nan

    fabric = (wfab[:, None, None] * nn).sum(0) / vol
    fdev = fabric - np.trace(fabric) / d * np.eye(d)
    aniso = _anisotropy(fabric)
    fabric_nr = ((wfab * both)[:, None, None] * nn).sum(0) / vol
    aniso_nr = _anisotropy(fabric_nr)

    omega = frame.angular_velocity[inside]
    spin = (vp[inside][:, None] * omega).sum(0) / vol
    nu = vp[inside].sum() / vol
    mean_rot = spin / nu if nu > 0 else np.full(omega.shape[1], np.nan)
    grad = _fit_velocity_gradient(position[inside], v, m)
    if d == 2:
        w_rot = np.array([0.5 * (grad[1, 0] - grad[0, 1])])
    else:
        w_rot = 0.5 * np.array(
            [grad[2, 1] - grad[1, 2], grad[0, 2] - grad[2, 0], grad[1, 0] - grad[0, 1]]
        )
    eigen = mean_rot - w_rot

    sel = w_i + w_j > 0
    fn = -np.einsum("ij,ij->i", f, nvec)[sel]
    rep = fn[fn > 0]
    att = fn[fn < 0]
    scale = np.mean(np.abs(fn)) if fn.size else 1.0
    hist_max = max(4.0, float(np.abs(fn).max() / scale)) if fn.size else 4.0
    pdf, edges = np.histogram(fn / scale, bins=force_bins, range=(-hist_max, hist_max))
    pdf = pdf / (pdf.sum() * (edges[1] - edges[0])) if fn.size else pdf.astype(float)
    sev, svec = np.linalg.eigh(stress)
    order = np.argsort(sev)[::-1]
    sev, svec = sev[order], svec[:, order]
    cosang = np.abs(nvec[sel] @ svec)  # (C, d)
    within = cosang > np.cos(np.radians(30.0))
    principal_force = np.array(
        [fn[within[:, k]].mean() if within[:, k].any() else np.nan for k in range(d)]
    )

    axes = list(AXES[:d])
    su = "N m-1" if d == 2 else "Pa"
    vu = "m2" if d == 2 else "m3"
    rot_dims = () if d == 2 else ("i",)

    def sca(x, units, name):
        return ((), float(x), {"units": units, "long_name": name})

    def ten(x, units, name):
        return (("i", "j"), np.asarray(x), {"units": units, "long_name": name})

    def rot(x, units, name):
        return (
            rot_dims,
            np.asarray(x).reshape(() if d == 2 else (3,)),
            {"units": units, "long_name": name},
        )

    data = {
        "volume": sca(vol, vu, "averaging volume"),
        "density": sca(mass / vol, "kg m-2" if d == 2 else "kg m-3", "mass density"),
        "volume_fraction": sca(nu, "1", "volume fraction"),
        "mean_velocity": (
            ("i",),
            vmean,
            {"units": "m s-1", "long_name": "mass-weighted mean velocity"},
        ),
        "kinetic_stress": ten(kin, su, "kinetic stress, positive in compression"),
        "contact_stress": ten(con, su, "contact stress, positive in compression"),
        "stress": ten(stress, su, "stress, positive in compression"),
        "pressure": sca(np.trace(stress) / d, su, "pressure tr(stress)/d, positive in compression"),
        "fabric": ten(fabric, "1", "fabric tensor (1/V) sum_p V_p sum_c n n, all contacts"),
        "fabric_deviator": ten(fdev, "1", "deviator of the fabric tensor"),
        "anisotropy": sca(aniso, "1", "fabric anisotropy 2 (F1 - F_d)/tr F of all contacts"),
        "fabric_nonrattler": ten(
            fabric_nr, "1", "fabric tensor (1/V) sum_p V_p sum_c n n without rattlers"
        ),
        "anisotropy_nonrattler": sca(
            aniso_nr, "1", "fabric anisotropy 2 (F1 - F_d)/tr F without rattlers"
        ),
        "coordination_number": sca(z, "1", "mean pair contacts per particle"),
        "coordination_number_nonrattler": sca(z_nr, "1", "coordination number without rattlers"),
        "rattler_fraction": sca(
            rattler[inside].mean() if n_in else np.nan,
            "1",
            f"fraction of rattlers (< {rattler_min_contacts(d, frictional)} contacts, iteratively)",
        ),
        "spin_density": rot(spin, "rad s-1", "spin density (1/V) sum V_p omega_p"),
        "mean_rotation": rot(mean_rot, "rad s-1", "volume-weighted mean particle angular velocity"),
        "eigen_rotation": rot(eigen, "rad s-1", "eigen-rotation omega* = omega - W"),
        "velocity_gradient": ten(grad, "s-1", "least-squares mean velocity gradient du_i/dx_j"),
        "cell_velocity_gradient": ten(
            frame.cell_velocity_gradient, "s-1", "imposed velocity gradient of the cell"
        ),
        "mean_repulsive_force": sca(
            rep.mean() if rep.size else 0.0, "N", "mean repulsive normal force"
        ),
        "mean_attractive_force": sca(
            att.mean() if att.size else 0.0, "N", "mean attractive normal force (<0)"
        ),
        "mean_normal_force": sca(
            fn.mean() if fn.size else 0.0, "N", "mean normal force, repulsive > 0"
        ),
        "principal_stress": (
            ("principal",),
            sev,
            {"units": su, "long_name": "principal stresses, major first"},
        ),
        "principal_direction": (
            ("i", "principal"),
            svec,
            {"units": "1", "long_name": "principal stress directions (columns)"},
        ),
        "principal_mean_force": (
            ("principal",),
            principal_force,
            {
                "units": "N",
                "long_name": "mean normal force within 30 deg of each principal direction",
            },
        ),
        "force_pdf": (
            ("force_bin",),
            pdf,
            {"units": "1", "long_name": "pdf of normal force / mean |normal force|"},
        ),
    }
    coords = {
        "i": ("i", axes),
        "j": ("j", axes),
        "principal": ("principal", np.arange(d)),
        "force_bin": (
            "force_bin",
            0.5 * (edges[1:] + edges[:-1]),
            {"units": "1", "long_name": "normal force / mean |normal force|"},
        ),
        "time": ((), frame.time, {"units": "s", "long_name": "time"}),
    }
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update(
        {
            "Conventions": "CF-1.10",
            "title": "micromacro volume averages",
            "stress_sign": "positive in compression",
            "package_version": __version__,
            "input": json.dumps(
                {
                    "region": None if region is None else [list(map(float, r)) for r in region],
                    "frictional": bool(frictional),
                }
            ),
            "rattler_min_contacts": rattler_min_contacts(d, frictional),
        }
    )
    return ds


def _anisotropy(fabric: np.ndarray) -> float:
    """``2 (F_1 - F_d) / tr F`` of a fabric tensor (NaN for a fabric without contacts)."""
    tr = float(np.trace(fabric))
    if not tr > 0:
        return float("nan")
    ev = np.linalg.eigvalsh(0.5 * (fabric + fabric.T))
    return float(2.0 * (ev[-1] - ev[0]) / tr)


def _fit_velocity_gradient(x: np.ndarray, v: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Mass-weighted least-squares L in v = v0 + L x (zeros when underdetermined)."""
    d = x.shape[1]
    if x.shape[0] <= d + 1:
        return np.zeros((d, d))
    xc = x - (m[:, None] * x).sum(0) / m.sum()
    vc = v - (m[:, None] * v).sum(0) / m.sum()
    a = (m[:, None, None] * xc[:, :, None] * xc[:, None, :]).sum(0)
    b = (m[:, None, None] * vc[:, :, None] * xc[:, None, :]).sum(0)
    try:
        return b @ np.linalg.inv(a)
    except np.linalg.LinAlgError:
        return np.zeros((d, d))
