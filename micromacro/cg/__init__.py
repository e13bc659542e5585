"""Spatial coarse-graining of particle data into continuum fields (contract 3).

:mod:`micromacro.cg.kernels` (kernels and their exact branch integrals),
:mod:`micromacro.cg.engine` (Numba scatter loops), :mod:`micromacro.cg.fields`
(:class:`CoarseGrainer`, :class:`Grid`), :mod:`micromacro.cg.stream` (frame-by-frame
processing of files larger than memory, optionally on Dask).
"""

from micromacro.cg.fields import (
    CellGrid,
    CGWidthWarning,
    CoarseGrainer,
    Grid,
    coarse_grain,
    integrate,
)
from micromacro.cg.kernels import Kernel

__all__ = [
    "CGWidthWarning",
    "CellGrid",
    "CoarseGrainer",
    "Grid",
    "Kernel",
    "coarse_grain",
    "integrate",
]
