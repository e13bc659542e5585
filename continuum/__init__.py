"""continuum: process-scale boundary-value problems with scikit-fem from a material card.

- :mod:`continuum.elastoplastic` — quasi-static small-strain elasto-plasticity (plane
  strain, axisymmetric): Drucker-Prager and Mohr-Coulomb return mapping with consistent
  tangents, P1/P2 triangles, Newton with line search and automatic step control; the
  biaxial, footing, slope and die problems.
- :mod:`continuum.flow` — steady dense granular flow (mu(I), nonlocal fluidity).
- :mod:`continuum.io` — datasets (netCDF, CF-1.10, compression positive) and, for every
  problem, VTK (.vtu) and XDMF files through meshio.
- :mod:`continuum.schema` — the problem file's schema (every key, its range and units) and
  the package's one ``ConfigError``.
- :mod:`continuum.cli` — ``micromacro solve PROBLEM.toml [--card CARD.json] [--out DIR]``,
  with the files chosen by the problem file's ``[output] formats``.

Public inputs and outputs use the project convention: SI units, stress and strain
positive in compression.
"""

__version__ = "0.1.0"
