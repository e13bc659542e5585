"""Long protocol runs checkpoint: a run killed with SIGKILL and resumed with ``--resume``
ends with the time series of the uninterrupted run, bit for bit.

A 2D biaxial test of 60 disks (the feature set of ``tests/test_protocols_registry.py``):
about 3000 preparation steps and 17000 test steps, a checkpoint every 2000. The killed run
is a real process (``micromacro run`` in a subprocess), killed once its checkpoint has reached
the test phase (the lateral servo's integral, the recorded series and the stage are in it);
a checkpoint of the preparation (the second compression, after friction is switched on) is
resumed too. Data variables and every attribute but the wall time are compared.
The repeated work is bounded by the checkpoint rule: a checkpoint is written at the first
chunk boundary at or after each multiple of the interval, so the one on disk at the kill
is less than one interval plus one control chunk (200 steps) behind the killed process.

The walled box (with ``trajectory = true``: the file is continued), the die and cyclic
axial loading are resumed from copies of the checkpoints an uninterrupted run wrote, taken
in each stage (60 disks, the feature sets of the registry, die and modes tests); the walled
box also from a real SIGKILL. So is the wave (a relaxed lattice and a packing, on the
feature sets of tests/test_waves.py and of the jamming test's preparation).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import xarray as xr

from dem.protocols.drivers import CHECKPOINT, Driver, read_checkpoint_extra
from micromacro.app.cli import main

EVERY = 2000
CHUNK = 200  # the strain path's control chunk (StrainPathDriver.control_chunk)
TOML = """[protocol]
type = "biaxial"
strain = 0.01
outputs = 20
inertial_number = 1e-3
[scene]
dimension = 2
N = 60
seed = 3
"""
ARGS = ["--no-plots", "--quiet", "--checkpoint-every", str(EVERY)]


def _series(path: Path) -> xr.Dataset:
    with xr.open_dataset(path) as ds:
        return ds.load()


def _step(path: Path) -> tuple[str, int]:
    with np.load(path, allow_pickle=False) as z:
        step = json.loads(str(z["meta"]))["step_count"]
    return read_checkpoint_extra(path)["phase"], step


def _kill(tmp_path, toml: str, out: str, args: list[str], phase: str) -> Path:
    """Run ``micromacro run toml --out out args`` in its own process and SIGKILL it once its
    checkpoint is of ``phase``; returns the checkpoint's path."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    cmd = [sys.executable, "-m", "micromacro.app.cli", "run", toml, "--out", out, *args]
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
    )
    ck = tmp_path / out / CHECKPOINT
    t0 = time.time()
    try:
        while time.time() - t0 < 300 and proc.poll() is None:
            if ck.exists() and _step(ck)[0] == phase:
                break
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    err = proc.stderr.read().decode()
    assert proc.returncode == -signal.SIGKILL, err  # killed, not finished
    assert not (tmp_path / out / "timeseries.nc").exists()
    return ck


def test_a_killed_run_resumes_bit_for_bit(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "p.toml").write_text(TOML)
    ck = _kill(tmp_path, "p.toml", "b", ARGS, "path")  # the killed run, in its own process
    phase, saved = _step(ck)
    assert phase == "path" and saved - saved // EVERY * EVERY <= CHUNK
    # the uninterrupted run (in this process: the kernel is compiled), keeping a copy of the
    # first checkpoint of its preparation after friction is switched on (the servo stage of
    # the second compression: the gas and the first compression are skipped on a resume)
    kept = tmp_path / "prep.npz"
    save = Driver.save_checkpoint

    def keep(self, sim, phase, **state):
        path = save(self, sim, phase, **state)
        if phase == "prepare" and state["call"] == 1 and not kept.exists():
            shutil.copy(path, kept)
        return path

    monkeypatch.setattr(Driver, "save_checkpoint", keep)
    assert main(["run", "p.toml", "--out", "a", *ARGS]) == 0
    monkeypatch.setattr(Driver, "save_checkpoint", save)
    assert not (tmp_path / "a" / CHECKPOINT).exists()  # removed when the run completed
    # the killed run resumed
    assert main(["run", "p.toml", "--out", "b", "--resume", *ARGS]) == 0
    assert not (tmp_path / "b" / CHECKPOINT).exists()
    # a run killed while preparing, resumed
    (tmp_path / "c").mkdir()
    shutil.copy(kept, tmp_path / "c" / CHECKPOINT)
    assert main(["run", "p.toml", "--out", "c", "--resume", *ARGS]) == 0
    a = _series(tmp_path / "a" / "timeseries.nc")
    assert a.sizes["time"] > 10 and float(a["time"][-1]) > float(a["time"][0])
    for other in ("b", "c"):
        b = _series(tmp_path / other / "timeseries.nc")
        assert b.sizes == a.sizes and set(b.data_vars) == set(a.data_vars)
        for name in a.data_vars:
            np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
        assert set(a.attrs) == set(b.attrs)
        for k in set(a.attrs) - {"wall_time"}:  # every result and all provenance
            assert str(a.attrs[k]) == str(b.attrs[k]), (other, k)


