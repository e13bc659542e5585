"""The benchmark scenes, for our DEM and for LAMMPS: one state, two input formats.

* :func:`build_packing` makes a dense periodic packing with our engine (random gas, isotropic
  compression by an imposed velocity gradient, relaxation at fixed volume) and caches it;
* :func:`tile` repeats a periodic packing to reach large N (the copies are shuffled so the
  particle order is as random as a freshly generated scene);
* :func:`dem_scene` turns a packing into a :class:`dem.scene.Scene` with the benchmark's contact
  law;
* :func:`write_lammps_data` / :func:`lammps_input` write the same state and the same physics for
  LAMMPS (``atom_style sphere``, ``pair gran/hooke/history``, ``fix nve/sphere``,
  ``fix deform xy erate ... remap x``);
* :func:`run_lammps_timed` runs LAMMPS on 1 or more cores and reads its loop time.

Physics matched between the two codes (SI units):

==================  ======================================  =====================================
quantity            ours                                    LAMMPS
==================  ======================================  =====================================
normal spring       ``LinearNormal(stiffness=kn)``          ``Kn`` of gran/hooke/history
normal dashpot      ``damping_per_mass=gamma_n``            ``gamma_n`` (``m_eff gamma_n v_n``)
tangential spring   ``Friction(stiffness=kt)``              ``Kt``
tangential dashpot  ``Friction(damping_ratio=g_t/g_n)``     ``gamma_t`` (dampflag 1)
Coulomb friction    ``Friction(mu=0.5)``                    ``xmu = 0.5``
time step, skin     ``Simulation(dt)``, ``Scene(skin)``     ``timestep``, ``neighbor SKIN bin``
shear               ``L[0, 1] = rate``: positions follow    ``fix deform 1 xy erate rate remap v``
                    the cell affinely, velocities are       with total velocities (the streaming
                    peculiar, pair velocities include the   profile written into the data file),
                    affine flow ``L (x_i - x_j)``           ghost velocities shifted across the
                                                            sheared boundary (Lees-Edwards)
==================  ======================================  =====================================

Remaining differences (they change no cost): our normal dashpot acts on the end-of-step approach
rate (second-order e_n), LAMMPS' on the half-step rate; LAMMPS' Coulomb limit uses ``|f_n|``,
ours ``max(f_n, 0)``; ours integrates peculiar velocities without the SLLOD term ``-L v``.
``remap x`` (also available) would be closer in the positions but its pair velocities lack the
affine part ``L (x_i - x_j)``, which at the benchmark's shear rate is comparable to the
particles' fluctuating speeds: the tangential springs would then not be sheared.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from dem import scene as dem_scene_module
from dem.contact_laws import linear_damping_factor
from dem.packing import random_gas


# ------------------------------------------------------------------------ parameters
@dataclass(frozen=True)
class Params:
    """One benchmark scene: a dense periodic packing of frictional spheres (or disks).

    Defaults (the sheared polydisperse scene, SI units): 3D radii uniform in
    ``[1 - spread, 1 + spread] r`` (r = 0.5 mm, spread 0.1), density 2500 kg/m^3; 2D
    bidisperse disks (r and 1.4 r, half each), density 2.5 kg/m^2 (2500 kg/m^3 times a 1 mm
    thickness). Linear spring kn = 1000 N/m with the normal damping per unit mass that gives
    e_n = 0.5 for two mean particles (or ``gamma_n`` [1/s] given); kt = 2/7 kn,
    gamma_t = gamma_n / 2; mu = 0.5; skin ``skin_over_rmin`` r_min (0.4); dt = t_c / 50 of the
    two lightest particles (or ``timestep`` [s] given).

    The packing (:func:`build_packing`) is compressed under a pressure servo towards
    ``pressure`` [Pa; N/m in 2D] with the strain rate capped, and stops at that pressure or at
    the volume fraction ``phi``, whichever comes first (``phi`` is a cap, not a promise);
    ``prep_mu`` is the friction coefficient during that compression (None: ``mu``; 0: a
    frictionless compression, for a dense random packing near random close packing).
    ``shear_rate`` [1/s] is the benchmark run's simple shear (0: a static packing).
    """

    dim: int = 3
    n: int = 10_000
    radius: float = 0.5e-3
    density: float = 2500.0
    phi: float = 0.62
    kn: float = 1.0e3
    restitution: float = 0.5
    mu: float = 0.5
    shear_rate: float = 1.0
    seed: int = 2024
    spread: float = 0.1
    pressure: float = 15.0e3
    prep_mu: float | None = None
    gamma_n_given: float | None = None
    timestep: float | None = None
    skin_over_rmin: float = 0.4

    @property
    def radii_rule(self) -> str:
        if self.dim == 2:
            return "bidisperse r, 1.4 r"
        if self.spread == 0:
            return "monodisperse"
        return f"uniform {1 - self.spread:g}-{1 + self.spread:g} r"

    def radii(self, rng: np.random.Generator) -> np.ndarray:
        if self.dim == 3:
            if self.spread == 0:
                return np.full(self.n, self.radius)
            lo, hi = (1.0 - self.spread) * self.radius, (1.0 + self.spread) * self.radius
            return rng.uniform(lo, hi, self.n)
        big = np.arange(self.n) % 2 == 1
        return np.where(big, 1.4 * self.radius, self.radius)

    @property
    def density_d(self) -> float:
        """Density in the scene's dimension: kg/m^3 in 3D, kg/m^2 in 2D (1 mm thick disks)."""
        return self.density if self.dim == 3 else self.density * 1e-3

    def mass(self, r) -> np.ndarray:
        r = np.asarray(r, float)
        if self.dim == 3:
            return self.density_d * 4.0 / 3.0 * np.pi * r**3
        return self.density_d * np.pi * r**2

    @property
    def gamma_n(self) -> float:
        """Normal damping per unit mass [1/s]: the given one, or the one giving
        ``restitution`` for two mean particles."""
        if self.gamma_n_given is not None:
            return self.gamma_n_given
        r = self.radius * (1.0 if self.dim == 3 else 1.2)
        meff = 0.5 * float(self.mass(r))
        return linear_damping_factor(self.restitution) * math.sqrt(self.kn / meff)

    @property
    def kt(self) -> float:
        return 2.0 / 7.0 * self.kn

    @property
    def gamma_t(self) -> float:
        return 0.5 * self.gamma_n

    def skin(self, radius) -> float:
        return self.skin_over_rmin * float(np.min(radius))

    def dt(self, radius) -> float:
        """The given ``timestep``, or t_c / 50 for two particles of the smallest radius, with
        the actual damping."""
        if self.timestep is not None:
            return self.timestep
        meff = 0.5 * float(self.mass(np.min(radius)))
        eta = 0.5 * self.gamma_n
        return math.pi / math.sqrt(self.kn / meff - eta**2) / 50.0


