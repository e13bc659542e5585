"""Before/after timing in one run: this checkout against a git revision of it.

``against(script, rev, reps)`` exports the packages of revision ``rev`` into a temporary
folder and runs ``script --measure`` once for each side per round, ``reps`` rounds, the two
sides alternating (old, new, old, new, ...) so that both see the same machine, each side in
its own process with ``PYTHONPATH`` set to its code. The measuring code is the checkout's
script for both sides: only the packages under test differ. Each child prints one JSON line
``{quantity: value}``; the result is the median per side.

Used by ``bench_continuum_ep.py``, ``bench_continuum_flow.py`` and
``bench_dem_throughput.py`` (``--against REV``); ``bench_dem_ab.py`` takes
:func:`export_revision` from here, and the benchmarks' reports :func:`cpu_model` and
:func:`machine`.
"""

from __future__ import annotations

import csv
import json
import os
import platform
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]


def cpu_model() -> str:
    """The CPU model name (``/proc/cpuinfo``; else :func:`platform.processor`), for the
    benchmarks' reports."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:  # pragma: no cover - not Linux
        pass
    return platform.processor() or "unknown"


#: The SIMD flags a report names (present or absent) beside its figures.
SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512vl", "avx512bw", "avx512dq")


def cpu_flags() -> list[str]:
    """Which of :data:`SIMD_FLAGS` the CPU has (``/proc/cpuinfo``; empty elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                have = set(line.split(":", 1)[1].split())
                return [f for f in SIMD_FLAGS if f in have]
    except OSError:  # pragma: no cover - not Linux
        pass
    return []


def machine() -> str:
    """One line naming the machine a figure was measured on: CPU model, logical CPUs, the
    SIMD flags present (and avx512f absent, when it is), and the CPU LLVM compiles the Numba
    kernels for."""
    try:
        import llvmlite.binding as ll

        target = ll.get_host_cpu_name()
    except (ImportError, AttributeError):  # pragma: no cover
        target = "?"
    flags = cpu_flags()
    simd = " ".join(flags) + ("" if "avx512f" in flags else " (no avx512f)")
    return f"{cpu_model()}, {os.cpu_count()} logical CPUs, {simd.strip()}, LLVM target {target}"


def export_revision(rev, dest, packages=("continuum", "constitutive")):
    """Write the ``packages`` of git revision ``rev`` of this checkout under ``dest``."""
    arch = subprocess.run(
        ["git", "-C", str(ROOT), "archive", "--format=tar", rev, *packages],
        check=True,
        capture_output=True,
    ).stdout
    with tempfile.TemporaryFile() as f:
        f.write(arch)
        f.seek(0)
        with tarfile.open(fileobj=f) as tar:
            tar.extractall(dest, filter="data")


def against(script, rev, reps, extra=(), packages=("continuum", "constitutive"), side_env=None):
    """Run ``script --measure *extra`` for git revision ``rev`` and for this checkout, each in
    its own process, interleaved ``reps`` times.

    Parameters
    ----------
    script : path of the benchmark script (its ``--measure`` prints one JSON line)
    rev : git revision of this checkout
    reps : rounds; each runs the old side, then the new one
    extra : more arguments of ``--measure``
    packages : the top-level packages taken from ``rev`` (the rest is not on its path)
    side_env : optional ``side -> dict`` of extra environment variables ("old" / "new")

    Returns
    -------
    dict
        ``{quantity: (old median, new median)}``, and under the key ``"_runs"`` every run's
        values per side.
    """
    runs = {"old": [], "new": []}
    with tempfile.TemporaryDirectory(prefix="bench-against-") as old:
        export_revision(rev, old, packages)
        for _ in tqdm(range(reps), desc=f"{rev} vs checkout"):
            for side, path in (("old", old), ("new", str(ROOT))):
                env = dict(os.environ, PYTHONPATH=path, **(side_env(side) if side_env else {}))
                res = subprocess.run(
                    [sys.executable, str(script), "--measure", *extra],
                    env=env,
                    capture_output=True,
                    text=True,
                    cwd=path,
                )
                if res.returncode != 0:  # say why: the child's own error, not only its code
                    tail = "\n".join(res.stderr.strip().splitlines()[-15:])
                    raise RuntimeError(
                        f"the {side} side ({rev if side == 'old' else 'checkout'}) failed "
                        f"with exit code {res.returncode}:\n{tail}"
                    )
                runs[side].append(json.loads(res.stdout.strip().splitlines()[-1]))
    table = {
        k: (
            float(np.median([r[k] for r in runs["old"]])),
            float(np.median([r[k] for r in runs["new"]])),
        )
        for k in runs["new"][0]
    }
    table["_runs"] = runs
    return table


def report_against(table, rev, path):
    """Print ``{quantity: (old, new)}`` side by side (with old/new) and write it as CSV."""
    print(f"\n{'':<48} {rev[:12]:>12} {'checkout':>12} {'old/new':>8}")
    rows = []
    for k, (o, n) in table.items():
        if k.startswith("_"):
            continue
        ratio = o / n if n else float("nan")
        print(f"{k:<48} {o:>12.4g} {n:>12.4g} {ratio:>8.2f}")
        rows.append({"quantity": k, "old": o, "new": n, "old_over_new": ratio, "old_rev": rev})
    write_csv(rows, path)
    return rows


def write_csv(rows, path):
    """Write a list of dicts (same keys) as CSV, creating the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
