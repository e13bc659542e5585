"""The schema of a protocol file (``[protocol]`` and ``[scene]``), declared once.

:data:`SCENE_KEYS` and :data:`PROTOCOL_KEYS` give every key its type, range, units and one
line of documentation; the defaults are those of the dataclasses (:class:`SceneSpec`, each
protocol's config class), so Python and TOML agree. :func:`scene_schema` and
:func:`protocol_schema` build the pydantic models (see :mod:`contracts.schema`) that
:mod:`dem.protocols.config` validates with, that the docs' key tables are generated from and
that ``micromacro schema protocol`` prints as JSON Schema.

A protocol's own range checks that depend on its type (the die's ``strain`` up to 0.3, a
tension's negative ``strain``, ...) stay in its class's ``check``; the keys, types and shared
ranges are here. Units are SI; in 2D stresses are N/m and densities kg/m^2.
"""

from __future__ import annotations

import functools
from typing import Literal

from contracts.schema import Integer, Real, Schema, field, from_dataclass, key, rule, tagged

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

#: the keys every ``[protocol]`` shares, and those of some types (their types and meaning;
#: type-specific ranges are checked by the protocol's class)
PROTOCOL_KEYS = {
    "type": key(None, "the element test (see the table of types)"),
    "inertial_number": key(
        Real, "target inertial number that sets the strain rate", "1", gt=0, le=1
    ),
    "strain_rate": key(
        Real | None, "the rate gamma_dot directly (overrides inertial_number)", "1/s", gt=0
    ),
    "outputs": key(Integer, "number of output samples of the time series", "1", ge=1),
    "trajectory": key(None, "also write a contract-1 trajectory.nc"),
    "trajectory_every": key(Integer, "a trajectory frame every this many samples", "1", ge=1),
    "servo_tau": key(Real, "servo response time in contact durations t_c", "t_c", ge=1),
    "strain": key(Real, "final strain of the loading axis (compression positive)", "1"),
    "path": key(list[Real], "strain targets in turn (default [strain])", "1"),
    "start": key(None, "isotropic: 'prepared' or 'gas'"),
    "volume_fraction": key(Real | None, "target volume fraction (prepare, isotropic)", "1"),
    "fast_until": key(Real | None, "isotropic from a gas: fast compression up to this phi", "1"),
    "control_every": key(Integer, "isobaric: steps between lateral target updates", "1"),
    "pressure_control": key(None, "simple shear: hold sigma_yy = p (else constant volume)"),
    "amplitude": key(Real, "cyclic: strain amplitude", "1"),
    "cycles": key(Real, "cyclic: number of cycles", "1"),
    "mode": key(None, "cyclic: 'axial' or 'shear'"),
    "lateral_pressure": key(Real, "tension: lateral confining stress", "Pa (N/m in 2D)"),
    "preparation_pressure": key(
        Real | None, "preloaded: pressure of the preparation", "Pa (N/m in 2D)"
    ),
    "stress": key(Real | None, "die: target axial stress (control = 'stress')", "Pa (N/m in 2D)"),
    "control": key(None, "die: 'strain' or 'stress'"),
    "unload": key(Real, "die: fraction of the load removed at the end", "1"),
    "wall_friction": key(None, "walled tests: friction at the walls"),
}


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


@functools.cache
def _protocol_schema(cls, type_: str) -> type[Schema]:
    keys = {**PROTOCOL_KEYS, "type": key(Literal[type_], PROTOCOL_KEYS["type"]["doc"])}
    return from_dataclass(cls, keys, name=f"Protocol_{type_}")


@functools.cache
def file_schema() -> type[Schema]:
    """The whole protocol file, every type of ``[protocol]`` as one tagged union (for the
    JSON Schema of editors; :func:`dem.protocols.config.parse` validates by type)."""
    from typing import Annotated, Union

    from pydantic import Field, create_model

    from dem.protocols import config

    tagged(*config.TYPES)
    types = tuple(protocol_schema(t) for t in config.TYPES)
    union = Annotated[Union[types], Field(discriminator="type")]  # noqa: UP007
    return create_model(
        "ProtocolFile",
        __base__=Schema,
        protocol=(union, field(..., "the element test and its parameters")),
        scene=(scene_schema() | None, field(None, "the sample (flat keys)")),
    )
