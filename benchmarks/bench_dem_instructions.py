"""DEM before/after by instruction count: the engine of a git revision against this checkout's,
each run under valgrind's callgrind on the same scene, counting the instructions executed
inside the compiled kernel calls.

Timings on a shared virtual machine scatter by 10-30 % from one process to the next
(docs/dem.md), and this machine has no hardware counters (``perf stat`` says "not
supported"). Callgrind counts instructions, not seconds: for the same code, inputs and
environment the count repeats whatever else the machine does. Both engines run the compare
scene of ``bench_dem_ab.py`` (``_lammps_scenes``; here N = 2000 by default, sheared, one
thread, the same packing for both), ``--warm`` steps then ``--steps`` steps; only the
instructions executed inside Numba's compiled calls (callgrind ``--toggle-collect`` on the
dispatcher's ``call_cfunc``) are counted, so Python's start-up and the scene set-up are not.
Each engine is first run once natively with the same kernel cache, so that callgrind loads
its kernel instead of compiling it, with the CPU name and features pinned
(``NUMBA_CPU_NAME``, ``NUMBA_CPU_FEATURES``) so that the process under valgrind finds the
same cache entry.

Instructions are not time (the instruction mix, caches and branch prediction differ), but a
change of the count is a change of the work the kernel does; together with the interleaved
timing of ``bench_dem_ab.py`` it tells a real regression from the machine's scatter.
Needs valgrind (Debian's package); exits 2 with one line without it.

    python benchmarks/bench_dem_instructions.py --against dc3f391
    python benchmarks/bench_dem_instructions.py --against HEAD~1 --scenes 3:frictionless

Prints one line per scene and writes ``benchmarks/results/dem_instructions.csv``.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _against import cpu_model, write_csv  # noqa: E402
from bench_dem_ab import renamed_engine  # noqa: E402

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"

_CHILD = """
import importlib, sys
import numpy as np
sys.path[:0] = [{bench!r}, {pkgdir!r}]
import _lammps_scenes as S
p = S.params({dim}, {n})
pk = S.build_packing(p, progress=False, relax={relax})
Sim = importlib.import_module({pkg!r} + ".simulation").Simulation
scene = S.dem_scene(pk, p, {contact!r}, scene_module=importlib.import_module({pkg!r} + ".scene"))
sim = Sim(scene, dt=p.dt(pk["radius"]), threads=1)
L = np.zeros(({dim}, {dim}))
L[0, 1] = p.shear_rate
sim.set_velocity_gradient(L)
sim.run({warm})
sim.run({steps})
print("stress", repr(float(np.trace(sim.stress()))))
"""


def _host_cpu() -> tuple[str, str]:
    import llvmlite.binding as llvm

    return llvm.get_host_cpu_name(), llvm.get_host_cpu_features().flatten()


def count(pkg: str, pkgdir: Path, dim: int, contact: str, args, env: dict, out: Path) -> dict:
    """Instructions inside the compiled calls of ``pkg`` on the scene; and its final stress
    trace (equal for two engines that compute the same trajectory)."""
    code = _CHILD.format(
        bench=str(HERE),
        pkgdir=str(pkgdir),
        pkg=pkg,
        dim=dim,
        n=args.n,
        relax=args.relax,
        contact=contact,
        warm=args.warm,
        steps=args.steps,
    )
    native = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    if native.returncode:
        raise RuntimeError(f"{pkg}: the native run failed:\n{native.stderr[-2000:]}")
    cg = [
        "valgrind",
        "--tool=callgrind",
        "--toggle-collect=*call_cfunc*",
        f"--callgrind-out-file={out}",
        sys.executable,
        "-c",
        code,
    ]
    res = subprocess.run(cg, env=env, capture_output=True, text=True)
    m = re.search(r"Collected\s*:\s*(\d+)", res.stderr)
    if res.returncode or not m:
        raise RuntimeError(f"{pkg}: callgrind failed:\n{res.stderr[-2000:]}")
    stress = float(native.stdout.split("stress")[-1])
    under = float(res.stdout.split("stress")[-1])
    return {
        "instructions": int(m.group(1)),
        "stress": stress,
        "same_under_valgrind": stress == under,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", required=True, help="git revision of the old engine")
    ap.add_argument("--scenes", default="3:frictional,3:frictionless,2:frictional,2:frictionless")
    ap.add_argument("--n", type=int, default=2000, help="particles")
    ap.add_argument("--relax", type=int, default=5000, help="relaxation steps of the packing")
    ap.add_argument("--warm", type=int, default=50, help="steps before the counted ones")
    ap.add_argument("--steps", type=int, default=100, help="steps counted (after --warm)")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    if shutil.which("valgrind") is None:
        print(
            "bench_dem_instructions: valgrind is not installed (Debian: valgrind)", file=sys.stderr
        )
        return 2
    name, features = _host_cpu()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-instr-") as tmp:
        tmp = Path(tmp)
        old = renamed_engine(args.against, tmp)
        env = dict(
            os.environ,
            PYTHONPATH=os.pathsep.join([str(HERE.parent), str(tmp)]),
            PYTHONHASHSEED="0",
            NUMBA_CPU_NAME=name,
            NUMBA_CPU_FEATURES=features,
            MICROMACRO_KERNEL_CACHE=str(tmp / "kernels"),
            MICROMACRO_BENCH_CACHE=str(tmp / "packings"),
        )
        print(f"{'scene':<20}{'old Ir':>14}{'new Ir':>14}{'new/old':>10}  ({old} vs dem)")
        for item in args.scenes.split(","):
            dim, contact = item.split(":")
            r = {
                side: count(pkg, tmp, int(dim), contact, args, env, tmp / f"{side}.cg")
                for side, pkg in (("old", old), ("new", "dem"))
            }
            row = {
                "scene": f"{dim}D {contact}",
                "N": args.n,
                "steps": args.warm + args.steps,
                "old_instructions": r["old"]["instructions"],
                "new_instructions": r["new"]["instructions"],
                "new_over_old": r["new"]["instructions"] / r["old"]["instructions"],
                "same_trajectory": r["old"]["stress"] == r["new"]["stress"],
                "old_rev": args.against,
                "cpu": cpu_model(),
            }
            rows.append(row)
            print(
                f"{row['scene']:<20}{row['old_instructions']:>14}{row['new_instructions']:>14}"
                f"{row['new_over_old']:>10.4f}"
                + ("" if row["same_trajectory"] else "  (trajectories differ)"),
                flush=True,
            )
    write_csv(rows, Path(args.out) / "dem_instructions.csv")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