def test_resume_refuses_the_checkpoint_of_another_input(tmp_path, monkeypatch, capsys):
    """A checkpoint is tied to its input: ``--resume`` with another protocol is one line,
    exit 2, and the checkpoint stays."""
    from dem.protocols import build, load
    from dem.simulation import Simulation

    monkeypatch.chdir(tmp_path)
    (tmp_path / "p.toml").write_text(TOML)
    (tmp_path / "q.toml").write_text(TOML.replace("strain = 0.01", "strain = 0.02"))
    cfg = load(tmp_path / "p.toml")
    drv = Driver(cfg, tmp_path / "b", checkpoint_every=EVERY)
    drv.save_checkpoint(Simulation(build.gas_scene(cfg.scene)), "started")  # the gas: cheap
    before = (tmp_path / "b" / CHECKPOINT).read_bytes()
    code = main(["run", "q.toml", "--out", "b", "--resume", *ARGS])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "checkpoint of another input" in err
    assert (tmp_path / "b" / CHECKPOINT).read_bytes() == before


def test_a_protocol_without_checkpoints_refuses_them_before_work(tmp_path):
    """Every registered protocol checkpoints; a driver that cannot (``checkpointable =
    False``, as a new protocol starts) refuses ``checkpoint_every`` and ``resume`` when it is
    made, naming its type, and writes nothing."""
    import pytest

    from dem.protocols import ProtocolError, parse
    from dem.protocols.drivers import DRIVERS

    assert all(cls.checkpointable for cls in DRIVERS.values()), DRIVERS

    class NoCheckpoints(DRIVERS["wave"]):
        checkpointable = False

    cfg = parse({"type": "wave"})
    for kw in ({"checkpoint_every": 10}, {"resume": True}):
        with pytest.raises(ProtocolError, match="'wave': this protocol does not checkpoint"):
            NoCheckpoints(cfg, tmp_path / "x", **kw)
    assert not (tmp_path / "x").exists()


def _same(a: xr.Dataset, b: xr.Dataset, what: str) -> None:
    """Every variable and every attribute but the wall time equal, bit for bit."""
    assert b.sizes == a.sizes and set(b.data_vars) == set(a.data_vars), what
    for name in a.data_vars:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=f"{what}: {name}")
    assert set(a.attrs) == set(b.attrs), what
    for k in set(a.attrs) - {"wall_time"}:
        assert str(a.attrs[k]) == str(b.attrs[k]), (what, k)


