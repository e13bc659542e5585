"""Run LAMMPS (Debian's ``lmp``) on a generated input script.

Only the plumbing lives here; the scenes are written by the tests and benchmarks that
compare against LAMMPS. Where LAMMPS is not installed, :func:`find_lammps` returns None
and callers skip.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

from contracts.atomic import write_text_atomic


def find_lammps() -> str | None:
    """Path of the LAMMPS executable (``$MICROMACRO_LAMMPS``, ``lmp``, ``lmp_serial``), or None."""
    env = os.environ.get("MICROMACRO_LAMMPS")
    if env:
        return shutil.which(env) or (env if Path(env).exists() else None)
    for name in ("lmp", "lmp_serial", "lammps"):
        path = shutil.which(name)
        if path:
            return path
    return None


def run_lammps(
    script: str, workdir: str | os.PathLike, *, threads: int = 1, timeout: float = 1800.0
) -> subprocess.CompletedProcess:
    """Write ``script`` to ``workdir/in.lammps`` and run LAMMPS on it.

    Parameters
    ----------
    script : str
        The LAMMPS input script.
    workdir : path
        Folder the run writes into (created if needed).
    threads : int
        OpenMP threads (``-sf omp -pk omp N`` when N > 1; needs a LAMMPS built with the OPENMP
        package, which Debian's is not: benchmarks/_lammps_scenes.py runs MPI ranks then).
    timeout : float
        Seconds before the run is killed.

    Returns
    -------
    subprocess.CompletedProcess
        With ``stdout`` and ``stderr`` as text. A non-zero exit raises ``RuntimeError``
        quoting the end of LAMMPS's log.
    """
    exe = find_lammps()
    if exe is None:
        raise FileNotFoundError("LAMMPS is not installed (no 'lmp' on PATH)")
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(workdir / "in.lammps", script)
    cmd = [exe, "-in", "in.lammps", "-log", "log.lammps", "-screen", "none"]
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    if threads > 1:
        cmd += ["-sf", "omp", "-pk", "omp", str(threads)]
    proc = subprocess.run(
        cmd, cwd=workdir, env=env, capture_output=True, text=True, timeout=timeout, check=False
    )
    if proc.returncode != 0:
        log = (workdir / "log.lammps").read_text() if (workdir / "log.lammps").exists() else ""
        tail = "\n".join((log or proc.stdout + proc.stderr).splitlines()[-20:])
        raise RuntimeError(f"LAMMPS failed (exit {proc.returncode}):\n{tail}")
    return proc
