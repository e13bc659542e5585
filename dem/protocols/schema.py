"""The schema of a protocol file (``[protocol]`` and ``[scene]``), declared once.

:data:`SCENE_KEYS` and :data:`PROTOCOL_KEYS` give every key its type, range, units and one
line of documentation; the defaults are those of the dataclasses (:class:`SceneSpec`, each
protocol's config class), so Python and TOML agree. :func:`scene_schema` and
:func:`protocol_schema` build the pydantic models (see :mod:`contracts.schema`) that
:mod:`dem.protocols.config` validates with, that the docs' key tables are generated from and
that ``micromacro schema protocol`` prints as JSON Schema.

Every range of ``[protocol]`` is declared here once: the ranges a key has in every type in
:data:`PROTOCOL_KEYS`, those that depend on the type (the die's ``strain`` at most 0.3, a
walled box's at most 0.5, a tension's of either sign, the cyclic and the wave ``amplitude``)
in :data:`TYPE_KEYS`, by protocol class, and the cross-field rules in :data:`TYPE_RULES`.
So each type's model (:func:`protocol_schema`), its JSON Schema and the generated key table
show them; a protocol's ``check`` keeps only what needs more than its own keys. The rules
across the two tables of a run (a key of ``[protocol]`` against one of ``[scene]``) are in
:data:`RUN_RULES`, by protocol class, checked by the model of a whole run
(:func:`run_schema`) whenever a :class:`dem.protocols.config.Config` is made: by
:func:`dem.protocols.config.parse` and ``load`` (``micromacro run``), by a campaign's check of
its points and by the Python API alike. Units are SI; in 2D stresses are N/m and densities
kg/m^2.
"""

from __future__ import annotations

import functools
from typing import Annotated, Literal

from pydantic import Field

from contracts.schema import Flag, Integer, Real, Schema, field, from_dataclass, key, rule, tagged

DISTRIBUTIONS = ("monodisperse", "bidisperse", "uniform", "lognormal", "list")

#: the keys of ``[scene]`` (the element-test sample, flat so that a campaign sweeps them)
SCENE_KEYS = {
    "dimension": key(Literal[2, 3], "2 (disks of unit thickness) or 3 (spheres)"),
    "N": key(Integer, "number of particles", "1", ge=2),
    "distribution": key(Literal[DISTRIBUTIONS], "size distribution of the radii"),
    "radius": key(Real, "reference (small, or median) radius", "m", gt=0),
    "ratio": key(Real, "large over small radius (bidisperse, uniform)", "1", ge=1),
    "fraction": key(Real, "fraction of large particles (bidisperse)", "1", ge=0, le=1),
    "sigma": key(Real, "log-width of the lognormal distribution", "1", ge=0, le=2),
    "radii": key(list[Real], "radii of distribution = 'list', cycled to N", "m"),
    "density": key(Real, "particle material density", "kg/m^3 (kg/m^2 in 2D)", gt=0),
    "k2": key(Real, "normal stiffness (linear; Luding's k2max)", "N/m", gt=0),
    "k1_over_k2": key(Real, "Luding's loading stiffness k1 / k2", "1", gt=0, le=1),
    "kc_over_k2": key(Real, "Luding's tensile (cohesive) stiffness kc / k2", "1", ge=0),
    "phi_f": key(Real, "Luding's plasticity depth", "1", ge=0, le=1),
    "restitution": key(Real, "normal restitution coefficient", "1", gt=0, le=1),
    "mu": key(Real, "Coulomb contact friction", "1", ge=0),
    "kt_over_k2": key(Real, "tangential stiffness over k2", "1", gt=0),
    "mu_r": key(Real, "rolling resistance coefficient (0: no rolling resistance)", "1", ge=0),
    "kr_over_k2": key(Real, "rolling stiffness over k2", "1", gt=0),
    "pressure": key(
        Real | None,
        "confining pressure (default 1e-3 k2 / d_mean^(d-2))",
        "Pa (N/m in 2D)",
        gt=0,
    ),
    "phi0": key(
        Real | None,
        "volume fraction of the initial gas (default 0.45 in 2D, 0.3 in 3D; at most 0.5 / 0.35)",
        "1",
        ge=0.01,
    ),
    "friction_off_while_compressing": key(None, "prepare with mu = 0 (dense states)"),
    "relax_ratio": key(
        Real, "preparation ends when kinetic / elastic energy is below this", "1", gt=0
    ),
    "prepare_inertial_number": key(Real, "inertial number of the preparation", "1", gt=0),
    "seed": key(Integer, "seed of the random gas (the only random input)", "1", ge=0),
}

