"""Every user error of the ``micromacro`` command: exit code 2, one line, no traceback.

Table-driven: each case builds its bad input in a fresh folder (with the project's own writers:
a two-particle trajectory, a five-sample time series), runs the real dispatcher
(:func:`micromacro.app.cli.main` with argv; one case through the installed console script),
and asserts exit code 2, exactly one line on stderr naming the file or option, no
"Traceback", and every file of the folder byte for byte as before (nothing written, nothing
lost). No case runs the DEM: the checks come before any work. Last, a property-based test
(hypothesis) of ``micromacro vtk`` on randomly damaged trajectories.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from micromacro.app.cli import is_user_error, main
from micromacro.trajectory import TrajectoryBuilder, write_trajectory

PROTOCOL = '[protocol]\ntype = "biaxial"\nstrain = 0.01\noutputs = 5\n[scene]\ndimension = 2\n'


def _trajectory(path: Path) -> Path:
    b = TrajectoryBuilder([0.5, 0.5], [1.0, 1.0], dim=2, cell=np.eye(2) * 4, periodic=[1, 1])
    for t in (0.0, 1.0):
        b.add_frame(
            t,
            [[1.0, 1.0], [1.9, 1.0]],
            contact_i=[0],
            contact_j=[1],
            contact_force=[[-1.0, 0.0]],
        )
    return write_trajectory(b.to_dataset(), path)


def _series(path: Path) -> Path:
    xr.Dataset(
        {"stress": (("time", "i", "j"), np.ones((5, 2, 2))), "pressure": ("time", np.ones(5))},
        coords={"time": np.linspace(0.0, 1.0, 5), "i": ["x", "y"], "j": ["x", "y"]},
    ).to_netcdf(path)
    return path


def _setup(d: Path) -> None:
    """The folder every case starts from: valid inputs, bad copies, an earlier output."""
    traj = _trajectory(d / "traj.nc")
    _series(d / "ts.nc")
    data = traj.read_bytes()
    (d / "empty.nc").write_bytes(b"")
    (d / "text.nc").write_text("time,stress\n0,1\n")
    (d / "trunc.nc").write_bytes(data[: len(data) // 2])
    bad = bytearray(data)
    bad[200:1200] = b"\xff" * 1000  # the HDF5 object headers after the superblock
    (d / "corrupt.nc").write_bytes(bytes(bad))
    bad = bytearray(data)
    bad[len(data) // 3 : len(data) // 3 + 2000] = b"\xff" * 2000  # opens; a coordinate does not
    (d / "corrupt2.nc").write_bytes(bytes(bad))
    with xr.open_dataset(traj) as ds:  # contract 1 broken: a variable, a unit
        ds.load().drop_vars("radius").to_netcdf(d / "norad.nc")
        ds["mass"].attrs["units"] = "furlong"
        ds.to_netcdf(d / "furlong.nc")
    with xr.open_dataset(d / "ts.nc") as ds:  # contract 2 broken: no stress
        ds.load().drop_vars("stress").to_netcdf(d / "nostress.nc")
    (d / "out.nc").write_bytes(b"an earlier output")
    (d / "p.toml").write_text(PROTOCOL)
    (d / "c.toml").write_text('[campaign]\nname = "c"\n[campaign.sweep]\nmu = [0.1, 0.5]\n')
    (d / "solve.toml").write_text('[problem]\ntype = "footng"\n')
    (d / "a_file").write_text("not a folder")
    (d / "a_dir.nc").mkdir()  # a folder where a file is needed
    big = "[scene]\ndimension = 2\nN = 1000000000000\n"
    (d / "big.toml").write_text(PROTOCOL.replace("[scene]\ndimension = 2\n", big))
    (d / "bigscene.toml").write_text(BIG_SCENE)
    preload = 'type = "preloaded"\npreparation_pressure = 10.0'
    (d / "preload.toml").write_text(
        PROTOCOL.replace('type = "biaxial"', preload) + "pressure = 20.0\n"
    )
    fcc = 'type = "wave"\ngeometry = "lattice"\nlayers = 7'
    (d / "fcc.toml").write_text(
        PROTOCOL.replace('type = "biaxial"\nstrain = 0.01', fcc).replace("= 2", "= 3")
    )


BIG_SCENE = """[scene]
dimension = 3
seed = 1
[scene.particles]
density = 2500.0
[scene.particles.generate]
count = 1000000000000
radius = 1e-3
[scene.contact.normal]
model = "linear"
stiffness = 1e4
[scene.domain]
lo = [0.0, 0.0, 0.0]
hi = [1.0, 1.0, 1.0]
"""

CG = ["cg", "traj.nc", "-o", "out.nc", "--average"]

# (id, argv, a string the one line must contain)
CASES = [
    ("nc-missing", ["cg", "missing.nc", "-o", "out.nc", "--average"], "'missing.nc': no such"),
    ("dump-missing", ["cg", "atoms.dump", "-o", "out.nc", "--average"], "'atoms.dump': no such"),
    ("nc-empty", ["cg", "empty.nc", "-o", "out.nc", "--average"], "'empty.nc': the file is empty"),
    ("nc-text", ["cg", "text.nc", "-o", "out.nc", "--average"], "'text.nc': a text file"),
    ("nc-truncated", ["cg", "trunc.nc", "-o", "out.nc", "--average"], "'trunc.nc': truncated"),
    ("nc-corrupted", ["cg", "corrupt.nc", "-o", "out.nc", "--average"], "'corrupt.nc': corrupt"),
    ("nc-corrupted-inside", ["cg", "corrupt2.nc", "-o", "out.nc", "--average"], "decoding"),
    ("series-for-trajectory", ["cg", "ts.nc", "-o", "out.nc", "--average"], "'ts.nc' is an el"),
    ("contract-1-variable", [*CG[:1], "norad.nc", *CG[2:]], "'norad.nc': radius: required"),
    ("contract-1-units", ["vtk", "furlong.nc"], "'furlong.nc': mass: units 'furlong', expected"),
    ("contract-2-compare", ["compare", "nostress.nc", "ts.nc"], "'nostress.nc' is not a contr"),
    ("fit-nan", ["fit", "ts.nc", "--out", "card"], "value nan is not a finite number"),
    ("trajectory-for-fit", ["fit", "traj.nc", "--out", "card"], "'traj.nc' is a trajectory"),
    ("trajectory-for-compare", ["compare", "traj.nc", "ts.nc"], "'traj.nc' is a trajectory"),
    ("fit-missing", ["fit", "missing.nc", "--out", "card"], "'missing.nc' does not exist"),
    ("compare-missing", ["compare", "ts.nc", "missing.nc"], "the model file 'missing.nc'"),
    ("fit-text", ["fit", "text.nc", "--out", "card"], "'text.nc': a text file"),
    ("output-is-input", ["cg", "traj.nc", "-o", "traj.nc", "--average"], "-o 'traj.nc' is also"),
    (
        "cg-box-inverted",
        [
            "cg",
            "traj.nc",
            "-o",
            "o.nc",
            "--width",
            "1e-3",
            "--grid",
            "4",
            "--lower",
            "0",
            "0",
            "--upper",
            "-1",
            "4",
        ],
        "--upper -1.0 4.0 must exceed --lower 0.0 0.0",
    ),  # fmt: skip
    ("cg-dim", ["cg", "atoms.dump", "-o", "o.nc", "--dim", "-2", "--average"], "--dim: invalid"),
    ("output-no-folder", ["cg", "traj.nc", "-o", "nowhere/o.nc", "--average"], "'nowhere'"),
    ("out-under-file", ["run", "p.toml", "--out", "a_file/run"], "'a_file' is a file"),
    ("workers-0-campaign", ["campaign", "c.toml", "--workers", "0"], "--workers = 0"),
    ("workers-minus-demo", ["demo", "--workers=-2", "--quick"], "--workers = -2"),
    ("minus-width", [*CG[:4], "--width", "-1e-3", "--grid", "8"], "--width = -1e-3"),
    ("minus-grid", [*CG[:4], "--width", "1e-3", "--grid", "8", "-8"], "--grid = -8"),
    ("minus-steps", ["run", "p.toml", "--steps", "-5"], "--steps = -5"),
    ("protocol-typo", ["run", "bad.toml"], "strian"),
    ("memory-protocol", ["run", "big.toml"], "scene.N = 1000000000000: 1000000000000 particles"),
    ("memory-scene", ["run", "bigscene.toml"], "particles.generate.count = 1000000000000"),
    ("checkpoint-0", ["run", "p.toml", "--checkpoint-every", "0"], "--checkpoint-every = 0"),
    ("checkpoint-minus", ["run", "p.toml", "--checkpoint-every=-9"], "--checkpoint-every = -9"),
    ("resume-scene", ["run", "bigscene.toml", "--resume"], "a plain scene: --checkpoint"),
    # the rules across [protocol] and [scene] (dem.protocols.schema.RUN_RULES)
    (
        "rule-preparation-pressure",
        ["run", "preload.toml"],
        "preload.toml: protocol.preparation_pressure = 10.0: must be >= scene.pressure = 20.0",
    ),
    ("rule-fcc-layers", ["run", "fcc.toml"], "fcc.toml: protocol.layers = 7: must be even"),
    ("vtk-missing", ["vtk", "missing.nc"], "'missing.nc': no such file"),
    ("vtk-empty", ["vtk", "empty.nc"], "'empty.nc': the file is empty"),
    ("vtk-text", ["vtk", "text.nc"], "'text.nc': a text file"),
    ("vtk-truncated", ["vtk", "trunc.nc"], "'trunc.nc': truncated"),
    ("vtk-corrupted", ["vtk", "corrupt.nc"], "'corrupt.nc': corrupt"),
    ("vtk-series", ["vtk", "ts.nc"], "'ts.nc' is an element-test time series"),
    ("vtk-out-is-input", ["vtk", "traj.nc", "--out", "traj.nc"], "'traj.nc' is also an input"),
    ("vtk-out-under-file", ["vtk", "traj.nc", "--out", "a_file/v"], "'a_file' is a file"),
    ("vtk-frames", ["vtk", "traj.nc", "--frames", "abc"], "not a slice: 'abc'"),
    ("schema-kind", ["schema", "protocl"], "invalid choice: 'protocl'"),
    ("input-folder-run", ["run", "a_dir.nc"], "'a_dir.nc' is a folder; give a file"),
    ("input-folder-vtk", ["vtk", "a_dir.nc"], "'a_dir.nc' is a folder; give a file"),
    ("input-folder-compare", ["compare", "ts.nc", "a_dir.nc"], "'a_dir.nc' is a folder"),
    ("input-folder-fit", ["fit", "ts.nc", "a_dir.nc", "--out", "c"], "'a_dir.nc' is a folder"),
    ("binary-for-toml-run", ["run", "traj.nc"], "'traj.nc' is not a text file (an HDF5"),
    ("binary-for-toml-campaign", ["campaign", "traj.nc"], "'traj.nc' is not a text file"),
    ("binary-for-toml-solve", ["solve", "traj.nc"], "'traj.nc' is not a text file"),
    ("toml-for-netcdf-fit", ["fit", "p.toml", "--out", "c"], "'p.toml': a text file, not a"),
    ("problem-type", ["solve", "solve.toml"], "footng"),
    ("argparse", ["cg", "traj.nc"], "-o/--output"),
]


def _snapshot(d: Path) -> dict:
    return {p.relative_to(d): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def _run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as e:  # argparse exits (with one line, see micromacro.app.cli)
        code = e.code
    return code, capsys.readouterr().err


@pytest.mark.parametrize("argv, named", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_user_error_is_one_line(argv, named, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _setup(tmp_path)
    (tmp_path / "bad.toml").write_text(PROTOCOL.replace("strain =", "strian ="))
    before = _snapshot(tmp_path)
    code, err = _run(argv, capsys)
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"micromacro {argv[0]}: "), err
    assert named in lines[0], err
    assert "Traceback" not in err
    assert _snapshot(tmp_path) == before  # nothing written, nothing changed


def test_read_only_out_folder(tmp_path, monkeypatch, capsys):
    """``run --out`` into a folder without write permission, refused before the run. As root
    the mode does not stop writes (the check tries a write, so root is rightly let through):
    the case is skipped there; a path under a regular file covers root (above)."""
    monkeypatch.chdir(tmp_path)
    _setup(tmp_path)
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "traj.nc").write_bytes((tmp_path / "traj.nc").read_bytes())
    ro.chmod(0o500)
    try:
        try:
            (ro / "probe").write_text("x")
        except PermissionError:
            pass
        else:
            pytest.skip("running as root: a 0500 folder is writable")
        before = _snapshot(tmp_path)
        code, err = _run(["run", "p.toml", "--out", "ro/run"], capsys)
        assert code == 2 and len(err.splitlines()) == 1, err
        assert "'ro/run': cannot write there" in err and "Traceback" not in err
        assert _snapshot(tmp_path) == before
        # vtk's default folder is beside its input: a read-only one refused before work
        code, err = _run(["vtk", "ro/traj.nc"], capsys)
        assert code == 2 and len(err.splitlines()) == 1, err
        assert "--out (default: beside 'ro/traj.nc')" in err and "cannot write" in err
        assert _snapshot(tmp_path) == before
    finally:
        ro.chmod(0o700)


def test_debug_shows_the_traceback(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _setup(tmp_path)
    from micromacro.trajectory import NetCDFFileError

    with pytest.raises(NetCDFFileError, match="empty.nc"):
        main(["cg", "empty.nc", "-o", "out.nc", "--average", "--debug"])


def test_a_bug_keeps_its_traceback(tmp_path, monkeypatch):
    """Only the project's user-error classes become one line: any other exception is a bug."""
    import micromacro.app.cg_cli as cg_cli
    from dem.protocols.config import ProtocolError

    monkeypatch.chdir(tmp_path)
    _setup(tmp_path)

    def broken(argv):
        raise ValueError("a bug, not bad input")

    monkeypatch.setattr(cg_cli, "main", broken)
    with pytest.raises(ValueError, match="a bug"):
        main(CG)
    assert is_user_error(ProtocolError("x")) and not is_user_error(ValueError("x"))


