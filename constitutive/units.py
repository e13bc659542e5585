"""The units a material card accepts, and their conversion to SI (one explicit table).

Every entry of a card (contract 4) states its ``units``; :class:`~constitutive.card.MaterialCard`
reads them when a card is made or loaded: a unit of :data:`UNITS` is converted to the SI unit
of its quantity (value and standard error multiplied by the factor), anything else is refused
naming the entry, the unit and the accepted spellings. A card stores every entry in SI:

==================  ==========================================  ============
quantity            accepted                                    stored as
==================  ==========================================  ============
dimensionless       ``1``, ``-``, ``dimensionless``, ``""``      ``1``
angle               ``rad``, ``deg``                            ``rad``
stress (3D)         ``Pa``, ``kPa``, ``MPa``, ``GPa``           ``Pa``
stress (2D)         ``N/m``, ``kN/m`` (force per unit length)    ``N/m``
density (3D)        ``kg/m^3``, ``kg/m3``, ``kg m-3``, ``g/cm^3``  ``kg/m^3``
density (2D)        ``kg/m^2``, ``kg/m2``, ``kg m-2``             ``kg/m^2``
length              ``m``, ``mm``, ``um``                       ``m``
time                ``s``                                       ``s``
==================  ==========================================  ============

No units library is needed for this: the card's quantities are few, and a table that lists
them is easier to check than a parser that accepts any expression.
"""

from __future__ import annotations

import math

#: SI unit of each quantity (what a card stores)
SI: dict[str, str] = {
    "dimensionless": "1",
    "angle": "rad",
    "stress": "Pa",
    "stress_2d": "N/m",
    "density": "kg/m^3",
    "density_2d": "kg/m^2",
    "length": "m",
    "time": "s",
}

#: accepted spelling -> (quantity, factor to the SI unit of the quantity)
UNITS: dict[str, tuple[str, float]] = {
    "1": ("dimensionless", 1.0),
    "-": ("dimensionless", 1.0),
    "dimensionless": ("dimensionless", 1.0),
    "": ("dimensionless", 1.0),
    "rad": ("angle", 1.0),
    "deg": ("angle", math.pi / 180.0),
    "Pa": ("stress", 1.0),
    "kPa": ("stress", 1e3),
    "MPa": ("stress", 1e6),
    "GPa": ("stress", 1e9),
    "N/m": ("stress_2d", 1.0),
    "kN/m": ("stress_2d", 1e3),
    "kg/m^3": ("density", 1.0),
    "kg/m3": ("density", 1.0),
    "kg m-3": ("density", 1.0),
    "g/cm^3": ("density", 1e3),
    "kg/m^2": ("density_2d", 1.0),
    "kg/m2": ("density_2d", 1.0),
    "kg m-2": ("density_2d", 1.0),
    "m": ("length", 1.0),
    "mm": ("length", 1e-3),
    "um": ("length", 1e-6),
    "s": ("time", 1.0),
}


class UnitError(ValueError):
    """A unit that is not in :data:`UNITS`, or one of another quantity than expected."""


def quantity(units: str) -> str:
    """The quantity (a key of :data:`SI`) that ``units`` measures; :class:`UnitError` if unknown."""
    try:
        return UNITS[str(units).strip()][0]
    except KeyError:
        raise UnitError(f"units {units!r} are not accepted; accepted: {accepted()}") from None


def accepted(*quantities: str) -> list[str]:
    """The accepted spellings of ``quantities`` (default: all), in table order."""
    return [u for u, (q, _) in UNITS.items() if not quantities or q in quantities]


def to_si(value: float, units: str, expect: tuple[str, ...] = ()) -> tuple[float, str, float]:
    """Convert ``value`` in ``units`` to SI.

    Parameters
    ----------
    value : float
        The number, in ``units``.
    units : str
        One of :data:`UNITS`.
    expect : tuple of str, optional
        Quantities the value may be (e.g. ``("stress", "stress_2d")``); another one is a
        :class:`UnitError`.

    Returns
    -------
    (value_si, si_units, factor)
        ``value_si = value * factor``.
    """
    q = quantity(units)
    if expect and q not in expect:
        raise UnitError(
            f"units {units!r} measure {q.replace('_', ' ')}, not "
            f"{' or '.join(e.replace('_', ' ') for e in expect)}; accepted: {accepted(*expect)}"
        )
    factor = UNITS[str(units).strip()][1]
    return float(value) * factor, SI[q], factor