def _resumed_from_kept(tmp_path, monkeypatch, config, every, wanted, late=()):
    """Run ``config`` uninterrupted with a checkpoint every ``every`` steps, keeping a copy
    of the first checkpoint each ``wanted[name](phase, state)`` selects (with the trajectory
    written so far, when there is one); then resume a run from each copy (in its own folder)
    and compare its series, and its trajectory, with the uninterrupted one's. For the names
    in ``late`` the trajectory given to the resumed run is the finished one (as a killed run
    leaves frames written after its last checkpoint: they are written again)."""
    from dem.protocols import run_protocol

    kept = {name: tmp_path / "kept" / name for name in wanted}
    save = Driver.save_checkpoint

    def keep(self, sim, phase, **state):
        path = save(self, sim, phase, **state)
        for name, pick in wanted.items():
            if pick(phase, state) and not kept[name].exists():
                kept[name].mkdir(parents=True)
                shutil.copy(path, kept[name] / CHECKPOINT)
                traj = read_checkpoint_extra(path).get("trajectory")
                if traj is not None:
                    shutil.copy(path.parent / traj["file"], kept[name] / traj["file"])
        return path

    monkeypatch.setattr(Driver, "save_checkpoint", keep)
    a = run_protocol(config, tmp_path / "a", checkpoint_every=every)
    monkeypatch.setattr(Driver, "save_checkpoint", save)
    assert not (tmp_path / "a" / CHECKPOINT).exists()
    assert a.sizes["time"] > 10
    for name, path in kept.items():
        assert path.exists(), f"no checkpoint {name}: the run is shorter than the interval"
        out = tmp_path / name
        shutil.copytree(path, out)
        traj = read_checkpoint_extra(out / CHECKPOINT).get("trajectory")
        if name in late:
            shutil.copy(tmp_path / "a" / "trajectory.nc", out / traj["file"])
        # a checkpoint the killed run was writing when it was killed: the resumed run removes
        # it (and keeps the trajectory the checkpoint continues)
        (out / f"{CHECKPOINT}.0badf00d.tmp").write_bytes(b"half a checkpoint")
        b = run_protocol(config, out, checkpoint_every=every, resume=True)
        assert not (out / CHECKPOINT).exists()
        assert not list(out.glob("*.tmp")), name
        _same(a, b, name)
        _same(a, _series(tmp_path / "a" / "timeseries.nc"), "written")
        if traj is not None:
            assert not list(out.glob("*.tmp"))
            _same_trajectory(tmp_path / "a" / "trajectory.nc", out / "trajectory.nc", name)


def _same_trajectory(a, b, what: str) -> None:
    """Two trajectory files equal in every variable, dimension and attribute but the time
    the file was created (read with netCDF4: the ragged contact arrays as stored)."""
    import netCDF4

    with netCDF4.Dataset(a) as x, netCDF4.Dataset(b) as y:
        assert {k: len(v) for k, v in x.dimensions.items()} == {
            k: len(v) for k, v in y.dimensions.items()
        }, what
        assert set(x.variables) == set(y.variables), what
        for name in x.variables:
            np.testing.assert_array_equal(
                x[name][:], y[name][:], err_msg=f"{what}: trajectory {name}"
            )
            assert x[name].__dict__ == y[name].__dict__, (what, name)
        keys = set(x.ncattrs()) - {"created"}
        assert keys == set(y.ncattrs()) - {"created"}, what
        for k in keys:
            assert str(x.getncattr(k)) == str(y.getncattr(k)), (what, k)


def test_the_walled_box_resumes_bit_for_bit(tmp_path, monkeypatch):
    """The walled biaxial box (60 disks, the registry test's run and kernels) with
    ``trajectory = true``, resumed from a checkpoint of its test (the side walls' servo
    integral, the recorded series, the top wall's law), from the checkpoint of the walled
    sample before the test, and from one of each relaxation of the box (at mu = 0 after the
    cut, and with friction on). The trajectory keeps the frames written so far and appends
    the resumed ones: it equals the uninterrupted run's but for its creation time, also when
    the file already holds every frame of the finished run ("late": a killed run leaves
    frames written after its last checkpoint; they are written again)."""
    monkeypatch.chdir(tmp_path)
    killed = _killed_walled_box(tmp_path)
    config = {
        "type": "walled_biaxial",
        **{"N": 60, "seed": 3, "strain": 0.01, "outputs": 20, "inertial_number": 1e-3},
        **{"trajectory": True, "trajectory_every": 2},
    }
    test = lambda phase, st: phase == "walled" and len(st["recorder"]["rows"]) > 3  # noqa: E731
    wanted = {
        "test": test,
        "late": test,
        "started": lambda phase, st: phase == "started",
        "box, mu = 0": lambda phase, st: phase == "box" and st["stage"] == 0 and st["check"] > 0,
        "box, friction on": lambda phase, st: phase == "box" and st["stage"] == 1,
    }
    _resumed_from_kept(tmp_path, monkeypatch, config, 1000, wanted, late={"late"})
    # the killed process resumed
    assert main(["run", "w.toml", "--out", "killed", "--resume", *killed]) == 0
    out = tmp_path / "killed"
    assert not (out / CHECKPOINT).exists() and not list(out.glob("*.tmp"))
    a = _series(tmp_path / "a" / "timeseries.nc")
    _same(a, _series(out / "timeseries.nc"), "killed")
    _same_trajectory(tmp_path / "a" / "trajectory.nc", out / "trajectory.nc", "killed")