def params(dim: int = 3, n: int = 10_000, **kw) -> Params:
    """The sheared polydisperse scene in ``dim`` dimensions: compressed to 15 kPa or volume
    fraction 0.62 in 3D, 6 N/m or area fraction 0.82 in 2D (whichever first)."""
    kw.setdefault("phi", 0.62 if dim == 3 else 0.82)
    kw.setdefault("pressure", 15.0e3 if dim == 3 else 6.0)
    return Params(dim=dim, n=n, **kw)


def static_mono(n: int = 10_000, **kw) -> Params:
    """The static monodisperse scene of issue 15, reduced units (d = 1, density 1): N spheres
    of diameter 1, ``gran/hooke/history`` kn = 2e5, kt = 2/7 kn, gamma_n = 50, gamma_t = 25,
    mu = 0.5, dt = 1e-4, skin 0.1 d; prepared by a frictionless compression to p = 500
    (volume fraction about 0.64), then relaxed with friction at fixed volume; not sheared."""
    base = dict(
        dim=3,
        n=n,
        radius=0.5,
        density=1.0,
        phi=0.66,
        kn=2.0e5,
        mu=0.5,
        shear_rate=0.0,
        spread=0.0,
        pressure=500.0,
        prep_mu=0.0,
        gamma_n_given=50.0,
        timestep=1.0e-4,
        skin_over_rmin=0.2,
    )
    base.update(kw)
    return Params(**base)


#: The compare part's scenes: name -> (Params factory of (n, dim), description).
SCENES = {
    "sheared_poly_3d": (
        lambda n: params(3, n),
        "3D sheared polydisperse (SI, r 0.45-0.55 mm, 15 kPa / phi <= 0.62, 1/s shear)",
    ),
    "static_mono_3d": (
        lambda n: static_mono(n),
        "3D static monodisperse (reduced units, d = 1, p ~ 500, phi ~ 0.64)",
    ),
    "static_poly_3d": (
        lambda n: params(3, n, shear_rate=0.0),
        "3D static polydisperse (the sheared scene's packing, not sheared)",
    ),
    "sheared_bidisperse_2d": (
        lambda n: params(2, n),
        "2D sheared bidisperse disks (SI, 6 N/m / phi <= 0.82, 1/s shear)",
    ),
}


