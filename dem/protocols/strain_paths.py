"""The strain paths of modes 0-4 (``isotropic``, ``uniaxial``, ``deviatoric``, ``biaxial``,
``isobaric``): the periodic cell strained along ``path`` at a constant rate, the lateral axes
free of control or held by the stress servo. ``tension`` (:mod:`dem.protocols.tension`)
is one more strain path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dem.protocols import build
from dem.protocols.config import Protocol
from dem.protocols.drivers import (
    Driver,
    controller_state,
    lateral_stress_error,
    particle_volumes,
    peak_results,
    phase_state,
    recorder_state,
    register,
    restore_phase_state,
    restore_recorder,
    stress_error,
)
from dem.simulation import Simulation
from dem.timeseries import Recorder


@dataclass(frozen=True)
class StrainPath(Protocol):
    """A strain-controlled test along ``path``: successive targets of the driving strain
    (compression positive), e.g. ``[0.05, 0.03, 0.1]`` loads to 5 %, unloads to 3 %, reloads to
    10 % (unloading/reloading branches). ``strain`` is the single target when ``path`` is
    not given."""

    strain: float = 0.1
    path: tuple = ()

    def check(self):
        # the ranges and the rule on the targets are the schema's (dem.protocols.schema)
        object.__setattr__(self, "path", tuple(float(x) for x in self.path or (self.strain,)))


@dataclass(frozen=True)
class Isotropic(StrainPath):
    """Mode 0: ``L = -(rate/d) 1``; the driving strain is the volumetric strain ``e_V``.

    ``start = "gas"`` compresses the random gas itself (the jamming test; ``path`` in e_V
    from the gas, or ``volume_fraction`` as the end point); ``"prepared"`` starts from the
    relaxed sample at the scene pressure. From the gas, ``fast_until`` (a volume fraction)
    is reached at the preparation rate before the test rate takes over (saves time below
    jamming)."""

    type: str = "isotropic"
    start: str = "prepared"
    volume_fraction: float | None = None
    fast_until: float | None = None


@dataclass(frozen=True)
class Uniaxial(StrainPath):
    """Mode 1: compression along the last axis, lateral strains zero (oedometric)."""

    type: str = "uniaxial"


@dataclass(frozen=True)
class Deviatoric(StrainPath):
    """Mode 2: volume-conserving, ``L = rate diag(1/(d-1), ..., -1)``: compression along the
    last axis, extension of the others; the driving strain is the axial strain."""

    type: str = "deviatoric"


@dataclass(frozen=True)
class Biaxial(StrainPath):
    """Mode 3: compression along the last axis at the set rate, the other axes held at the
    scene pressure by the cell servo (biaxial in 2D, triaxial in 3D)."""

    type: str = "biaxial"


@dataclass(frozen=True)
class Isobaric(StrainPath):
    """Mode 4: compression along the last axis, the pressure ``tr(sigma)/d`` held at the scene
    pressure by servos on the other axes (their target is updated every ``control_every``
    steps so that ``(d p - sigma_axial)/(d - 1)`` holds)."""

    type: str = "isobaric"
    control_every: int = 100


class StrainPathDriver(Driver):
    """A strain-controlled test along ``protocol.path`` on the prepared periodic sample.

    A subclass sets the loading (:meth:`loading`: the rate and the unit velocity gradient),
    the lateral servo's targets (:meth:`lateral_target`, ``None``: no servo), the servo's
    update interval (:meth:`control_chunk`) and the driving strain (:meth:`driving_strain`:
    by default the axial Hencky strain of the last axis, compression positive).
    """

    checkpointable = True

    def drive(self, sim):
        """The strain path on the prepared sample; returns ``(sim, rec)``."""
        return sim, self.strain_path(sim)

    def loading(self):
        """``(r, unit)``: the driving rate [1/s] and the velocity gradient per unit rate
        (``L = +-r unit``). Default: compression along the last axis at the axial rate of
        :meth:`Driver._axial_rate`, the other axes fixed or servo controlled."""
        d = self.d
        unit = np.zeros((d, d))
        unit[d - 1, d - 1] = -1.0
        return self._axial_rate(), unit

    def lateral_target(self):
        """``targets(sim)``: the stresses [Pa; N/m in 2D] the servo holds on the axes but the
        last, or ``None`` (no lateral servo)."""
        return None

    def control_chunk(self) -> int:
        """Steps between the servo's updates (the compiled chunk)."""
        return 200

    def driving_strain(self, sim, rec) -> float:
        """The strain the path's targets refer to: the axial Hencky strain (compression
        positive) from the start of the test."""
        ax = self.d - 1
        return -math.log(sim.H[ax, ax] / rec.H0[ax, ax])

    def strain_path(self, sim):
        """Run the path on ``sim``; returns the recorder."""
        prot, spec, d = self.prot, self.spec, self.d
        r, unit = self.loading()
        targets = self.lateral_target()
        extra_def = {}
        if targets is not None:
            extra_def["servo_target"] = ("Pa" if d == 3 else "N m-1", "lateral servo target")
        resumed = self.resumed_state("path")  # continuing from a checkpoint of this phase
        controller = controller_state(sim)
        rec = Recorder(sim, density=spec.density, extra=extra_def)
        servo = self.servo(sim, range(d - 1), targets) if targets is not None else None
        if resumed is not None:
            restore_phase_state(resumed, sim, rec, servo, controller)
        ctl_chunk = self.control_chunk()

        def extra(s):
            return {"servo_target": float(s.controller.target[0])} if extra_def else {}

        total = sum(abs(b - a) for a, b in zip((0.0, *prot.path[:-1]), prot.path, strict=True))
        total_steps = total / (r * sim.dt)
        every = max(1, int(total_steps / prot.outputs))
        if resumed is None:
            rec.observe(sim, **extra(sim))
        first = resumed["segment"] if resumed is not None else 0
        with self.progress_bar(total_steps, sim) as bar:
            for k, target in enumerate(prot.path):
                if k < first:
                    continue
                if resumed is not None and k == first:
                    end = int(resumed["end"])  # the velocity gradient is the checkpoint's
                else:
                    delta = target - self.driving_strain(sim, rec)
                    sign = 1.0 if delta > 0 else -1.0
                    sim.set_velocity_gradient(sign * r * unit)
                    end = sim.step_count + int(round(abs(delta) / (r * sim.dt)))

                def state(k=k, end=end):
                    return {"segment": k, "end": end, **phase_state(rec, servo)}

                def control(s, state=state):
                    if servo is not None:
                        servo(s)
                    self.maybe_checkpoint(s, "path", state)

                self.run_steps(
                    sim,
                    end - sim.step_count,
                    rec,
                    every,
                    callback=control,
                    chunk=ctl_chunk,
                    bar=bar,
                    extra=extra,
                )
        self.info["strain_rate_driving"] = r
        return rec