def _killed_walled_box(tmp_path) -> list[str]:
    """A real SIGKILL of ``micromacro run`` on the walled box (``w.toml``: the protocol of
    :func:`test_the_walled_box_resumes_bit_for_bit`) into ``killed``, once its checkpoint
    has reached the test (the frames it wrote after that checkpoint stay in the trajectory's
    temporary file, which it left open). Returns the options of the run."""
    toml = TOML.replace('"biaxial"', '"walled_biaxial"').replace(
        "outputs = 20\n", "outputs = 20\ntrajectory = true\ntrajectory_every = 2\n"
    )
    (tmp_path / "w.toml").write_text(toml)
    args = ["--no-plots", "--quiet", "--checkpoint-every", "1000"]
    ck = _kill(tmp_path, "w.toml", "killed", args, "walled")
    assert _step(ck)[0] == "walled"
    assert list((tmp_path / "killed").glob("trajectory.nc.*.tmp"))
    return args


def test_the_die_resumes_bit_for_bit(tmp_path, monkeypatch):
    """Die compaction (60 disks, frictional walls as tests/test_protocols_die.py), resumed
    from a checkpoint of the loading and of the unloading (the phase, the output block and
    the top wall's law are in it)."""
    config = {"type": "die", "N": 60, "seed": 3, "strain": 0.01, "outputs": 20}
    wanted = {
        "loading": lambda phase, st: phase == "die" and st["sign"] > 0 and st["k"] > 1,
        "unloading": lambda phase, st: phase == "die" and st["sign"] < 0 and st["k"] > 1,
    }
    _resumed_from_kept(tmp_path, monkeypatch, config, 500, wanted)


def test_cyclic_axial_resumes_bit_for_bit(tmp_path, monkeypatch):
    """Cyclic axial loading (60 disks, as in tests/test_protocols_modes.py but at I = 1e-3,
    where the lateral servo holds its target), resumed from a checkpoint past the largest
    compression (the servo's integral, the law's z0 and start time are in it)."""
    config = {"type": "cyclic", "amplitude": 0.01, "cycles": 0.75, "N": 60, "outputs": 30}
    config.update(inertial_number=1e-3, relax_ratio=1e-2)
    pick = lambda phase, st: phase == "axial" and len(st["recorder"]["rows"]) > 12  # noqa: E731
    _resumed_from_kept(tmp_path, monkeypatch, config, 500, {"cycle": pick})


def test_prepare_resumes_bit_for_bit(tmp_path, monkeypatch):
    """``type = "prepare"`` with ``volume_fraction`` (60 disks, as tests/test_progress.py and
    tests/test_protocols_modes.py), resumed from a checkpoint of the recorded preparation
    (the series recorded so far is in it), of the strain to the volume fraction and of the
    rest after it."""
    config = {"type": "prepare", "N": 60, "relax_ratio": 1e-2, "outputs": 10}
    config["volume_fraction"] = 0.8
    wanted = {
        "preparation": lambda phase, st: phase == "prepare" and st["stage"] == "servo",
        "strain": lambda phase, st: phase == "volume_fraction" and st["stage"] == 0,
        "rest": lambda phase, st: phase == "volume_fraction" and st["stage"] == 1,
    }
    _resumed_from_kept(tmp_path, monkeypatch, config, 500, wanted)


