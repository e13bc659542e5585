"""The DEM driver: state, time step, the compiled loop in chunks, controllers, checkpoints.

>>> sim = Simulation(scene)            # compiles (or loads) the kernel for the scene's features
>>> sim.run(10_000, output="traj.nc", every=1000)
>>> sim.save_checkpoint("state.npz"); sim2 = Simulation.from_checkpoint("state.npz")

State (struct of arrays, float64, particle order fixed for the whole run):

=================  ==============  ==============================================
``s``              (N, d)          reduced positions, ``x = origin + H s``
``v``              (N, d)          peculiar velocities [m/s] (total = v + L (x - origin))
``w``              (N, 1 or 3)     angular velocities [rad/s] (z only in 2D)
``f``, ``tq``      as v, w         contact forces [N] and torques [N m] of the last step
``H``              (d, d)          cell matrix, columns are the cell vectors [m]
``L``              (d, d)          imposed velocity gradient of the cell [1/s]
=================  ==============  ==============================================

Stress is positive in compression: ``sigma = (1/V) [sum_i m v (x) v - sum_c f_ij (x) l_ij]``.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from contracts.atomic import atomic_output
from dem import __version__
from dem.contact_laws import (
    hertz_damping_alpha,
    linear_contact_time,
    linear_damping_factor,
    stability_omega,
)
from dem.kernels import Features, get_kernel
from dem.layout import (
    NEN,
    NINFO,
    NPRM,
    Cell,
    ContactList,
    Energy,
    Info,
    Lists,
    Output,
    Particles,
    Status,
    Walls,
)
from dem.layout import Param as P
from dem.memory import check_memory
from dem.scene import LinearNormal, LudingNormal, Scene, SceneError

STATUS = {
    Status.OK: "ok",
    Status.NL_OVERFLOW: "neighbour list overflow",
    Status.WALL_OVERFLOW: "wall list overflow",
    Status.BLOWUP_NAN: "non-finite position or velocity (NaN/inf)",
    Status.BLOWUP_OVERLAP: "overlap beyond max_overlap",
    Status.BLOWUP_ENERGY: "energy growing with no work put in",
}


def _discrete_restitution(zeta: float, x: float, scale: float, phases: int = 16) -> float:
    """Restitution of the engine's discrete binary collision on the linear spring-dashpot,
    averaged over ``phases`` starts of the contact spread evenly within a step.

    Dimensionless (``k = m_eff = 1``, impact speed 1, ``dt = x = omega_0 dt``), the dashpot
    ``gamma = 2 zeta scale``: the same steps as the kernel (velocity Verlet; the dashpot on the
    approach rate predicted with the extrapolated force, averaged over the step's impulse
    interval, including the share of a pair just outside contact; see ``dem._kernel``).
    """
    g = 2.0 * zeta * scale
    h = 0.5 * x
    d = -(2.0 + (np.arange(phases) + 0.5) / phases) * x  # overlaps at the start
    u = np.ones(phases)  # approach rates
    acc = np.zeros(phases)  # relative acceleration of the overlap at the last force evaluation
    acc_prev = acc.copy()
    touched = np.zeros(phases, bool)
    done = np.zeros(phases, bool)
    e = np.zeros(phases)
    for _ in range(int(20.0 / x) + 100):
        uh = u + h * acc
        dvn = h * (2.0 * acc - acc_prev)
        d = d + x * uh
        vd = uh + dvn
        hv = h * vd
        full = d >= np.abs(hv)
        share = (np.maximum(d + hv, 0.0) - np.maximum(d - hv, 0.0)) / x
        fd = g * np.where(full, vd, share)
        fn = np.where(d > 0.0, d, 0.0) + fd
        acc_prev = acc
        acc = -fn
        u = uh + h * acc
        touched |= d > 0.0
        out = touched & ~done & (d + np.abs(vd) * h < 0.0) & (vd < 0.0)
        e[out] = -u[out]
        done |= out
        if done.all():
            return float(e.mean())
    return 0.0  # the particles do not separate


@lru_cache(maxsize=256)
def _dashpot_calibration(e_n: float, x_max: float) -> tuple[float, float, float]:
    """Coefficients ``(a0, a1, a2)`` of the linear dashpot's discrete correction
    ``gamma -> gamma (1 + x^2 (a0 + a1 x + a2 x^2))``, ``x = omega_0 dt`` of a pair, for which the
    engine's binary collision returns the requested ``e_n`` (mean over the contact's phase
    within a step) at ``x = x_max, 0.7 x_max, 0.4 x_max``; below ``x_max`` (the stiffest pair
    of the scene) the correction is interpolated.

    ``gamma = 2 sqrt(m_eff k) (-ln e_n) / sqrt(pi^2 + ln^2 e_n)`` gives e_n only as dt -> 0: at
    dt = t_c/50 the discrete collision is off by O(x^2) (2.6e-3 at e_n = 0.1); the correction is
    1 + O(x^2) (7.6e-4 there), acts only on the dashpot (no effect on a static contact) and
    leaves t_c to the integrator's own accuracy. Returns zeros where it does not apply
    (e_n = 1, or dt above t_c/10, or a collision that does not separate).
    """
    if not (0.0 < e_n < 1.0) or not (0.0 < x_max <= 0.4):
        return 0.0, 0.0, 0.0
    ln = math.log(e_n)
    zeta = -ln / math.sqrt(math.pi**2 + ln**2)
    xs = x_max * np.array([1.0, 0.7, 0.4])
    ys = []
    for x in xs:
        s0, s1 = 1.0, 1.0 + 0.1 * x * x
        f0 = _discrete_restitution(zeta, x, s0) - e_n
        f1 = _discrete_restitution(zeta, x, s1) - e_n
        for _ in range(10):
            if f1 == f0 or abs(f1) < 1e-12 * e_n:
                break
            s0, f0, s1 = s1, f1, s1 - f1 * (s1 - s0) / (f1 - f0)
            f1 = _discrete_restitution(zeta, x, s1) - e_n
        if not (abs(f1) < 1e-9 * e_n and abs(s1 - 1.0) < 0.5):
            return 0.0, 0.0, 0.0
        ys.append((s1 - 1.0) / (x * x))
    a = np.linalg.solve(np.vander(xs, 3, increasing=True), np.array(ys))
    return float(a[0]), float(a[1]), float(a[2])


class BlowUpError(RuntimeError):
    """The run became unphysical; the last good state was saved to ``checkpoint``."""

    def __init__(self, message: str, checkpoint: Path | None):
        super().__init__(message)
        self.checkpoint = checkpoint


class TimeStepError(ValueError):
    """The requested time step is beyond the stability limit of the stiffest contact."""


@dataclass
class Controller:
    """Stress control of the periodic cell: axes in ``mask`` follow ``target`` stresses [Pa;
    N/m in 2D; compression positive] with ``L_aa = -gain (target - sigma_aa)`` [gain in
    1/(Pa s)], clipped to ``max_rate`` [1/s]."""

    mask: np.ndarray
    target: np.ndarray
    gain: np.ndarray
    max_rate: np.ndarray


SORT_MIN = 2000


def morton_order(s: np.ndarray, periodic) -> np.ndarray:
    """Permutation sorting reduced positions ``s`` (N, d) along a Morton (Z-order) curve."""
    n, d = s.shape
    bits = 10 if d == 3 else 15
    q = np.clip(s, 0.0, 1.0 - 1e-12)
    q = (q * (1 << bits)).astype(np.uint64)
    code = np.zeros(n, np.uint64)
    for b in range(bits):
        for a in range(d):
            code |= ((q[:, a] >> np.uint64(b)) & np.uint64(1)) << np.uint64(b * d + a)
    return np.argsort(code, kind="stable")


def _levels(radius: np.ndarray, skin: float, reach: float):
    """Hierarchical grid: level l holds radii in [r_min 2^l, r_min 2^(l+1)); cut per level."""
    rmin = radius.min()
    lev = np.floor(np.log2(radius / rmin) + 1e-12).astype(np.int64)
    # compact away empty levels
    used = np.unique(lev)
    remap = {int(u): k for k, u in enumerate(used)}
    lev = np.array([remap[int(x)] for x in lev], np.int64)
    cuts = np.array([2 * radius[lev == k].max() + skin + reach for k in range(len(used))])
    return lev, cuts


class Simulation:
    """A DEM run of one :class:`~dem.scene.Scene`.

    Parameters
    ----------
    scene : Scene
    dt : float, optional
        Time step [s]. Default ``t_c / 50`` of the stiffest contact between the two smallest
        particles. A dt at or beyond the velocity-Verlet stability limit ``2 / omega_max`` is
        refused with a :class:`TimeStepError` naming the limit.
    fastmath : bool
        Compile with the contract/nsz/arcp/afn/reassoc floating point flags (default True).
    threads : int
        Threads for the contact forces (default 1). With more, each thread takes a block of
        the half neighbour list with the same number of entries and sums into its own force
        buffer (no two threads write the same memory); the buffers are added per particle.
        Results then differ from a one-thread run at round-off (summation order). Campaigns
        use one single-threaded process per core instead.
    sort : bool or "auto"
        Store the particles in Morton order of their position at the start (memory locality
        of the force loop; "auto": from 2000 particles on). Every per-particle array of the
        simulation (``v``, ``radius``, ``contacts()`` indices, trajectory files) is then in this
        order; ``ids[k]`` is the scene's index of particle k, and :meth:`to_scene_order` maps an
        array back.
    """

    def __init__(
        self,
        scene: Scene,
        dt: float | None = None,
        fastmath: bool = True,
        threads: int = 1,
        sort: bool | str = "auto",
    ):
        self.scene = scene
        d = scene.dim
        self.dim = d
        p = scene.particles
        self.N = p.count
        # refused before the engine's arrays are allocated (dem.memory: the estimate)
        check_memory(self.N, d, walls=len(scene.walls), threads=threads)
        self.radius = p.radius.copy()
        self.mass = p.masses()
        self.inertia = p.inertias()
        self.origin = np.asarray(scene.domain.lo, float).copy()
        self.H = scene.domain.matrix.copy()
        self.L = np.zeros((d, d))
        x = p.position
        self.s = np.linalg.solve(self.H, (x - self.origin).T).T.copy()
        per = scene.domain.periodic_flags
        for a in range(d):
            if per[a]:
                self.s[:, a] -= np.floor(self.s[:, a])
        self.v = (
            np.zeros((self.N, d)) if p.velocity is None else np.asarray(p.velocity, float).copy()
        )
        rot = 3 if d == 3 else 1
        self.w = (
            np.zeros((self.N, rot))
            if p.angular_velocity is None
            else np.asarray(p.angular_velocity, float).reshape(self.N, rot).copy()
        )
        self.fixed = (
            np.zeros(self.N, np.int64)
            if p.fixed is None
            else np.asarray(p.fixed, bool).astype(np.int64)
        )
        # particles are stored in a spatial (Morton) order for memory locality; ids[k] is the
        # scene's index of internal particle k
        self.ids = np.arange(self.N)
        if sort is True or (sort == "auto" and self.N >= SORT_MIN):
            self.ids = morton_order(self.s, per)
            for name in ("radius", "mass", "inertia", "s", "v", "w", "fixed"):
                setattr(self, name, np.ascontiguousarray(getattr(self, name)[self.ids]))
        elif sort not in (False, "auto", True):
            raise ValueError(f"sort = {sort!r}: must be True, False or 'auto'")
        self.f = np.zeros((self.N, d))
        self.f_prev = np.zeros((self.N, d))  # forces of the step before (dashpot predictor)
        self.dv = np.zeros((self.N, d))  # scratch: predicted half-kick velocity change
        self.tq = np.zeros((self.N, rot))
        self.time = 0.0
        self.step_count = 0
        self.skin = scene.skin_length
        reach = scene.reach
        self.level, self.level_cut = _levels(self.radius, self.skin, reach)
        if not (isinstance(threads, int) and threads >= 1):
            raise ValueError(f"threads = {threads!r}: must be an integer >= 1")
        self.threads = threads
        self.prm, self.features, omega_max, self.t_c = self._parameters(fastmath)
        self.dt_limit = 2.0 / omega_max
        if dt is None:
            dt = self.t_c / 50.0
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0):
            raise TimeStepError(f"dt = {dt!r}: must be > 0")
        if dt >= self.dt_limit:
            raise TimeStepError(
                f"dt = {dt:.4g} s is beyond the stability limit 2/omega_max = "
                f"{self.dt_limit:.4g} s of the stiffest contact (t_c = {self.t_c:.4g} s; "
                "the default is t_c/50)"
            )
        if dt > self.t_c / 10:
            warnings.warn(
                f"dt = {dt:.3g} s is more than t_c/10 = {self.t_c / 10:.3g} s: contacts are "
                "resolved by fewer than 10 steps",
                stacklevel=2,
            )
        self.dt = dt
        n = scene.contact.normal
        if isinstance(n, LinearNormal):
            self.prm[P.SQK] = math.sqrt(n.stiffness)
            if self.features.DAMP_MODE == 1 and self.prm[P.DAMP] > 0.0:
                # the stiffest pair: the two lightest particles
                x_max = math.sqrt(2.0 * n.stiffness / float(self.mass.min())) * dt
                self.prm[P.DC0 : P.DC2 + 1] = _dashpot_calibration(float(n.restitution), x_max)
        self.kernel = get_kernel(self.features)
        self._kernel_ortho = None  # the diagonal-cell kernel, imported when first used
        # walls (in the kernel frame: relative to the origin)
        W = len(scene.walls)
        self.n_walls = W
        self.wall_n = np.array([w.normal for w in scene.walls], float).reshape(W, d)
        self.wall_p = np.array(
            [w.position - float(np.dot(w.normal, self.origin)) for w in scene.walls], float
        )
        self.wall_v = np.zeros((W, d))
        for k, w in enumerate(scene.walls):
            if w.velocity is not None:
                self.wall_v[k] = w.velocity
        self.wall_mode = np.array(
            [{"fixed": 0, "velocity": 1, "force": 2}[w.control] for w in scene.walls], np.int64
        )
        self.wall_target = np.array([w.target_force for w in scene.walls], float)
        self.wall_gain = np.array([w.gain for w in scene.walls], float)
        self.wall_maxvel = np.array([w.max_velocity for w in scene.walls], float)
        self.wall_fric = np.array([1.0 if w.friction else 0.0 for w in scene.walls], float)
        self.wall_f = np.zeros((W, d))
        self.controller = Controller(np.zeros(d, np.int64), np.zeros(d), np.zeros(d), np.zeros(d))
        self.en = np.zeros(NEN)
        T = self.threads
        rot_ = self.w.shape[1]
        n_b = self.N if T > 1 else 1  # per-thread buffers (dummies for one thread)
        self.tbuf = (
            np.zeros((T, n_b, d)),
            np.zeros((T, n_b, rot_)),
            np.zeros((T, d, d)),
            np.zeros((T, NEN)),
            np.zeros(T),
        )
        self.sig = np.zeros((d, d))
        self.info = np.zeros(NINFO, np.int64)
        self.max_overlap_seen = 0.0
        self._contacts_cache = None  # the recorded network restored from a checkpoint
        self._alloc(max(16, (14 if d == 3 else 6) * self.N), max(16, self.N // 4 * max(W, 1)))
        self._prime()
        # mechanical energy at the start, for the energy-growth blow-up check [J]
        self.energy_start = (
            self.kinetic_energy() + self.rotational_energy() + float(self.en[Energy.ELASTIC])
            if self.features.ENERGY
            else None
        )
        if self.features.ENERGY:
            self.en[Energy.START] = self.energy_start  # checked every step (E_TOL)
            # growth below the elastic energy of every particle at 1e-3 overlap is no blow-up
            self.en[Energy.FLOOR] = self.N * 0.5 * self.k_ref * (1e-3 * self.radius.min()) ** 2

    # ------------------------------------------------------------------ setup
    def _parameters(self, fastmath: bool):
        sc = self.scene
        c = sc.contact
        n = c.normal
        prm = np.zeros(NPRM)
        mmin = float(self.mass.min())
        rmin = float(self.radius.min())
        imin = float(self.inertia[np.argmin(self.mass)])
        meff = 0.5 * mmin
        reff = 0.5 * rmin
        damp_mode = 1
        if isinstance(n, LinearNormal | LudingNormal):
            k_stiff = n.stiffness if isinstance(n, LinearNormal) else n.k2max
            prm[P.KN] = n.stiffness if isinstance(n, LinearNormal) else n.k1
            if n.damping is not None:
                damp_mode, prm[P.DAMP] = 0, n.damping
                gamma = n.damping
            elif n.damping_per_mass is not None:
                damp_mode, prm[P.DAMP] = 2, n.damping_per_mass
                gamma = n.damping_per_mass * meff
            else:
                e = 1.0 if n.restitution is None else n.restitution
                cfac = linear_damping_factor(e) * math.sqrt(k_stiff) if e < 1 else 0.0
                damp_mode, prm[P.DAMP] = 1, cfac
                gamma = cfac * math.sqrt(meff)
            normal = 0 if isinstance(n, LinearNormal) else 2
            if normal == 2:
                prm[P.K2MAX], prm[P.KC], prm[P.PHIF] = n.k2max, n.kc, n.phi_f
                prm[P.FVDW], prm[P.RVDW] = n.vdw_force, n.vdw_range
            t_c = linear_contact_time(k_stiff, meff, min(gamma, 1.999 * math.sqrt(k_stiff * meff)))
            k_ref = max(k_stiff, n.kc if normal == 2 else 0.0)
        else:
            normal = 1
            prm[P.KN] = 4.0 / 3.0 * n.effective_modulus
            prm[P.DAMP] = hertz_damping_alpha(n.restitution)
            # linearised stiffness at a reference overlap of 2 % of the smallest radius
            kh = prm[P.KN] * math.sqrt(reff)
            delta_ref = 0.02 * rmin
            k_ref = 1.5 * kh * math.sqrt(delta_ref)
            v_ref = math.sqrt(0.8 * kh * delta_ref**2.5 / meff)
            t_c = 2.8683 * (meff**2 / (reff * (0.75 * prm[P.KN]) ** 2 * v_ref)) ** 0.2
        kt = kr = ko = 0.0
        fr = c.friction
        if fr is not None:
            kt = fr.stiffness if fr.stiffness is not None else 2.0 / 7.0 * k_ref
            prm[P.KT] = kt
            prm[P.GT] = fr.damping_ratio
            if damp_mode == 0:
                prm[P.GT] = fr.damping_ratio * prm[P.DAMP]
            elif damp_mode == 2:
                prm[P.GT] = fr.damping_ratio * prm[P.DAMP]
            prm[P.MUS] = fr.mu
            prm[P.MUD] = fr.mu if fr.mu_dynamic is None else fr.mu_dynamic
        if c.rolling is not None:
            kr = c.rolling.stiffness
            prm[P.KR], prm[P.GR], prm[P.MUR] = kr, c.rolling.damping, c.rolling.mu
        if c.torsion is not None:
            ko = c.torsion.stiffness
            prm[P.KO], prm[P.GO], prm[P.MUO] = ko, c.torsion.damping, c.torsion.mu
        if sc.gravity is not None:
            prm[P.GX : P.GX + self.dim] = sc.gravity
        prm[P.MAXOVL] = sc.max_overlap
        self.k_ref = k_ref
        omega = stability_omega(k_ref, kt, kr, ko, mmin, imin, rmin)
        per = sc.domain.periodic_flags
        feats = Features(
            DIM=self.dim,
            NORMAL=normal,
            DAMP_MODE=damp_mode,
            FRICTION=fr is not None,
            ROLLING=c.rolling is not None,
            TORSION=c.torsion is not None,
            VDW=normal == 2 and n.vdw_force > 0,
            WALLS=len(sc.walls) > 0,
            GRAVITY=sc.gravity is not None,
            PX=per[0],
            PY=per[1],
            PZ=per[2] if self.dim == 3 else False,
            DEFORM=bool(sc.meta.get("deform", True)) and any(per),
            ENERGY=bool(sc.track_energy),
            FASTMATH=fastmath,
            THREADED=self.threads > 1,
        )
        return prm, feats, omega, t_c

    def _alloc(self, cap: int, wcap: int):
        d, N = self.dim, self.N

        def lists(cap):
            return (np.zeros(N + 1, np.int64), np.zeros(cap, np.int64))

        def hist(cap):
            return (np.zeros((cap, d)), np.zeros((cap, d)), np.zeros(cap), np.zeros(cap))

        self.cap, self.wcap = cap, wcap
        self.nl = [lists(cap), lists(cap)]
        self.h = [hist(cap), hist(cap)]
        W = self.n_walls
        self.wl = [
            (np.zeros(W + 1, np.int64), np.zeros(wcap, np.int64)),
            (np.zeros(W + 1, np.int64), np.zeros(wcap, np.int64)),
        ]
        self.wh = [hist(wcap), hist(wcap)]
        self.rec = ((np.zeros((cap, d)), np.zeros(cap)), (np.zeros((wcap, d)), np.zeros(wcap)))
        self.s_ref = self.s.copy()
        self.H_ref = self.H.copy()
        self.wall_p_ref = self.wall_p.copy()
        self.info[Info.BUFFER] = 0

    def _grow(self):
        """Enlarge the list capacities after an overflow, keeping the current history."""
        cur = int(self.info[Info.BUFFER])
        old = (self.nl[cur], self.h[cur], self.wl[cur], self.wh[cur])
        need = int(self.info[Info.PAIRS])
        cap = max(self.cap, int(1.5 * max(need, self.cap)))
        wneed = int(self.info[Info.WALL_PAIRS])
        wcap = max(self.wcap, int(1.5 * max(wneed, self.wcap)))
        self._alloc(cap, wcap)
        # copy the current list + history into buffer 0 so the rebuild can carry it over
        (st, nb), (ht, hr, ho, hm), (ws, wi), (wt, wr, wo, wm) = old
        self.nl[0][0][:] = st
        self.nl[0][1][: nb.size] = nb
        for dst, src in zip(self.h[0], (ht, hr, ho, hm), strict=True):
            dst[: src.shape[0]] = src
        self.wl[0][0][:] = ws
        self.wl[0][1][: wi.size] = wi
        for dst, src in zip(self.wh[0], (wt, wr, wo, wm), strict=True):
            dst[: src.shape[0]] = src
        self.info[Info.BUFFER] = 0

    def _call(self, nsteps: int, need_build: int, record: bool) -> float:
        if self.threads > 1:
            import numba

            if "NUMBA_THREADING_LAYER" not in os.environ:
                # OpenMP first: it launched parallel regions fastest (tbb, workqueue after it)
                numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]
            numba.set_num_threads(min(self.threads, numba.config.NUMBA_NUM_THREADS))
        p, cell, walls, lists, out = self._records()
        return self._run_kernel().run(
            nsteps, self.dt, need_build, 1 if record else 0, p, cell, walls, lists, self.prm, out
        )

    #: Runs of at least this many particles use the diagonal-cell kernel (``ORTHO``) while the
    #: cell and its velocity gradient are diagonal; smaller ones keep the general kernel, so
    #: a short run does not compile a second kernel for its feature set (about 15-60 s)
    ortho_min_particles = 2000

    def _run_kernel(self):
        """The kernel for the next run: the ``ORTHO`` specialisation of the scene's features
        when the cell ``H`` and its velocity gradient ``L`` are diagonal (the stress servo only
        sets diagonal entries, and ``dH/dt = L H`` keeps a diagonal cell diagonal, so they stay
        so through the run) and the run has at least :attr:`ortho_min_particles` particles;
        else the general kernel. The two agree to round-off, not to the last bit: the zero
        off-diagonal products add exact zeros, but fastmath reassociation rounds the shorter
        expressions differently (1 ulp in a step, then the usual growth)."""
        if self.N < self.ortho_min_particles:
            return self.kernel
        H, L = self.H, self.L
        if np.count_nonzero(H - np.diag(np.diag(H))) or np.count_nonzero(L - np.diag(np.diag(L))):
            return self.kernel
        if self._kernel_ortho is None:
            self._kernel_ortho = get_kernel(replace(self.features, ORTHO=True))
        return self._kernel_ortho

    def _records(self) -> tuple[Particles, Cell, Walls, Lists, Output]:
        """The kernel's records (:mod:`dem.layout`) over this simulation's arrays (no copies:
        the kernel updates them in place)."""
        ctl = self.controller
        p = Particles(
            self.s,
            self.v,
            self.w,
            self.f,
            self.tq,
            self.f_prev,
            self.dv,
            self.radius,
            self.mass,
            self.inertia,
            self.fixed,
        )
        cell = Cell(self.H, self.L, self.sig, ctl.mask, ctl.target, ctl.gain, ctl.max_rate)
        walls = Walls(
            self.wall_n,
            self.wall_p,
            self.wall_v,
            self.wall_mode,
            self.wall_target,
            self.wall_gain,
            self.wall_maxvel,
            self.wall_f,
            self.wall_fric,
        )
        lists = Lists(
            tuple(ContactList(*self.nl[k], *self.h[k]) for k in (0, 1)),
            tuple(ContactList(*self.wl[k], *self.wh[k]) for k in (0, 1)),
            self.level,
            self.level_cut,
            float(self.skin),
            self.s_ref,
            self.H_ref,
            self.wall_p_ref,
        )
        (pf, pd), (wf, wd) = self.rec
        out = Output(self.en, self.info, pf, pd, wf, wd, self.tbuf)
        return p, cell, walls, lists, out

    def _prime(self):
        """Build the lists and evaluate forces at the current state (no time advance)."""
        while True:
            self._call(0, 1, True)
            st = int(self.info[Info.STATUS])
            if st in (Status.NL_OVERFLOW, Status.WALL_OVERFLOW):
                self._grow()
                continue
            break
        self.f_prev[:] = self.f  # no force history yet: extrapolate with a constant force

    # ------------------------------------------------------------------ control
    def set_velocity_gradient(self, L) -> None:
        """Impose the cell's velocity gradient ``L`` [1/s] (``dH/dt = L H``; a negative
        diagonal compresses). Axes under stress control keep their controller."""
        L = np.asarray(L, float)
        if L.shape != (self.dim, self.dim) or not np.all(np.isfinite(L)):
            raise ValueError(f"velocity gradient must be a finite {self.dim}x{self.dim} matrix")
        if not any(self.scene.domain.periodic_flags):
            raise ValueError("the cell is not periodic along any axis: nothing to deform")
        self.L[:] = L

    def set_stress_control(self, axis: int, target: float, gain: float, max_rate: float) -> None:
        """Hold ``sigma[axis, axis]`` at ``target`` [Pa, compression positive] by servo."""
        if not self.scene.domain.periodic_flags[axis]:
            raise ValueError(f"axis {axis} is not periodic: use a force-controlled wall")
        for name, val in (("gain", gain), ("max_rate", max_rate)):
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"{name} = {val!r}: must be > 0")
        c = self.controller
        c.mask[axis], c.target[axis], c.gain[axis], c.max_rate[axis] = 1, target, gain, max_rate

    def release_stress_control(self, axis: int | None = None) -> None:
        axes = range(self.dim) if axis is None else [axis]
        for a in axes:
            self.controller.mask[a] = 0

    def set_wall(self, k: int, *, velocity=None, target_force=None, gain=None, max_velocity=None):
        """Change wall ``k``: a prescribed ``velocity`` (vector) or a force servo."""
        if velocity is not None:
            self.wall_mode[k] = 1
            self.wall_v[k] = velocity
        if target_force is not None:
            self.wall_mode[k] = 2
            self.wall_target[k] = target_force
            if gain is not None:
                self.wall_gain[k] = gain
            if max_velocity is not None:
                self.wall_maxvel[k] = max_velocity

    # ------------------------------------------------------------------ running
    def run(
        self,
        steps: int,
        output=None,
        every: int | None = None,
        progress: bool = False,
        checkpoint: str | os.PathLike | None = None,
        checkpoint_every: int | None = None,
        callback=None,
        chunk: int = 1000,
    ) -> Simulation:
        """Advance ``steps`` time steps.

        Parameters
        ----------
        steps : int
        output : str, path or :class:`dem.io.TrajectoryWriter`, optional
            Write frames (contract 1) every ``every`` steps (and at the end).
        progress : bool
            Show a tqdm progress bar with ETA.
        checkpoint : path, optional
            Where the last good state is saved on a blow-up (and every ``checkpoint_every``
            steps, atomically). Default on blow-up: ``dem-blowup.npz`` in the working folder.
        callback : callable, optional
            ``callback(sim)`` between chunks (controllers, protocol logic).
        chunk : int
            Steps per compiled call between Python-side checks (default 1000).
        """
        from dem.io import TrajectoryWriter

        steps = int(steps)
        if steps < 0:
            raise ValueError(f"steps = {steps}: must be >= 0")
        if self.features.ENERGY:
            # the energy-growth check watches this run: what is held now, less the work done so
            # far, is its baseline (so a state set by hand between runs is not taken as growth)
            e = self.energies()
            held = e["kinetic"] + e["rotational"] + e["elastic"] + e["dissipated"]
            work = e["work_walls"] + e["work_cell"] + e["work_gravity"] + e["work_prescribed"]
            self.en[Energy.START] = held - work
        writer = None
        own_writer = False
        if output is not None:
            if isinstance(output, TrajectoryWriter):
                writer = output
            else:
                writer = TrajectoryWriter(output, self)
                own_writer = True
            if every is None:
                every = max(steps, 1)
            if self.step_count == 0 or not writer.frames:
                writer.write(self)
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=steps, unit="step", desc="DEM", smoothing=0.1)
        done = 0
        t0 = time.perf_counter()
        try:
            while done < steps:
                n = min(chunk, steps - done)
                if writer is not None:
                    n = min(n, every - (self.step_count % every))
                if checkpoint_every:
                    n = min(n, checkpoint_every - (self.step_count % checkpoint_every))
                # the last step of every run() is recorded too, so contacts() describes the
                # current state and not the last written frame (or nothing)
                record = done + n == steps or (
                    writer is not None and (self.step_count + n) % every == 0
                )
                # contacts are recorded at the end of every chunk, so contacts() is current
                self._advance(n, True, checkpoint)
                done += n
                if bar is not None:
                    bar.update(n)
                if record and writer is not None:
                    writer.write(self)
                if checkpoint_every and self.step_count % checkpoint_every == 0:
                    self.save_checkpoint(checkpoint or "dem-checkpoint.npz")
                if callback is not None:
                    callback(self)
            if writer is not None and steps and self.step_count % every != 0:
                writer.write(self)
        finally:
            if bar is not None:
                bar.close()
            if own_writer:
                writer.close()
            self.wall_time = time.perf_counter() - t0
        return self

    def _advance(self, n: int, record: bool, checkpoint):
        self._contacts_cache = None
        good = self.copy_state()
        steps_before = int(self.info[Info.STEPS])
        need = 0
        while True:
            done_before = int(self.info[Info.STEPS])
            ov = self._call(n - (done_before - steps_before), need, record)
            self.max_overlap_seen = max(self.max_overlap_seen, ov)
            st = int(self.info[Info.STATUS])
            if st in (Status.NL_OVERFLOW, Status.WALL_OVERFLOW):
                # the list overflowed before a step began: grow, rebuild, continue the chunk
                self._grow()
                need = 1
                continue
            break
        k = int(self.info[Info.STEPS]) - steps_before
        self.step_count += k
        self.time += k * self.dt
        if st in (Status.BLOWUP_NAN, Status.BLOWUP_OVERLAP, Status.BLOWUP_ENERGY):
            path = Path(checkpoint or "dem-blowup.npz")
            bad = self.copy_state()
            self.restore_state(good)
            self.save_checkpoint(path)
            self.restore_state(bad)
            raise BlowUpError(
                f"DEM run stopped at step {self.step_count} (t = {self.time:.6g} s): "
                f"{STATUS[st]} (largest overlap / radius = {ov:.3g}, max_overlap = "
                f"{self.scene.max_overlap}); dt = {self.dt:.4g} s, stability limit "
                f"{self.dt_limit:.4g} s. Last good state (step {good['step_count']}) saved "
                f"to {str(path)!r}",
                path,
            )
        self._tilt_remap()

    def _call_rebuild_only(self):
        """Rebuild the lists (history carried over) without touching forces or history."""
        while True:
            p, cell, walls, lists, out = self._records()
            ok = self.kernel.rebuild_only(p, cell, walls, lists, self.scene.reach, self.info)
            if ok:
                return
            self._grow()

    def _tilt_remap(self):
        """Keep a sheared periodic cell within tilt 1/2 (the Lees-Edwards flip LAMMPS makes).

        When cell vector b leans along the periodic cell vector a by more than half of it,
        ``t = h_a . h_b / |h_a|^2``, the lattice vector ``round(t) h_a`` is taken off ``h_b``: the
        same periodic lattice, a shorter cell. Reduced coordinates follow (``s_a += m s_b``),
        and so do the Verlet references, so the neighbour list (whose pairs and distances do
        not change) stays valid without a rebuild.
        """
        if not self.features.DEFORM:
            return
        d = self.dim
        per = self.scene.domain.periodic_flags
        changed = False
        for b in range(d):
            for a in range(d):
                if a == b or not per[a]:
                    continue
                ha = self.H[:, a]
                t = float(ha @ self.H[:, b]) / float(ha @ ha)
                m = round(t) if abs(t) > 0.5 else 0
                if m:
                    self.H[:, b] -= m * self.H[:, a]
                    self.s[:, a] += m * self.s[:, b]
                    self.H_ref[:, b] -= m * self.H_ref[:, a]
                    self.s_ref[:, a] += m * self.s_ref[:, b]
                    changed = True
        if changed:
            for a in range(d):
                if per[a]:
                    self.s[:, a] -= np.floor(self.s[:, a])
                    self.s_ref[:, a] -= np.floor(self.s_ref[:, a])

    # ------------------------------------------------------------------ state
    _STATE = (
        "s",
        "v",
        "w",
        "f",
        "f_prev",
        "tq",
        "H",
        "L",
        "wall_p",
        "wall_v",
        "wall_f",
        "en",
        "sig",
    )

    def copy_state(self) -> dict:
        st = {k: getattr(self, k).copy() for k in self._STATE}
        cur = int(self.info[Info.BUFFER])
        st["lists"] = self.current_lists()
        st["hist"] = tuple(a.copy() for a in self.h[cur])
        st["whist"] = tuple(a.copy() for a in self.wh[cur])
        st["step_count"] = self.step_count
        st["time"] = self.time
        st["controller"] = {
            k: getattr(self.controller, k).copy() for k in ("mask", "target", "gain", "max_rate")
        }
        st["wall_ctl"] = (
            self.wall_mode.copy(),
            self.wall_target.copy(),
            self.wall_gain.copy(),
            self.wall_maxvel.copy(),
        )
        return st

    def current_lists(self):
        cur = int(self.info[Info.BUFFER])
        return (
            self.nl[cur][0].copy(),
            self.nl[cur][1].copy(),
            self.wl[cur][0].copy(),
            self.wl[cur][1].copy(),
        )

    def restore_state(self, st: dict):
        for k in self._STATE:
            getattr(self, k)[...] = st[k]
        start, nbr, wstart, wi = st["lists"]
        npair = int(start[-1])
        if npair > self.cap or int(wstart[-1]) > self.wcap:
            self._alloc(max(self.cap, 2 * npair), max(self.wcap, 2 * int(wstart[-1])))
        self.info[Info.BUFFER] = 0
        self.nl[0][0][:] = start
        self.nl[0][1][: nbr.size] = nbr[: self.cap]
        for dst, src in zip(self.h[0], st["hist"], strict=True):
            dst[: src.shape[0]] = src[: dst.shape[0]]
        self.wl[0][0][:] = wstart
        self.wl[0][1][: min(wi.size, self.wcap)] = wi[: self.wcap]
        for dst, src in zip(self.wh[0], st["whist"], strict=True):
            dst[: src.shape[0]] = src[: dst.shape[0]]
        self.step_count = st["step_count"]
        self.time = st["time"]
        for k, val in st["controller"].items():
            getattr(self.controller, k)[:] = val
        self.wall_mode[:], self.wall_target[:], self.wall_gain[:], self.wall_maxvel[:] = st[
            "wall_ctl"
        ]

    # ------------------------------------------------------------------ observables
    def to_scene_order(self, a) -> np.ndarray:
        """Per-particle array ``a`` (internal order, first axis) in the scene's order."""
        a = np.asarray(a)
        out = np.empty_like(a)
        out[self.ids] = a
        return out

    def __repr__(self) -> str:
        """A few lines: the scene's, then the run's state (time, steps, dt, t_c, stress)."""
        lines = self.scene.summary_lines()
        lines[0] = "Simulation of a " + lines[0]
        sig = self.stress()
        unit = "Pa" if self.dim == 3 else "N/m"
        p = float(np.trace(sig)) / self.dim
        lines.append(
            f"  state: t = {self.time:.4g} s after {self.step_count} steps of dt = "
            f"{self.dt:.4g} s (t_c = {self.t_c:.4g} s), cell volume {self.volume:.4g} "
            f"{'m3' if self.dim == 3 else 'm2'}, pressure {p:.4g} {unit} (compression > 0)"
        )
        return "\n".join(lines)

    @property
    def positions(self) -> np.ndarray:
        """Real positions [m], wrapped into the cell."""
        return self.origin + self.s @ self.H.T

    @property
    def volume(self) -> float:
        """Cell volume [m^3] (area [m^2] in 2D)."""
        return float(abs(np.linalg.det(self.H)))

    def stress(self) -> np.ndarray:
        """Virial stress of the cell, kinetic + contact, compression positive [Pa; N/m in 2D].

        The same routine the stress controller uses: ``(sig + sum m v v) / V``.
        """
        kin = np.einsum("i,ia,ib->ab", self.mass, self.v, self.v)
        return (self.sig + kin) / self.volume

    def contact_stress(self) -> np.ndarray:
        return self.sig / self.volume

    def kinetic_energy(self) -> float:
        """Translational kinetic energy of the peculiar motion [J]."""
        return float(0.5 * np.sum(self.mass[:, None] * self.v**2))

    @property
    def list_builds(self) -> int:
        """Neighbour-list builds so far (the Verlet criterion's rebuilds, and the first)."""
        return int(self.info[Info.BUILDS])

    def contact_stiffness(self) -> dict:
        """The contact stiffnesses the engine uses [N/m]: ``normal`` (the linear law's k, or
        Luding's loading k1), ``unloading`` (Luding's k2max; the linear k otherwise) and
        ``tangential`` (the sliding spring's k_t as resolved, the default 2/7 of the normal
        one included; 0 without friction or with mu = 0). Hertz's normal stiffness depends
        on the overlap: ``normal`` and ``unloading`` are None then."""
        normal = self.features.NORMAL
        kn = None if normal == 1 else float(self.prm[P.KN])
        ku = {0: kn, 1: None, 2: float(self.prm[P.K2MAX])}[normal]
        # a friction spring with mu = 0 slides at once: it carries no force, no stiffness
        sticks = max(float(self.prm[P.MUS]), float(self.prm[P.MUD])) > 0.0
        kt = float(self.prm[P.KT]) if self.features.FRICTION and sticks else 0.0
        return {"normal": kn, "unloading": ku, "tangential": kt}

    def rotational_energy(self) -> float:
        return float(0.5 * np.sum(self.inertia[:, None] * self.w**2))

    def energies(self) -> dict:
        """Energy bookkeeping [J] (needs ``track_energy``): kinetic, rotational, elastic,
        dissipated, and the work of walls, cell deformation, gravity and prescribed particles."""
        if not self.features.ENERGY:
            raise RuntimeError("energy bookkeeping is off: set Scene(track_energy=True)")
        e = self.en
        return {
            "kinetic": self.kinetic_energy(),
            "rotational": self.rotational_energy(),
            "elastic": float(e[Energy.ELASTIC]),
            "dissipated": float(e[Energy.DISS]),
            "work_walls": float(e[Energy.WALL]),
            "work_cell": float(e[Energy.CELL]),
            "work_gravity": float(e[Energy.GRAV]),
            "work_prescribed": float(e[Energy.PRESC]),
        }

    def contacts(self) -> dict:
        """The contact network of the last recorded step (forces on i from j, branch i->j).

        Returns a dict of arrays: ``i``, ``j`` (j < 0: wall ``-1 - j``), ``force`` (C, d) [N],
        ``branch`` (C, d) [m] (for walls twice the vector centre -> contact point), ``overlap``
        (C,) [m], and the history arrays ``tangential_spring``, ``rolling_spring``,
        ``torsion_spring``, ``max_overlap`` where the scene uses them.
        """
        if self._contacts_cache is not None:
            return {k: v.copy() for k, v in self._contacts_cache.items()}
        (pf, pd), (wf, wd) = self.rec
        start, nbr, wstart, wi = self.current_lists()
        cur = int(self.info[Info.BUFFER])
        ht, hr, ho, hm = self.h[cur]
        wt, wr, wo, wm = self.wh[cur]
        npair = int(start[-1])
        rows = np.repeat(np.arange(self.N), np.diff(start))
        cols = nbr[:npair]
        fp = pf[:npair]
        active = (pd[:npair] > 0) | np.any(fp != 0, axis=1)
        i = rows[active]
        j = cols[active]
        x = self.positions
        ds = self.s[j] - self.s[i]
        for a, p in enumerate(self.scene.domain.periodic_flags):
            if p:
                ds[:, a] -= np.floor(ds[:, a] + 0.5)
        branch = ds @ self.H.T
        out = {
            "i": i,
            "j": j,
            "force": fp[active],
            "branch": branch,
            "overlap": pd[:npair][active],
        }
        hist = {
            "tangential_spring": (ht, wt, self.features.FRICTION),
            "rolling_spring": (hr, wr, self.features.ROLLING),
            "torsion_spring": (ho, wo, self.features.TORSION),
            "max_overlap": (hm, wm, self.features.NORMAL == 2),
        }
        nw = int(wstart[-1])
        if self.n_walls and nw:
            widx = np.repeat(np.arange(self.n_walls), np.diff(wstart))
            wpart = wi[:nw]
            wforce = wf[:nw]
            wact = (wd[:nw] > 0) | np.any(wforce != 0, axis=1)
            wp = wpart[wact]
            gap = (
                np.einsum("ka,ka->k", x[wp] - self.origin, self.wall_n[widx[wact]])
                - self.wall_p[widx[wact]]
            )
            out["i"] = np.concatenate([i, wp])
            out["j"] = np.concatenate([j, -1 - widx[wact]])
            out["force"] = np.concatenate([out["force"], wforce[wact]])
            out["branch"] = np.concatenate([branch, -2.0 * gap[:, None] * self.wall_n[widx[wact]]])
            out["overlap"] = np.concatenate([out["overlap"], wd[:nw][wact]])
            for k, (hp, hw, on) in hist.items():
                if on:
                    out[k] = np.concatenate([hp[:npair][active], hw[:nw][wact]])
        else:
            for k, (hp, _hw, on) in hist.items():
                if on:
                    out[k] = hp[:npair][active]
        return out

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, path: str | os.PathLike, extra: dict | None = None) -> Path:
        """Save everything needed to continue bit for bit (atomically: temp file + rename).

        Holds the state arrays, the contact list with all history, wall and cell controller
        state, energy accumulators, time and step, and the scene (as JSON); ``extra``: a
        JSON-able dict of the caller's own state (a protocol's servo, stage and series),
        stored as the entry ``extra`` (see ``dem.protocols.drivers.read_checkpoint_extra``).
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        st = self.copy_state()
        arrays = {k: st[k] for k in self._STATE}
        names = ("start", "nbr", "wstart", "wi")
        for n_, a in zip(names, st["lists"], strict=True):
            arrays["list_" + n_] = a
        for n_, a in zip(("ht", "hr", "ho", "hm"), st["hist"], strict=True):
            arrays["hist_" + n_] = a
        for n_, a in zip(("wt", "wr", "wo", "wm"), st["whist"], strict=True):
            arrays["whist_" + n_] = a
        for k, a in st["controller"].items():
            arrays["ctl_" + k] = a
        for n_, a in zip(("mode", "target", "gain", "maxvel"), st["wall_ctl"], strict=True):
            arrays["wallctl_" + n_] = a
        arrays["radius"] = self.radius
        arrays["mass"] = self.mass
        arrays["fixed"] = self.fixed
        arrays["origin"] = self.origin
        arrays["ids"] = self.ids
        for k, a in self.contacts().items():
            arrays["rec_" + k] = a
        meta = {
            "format": "micromacro-dem-checkpoint",
            "version": __version__,
            "scene": self.scene.to_dict(),
            "dt": self.dt,
            "time": self.time,
            "step_count": self.step_count,
            "fastmath": self.features.FASTMATH,
            "max_overlap_seen": self.max_overlap_seen,
            "energy_start": self.energy_start,
        }
        arrays["meta"] = np.array(json.dumps(meta))
        if extra is not None:
            arrays["extra"] = np.array(json.dumps(extra))
        with atomic_output(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        return path

    @classmethod
    def from_checkpoint(
        cls, path: str | os.PathLike, scene: Scene | None = None, threads: int = 1
    ) -> Simulation:
        """Continue a run from :meth:`save_checkpoint`; rebuilds the neighbour list (history
        carried over) before the first step, so the continuation equals the uninterrupted run."""
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(str(data["meta"]))
        if meta.get("format") != "micromacro-dem-checkpoint":
            raise ValueError(f"{str(path)!r} is not a DEM checkpoint")
        if scene is None:
            scene = scene_from_checkpoint_dict(meta["scene"], data)
        sim = cls(scene, dt=meta["dt"], fastmath=meta["fastmath"], threads=threads, sort=False)
        if "ids" in data:
            sim.ids = data["ids"]
        st = {k: data[k] for k in cls._STATE}
        st["lists"] = tuple(data["list_" + n] for n in ("start", "nbr", "wstart", "wi"))
        st["hist"] = tuple(data["hist_" + n] for n in ("ht", "hr", "ho", "hm"))
        st["whist"] = tuple(data["whist_" + n] for n in ("wt", "wr", "wo", "wm"))
        st["controller"] = {k: data["ctl_" + k] for k in ("mask", "target", "gain", "max_rate")}
        st["wall_ctl"] = tuple(data["wallctl_" + n] for n in ("mode", "target", "gain", "maxvel"))
        st["step_count"] = meta["step_count"]
        st["time"] = meta["time"]
        sim.restore_state(st)
        sim.max_overlap_seen = meta.get("max_overlap_seen", 0.0)
        sim._call_rebuild_only()
        rec = {k[4:]: v for k, v in data.items() if k.startswith("rec_")}
        if rec:
            sim._contacts_cache = rec
        sim.energy_start = meta.get("energy_start", sim.energy_start)
        return sim


def scene_from_checkpoint_dict(d: dict, arrays: dict) -> Scene:
    """Rebuild the scene recorded in a checkpoint (particle data from the arrays)."""

    def drop_none(x):
        if isinstance(x, dict):
            return {k: drop_none(v) for k, v in x.items() if v is not None}
        return x

    d = drop_none(dict(d))
    d.pop("meta", None)
    d["particles"] = {
        "radius": arrays["radius"],
        "position": arrays["origin"] + arrays["s"] @ arrays["H"].T,
        "mass": arrays["mass"],
        "fixed": arrays["fixed"].astype(bool),
    }
    for w in d.get("walls", []):
        if w.get("max_velocity") == "inf":
            w["max_velocity"] = math.inf
    d["domain"] = {k: v for k, v in d["domain"].items()}
    # the checkpoint's own H replaces the initial cell
    H = arrays["H"]
    d["domain"] = {
        "lo": d["domain"]["lo"],
        "cell": H.tolist(),
        "periodic": d["domain"].get("periodic"),
    }
    try:
        return Scene.from_dict(d)
    except SceneError as e:
        raise SceneError(f"checkpoint scene: {e}") from e
