"""micromacro: from particle contacts to continuum fields (coarse-graining, averages, moduli).

Two layers:

- The library: :mod:`micromacro.trajectory` (contract 1: read, validate, write),
  :mod:`micromacro.cg` (coarse-grained fields, contract 3), :mod:`micromacro.averages`
  (volume averages), :mod:`micromacro.moduli` (affine estimate and strain probes) and
  :mod:`micromacro.readers` (LAMMPS dumps). It reads the trajectory contract of any DEM and
  imports nothing of ours but :mod:`contracts` (the variable tables); nor does it load Dask or
  tqdm unless asked to (a ``client``, a progress bar).
- The application, :mod:`micromacro.app`: the ``micromacro`` command, campaigns, the demo, its
  report, the DEM strain probes and the peer-code runners. It is the only part that imports
  :mod:`dem`, :mod:`constitutive` or :mod:`continuum`, and reaches :mod:`dem` through its
  public API only.

``tests/test_imports.py`` checks both rules.
"""

__version__ = "0.1.0"
