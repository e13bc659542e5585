"""Speed against accuracy of the DEM engine: error and wall time as functions of dt / t_c.

1. Head-on collisions (500 independent pairs, 1000 particles, so the wall time is a real
   cost): a sphere of radius 0.5 mm against one of q times that, q log-uniform in [1, 10], the
   contacts starting at random phases within a step (dt = t_c/N of the r:r pair, N not a whole
   number), so that the errors of a contact's start and end do not cancel. Measured e_n (and
   t_c) of every pair against its closed form (``dem.contact_laws``), mean and worst over the
   pairs: the linear spring-dashpot with e_n = 0.5 given (``linear``: the engine's discrete
   correction of gamma on), with the gamma/m_eff of e_n = 0.5 given (``linear_gamma``: the
   scheme alone, the LAMMPS convention) and Hertz with the Tsuji dashpot (e_n = 0.5 by
   construction of ``hertz_damping_alpha``).
2. A dense periodic packing without damping (1000 spheres, volume fraction 0.62, random
   velocities giving a kinetic energy equal to the stored elastic energy): largest relative
   drift of the total energy (kinetic + rotational + elastic + dissipated - work in) over
   ``--periods`` contact times, frictionless, and with an elastic tangential spring (mu huge,
   so nothing slides and the system stays conservative).

dt / t_c runs from 1/10.3 to 1/200.7. Usage::

    python benchmarks/bench_dem_accuracy.py            # ~2-4 min
    python benchmarks/bench_dem_accuracy.py --quick    # toy sizes (smoke test)

Writes ``benchmarks/results/dem_accuracy.csv``, ``dem_accuracy.png`` (two panels: error vs
dt/t_c and error vs wall time; collisions: mean over pairs, solid, and worst pair, dashed) and
``dem_accuracy.txt``.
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
RATIOS = (10.3, 14.1, 20.7, 30.3, 50.5, 70.7, 100.5, 140.3, 200.7)


def collision_scene(law: str, pairs: int, speed: float, dt: float | None = None, seed: int = 3):
    """``pairs`` independent head-on collisions along x, far apart on a lattice; returns
    (scene, info) with the closed-form e_n and t_c of every pair and the contact's start time.

    Every pair is a sphere of radius r against one of radius q r, q log-uniform in [1, 10]
    (``q = 1`` for the first pair), so t_c/dt differs from pair to pair (50 to 71 at the default
    dt); with ``dt`` the gaps put the contacts' starts at random phases within a step. With
    whole t_c/dt and equal pairs the errors of a contact's start and end cancel, which is the
    favourable case this benchmark avoids. Laws: ``linear`` (e_n = 0.5 given: the engine's
    calibrated dashpot), ``linear_gamma`` (the gamma/m_eff of e_n = 0.5 at r:r given: the
    scheme without the calibration, the LAMMPS convention) and ``hertz`` (Tsuji dashpot for
    e_n = 0.5, velocity independent; t_c not compared).
    """
    from dem import contact_laws as cl
    from dem.scene import Contact, Domain, HertzNormal, LinearNormal, Particles, Scene

    r, rho, e = 0.5e-3, 2500.0, 0.5
    rng = np.random.default_rng(seed)
    q = np.exp(rng.uniform(0.0, math.log(10.0), pairs))
    q[0] = 1.0
    m = rho * 4 / 3 * math.pi * r**3
    ma, mb = np.full(pairs, m), m * q**3
    meff = ma * mb / (ma + mb)
    k = 1.0e3
    if law == "linear":
        normal = LinearNormal(stiffness=k, restitution=e)
        gamma = cl.linear_damping_factor(e) * np.sqrt(meff * k)
    elif law == "linear_gamma":
        gn = cl.linear_damping_factor(e) * math.sqrt(k / (0.5 * m))
        normal = LinearNormal(stiffness=k, damping_per_mass=gn)
        gamma = gn * meff
    else:
        normal = HertzNormal(youngs_modulus=1.0e7, poisson_ratio=0.3, restitution=e)
    if law == "hertz":
        reff = r * q / (1 + q)
        t_c = cl.hertz_contact_time(meff, reff, normal.effective_modulus, speed)
        e_exact = np.full(pairs, e)  # alpha is solved so that e_n = restitution at every speed
    else:
        eta = gamma / (2 * meff)
        t_c = np.pi / np.sqrt(k / meff - eta**2)
        e_exact = np.exp(-eta * t_c)
    t_in = 0.5 * t_c[0] + (0.0 if dt is None else dt * rng.uniform(0.0, 1.0, pairs))
    gap = speed * t_in
    side = int(math.ceil(pairs ** (1 / 3)))
    a = 25 * r
    cells = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:pairs]
    centre = (cells + 0.5) * a
    x = np.concatenate([centre, centre])
    x[:pairs, 0] -= r + 0.5 * gap
    x[pairs:, 0] += q * r + 0.5 * gap
    v = np.zeros_like(x)
    v[:pairs, 0] = speed * mb / (ma + mb)
    v[pairs:, 0] = -speed * ma / (ma + mb)
    hi = tuple(float(h) for h in side * a * np.ones(3))
    sc = Scene(
        Particles(np.concatenate([np.full(pairs, r), q * r]), x, density=rho, velocity=v),
        Contact(normal),
        Domain(lo=(0.0, 0.0, 0.0), hi=hi, periodic=(False, False, False)),
    )
    info = {"e": e_exact, "t_c": t_c, "t_in": t_in, "ra": np.full(pairs, r), "rb": q * r}
    return sc, info


def run_collisions(law: str, ratio: float, pairs: int, speed: float = 0.1) -> dict:
    """The collisions at dt = t_c(r, r) / ratio: mean and worst relative errors over pairs."""
    from dem.simulation import Simulation

    _, info0 = collision_scene(law, pairs, speed)
    dt = info0["t_c"][0] / ratio
    sc, info = collision_scene(law, pairs, speed, dt=dt)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulation(sc, dt=dt)
    steps = int(math.ceil((info["t_in"].max() + 1.3 * info["t_c"].max()) / dt)) + 3
    with S.LoadMeter() as lm:
        t0 = time.perf_counter()
        sim.run(steps)
        wall = time.perf_counter() - t0
    x = sim.to_scene_order(sim.positions)
    u = sim.to_scene_order(sim.v)[:pairs, 0] - sim.to_scene_order(sim.v)[pairs:, 0]
    delta = info["ra"] + info["rb"] - (x[pairs:, 0] - x[:pairs, 0])
    err_e = np.abs(-u / speed / info["e"] - 1.0)
    # t_c: from the start (free flight from t = 0) to where the separated pair's straight
    # flight line of the overlap crosses zero
    err_t = np.abs((sim.time - delta / u - info["t_in"]) / info["t_c"] - 1.0)
    row = {
        "case": f"collision {law}",
        "dt_over_tc": 1.0 / ratio,
        "steps": steps,
        "particles": 2 * pairs,
        "wall_s": wall,
        "quantity": "e_n",
        "measured": float(np.mean(-u / speed)),
        "exact": float(info["e"].mean()),
        "error": float(err_e.mean()),
        "worst_phase_error": float(err_e.max()),
        "t_c_error": float(err_t.mean()) if law != "hertz" else float("nan"),
        "t_c_worst_error": float(err_t.max()) if law != "hertz" else float("nan"),
        "separated": bool(np.all(u < 0)),
        "others_cores": lm.others,
    }
    return row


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
        coll = c.startswith("collision")
        lab = c + (" (e_n rel. error, mean)" if coll else " (max |dE|/E0)")
        (line,) = ax[0].loglog(x, y, mk + "-", label=lab)
        ax[1].loglog(wt, y, mk + "-", color=line.get_color(), label=lab)
        if coll:
            yw = [max(r["worst_phase_error"], 1e-17) for r in rr]
            kw = {"color": line.get_color(), "label": c + " (worst pair)"}
            ax[0].loglog(x, yw, mk + "--", mfc="none", **kw)
            ax[1].loglog(wt, yw, mk + "--", mfc="none", **kw)
    xs = np.array([1 / 200, 1 / 10])
    ax[0].loglog(xs, 1e-2 * (xs / 0.1) ** 2, "k:", label="slope 2")
    ax[0].axhline(1e-3, color="0.6", lw=0.8)
    ax[0].set(xlabel="dt / t_c", ylabel="relative error", title="error against time step")
    ax[1].set(
        xlabel="wall time [s] (one thread)", ylabel="relative error", title="error against cost"
    )
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
    ax[0].legend(fontsize=6)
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
    ap.add_argument("--cases", default="linear,linear_gamma,hertz,elastic,elastic_frictional")
    ap.add_argument("--relax", type=int, default=20_000)
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    if args.quick:
        args.pairs, args.n, args.periods, args.relax = 8, 250, 3.0, 300
        args.ratios = args.ratios or "10,20"
    ratios = [float(x) for x in (args.ratios or ",".join(map(str, RATIOS))).split(",")]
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
        if case in ("linear", "linear_gamma", "hertz"):
            run_collisions(case, 10, 2)
        else:
            pk = pk or S.build_packing(
                p, progress=not args.quick, relax=args.relax, fast=args.quick
            )
            run_packing(case, 10, pk, p, 1.0)
        for ratio in ratios:
            if case in ("linear", "linear_gamma", "hertz"):
                r = run_collisions(case, ratio, args.pairs)
            else:
                r = run_packing(case, ratio, pk, p, args.periods)
            rows.append(r)
    log(
        f"{'case':<26}{'dt/t_c':>9}{'steps':>7}{'quantity':>12}{'measured':>12}{'exact':>8}"
        f"{'error':>10}{'worst':>10}{'t_c err':>10}{'t_c worst':>10}{'wall [s]':>9}{'others':>7}"
    )
    for r in rows:
        log(
            f"{r['case']:<26}{'1/' + format(1 / r['dt_over_tc'], '.4g'):>9}{r['steps']:>7d}"
            f"{r['quantity']:>12}{r['measured']:>12.6g}{r['exact']:>8.4g}{r['error']:>10.2e}"
            f"{r.get('worst_phase_error', float('nan')):>10.2e}"
            f"{r.get('t_c_error', float('nan')):>10.2e}"
            f"{r.get('t_c_worst_error', float('nan')):>10.2e}"
            f"{r['wall_s']:>9.3f}{r['others_cores']:>7.2f}"
        )
    # observed orders between the finest steps
    for c in dict.fromkeys(r["case"] for r in rows):
        rr = [r for r in rows if r["case"] == c and r["error"] > 0]
        if len(rr) >= 2:
            x = np.log([r["dt_over_tc"] for r in rr])
            y = np.log([r["error"] for r in rr])
            msg = f"{c}: fitted order of the error in dt = {np.polyfit(x, y, 1)[0]:.2f}"
            if c.startswith("collision"):
                yw = np.log([max(r["worst_phase_error"], 1e-300) for r in rr])
                msg += f" (mean), {np.polyfit(x, yw, 1)[0]:.2f} (worst pair)"
            log(msg)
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
