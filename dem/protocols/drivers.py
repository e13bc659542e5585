"""Element-test drivers on the DEM engine: short protocol logic between compiled chunks.

Every driver samples the contract-2 time series with :class:`dem.timeseries.Recorder` at the
end of equally spaced chunks (the engine records its contact network at those steps) and,
on request, writes a contract-1 trajectory.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from contracts.peak import PEAK_STRAIN_WINDOW, peak_of_curve
from dem import __version__
from dem.io import TrajectoryWriter
from dem.protocols import build
from dem.protocols.config import (
    Biaxial,
    Config,
    Cyclic,
    Deviatoric,
    Isobaric,
    Isotropic,
    Prepare,
    ProtocolError,
    SimpleShear,
    Tension,
    Uniaxial,
    WalledBiaxial,
    parse,
)
from dem.scene import Wall
from dem.simulation import Simulation
from dem.timeseries import Recorder


class _Sampler(TrajectoryWriter):
    """Hands the engine's recording points to a Recorder (and, every ``traj_every`` samples,
    to a real trajectory writer). Passed as ``output`` to ``Simulation.run``, it makes the
    engine record its contact network at the sampling steps."""

    def __init__(self, recorder, extra=None, traj=None, traj_every=1):  # noqa: D107
        self.recorder = recorder
        self.extra = extra
        self.traj = traj
        self.traj_every = traj_every
        self.frames = 1
        self.last_step = None

    def write(self, sim):
        if sim.step_count == self.last_step:
            return
        self.last_step = sim.step_count
        self.recorder.observe(sim, **(self.extra(sim) if self.extra else {}))
        if self.traj is not None and (len(self.recorder.rows) - 1) % self.traj_every == 0:
            self.traj.write(sim)

    def close(self):
        return None


class _Bar:
    def __init__(self, total, desc, enabled):
        self.bar = None
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=int(total), unit="step", desc=desc, smoothing=0.1)
        self.last = None

    def __call__(self, sim):
        if self.bar is not None:
            if self.last is None:
                self.last = sim.step_count
            self.bar.update(sim.step_count - self.last)
            self.last = sim.step_count

    def start(self, sim):
        self.last = sim.step_count

    def close(self):
        if self.bar is not None:
            self.bar.close()


class Servo:
    """Proportional-integral stress control of cell axes on top of the engine's servo.

    The engine's servo is proportional, ``L_aa = -g (target_eff - sigma_aa)`` every step; a
    proportional servo that must strain the cell at a rate ``r`` lags by ``r / g`` in stress.
    Between chunks this outer loop integrates the error into the engine's target,
    ``target_eff = target + b``, ``db/dt = (target - sigma_aa) / tau_i``, which removes the lag
    (``tau_i`` = 5 servo response times: slower than the inner loop, so the loops do not fight).
    ``targets(sim)`` gives the wanted stresses of ``axes`` (e.g. the isobaric condition).
    """

    def __init__(self, sim, axes, targets, gain, max_rate, tau_i):
        self.axes = list(axes)
        self.targets = targets
        self.gain, self.max_rate, self.tau_i = gain, max_rate, tau_i
        self.bias = np.zeros(sim.dim)
        self.t = sim.time
        self.apply(sim, update=False)

    def apply(self, sim, update=True):
        want = self.targets(sim)
        sig = sim.stress()
        dt = sim.time - self.t
        self.t = sim.time
        for k, a in enumerate(self.axes):
            if update:
                # anti-windup: the integral stays within +-|target|
                b = self.bias[a] + (want[k] - sig[a, a]) * dt / self.tau_i
                lim = abs(want[k])
                self.bias[a] = min(max(b, -lim), lim)
            sim.set_stress_control(a, want[k] + self.bias[a], self.gain, self.max_rate)

    __call__ = apply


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

    def relax(self, s, what, chunk=200, check=1000, max_checks=400):
        """All high walls servo to the pressure until every wall stress is within 1 % of p
        and translational kinetic / elastic energy is below ``relax_ratio``, at three
        successive checks (a rattler's spin between walls is not damped, so it is left out);
        the walls move at most at ``v_close`` meanwhile.
        """
        d = self.d
        self.vmax = min(self.v_test, self.v_close)
        self.tau = self.tau_close
        self.tau_i = 5.0 * self.tau
        self.servo(s, range(d), integrate=False)
        ok = 0
        for _ in range(max_checks):
            s.run(check, callback=lambda t: self.servo(t, range(d)), chunk=chunk)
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


class Driver:
    """Runs one :class:`Config`: preparation, then the protocol; builds the dataset."""

    def __init__(self, cfg: Config, out_dir=None, progress: bool = False):
        self.cfg = cfg
        self.spec = cfg.scene
        self.prot = cfg.protocol
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.progress = progress
        self.d = self.spec.dimension
        self.rate = (
            self.prot.strain_rate
            if self.prot.strain_rate is not None
            else build.strain_rate(self.spec, self.prot.inertial_number)
        )
        self.traj = None
        self.info: dict = {}
        if self.prot.trajectory and self.out_dir is None:
            raise ProtocolError("protocol.trajectory = true needs an output folder (out_dir)")

    # ----------------------------------------------------------------- helpers
    def gain(self, sim) -> float:
        return build.servo_gain(self.spec, sim.t_c, self.prot.servo_tau)

    def max_rate(self) -> float:
        """Per-axis rate limit of the servos: the preparation rate, and at least 10x the test
        rate (so a servo can follow the test)."""
        prep = build.strain_rate(self.spec, self.spec.prepare_inertial_number)
        return max(prep / math.sqrt(2 * self.d), 10 * self.rate)

    def _sampler(self, rec, extra=None):
        return _Sampler(rec, extra, self.traj, self.prot.trajectory_every)

    def _open_traj(self, sim):
        if self.prot.trajectory and self.traj is None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self.traj = TrajectoryWriter(self.out_dir / "trajectory.nc", sim)

    def run_steps(self, sim, steps, rec, every, callback=None, chunk=None, bar=None, extra=None):
        """Advance ``steps``, sampling every ``every`` steps, ``callback`` between chunks."""
        steps = int(steps)
        if steps <= 0:
            return
        every = max(1, int(every))
        out = self._sampler(rec, extra)

        def cb(s):
            if bar is not None:
                bar(s)
            if callback is not None:
                callback(s)

        sim.run(steps, output=out, every=every, callback=cb, chunk=int(chunk or min(every, 1000)))

    # ----------------------------------------------------------------- preparation
    def prepare(self, rec_prep: bool = False, friction: bool = True):
        """Gas -> isotropic servo compression to the scene pressure -> relaxation.

        With ``friction_off_while_compressing`` the compression runs at mu = 0, friction is
        switched on and the sample relaxed again (``friction = False`` stops before that: the
        walled box switches friction on itself). Returns ``(sim, recorder or None)``.
        """
        spec = self.spec
        mu0 = 0.0 if spec.friction_off_while_compressing else None
        sim = Simulation(build.gas_scene(spec, mu=mu0))
        self._open_traj(sim)
        rec = Recorder(sim, density=spec.density) if rec_prep else None
        if rec is not None:
            rec.observe(sim)
        self._compress_to_pressure(sim, rec)
        if friction and spec.friction_off_while_compressing and spec.mu > 0:
            sim2 = Simulation(build.rebuild(sim, contact=build.contact_law(spec)), dt=sim.dt)
            sim2.time = sim.time
            if rec is not None:
                rec_new = Recorder(sim2, density=spec.density)
                rec_new.rows, rec_new.H0 = rec.rows, rec.H0
                rec_new.diss0 = rec.diss0 - sim.energies()["dissipated"]
                rec = rec_new
            sim = sim2
            self._compress_to_pressure(sim, rec)
        return sim, rec

    def servo(self, sim, axes, targets):
        """A :class:`Servo` on ``axes`` with this protocol's gains."""
        g = self.gain(sim)
        tau_i = 5.0 * self.prot.servo_tau * sim.t_c
        return Servo(sim, axes, targets, g, self.max_rate(), tau_i)

    def _compress_to_pressure(self, sim, rec):
        """Strain-controlled compression at the preparation rate until the pressure reaches
        the target, then the servo holds it until the sample is relaxed (|p/p0 - 1| < 1 % and
        E_kin/E_el < relax_ratio over three successive checks)."""
        spec = self.spec
        d = self.d
        chunk = 200
        every = 5 * chunk
        rv = self.max_rate() * d
        sim.set_velocity_gradient(-rv * np.eye(d) / d)
        max_steps = int(10 * math.log(0.95 / 0.05) / (rv * sim.dt) + 2e5)
        bar = _Bar(max_steps, "prepare", self.progress)
        bar.start(sim)

        def step(n=every):
            if rec is not None:
                self.run_steps(sim, n, rec, n, chunk=chunk, bar=bar, callback=cb)
            else:
                sim.run(n, callback=lambda s: (bar(s), cb(s)), chunk=chunk)

        cb = lambda s: None  # noqa: E731
        try:
            # at the full rate only while loose: the pressure is checked every chunk, and the
            # servo takes over at half the target (near jamming the pressure rises so steeply
            # that a block of full-rate steps overshoots to overlaps of many percent)
            while np.trace(sim.stress()) / d < 0.5 * spec.pressure:
                step(chunk)
                if sim.step_count > max_steps:
                    raise RuntimeError(
                        f"preparation: pressure {np.trace(sim.stress()) / d:.4g} still below "
                        f"{spec.pressure:.4g} after {sim.step_count} steps"
                    )
            sim.set_velocity_gradient(np.zeros((d, d)))
            p0 = spec.pressure
            cb = self.servo(sim, range(d), lambda s: np.full(d, p0))
            ok = 0
            while ok < 3:
                step()
                p = np.trace(sim.stress()) / d
                ek = sim.kinetic_energy() + sim.rotational_energy()
                eel = sim.energies()["elastic"]
                good = abs(p / p0 - 1) < 0.01 and eel > 0 and ek < spec.relax_ratio * eel
                ok = ok + 1 if good else 0
                if sim.step_count > max_steps:
                    raise RuntimeError(
                        f"preparation did not relax in {sim.step_count} steps: p = {p:.4g} "
                        f"(target {p0:.4g}), E_kin/E_el = {ek / max(eel, 1e-300):.3g} "
                        f"(target < {spec.relax_ratio})"
                    )
        finally:
            bar.close()
        sim.release_stress_control()
        sim.set_velocity_gradient(np.zeros((d, d)))
        self.info["prepared_volume_fraction"] = float(np.sum(_pvol(sim)) / sim.volume)
        self.info["prepared_pressure"] = float(np.trace(sim.stress()) / d)
        self.info["preparation_steps"] = self.info.get("preparation_steps", 0) + int(sim.step_count)

    # ----------------------------------------------------------------- strain paths
    def _axial_rate(self) -> float:
        """Axial rate r with sqrt(2 D:D) = gamma_dot for an isochoric compression along the
        last axis: 2D D = diag(r, -r) -> r = gd/2; 3D D = diag(r/2, r/2, -r) -> gd/sqrt(3)."""
        return self.rate / (2.0 if self.d == 2 else math.sqrt(3.0))

    def strain_path(self, sim):
        """Modes 0-4 and tension along ``protocol.path``."""
        prot, spec, d = self.prot, self.spec, self.d
        ax = d - 1
        extra_def = {}
        if isinstance(prot, Isotropic):
            r = self.rate * math.sqrt(d / 2.0)  # volumetric rate: sqrt(2 D:D) = gamma_dot
            unit = -np.eye(d) / d
        elif isinstance(prot, Uniaxial):
            r = self.rate / math.sqrt(2.0)
            unit = np.zeros((d, d))
            unit[ax, ax] = -1.0
        elif isinstance(prot, Deviatoric):
            r = self._axial_rate()
            unit = np.eye(d) / (d - 1)
            unit[ax, ax] = -1.0
        else:  # biaxial, isobaric, tension: lateral servo
            r = self._axial_rate()
            unit = np.zeros((d, d))
            unit[ax, ax] = -1.0
            extra_def["servo_target"] = ("Pa" if d == 3 else "N m-1", "lateral servo target")
        rec = Recorder(sim, density=spec.density, extra=extra_def)
        servo = None
        if isinstance(prot, Isobaric):

            def lateral(s):  # (d p - sigma_axial)/(d - 1) keeps tr(sigma)/d = p
                return np.full(d - 1, (d * spec.pressure - s.stress()[ax, ax]) / (d - 1))

            servo = self.servo(sim, range(d - 1), lateral)
        elif extra_def:
            t_lat = prot.lateral_pressure if isinstance(prot, Tension) else spec.pressure
            servo = self.servo(sim, range(d - 1), lambda s: np.full(d - 1, t_lat))
        ctl_chunk = prot.control_every if isinstance(prot, Isobaric) else 200

        def extra(s):
            return {"servo_target": float(s.controller.target[0])} if extra_def else {}

        # the driving strain: e_V (mode 0) or the axial Hencky strain
        def driving():
            if isinstance(prot, Isotropic):
                return -math.log(sim.volume / abs(np.linalg.det(rec.H0)))
            return -math.log(sim.H[ax, ax] / rec.H0[ax, ax])

        total = sum(abs(b - a) for a, b in zip((0.0, *prot.path[:-1]), prot.path, strict=True))
        total_steps = total / (r * sim.dt)
        every = max(1, int(total_steps / prot.outputs))
        rec.observe(sim, **extra(sim))
        bar = _Bar(total_steps, prot.type, self.progress)
        bar.start(sim)
        try:
            for target in prot.path:
                delta = target - driving()
                sign = 1.0 if delta > 0 else -1.0
                sim.set_velocity_gradient(sign * r * unit)
                n = int(round(abs(delta) / (r * sim.dt)))
                self.run_steps(
                    sim,
                    n,
                    rec,
                    every,
                    callback=servo,
                    chunk=ctl_chunk,
                    bar=bar,
                    extra=extra,
                )
        finally:
            bar.close()
        self.info["strain_rate_driving"] = r
        return rec

    def isotropic_from_gas(self):
        """Mode 0 from the random gas (the jamming test): fast to ``fast_until``, then at the
        protocol rate to ``volume_fraction`` (or along ``path`` in e_V from the gas)."""
        prot, spec, d = self.prot, self.spec, self.d
        mu0 = 0.0 if spec.friction_off_while_compressing else None
        sim = Simulation(build.gas_scene(spec, mu=mu0))
        self._open_traj(sim)
        rec = Recorder(sim, density=spec.density)
        pv = float(np.sum(_pvol(sim)))
        r = self.rate * math.sqrt(d / 2.0)
        unit = -np.eye(d) / d
        if prot.volume_fraction is not None:
            path = (math.log(prot.volume_fraction * rec.H0.diagonal().prod() / pv),)
        else:
            path = prot.path
        phi0 = pv / sim.volume
        fast = prot.fast_until
        rec.observe(sim)
        if fast is not None and fast > phi0:
            rf = max(self.max_rate() * d, r)
            e_fast = math.log(fast / phi0)
            sim.set_velocity_gradient(rf * unit)
            n = int(e_fast / (rf * sim.dt))
            self.run_steps(sim, n, rec, max(1, n // 10))
            # relax the dynamic pressure of the fast phase before the measured compression
            sim.set_velocity_gradient(np.zeros((d, d)))
            self.run_steps(sim, 2000, rec, 2000)
        e_now = -math.log(sim.volume / rec.H0.diagonal().prod())
        total = sum(abs(b - a) for a, b in zip((e_now, *path[:-1]), path, strict=True))
        every = max(1, int(total / (r * sim.dt) / prot.outputs))
        bar = _Bar(total / (r * sim.dt), "isotropic", self.progress)
        bar.start(sim)
        try:
            for target in path:
                e_now = -math.log(sim.volume / rec.H0.diagonal().prod())
                delta = target - e_now
                sim.set_velocity_gradient(math.copysign(r, delta) * unit)
                self.run_steps(sim, int(abs(delta) / (r * sim.dt)), rec, every, bar=bar)
        finally:
            bar.close()
        self.info["strain_rate_driving"] = r
        return sim, rec

    # ----------------------------------------------------------------- simple shear
    def simple_shear(self, sim, amplitude_law=None, duration=None):
        """Lees-Edwards simple shear ``L = [[0, gd], [0, 0]]`` (x-y plane); sigma_yy held at
        the scene pressure when ``pressure_control`` (and always for cyclic shear)."""
        prot, spec, d = self.prot, self.spec, self.d
        units = "Pa" if d == 3 else "N m-1"
        hold = amplitude_law is not None or prot.pressure_control
        servo = self.servo(sim, [1], lambda s: [spec.pressure]) if hold else None
        extra_def = {
            "shear_strain": ("1", "shear strain gamma = integral of L_xy dt"),
            "stress_ratio": ("1", "effective friction -sigma_xy / sigma_yy"),
            "shear_stress": (units, "shear stress -sigma_xy (compression positive sigma)"),
        }
        rec = Recorder(sim, density=spec.density, extra=extra_def)
        gamma = [0.0]
        t_last = [sim.time]

        def advance_gamma(s):
            # L_xy is constant over a chunk and changed only between chunks (after the
            # sample of that step), so this is the exact integral when called every chunk
            gamma[0] += s.L[0, 1] * (s.time - t_last[0])
            t_last[0] = s.time

        def extra(s):
            advance_gamma(s)
            sig = rec.stress(s)
            return {
                "shear_strain": gamma[0],
                "stress_ratio": -sig[0, 1] / sig[1, 1],
                "shear_stress": -sig[0, 1],
            }

        L = np.zeros((d, d))
        if amplitude_law is None:
            L[0, 1] = self.rate
            sim.set_velocity_gradient(L)
            total = prot.strain / (self.rate * sim.dt)
            rec.observe(sim, **extra(sim))
            bar = _Bar(total, prot.type, self.progress)
            bar.start(sim)
            try:
                self.run_steps(
                    sim,
                    total,
                    rec,
                    total / prot.outputs,
                    callback=servo,
                    chunk=200,
                    bar=bar,
                    extra=extra,
                )
            finally:
                bar.close()
            return rec
        # cyclic: gamma(t) = A sin(w t), L_xy per chunk so that gamma follows the law
        rec.observe(sim, **extra(sim))
        t0 = sim.time
        total = int(duration / sim.dt)
        every = max(1, int(total / prot.outputs))
        end = sim.step_count + total
        chunk = 100
        bar = _Bar(total, prot.type, self.progress)
        bar.start(sim)

        def follow(s):
            servo(s)
            advance_gamma(s)
            n = _next_chunk(s, chunk, every, end)
            Lc = s.L.copy()
            Lc[0, 1] = (amplitude_law(s.time - t0 + n * s.dt) - gamma[0]) / (n * s.dt)
            s.set_velocity_gradient(Lc)

        follow(sim)
        try:
            self.run_steps(
                sim,
                total,
                rec,
                every,
                callback=follow,
                chunk=chunk,
                bar=bar,
                extra=extra,
            )
        finally:
            bar.close()
        return rec

    # ----------------------------------------------------------------- cyclic axial
    def cyclic_axial(self, sim):
        """``z(t) = z_f + (z0 - z_f)/2 (1 + cos w t)`` on the cell height (last axis), lateral
        servo at the scene pressure. The peak axial rate is the test's axial rate."""
        prot, spec, d = self.prot, self.spec, self.d
        ax = d - 1
        servo = self.servo(sim, range(d - 1), lambda s: np.full(d - 1, spec.pressure))
        z0 = sim.H[ax, ax]
        zf = z0 * (1.0 - prot.amplitude)
        r = self._axial_rate()
        omega = 2.0 * r / prot.amplitude
        t_end = prot.cycles * 2.0 * math.pi / omega
        rec = Recorder(sim, density=spec.density)
        rec.observe(sim)
        t0 = sim.time
        chunk = 100
        total = int(t_end / sim.dt)
        every = max(1, int(total / prot.outputs))
        end = sim.step_count + total

        def z(t):
            return zf + 0.5 * (z0 - zf) * (1.0 + math.cos(omega * t))

        def follow(s):
            # the rate that puts the height on the law at the end of the next chunk exactly
            servo(s)
            n = _next_chunk(s, chunk, every, end)
            Lc = s.L.copy()
            Lc[ax, ax] = math.log(z(s.time - t0 + n * s.dt) / s.H[ax, ax]) / (n * s.dt)
            s.set_velocity_gradient(Lc)

        follow(sim)
        bar = _Bar(total, prot.type, self.progress)
        bar.start(sim)
        try:
            self.run_steps(sim, total, rec, every, callback=follow, chunk=chunk, bar=bar)
        finally:
            bar.close()
        self.info["omega"] = omega
        return rec

    # ----------------------------------------------------------------- walled box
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
        sim, _ = self.prepare(friction=False)
        self.info["periodic_volume_fraction"] = self.info["prepared_volume_fraction"]
        wall_friction = bool(getattr(self.cfg.protocol, "wall_friction", True))
        scene, _, _ = build.walled_box_scene(sim, wall_friction)
        ws = Simulation(scene, dt=sim.dt)
        ws.time = sim.time
        box = _WallBox(self, ws)
        box.relax(ws, "walled box: re-compression to the confining pressure")
        self.info["preparation_steps"] += int(ws.step_count)
        if spec.friction_off_while_compressing and spec.mu > 0:
            walls = tuple(
                Wall(
                    normal=tuple(float(c) for c in ws.wall_n[k]),
                    position=float(ws.wall_p[k] + ws.wall_n[k] @ ws.origin),
                    friction=wall_friction,
                )
                for k in range(ws.n_walls)
            )
            sc = build.rebuild(
                ws, contact=build.contact_law(spec), walls=walls, domain=ws.scene.domain
            )
            ws2 = Simulation(sc, dt=ws.dt)
            ws2.time = ws.time
            ws = ws2
            box.t_last = ws.time
            box.relax(ws, "walled box: relaxation with friction on")
            self.info["preparation_steps"] += int(ws.step_count)
        if self.traj is not None:  # the trajectory is the box's (its walls, its frames)
            self.traj.close()
            self.traj = None
            self._open_traj(ws)
        lay = layer_volume_fractions(ws, box.lo(ws), box.hi(ws), spec.mean_diameter)
        self.info["prepared_volume_fraction"] = float(np.sum(_pvol(ws)) / np.prod(box.edges(ws)))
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
        rec.observe(ws, **box.stresses(ws))
        z0 = box.edges(ws)[ax]
        zf = z0 * (1.0 - prot.strain)
        r = self._axial_rate()
        omega = 2.0 * r / prot.strain  # peak strain rate (z0 - z_f) w / (2 z0) = r
        t_end = math.pi / omega
        t0 = ws.time
        wchunk = 100
        zlow = box.lo(ws)[ax]

        def z(t):
            return zf + 0.5 * (z0 - zf) * (1.0 + math.cos(omega * min(t, t_end)))

        def follow(s):
            box.servo(s, range(d - 1))
            t_next = s.time - t0 + wchunk * s.dt
            vel = np.zeros(d)
            vel[ax] = (zlow + z(t_next) - box.hi(s)[ax]) / (wchunk * s.dt)
            s.set_wall(2 * ax + 1, velocity=vel)

        follow(ws)
        total = t_end / ws.dt
        bar = _Bar(total, prot.type, self.progress)
        bar.start(ws)
        try:
            self.run_steps(
                ws,
                total,
                rec,
                total / prot.outputs,
                callback=follow,
                chunk=wchunk,
                bar=bar,
                extra=box.stresses,
            )
        finally:
            bar.close()
        self.info["omega"] = omega
        self.info["strain_rate_driving"] = r
        return ws, rec

    # ----------------------------------------------------------------- entry
    def run(self):
        t_start = time.perf_counter()
        prot = self.prot
        sim = None
        if isinstance(prot, Isotropic) and prot.start == "gas":
            sim, rec = self.isotropic_from_gas()
        elif isinstance(prot, Prepare):
            sim, rec = self.prepare(rec_prep=True)
            if prot.volume_fraction is not None:
                rec = self._to_volume_fraction(sim, rec, prot.volume_fraction)
        elif isinstance(prot, WalledBiaxial):
            sim, rec = self.walled_biaxial(*self.prepare_walled())
        else:
            sim, _ = self.prepare()
            if isinstance(prot, Isotropic | Uniaxial | Deviatoric | Biaxial | Isobaric | Tension):
                rec = self.strain_path(sim)
            elif isinstance(prot, SimpleShear):
                rec = self.simple_shear(sim)
            elif isinstance(prot, Cyclic):
                if prot.mode == "axial":
                    rec = self.cyclic_axial(sim)
                else:
                    r = self.rate
                    omega = r / prot.amplitude
                    rec = self.simple_shear(
                        sim,
                        amplitude_law=lambda t: prot.amplitude * math.sin(omega * t),
                        duration=prot.cycles * 2 * math.pi / omega,
                    )
                    self.info["omega"] = omega
            else:  # pragma: no cover - every type is dispatched above
                raise ProtocolError(f"protocol.type = {prot.type!r}: no driver")
        if self.traj is not None:
            self.traj.close()
        self.sim = sim  # the final state (the walled box's, for that protocol)
        wall = time.perf_counter() - t_start
        return self.dataset(sim, rec, wall)

    def _to_volume_fraction(self, sim, rec, phi):
        d = self.d
        pv = float(np.sum(_pvol(sim)))
        e = math.log(phi * sim.volume / pv)
        r = self.max_rate() * d
        # a whole number of steps, the rate lowered to land on the target (the cell's
        # second-order update of dH/dt = L H is then off by n (r dt / d)^3 / 6 in ln V)
        n = max(1, math.ceil(abs(e) / (r * sim.dt)))
        r = abs(e) / (n * sim.dt)
        sim.set_velocity_gradient(-math.copysign(r, e) * np.eye(d) / d)
        self.run_steps(sim, n, rec, max(1, n // 20))
        sim.set_velocity_gradient(np.zeros((d, d)))
        self.run_steps(sim, 5000, rec, 1000)
        return rec

    # ----------------------------------------------------------------- output
    def dataset(self, sim, rec, wall_time):
        prot, spec = self.prot, self.spec
        ds0 = rec.to_dataset()
        summary = summarise(ds0, self.cfg, self.rate)
        attrs = {
            "protocol": prot.type,
            "protocol_parameters": json.dumps(_jsonable(asdict(prot))),
            "scene": json.dumps(_jsonable(asdict(spec))),
            "input": json.dumps(self.cfg.to_dict()),
            "engine_scene": json.dumps(sim.scene.to_dict()),
            "seed": spec.seed,
            "dt": sim.dt,
            "contact_time": sim.t_c,
            "wall_time": wall_time,
            "particles": spec.N,
            "mean_diameter": spec.mean_diameter,
            "particle_diameter": spec.mean_diameter,  # the name constitutive's fits read
            "particle_density": spec.density,
            "confining_pressure": spec.pressure,
            "inertial_number_target": prot.inertial_number if prot.strain_rate is None else -1.0,
            "strain_rate_target": self.rate,
            "servo_gain": build.servo_gain(spec, sim.t_c, prot.servo_tau),
            "package_version": __version__,
        }
        for k, v in {**self.info, **summary}.items():
            attrs[k] = v
        for k in ("mu", "mu_r", "k1_over_k2", "kc_over_k2", "phi_f", "pressure"):
            attrs["scene_" + k] = float(getattr(spec, k))
        ds = rec.to_dataset(attrs)
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            write_dataset(ds, self.out_dir / "timeseries.nc")
        return ds


def _next_chunk(sim, chunk: int, every: int, end: int) -> int:
    """Steps of the next compiled chunk of ``Simulation.run(..., every=every, chunk=chunk)``
    ending at step ``end`` (it stops at every sampling step), so that a callback can set a
    rate that reaches a prescribed state exactly at the chunk's end."""
    n = min(chunk, every - sim.step_count % every, end - sim.step_count)
    return n if n > 0 else chunk


def _pvol(sim):
    r = sim.radius
    return math.pi * r**2 if sim.dim == 2 else 4.0 / 3.0 * math.pi * r**3


def _jsonable(d):
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


def write_dataset(ds, path):
    """Write atomically (temporary name, then rename)."""

    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    ds.to_netcdf(tmp, engine="netcdf4")
    os.replace(tmp, path)
    return path


def summarise(ds, cfg: Config, rate: float) -> dict:
    """Scalar results of a test: achieved inertial number, servo error, friction angles,
    effective friction. Values over the last part of the test exclude the start-up.

    The peak (``friction_angle_peak_deg``, ``strain_at_peak``, ``peak_kind``) is that of
    :func:`peak_of_curve` on ``(s1 - s3)/(s1 + s3)`` against ``e_D``, smoothed over
    ``PEAK_STRAIN_WINDOW`` of deviatoric strain (the rule of ``constitutive.extract.peak``);
    the walls' and the core's peak angles and ``deviatoric_stress_fraction_peak`` follow the
    same rule on their own curves."""
    prot, spec = cfg.protocol, cfg.scene
    out = {}
    n = ds.sizes["time"]
    if n < 3:
        return out
    I = ds["inertial_number"].values[1:]
    I = I[np.isfinite(I)]
    if I.size:
        out["inertial_number_achieved"] = float(np.median(I))
    sig = ds["stress"].values
    late = slice(max(1, n // 5), None)  # after the transient: the first 20 % excluded
    d = spec.dimension
    if isinstance(prot, Biaxial | Cyclic | WalledBiaxial) or (
        isinstance(prot, SimpleShear) and prot.pressure_control
    ):
        if isinstance(prot, SimpleShear) or (isinstance(prot, Cyclic) and prot.mode == "shear"):
            held = sig[late, 1, 1]
        elif isinstance(prot, WalledBiaxial):  # the wall servo holds F/A
            wn = ds["wall_normal_stress"].values
            held = np.concatenate([wn[late, a, a] for a in range(d - 1)])
        else:
            held = np.concatenate([sig[late, a, a] for a in range(d - 1)])
        err = held / spec.pressure - 1
        out["stress_error_max"] = float(np.max(np.abs(err)))
        out["stress_error_rms"] = float(np.sqrt(np.mean(err**2)))
    if isinstance(prot, Isobaric):
        err = ds["pressure"].values[late] / spec.pressure - 1
        out["stress_error_max"] = float(np.max(np.abs(err)))
        out["stress_error_rms"] = float(np.sqrt(np.mean(err**2)))
    if isinstance(prot, Biaxial | WalledBiaxial | Isobaric | Deviatoric):
        ev = np.linalg.eigvalsh(0.5 * (sig + np.swapaxes(sig, 1, 2)))
        ratio = (ev[:, -1] - ev[:, 0]) / (ev[:, -1] + ev[:, 0])
        e_D = ds["deviatoric_strain"].values  # the whole curve, from the isotropic start
        value, k, kind = peak_of_curve(e_D, ratio, PEAK_STRAIN_WINDOW)
        ratio = ratio[1:]
        tail = ratio[max(1, int(0.8 * ratio.size)) :]
        out["friction_angle_peak_deg"] = _degrees(value)
        out["friction_angle_residual_deg"] = float(np.degrees(np.arcsin(np.mean(tail))))
        out["strain_at_peak"] = float(e_D[k]) if k >= 0 else float("nan")
        out["peak_kind"] = kind
        out["peak_strain_window"] = PEAK_STRAIN_WINDOW
        s_D = ds["deviatoric_stress_fraction"].values
        out["deviatoric_stress_fraction_peak"] = peak_of_curve(e_D, s_D, PEAK_STRAIN_WINDOW)[0]
    if isinstance(prot, WalledBiaxial):  # the same angle from the wall forces alone
        wn = ds["wall_normal_stress"].values
        s_ax, s_lat = wn[:, d - 1, d - 1], wn[:, 0, 0]
        ratio_w = (s_ax - s_lat) / (s_ax + s_lat)
        e_D = ds["deviatoric_strain"].values
        out["friction_angle_peak_walls_deg"] = _degrees(
            peak_of_curve(e_D, ratio_w, PEAK_STRAIN_WINDOW)[0]
        )
        cs = ds["core_stress"].values
        ok = np.all(np.isfinite(cs), axis=(1, 2))
        ratio_c = np.full(e_D.size, np.nan)  # NaN samples are skipped by the peak rule
        if ok.any():
            ev = np.linalg.eigvalsh(cs[ok])
            ratio_c[ok] = (ev[:, -1] - ev[:, 0]) / (ev[:, -1] + ev[:, 0])
        out["friction_angle_peak_core_deg"] = _degrees(
            peak_of_curve(e_D, ratio_c, PEAK_STRAIN_WINDOW)[0]
        )
        out["wall_tangential_ratio_max"] = float(np.nanmax(ds["wall_tangential_ratio"].values))
    if isinstance(prot, SimpleShear):
        mu = ds["stress_ratio"].values
        half = mu[n // 2 :]
        out["effective_friction_steady"] = float(np.mean(half))
        out["effective_friction_sem"] = float(np.std(half) / math.sqrt(max(half.size / 5, 1)))
    return out


def _degrees(ratio: float) -> float:
    """``asin`` of a stress ratio in degrees (NaN stays NaN)."""
    return float(np.degrees(np.arcsin(np.clip(ratio, -1.0, 1.0))))


def run_protocol(config, out_dir=None, progress: bool = False):
    """Run an element test and return its contract-2 time series.

    Parameters
    ----------
    config : dict, Config or Protocol
        ``{"protocol": {...}, "scene": {...}}``, a flat dict, or a validated object (see
        :mod:`dem.protocols.config`). Validated completely before any work.
    out_dir : path, optional
        Writes ``timeseries.nc`` (and ``trajectory.nc`` when requested) there.
    progress : bool
        tqdm progress bars with ETA per phase.

    Returns
    -------
    xarray.Dataset
        Contract 2: dims ``time, i, j``, stress/strain positive in compression; attrs hold
        the protocol, the scene, the seed, and results (achieved inertial number, servo error,
        friction angles, effective friction).
    """
    cfg = parse(config)
    return Driver(cfg, out_dir, progress).run()
