"""``type = "simple_shear"``: Lees-Edwards simple shear of the periodic cell."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dem.protocols.config import Protocol
from dem.protocols.drivers import (
    Driver,
    controller_state,
    next_chunk,
    phase_state,
    register,
    restore_phase_state,
    stress_error,
)
from dem.timeseries import Recorder


@dataclass(frozen=True)
class SimpleShear(Protocol):
    """Simple shear of the periodic cell (Lees-Edwards), ``L = [[0, gamma_dot], [0, 0]]`` (x
    velocity grows along y; in 3D the x-y plane), to shear strain ``strain`` (gamma).

    ``pressure_control``: hold sigma_yy at the scene pressure by the cell servo (constant
    pressure); otherwise the volume is constant."""

    type: str = "simple_shear"
    strain: float = 1.0
    pressure_control: bool = True


@register
class SimpleShearDriver(Driver):
    """Simple shear to ``strain`` at the set rate on the prepared sample; the shear loop
    (:meth:`simple_shear`) also serves cyclic shear (:mod:`dem.protocols.cyclic`)."""

    config = SimpleShear
    checkpointable = True

    def drive(self, sim):
        """Shear the prepared sample; returns ``(sim, rec)``."""
        return sim, self.simple_shear(sim)

    def simple_shear(self, sim, amplitude_law=None, duration=None):
        """Lees-Edwards simple shear ``L = [[0, gd], [0, 0]]`` (x-y plane); sigma_yy held at
        the scene pressure when ``pressure_control`` (and always for cyclic shear)."""
        prot, spec, d = self.prot, self.spec, self.d
        units = "Pa" if d == 3 else "N m-1"
        hold = amplitude_law is not None or prot.pressure_control
        resumed = self.resumed_state("shear")  # continuing from a checkpoint of this phase
        controller = controller_state(sim)
        servo = self.servo(sim, [1], lambda s: [spec.pressure]) if hold else None
        extra_def = {
            "shear_strain": ("1", "shear strain gamma = integral of L_xy dt"),
            "stress_ratio": ("1", "effective friction -sigma_xy / sigma_yy"),
            "shear_stress": (units, "shear stress -sigma_xy (compression positive sigma)"),
        }
        rec = Recorder(sim, density=spec.density, extra=extra_def)
        gamma = [0.0]
        t_last = [sim.time]
        if resumed is not None:
            restore_phase_state(resumed, sim, rec, servo, controller)
            gamma[0], t_last[0] = float(resumed["gamma"]), float(resumed["t_last"])
        span = {}  # the end step (and, cyclic, the start time t0) of the shear

        def state():
            return {"gamma": gamma[0], "t_last": t_last[0], **span, **phase_state(rec, servo)}

        def control(s, before=None):
            if before is not None:
                before(s)
            self.maybe_checkpoint(s, "shear", state)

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
            total = prot.strain / (self.rate * sim.dt)
            if resumed is None:
                sim.set_velocity_gradient(L)
                rec.observe(sim, **extra(sim))
                span["end"] = sim.step_count + int(total)
            else:  # the velocity gradient is the checkpoint's
                span["end"] = int(resumed["end"])
            with self.progress_bar(total, sim) as bar:
                self.run_steps(
                    sim,
                    span["end"] - sim.step_count,
                    rec,
                    total / prot.outputs,
                    callback=lambda s: control(s, servo),
                    chunk=200,
                    bar=bar,
                    extra=extra,
                )
            return rec
        # cyclic: gamma(t) = A sin(w t), L_xy per chunk so that gamma follows the law
        total = int(duration / sim.dt)
        if resumed is None:
            rec.observe(sim, **extra(sim))
            span.update(t0=sim.time, end=sim.step_count + total)
        else:
            span.update(t0=float(resumed["t0"]), end=int(resumed["end"]))
        t0, end = span["t0"], span["end"]
        every = max(1, int(total / prot.outputs))
        chunk = 100

        def follow(s):
            servo(s)
            advance_gamma(s)
            n = next_chunk(s, chunk, every, end)
            Lc = s.L.copy()
            Lc[0, 1] = (amplitude_law(s.time - t0 + n * s.dt) - gamma[0]) / (n * s.dt)
            s.set_velocity_gradient(Lc)

        if resumed is None:
            follow(sim)  # (resumed: the checkpoint holds the rate follow set for this chunk)
        with self.progress_bar(total, sim) as bar:
            self.run_steps(
                sim,
                end - sim.step_count,
                rec,
                every,
                callback=lambda s: control(s, follow),
                chunk=chunk,
                bar=bar,
                extra=extra,
            )
        return rec

    @classmethod
    def results(cls, ds, cfg, late):
        """The servo's error on sigma_yy (with ``pressure_control``), the steady effective
        friction (mean of ``-sigma_xy/sigma_yy`` over the second half) and its standard error
        (samples taken as correlated over five)."""
        out = {}
        if cfg.protocol.pressure_control:
            out.update(stress_error(ds["stress"].values[late, 1, 1], cfg.scene.pressure))
        mu = ds["stress_ratio"].values
        half = mu[ds.sizes["time"] // 2 :]
        out["effective_friction_steady"] = float(np.mean(half))
        out["effective_friction_sem"] = float(np.std(half) / math.sqrt(max(half.size / 5, 1)))
        return out