GEOMETRIES = ("chain", "lattice", "packing")  # wave
POLARISATIONS = ("P", "S")  # wave
SOURCES = ("pulse", "vibrating")  # wave
CONTROLS = ("strain", "stress")  # die
CYCLIC_MODES = ("axial", "shear")  # cyclic
STARTS = ("prepared", "gas")  # isotropic
STRESS = "Pa (N/m in 2D)"

#: the keys of ``[protocol]`` that several protocols share, with the same type, range and
#: meaning in each (a protocol's own keys, and a shared key whose range depends on the type,
#: are in :data:`TYPE_KEYS`)
PROTOCOL_KEYS = {
    "type": key(None, "the element test (see the table of types)"),
    "inertial_number": key(
        Real, "target inertial number that sets the strain rate", "1", gt=0, le=1
    ),
    "strain_rate": key(
        Real | None, "the rate gamma_dot directly (overrides inertial_number)", "1/s", gt=0
    ),
    "outputs": key(Integer, "number of output samples of the time series", "1", ge=1),
    "trajectory": key(Flag, "also write a contract-1 trajectory.nc"),
    "trajectory_every": key(Integer, "a trajectory frame every this many samples", "1", ge=1),
    "servo_tau": key(Real, "servo response time in contact durations t_c", "t_c", ge=1),
    "volume_fraction": key(
        Real | None, "target volume fraction (prepare, isotropic)", "1", ge=0.05, le=0.95
    ),
    "wall_friction": key(Flag, "walled tests: friction at the walls"),
}

_TARGETS = list[Annotated[Real, Field(ge=0)]]
_SIGNED = {  # strain paths that may extend (negative strain) as well as compress
    "strain": key(Real, "final driving strain (compression positive, extension negative)", "1"),
    "path": key(list[Real], "strain targets in turn (default [strain])", "1"),
}

#: every other key, by the protocol class that has it: a class has the declarations of its
#: bases (:data:`PROTOCOL_KEYS`, then its base classes' here), its own replacing theirs, so
#: each range is declared once (a strain path's ``strain`` is compression only, a tension's
#: and a preloaded test's of either sign)
TYPE_KEYS = {
    "StrainPath": {
        "strain": key(Real, "final strain of the loading axis (compression only)", "1", ge=0),
        "path": key(_TARGETS, "strain targets in turn (default [strain])", "1"),
    },
    "Isotropic": {
        **_SIGNED,
        "strain": key(Real, "final volumetric strain e_V (compression positive)", "1"),
        "start": key(Literal[STARTS], "isotropic: from the prepared sample or the random gas"),
        "fast_until": key(
            Real | None,
            "isotropic from a gas: fast compression up to this phi",
            "1",
            ge=0.05,
            le=0.95,
        ),
    },
    "Isobaric": {
        "control_every": key(Integer, "isobaric: steps between lateral target updates", "1", ge=1),
    },
    "Tension": {
        **_SIGNED,
        "lateral_pressure": key(Real, "tension: lateral confining stress", STRESS),
    },
    "Preloaded": {
        **_SIGNED,
        "preparation_pressure": key(
            Real | None,
            "preloaded: pressure of the preparation (default and at least the scene pressure)",
            STRESS,
            gt=0,
        ),
    },
    "SimpleShear": {
        "strain": key(Real, "final shear strain gamma", "1", gt=0),
        "pressure_control": key(Flag, "simple shear: hold sigma_yy = p (else constant volume)"),
    },
    "Cyclic": {
        "amplitude": key(Real, "cyclic: strain amplitude", "1", gt=0, le=0.5),
        "cycles": key(Real, "cyclic: number of cycles", "1", gt=0),
        "mode": key(Literal[CYCLIC_MODES], "cyclic: axial (cell height) or simple shear"),
    },
    "WalledBiaxial": {
        "strain": key(Real, "final axial strain of the top wall", "1", gt=0, le=0.5),
    },
    "Die": {
        "strain": key(Real, "die: axial strain of the loading", "1", gt=0, le=0.3),
        "stress": key(Real | None, "die: target axial stress (control = 'stress')", STRESS, gt=0),
        "control": key(Literal[CONTROLS], "die: the top wall strain or stress controlled"),
        "unload": key(Real, "die: fraction of the load removed at the end", "1", ge=0, le=1),
    },
    "Wave": {
        "amplitude": key(
            Real, "wave: source velocity over d_mean sqrt(k2 / m_mean)", "1", gt=0, le=0.1
        ),
        "geometry": key(Literal[GEOMETRIES], "wave: the sample"),
        "layers": key(
            Integer,
            "wave: particles (chain) or layers (lattice; even for the 3D fcc) along x",
            "1",
            ge=6,
        ),
        "cross": key(Integer, "wave, lattice: the cross-section in rows or cells", "1", ge=2),
        "copies": key(Integer, "wave, packing: the prepared cell repeated along x", "1", ge=1),
        "compression": key(
            Real,
            "wave, chain and lattice: neighbour overlap over the diameter",
            "1",
            gt=0,
            le=0.1,
        ),
        "polydispersity": key(
            Real,
            "wave, chain and lattice: Delta a of the radii radius (1 + Delta a u)",
            "1",
            ge=0,
            le=0.5,
        ),
        "polarisation": key(Literal[POLARISATIONS], "wave: source velocity along x (P) or y (S)"),
        "source": key(Literal[SOURCES], "wave: a velocity pulse or a wall vibrating at frequency"),
        "frequency": key(Real | None, "wave, vibrating source: its frequency f", "Hz", gt=0),
        "ramp": key(Real, "wave, vibrating source: cycles of its smooth ramp-up", "1", gt=0),
        "duration": key(Real, "wave: run after the pulse", "t_c", gt=0),
        "wave_restitution": key(Real, "wave: normal restitution during the run", "1", gt=0, le=1),
        "relax": key(
            Real,
            "wave: contact durations of relaxation of the final sample before the pulse, by "
            "quenched dynamics (velocities zeroed when the kinetic energy falls; 0: none)",
            "t_c",
            ge=0,
        ),
    },
}


