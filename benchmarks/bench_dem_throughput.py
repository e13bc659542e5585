"""DEM throughput: our engine against LAMMPS on the same dense packings.

1. ``compare``: the scenes of ``_lammps_scenes.SCENES`` (``--scenes``, those of ``--dims``):
   10,000 frictional polydisperse spheres in SI units sheared at 1/s, the same packing
   static, 10,000 monodisperse spheres in reduced units, static (issue 15's scene), and
   10,000 bidisperse disks sheared at 1/s; linear spring-dashpot + tangential spring with
   Coulomb friction (mu = 0.5); ours on 1 and 2 threads against LAMMPS ``pair
   gran/hooke/history`` on 1 and 2 cores, from the same state, with the same stiffness,
   damping, dt and skin (see ``_lammps_scenes.py``). Each figure is the best of 3 timed runs
   of >= ``--seconds`` (default 10 s) after a warm-up; the load the other processes put on the
   machine during each run is recorded, LAMMPS' own time breakdown (Pair, Neigh, Comm,
   Modify, Output, Other) is printed, and the machine (CPU model, SIMD flags, LLVM target)
   is printed beside every table and written into every row.
2. ``scaling``: ns per particle-step and peak memory per particle for N = 1e3 .. 1e6 (tiled
   copies of a 1000-particle packing, particle order shuffled), each N in a fresh subprocess
   (``ru_maxrss`` minus that of a 1000-particle run).
3. ``jit``: start-up time of a subprocess with a cold kernel cache (fresh
   ``MICROMACRO_KERNEL_CACHE``) and with a warm one (same folder again).
4. ``--against REV`` (only this part): the engine of git revision ``REV`` (its ``dem`` and
   ``contracts``) against this checkout's, in one run on one machine: the compare scenes,
   frictional and frictionless, one thread, ns per particle-step in CPU time, ``--repeats``
   rounds alternating one process per side (``benchmarks/_against.py``); medians and minima
   per side, and new/old. This is the before/after figure a kernel change is asked for.

Usage::

    python benchmarks/bench_dem_throughput.py                 # everything (~8 min)
    python benchmarks/bench_dem_throughput.py --parts compare --seconds 10
    python benchmarks/bench_dem_throughput.py --parts compare --scenes static_mono_3d
    python benchmarks/bench_dem_throughput.py --quick         # toy sizes, seconds (smoke test)
    python benchmarks/bench_dem_throughput.py --against main --repeats 5   # before/after

Writes ``benchmarks/results/dem_throughput.csv``, ``dem_scaling.csv``, ``dem_jit.csv``,
``dem_scaling.png`` and the printed tables as ``dem_throughput.txt``, ``dem_scaling.txt``,
``dem_jit.txt`` (``--against``: ``dem_against.csv|txt``).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _lammps_scenes as S  # noqa: E402
from _against import against, machine  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
HERE = Path(__file__).resolve()


def _shear(dim: int, rate: float) -> np.ndarray:
    L = np.zeros((dim, dim))
    L[0, 1] = rate
    return L


def _log(lines: list[str], text: str = "") -> None:
    print(text, flush=True)
    lines.append(text)


# ------------------------------------------------------------------------ ours
def time_ours(
    pk: dict,
    p: S.Params,
    seconds: float,
    warmup: int,
    contact="frictional",
    threads: int = 1,
    clock=time.perf_counter,
) -> dict:
    """One timed run of our engine from packing ``pk``: warm-up, then >= ``seconds`` of
    ``clock`` (wall time by default; ``time.process_time`` for CPU time)."""
    from dem.simulation import Simulation

    sim = Simulation(S.dem_scene(pk, p, contact), dt=p.dt(pk["radius"]), threads=threads)
    sim.set_velocity_gradient(_shear(p.dim, p.shear_rate))
    sim.run(warmup)  # compiles / primes: the list build and first touches of the arrays
    t0 = clock()
    sim.run(warmup)  # the step count is estimated from a second warm-up, without those
    t_w = max(clock() - t0, 1e-9)
    steps = max(int(math.ceil(seconds * warmup / t_w)), 2)
    builds = lambda: getattr(sim, "list_builds", -1)  # noqa: E731 (absent before 0.1's layout)
    b0 = builds()
    with S.LoadMeter() as lm:
        t0 = clock()
        sim.run(steps)
        t = clock() - t0
    n = sim.N
    return {
        "seconds": t,
        "steps": steps,
        "atoms": n,
        "rate": n * steps / t,
        "builds": builds() - b0,
        "others": lm.others,
        "loadavg": lm.loadavg,
        "pressure": float(np.trace(sim.stress()) / p.dim),
        "shear_stress": float(sim.stress()[0, 1]),
    }


# ------------------------------------------------------------------------ before/after
AGAINST_CONTACTS = ("frictional", "frictionless")


def measure_ours(args) -> dict:
    """Child of ``--against``: ns per particle-step (CPU time, one thread) of the engine on
    ``PYTHONPATH``, on the compare scenes (packings from the parent's cache)."""
    out = {}
    for name, p in scene_params(args):
        pk = S.build_packing(p, progress=False, relax=args.relax, fast=args.quick)
        for contact in AGAINST_CONTACTS:
            r = time_ours(pk, p, args.seconds, args.warmup, contact, clock=time.process_time)
            out[f"{name} {contact} N={p.n} ns/p-step"] = 1e9 / r["rate"]
    return out


def scene_params(args) -> list[tuple[str, S.Params]]:
    """The compare scenes picked by ``--scenes`` and ``--dims``: (name, parameters)."""
    out = []
    for name in args.scenes_t:
        p = S.SCENES[name][0](args.n)
        if p.dim in args.dims_t:
            out.append((name, p))
    return out


def part_against(args, lines, rows):
    """The engine of git revision ``args.against`` against this checkout's, in one run: the
    compare scenes (frictional and frictionless, one thread, CPU time), ``args.repeats``
    alternating rounds of one process per side; medians and minima per side."""
    for _, p in scene_params(args):  # both sides start from the same cached packings
        S.build_packing(p, progress=not args.quick, relax=args.relax, fast=args.quick)
    extra = [
        "--dims",
        args.dims,
        "--scenes",
        args.scenes,
        "--n",
        str(args.n),
        "--seconds",
        str(args.seconds),
        "--warmup",
        str(args.warmup),
        "--relax",
        str(args.relax),
    ]
    extra += ["--quick"] if args.quick else []
    table = against(HERE, args.against, args.repeats, extra, packages=("dem", "contracts"))
    runs = table.pop("_runs")
    _log(
        lines,
        f"\n== engine at {args.against} (old) against this checkout (new), "
        f"{args.repeats} alternating rounds, CPU time; {machine()}",
    )
    _log(
        lines,
        f"{'scene':<52}{'old median':>12}{'new median':>12}{'old min':>10}"
        f"{'new min':>10}{'new/old med':>13}{'new/old min':>13}",
    )
    for k, (o, n) in table.items():
        lo = min(r[k] for r in runs["old"])
        ln = min(r[k] for r in runs["new"])
        _log(
            lines,
            f"{k:<52}{o:>12.1f}{n:>12.1f}{lo:>10.1f}{ln:>10.1f}{n / o:>13.3f}{ln / lo:>13.3f}",
        )
        rows.append(
            {
                "scene": k,
                "old_rev": args.against,
                "old_median": round(o, 2),
                "new_median": round(n, 2),
                "old_min": round(lo, 2),
                "new_min": round(ln, 2),
                "new_over_old_median": round(n / o, 4),
                "new_over_old_min": round(ln / lo, 4),
                "rounds": args.repeats,
                "machine": machine(),
            }
        )


# ------------------------------------------------------------------------ LAMMPS
def time_lammps(pk: dict, p: S.Params, seconds: float, warmup: int, cores: int, wd: Path):
    """One timed LAMMPS run (a probe run first sets the step count for >= ``seconds``)."""
    dt, skin = p.dt(pk["radius"]), p.skin(pk["radius"])
    data = wd / "data.txt"
    if not data.exists():
        S.write_lammps_data(data, pk, p.dim, shear_rate=p.shear_rate)
    probe = S.run_lammps_timed(S.lammps_input(p, "data.txt", dt, skin, 0, warmup), wd, cores)
    steps = max(int(math.ceil(seconds * probe["steps"] / max(probe["seconds"], 1e-9))), 2)
    with S.LoadMeter() as lm:
        r = S.run_lammps_timed(S.lammps_input(p, "data.txt", dt, skin, warmup, steps), wd, cores)
    r["rate"] = r["atoms"] * r["steps"] / r["seconds"]
    r["others"] = lm.others
    r["loadavg"] = lm.loadavg
    return r


def best_of(fn, repeats: int, quiet_wait: float, max_others: float = 0.3, max_tries=None):
    """Best rate of ``repeats`` runs; a run during which other processes used more than
    ``max_others`` cores is repeated (up to ``max_tries`` runs in all, default repeats + 1).
    Returns (best, all)."""
    runs = []
    max_tries = max_tries or repeats + 1
    clean = 0
    while len(runs) < max_tries and clean < repeats:
        if quiet_wait > 0:
            S.wait_for_quiet(quiet_wait, max_others)
        r = fn()
        runs.append(r)
        clean += r["others"] <= max_others
    ok = [r for r in runs if r["others"] <= max_others] or runs
    return max(ok, key=lambda r: r["rate"]), runs


def part_compare(args, lines, rows):
    have_lammps = S.find_lammps() is not None and not args.no_lammps
    where = machine()
    for name, p in scene_params(args):
        dim = p.dim
        pk = S.build_packing(p, progress=not args.quick, relax=args.relax, fast=args.quick)
        nc, ov = S.contact_count(pk)
        phi = float(pk["phi"])
        _log(
            lines,
            f"\n== {name}: {S.SCENES[name][1]}\n   N = {p.n}, phi = {phi:.4f}, packing pressure "
            f"= {float(pk['pressure']):.4g}, contacts/particle = {2 * nc / p.n:.2f}, mean "
            f"overlap/r = {ov:.3g}, largest = {float(pk['max_overlap']):.3g}, dt = "
            f"{p.dt(pk['radius']):.4g}, skin = {p.skin(pk['radius']):.4g}, shear rate = "
            f"{p.shear_rate}\n   machine: {where}",
        )
        res = {}
        best, runs = best_of(
            lambda: time_ours(pk, p, args.seconds, args.warmup),  # noqa: B023
            args.repeats,
            args.quiet_wait,
        )
        res["ours 1 thread"] = (best, runs, "ours", 1)
        best, runs = best_of(
            lambda: time_ours(pk, p, args.seconds, args.warmup, threads=2),  # noqa: B023
            args.repeats,
            args.quiet_wait,
        )
        best["mode"] = "numba-2-threads"
        res["ours 2 threads"] = (best, runs, "ours", 2)
        if have_lammps:
            with tempfile.TemporaryDirectory() as tmp:
                for cores in (1, 2):
                    wd = Path(tmp)
                    best, runs = best_of(
                        lambda: time_lammps(pk, p, args.seconds, args.warmup, cores, wd),  # noqa: B023
                        args.repeats,
                        args.quiet_wait,
                    )
                    res[f"LAMMPS {cores} core" + ("s" if cores > 1 else "")] = (
                        best,
                        runs,
                        "lammps",
                        cores,
                    )
        ref1 = res.get("LAMMPS 1 core", (None,))[0]
        ref2 = res.get("LAMMPS 2 cores", (None,))[0]
        _log(
            lines,
            f"{'code':<18}{'Mparticle-steps/s':>19}{'ns/p-step':>11}{'vs LAMMPS 1':>13}"
            f"{'vs LAMMPS 2':>13}{'rebuilds':>10}{'steps':>9}  others [cores] per run",
        )
        for label, (b, runs, code, cores) in res.items():
            r1 = b["rate"] / ref1["rate"] if ref1 else float("nan")
            r2 = b["rate"] / ref2["rate"] if ref2 else float("nan")
            loads = "/".join(f"{r['others']:.2f}" for r in runs)
            _log(
                lines,
                f"{label:<18}{b['rate'] / 1e6:>19.3f}{1e9 / b['rate']:>11.1f}{r1:>13.3f}"
                f"{r2:>13.3f}{b['builds']:>10d}{b['steps']:>9d}  {loads}",
            )
            rows.append(
                {
                    "scene": name,
                    "dim": dim,
                    "n": p.n,
                    "phi": round(phi, 5),
                    "code": code,
                    "cores": cores,
                    "mode": b.get("mode", "numba-serial"),
                    "steps": b["steps"],
                    "seconds": round(b["seconds"], 4),
                    "particle_steps_per_s": round(b["rate"]),
                    "ns_per_particle_step": round(1e9 / b["rate"], 2),
                    "ratio_to_lammps_1": round(r1, 4),
                    "ratio_to_lammps_2": round(r2, 4),
                    "rebuilds": b["builds"],
                    "others_cores": round(b["others"], 3),
                    "loadavg_1min": round(b["loadavg"], 2),
                    "all_rates": "/".join(f"{r['rate']:.0f}" for r in runs),
                    "all_others": loads,
                    "machine": where,
                }
            )
        for label, (b, _, code, _) in res.items():
            if code == "lammps" and b.get("breakdown"):
                _log(
                    lines,
                    f"{label} time breakdown (% of its loop): "
                    + ", ".join(f"{k} {v:.1f}" for k, v in b["breakdown"].items()),
                )
        if ref1:
            o = res["ours 1 thread"][0]
            _log(
                lines,
                f"pressure: ours {o['pressure']:.5g}, "
                f"LAMMPS {ref1.get('press', float('nan')):.5g}; "
                f"shear stress (compression positive): ours {o['shear_stress']:.4g}, "
                f"LAMMPS pxy {ref1.get('pxy', float('nan')):.4g} (different run lengths)",
            )


# ------------------------------------------------------------------------ scaling
SCALING_REPS = {
    3: [(1, 1, 1), (5, 2, 1), (5, 5, 4), (10, 10, 10)],
    2: [(1, 1), (5, 2), (10, 10), (40, 25)],
}


def worker(dim, reps, seconds: float, base_n: int, relax: int, fast: bool, idle: bool) -> dict:
    """Subprocess body: one tiled scene, one timed run; prints a JSON line."""
    p = S.params(dim, base_n)
    pk = S.build_packing(p, progress=False, relax=relax, fast=fast)
    pk = S.tile(pk, reps, seed=1) if np.prod(reps) > 1 else pk
    if idle:
        # the baseline: everything loaded and a base-size run, no large arrays
        r = time_ours(pk, p, 0.2, 5)
    else:
        n = pk["s"].shape[0]
        warm = max(2, int(2e5 // n))
        r = time_ours(pk, p, seconds, warm)
    r["maxrss_kb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r


def part_scaling(args, lines, rows):
    base_n = args.base_n
    _log(
        lines,
        f"\n== scaling: tiled {base_n}-particle packings (order shuffled), one run each "
        f"of >= {args.scaling_seconds} s, fresh subprocess per N",
    )
    env = dict(os.environ)
    for dim in args.dims_t:
        cmd0 = [
            sys.executable,
            str(HERE),
            "--worker",
            str(dim),
            "--seconds",
            str(args.scaling_seconds),
            "--base-n",
            str(base_n),
            "--relax",
            str(args.relax),
        ]
        cmd0 += ["--fast"] if args.quick else []
        base = json.loads(
            subprocess.run(
                cmd0 + ["--idle", "1"], capture_output=True, text=True, check=True, env=env
            )
            .stdout.strip()
            .splitlines()[-1]
        )
        _log(
            lines,
            f"{dim}D baseline ({base_n} particles, all loaded): ru_maxrss = "
            f"{base['maxrss_kb'] / 1024:.0f} MiB",
        )
        _log(
            lines,
            f"{'N':>9}{'Mp-steps/s':>12}{'ns/p-step':>11}{'bytes/particle':>16}"
            f"{'steps':>7}{'rebuilds':>9}{'others':>8}{'wall [s]':>10}",
        )
        reps_list = SCALING_REPS[dim][: args.scaling_points]
        for reps in reps_list:
            t0 = time.perf_counter()
            out = subprocess.run(
                cmd0 + ["--reps", *map(str, reps)],
                capture_output=True,
                text=True,
                env=env,
                timeout=600,
            )
            wall = time.perf_counter() - t0
            if out.returncode != 0:
                _log(lines, f"N = {base_n * int(np.prod(reps))}: failed: {out.stderr[-500:]}")
                continue
            r = json.loads(out.stdout.strip().splitlines()[-1])
            n = r["atoms"]
            if n == base_n and r["maxrss_kb"] < base["maxrss_kb"]:
                # the idle run compiled something (a kernel template edited meanwhile): the
                # base-size run is the better empty baseline
                base["maxrss_kb"] = r["maxrss_kb"]
            mem = (r["maxrss_kb"] - base["maxrss_kb"]) * 1024 / max(n - base_n, 1)
            if n == base_n:
                mem = float("nan")
            _log(
                lines,
                f"{n:>9d}{r['rate'] / 1e6:>12.3f}{1e9 / r['rate']:>11.1f}{mem:>16.0f}"
                f"{r['steps']:>7d}{r['builds']:>9d}{r['others']:>8.2f}{wall:>10.1f}",
            )
            rows.append(
                {
                    "dim": dim,
                    "n": n,
                    "particle_steps_per_s": round(r["rate"]),
                    "ns_per_particle_step": round(1e9 / r["rate"], 2),
                    "bytes_per_particle": round(mem) if math.isfinite(mem) else "",
                    "maxrss_mib": round(r["maxrss_kb"] / 1024, 1),
                    "baseline_maxrss_mib": round(base["maxrss_kb"] / 1024, 1),
                    "steps": r["steps"],
                    "seconds": round(r["seconds"], 3),
                    "rebuilds": r["builds"],
                    "others_cores": round(r["others"], 3),
                    "loadavg_1min": round(r["loadavg"], 2),
                    "subprocess_wall_s": round(wall, 1),
                }
            )


def plot_scaling(rows, path: Path):
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for dim, mk in ((3, "o-"), (2, "s-")):
        rr = [r for r in rows if r["dim"] == dim]
        if not rr:
            continue
        n = [r["n"] for r in rr]
        ax[0].semilogx(n, [r["ns_per_particle_step"] for r in rr], mk, label=f"{dim}D")
        m = [(r["n"], r["bytes_per_particle"]) for r in rr if r["bytes_per_particle"] != ""]
        if m:
            ax[1].semilogx(*zip(*m, strict=True), mk, label=f"{dim}D")
    ax[0].set(
        xlabel="N particles",
        ylabel="ns per particle-step",
        ylim=(0, None),
        title="cost per particle-step (one thread)",
    )
    ax[1].set(
        xlabel="N particles",
        ylabel="peak RSS per particle [bytes]",
        ylim=(0, None),
        title="memory per particle",
    )
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
        a.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------ JIT
_JIT_SNIPPET = """
import sys, time, json
t0 = time.perf_counter()
sys.path.insert(0, {bench!r})
import numpy as np
import _lammps_scenes as S
from dem.simulation import Simulation
t1 = time.perf_counter()
p = S.params({dim}, {n})
pk = S.build_packing(p, progress=False, relax={relax}, fast={fast})
sc = S.dem_scene(pk, p, "frictional")
t2 = time.perf_counter()
sim = Simulation(sc, dt=p.dt(pk["radius"]))
L = np.zeros(({dim}, {dim})); L[0, 1] = 1.0
sim.set_velocity_gradient(L)
sim.run(10)
t3 = time.perf_counter()
print(json.dumps({{"import": t1 - t0, "scene": t2 - t1, "first_run": t3 - t2, "total": t3 - t0}}))
"""


def part_jit(args, lines, rows):
    _log(
        lines,
        f"\n== JIT warm-up: a fresh process builds a {args.base_n}-particle sheared "
        "frictional scene and runs 10 steps",
    )
    _log(
        lines,
        f"{'dim':>4}{'cache':>7}{'import [s]':>12}{'Simulation+10 steps [s]':>25}"
        f"{'total [s]':>11}{'others':>8}",
    )
    for dim in args.dims_t:
        S.build_packing(
            S.params(dim, args.base_n), progress=False, relax=args.relax, fast=args.quick
        )
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, MICROMACRO_KERNEL_CACHE=cache)
            code = _JIT_SNIPPET.format(
                bench=str(HERE.parent), dim=dim, n=args.base_n, relax=args.relax, fast=args.quick
            )
            for label in ("cold", "warm"):
                with S.LoadMeter() as lm:
                    out = subprocess.run(
                        [sys.executable, "-c", code],
                        capture_output=True,
                        text=True,
                        env=env,
                        check=True,
                    )
                r = json.loads(out.stdout.strip().splitlines()[-1])
                _log(
                    lines,
                    f"{dim:>4}{label:>7}{r['import']:>12.2f}{r['first_run']:>25.2f}"
                    f"{r['total']:>11.2f}{lm.others:>8.2f}",
                )
                rows.append(
                    {
                        "dim": dim,
                        "cache": label,
                        **{k: round(v, 3) for k, v in r.items()},
                        "others_cores": round(lm.others, 3),
                        "loadavg_1min": round(lm.loadavg, 2),
                    }
                )


def _write_csv(path: Path, rows: list[dict]):
    if not rows:
        return
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--parts", default="compare,scaling,jit")
    ap.add_argument("--quick", action="store_true", help="toy sizes (smoke test)")
    ap.add_argument("--no-lammps", action="store_true")
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument(
        "--quiet-wait",
        type=float,
        default=5.0,
        help="wait up to this long for a quiet machine before each timed run",
    )
    ap.add_argument("--scaling-seconds", type=float, default=5.0)
    ap.add_argument("--scaling-points", type=int, default=None, help="default 4 (quick 2)")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--dims", default="3,2", help="dimensions for compare/scaling/jit")
    ap.add_argument(
        "--scenes",
        default=",".join(S.SCENES),
        help=f"compare/--against scenes, of {', '.join(S.SCENES)} (those of --dims)",
    )
    ap.add_argument("--base-n", type=int, default=1000, help="packing tiled for the scaling")
    ap.add_argument("--relax", type=int, default=20_000, help="relaxation steps of a packing")
    ap.add_argument("--worker", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--reps", type=int, nargs="+", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--idle", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--fast", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument(
        "--against",
        metavar="REV",
        help="only the engine at git revision REV against this checkout (ns/p-step, CPU time)",
    )
    ap.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    args.dims_t = tuple(int(d) for d in args.dims.split(","))
    args.scenes_t = tuple(s for s in args.scenes.split(",") if s)
    bad = [s for s in args.scenes_t if s not in S.SCENES]
    if bad:
        ap.error(f"--scenes: unknown {', '.join(bad)} (known: {', '.join(S.SCENES)})")
    if args.measure:  # child process of --against: one JSON line
        print(json.dumps(measure_ours(args)))
        return 0
    if args.worker:
        reps = args.reps or (1,) * args.worker
        r = worker(
            args.worker, reps, args.seconds, args.base_n, args.relax, args.fast, bool(args.idle)
        )
        print(json.dumps(r))
        return 0
    if args.quick:
        args.n, args.seconds, args.repeats, args.warmup = 250, 0.05, 1, 5
        args.quiet_wait, args.scaling_seconds = 0.0, 0.05
        args.scaling_points = args.scaling_points or 2
        args.base_n, args.relax = 250, 300
    args.scaling_points = args.scaling_points or 4
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    parts = set(args.parts.split(","))
    head = (
        f"DEM throughput benchmark; {os.cpu_count()} CPUs, load average at start "
        f"{os.getloadavg()[0]:.2f}; quick={args.quick}; {S.engine_version()}\n"
        f"machine: {machine()}"
    )
    if args.against:
        parts = {"against"}
    todo = (
        ("against", part_against, "dem_against"),
        ("compare", part_compare, "dem_throughput"),
        ("scaling", part_scaling, "dem_scaling"),
        ("jit", part_jit, "dem_jit"),
    )
    for name, fn, stem in todo:
        if name not in parts:
            continue
        lines: list[str] = []
        rows: list[dict] = []
        _log(lines, head)
        fn(args, lines, rows)
        _write_csv(out / f"{stem}.csv", rows)
        if name == "compare" and args.dims != "3,2":
            stem += "_" + "_".join(f"{d}d" for d in args.dims_t)
        if name == "scaling":
            plot_scaling(rows, out / "dem_scaling.png")
        (out / f"{stem}.txt").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