def default_cache() -> Path:
    """Where built packings are kept between runs (``$MICROMACRO_BENCH_CACHE`` or a temp dir)."""
    env = os.environ.get("MICROMACRO_BENCH_CACHE")
    base = Path(env) if env else Path(tempfile.gettempdir()) / "micromacro-bench"
    base.mkdir(parents=True, exist_ok=True)
    return base


# ------------------------------------------------------------------------ packings
def dem_scene(pk: dict, p: Params, contact: str = "frictional", scene_module=None, **scene_kw):
    """A :class:`dem.scene.Scene` of packing ``pk`` with one of the benchmark contact laws.

    ``contact``: ``frictionless`` (linear spring-dashpot only), ``frictional`` (the benchmark
    law), ``rolling_torsion`` (frictional + rolling and torsion resistance, mu_r = mu_o = 0.1),
    ``luding`` (Luding's law, k1 = kn, k2max = 5 kn, kc = 0.1 kn, phi_f = 0.05, + friction),
    ``elastic`` (no dashpot, no friction: a conservative scene), ``elastic_frictional`` (no
    dashpot, tangential spring with a huge mu: conservative too).

    ``scene_module``: the module whose scene classes (``Contact``, ``Domain``, ``Friction``,
    ``LinearNormal``, ``LudingNormal``, ``Particles``, ``Resistance``, ``Scene``) build it
    (default :mod:`dem.scene`; ``bench_dem_ab.py`` passes an exported revision's).
    """
    sm = dem_scene_module if scene_module is None else scene_module
    Contact, Friction, Resistance = sm.Contact, sm.Friction, sm.Resistance
    LinearNormal, LudingNormal = sm.LinearNormal, sm.LudingNormal
    kn, gn = p.kn, p.gamma_n
    fr = Friction(mu=p.mu, stiffness=p.kt, damping_ratio=p.gamma_t / gn)
    if contact == "frictionless":
        c = Contact(LinearNormal(stiffness=kn, damping_per_mass=gn))
    elif contact == "frictional":
        c = Contact(LinearNormal(stiffness=kn, damping_per_mass=gn), fr)
    elif contact == "rolling_torsion":
        res = Resistance(mu=0.1, stiffness=0.5 * p.kt, damping=0.0)
        c = Contact(LinearNormal(stiffness=kn, damping_per_mass=gn), fr, res, res)
    elif contact == "luding":
        c = Contact(
            LudingNormal(k1=kn, k2max=5 * kn, kc=0.1 * kn, phi_f=0.05, damping_per_mass=gn), fr
        )
    elif contact == "elastic":
        c = Contact(LinearNormal(stiffness=kn, damping=0.0))
    elif contact == "elastic_frictional":
        c = Contact(LinearNormal(stiffness=kn, damping=0.0), Friction(mu=1e6, stiffness=p.kt))
    else:
        raise ValueError(f"contact = {contact!r}: unknown")
    if p.dim == 2 and contact == "rolling_torsion":
        c = Contact(c.normal, c.friction, c.rolling, None)
    H = np.asarray(pk["H"], float)
    x = pk["origin"] + pk["s"] @ H.T
    parts = sm.Particles(
        pk["radius"],
        x,
        mass=pk["mass"],
        velocity=pk.get("v"),
        angular_velocity=pk.get("w"),
    )
    dom = sm.Domain(lo=tuple(pk["origin"]), cell=tuple(map(tuple, H)))
    kw = {"skin": p.skin(pk["radius"])}
    kw.update(scene_kw)
    return sm.Scene(parts, c, dom, **kw)


#: Largest overlap / radius (of the smaller of the two) a built packing may hold: 3/4 of the
#: engine's blow-up limit (``Scene.max_overlap`` = 0.2).
MAX_PACKING_OVERLAP = 0.15


