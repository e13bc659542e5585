"""The schemas of the application's input files (campaign, demo defaults), and every file's
schema by kind for ``micromacro schema KIND``.

Declared with :mod:`contracts.schema` (pydantic v2, unknown keys refused with the nearest
allowed name); :class:`micromacro.app.campaign.Campaign` and
:func:`micromacro.app.demo.load_defaults` validate with them, ``tools/build_schema_docs.py``
writes the key tables of ``docs/`` and the JSON Schemas of ``contracts/schemas/`` from them.

>>> from micromacro.app.schemas import KINDS, schema_of
>>> sorted(KINDS)
['campaign', 'card', 'demo', 'problem', 'protocol', 'scene']
>>> schema_of("campaign")["title"]
'CampaignFile'
"""

from __future__ import annotations

from typing import Any

from pydantic import model_validator

from contracts.schema import Flag, Integer, Real, Schema, Text, field, json_schema, rule

DEFAULT_TASK = "dem.protocols:run_protocol"


class CampaignTable(Schema):
    """The ``[campaign]`` table: what is swept and how often."""

    name: Text = field("campaign", "name of the campaign (and of its default folder)", min_length=1)
    sweep: dict[str, list[Any]] = field(
        {}, "a grid: flat protocol key -> list of values (every combination is run)"
    )
    points: list[dict[str, Any]] = field(
        [], "a list of points instead: tables of flat protocol keys, the same keys in each"
    )
    repetitions: Integer = field(1, "seeds per point: seed, seed + 1, ...", "1", ge=1)
    seed: Integer = field(0, "first seed", "1", ge=0)
    retries: Integer = field(1, "a run that raises is tried again this many times", "1", ge=0)
    task: Text = field(DEFAULT_TASK, "the function run per point, as 'module:function'")

    @model_validator(mode="after")
    def _one_design(self):
        if self.sweep and self.points:
            raise rule(None, None, "give either 'sweep' (a grid) or 'points' (a list)")
        if not self.sweep and not self.points:
            raise rule(None, None, "needs 'sweep' or 'points'")
        if ":" not in self.task:
            raise rule("task", self.task, "must be 'module:function'")
        if "seed" in self.sweep:
            raise rule("sweep.seed", self.sweep["seed"], "seeds come from 'repetitions' and 'seed'")
        for k, vals in self.sweep.items():
            if not vals:
                raise rule(f"sweep.{k}", vals, "must be a non-empty list")
            if len(set(map(repr, vals))) != len(vals):
                raise rule(f"sweep.{k}", vals, "repeated values")
        for n, p in enumerate(self.points):
            if set(p) != set(self.points[0]):
                raise rule(
                    f"points[{n}]",
                    sorted(p),
                    f"has other keys than the first point {sorted(self.points[0])}",
                )
        return self


class ClusterTable(Schema):
    """The optional ``[cluster]`` table: where the runs go."""

    address: Text | None = field(None, "address of an existing Dask scheduler")
    n_workers: Integer | None = field(None, "LocalCluster worker processes", "1", ge=1)
    threads_per_worker: Integer | None = field(None, "threads per worker", "1", ge=1)


class CampaignFile(Schema):
    """A campaign file: ``[campaign]``, the base ``[protocol]`` (flat keys of an element-test
    file, validated with each sweep point merged in) and ``[cluster]``."""

    campaign: CampaignTable = field(..., "the sweep")
    protocol: dict[str, Any] = field({}, "the base protocol, flat keys (docs/element-tests.md)")
    cluster: ClusterTable = field(ClusterTable(), "where to run")


# ------------------------------------------------------------------------------ demo
class DemoCg(Schema):
    """``[cg]``: the coarse-graining of the demo's trajectory."""

    kernel: Text = field("lucy", "coarse-graining kernel")
    width_diameters: Real = field(1.0, "kernel width w in mean particle diameters", "1", gt=0)
    grid: Integer = field(48, "grid points per axis over the cell", "1", ge=2)


class DemoFooting(Schema):
    """``[footing]``: the rigid strip footing of the continuum stage."""

    order: Integer = field(2, "element order", "1", ge=1, le=2)
    h_edge: Real = field(0.05, "element size at the footing's edge (footing width 1 m)", "m", gt=0)
    h_far: Real = field(0.5, "element size far from the footing", "m", gt=0)
    settlement: Real = field(0.1, "final settlement (raised to the limit load's)", "m", gt=0)
    rough: Flag = field(True, "rough (no slip) footing base")
    nominal_cohesion: Real = field(
        0.1,
        "c used if the card's is not significantly > 0, times the reference pressure",
        "1",
        ge=0,
    )


