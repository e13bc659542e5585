"""``type = "cyclic"``: cyclic axial loading of the cell height, or cyclic simple shear."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dem.protocols.config import Protocol
from dem.protocols.drivers import (
    controller_state,
    lateral_stress_error,
    next_chunk,
    phase_state,
    register,
    restore_phase_state,
    stress_error,
)
from dem.protocols.simple_shear import SimpleShearDriver
from dem.timeseries import Recorder


@dataclass(frozen=True)
class Cyclic(Protocol):
    """Cyclic loading. ``mode = "axial"``: the notes' law on the cell height along the last
    axis, ``z(t) = z_f + (z0 - z_f)/2 (1 + cos w t)`` with ``z_f = z0 (1 - amplitude)``, the
    other axes stress controlled at the scene pressure; ``mode = "shear"``: cyclic simple
    shear ``gamma(t) = amplitude sin(w t)`` at constant pressure. ``cycles`` periods; the
    period follows from the peak strain rate of the target inertial number."""

    type: str = "cyclic"
    amplitude: float = 0.01
    cycles: float = 2.0
    mode: str = "axial"


@register
class CyclicDriver(SimpleShearDriver):
    """``mode = "axial"``: :meth:`cyclic_axial`; ``mode = "shear"``: the shear loop of
    :class:`SimpleShearDriver` on ``gamma(t) = amplitude sin(w t)``, ``w = gamma_dot /
    amplitude``, for ``cycles`` periods."""

    config = Cyclic

    def drive(self, sim):
        """The cycles on the prepared sample; returns ``(sim, rec)``."""
        prot = self.prot
        if prot.mode == "axial":
            return sim, self.cyclic_axial(sim)
        r = self.rate
        omega = r / prot.amplitude
        rec = self.simple_shear(
            sim,
            amplitude_law=lambda t: prot.amplitude * math.sin(omega * t),
            duration=prot.cycles * 2 * math.pi / omega,
        )
        self.info["omega"] = omega
        return sim, rec

    def cyclic_axial(self, sim):
        """``z(t) = z_f + (z0 - z_f)/2 (1 + cos w t)`` on the cell height (last axis), lateral
        servo at the scene pressure. The peak axial rate is the test's axial rate."""
        prot, spec, d = self.prot, self.spec, self.d
        ax = d - 1
        resumed = self.resumed_state("axial")  # continuing from a checkpoint of the cycles
        controller = controller_state(sim)
        servo = self.servo(sim, range(d - 1), lambda s: np.full(d - 1, spec.pressure))
        rec = Recorder(sim, density=spec.density)
        r = self._axial_rate()
        omega = 2.0 * r / prot.amplitude
        t_end = prot.cycles * 2.0 * math.pi / omega
        chunk = 100
        total = int(t_end / sim.dt)
        every = max(1, int(total / prot.outputs))
        if resumed is None:
            rec.observe(sim)
            z0, t0, end = float(sim.H[ax, ax]), sim.time, sim.step_count + total
        else:
            restore_phase_state(resumed, sim, rec, servo, controller)
            z0, t0, end = float(resumed["z0"]), float(resumed["t0"]), int(resumed["end"])
        zf = z0 * (1.0 - prot.amplitude)

        def z(t):
            return zf + 0.5 * (z0 - zf) * (1.0 + math.cos(omega * t))

        def follow(s):
            # the rate that puts the height on the law at the end of the next chunk exactly
            servo(s)
            n = next_chunk(s, chunk, every, end)
            Lc = s.L.copy()
            Lc[ax, ax] = math.log(z(s.time - t0 + n * s.dt) / s.H[ax, ax]) / (n * s.dt)
            s.set_velocity_gradient(Lc)

        def state():
            return {"z0": z0, "t0": t0, "end": end, **phase_state(rec, servo)}

        def control(s):
            follow(s)
            self.maybe_checkpoint(s, "axial", state)

        if resumed is None:  # (resumed: the checkpoint holds the rate follow set)
            follow(sim)
        with self.progress_bar(total, sim) as bar:
            self.run_steps(
                sim, end - sim.step_count, rec, every, callback=control, chunk=chunk, bar=bar
            )
        self.info["omega"] = omega
        return rec

    @classmethod
    def results(cls, ds, cfg, late):
        """The servo's error: of the lateral stresses (axial), of sigma_yy (shear)."""
        if cfg.protocol.mode == "shear":
            return stress_error(ds["stress"].values[late, 1, 1], cfg.scene.pressure)
        return lateral_stress_error(ds, cfg, late)
