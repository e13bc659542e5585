"""Unit strings of the contracts (UDUNITS/CF spelling) as dimensions over kg, m, s.

Only coherent SI units are understood: ``kg``, ``m``, ``s``, ``N``, ``Pa``, ``J``, ``W``,
``rad`` (dimensionless) and ``1``, with integer powers written ``m2``, ``m^2`` or ``m**2``,
products separated by spaces, ``.`` or ``*``, and at most one ``/``: ``"m s-1"``, ``"m/s"``
and ``"m.s^-1"`` are one unit. A prefixed or non-SI unit (``kPa``, ``g``, ``furlong``) is not
understood, so a validator refuses it rather than reading a value 1000 times off.
"""

from __future__ import annotations

import re

#: exponents of (kg, m, s) of every understood symbol
SYMBOLS: dict[str, tuple[int, int, int]] = {
    "1": (0, 0, 0),
    "rad": (0, 0, 0),
    "kg": (1, 0, 0),
    "m": (0, 1, 0),
    "s": (0, 0, 1),
    "N": (1, 1, -2),
    "Pa": (1, -1, -2),
    "J": (1, 2, -2),
    "W": (1, 2, -3),
}

_TOKEN = re.compile(r"^([A-Za-z]+|1)(?:\^)?([+-]?\d+)?$")


class UnitsError(ValueError):
    """A unit string that is not a coherent SI unit of the contracts."""


def dimensions(units: str) -> tuple[int, int, int]:
    """Exponents ``(kg, m, s)`` of a unit string.

    Parameters
    ----------
    units : str
        E.g. ``"N m-1"``, ``"kg m2"``, ``"m/s"``, ``"1"`` (``""`` is dimensionless too).

    Returns
    -------
    tuple of int
        Powers of kilogram, metre and second (``"N m-1"`` -> ``(1, 0, -2)``).

    Raises
    ------
    UnitsError
        For a symbol that is not listed in :data:`SYMBOLS` (prefixes are not understood).
    """
    text = str(units).strip().replace("**", "^")
    if text.count("/") > 1:
        raise UnitsError(f"units {units!r}: more than one '/'")
    parts = text.split("/")
    total = [0, 0, 0]
    for sign, part in zip((1, -1), parts, strict=False):
        for tok in re.split(r"[\s.*]+", part.strip()):
            if not tok:
                continue
            m = _TOKEN.match(tok)
            if not m or m.group(1) not in SYMBOLS or (m.group(1) == "1" and m.group(2)):
                raise UnitsError(
                    f"units {units!r}: {tok!r} is not a coherent SI unit "
                    f"({', '.join(SYMBOLS)} with integer powers)"
                )
            power = sign * int(m.group(2) or 1)
            for k, e in enumerate(SYMBOLS[m.group(1)]):
                total[k] += power * e
    return tuple(total)


def same_units(a: str, b: str) -> bool:
    """True if the unit strings ``a`` and ``b`` are the same coherent SI unit."""
    try:
        return dimensions(a) == dimensions(b)
    except UnitsError:
        return False