def test_console_script(tmp_path):
    """The installed entry point (a fresh process): exit code 2, one line, no traceback."""
    _setup(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    res = subprocess.run(
        [sys.executable, "-m", "micromacro.app.cli", "cg", "trunc.nc", "-o", "o.nc", "--average"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    assert res.returncode == 2, res.stderr
    assert res.stderr.count("\n") == 1 and "truncated" in res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "o.nc").exists()


def test_every_user_error_class_exists():
    """:data:`USER_ERRORS` names classes by module and name: each must still be there (a
    renamed or moved class would silently turn its one line back into a traceback)."""
    import importlib

    from micromacro.app.cli import USER_ERRORS

    for name in sorted(USER_ERRORS):
        module, _, cls = name.rpartition(".")
        obj = getattr(importlib.import_module(module), cls, None)
        assert isinstance(obj, type) and issubclass(obj, Exception), name
        assert f"{obj.__module__}.{obj.__qualname__}" == name, name


def test_a_command_ends_with_its_wall_time_and_files(tmp_path, monkeypatch, capsys):
    """The closing block of ``cg`` (as of ``run``, ``fit``, ``solve``, ``campaign``): the wall
    time and every file written, relative to the working folder; the file exists."""
    from micromacro.app.cli import summary

    monkeypatch.chdir(tmp_path)
    _trajectory(tmp_path / "traj.nc")
    assert main(["cg", "traj.nc", "-o", "avg.nc", "--average"]) == 0
    lines = capsys.readouterr().out.splitlines()
    k = next(i for i, line in enumerate(lines) if line.startswith("wall time "))
    assert lines[k].endswith("s; wrote 1 file:") and lines[k + 1 :] == ["  avg.nc"]
    assert (tmp_path / "avg.nc").is_file()
    many = [tmp_path / f"f{i}.png" for i in range(25)]
    for p in many[:22]:
        p.write_bytes(b"x")
    text = summary(1.34, many, max_files=20).splitlines()  # missing ones are not listed
    assert text[0] == "wall time 1.3 s; wrote 22 files:" and text[-1] == "  ... and 2 more"


# ------------------------------------------------------------------ micromacro vtk, mutated
WRONG_VALUES = [np.nan, np.inf, -1.0, 0.0, 1e300]
WRONG_INDICES = [-5, 0, 10**6]


def _mutated(base: xr.Dataset, data) -> xr.Dataset:
    """``base`` with one to three random damages, as a hand-edited or foreign file has: a
    variable deleted or renamed, an element replaced by a bad number, a ``units`` attribute
    deleted or wrong, a global attribute deleted, a variable stored as float32."""
    from hypothesis import strategies as st

    ds = base.copy(deep=True)
    for _ in range(data.draw(st.integers(1, 3))):
        name = data.draw(st.sampled_from(sorted(map(str, ds.variables))))
        op = data.draw(st.sampled_from(["drop", "rename", "value", "units", "global", "dtype"]))
        v = ds[name]
        if op == "drop":
            ds = ds.drop_vars(name)
        elif op == "rename" and name not in ds.dims:
            ds = ds.rename_vars({name: name + "_"})
        elif op == "value" and v.size and v.dtype.kind in "fiu":
            a = v.values.copy()
            pool = WRONG_VALUES if a.dtype.kind == "f" else WRONG_INDICES
            a.flat[data.draw(st.integers(0, a.size - 1))] = data.draw(st.sampled_from(pool))
            ds[name] = (v.dims, a, v.attrs)
        elif op == "units" and "units" in v.attrs:
            if data.draw(st.booleans()):
                del ds[name].attrs["units"]
            else:
                ds[name].attrs["units"] = data.draw(st.sampled_from(["furlong", "Pa", ""]))
        elif op == "global" and ds.attrs:
            del ds.attrs[data.draw(st.sampled_from(sorted(ds.attrs)))]
        elif op == "dtype" and v.dtype.kind == "f" and name not in ds.dims:
            ds[name] = (v.dims, v.values.astype(np.float32), v.attrs)
    return ds


def test_a_mutated_trajectory_gives_frames_or_one_line(tmp_path_factory):
    """Property (hypothesis): ``micromacro vtk`` on a damaged contract-1 file (see
    :func:`_mutated`) writes the frames (exit 0) or refuses it with one line (exit 2); any
    exception is a bug, and every example has a deadline (no hang). The undamaged file gives
    frames. (Damaged bytes, empty, text, truncated and HDF-corrupted files: the table.)"""
    import contextlib
    import io

    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    d = tmp_path_factory.mktemp("vtk_mutated")
    with xr.open_dataset(_trajectory(d / "base.nc")) as ds:
        base = ds.load()
    seen = {0: 0, 2: 0}

    def vtk(path: Path, out: Path) -> int:
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(["vtk", str(path), "--out", str(out)])
        if code == 2:
            assert err.getvalue().count("\n") == 1, err.getvalue()
            assert err.getvalue().startswith("micromacro vtk: "), err.getvalue()
        return code

    assert vtk(d / "base.nc", d / "base_vtk") == 0

    @settings(
        max_examples=25,
        deadline=5000,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(data=st.data())
    def check(data):
        k = sum(seen.values())
        path = d / f"m{k}.nc"
        _mutated(base, data).to_netcdf(path)
        code = vtk(path, d / f"m{k}_vtk")
        assert code in seen, code
        seen[code] += 1

    check()
    assert seen[2] > 0  # the damages are seen (measured: 17 of the 25 refused)
