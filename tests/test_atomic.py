"""Nothing lost: every file the toolkit writes goes through :mod:`contracts.atomic`.

Identities checked: a finished write replaces the file and gets the permissions of any new
file of the process (``0o666`` less the umask, as ``open(path, "w")`` gives; ``mkstemp``'s
``0o600`` was the defect); a failing writer leaves the old file byte for byte and no
temporary file; a killed writer's temporary file is found and removed. The writers of each
package are driven with a failure injected into their write step.
"""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest
import xarray as xr

from contracts.atomic import (
    atomic_output,
    default_mode,
    remove_stray_temporaries,
    stray_temporaries,
    temporary_path,
    write_atomic,
    write_text_atomic,
)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


def test_a_written_file_has_the_permissions_of_any_new_file(tmp_path, umask_022):
    plain = tmp_path / "plain.txt"
    plain.write_text("x")  # what every other output gets
    atomic = write_text_atomic(tmp_path / "atomic.txt", "x")
    assert _mode(atomic) == _mode(plain) == default_mode() == 0o644
    os.umask(0o077)
    assert _mode(write_text_atomic(tmp_path / "private.txt", "x")) == 0o600


def test_a_failing_writer_leaves_the_old_file_and_no_temporary(tmp_path):
    path = write_text_atomic(tmp_path / "out.nc", "old")

    def broken(tmp):
        tmp.write_text("half a file")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_atomic(path, broken)
    assert path.read_text() == "old"
    assert sorted(tmp_path.iterdir()) == [path]
    with pytest.raises(KeyboardInterrupt), atomic_output(path) as tmp:
        tmp.write_text("half")
        raise KeyboardInterrupt
    assert sorted(tmp_path.iterdir()) == [path] and path.read_text() == "old"


def test_a_temporary_name_is_no_glob_match_and_is_found_as_stray(tmp_path):
    tmp = temporary_path(tmp_path / "sub" / "run.nc")
    assert tmp.parent == tmp_path / "sub" and tmp.suffix == ".tmp"  # a glob *.nc misses it
    tmp.write_bytes(b"killed mid-write")
    mesh = temporary_path(tmp_path / "sub" / "mesh.vtu", keep_suffix=True)
    assert mesh.suffix == ".vtu"
    mesh.write_bytes(b"killed mid-write")
    (tmp_path / "old.nc.part").write_bytes(b"an earlier version's name")
    keep = write_text_atomic(tmp_path / "sub" / "run.nc", "finished")
    stray = sorted([tmp, mesh, tmp_path / "old.nc.part"])
    assert stray_temporaries(tmp_path) == stray
    assert remove_stray_temporaries(tmp_path) == stray
    assert stray_temporaries(tmp_path) == [] and keep.read_text() == "finished"


def _series():
    return xr.Dataset({"p": ("time", np.arange(3.0))}, coords={"time": np.arange(3.0)})


def _fail_in(monkeypatch, cls, name):
    """Make ``cls.name`` write half a file into its target and raise."""

    def broken(self, path=None, *a, **k):
        open(path, "wb").write(b"half")
        raise OSError("injected failure")

    monkeypatch.setattr(cls, name, broken)


def test_the_writers_leave_nothing_on_failure(tmp_path, monkeypatch, umask_022):
    """Each package's writer: the card (JSON), the protocol and campaign series (netCDF), the
    continuum output, a plot; each once succeeding (permissions) and once failing (no
    temporary file, the old file intact)."""
    from constitutive.card import MaterialCard
    from continuum.io import write_netcdf
    from dem.protocols.drivers import write_dataset
    from micromacro.app.campaign import _atomic_netcdf

    card = MaterialCard({}, name="m")
    writers = {
        "card.json": lambda p: card.save(p),
        "ts.nc": lambda p: write_dataset(_series(), p),
        "campaign.nc": lambda p: _atomic_netcdf(_series(), p),
        "flow.nc": lambda p: write_netcdf(_series(), p),
    }
    for name, write in writers.items():
        path = tmp_path / name
        write(path)
        assert _mode(path) == 0o644, name
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    _fail_in(monkeypatch, xr.Dataset, "to_netcdf")
    monkeypatch.setattr(json, "dumps", lambda *a, **k: (_ for _ in ()).throw(OSError("x")))
    for name, write in writers.items():
        with pytest.raises(OSError):
            write(tmp_path / name)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_a_plot_is_written_atomically(tmp_path, umask_022):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dem.plots import _finish

    fig = plt.figure()
    path = _finish(fig, tmp_path / "a.png", True) and tmp_path / "a.png"
    assert path.read_bytes()[:4] == b"\x89PNG" and _mode(path) == 0o644
    assert sorted(tmp_path.iterdir()) == [path]