def max_overlap(pk: dict) -> float:
    """Largest overlap over the smaller radius of the two, among all touching pairs of
    packing ``pk`` (orthogonal cells only; minimum image)."""
    from scipy.spatial import cKDTree

    box = np.diag(np.asarray(pk["H"], float))
    x = (pk["s"] % 1.0) * box
    r = pk["radius"]
    pairs = cKDTree(x, boxsize=box).query_pairs(2 * r.max(), output_type="ndarray")
    if pairs.size == 0:
        return 0.0
    dx = x[pairs[:, 1]] - x[pairs[:, 0]]
    dx -= box * np.round(dx / box)
    ri, rj = r[pairs[:, 0]], r[pairs[:, 1]]
    ov = (ri + rj - np.linalg.norm(dx, axis=1)) / np.minimum(ri, rj)
    return float(max(ov.max(), 0.0))


def _compress(sim, p: Params, rate: float, vs: float, chunk: int, progress: bool) -> dict:
    """Compress ``sim`` isotropically under a pressure servo: every axis's strain rate is
    ``-gain (p.pressure - sigma_aa)`` clipped to ``+-rate`` [1/s], ``gain = rate /
    p.pressure``, so the gas is compressed at the capped rate and the rate falls to zero as the
    pressure nears its target (it expands the cell past it). Stops when the pressure has been
    within 5 % of its target at the end of 3 successive chunks of ``chunk`` steps, or when
    the volume fraction reaches its cap ``p.phi`` (the last chunk is cut so as not to pass
    it at the capped rate). Every chunk's largest overlap is checked; a compression that
    passes ``MAX_PACKING_OVERLAP`` or does not settle is an error."""
    d = p.dim
    for a in range(d):
        sim.set_stress_control(a, p.pressure, rate / p.pressure, rate)
    phi0 = vs / sim.volume
    n_est = math.log(p.phi / phi0) / (d * rate * sim.dt)  # steps at the capped rate
    max_steps = int(20 * n_est) + 20 * chunk
    settled, steps, why = 0, 0, None
    while why is None:
        # steps to the volume-fraction cap at the capped rate (the servo is never faster), so
        # a chunk cannot pass the cap; within one step of it the compression stops
        n_cap = math.log(p.phi / (vs / sim.volume)) / (d * rate * sim.dt)
        n = max(0, min(chunk, int(n_cap)))
        sim.run(n, progress=False)
        steps += n
        phi = vs / sim.volume
        pres = float(np.trace(sim.stress())) / d
        ov = max_overlap(_state(sim))
        if progress:
            print(f"compression step {steps}: phi {phi:.4f}, p {pres:.4g}, max overlap/r {ov:.3g}")
        if ov > MAX_PACKING_OVERLAP:
            raise RuntimeError(
                f"packing compression: largest overlap / radius {ov:.3g} > "
                f"{MAX_PACKING_OVERLAP} at phi {phi:.4f}, p {pres:.4g} (target {p.pressure:g})"
            )
        settled = settled + 1 if abs(pres / p.pressure - 1.0) <= 0.05 else 0
        if settled >= 3:
            why = "pressure"
        elif math.log(p.phi / phi) / (d * rate * sim.dt) < 1.0:
            why = "phi cap"
        elif steps > max_steps:
            raise RuntimeError(
                f"packing compression did not settle at p = {p.pressure:g} in {steps} steps "
                f"(phi {phi:.4f}, p {pres:.4g})"
            )
    sim.release_stress_control()
    sim.set_velocity_gradient(np.zeros((d, d)))
    return {"steps": steps, "stopped_by": why, "pressure": pres}


def _state(sim) -> dict:
    """The packing dict of a running simulation (the scene's particle order)."""
    order = sim.to_scene_order
    return {
        "s": order(sim.s),
        "H": sim.H.copy(),
        "origin": sim.origin.copy(),
        "radius": order(sim.radius),
        "mass": order(sim.mass),
        "v": order(sim.v),
        "w": order(sim.w),
    }


