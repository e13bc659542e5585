"""The file contracts between the packages, as one table (pure data) and its validator.

Every writer takes its variables' dims, ``units`` and ``long_name`` from here, and every
reader validates with :func:`validate`; ``dem``, ``micromacro``, ``constitutive`` and
``continuum`` may all import this package, which imports nothing of ours.

>>> from contracts import TIMESERIES
>>> TIMESERIES["stress"].units(2), TIMESERIES["kinetic_energy"].units(2)
('N m-1', 'J')

See :mod:`contracts.table` for the units convention in 2D (forces N, masses kg, stresses
N m-1, energies J) and ``docs/contracts.md`` for the tables.
"""

from contracts.table import (
    CONTRACTS,
    FIELDS,
    HISTORY,
    LEGACY_UNITS,
    QUANTITIES,
    TIMESERIES,
    TRAJECTORY,
    Contract,
    Variable,
)
from contracts.units import UnitsError, dimensions, same_units
from contracts.validate import ContractError, ContractWarning, check_units, dimension_of, validate

__all__ = [
    "CONTRACTS",
    "FIELDS",
    "HISTORY",
    "LEGACY_UNITS",
    "QUANTITIES",
    "TIMESERIES",
    "TRAJECTORY",
    "Contract",
    "ContractError",
    "ContractWarning",
    "UnitsError",
    "Variable",
    "check_units",
    "dimension_of",
    "dimensions",
    "same_units",
    "validate",
]
