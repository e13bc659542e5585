"""The application layer: the ``micromacro`` command and what it drives.

:mod:`micromacro.app.cli` (the front door, dispatching to each package's command),
:mod:`micromacro.app.campaign` (sweeps of element tests on Dask), :mod:`micromacro.app.demo`
(the whole chain in one run) and :mod:`micromacro.app.report` (its report),
:mod:`micromacro.app.cg_cli` (``micromacro cg``), :mod:`micromacro.app.probes` (elastic moduli
of a DEM state) and :mod:`micromacro.app.peers` (runners for independent codes).

This layer may import every package of ours (it is the front door); the library beside it
(:mod:`micromacro.cg`, :mod:`micromacro.trajectory`, ...) never imports it. It reaches
:mod:`dem` through its public API only: no private module or name, no engine arrays.
"""
