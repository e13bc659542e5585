"""``type = "prepare"``: only the preparation of the sample (its compression is the series)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dem.protocols.config import Protocol
from dem.protocols.drivers import Driver, particle_volumes, register


@dataclass(frozen=True)
class Prepare(Protocol):
    """Only the preparation: random gas, isotropic compression to the scene pressure (or to
    ``volume_fraction``), relaxation. The time series covers the compression."""

    type: str = "prepare"
    volume_fraction: float | None = None


@register
class PrepareDriver(Driver):
    """The periodic preparation recorded from the gas on; then, with ``volume_fraction``,
    an isotropic strain to that volume fraction and 5000 steps at rest."""

    config = Prepare

    def start(self):
        """The preparation itself, recorded: ``(sim, rec)``."""
        return self.prepare(rec_prep=True)

    def drive(self, sample):
        """To ``volume_fraction`` if given (else nothing more); returns ``(sim, rec)``."""
        sim, rec = sample
        if self.prot.volume_fraction is not None:
            rec = self._to_volume_fraction(sim, rec, self.prot.volume_fraction)
        return sim, rec

    def _to_volume_fraction(self, sim, rec, phi):
        d = self.d
        pv = float(np.sum(particle_volumes(sim)))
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