def build_packing(
    p: Params,
    cache: Path | None = None,
    progress: bool = True,
    relax: int = 20_000,
    fast: bool = False,
) -> dict:
    """Dense packing for ``p``: random gas at phi 0.3 (0.25 for equal spheres, 0.45 in 2D),
    compressed under a
    pressure servo with the strain rate capped at 2 % per 1000 steps per axis (``fast``: per
    300 steps, for smoke tests) until the pressure settles at ``p.pressure`` or the volume
    fraction reaches ``p.phi`` (friction ``p.prep_mu`` meanwhile), then relaxed at fixed
    volume for ``relax`` steps with the benchmark law.

    What it guarantees on any CPU (each checked on the state, not assumed from the
    trajectory): the compression stops on a criterion it cannot pass by more than the servo's
    5 % band or one step of the capped rate, the largest overlap / radius stays below
    ``MAX_PACKING_OVERLAP`` (checked after every chunk of the compression and on the returned
    state; else ``RuntimeError``), and the returned pressure is positive. Why the former
    builder (a fixed strain to phi = 0.62) could fail: the frictional packing jams somewhere
    near phi 0.55-0.58, where exactly depends on the (chaotic) history, and the remaining
    strain to 0.62 was imposed whatever the stress: the overlaps it built grew with the
    distance from jamming (largest overlap / radius 0.147 at N = 1e4 on one machine, against
    the engine's 0.2 blow-up limit).

    Returns a dict with reduced positions ``s``, cell ``H``, ``origin``, ``radius``, ``mass``,
    peculiar velocities ``v``, angular velocities ``w``, and ``pressure``, ``phi``,
    ``max_overlap``, ``compression_steps``, ``compression_pressure`` (at its end),
    ``stopped_by`` (0: pressure, 1: phi cap),
    ``build_seconds``; cached as ``.npz`` in ``cache``.
    """
    from dataclasses import replace

    from dem.simulation import Simulation

    cache = default_cache() if cache is None else Path(cache)
    key = (
        "_".join(f"{k}{v}" for k, v in asdict(p).items() if k != "shear_rate")
        + f"_r{relax}"
        + ("_fast" if fast else "")
    )
    path = cache / f"packing2_{key}.npz"
    if path.exists():
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    rng = np.random.default_rng(p.seed)
    r = p.radii(rng)
    m = p.mass(r)
    vs = np.sum(np.pi * r**2) if p.dim == 2 else np.sum(4.0 / 3.0 * np.pi * r**3)
    # random sequential insertion of equal spheres stalls near 0.3: start those at 0.25
    phi0 = 0.45 if p.dim == 2 else (0.25 if p.spread == 0 else 0.3)
    box = np.full(p.dim, (vs / phi0) ** (1.0 / p.dim))
    t0 = time.perf_counter()
    x = random_gas(r, box, rng)
    pk = {
        "s": x / box,
        "H": np.diag(box),
        "origin": np.zeros(p.dim),
        "radius": r,
        "mass": m,
    }
    mu0 = p.mu if p.prep_mu is None else p.prep_mu
    prep, law = replace(p, mu=mu0), ("frictional" if mu0 > 0 else "frictionless")
    sim = Simulation(dem_scene(pk, prep, law), dt=p.dt(r))
    rate = 0.02 / (p.dt(r) * (300 if fast else 1000))  # 2 % strain per 1000 steps per axis
    comp = _compress(sim, p, rate, vs, 100 if fast else 250, progress)
    pk = _state(sim)
    sim = Simulation(dem_scene(pk, p, "frictional"), dt=p.dt(r))
    sim.run(relax, progress=progress)
    pk = _state(sim)
    pk["pressure"] = np.array(np.trace(sim.stress()) / p.dim)
    pk["phi"] = np.array(vs / sim.volume)
    pk["max_overlap"] = np.array(max_overlap(pk))
    pk["compression_steps"] = np.array(comp["steps"])
    pk["compression_pressure"] = np.array(comp["pressure"])
    pk["stopped_by"] = np.array(0 if comp["stopped_by"] == "pressure" else 1)
    pk["build_seconds"] = np.array(time.perf_counter() - t0)
    if not (pk["max_overlap"] <= MAX_PACKING_OVERLAP and pk["pressure"] > 0):
        raise RuntimeError(
            f"packing after relaxation: largest overlap / radius {float(pk['max_overlap']):.3g}"
            f" (limit {MAX_PACKING_OVERLAP}), pressure {float(pk['pressure']):.4g}"
        )
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **pk)
    os.replace(tmp, path)
    return pk