@register
class IsotropicDriver(StrainPathDriver):
    """Mode 0, from the prepared sample or (``start = "gas"``) from the random gas."""

    config = Isotropic

    def start(self):
        """The prepared sample, or the random gas itself with ``start = "gas"``."""
        if self.prot.start != "gas":
            return super().start()
        mu0 = 0.0 if self.spec.friction_off_while_compressing else None
        sim = Simulation(build.gas_scene(self.spec, mu=mu0))
        self._open_traj(sim)
        return sim

    def drive(self, sim):
        """The strain path, or from the gas :meth:`from_gas`; returns ``(sim, rec)``."""
        if self.prot.start == "gas":
            return self.from_gas(sim)
        return super().drive(sim)

    def loading(self):
        """Volumetric rate with ``sqrt(2 D:D) = gamma_dot``, ``L = -(r/d) 1``."""
        d = self.d
        return self.rate * math.sqrt(d / 2.0), -np.eye(d) / d

    def driving_strain(self, sim, rec) -> float:
        """The volumetric strain e_V (compression positive)."""
        return -math.log(sim.volume / abs(np.linalg.det(rec.H0)))

    def from_gas(self, sim):
        """Mode 0 from the random gas (the jamming test): fast to ``fast_until``, then at the
        protocol rate to ``volume_fraction`` (or along ``path`` in e_V from the gas)."""
        prot, spec, d = self.prot, self.spec, self.d
        at = self.resumed_state("gas")  # resumed in one of the stages below
        rec = Recorder(sim, density=spec.density)
        if at is not None:
            restore_recorder(rec, at["recorder"])
        pv = float(np.sum(particle_volumes(sim)))
        r, unit = self.loading()
        if prot.volume_fraction is not None:
            path = (math.log(prot.volume_fraction * rec.H0.diagonal().prod() / pv),)
        else:
            path = prot.path
        fast = prot.fast_until
        where = {}  # the stage running, the step it ends at (for a checkpoint)

        def state():
            return {**where, "recorder": recorder_state(rec)}

        def control(s):
            self.maybe_checkpoint(s, "gas", state)

        if at is None:
            rec.observe(sim)
            phi0 = pv / sim.volume
            stage = "fast" if fast is not None and fast > phi0 else "path"
            if stage == "fast":
                rf = max(self.max_rate() * d, r)
                e_fast = math.log(fast / phi0)
                sim.set_velocity_gradient(rf * unit)
                n = int(e_fast / (rf * sim.dt))
                end, fast_every = sim.step_count + n, max(1, n // 10)
        else:  # the velocity gradient is the checkpoint's
            stage, end, fast_every = at["stage"], int(at["end"]), int(at.get("fast_every", 1))
        if stage == "fast":
            where.update(stage="fast", end=end, fast_every=fast_every)
            self.run_steps(sim, end - sim.step_count, rec, fast_every, callback=control)
            # relax the dynamic pressure of the fast phase before the measured compression
            sim.set_velocity_gradient(np.zeros((d, d)))
            stage, end = "rest", sim.step_count + 2000
        if stage == "rest":
            where.update(stage="rest", end=end)
            self.run_steps(sim, end - sim.step_count, rec, 2000, callback=control)
        if at is not None and at["stage"] == "path":
            total, every, first = float(at["total"]), int(at["every"]), int(at["segment"])
        else:
            e_now = -math.log(sim.volume / rec.H0.diagonal().prod())
            total = sum(abs(b - a) for a, b in zip((e_now, *path[:-1]), path, strict=True))
            every = max(1, int(total / (r * sim.dt) / prot.outputs))
            first = 0
        with self.progress_bar(total / (r * sim.dt), sim, "isotropic") as bar:
            for k, target in enumerate(path):
                if k < first:
                    continue
                if at is not None and at["stage"] == "path" and k == first:
                    end = int(at["end"])
                else:
                    e_now = -math.log(sim.volume / rec.H0.diagonal().prod())
                    delta = target - e_now
                    sim.set_velocity_gradient(math.copysign(r, delta) * unit)
                    end = sim.step_count + int(abs(delta) / (r * sim.dt))
                where.update(stage="path", segment=k, end=end, total=total, every=every)
                steps = end - sim.step_count
                self.run_steps(sim, steps, rec, every, bar=bar, callback=control)
        self.info["strain_rate_driving"] = r
        return sim, rec


@register
class UniaxialDriver(StrainPathDriver):
    """Mode 1: oedometric compression along the last axis, lateral strains zero."""

    config = Uniaxial

    def loading(self):
        """Axial rate ``gamma_dot / sqrt(2)`` (``sqrt(2 D:D) = gamma_dot``)."""
        _, unit = super().loading()
        return self.rate / math.sqrt(2.0), unit


@register
class DeviatoricDriver(StrainPathDriver):
    """Mode 2: volume-conserving compression along the last axis."""

    config = Deviatoric

    def loading(self):
        """``L = r diag(1/(d-1), ..., -1)`` at the axial rate."""
        d = self.d
        unit = np.eye(d) / (d - 1)
        unit[d - 1, d - 1] = -1.0
        return self._axial_rate(), unit

    @classmethod
    def results(cls, ds, cfg, late):
        """The peak and residual friction angles (:func:`peak_results`)."""
        return peak_results(ds)


@register
class BiaxialDriver(StrainPathDriver):
    """Mode 3: axial compression, the lateral axes held at the scene pressure."""

    config = Biaxial

    def lateral_target(self):
        """The scene pressure on every lateral axis."""
        d, p = self.d, self.spec.pressure
        return lambda s: np.full(d - 1, p)

    @classmethod
    def results(cls, ds, cfg, late):
        """The lateral servo's error, then the friction angles."""
        return {**lateral_stress_error(ds, cfg, late), **peak_results(ds)}


@register
class IsobaricDriver(StrainPathDriver):
    """Mode 4: axial compression at constant pressure ``tr(sigma)/d``."""

    config = Isobaric

    def lateral_target(self):
        """``(d p - sigma_axial)/(d - 1)`` on every lateral axis keeps ``tr(sigma)/d = p``."""
        d, p = self.d, self.spec.pressure
        ax = d - 1
        return lambda s: np.full(d - 1, (d * p - s.stress()[ax, ax]) / (d - 1))

    def control_chunk(self) -> int:
        """``protocol.control_every``."""
        return self.prot.control_every

    @classmethod
    def results(cls, ds, cfg, late):
        """The pressure error, then the friction angles."""
        held = ds["pressure"].values[late]
        return {**stress_error(held, cfg.scene.pressure), **peak_results(ds)}
