"""The material card: contract 4 between ``constitutive`` and ``continuum``.

A card is a JSON file (and the same content as netCDF attributes) that lists every
fitted macroscopic parameter with its value, standard error, units, the data and model
it was fitted from, and its range of validity; plus the micro parameters of the DEM
campaign it was fitted for and the provenance of the fit.

Layout of the JSON document::

    {
      "format": "micromacro-material-card",
      "version": 1,
      "name": "...",
      "parameters": {
        "friction_angle": {"value": 0.52, "stderr": 0.01, "units": "rad",
                           "model": "mohr-coulomb", "source": "campaign.nc",
                           "validity": {"pressure": [1e3, 1e5]},
                           "description": "peak friction angle",
                           "quality": {"valid": true, "flags": {}}},
        ...
      },
      "micro": {"mu": 0.5, "k1_over_k2": 0.5, ...},
      "provenance": {"package_version": "...", "created": "...", ...}
    }

Stresses are positive in compression. Units are read (:mod:`constitutive.units`): an
entry may be given in any unit of that table (``kPa``, ``deg``, ``mm``, ``g/cm^3``, ...) and
is converted to SI when the card is made or loaded; any other unit is refused naming the
entry. A card holds SI only: angles in rad, stresses in Pa (3D) or N/m (2D, force per unit
length; moduli likewise), densities in kg/m^3 (3D) or kg/m^2 (2D, mass per unit area).

Densities: a card names the quantities apart, ``particle_density`` (of the grains) and
``solid_fraction`` (volume, 2D area, fraction); :meth:`MaterialCard.bulk_density` is their
product, which every continuum model uses for the weight of the material. A bare
``density`` entry (older cards, whose readers disagreed on its meaning) is refused by name.

Quality: an entry fitted by ``constitutive`` carries ``quality = {"valid": bool, "flags":
{code: why}}``; :data:`BLOCKING` flags make it invalid (:meth:`MaterialCard.invalid`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar

from constitutive.schema import FORMAT, VERSION, CardFile, Entry
from contracts.atomic import write_text_atomic
from contracts.schema import plain, validate


class CardError(ValueError):
    """A material card is malformed or lacks what a model needs."""


#: quality flags that make an entry invalid (``micromacro fit`` refuses to write the card)
BLOCKING = {
    "no_stderr": "the fit gave no standard error",
    "relative_stderr": "standard error larger than the value",
    "at_bound": "a parameter at (within one standard error of) a bound of its law",
    "reduced_chi_square": "residuals too large for the data's stated noise",
    "degenerate": "built from degenerate fits",
    "did_not_converge": "the fit did not converge",
    "inconsistent": "contradicts another entry of the card (the reason names it)",
}
#: quality flags that inform but do not invalidate
INFORMATIVE = {
    "consistent_with_zero": "not significantly positive: stored as max(value, 0), with its error",
    "negative_clipped": "significantly negative (a curved envelope): stored as 0, with its error",
    "dropped_tests": "some per-test fits were degenerate and left out of the mean",
}

#: entry names a card refuses, with what to write instead
RENAMED = {
    "density": (
        "'density' is ambiguous (the grains' density or the bulk density?): write "
        "'particle_density' (of the grains, kg/m^3; kg/m^2 in 2D) and 'solid_fraction' (1) "
        "instead; the bulk density is their product (MaterialCard.bulk_density)"
    ),
    "volume_fraction": (
        "'volume_fraction' is named 'solid_fraction' in a card (the volume, 2D area, "
        "fraction of the solid): rename the entry"
    ),
}


@dataclass(frozen=True)
class Parameter:
    """One fitted parameter of a material card.

    Parameters
    ----------
    value : float
        Best-fit value, in ``units``.
    stderr : float or None
        One-sigma standard error from the fit (None when the fit could not estimate it).
    units : str
        Units of ``value`` and ``stderr``: one of :data:`constitutive.units.UNITS` (``"1"``
        for dimensionless, ``"rad"`` or ``"deg"`` for angles, ``"Pa"``, ``"kPa"``, ``"N/m"``,
        ...). A :class:`MaterialCard` converts them to SI.
    model : str
        The law the parameter belongs to (e.g. ``"mu(I)"``, ``"cohesion"``).
    source : str
        The data it came from (file name, dataset, sweep point).
    validity : dict
        Range of validity as ``{quantity: [low, high]}`` in SI units.
    description : str
        One line saying what the parameter is.
    quality : dict
        ``{"valid": bool, "flags": {code: why}, ...}`` for a fitted entry (empty: not judged,
        as for an input or a hand-written entry); see :data:`BLOCKING`.
    """

    value: float
    stderr: float | None = None
    units: str = "1"
    model: str = ""
    source: str = ""
    validity: dict[str, list[float]] = field(default_factory=dict)
    description: str = ""
    quality: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        validate(Entry, plain(self), where="parameter", error=CardError)

    def to_dict(self) -> dict[str, Any]:
        return {
            "value": float(self.value),
            "stderr": None if self.stderr is None else float(self.stderr),
            "units": self.units,
            "model": self.model,
            "source": self.source,
            "validity": {k: [float(a), float(b)] for k, (a, b) in self.validity.items()},
            "description": self.description,
            "quality": self.quality,
        }

    @property
    def flags(self) -> dict[str, str]:
        """The quality flags of the entry, ``{code: why}`` (empty when none)."""
        return dict(self.quality.get("flags", {}))

    @property
    def valid(self) -> bool:
        """False when a :data:`BLOCKING` flag is set."""
        return not any(k in BLOCKING for k in self.flags)

    def in_si(self, name: str, expect: tuple[str, ...] = ()) -> Parameter:
        """This entry with value, stderr and units in SI; a bad unit is refused naming ``name``."""
        from constitutive.units import UnitError, to_si

        try:
            v, u, f = to_si(self.value, self.units, expect)
        except UnitError as e:
            raise CardError(f"card entry {name!r}: {e}") from None
        if f == 1.0 and u == self.units:
            return self
        s = None if self.stderr is None else float(self.stderr) * f
        return replace(self, value=v, stderr=s, units=u)


@dataclass(frozen=True)
class MaterialCard:
    """A set of fitted macroscopic parameters with their provenance (contract 4).

    Use :meth:`require` in any consumer to refuse a card that lacks a parameter by name.
    On construction every entry's units are read and converted to SI (value and standard
    error); a unit not in :data:`constitutive.units.UNITS`, or one of the wrong quantity for
    a known entry (a ``friction_angle`` in ``Pa``), is a :class:`CardError` naming the entry,
    the unit and the accepted ones. Entries of :data:`RENAMED` are refused by name.
    """

    parameters: dict[str, Parameter]
    micro: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)
    name: str = "material"

    def __post_init__(self):
        from constitutive.builder import PARAMETERS
        from constitutive.units import quantity

        for k in self.parameters:
            if k in RENAMED:
                raise CardError(f"material card {self.name!r}: {RENAMED[k]}")
        out = {}
        for k, p in self.parameters.items():
            if not isinstance(p, Parameter):
                raise CardError(f"card entry {k!r} is not a Parameter: {p!r}")
            expect = ()
            if k in PARAMETERS:
                expect = tuple(dict.fromkeys(quantity(u) for u in PARAMETERS[k][:2]))
            out[k] = p.in_si(k, expect)
        dims = {
            k: ("2D" if quantity(p.units).endswith("_2d") else "3D")
            for k, p in out.items()
            if quantity(p.units) in ("stress", "stress_2d", "density", "density_2d")
        }
        if len(set(dims.values())) > 1:
            raise CardError(
                f"material card {self.name!r} mixes 2D units (N/m, kg/m^2) and 3D units "
                f"(Pa, kg/m^3): {dims}"
            )
        object.__setattr__(self, "parameters", out)

    def __repr__(self) -> str:
        """A few lines: the card's name and size, then one line per entry (value, standard
        error, SI units, the model's name; an entry's quality flags, the blocking ones as
        INVALID), at most :attr:`REPR_ROWS`."""
        n = len(self.parameters)
        bad = self.invalid()
        head = f"MaterialCard {self.name!r}: {n} entries"
        if bad:
            head += f", {len(bad)} invalid ({', '.join(sorted(bad))})"
        rows = [head]
        width = max((len(k) for k in self.parameters), default=0)
        for k in sorted(self.parameters)[: self.REPR_ROWS]:
            p = self.parameters[k]
            err = "" if p.stderr is None else f" +- {p.stderr:.2g}"
            unit = "" if p.units == "1" else f" {p.units}"
            if k in bad:
                flag = f"  INVALID: {', '.join(sorted(bad[k]))}"
            else:
                flag = f"  flags: {', '.join(sorted(p.flags))}" if p.flags else ""
            model = p.model.split(":")[0].split(",")[0].split(" (")[0]
            model = f"  ({model[:29] + '...' if len(model) > 32 else model})" if model else ""
            rows.append(f"  {k:<{width}} = {p.value:.4g}{err}{unit}{model}{flag}")
        if n > self.REPR_ROWS:
            rows.append(f"  ... {n - self.REPR_ROWS} more (card.to_dict() has them all)")
        return "\n".join(rows)

    REPR_ROWS: ClassVar[int] = 25

    def __getitem__(self, key: str) -> float:
        return self.require(key)[key]

    def __contains__(self, key: str) -> bool:
        return key in self.parameters

    def require(self, *names: str, model: str = "") -> dict[str, float]:
        """Return the values of ``names``; raise :class:`CardError` naming every missing one.

        Parameters
        ----------
        *names : str
            Parameter names the consumer needs.
        model : str, optional
            The consumer's model, quoted in the error message.
        """
        missing = [n for n in names if n not in self.parameters]
        if missing:
            who = f" for {model}" if model else ""
            raise CardError(
                f"material card {self.name!r} lacks {', '.join(map(repr, missing))}{who}; "
                f"it has {sorted(self.parameters)}"
            )
        return {n: float(self.parameters[n].value) for n in names}

    def bulk_density(self, model: str = "") -> float:
        """The bulk density ``solid_fraction * particle_density``, kg/m^3 (kg/m^2 in 2D).

        The one accessor every continuum model uses for the weight of the material; a card
        that lacks either entry is refused naming it (and ``model``).
        """
        v = self.require("solid_fraction", "particle_density", model=model)
        return v["solid_fraction"] * v["particle_density"]

    def invalid(self) -> dict[str, dict[str, str]]:
        """Entries with a :data:`BLOCKING` quality flag: ``{name: {code: why}}``."""
        return {
            k: {c: w for c, w in p.flags.items() if c in BLOCKING}
            for k, p in self.parameters.items()
            if not p.valid
        }

    def with_parameters(self, **params: Parameter) -> MaterialCard:
        """A new card with ``params`` added or replaced."""
        merged = dict(self.parameters)
        merged.update(params)
        return MaterialCard(merged, dict(self.micro), dict(self.provenance), self.name)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": VERSION,
            "name": self.name,
            "parameters": {k: p.to_dict() for k, p in sorted(self.parameters.items())},
            "micro": self.micro,
            "provenance": self.provenance,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MaterialCard:
        """A card from its JSON document (checked against :class:`constitutive.schema.CardFile`)."""
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            got = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise CardError(f"not a material card: format is {got!r}, want {FORMAT!r}")
        validate(CardFile, d, error=CardError)
        params = {k: Parameter(**p) for k, p in d.get("parameters", {}).items()}
        return cls(params, d.get("micro", {}), d.get("provenance", {}), d.get("name", "material"))

    def save(self, path: str | os.PathLike) -> Path:
        """Write the card as JSON atomically (temporary file, then rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        return write_text_atomic(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> MaterialCard:
        """Read a card from JSON; a malformed file is a :class:`CardError` naming the file."""
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise CardError(f"cannot read material card {str(path)!r}: {e}") from e
        try:
            return cls.from_dict(d)
        except CardError as e:
            raise CardError(f"{Path(path).name}: {e}") from None

    def to_attrs(self) -> dict[str, str]:
        """The card as netCDF attributes (one JSON string, as DESIGN contract 4 asks)."""
        return {"material_card": json.dumps(self.to_dict())}