def tile(pk: dict, reps, seed: int = 0) -> dict:
    """Repeat a periodic packing ``reps`` (per axis) times; shuffle the particle order."""
    reps = np.asarray(reps, int)
    d = pk["s"].shape[1]
    n0 = pk["s"].shape[0]
    shifts = np.stack(np.meshgrid(*[np.arange(k) for k in reps], indexing="ij"), -1).reshape(-1, d)
    s = (pk["s"][None, :, :] + shifts[:, None, :]).reshape(-1, d) / reps
    order = np.random.default_rng(seed).permutation(s.shape[0])
    out = {"s": s[order], "H": pk["H"] * reps[None, :], "origin": pk["origin"]}
    for k in ("radius", "mass", "v", "w"):
        if k in pk:
            a = pk[k]
            out[k] = np.tile(a, (len(shifts),) + (1,) * (a.ndim - 1))[order]
    assert out["s"].shape[0] == n0 * len(shifts)
    return out


def contact_count(pk: dict) -> tuple[int, float]:
    """Number of touching pairs and mean overlap / mean radius (orthogonal cells only)."""
    from scipy.spatial import cKDTree

    H = np.asarray(pk["H"])
    box = np.diag(H)
    x = (pk["s"] % 1.0) * box
    r = pk["radius"]
    tree = cKDTree(x, boxsize=box)
    pairs = tree.query_pairs(2 * r.max(), output_type="ndarray")
    dx = x[pairs[:, 1]] - x[pairs[:, 0]]
    dx -= box * np.round(dx / box)
    ov = r[pairs[:, 0]] + r[pairs[:, 1]] - np.linalg.norm(dx, axis=1)
    touch = ov > 0
    return int(touch.sum()), float(ov[touch].mean() / r.mean()) if touch.any() else 0.0


# ------------------------------------------------------------------------ LAMMPS
def _g(x) -> str:
    """A float as LAMMPS reads it back exactly."""
    return repr(float(x))


def write_lammps_data(path: Path, pk: dict, dim: int, shear_rate: float = 0.0) -> None:
    """``atom_style sphere`` data file (id type diameter density x y z) of packing ``pk``.

    LAMMPS computes a sphere's mass as density * 4/3 pi r^3, also in 2D, so the density column
    is our mass over that volume: both codes then hold the same masses. Velocities and angular
    velocities go to the ``Velocities`` section: our peculiar velocities plus the streaming
    profile ``shear_rate * (y - ylo)`` along x (for ``fix deform ... remap v``; give 0 for
    ``remap x``, whose velocities are peculiar).
    """
    H = np.asarray(pk["H"], float)
    if dim == 3 and (abs(H[1, 0]) + abs(H[2, 0]) + abs(H[2, 1])) > 0:
        raise ValueError("LAMMPS needs an upper-triangular cell")
    if dim == 2 and abs(H[1, 0]) > 0:
        raise ValueError("LAMMPS needs an upper-triangular cell")
    o = np.asarray(pk["origin"], float)
    x = o + pk["s"] @ H.T
    r = pk["radius"]
    n = r.size
    rho = pk["mass"] / (4.0 / 3.0 * np.pi * r**3)
    if dim == 2:
        x = np.column_stack([x, np.zeros(n)])
        zlo, zhi = -r.max(), r.max()
        xy, xz, yz = H[0, 1], 0.0, 0.0
    else:
        zlo, zhi = o[2], o[2] + H[2, 2]
        xy, xz, yz = H[0, 1], H[0, 2], H[1, 2]
    v = np.array(pk.get("v", np.zeros((n, dim))), float)
    v[:, 0] += shear_rate * (x[:, 1] - o[1])
    w = pk.get("w", np.zeros((n, 3 if dim == 3 else 1)))
    if dim == 2:
        v = np.column_stack([v, np.zeros(n)])
        w = np.column_stack([np.zeros((n, 2)), w])
    lines = [
        "micromacro benchmark packing",
        "",
        f"{n} atoms",
        "1 atom types",
        "",
        f"{_g(o[0])} {_g(o[0] + H[0, 0])} xlo xhi",
        f"{_g(o[1])} {_g(o[1] + H[1, 1])} ylo yhi",
        f"{_g(zlo)} {_g(zhi)} zlo zhi",
        f"{_g(xy)} {_g(xz)} {_g(yz)} xy xz yz",
        "",
        "Atoms # sphere",
        "",
    ]
    lines += [
        f"{k + 1} 1 {_g(2 * r[k])} {_g(rho[k])} {_g(x[k, 0])} {_g(x[k, 1])} {_g(x[k, 2])}"
        for k in range(n)
    ]
    lines += ["", "Velocities", ""]
    lines += [f"{k + 1} " + " ".join(_g(a) for a in (*v[k], *w[k])) for k in range(n)]
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text("\n".join(lines) + "\n")


