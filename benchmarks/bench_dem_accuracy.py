"""Speed against accuracy of the DEM engine: error and wall time as functions of dt / t_c.

1. Head-on collisions (500 independent pairs of 0.5 mm spheres, 1000 particles, so the wall
   time is a real cost): measured restitution against the analytic e_n of ``dem.contact_laws``
   for the linear spring-dashpot (e_n = 0.5, ``linear_restitution``) and for Hertz with the
   Tsuji dashpot (e_n = 0.5 by construction of ``hertz_damping_alpha``; t_c the elastic Hertz
   time ``hertz_contact_time`` at the impact speed).
2. A dense periodic packing without damping (1000 spheres, volume fraction 0.62, random
   velocities giving a kinetic energy equal to the stored elastic energy): largest relative
   drift of the total energy (kinetic + rotational + elastic + dissipated - work in) over
   ``--periods`` contact times, frictionless, and with an elastic tangential spring (mu huge,
   so nothing slides and the system stays conservative).

dt / t_c runs from 1/10 to 1/200. Usage::

    python benchmarks/bench_dem_accuracy.py            # ~1-2 min
    python benchmarks/bench_dem_accuracy.py --quick    # toy sizes (smoke test)

Writes ``benchmarks/results/dem_accuracy.csv``, ``dem_accuracy.png`` (two panels: error vs
dt/t_c and error vs wall time) and ``dem_accuracy.txt``.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import time
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _lammps_scenes as S  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
RATIOS = (10, 14, 20, 30, 50, 70, 100, 140, 200)


def collision_scene(
    law: str, pairs: int, speed: float, gap_time: float | None, dt: float | None = None
):
    """``pairs`` head-on collisions along x on a lattice; returns (scene, analytic e_n, t_c).

    With ``dt`` the pairs' gaps differ by fractions of a step, so the collisions start at phases
    spread uniformly over a time step (a contact's error depends on where its start and end fall
    between steps)."""
    from dem import contact_laws as cl
    from dem.scene import Contact, Domain, HertzNormal, LinearNormal, Particles, Scene

    r, rho, e = 0.5e-3, 2500.0, 0.5
    m = rho * 4 / 3 * math.pi * r**3
    meff = 0.5 * m
    if law == "linear":
        k = 1.0e3
        normal = LinearNormal(stiffness=k, restitution=e)
        gamma = cl.linear_damping_factor(e) * math.sqrt(meff * k)
        t_c = cl.linear_contact_time(k, meff, gamma)
        e_exact = cl.linear_restitution(k, meff, gamma)
    else:
        normal = HertzNormal(youngs_modulus=1.0e7, poisson_ratio=0.3, restitution=e)
        t_c = cl.hertz_contact_time(meff, 0.5 * r, normal.effective_modulus, speed)
        e_exact = e  # alpha is solved so that e_n = restitution at every speed
    gap = speed * (0.5 * t_c if gap_time is None else gap_time)
    if dt is not None:
        gap = gap + speed * dt * (np.arange(pairs) + 0.5) / pairs
    side = int(math.ceil(pairs ** (1 / 3)))
    a = 8 * r
    cells = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:pairs]
    centre = (cells + 0.5) * a
    off = np.zeros((pairs, 3))
    off[:, 0] = r + 0.5 * np.broadcast_to(gap, (pairs,))
    x = np.concatenate([centre - off, centre + off])
    v = np.zeros_like(x)
    v[:pairs, 0] = 0.5 * speed
    v[pairs:, 0] = -0.5 * speed
    hi = tuple(float(h) for h in side * a * np.ones(3))
    sc = Scene(
        Particles(np.full(2 * pairs, r), x, density=rho, velocity=v),
        Contact(normal),
        Domain(lo=(0.0, 0.0, 0.0), hi=hi, periodic=(False, False, False)),
    )
    return sc, e_exact, t_c


def run_collisions(law: str, ratio: int, pairs: int, speed: float = 0.1) -> dict:
    from dem.simulation import Simulation

    _, _, t_c = collision_scene(law, pairs, speed, None)
    dt = t_c / ratio
    sc, e_exact, t_c = collision_scene(law, pairs, speed, None, dt=dt)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulation(sc, dt=dt)
    steps = int(math.ceil(3.0 * t_c / dt))
    with S.LoadMeter() as lm:
        t0 = time.perf_counter()
        sim.run(steps)
        wall = time.perf_counter() - t0
    vrel = sim.v[pairs:, 0] - sim.v[:pairs, 0]
    e = vrel / speed
    return {
        "case": f"collision {law}",
        "dt_over_tc": 1.0 / ratio,
        "steps": steps,
        "particles": 2 * pairs,
        "wall_s": wall,
        "quantity": "e_n",
        "measured": float(e.mean()),
        "exact": e_exact,
        "error": abs(float(e.mean()) - e_exact) / e_exact,
        "worst_phase_error": float(np.max(np.abs(e - e_exact)) / e_exact),
        "spread_over_pairs": float(e.max() - e.min()),
        "others_cores": lm.others,
    }


def run_packing(contact: str, ratio: int, pk: dict, p: S.Params, periods: float) -> dict:
    from dem.simulation import Simulation

    # the packing holds overlaps up to ~0.2 r: raise the blow-up threshold above them
    sc = S.dem_scene(pk, p, contact, track_energy=True, meta={"deform": False}, max_overlap=0.6)
    probe = Simulation(sc)
    t_c = probe.t_c  # elastic contact time of the two lightest particles
    sim = Simulation(sc, dt=t_c / ratio)
    rng = np.random.default_rng(7)
    e_el = sim.energies()["elastic"]
    v = rng.standard_normal(sim.v.shape)
    v -= v.mean(axis=0)
    ke = 0.5 * np.sum(sim.mass[:, None] * v**2)
    sim.v[:] = v * math.sqrt(e_el / ke)
    sim.w[:] = 0.0

    def total(s):
        en = s.energies()
        return (
            en["kinetic"]
            + en["rotational"]
            + en["elastic"]
            + en["dissipated"]
            - en["work_walls"]
            - en["work_cell"]
            - en["work_gravity"]
            - en["work_prescribed"]
        )

    e0 = total(sim)
    steps = int(math.ceil(periods * ratio))
    worst = [0.0]

    def cb(s):
        worst[0] = max(worst[0], abs(total(s) - e0) / e0)

    chunk = max(1, steps // 50)
    with S.LoadMeter() as lm:
        t0 = time.perf_counter()
        sim.run(steps, callback=cb, chunk=chunk)
        wall = time.perf_counter() - t0
    return {
        "case": f"packing {contact}",
        "dt_over_tc": 1.0 / ratio,
        "steps": steps,
        "particles": sim.N,
        "wall_s": wall,
        "quantity": "max |dE|/E0",
        "measured": worst[0],
        "exact": 0.0,
        "error": worst[0],
        "final_drift": (total(sim) - e0) / e0,
        "others_cores": lm.others,
    }


def plot(rows, path: Path):
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    cases = list(dict.fromkeys(r["case"] for r in rows))
    for c, mk in zip(cases, "osD^v", strict=False):
        rr = [r for r in rows if r["case"] == c]
        x = [r["dt_over_tc"] for r in rr]
        y = [max(r["error"], 1e-17) for r in rr]
        wt = [r["wall_s"] for r in rr]
        lab = c + (" (e_n rel. error)" if c.startswith("collision") else " (max |dE|/E0)")
        ax[0].loglog(x, y, mk + "-", label=lab)
        ax[1].loglog(wt, y, mk + "-", label=lab)
    xs = np.array([1 / 200, 1 / 10])
    ax[0].loglog(xs, 1e-2 * (xs / 0.1) ** 2, "k:", label="slope 2")
    ax[0].set(xlabel="dt / t_c", ylabel="relative error", title="error against time step")
    ax[1].set(
        xlabel="wall time [s] (one thread)", ylabel="relative error", title="error against cost"
    )
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="toy sizes (smoke test)")
    ap.add_argument("--pairs", type=int, default=500)
    ap.add_argument("--n", type=int, default=1000, help="particles of the dense packing")
    ap.add_argument("--periods", type=float, default=100.0, help="contact times simulated")
    ap.add_argument("--ratios", default=None, help="dt = t_c / ratio, comma separated")
    ap.add_argument("--cases", default="linear,hertz,elastic,elastic_frictional")
    ap.add_argument("--relax", type=int, default=20_000)
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    if args.quick:
        args.pairs, args.n, args.periods, args.relax = 8, 250, 3.0, 300
        args.ratios = args.ratios or "10,20"
    ratios = [int(x) for x in (args.ratios or ",".join(map(str, RATIOS))).split(",")]
    cases = args.cases.split(",")
    lines: list[str] = []

    def log(t=""):
        print(t, flush=True)
        lines.append(t)

    log(
        f"Speed against accuracy; {os.cpu_count()} CPUs, load average "
        f"{os.getloadavg()[0]:.2f}; {S.engine_version()}"
    )
    rows = []
    p = S.params(3, args.n)
    pk = None
    for case in cases:
        # compile once before timing
        if case in ("linear", "hertz"):
            run_collisions(case, 10, 2)
        else:
            pk = pk or S.build_packing(
                p, progress=not args.quick, relax=args.relax, fast=args.quick
            )
            run_packing(case, 10, pk, p, 1.0)
        for ratio in ratios:
            if case in ("linear", "hertz"):
                r = run_collisions(case, ratio, args.pairs)
            else:
                r = run_packing(case, ratio, pk, p, args.periods)
            rows.append(r)
    log(
        f"{'case':<28}{'dt/t_c':>8}{'steps':>8}{'quantity':>13}{'measured':>14}{'exact':>9}"
        f"{'rel. error':>12}{'wall [s]':>10}{'others':>8}"
    )
    for r in rows:
        log(
            f"{r['case']:<28}{'1/' + str(round(1 / r['dt_over_tc'])):>8}{r['steps']:>8d}"
            f"{r['quantity']:>13}{r['measured']:>14.7g}{r['exact']:>9.4g}{r['error']:>12.3e}"
            f"{r['wall_s']:>10.3f}{r['others_cores']:>8.2f}"
        )
    # observed orders between the finest steps
    for c in dict.fromkeys(r["case"] for r in rows):
        rr = [r for r in rows if r["case"] == c and r["error"] > 0]
        if len(rr) >= 2:
            x = np.log([r["dt_over_tc"] for r in rr])
            y = np.log([r["error"] for r in rr])
            log(f"{c}: fitted order of the error in dt = {np.polyfit(x, y, 1)[0]:.2f}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(out / "dem_accuracy.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    plot(rows, out / "dem_accuracy.png")
    (out / "dem_accuracy.txt").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
