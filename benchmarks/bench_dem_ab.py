"""DEM before/after in one process: the engine of a git revision against this checkout's,
interleaved run by run on the same scene, so that both see the same machine at the same time.

``bench_dem_throughput.py --against REV`` alternates processes; on a virtual machine one
process differs from the next by 10-30 % (two revisions with the same compiled kernel differed
by up to 33 % in their minima, docs/dem.md), which hides a 3 % change. Here the revision's
``dem`` package is exported and renamed (``dem_<rev>``, its imports rewritten), both engines
are loaded in one process on copies of the compare scene (``_lammps_scenes``: N = 1e4,
sheared, one thread), and ``--rounds`` pairs of ``--steps`` steps are timed in CPU time,
old/new and new/old alternately. The figure is the mean of the per-pair ratios new/old with
its standard error (pairs are independent: each sees the same machine state twice).

    python benchmarks/bench_dem_ab.py --against dc3f391                 # 4 scenes, 40 pairs
    python benchmarks/bench_dem_ab.py --against HEAD~3 --scenes 3:frictional --rounds 80

Prints one line per scene and writes ``benchmarks/results/dem_ab.csv``.
"""

from __future__ import annotations

import argparse
import importlib
import math
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _lammps_scenes as S  # noqa: E402
from _against import cpu_model, export_revision, write_csv  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
_IMPORT = re.compile(r"\b(from|import) dem\b")


def renamed_engine(rev: str, dest: Path) -> str:
    """Export ``dem`` of revision ``rev`` under ``dest`` as package ``dem_<rev>`` (its
    imports of itself rewritten); returns the package name."""
    name = "dem_" + re.sub(r"\W", "_", rev)
    tmp = dest / "_export"
    export_revision(rev, tmp, ("dem",))
    (tmp / "dem").rename(dest / name)
    for f in (dest / name).rglob("*.py"):
        f.write_text(_IMPORT.sub(lambda m: f"{m.group(1)} {name}", f.read_text()))
    return name


def scene_for(pkg: str, pk: dict, p, contact: str):
    """The compare scene built from package ``pkg``'s own scene classes."""
    return S.dem_scene(pk, p, contact, scene_module=importlib.import_module(pkg + ".scene"))


def pair_times(old: str, new: str, dim: int, contact: str, rounds: int, steps: int) -> dict:
    """CPU seconds of ``rounds`` interleaved pairs of ``steps`` steps, old and new engine."""
    p = S.params(dim, 10_000)
    pk = S.build_packing(p, progress=False, relax=20_000)
    sims = {}
    for side, pkg in (("old", old), ("new", new)):
        Sim = importlib.import_module(pkg + ".simulation").Simulation
        sims[side] = Sim(scene_for(pkg, pk, p, contact), dt=p.dt(pk["radius"]), threads=1)
        L = np.zeros((dim, dim))
        L[0, 1] = p.shear_rate
        sims[side].set_velocity_gradient(L)
        sims[side].run(200)  # compiles, builds the lists
    t = {"old": [], "new": []}
    for r in range(rounds):
        for side in ("old", "new") if r % 2 == 0 else ("new", "old"):
            c0 = time.process_time()
            sims[side].run(steps)
            t[side].append(time.process_time() - c0)
    ratio = np.array(t["new"]) / np.array(t["old"])
    n = sims["new"].N
    return {
        "scene": f"{dim}D {contact}",
        "old_ns": 1e9 * float(np.median(t["old"])) / (n * steps),
        "new_ns": 1e9 * float(np.median(t["new"])) / (n * steps),
        "new_over_old": float(ratio.mean()),
        "stderr": float(ratio.std(ddof=1) / math.sqrt(len(ratio))),
        "pairs": rounds,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", required=True, help="git revision of the old engine")
    ap.add_argument("--scenes", default="3:frictional,3:frictionless,2:frictional,2:frictionless")
    ap.add_argument("--rounds", type=int, default=40, help="interleaved pairs per scene")
    ap.add_argument("--steps", type=int, default=200, help="steps per timed run")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-ab-") as tmp:
        old = renamed_engine(args.against, Path(tmp))
        sys.path.insert(0, tmp)
        print(f"{'scene':<20}{'old ns':>10}{'new ns':>10}{'new/old':>10}{'+-':>8}  ({old} vs dem)")
        for item in args.scenes.split(","):
            dim, contact = item.split(":")
            r = pair_times(old, "dem", int(dim), contact, args.rounds, args.steps)
            r.update(old_rev=args.against, cpu=cpu_model())
            rows.append(r)
            print(
                f"{r['scene']:<20}{r['old_ns']:>10.1f}{r['new_ns']:>10.1f}"
                f"{r['new_over_old']:>10.3f}{r['stderr']:>8.3f}",
                flush=True,
            )
    write_csv(rows, Path(args.out) / "dem_ab.csv")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