def lammps_input(
    p: Params,
    data_file: str,
    dt: float,
    skin: float,
    warmup: int,
    steps: int,
    shear_rate: float | None = None,
    remap: str = "v",
) -> str:
    """The throughput scene for LAMMPS: read the packing, warm up, then the timed ``run``.

    ``remap="v"`` (default): Lees-Edwards shear with total velocities (the data file must hold
    the streaming profile, see :func:`write_lammps_data`), ghost velocities shifted across the
    sheared boundary; this matches our engine, whose pair velocities include the affine flow.
    ``remap="x"``: positions remapped affinely every step, velocities peculiar; then LAMMPS'
    tangential springs do not see the affine part of the relative motion.
    """
    if remap not in ("v", "x"):
        raise ValueError(f"remap = {remap!r}: must be 'v' or 'x'")
    rate = p.shear_rate if shear_rate is None else shear_rate
    two_d = p.dim == 2
    lines = [
        "units si",
        f"dimension {p.dim}",
        "atom_style sphere",
        "boundary p p p",
        "comm_modify vel yes",
        f"read_data {data_file}",
        "pair_style gran/hooke/history "
        + " ".join(_g(a) for a in (p.kn, p.kt, p.gamma_n, p.gamma_t, p.mu))
        + " 1",
        "pair_coeff * *",
        f"neighbor {_g(skin)} bin",
        "neigh_modify delay 0 every 1 check yes",
        f"timestep {_g(dt)}",
        "fix 1 all nve/sphere" + (" disc" if two_d else ""),
    ]
    if two_d:
        lines.append("fix 2 all enforce2d")
    if rate:
        lines.append(f"fix 3 all deform 1 xy erate {_g(rate)} remap {remap}")
    lines += [
        "variable mtot equal mass(all)",
        "thermo_style custom step atoms ke press pxy v_mtot",
        "thermo_modify norm no",
        f"thermo {max(warmup + steps, 1)}",
        f"run {warmup}",
        f"run {steps}",
    ]
    return "\n".join(lines) + "\n"


_LOOP = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")


def find_lammps() -> str | None:
    """:func:`micromacro.app.peers.lammps.find_lammps` (imported here, when asked: the
    LAMMPS helpers are loaded only where LAMMPS is looked for or run)."""
    from micromacro.app.peers.lammps import find_lammps as find

    return find()


def lammps_packages() -> set[str]:
    exe = find_lammps()
    if exe is None:
        return set()
    out = subprocess.run([exe, "-h"], capture_output=True, text=True, check=False).stdout
    m = re.search(r"Installed packages:\s*\n\n(.*?)\n\n", out, re.S)
    return set(m.group(1).split()) if m else set()


