"""The parts of the DEM kernel template, by concept; :func:`dem.kernels.template_source` puts
them together with the head :mod:`dem._kernel` into one module per feature set."""
