"""The campaign layer on a real Dask cluster: ``micromacro campaign --scheduler ADDRESS``.

A ``dask scheduler`` and two ``dask worker`` processes (no nanny, so a killed worker stays
dead) are started on the loopback address; the campaign runs through the command line; one
worker is killed with SIGKILL while it runs; the campaign must finish every run on the other
one, and only the run the killed worker was executing may be executed again.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import xarray as xr

DASK = shutil.which("dask", path=os.path.dirname(sys.executable) + os.pathsep + os.environ["PATH"])
pytestmark = pytest.mark.skipif(DASK is None, reason="the dask command line is not installed")


def _wait(pred, timeout, what):
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


def _start(args, log):
    return subprocess.Popen(
        [DASK, *args], stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )


def test_campaign_on_a_scheduler_survives_a_killed_worker(tmp_path):
    sched_file = tmp_path / "scheduler.json"
    logs = open(tmp_path / "dask.log", "w")  # noqa: SIM115 - closed in finally
    procs = []
    try:
        procs.append(
            _start(
                [
                    "scheduler",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    "0",
                    "--no-dashboard",
                    "--scheduler-file",
                    str(sched_file),
                ],
                logs,
            )
        )
        _wait(lambda: sched_file.exists() and sched_file.stat().st_size > 0, 60, "the scheduler")
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        workers = [
            _start(
                [
                    "worker",
                    address,
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                    "--name",
                    f"w{k}",
                ],
                logs,
            )
            for k in range(2)
        ]
        procs += workers
        from dask.distributed import Client

        with Client(address, timeout=60) as c:
            c.wait_for_workers(2, timeout=60)

        runlog = tmp_path / "executions.jsonl"
        camp = tmp_path / "camp.toml"
        camp.write_text(
            "[campaign]\n"
            'name = "sched"\n'
            'task = "micromacro.app.campaign:synthetic_task"\n'
            "retries = 0\n"
            "[campaign.sweep]\n"
            "mu = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]\n"
            "[protocol]\n"
            "sleep = 0.6\n"
            f"log = {json.dumps(str(runlog))}\n"
        )
        out = tmp_path / "out"
        cmd = [sys.executable, "-m", "micromacro.app.cli", "campaign", str(camp)]
        cmd += ["--scheduler", address, "--out", str(out), "--no-progress"]
        run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(run)
        # kill one worker while the campaign runs: after the first result, before the last
        _wait(lambda: len(list((out / "runs").glob("*.nc"))) >= 1, 120, "the first run")
        os.kill(workers[0].pid, signal.SIGKILL)
        workers[0].wait(timeout=30)
        at_kill = len(list((out / "runs").glob("*.nc")))
        assert at_kill < 8, "the worker was killed after the campaign had finished"
        stdout, _ = run.communicate(timeout=240)
        assert run.returncode == 0, stdout
        assert "0 failed" in stdout, stdout
        n_done = len(list((out / "runs").glob("*.nc")))
        assert n_done == 8
        with xr.open_dataset(out / "campaign.nc") as ds:
            assert (ds.run_status == "ok").all()
            assert ds.sizes["mu"] == 8
        # every run executed, and at most one (the one on the killed worker) twice
        execs = Counter(json.loads(line)["mu"] for line in runlog.read_text().splitlines())
        assert set(execs) == {0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8}
        assert sum(execs.values()) <= 9, execs
        assert sum(1 for v in execs.values() if v > 1) <= 1, execs
        print(f"runs done when a worker was killed: {at_kill}; executions: {dict(execs)}")
        # a second start finds everything done and runs nothing
        before = runlog.read_text()
        again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert again.returncode == 0, again.stdout + again.stderr
        assert runlog.read_text() == before
    finally:
        for p in procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except (ProcessLookupError, PermissionError):
                    p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        logs.close()
    assert Path(tmp_path / "dask.log").exists()