def run_lammps_timed(script: str, workdir: Path, cores: int = 1, timeout: float = 1800.0) -> dict:
    """Run LAMMPS and parse the last ``Loop time`` (the timed run) and its neighbour counts.

    One core: :func:`micromacro.app.peers.lammps.run_lammps`. Two or more: OpenMP threads
    (``-sf omp``) when the OPENMP package is installed, otherwise MPI ranks (``mpirun -np``;
    Debian's 2021/2022 build has no OPENMP package).
    """
    from micromacro.app.peers.lammps import run_lammps

    workdir = Path(workdir)
    mode = "serial"
    if cores == 1:
        run_lammps(script, workdir, threads=1, timeout=timeout)
    elif "OPENMP" in lammps_packages():
        mode = f"omp{cores}"
        run_lammps(script, workdir, threads=cores, timeout=timeout)
    else:
        mode = f"mpi{cores}"
        mpirun = shutil.which("mpirun")
        if mpirun is None:
            raise FileNotFoundError("no OPENMP package in LAMMPS and no mpirun")
        workdir.mkdir(parents=True, exist_ok=True)
        (workdir / "in.lammps").write_text(script)
        env = dict(
            os.environ,
            OMP_NUM_THREADS="1",
            OMPI_ALLOW_RUN_AS_ROOT="1",
            OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
            OMPI_MCA_btl_vader_single_copy_mechanism="none",
        )
        cmd = [mpirun, "-np", str(cores), "--bind-to", "none", find_lammps()]
        cmd += ["-in", "in.lammps", "-log", "log.lammps", "-screen", "none"]
        proc = subprocess.run(
            cmd, cwd=workdir, env=env, capture_output=True, text=True, timeout=timeout
        )
        if proc.returncode != 0:
            raise RuntimeError(f"mpirun LAMMPS failed: {proc.stdout[-2000:]}{proc.stderr[-2000:]}")
    log = (workdir / "log.lammps").read_text()
    loops = _LOOP.findall(log)
    if not loops:
        raise RuntimeError("no 'Loop time' in the LAMMPS log")
    t, procs, steps, atoms = loops[-1]
    last = log[log.rfind("Loop time") :]
    builds = re.search(r"Neighbor list builds = (\d+)", last)
    nneigh = re.search(r"Total # of neighbors = (\d+)", last)
    thermo = re.findall(r"^\s*(\d+)\s+(\d+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s*$", log, re.M)
    out = {
        "seconds": float(t),
        "steps": int(steps),
        "atoms": int(atoms),
        "procs": int(procs),
        "mode": mode,
        "builds": int(builds.group(1)) if builds else -1,
        "neighbors": int(nneigh.group(1)) if nneigh else -1,
    }
    # LAMMPS' own breakdown of the timed run: "Pair | min | avg | max | %varavg | %total"
    brk = {}
    for m in re.finditer(r"^(Pair|Neigh|Comm|Output|Modify|Other)\s*\|(.*)$", last, re.M):
        cols = [c.strip() for c in m.group(2).split("|")]
        try:
            brk[m.group(1)] = float(cols[-1])
        except (ValueError, IndexError):
            pass
    out["breakdown"] = brk
    if thermo:
        step, _, ke, press, pxy, mtot = thermo[-1]
        out.update(ke=float(ke), press=float(press), pxy=float(pxy), mass=float(mtot))
    return out


# ------------------------------------------------------------------------ measuring
def engine_version() -> str:
    """Which engine was measured: package version, git commit, and a hash of the kernel
    template, head and parts joined (the engine may be edited between commits)."""
    import hashlib

    import dem
    from dem.kernels import template_source

    root = Path(dem.__file__).resolve().parent
    digest = hashlib.sha1(template_source().encode()).hexdigest()[:10]
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "."], cwd=root, capture_output=True, text=True
        ).stdout.strip()
    except OSError:
        rev, dirty = "", ""
    return f"dem {dem.__version__}, git {rev or '?'}{' (dem/ modified)' if dirty else ''}, " + (
        f"kernel template sha1 {digest}"
    )


def _busy_jiffies() -> tuple[float, float]:
    """(busy, total) CPU time of the whole machine [s] from /proc/stat (Linux; else zeros)."""
    try:
        with open("/proc/stat") as fh:
            vals = [float(x) for x in fh.readline().split()[1:]]
    except OSError:
        return 0.0, 0.0
    hz = os.sysconf("SC_CLK_TCK")
    idle = vals[3] + (vals[4] if len(vals) > 4 else 0.0)
    return (sum(vals) - idle) / hz, sum(vals) / hz


def _own_cpu() -> float:
    import resource

    a = resource.getrusage(resource.RUSAGE_SELF)
    b = resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


class LoadMeter:
    """CPU used by *other* processes while a measurement runs, in cores.

    ``with LoadMeter() as lm: ...`` then ``lm.others`` (machine busy time minus this process's
    and its waited-for children's CPU time, over the wall time) and ``lm.loadavg`` (1-minute load
    average at the start).
    """

    def __enter__(self):
        self.loadavg = os.getloadavg()[0]
        self._t = time.perf_counter()
        self._busy = _busy_jiffies()[0]
        self._own = _own_cpu()
        return self

    def __exit__(self, *exc):
        wall = time.perf_counter() - self._t
        busy = _busy_jiffies()[0] - self._busy
        own = _own_cpu() - self._own
        self.wall = wall
        self.others = max(busy - own, 0.0) / wall if wall > 0 else 0.0
        return False


def wait_for_quiet(max_wait: float = 60.0, threshold: float = 0.3, probe: float = 1.0) -> float:
    """Wait (up to ``max_wait`` s) until other processes use less than ``threshold`` cores;
    returns the last sampled load of the others [cores]."""
    t_end = time.perf_counter() + max_wait
    while True:
        with LoadMeter() as lm:
            time.sleep(probe)
        if lm.others < threshold or time.perf_counter() > t_end:
            return lm.others
