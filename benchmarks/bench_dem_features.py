"""Features cost nothing when they are off: one packing, one kernel per feature set.

The engine compiles one kernel per combination of scene features (``dem.kernels.Features``); a
feature that is off is a compile-time ``False`` and its code is not in the kernel. This script
runs the same sheared 3D packing (10,000 spheres, volume fraction 0.62, the throughput scene of
``bench_dem_throughput.py``) with

* ``frictionless``: linear spring-dashpot only: the engine's lean kernel;
* ``frictionless (all compiled in)``: the same physics, but run by a kernel built with
  ``Features(FRICTION=True, ROLLING=True, TORSION=True, WALLS=True, GRAVITY=True)`` and those
  features switched off by their parameters (mu = mu_r = mu_o = 0, no walls, g = 0): what a
  single all-features kernel would cost this scene. The two must give the same trajectory;
* ``frictional`` (the benchmark law), ``frictional + rolling + torsion``, ``Luding + friction``,
  and ``frictional + energy bookkeeping``: what each feature costs when it is on;

and prints particle-steps per second and the ratio to the lean kernel (best of ``--repeats``
runs of >= ``--seconds`` each).

Usage::

    python benchmarks/bench_dem_features.py              # ~2 min
    python benchmarks/bench_dem_features.py --quick      # toy size (smoke test)

Writes ``benchmarks/results/dem_features.csv`` and ``dem_features.txt``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _lammps_scenes as S  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"

VARIANTS = {
    "frictionless": ("frictionless", None),
    "frictionless (all compiled in)": ("frictionless", "all_off"),
    "frictional": ("frictional", None),
    "frictional + rolling + torsion": ("rolling_torsion", None),
    "Luding + friction": ("luding", None),
    "frictional + energy bookkeeping": ("frictional", "energy"),
}


def make_sim(pk, p, contact: str, mode: str | None):
    """A sheared simulation of the packing; ``mode="all_off"`` swaps in the all-features
    kernel with every extra feature switched off by its parameters."""
    from dem.kernels import get_kernel
    from dem.layout import Param as K
    from dem.simulation import Simulation

    kw = {"track_energy": True} if mode == "energy" else {}
    sim = Simulation(S.dem_scene(pk, p, contact, **kw), dt=p.dt(pk["radius"]))
    if mode == "all_off":
        feats = dataclasses.replace(
            sim.features, FRICTION=True, ROLLING=True, TORSION=True, WALLS=True, GRAVITY=True
        )
        sim.features = feats
        sim.kernel = get_kernel(feats)
        prm = sim.prm
        prm[K.KT], prm[K.GT], prm[K.MUS], prm[K.MUD] = 1.0, 0.0, 0.0, 0.0
        prm[K.KR], prm[K.GR], prm[K.MUR] = 1.0, 0.0, 0.0
        prm[K.KO], prm[K.GO], prm[K.MUO] = 1.0, 0.0, 0.0
        prm[K.GX : K.GX + 3] = 0.0
        sim._prime()
    L = np.zeros((p.dim, p.dim))
    L[0, 1] = p.shear_rate
    sim.set_velocity_gradient(L)
    return sim


def time_sim(factory, seconds: float, warmup: int) -> dict:
    sim = factory()
    t0 = time.perf_counter()
    sim.run(warmup)
    tw = max(time.perf_counter() - t0, 1e-9)
    steps = max(int(np.ceil(seconds * warmup / tw)), 2)
    with S.LoadMeter() as lm:
        t0 = time.perf_counter()
        sim.run(steps)
        t = time.perf_counter() - t0
    return {
        "rate": sim.N * steps / t,
        "steps": steps,
        "seconds": t,
        "others": lm.others,
        "loadavg": lm.loadavg,
        "kernel": sim.kernel.__name__,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="toy size (smoke test)")
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--quiet-wait", type=float, default=5.0)
    ap.add_argument("--relax", type=int, default=20_000)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    if args.quick:
        args.n, args.seconds, args.repeats, args.warmup = 250, 0.05, 1, 5
        args.quiet_wait, args.relax = 0.0, 300
    chosen = [v for v in args.variants.split(",") if v]
    unknown = [v for v in chosen if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"--variants: unknown {unknown}; choose from {list(VARIANTS)}")
    p = S.params(3, args.n)
    pk = S.build_packing(p, progress=not args.quick, relax=args.relax, fast=args.quick)
    lines: list[str] = []

    def log(t=""):
        print(t, flush=True)
        lines.append(t)

    log(
        f"Feature cost: 3D, N = {p.n}, phi = {p.phi}, sheared at {p.shear_rate} 1/s, dt = "
        f"{p.dt(pk['radius']):.4g} s; {os.cpu_count()} CPUs, load average "
        f"{os.getloadavg()[0]:.2f}"
    )
    # the all-features kernel must reproduce the lean kernel's trajectory
    if "frictionless (all compiled in)" in chosen and "frictionless" in chosen:
        a = make_sim(pk, p, "frictionless", None)
        b = make_sim(pk, p, "frictionless", "all_off")
        a.run(200)
        b.run(200)
        dx = float(np.max(np.abs(a.positions - b.positions)))
        log(
            f"lean vs all-compiled-in kernel after 200 steps: max |dx| = {dx:.3g} m "
            f"(mean radius {np.mean(pk['radius']):.3g} m)"
        )
    rows = []
    res = {}
    for name in chosen:
        contact, mode = VARIANTS[name]
        runs = []
        for _ in range(args.repeats + 1):
            if args.quiet_wait > 0:
                S.wait_for_quiet(args.quiet_wait)
            runs.append(
                time_sim(lambda c=contact, m=mode: make_sim(pk, p, c, m), args.seconds, args.warmup)
            )
            if sum(r["others"] <= 0.3 for r in runs) >= args.repeats:
                break
        ok = [r for r in runs if r["others"] <= 0.3] or runs
        res[name] = (max(ok, key=lambda r: r["rate"]), runs)
    lean = res.get("frictionless", (None,))[0]
    log(
        f"{'kernel':<34}{'Mp-steps/s':>11}{'ns/p-step':>11}{'vs lean':>9}{'steps':>7}"
        "  others [cores] per run"
    )
    for name, (b, runs) in res.items():
        ratio = b["rate"] / lean["rate"] if lean else float("nan")
        loads = "/".join(f"{r['others']:.2f}" for r in runs)
        log(
            f"{name:<34}{b['rate'] / 1e6:>11.3f}{1e9 / b['rate']:>11.1f}{ratio:>9.3f}"
            f"{b['steps']:>7d}  {loads}"
        )
        rows.append(
            {
                "variant": name,
                "n": p.n,
                "particle_steps_per_s": round(b["rate"]),
                "ns_per_particle_step": round(1e9 / b["rate"], 2),
                "ratio_to_frictionless": round(ratio, 4),
                "steps": b["steps"],
                "seconds": round(b["seconds"], 3),
                "others_cores": round(b["others"], 3),
                "loadavg_1min": round(b["loadavg"], 2),
                "all_others": loads,
                "all_rates": "/".join(f"{r['rate']:.0f}" for r in runs),
            }
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "dem_features.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (out / "dem_features.txt").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
