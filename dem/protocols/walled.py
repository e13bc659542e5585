"""``type = "walled_biaxial"``: the lecture notes' biaxial box between planar walls."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from dem.protocols import build
from dem.protocols.config import Protocol
from dem.protocols.drivers import (
    PEAK_STRAIN_WINDOW,
    Driver,
    asin_degrees,
    particle_volumes,
    peak_of_curve,
    peak_results,
    recorder_state,
    register,
    restore_recorder,
    stress_error,
)
from dem.scene import Domain, Wall
from dem.simulation import Simulation
from dem.timeseries import Recorder


@dataclass(frozen=True)
class WalledBiaxial(Protocol):
    """The notes' walled biaxial box: 2d planar walls, the top wall strain controlled by
    ``z(t) = z_f + (z0 - z_f)/2 (1 + cos w t)`` with ``z_f = z0 (1 - strain)`` over half a
    period (``w t = pi``), the side walls stress controlled at the scene pressure (force
    servos); the period follows from the target inertial number at the peak strain rate
    ``(z0 - z_f) w / (2 z0)``, which is the periodic biaxial test's axial rate.

    The sample is prepared as the periodic one: compressed in a periodic cell (at mu = 0
    with ``friction_off_while_compressing``), cut by the walls, compressed back to the
    pressure in the box still at the preparation friction, then relaxed with friction on;
    its core then has the periodic sample's volume fraction (``core_volume_fraction``,
    ``boundary_layer_volume_fraction`` in the attrs). The walls are frictionless by default
    (``wall_friction = false``: the normal law alone, so the walls carry principal stresses
    and their force per area is the box's stress); ``wall_friction = true`` gives them the
    particles' law, friction included. The time series carries the wall stresses, the core
    stress and the wall friction mobilisation (see ``docs/element-tests.md``)."""

    type: str = "walled_biaxial"
    strain: float = 0.1
    wall_friction: bool = False


class _WallBox:
    """Force servos and measurements of the walled box. Wall ``2a`` is the low face of axis
    a (fixed, normal +e_a), wall ``2a + 1`` the high face (normal -e_a).

    Servo: the engine moves a force-controlled wall at ``gain (target - F)``, F the push of
    the particles [N; N/m in 2D]; with ``gain = L_a / (M A_a tau)`` (M <= k2 / d^(d-2) bounds
    the modulus, as for the cell servo) the stress error relaxes in at least ``tau =
    max(servo_tau, n / pi) t_c``, n the number of particles across the box (a wall moves
    only the particles at it: the lag must exceed the time a stress change needs to cross
    the box, ``(n / pi) t_c``); while the walls close the gaps of the cut faces
    (:meth:`relax`) in ``max(servo_tau, n) t_c``. On top, the integral of the error,
    ``target = p A_a + b``, ``db/dt = (p A_a - F) / tau_i`` with ``tau_i = 5 tau``, removes the
    lag of the proportional loop.
    """

    def __init__(self, driver, sim):
        spec = driver.spec
        self.p = spec.pressure
        self.relax_ratio = spec.relax_ratio
        self.d = sim.dim
        self.M = spec.k2 / spec.mean_diameter ** (self.d - 2)
        # a wall pushes only the particles at it, so its servo must be slower than the time a
        # stress change needs to cross the box: one way L / c = (n / pi) t_c for n particles
        # across (c = pi d / t_c on a chain of contacts): tau = max(servo_tau, n / pi) t_c in
        # the test (faster, at N = 3200 the side walls overshot until the energy check
        # stopped the run); while the walls close the gaps of the cut faces, max(servo_tau, n)
        n_across = float(np.max(self.edges(sim))) / spec.mean_diameter
        self.tau_test = max(driver.prot.servo_tau, n_across / math.pi) * sim.t_c
        self.tau_close = max(driver.prot.servo_tau, n_across) * sim.t_c
        self.tau = self.tau_test
        self.tau_i = 5.0 * self.tau
        self.v_test = driver.max_rate() * float(np.max(self.edges(sim)))
        # a wall that hits a particle at speed v overlaps it by v t_c / pi (linear contact,
        # the wall infinitely massive): while the walls close the gaps of the cut faces they
        # move at most at the speed whose overlap is the static one at p, p d^(d-1) / k2 (the
        # preparation's wall speed grows with the box; at N = 3200 it hit by 2.7 % of a radius
        # and the energy check stopped the run)
        dm = spec.mean_diameter
        self.v_close = math.pi * spec.pressure * dm ** (self.d - 1) / spec.k2 / sim.t_c
        self.vmax = self.v_test
        self.bias = np.zeros(self.d)
        self.t_last = sim.time
        self.margin = 2.0 * spec.mean_diameter

    _STATE = (
        "p", "relax_ratio", "d", "M", "tau_test", "tau_close", "tau", "tau_i", "v_test",
        "v_close", "vmax", "bias", "t_last", "margin",
    )  # fmt: skip

    def state(self) -> dict:
        """The servos' gains, limits and integrals (for a checkpoint)."""
        return {k: getattr(self, k) for k in self._STATE}

    @classmethod
    def restored(cls, st: dict):
        """The box of a :meth:`state` (the gains were fixed by the box it was taken from,
        not by the restored simulation's edges)."""
        box = cls.__new__(cls)
        for k in cls._STATE:
            setattr(box, k, st[k])
        box.bias = np.array(st["bias"], float)
        return box

    @staticmethod
    def lo(s):
        """Positions [m] of the low walls (one per axis)."""
        return s.wall_p[0::2] + s.wall_n[0::2] @ s.origin

    @staticmethod
    def hi(s):
        """Positions [m] of the high walls."""
        return -(s.wall_p[1::2] + s.wall_n[1::2] @ s.origin)

    def edges(self, s):
        """Edge lengths [m] of the box between the walls."""
        return self.hi(s) - self.lo(s)

    @staticmethod
    def push(s, a):
        """Normal force [N; N/m in 2D] of the particles on the high wall of axis a."""
        return float(-s.wall_f[2 * a + 1] @ s.wall_n[2 * a + 1])

    def servo(self, s, axes, integrate=True):
        """Set the force servos of the high walls of ``axes`` (target ``p A_a``)."""
        e = self.edges(s)
        dt = s.time - self.t_last
        self.t_last = s.time
        for a in axes:
            area = float(np.prod(np.delete(e, a)))
            if integrate:
                self.bias[a] += (self.p * area - self.push(s, a)) * dt / self.tau_i
                lim = self.p * area  # anti-windup
                self.bias[a] = min(max(self.bias[a], -lim), lim)
            s.set_wall(
                2 * a + 1,
                target_force=self.p * area + self.bias[a],
                gain=e[a] / (self.M * area * self.tau),
                max_velocity=self.vmax,
            )

    def stresses(self, s) -> dict:
        """Boundary stress, wall normal stresses and the wall friction mobilisation."""
        d = self.d
        e = self.edges(s)
        c = s.contacts()
        w = c["j"] < 0
        f = c["force"][w]
        xc = s.positions[c["i"][w]] + 0.5 * c["branch"][w]
        sw = -np.einsum("ca,cb->ab", f, xc) / float(np.prod(e))
        fa = np.zeros((d, d))
        for a in range(d):
            fa[a, a] = self.push(s, a) / float(np.prod(np.delete(e, a)))
        nw = s.wall_n[-1 - c["j"][w]]
        fn = np.einsum("ca,ca->c", f, nw)
        ft = np.linalg.norm(f - fn[:, None] * nw, axis=1)
        ratio = float(ft.sum() / fn.sum()) if fn.sum() > 0 else float("nan")
        return {
            "wall_stress": 0.5 * (sw + sw.T),
            "wall_normal_stress": fa,
            "wall_tangential_ratio": ratio,
            "core_stress": self.core_stress(s, c),
        }

    def core_stress(self, s, c=None):
        """Virial stress [Pa; N/m in 2D] of the core, the region farther than
        ``core_margin`` mean diameters from every wall: ``-(1/V_c) sum f (x) l`` over the
        particle-particle contacts whose contact point lies in the core, plus ``(1/V_c) sum
        m v (x) v`` over the particles whose centre does (compression positive)."""
        c = s.contacts() if c is None else c
        lo = self.lo(s) + self.margin
        hi = self.hi(s) - self.margin
        if np.any(hi - lo < self.margin):  # a core narrower than two diameters: none
            return np.full((self.d, self.d), np.nan)
        pp = c["j"] >= 0
        i, j = c["i"][pp], c["j"][pp]
        ri, rj = s.radius[i], s.radius[j]
        xc = s.positions[i] + (ri / (ri + rj))[:, None] * c["branch"][pp]
        inside = np.all((xc > lo) & (xc < hi), axis=1)
        sig = -np.einsum("ca,cb->ab", c["force"][pp][inside], c["branch"][pp][inside])
        xin = np.all((s.positions > lo) & (s.positions < hi), axis=1)
        sig += np.einsum("i,ia,ib->ab", s.mass[xin], s.v[xin], s.v[xin])
        sig /= float(np.prod(hi - lo))
        return 0.5 * (sig + sig.T)

    def relax(self, s, what, chunk=200, check=1000, max_checks=400, control=None, at=None):
        """All high walls servo to the pressure until every wall stress is within 1 % of p
        and translational kinetic / elastic energy is below ``relax_ratio``, at three
        successive checks (a rattler's spin between walls is not damped, so it is left out);
        the walls move at most at ``v_close`` meanwhile.

        ``control(s, where)``: called after every chunk with ``where`` the loop's state
        (the check running, the checks passed, the step the check ends at: for a
        checkpoint); ``at``: such a state to continue from (the box's own state, and the
        walls', already the checkpoint's).
        """
        d = self.d
        if at is None:
            self.vmax = min(self.v_test, self.v_close)
            self.tau = self.tau_close
            self.tau_i = 5.0 * self.tau
            self.servo(s, range(d), integrate=False)
            first, ok, stop = 0, 0, None
        else:
            first, ok, stop = int(at["check"]), int(at["ok"]), int(at["stop"])

        def cb(t):
            self.servo(t, range(d))
            if control is not None:
                control(t, where)

        for i in range(first, max_checks):
            stop = s.step_count + check if stop is None else stop
            where = {"check": i, "ok": ok, "stop": stop}
            s.run(stop - s.step_count, callback=cb, chunk=chunk)
            stop = None
            fa = np.diag(self.stresses(s)["wall_normal_stress"])
            ek = s.kinetic_energy()
            eel = s.energies()["elastic"]
            good = np.all(np.abs(fa / self.p - 1) < 0.01) and ek < self.relax_ratio * eel
            ok = ok + 1 if good else 0
            if ok == 3:
                self.vmax, self.tau = self.v_test, self.tau_test
                self.tau_i = 5.0 * self.tau
                return
        raise RuntimeError(
            f"{what} failed in {max_checks * check} steps: wall stresses {fa.tolist()} "
            f"(target {self.p:.4g}), E_kin/E_el = {ek / max(eel, 1e-300):.3g} "
            f"(target < {self.relax_ratio})"
        )


def layer_volume_fractions(sim, lo, hi, d_mean, cells_per_diameter=None) -> dict:
    """Volume (2D: area) fractions of the walled box: of the whole box, of the boundary layer
    within one mean diameter of a wall, and of the core farther than two diameters from
    every wall, from the particles' overlap with a grid of ``cells_per_diameter`` cells per
    mean diameter (default 16 in 2D, 8 in 3D; the error is a fraction of a cell per
    particle surface). ``lo``/``hi`` the wall positions (d,) [m]. The core is NaN when it
    would be narrower than two diameters (edges below six)."""
    x = np.asarray(sim.positions, float)
    r = np.asarray(sim.radius, float)
    d = x.shape[1]
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = cells_per_diameter or (16 if d == 2 else 8)
    n = np.maximum(1, np.ceil((hi - lo) / (d_mean / m)).astype(int))
    h = (hi - lo) / n
    axes = [lo[a] + (np.arange(n[a]) + 0.5) * h[a] for a in range(d)]
    occ = np.zeros(tuple(n), bool)
    for xi, ri in zip(x, r, strict=True):
        sl, dist2 = [], 0.0
        for a in range(d):
            k0 = max(0, int(math.floor((xi[a] - ri - lo[a]) / h[a])))
            k1 = min(n[a], int(math.ceil((xi[a] + ri - lo[a]) / h[a])) + 1)
            sl.append(slice(k0, k1))
            c = axes[a][k0:k1] - xi[a]
            dist2 = np.add.outer(dist2, c**2) if a else c**2
        occ[tuple(sl)] |= dist2 < ri * ri
    wall_dist = np.full(tuple(n), np.inf)
    for a in range(d):
        da = np.minimum(axes[a] - lo[a], hi[a] - axes[a])
        shape = [1] * d
        shape[a] = n[a]
        wall_dist = np.minimum(wall_dist, da.reshape(shape))
    layer = wall_dist < d_mean
    core = wall_dist > 2.0 * d_mean
    if np.any(hi - lo < 6.0 * d_mean):  # a core narrower than two diameters: none
        core[...] = False
    return {
        "box": float(occ.mean()),
        "layer": float(occ[layer].mean()) if layer.any() else float("nan"),
        "core": float(occ[core].mean()) if core.any() else float("nan"),
    }


@register
class WalledBiaxialDriver(Driver):
    """The walled box: prepared as the periodic sample (:meth:`start`), then the top wall on
    the cosine law with the side walls stress controlled (:meth:`drive`)."""

    config = WalledBiaxial

    def start(self):
        """The walled sample (:meth:`prepare_walled`): ``(ws, box)``."""
        return self.prepare_walled()

    checkpointable = True
    preparation_phases = ("prepare", "box")

    def drive(self, sample):
        """The test on the walled sample; returns ``(ws, rec)``."""
        return self.walled_biaxial(*sample)

    def sample_checkpoint(self, sample):
        """The walled simulation, and its box's servo state."""
        ws, box = sample
        return ws, {"box": box.state()}

    def restored_sample(self, sim):
        """``(ws, box)`` of a checkpoint (the box's servo state is the checkpoint's)."""
        return sim, _WallBox.restored(self.resumed["box"])

    def _domain(self, ws):
        """The domain of ``ws``'s scene as the run made it (the scene of a simulation
        restored from a checkpoint has the checkpoint's cell instead)."""
        if self._restored is None or self._restored[0] is not ws:
            return ws.scene.domain

        def tup(v):
            return tuple(tup(x) for x in v) if isinstance(v, list) else v

        made = json.loads(self._restored[1])["domain"]
        return Domain(**{k: tup(v) for k, v in made.items()})

    def prepare_walled(self):
        """The walled sample, prepared as the periodic one: the periodic preparation at
        mu = 0 (with ``friction_off_while_compressing``), the periodic images cut by 2d planar
        walls at the outermost particle surfaces, the box compressed back to the scene
        pressure by the high walls' force servos and relaxed still at mu = 0 (the gaps the
        cut leaves at the faces fill as in the periodic compression); then friction is
        switched on and the box relaxed again at the pressure. Returns ``(ws, box)``: the
        walled simulation and its :class:`_WallBox`.

        Re-compressing the cut box with friction on (as before) jammed the gaps in: the box
        volume fraction was 0.775 against 0.842 of the periodic sample (N = 200, 2D), and its
        peak friction angle 18.6 deg against 29.8 deg.
        """
        spec = self.spec
        wall_friction = self.prot.wall_friction
        at = self.resumed_state("box")  # resumed in one of the box's relaxations
        stage = 0

        def control(s, where):
            state = lambda: {"stage": stage, "box": box.state(), **where}  # noqa: E731
            self.maybe_checkpoint(s, "box", state)

        if at is None:
            sim, _ = self.prepare(friction=False)
            self.info["periodic_volume_fraction"] = self.info["prepared_volume_fraction"]
            scene, _, _ = build.walled_box_scene(sim, wall_friction)
            ws = Simulation(scene, dt=sim.dt)
            ws.time = sim.time
            box = _WallBox(self, ws)
        else:
            ws, box = self._resumed_sim, _WallBox.restored(at["box"])
            self._open_traj(ws)  # the periodic preparation's, continued (replaced below)
        switch = spec.friction_off_while_compressing and spec.mu > 0
        if at is None or at["stage"] == 0:
            what = "walled box: re-compression to the confining pressure"
            box.relax(ws, what, control=control, at=at)
            self.info["preparation_steps"] += int(ws.step_count)
            if switch:
                walls = tuple(
                    Wall(
                        normal=tuple(float(c) for c in ws.wall_n[k]),
                        position=float(ws.wall_p[k] + ws.wall_n[k] @ ws.origin),
                        friction=wall_friction,
                    )
                    for k in range(ws.n_walls)
                )
                sc = build.rebuild(
                    ws, contact=build.contact_law(spec), walls=walls, domain=self._domain(ws)
                )
                ws2 = Simulation(sc, dt=ws.dt)
                ws2.time = ws.time
                ws = ws2
                box.t_last = ws.time
            at = None  # the relaxation with friction on starts anew
        stage = 1
        if switch:
            box.relax(ws, "walled box: relaxation with friction on", control=control, at=at)
            self.info["preparation_steps"] += int(ws.step_count)
        if self.traj is not None:  # the trajectory is the box's (its walls, its frames)
            self.traj.close()
            self.traj = None
            self._open_traj(ws)
        lay = layer_volume_fractions(ws, box.lo(ws), box.hi(ws), spec.mean_diameter)
        self.info["prepared_volume_fraction"] = float(
            np.sum(particle_volumes(ws)) / np.prod(box.edges(ws))
        )
        self.info["grid_volume_fraction"] = lay["box"]  # the estimator of core and layer
        self.info["core_volume_fraction"] = lay["core"]
        self.info["boundary_layer_volume_fraction"] = lay["layer"]
        self.info["prepared_pressure"] = float(
            np.mean(np.diag(box.stresses(ws)["wall_normal_stress"]))
        )
        return ws, box

    def walled_biaxial(self, ws, box):
        """The notes' walled biaxial box (see :class:`WalledBiaxial`) on the sample of
        :meth:`prepare_walled`: the top wall follows the cosine law, the side walls hold the
        scene pressure (force servos on the wall push, with the integral term of
        :class:`Servo`)."""
        prot, spec, d = self.prot, self.spec, self.d
        ax = d - 1
        units = "Pa" if d == 3 else "N m-1"
        extra_def = {
            "wall_stress": (
                units,
                "boundary stress -(1/V) sum over wall contacts of f (x) x_c (compression positive)",
            ),
            "wall_normal_stress": (units, "normal wall force over wall area F_a / A_a (diagonal)"),
            "wall_tangential_ratio": (
                "1",
                "sum of |tangential| over sum of normal wall contact forces",
            ),
            "core_stress": (
                units,
                "virial stress of the core (farther than 2 mean diameters from every wall)",
            ),
        }
        rec = Recorder(ws, box=box.edges, density=spec.density, extra=extra_def)
        resumed = self.resumed_state("walled")  # continuing from a checkpoint of the test
        if resumed is None:
            rec.observe(ws, **box.stresses(ws))
            z0, t0, zlow = float(box.edges(ws)[ax]), ws.time, float(box.lo(ws)[ax])
        else:
            restore_recorder(rec, resumed["recorder"])
            z0, t0, zlow = (float(resumed[k]) for k in ("z0", "t0", "zlow"))
        zf = z0 * (1.0 - prot.strain)
        r = self._axial_rate()
        omega = 2.0 * r / prot.strain  # peak strain rate (z0 - z_f) w / (2 z0) = r
        t_end = math.pi / omega
        wchunk = 100

        def z(t):
            return zf + 0.5 * (z0 - zf) * (1.0 + math.cos(omega * min(t, t_end)))

        total = t_end / ws.dt
        end = ws.step_count + int(total) if resumed is None else int(resumed["end"])

        def state():
            return {
                "box": box.state(),
                "recorder": recorder_state(rec),
                **{"z0": z0, "t0": t0, "zlow": zlow, "end": end},
            }

        def follow(s):
            box.servo(s, range(d - 1))
            t_next = s.time - t0 + wchunk * s.dt
            vel = np.zeros(d)
            vel[ax] = (zlow + z(t_next) - box.hi(s)[ax]) / (wchunk * s.dt)
            s.set_wall(2 * ax + 1, velocity=vel)

        def control(s):
            follow(s)
            self.maybe_checkpoint(s, "walled", state)

        if resumed is None:  # (resumed: the checkpoint holds the walls follow set)
            follow(ws)
        with self.progress_bar(total, ws) as bar:
            self.run_steps(
                ws,
                end - ws.step_count,
                rec,
                total / prot.outputs,
                callback=control,
                chunk=wchunk,
                bar=bar,
                extra=box.stresses,
            )
        self.info["omega"] = omega
        self.info["strain_rate_driving"] = r
        return ws, rec

    @classmethod
    def results(cls, ds, cfg, late):
        """The side walls' servo error (on F/A), the friction angles of the virial stress,
        then the same peak angle from the wall forces alone and from the core stress, and
        the largest wall friction mobilisation."""
        d = cfg.scene.dimension
        wn = ds["wall_normal_stress"].values  # the wall servo holds F/A
        held = np.concatenate([wn[late, a, a] for a in range(d - 1)])
        out = {**stress_error(held, cfg.scene.pressure), **peak_results(ds)}
        s_ax, s_lat = wn[:, d - 1, d - 1], wn[:, 0, 0]
        ratio_w = (s_ax - s_lat) / (s_ax + s_lat)
        e_D = ds["deviatoric_strain"].values
        out["friction_angle_peak_walls_deg"] = asin_degrees(
            peak_of_curve(e_D, ratio_w, PEAK_STRAIN_WINDOW)[0]
        )
        cs = ds["core_stress"].values
        ok = np.all(np.isfinite(cs), axis=(1, 2))
        ratio_c = np.full(e_D.size, np.nan)  # NaN samples are skipped by the peak rule
        if ok.any():
            ev = np.linalg.eigvalsh(cs[ok])
            ratio_c[ok] = (ev[:, -1] - ev[:, 0]) / (ev[:, -1] + ev[:, 0])
        out["friction_angle_peak_core_deg"] = asin_degrees(
            peak_of_curve(e_D, ratio_c, PEAK_STRAIN_WINDOW)[0]
        )
        out["wall_tangential_ratio_max"] = float(np.nanmax(ds["wall_tangential_ratio"].values))
        return out
