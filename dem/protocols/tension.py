"""``type = "tension"``: uniaxial tension / compression-tension of a (cohesive) sample."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dem.protocols.drivers import register
from dem.protocols.strain_paths import StrainPath, StrainPathDriver


@dataclass(frozen=True)
class Tension(StrainPath):
    """Uniaxial tension / compression-tension of a (cohesive) sample: strain along the last
    axis following ``path`` (negative = extension), the other axes held at ``lateral_pressure``
    [Pa; N/m in 2D] by the servo (default 0: free). E.g. ``path = [0.02, -0.05]``."""

    type: str = "tension"
    strain: float = -0.05
    lateral_pressure: float = 0.0


@register
class TensionDriver(StrainPathDriver):
    """The axial strain path (negative: extension), the lateral axes held at
    ``lateral_pressure``."""

    config = Tension

    def lateral_target(self):
        """``protocol.lateral_pressure`` on every lateral axis."""
        d, p = self.d, self.prot.lateral_pressure
        return lambda s: np.full(d - 1, p)
