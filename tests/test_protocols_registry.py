"""The protocol registry: one module per protocol (config dataclass + driver class), found by
its TOML ``type``; a new protocol is one new file of ``dem/protocols/``."""

import ast
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import dem.protocols as protocols
from dem.protocols import TYPES, Driver, ProtocolError, parse, run_protocol, summarise
from dem.protocols.config import Protocol
from dem.protocols.drivers import DRIVERS, register
from dem.protocols.strain_paths import BiaxialDriver

# the documented order (docs/element-tests.md, and so the error message)
BUILTIN = (
    "prepare isotropic uniaxial deviatoric biaxial isobaric simple_shear cyclic tension "
    "preloaded walled_biaxial die wave"
).split()


def test_every_type_has_its_config_and_driver():
    assert list(TYPES) == list(DRIVERS) == BUILTIN
    for name in BUILTIN:
        cfg = parse({"type": name})
        assert type(cfg.protocol) is TYPES[name] is DRIVERS[name].config
        drv = Driver(cfg)
        assert type(drv) is DRIVERS[name] and isinstance(drv, Driver)


def test_unknown_type_message_lists_the_types_in_order():
    with pytest.raises(ProtocolError) as e:
        parse({"type": "biax"})
    assert str(e.value) == f"protocol.type = 'biax': must be one of {BUILTIN}"


def test_register_refuses_a_taken_name_and_a_bad_config():
    with pytest.raises(ValueError, match="'biaxial' already registered"):

        @register
        class OtherBiaxial(Driver):
            config = BiaxialDriver.config

    class NotAProtocol:
        type = "x"

    with pytest.raises(TypeError, match="must be a Protocol subclass"):

        @register
        class Bad(Driver):
            config = NotAProtocol

    assert list(TYPES) == list(DRIVERS) == BUILTIN


PROBE = """
from dataclasses import dataclass

from dem.protocols.config import Protocol, check_number
from dem.protocols.drivers import Driver, register


@dataclass(frozen=True)
class Probe(Protocol):
    type: str = "probe"
    level: float = 1.0

    def check(self):
        check_number("protocol.level", self.level, lo=0, lo_open=True)


@register
class ProbeDriver(Driver):
    config = Probe

    @classmethod
    def results(cls, ds, cfg, late):
        return {"probe_level": cfg.protocol.level, "late_samples": ds.sizes["time"] - late.start}
"""


def test_a_new_protocol_is_one_new_file(tmp_path, monkeypatch):
    """A module dropped into the package folder is imported with the package and registers
    its type: parse, Driver(cfg) and summarise find it; its own checks name the key."""
    (tmp_path / "probe_protocol.py").write_text(PROBE)
    monkeypatch.setattr(protocols, "__path__", [*protocols.__path__, str(tmp_path)])
    try:
        protocols._import_protocol_modules()
        assert list(TYPES) == [*BUILTIN, "probe"]
        cfg = parse({"type": "probe", "level": 2.5, "N": 20})
        assert isinstance(cfg.protocol, Protocol) and cfg.protocol.level == 2.5
        assert type(Driver(cfg)).__name__ == "ProbeDriver"
        with pytest.raises(ProtocolError, match=r"protocol.level = -1: must be > 0"):
            parse({"type": "probe", "level": -1})
        ds = xr.Dataset({"inertial_number": ("time", np.array([np.nan, 1e-3, 2e-3, 3e-3]))})
        out = summarise(ds, cfg, 1.0)
        assert out == {"inertial_number_achieved": 2e-3, "probe_level": 2.5, "late_samples": 3}
    finally:
        TYPES.pop("probe", None)
        DRIVERS.pop("probe", None)
        sys.modules.pop("dem.protocols.probe_protocol", None)
    assert list(TYPES) == BUILTIN


def test_no_isinstance_on_protocol_types():
    """Behaviour is chosen by the registered class, never by an isinstance chain on the
    protocol dataclasses."""
    names = {cls.__name__ for cls in TYPES.values()}
    for path in Path(protocols.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "isinstance":
                used = {n.id for n in ast.walk(node.args[1]) if isinstance(n, ast.Name)}
                assert not used & names, f"{path.name}:{node.lineno}: isinstance on {used}"


def test_shared_preparation_gives_the_separate_runs_bit_for_bit(monkeypatch):
    """A periodic biaxial test and the walled box on one shared preparation equal the two
    runs that each prepared the sample, bit for bit, and the second run did not compress."""
    from dem.protocols import drivers, shared_preparations

    base = {"N": 60, "seed": 3, "strain": 0.01, "outputs": 4, "inertial_number": 1e-3}
    alone = [run_protocol({**base, "type": t}) for t in ("biaxial", "walled_biaxial")]
    calls = []
    real = drivers.Driver._compress_to_pressure
    monkeypatch.setattr(
        drivers.Driver,
        "_compress_to_pressure",
        lambda self, sim, rec, *a, **k: (
            calls.append(type(self).__name__),
            real(self, sim, rec, *a, **k),
        )[1],
    )
    with shared_preparations():
        shared = [run_protocol({**base, "type": t}) for t in ("biaxial", "walled_biaxial")]
        with pytest.raises(RuntimeError, match="do not nest"):
            with shared_preparations():
                pass
    # biaxial: the gas at mu = 0, then with friction; the box: none of the periodic ones
    assert calls == ["BiaxialDriver", "BiaxialDriver"]
    assert drivers._SHARED is None
    for a, b in zip(alone, shared, strict=True):
        for k in a.data_vars:
            np.testing.assert_array_equal(a[k].values, b[k].values, err_msg=k)
        assert a.attrs["preparation_steps"] == b.attrs["preparation_steps"]
