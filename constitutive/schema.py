"""The schema of a material card (contract 4), declared once (see :mod:`contracts.schema`).

:class:`CardFile` is the JSON document :meth:`constitutive.card.MaterialCard.load` reads,
:class:`Entry` one parameter of it. What needs the units table (an entry's units parsed and
converted to SI, 2D and 3D units not mixed, a renamed entry such as ``density``) is checked by
:class:`~constitutive.card.MaterialCard` itself, after the schema.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import model_validator

from contracts.schema import Real, Schema, Text, field, rule

FORMAT = "micromacro-material-card"
VERSION = 1


class Entry(Schema):
    """One parameter of a card: ``parameters.NAME``."""

    value: Real = field(..., "best-fit value, in units")
    stderr: Real | None = field(None, "one-sigma standard error (none: not estimated)", ge=0)
    units: Text = field("1", "units of value and stderr (converted to SI when read)")
    model: Text = field("", "the law the parameter belongs to")
    source: Text = field("", "the data it came from")
    validity: dict[str, list[Real]] = field({}, "range of validity {quantity: [low, high]}, SI")
    description: Text = field("", "what the parameter is")
    quality: dict[str, Any] = field({}, "{valid, flags: {code: why}} of a fitted entry")

    @model_validator(mode="after")
    def _ranges(self):
        for k, v in self.validity.items():
            if len(v) != 2 or not v[0] <= v[1]:
                raise rule(f"validity.{k}", v, "must be [low, high] with low <= high")
        return self


class CardFile(Schema):
    """A material card JSON file."""

    format: Literal[FORMAT] = field(..., "the file kind")
    version: Literal[VERSION] = field(..., "the card layout's version")
    name: Text = field("material", "name of the card")
    parameters: dict[str, Entry] = field({}, "the entries, by name")
    micro: dict[str, Any] = field({}, "micro parameters of the DEM campaign it was fitted for")
    provenance: dict[str, Any] = field({}, "package version, date, inputs of the fit")