def _targets_differ(self):
    """a strain path's targets (``path``, else ``[strain]``) differ in turn, the first from
    0 (the start)"""
    targets = list(self.path) or [self.strain]
    for prev, x in zip([0.0, *targets], targets, strict=False):
        if x == prev:
            if self.path:
                raise rule("path", targets, "successive targets must differ (the start is 0)")
            raise rule("strain", self.strain, "must not be 0 (the start)")
    return self


def _stress_target(self):
    """``control = "stress"`` needs a target ``stress``"""
    if self.control == "stress" and self.stress is None:
        raise rule("stress", None, "control = 'stress' needs a target stress")
    return self


def _source_frequency(self):
    """``source = "vibrating"`` needs a ``frequency``"""
    if self.source == "vibrating" and self.frequency is None:
        raise rule("frequency", None, "source = 'vibrating' needs a frequency")
    return self


#: the cross-field rules of a protocol, by its class (a class has its bases' rules)
TYPE_RULES = {
    "StrainPath": (_targets_differ,),
    "Die": (_stress_target,),
    "Wave": (_source_frequency,),
}


def _scene_pressure(scene) -> float:
    """``scene.pressure`` [Pa; N/m in 2D] of a ``[scene]`` model, its default when not given
    (that of :class:`dem.protocols.config.SceneSpec`, known before any work)."""
    if scene.pressure is not None:
        return scene.pressure
    from dem.protocols.config import SceneSpec

    return SceneSpec(**scene.model_dump()).pressure


def _preparation_not_below(self):
    """``protocol.preparation_pressure`` (when given) is not below ``scene.pressure`` (the
    tested pressure, the sample is unloaded to it; its default ``1e-3 k2 / d_mean^(d-2)``
    when not given)"""
    p_prep, p = self.protocol.preparation_pressure, _scene_pressure(self.scene)
    if p_prep is not None and p_prep < p:
        why = f"must be >= scene.pressure = {p!r} (the sample is unloaded to the tested pressure)"
        raise rule("protocol.preparation_pressure", p_prep, why)
    return self


def _fcc_layers_even(self):
    """``geometry = "lattice"`` with ``scene.dimension = 3`` (the fcc crystal, two atomic
    planes per cubic cell) has an even ``protocol.layers``"""
    prot = self.protocol
    if prot.geometry == "lattice" and self.scene.dimension == 3 and prot.layers % 2:
        why = "must be even for the fcc lattice (geometry = 'lattice', scene.dimension = 3)"
        raise rule("protocol.layers", prot.layers, why)
    return self


#: the rules across the tables of a run (``[protocol]`` with ``[scene]``), by protocol class
#: (a class has its bases' rules); keys are named from the file's top (``protocol.layers``)
RUN_RULES = {"Preloaded": (_preparation_not_below,), "Wave": (_fcc_layers_even,)}


def _phi0_range(self):
    hi = 0.5 if self.dimension == 2 else 0.35
    if self.phi0 is not None and self.phi0 > hi:
        raise rule("phi0", self.phi0, f"must be <= {hi} in {self.dimension}D")
    return self


def _radii_given(self):
    if self.distribution == "list" and not self.radii:
        raise rule("radii", [], "distribution = 'list' needs radii")
    if any(r <= 0 for r in self.radii):
        raise rule("radii", self.radii, "every radius must be > 0")
    return self