def test_isotropic_from_the_gas_resumes_bit_for_bit(tmp_path, monkeypatch):
    """The jamming test's protocol (``start = "gas"``, fast to ``fast_until``, then to
    ``volume_fraction``; 60 disks at mu = 0 as in tests/test_protocols.py), resumed from a
    checkpoint of the fast compression, of the rest after it and of the measured one."""
    config = {"type": "isotropic", "start": "gas", "fast_until": 0.8, "volume_fraction": 0.84}
    config.update(N=60, outputs=20, mu=0.0, friction_off_while_compressing=False)
    wanted = {
        stage: lambda phase, st, stage=stage: phase == "gas" and st["stage"] == stage
        for stage in ("fast", "rest", "path")
    }
    _resumed_from_kept(tmp_path, monkeypatch, config, 500, wanted)


def test_the_wave_resumes_bit_for_bit(tmp_path, monkeypatch):
    """The wave through a polydisperse triangular lattice (24 x 6 disks at mu = 0, the
    feature sets of tests/test_waves.py) with ``relax`` and ``trajectory = true``, resumed
    from a checkpoint between two chunks of the relaxation's minimiser (its state: the chunks
    and quenches done and the last kinetic energy, not 0), from the sample at rest and
    from two of the run after the pulse (the second with every frame of the finished run
    already in the file: a killed run leaves frames written after its last checkpoint). The
    series and the trajectory, whose coarse-grained stations are the wave's signals, equal
    the uninterrupted run's bit for bit."""
    config = {"type": "wave", "geometry": "lattice", "layers": 24, "cross": 3, "mu": 0.0}
    config.update(distribution="monodisperse", polydispersity=0.002, relax=8.0)
    config.update(duration=16.0, outputs=32, trajectory=True)
    rows = lambda st: len(st["recorder"]["rows"])  # noqa: E731
    wanted = {
        "relax": lambda phase, st: (
            phase == "relax" and st["quenches"] > 0 and st["previous_kinetic_energy"] > 0
        ),
        "started": lambda phase, st: phase == "started",
        "wave": lambda phase, st: phase == "wave" and 3 < rows(st) < 20,
        "late": lambda phase, st: phase == "wave" and rows(st) >= 20,
    }
    _resumed_from_kept(tmp_path, monkeypatch, config, 120, wanted, late={"late"})


def test_the_wave_through_a_packing_resumes_bit_for_bit(tmp_path, monkeypatch):
    """The wave through the prepared packing repeated twice (60 disks at mu = 0, the
    preparation of the jamming test's feature set) with ``trajectory = true``: resumed from
    the preparation (whose trajectory the wave's replaces), from the long sample at rest and
    from the run after the pulse."""
    config = {"type": "wave", "geometry": "packing", "copies": 2, "N": 60, "mu": 0.0}
    config.update(friction_off_while_compressing=False, relax_ratio=1e-2)
    config.update(duration=10.0, outputs=20, trajectory=True)
    wanted = {
        "preparation": lambda phase, st: phase == "prepare" and st["stage"] == "servo",
        "started": lambda phase, st: phase == "started",
    }
    _resumed_from_kept(tmp_path, monkeypatch, config, 300, wanted)


def test_the_vibrating_wave_resumes_bit_for_bit(tmp_path, monkeypatch):
    """A chain driven by the vibrating source (the feature set of tests/test_waves.py's
    vibrated chain) resumed from a checkpoint during the ramp and from one after it equals
    the uninterrupted run bit for bit: the source layer's motion follows from the source's
    start time and the step alone, so nothing else needs saving."""
    config = {"type": "wave", "geometry": "chain", "layers": 24, "mu": 0.0}
    config.update(distribution="monodisperse", source="vibrating", ramp=2.0)
    config.update(frequency=3.0, duration=12.0, outputs=24)
    from dem.protocols import parse

    spec = parse({**config}).scene
    m = spec.density * math.pi * spec.radius**2
    config["frequency"] = 0.5 * 2.0 * math.sqrt(spec.k2 / m) / (2 * math.pi)  # 0.5 omega_max
    rows = lambda st: len(st["recorder"]["rows"])  # noqa: E731
    wanted = {
        "ramp": lambda phase, st: phase == "wave" and 2 < rows(st) < 6,
        "steady": lambda phase, st: phase == "wave" and rows(st) >= 14,
    }
    _resumed_from_kept(tmp_path, monkeypatch, config, 40, wanted)