class DemoFootingAnisotropic(Schema):
    """``[footing_anisotropic]``: overrides of ``[footing]`` for the anisotropic model."""

    h_edge: Real | None = field(None, "overrides [footing] h_edge", "m", gt=0)
    h_far: Real | None = field(None, "overrides [footing] h_far", "m", gt=0)


class DemoCampaign(Schema):
    """``[campaign]``: seeds of both campaigns."""

    seed: Integer = field(1, "first seed of both campaigns", "1", ge=0)
    repetitions: Integer = field(1, "seeds per point", "1", ge=1)


class DemoFriction(Schema):
    """``[friction]``: campaign 1, a grid over contact friction and confinement."""

    mu: list[Real] = field(..., "contact friction values of the grid", "1", min_length=1)
    pressure: list[Real] = field(
        ..., "confining pressures of the grid", "Pa (N/m in 2D)", min_length=1
    )


class DemoState(Schema):
    """``[state]``: the biaxial run written as a trajectory."""

    mu: Real = field(0.5, "contact friction of the trajectory run", "1", ge=0)
    pressure: Real = field(200.0, "its confining pressure", "Pa (N/m in 2D)", gt=0)
    trajectory_every: Integer = field(10, "a frame every this many samples", "1", ge=1)


class DemoHeldout(Schema):
    """``[heldout]``: the held-out DEM test and the models that predict it."""

    model_config = {"extra": "allow"}  # further flat protocol keys of the held-out test
    models: list[Text] = field(..., "the card's models that predict it", min_length=1)


class DemoConfig(Schema):
    """The demo's defaults (``micromacro/app/data/demo.toml``, after ``[quick]``)."""

    protocol: dict[str, Any] = field(..., "base element test of every DEM run (flat keys)")
    campaign: DemoCampaign = field(DemoCampaign(), "seeds of the campaigns")
    friction: DemoFriction = field(..., "campaign 1: grid over friction and pressure")
    cohesive: dict[str, Any] = field(
        ..., "campaign 2: the adhesive point (flat keys; 'pressure' and 'strain' are swept)"
    )
    state: DemoState = field(DemoState(), "the trajectory run")
    cg: DemoCg = field(DemoCg(), "coarse-graining of the trajectory")
    heldout: DemoHeldout = field(..., "the held-out prediction")
    footing: DemoFooting = field(DemoFooting(), "the continuum footing")
    footing_anisotropic: DemoFootingAnisotropic = field(
        DemoFootingAnisotropic(), "the same footing with the anisotropic model"
    )
    quick: Flag = field(False, "the reduced run (set by --quick)")

    @model_validator(mode="after")
    def _swept(self):
        for k in ("pressure", "strain"):
            v = self.cohesive.get(k)
            if not isinstance(v, list) or not v:
                raise rule(f"cohesive.{k}", v, "must be a non-empty list (it is swept)")
        return self


# ------------------------------------------------------------------------------ every kind
def _scene():
    from dem.schema import SceneFile

    return SceneFile


def _protocol():
    from dem.protocols import config  # noqa: F401 - registers the protocol types
    from dem.protocols.schema import file_schema

    return file_schema()


def _problem():
    from continuum.schema import problem_file_schema

    return problem_file_schema()


def _card():
    from constitutive.schema import CardFile

    return CardFile


#: every input file by kind: (schema factory, what the file is)
KINDS = {
    "scene": (_scene, "a DEM scene TOML (micromacro run)"),
    "protocol": (_protocol, "an element-test TOML (micromacro run, predict)"),
    "campaign": (lambda: CampaignFile, "a campaign TOML (micromacro campaign)"),
    "problem": (_problem, "a continuum problem TOML (micromacro solve)"),
    "card": (_card, "a material card JSON (micromacro fit writes it, solve reads it)"),
    "demo": (lambda: DemoConfig, "the demo defaults TOML (micromacro demo)"),
}


def schema_model(kind: str) -> type[Schema]:
    """The schema of one kind of input file (one of :data:`KINDS`)."""
    if kind not in KINDS:
        raise ValueError(f"schema kind {kind!r}: must be one of {', '.join(KINDS)}")
    return KINDS[kind][0]()


def schema_of(kind: str) -> dict:
    """The JSON Schema of one kind of input file."""
    return json_schema(schema_model(kind))


def main(argv: list[str] | None = None) -> int:
    """``micromacro schema KIND``: print the JSON Schema of an input file, for editors."""
    import argparse

    from contracts.schema import json_schema_text

    ap = argparse.ArgumentParser(
        prog="micromacro schema", description="Print the JSON Schema of an input file."
    )
    ap.add_argument("kind", choices=list(KINDS), help="the kind of file")
    a = ap.parse_args(argv)
    print(json_schema_text(schema_model(a.kind)), end="")
    return 0
