"""Cost per particle-step against N, ours and LAMMPS side by side, on the same tiled packings.

The 3D throughput scene (frictional spheres, phi 0.62, simple shear at 1/s), tiled from the
1000-particle packing to N = 1e3, 1e4, 1e5, 1e6 with the particle order shuffled (as
``bench_dem_throughput.py --parts scaling``); both codes start from the same state, one core
each. Each run is timed after a warm-up over at least ``--seconds`` (three times that from
N = 1e5, where a step takes long). Note on the order: our engine stores the particles in Morton
order of their start positions; LAMMPS sorts its atoms spatially every 1000 steps
(``atom_modify sort`` default), so in runs shorter than that it keeps the shuffled order,
which is what large-N runs of it do until the first sort.

    python benchmarks/bench_dem_scaling_lammps.py [--seconds 8] [--quick]

Writes ``benchmarks/results/dem_scaling_lammps.csv`` and ``.txt``.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _lammps_scenes as S  # noqa: E402
import bench_dem_throughput as B  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--quick", action="store_true", help="toy sizes (smoke test)")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    if S.find_lammps() is None:
        print("LAMMPS (lmp) not found: nothing to compare")
        return 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.quick:
        p, reps_list, relax, fast = S.params(3, 250), [(1, 1, 1), (2, 1, 1)], 300, True
        args.seconds = 0.2
    else:
        p, relax, fast = S.params(3, 1000), 20_000, False
        reps_list = [(1, 1, 1), (5, 2, 1), (5, 5, 4), (10, 10, 10)]
    base = S.build_packing(p, progress=False, relax=relax, fast=fast)
    lines = [
        "cost per particle-step against N, ours vs LAMMPS (1 core each), 3D sheared frictional "
        f"spheres, tiled packings; load average at start {os.getloadavg()[0]:.2f}"
    ]
    print(lines[0])
    head = (
        f"{'N':>9} {'LAMMPS ns':>10} {'steps':>6} {'ours ns':>9} {'steps':>6} "
        f"{'LAMMPS/ours':>12}  others"
    )
    print(head)
    lines.append(head)
    rows = []
    for reps in reps_list:
        pk = S.tile(base, reps, seed=1) if np.prod(reps) > 1 else base
        n = pk["s"].shape[0]
        sec = args.seconds * (3 if n >= 100_000 else 1)
        warm = max(2, int(2e5 // n))
        with tempfile.TemporaryDirectory() as tmp:
            lm = B.time_lammps(pk, p, sec, warm, 1, Path(tmp))
        ours = B.time_ours(pk, p, sec, warm)
        row = {
            "n": n,
            "lammps_ns_per_particle_step": round(1e9 / lm["rate"], 2),
            "lammps_steps": lm["steps"],
            "ours_ns_per_particle_step": round(1e9 / ours["rate"], 2),
            "ours_steps": ours["steps"],
            "ratio_lammps_over_ours": round(ours["rate"] / lm["rate"], 3),
            "others_cores": f"{lm['others']:.2f}/{ours['others']:.2f}",
        }
        rows.append(row)
        line = (
            f"{n:>9d} {row['lammps_ns_per_particle_step']:>10.1f} {lm['steps']:>6d} "
            f"{row['ours_ns_per_particle_step']:>9.1f} {ours['steps']:>6d} "
            f"{row['ratio_lammps_over_ours']:>12.2f}  {row['others_cores']}"
        )
        print(line, flush=True)
        lines.append(line)
    tag = "_quick" if args.quick else ""
    with open(out / f"dem_scaling_lammps{tag}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (out / f"dem_scaling_lammps{tag}.txt").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