@functools.cache
def scene_schema() -> type[Schema]:
    """The model of ``[scene]`` (built from :class:`dem.protocols.config.SceneSpec`)."""
    from dem.protocols.config import SceneSpec

    return from_dataclass(
        SceneSpec, SCENE_KEYS, name="ProtocolScene", rules=(_phi0_range, _radii_given)
    )


def protocol_schema(type_: str) -> type[Schema]:
    """The model of ``[protocol]`` for ``type = type_`` (built from its registered class)."""
    from dem.protocols import config

    return _protocol_schema(config.TYPES[type_], type_)


def type_keys(cls) -> dict:
    """The declarations of protocol class ``cls``'s keys: :data:`PROTOCOL_KEYS`, then those
    of :data:`TYPE_KEYS` along its bases, the class's own last."""
    keys = dict(PROTOCOL_KEYS)
    for base in reversed(cls.__mro__):
        keys.update(TYPE_KEYS.get(base.__name__, {}))
    return keys


def type_rules(cls) -> tuple:
    """The cross-field rules of protocol class ``cls`` (:data:`TYPE_RULES` along its bases)."""
    return tuple(r for base in reversed(cls.__mro__) for r in TYPE_RULES.get(base.__name__, ()))


def run_rules(cls) -> tuple:
    """The rules across ``[protocol]`` and ``[scene]`` of protocol class ``cls``
    (:data:`RUN_RULES` along its bases)."""
    return tuple(r for base in reversed(cls.__mro__) for r in RUN_RULES.get(base.__name__, ()))


def rule_types(rules_of) -> dict:
    """Every rule of the registered protocol types, with the types it applies to (in
    registration order): ``rules_of`` is :func:`type_rules` or :func:`run_rules`."""
    from dem.protocols import config

    out: dict = {}
    for t, cls in config.TYPES.items():
        for r in rules_of(cls):
            out.setdefault(r, []).append(t)
    return out


def _rule_text(fn) -> str:
    """One line of a rule's documentation (its docstring), as the docs show it."""
    return " ".join((fn.__doc__ or fn.__name__).split()).replace("``", "'")


def run_schema(type_: str) -> type[Schema]:
    """The model of a whole run of ``type = type_``: its ``protocol`` and ``scene`` tables
    (:func:`protocol_schema`, :func:`scene_schema`) and the rules across them
    (:func:`run_rules`). :class:`dem.protocols.config.Config` validates with it."""
    from dem.protocols import config

    return _run_schema(config.TYPES[type_], type_)


@functools.cache
def _run_schema(cls, type_: str) -> type[Schema]:
    from pydantic import create_model, model_validator

    rules = run_rules(cls)
    return create_model(
        f"Run_{type_}",
        __base__=Schema,
        __doc__=f"a run of type = {type_!r}" + "".join(f"; {_rule_text(r)}" for r in rules),
        __validators__={r.__name__: model_validator(mode="after")(r) for r in rules},
        protocol=(protocol_schema(type_), field(..., "the element test and its parameters")),
        scene=(scene_schema(), field(..., "the sample (flat keys)")),
    )


@functools.cache
def _protocol_schema(cls, type_: str) -> type[Schema]:
    keys = {**type_keys(cls), "type": key(Literal[type_], PROTOCOL_KEYS["type"]["doc"])}
    rules = type_rules(cls)
    doc = f"[protocol] of type = {type_!r}" + "".join(f"; {_rule_text(r)}" for r in rules)
    return from_dataclass(cls, keys, name=f"Protocol_{type_}", rules=rules, doc=doc)


@functools.cache
def file_schema() -> type[Schema]:
    """The whole protocol file, every type of ``[protocol]`` as one tagged union (for the
    JSON Schema of editors; :func:`dem.protocols.config.parse` validates by type, and the
    rules across the tables, named in the description, with :func:`run_schema`)."""
    from typing import Annotated, Union

    from pydantic import Field, create_model

    from dem.protocols import config

    tagged(*config.TYPES)
    types = tuple(protocol_schema(t) for t in config.TYPES)
    union = Annotated[Union[types], Field(discriminator="type")]  # noqa: UP007
    return create_model(
        "ProtocolFile",
        __base__=Schema,
        __doc__="an element-test file; across the tables: "
        + "; ".join(
            f"type = {' or '.join(t)}: {_rule_text(r)}" for r, t in rule_types(run_rules).items()
        ),
        protocol=(union, field(..., "the element test and its parameters")),
        scene=(scene_schema() | None, field(None, "the sample (flat keys)")),
    )
