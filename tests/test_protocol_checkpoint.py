"""Long protocol runs checkpoint: a run killed with SIGKILL and resumed with ``--resume``
ends with the time series of the uninterrupted run, bit for bit.

A 2D biaxial test of 60 disks (the feature set of ``tests/test_protocols_registry.py``):
about 3000 preparation steps and 17000 test steps, a checkpoint every 2000. The killed run
is a real process (``micromacro run`` in a subprocess), killed once its checkpoint has reached
the test phase (the lateral servo's integral, the recorded series and the stage are in it).
The repeated work is bounded by the checkpoint rule: a checkpoint is written at the first
chunk boundary at or after each multiple of the interval, so the one on disk at the kill
is less than one interval plus one control chunk (200 steps) behind the killed process.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import xarray as xr

from dem.protocols.drivers import CHECKPOINT, read_checkpoint_extra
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


def test_a_killed_run_resumes_bit_for_bit(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "p.toml").write_text(TOML)
    # the killed run, in its own process
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    cmd = [sys.executable, "-m", "micromacro.app.cli", "run", "p.toml", "--out", "b", *ARGS]
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
    )
    ck = tmp_path / "b" / CHECKPOINT
    t0 = time.time()
    try:
        while time.time() - t0 < 300 and proc.poll() is None:
            if ck.exists() and _step(ck)[0] == "path":
                break
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    err = proc.stderr.read().decode()
    assert proc.returncode == -signal.SIGKILL, err  # killed, not finished
    assert not (tmp_path / "b" / "timeseries.nc").exists()
    phase, saved = _step(ck)
    assert phase == "path" and saved - saved // EVERY * EVERY <= CHUNK
    # the uninterrupted run, and the resumed one (in this process: the kernel is compiled)
    assert main(["run", "p.toml", "--out", "a", *ARGS]) == 0
    assert not (tmp_path / "a" / CHECKPOINT).exists()  # removed when the run completed
    assert main(["run", "p.toml", "--out", "b", "--resume", *ARGS]) == 0
    a, b = _series(tmp_path / "a" / "timeseries.nc"), _series(tmp_path / "b" / "timeseries.nc")
    assert a.sizes["time"] == b.sizes["time"] > 10
    assert float(b["time"][-1]) > float(b["time"][0])
    for name in a.data_vars:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    for k in ("stress_error_rms", "friction_angle_peak_deg", "prepared_volume_fraction"):
        assert a.attrs[k] == b.attrs[k], k
    assert not (tmp_path / "b" / CHECKPOINT).exists()


def test_resume_refuses_the_checkpoint_of_another_input(tmp_path, monkeypatch, capsys):
    """A checkpoint is tied to its input: ``--resume`` with another protocol is one line,
    exit 2, and the checkpoint stays."""
    from dem.protocols import load
    from dem.protocols.drivers import Driver

    monkeypatch.chdir(tmp_path)
    (tmp_path / "p.toml").write_text(TOML)
    (tmp_path / "q.toml").write_text(TOML.replace("strain = 0.01", "strain = 0.02"))
    drv = Driver(load(tmp_path / "p.toml"), tmp_path / "b", checkpoint_every=EVERY)
    drv.save_checkpoint(drv.start(), "started")
    before = (tmp_path / "b" / CHECKPOINT).read_bytes()
    code = main(["run", "q.toml", "--out", "b", "--resume", *ARGS])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "checkpoint of another input" in err
    assert (tmp_path / "b" / CHECKPOINT).read_bytes() == before
