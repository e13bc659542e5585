"""Element tests on representative volume elements (the REV protocols of the lecture notes).

>>> from dem.protocols import run_protocol
>>> ds = run_protocol({"type": "biaxial", "strain": 0.1, "N": 400})   # doctest: +SKIP

The single entry point is :func:`run_protocol` (contract 2 of DESIGN.md out). Each
``[protocol] type`` is one module of this package holding its frozen config dataclass and
its driver class (a :class:`Driver` subclass registered with
:func:`dem.protocols.drivers.register`); the shared inputs are in :mod:`dem.protocols.config`.
Importing the package imports every module of it, so a new protocol is one new file; ``TYPES``
lists the built-in protocols first, in their documented order, then any others.
"""

import importlib
import pkgutil

from dem.protocols import drivers
from dem.protocols.config import (
    MODES,
    TYPES,
    Config,
    Protocol,
    ProtocolError,
    SceneSpec,
    default_config,
    load,
    parse,
)
from dem.protocols.cyclic import Cyclic
from dem.protocols.drivers import (
    Driver,
    run_protocol,
    shared_preparations,
    summarise,
    write_dataset,
)
from dem.protocols.preloaded import Preloaded
from dem.protocols.prepare import Prepare
from dem.protocols.simple_shear import SimpleShear
from dem.protocols.strain_paths import Biaxial, Deviatoric, Isobaric, Isotropic, Uniaxial
from dem.protocols.tension import Tension
from dem.protocols.walled import WalledBiaxial

_MACHINERY = {"build", "config", "drivers"}  # modules that are no protocol
_ORDER = (  # the order of the built-in types in TYPES (and so in the error messages)
    "prepare",
    "isotropic",
    "uniaxial",
    "deviatoric",
    "biaxial",
    "isobaric",
    "simple_shear",
    "cyclic",
    "tension",
    "preloaded",
    "walled_biaxial",
)


def _import_protocol_modules():
    """Import every other module of this package (each registers its protocols), then put
    the registries in the order of ``_ORDER`` (others after it, in registration order)."""
    for info in pkgutil.iter_modules(__path__):
        if info.name not in _MACHINERY and not info.name.startswith("_"):
            importlib.import_module(f"{__name__}.{info.name}")
    for reg in (TYPES, drivers.DRIVERS):
        rank = {name: k for k, name in enumerate(_ORDER)}
        items = sorted(reg.items(), key=lambda kv: rank.get(kv[0], len(_ORDER)))
        reg.clear()
        reg.update(items)


_import_protocol_modules()

__all__ = [
    "MODES",
    "TYPES",
    "Biaxial",
    "Config",
    "Cyclic",
    "Deviatoric",
    "Driver",
    "Isobaric",
    "Isotropic",
    "Preloaded",
    "Prepare",
    "Protocol",
    "ProtocolError",
    "SceneSpec",
    "SimpleShear",
    "Tension",
    "Uniaxial",
    "WalledBiaxial",
    "default_config",
    "load",
    "parse",
    "run_protocol",
    "shared_preparations",
    "summarise",
    "write_dataset",
]
