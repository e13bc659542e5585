"""Benchmarks of the element tests: what a biaxial test costs, and what a lower inertial
number buys.

    python benchmarks/bench_protocols.py [--quick] [--out DIR] [--seeds K]

Three parts, each timed with the kernels compiled beforehand (no JIT in the figures), the
preparation and the test phase timed separately (``Driver.prepare`` / ``Driver.strain_path``):

1. ``default``: the default biaxial test (``dem.protocols.default_config``) in 2D (400 disks)
   and 3D (500 spheres), mu = 0.5, to 10 % axial strain at I = 1e-3.
2. ``scaling_N``: 2D biaxial tests to 2 % axial strain at I = 1e-3 for N = 200 ... 1600: the
   cost per particle and per time step (ours) against the linear law (the first N scaled).
3. ``scaling_I`` / accuracy: the SAME prepared packing (2D, N = 400, one per seed) loaded to
   5 % axial strain at I = 1e-2, 1e-3 and 1e-4. The cost of the test phase (ours) against the
   quasi-static law cost ~ 1/I (scaled from I = 1e-2), and the peak friction angle
   asin((s1 - s2)/(s1 + s2)) against its quasi-static limit, estimated per seed by
   extrapolating phi(I) linearly in I from I = 1e-3 and 1e-4 (``phi_qs = phi(1e-4) -
   (phi(1e-3) - phi(1e-4)) / 9``). The chart plots that error against the test's wall time,
   with the seed-to-seed scatter of phi(1e-4) (a different sample of the same size) as the
   line below which a lower I does not help at this N.

Budget: about 15 minutes on one free core (I = 1e-4 at N = 400 to 5 % strain is ~1e6 time
steps per seed; that choice of N and strain is what makes I = 1e-4 feasible). ``--quick`` is
toy size (seconds; the smoke test). Writes ``protocols_cost.csv``, ``protocols_accuracy.csv``
and ``protocols_accuracy.png`` into ``--out`` (default ``benchmarks/results``).
"""

from __future__ import annotations

import argparse
import csv
import os
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dem.protocols import Driver, default_config, parse, run_protocol  # noqa: E402

OUT = Path(__file__).resolve().parent / "results"


def load_average() -> float:
    """1-minute load average (the machine is shared: read the timings against it)."""
    try:
        return os.getloadavg()[0]
    except OSError:  # pragma: no cover - not on every platform
        return float("nan")


def prepared(cfg):
    """The prepared packing of ``cfg``: ``(sim, saved state, wall time of the preparation)``."""
    t0 = time.perf_counter()
    sim, _ = Driver(cfg).prepare()
    return sim, sim.copy_state(), time.perf_counter() - t0


def run_timed(cfg, state=None):
    """Prepare (or restore ``state``, a :func:`prepared` packing) and run the strain path.

    Returns ``(dataset, prep_wall_s, test_wall_s, test_steps)``."""
    drv = Driver(cfg)
    t0 = time.perf_counter()
    if state is None:
        sim, _ = drv.prepare()
    else:
        sim, st, _ = state
        sim.restore_state(st)
    t1 = time.perf_counter()
    s0 = sim.step_count
    rec = drv.strain_path(sim)
    t2 = time.perf_counter()
    ds = drv.dataset(sim, rec, t2 - t0)
    return ds, t1 - t0, t2 - t1, sim.step_count - s0


def main(argv=None):
    """Run the three parts and write the CSV/PNG files; returns the rows."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="toy sizes (smoke test)")
    ap.add_argument("--out", default=str(OUT), help="output folder")
    ap.add_argument("--seeds", type=int, default=None, help="seeds of the accuracy part")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    q = args.quick
    toy = {"relax_ratio": 1e-2} if q else {}  # quick: a packing, not a quiet one
    rows = []

    def row(case, cfg, ds, prep, test, steps, seed=None):
        sc, pr = cfg.scene, cfg.protocol
        r = {
            "case": case,
            "dimension": sc.dimension,
            "N": sc.N,
            "seed": sc.seed if seed is None else seed,
            "inertial_number": pr.inertial_number,
            "strain": pr.path[-1],
            "prep_wall_s": round(prep, 3),
            "test_wall_s": round(test, 3),
            "test_steps": steps,
            "ns_per_particle_step": round(1e9 * test / max(steps * sc.N, 1), 2),
            "peak_deg": round(ds.attrs.get("friction_angle_peak_deg", float("nan")), 3),
            "residual_deg": round(ds.attrs.get("friction_angle_residual_deg", float("nan")), 3),
            "inertial_number_achieved": ds.attrs.get("inertial_number_achieved", float("nan")),
            "stress_error_rms": ds.attrs.get("stress_error_rms", float("nan")),
            "load_average": round(load_average(), 2),
        }
        rows.append(r)
        return r

    # compile the 2D and 3D kernels first: JIT time is not part of any figure
    for dim in (2,) if q else (2, 3):
        extra = {} if dim == 2 else {"distribution": "monodisperse"}
        run_protocol(
            {"type": "deviatoric", "strain": 1e-3, "N": 30, "dimension": dim, **extra, **toy}
        )

    # 1. the default biaxial test
    print("== default biaxial test (mu = 0.5, 10 % axial strain, I = 1e-3)")
    for dim in (2,) if q else (2, 3):
        cfg = default_config(dim)
        if q:
            cfg = parse({"type": "biaxial", "strain": 0.005, "N": 30, "outputs": 10, **toy})
        ds, prep, test, steps = run_timed(cfg)
        r = row("default_biaxial", cfg, ds, prep, test, steps)
        print(
            f"  {dim}D N = {cfg.scene.N}: prepare {prep:.1f} s + test {test:.1f} s "
            f"({steps} steps, {r['ns_per_particle_step']:.0f} ns per particle-step); "
            f"peak {r['peak_deg']:.1f} deg, residual {r['residual_deg']:.1f} deg, "
            f"I achieved {r['inertial_number_achieved']:.2e}"
        )

    # 2. cost against N
    print("== cost against N (2D biaxial, 2 % axial strain, I = 1e-3)")
    ns = (30, 60) if q else (200, 400, 800, 1600)
    first = None
    for n in ns:
        cfg = parse(
            {"type": "biaxial", "strain": 0.005 if q else 0.02, "N": n, "outputs": 20, **toy}
        )
        ds, prep, test, steps = run_timed(cfg)
        r = row("scaling_N", cfg, ds, prep, test, steps)
        first = first or (n, test / steps)
        lin = first[1] * n / first[0]
        print(
            f"  N = {n:5d}: test {test:7.1f} s, {1e3 * test / steps:.3f} ms/step "
            f"(linear law {1e3 * lin:.3f}; ours/linear {test / steps / lin:.2f}); "
            f"prepare {prep:.1f} s"
        )

    # 3. cost and accuracy against I, on the same packings
    inerts = (1e-2, 1e-3) if q else (1e-2, 1e-3, 1e-4)
    seeds = range(args.seeds if args.seeds is not None else (1 if q else 2))
    n_acc = 30 if q else 400
    strain = 0.005 if q else 0.05
    print(f"== cost and peak angle against I (2D, N = {n_acc}, {100 * strain:g} % axial strain)")
    acc = {}
    for seed in seeds:

        def config(inert, seed=seed):
            return parse(
                {
                    "type": "biaxial",
                    "strain": strain,
                    "N": n_acc,
                    "seed": seed,
                    "inertial_number": inert,
                    "outputs": 100,
                    **toy,
                }
            )

        # one packing per seed, prepared as for the lowest I, restored before every test
        state = prepared(config(min(inerts)))
        for inert in sorted(inerts, reverse=True):
            cfg = config(inert)
            ds, _, test, steps = run_timed(cfg, state)
            r = row("scaling_I", cfg, ds, state[2], test, steps)
            acc[(seed, inert)] = (test, r["peak_deg"])
            print(
                f"  seed {seed} I = {inert:g}: test {test:7.1f} s ({steps} steps), peak "
                f"{r['peak_deg']:.2f} deg, I achieved {r['inertial_number_achieved']:.2e}"
            )
    keys = list(rows[0])
    with open(out / "protocols_cost.csv", "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=keys)
        wr.writeheader()
        wr.writerows(rows)

    lo, hi = min(inerts), sorted(inerts)[1]
    acc_rows = []
    for seed in seeds:
        p_lo, p_hi = acc[(seed, lo)][1], acc[(seed, hi)][1]
        qs = p_lo - (p_hi - p_lo) * lo / (hi - lo)  # linear in I through the two lowest
        for inert in inerts:
            w, pk = acc[(seed, inert)]
            acc_rows.append(
                {
                    "seed": seed,
                    "inertial_number": inert,
                    "test_wall_s": round(w, 3),
                    "peak_deg": pk,
                    "peak_quasistatic_estimate_deg": round(qs, 3),
                    "abs_error_deg": round(abs(pk - qs), 3),
                }
            )
    scatter = float(np.std([acc[(s, lo)][1] for s in seeds], ddof=1)) if len(seeds) > 1 else 0.0
    with open(out / "protocols_accuracy.csv", "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(acc_rows[0]))
        wr.writeheader()
        wr.writerows(acc_rows)

    print("== side by side: test-phase cost ratio between successive I, ours vs the 1/I law")
    for a, b in zip(sorted(inerts, reverse=True), sorted(inerts, reverse=True)[1:], strict=False):
        wa = np.mean([acc[(s, a)][0] for s in seeds])
        wb = np.mean([acc[(s, b)][0] for s in seeds])
        print(f"  I = {a:g} -> {b:g}: ours {wb / wa:.1f}x, 1/I law {a / b:.0f}x")
    print("== peak friction angle against its quasi-static estimate (mean over seeds)")
    for inert in inerts:
        errs = [r["abs_error_deg"] for r in acc_rows if r["inertial_number"] == inert]
        walls = [r["test_wall_s"] for r in acc_rows if r["inertial_number"] == inert]
        print(f"  I = {inert:g}: |error| {np.mean(errs):.2f} deg at {np.mean(walls):.1f} s")
    print(f"  seed-to-seed scatter of the peak at I = {lo:g}, N = {n_acc}: {scatter:.2f} deg")

    fig, ax = plt.subplots(figsize=(5.5, 4))
    floor = 1e-2
    for seed in seeds:
        pts = [(r["test_wall_s"], r["abs_error_deg"]) for r in acc_rows if r["seed"] == seed]
        ax.plot(
            *zip(*[(w, max(e, floor)) for w, e in pts], strict=True), "o-", label=f"seed {seed}"
        )
    for r in acc_rows:
        if r["seed"] == 0:
            ax.annotate(
                f"I={r['inertial_number']:g}", (r["test_wall_s"], max(r["abs_error_deg"], floor))
            )
    if scatter > 0:
        ax.axhline(scatter, color="k", ls="--", lw=1, label=f"seed scatter (N = {n_acc})")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time of the test phase [s]")
    ax.set_ylabel("|peak angle - quasi-static estimate| [deg]")
    ax.set_title(
        f"2D biaxial, N = {n_acc}, mu = 0.5 (errors < {floor} shown at {floor})", fontsize=9
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "protocols_accuracy.png", dpi=120)
    plt.close(fig)

    # cost chart: test wall time against N and against 1/I
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.6))
    sN = [r for r in rows if r["case"] == "scaling_N"]
    a1.loglog([r["N"] for r in sN], [r["test_wall_s"] for r in sN], "o-", label="ours")
    a1.loglog(
        [r["N"] for r in sN],
        [sN[0]["test_wall_s"] * r["N"] / sN[0]["N"] for r in sN],
        "k--",
        label="linear in N",
    )
    a1.set_xlabel("N (2D, 2 % axial strain, I = 1e-3)")
    a1.set_ylabel("test wall time [s]")
    a1.legend(fontsize=8)
    sI = [r for r in rows if r["case"] == "scaling_I" and r["seed"] == 0]
    a2.loglog(
        [1 / r["inertial_number"] for r in sI], [r["test_wall_s"] for r in sI], "o-", label="ours"
    )
    a2.loglog(
        [1 / r["inertial_number"] for r in sI],
        [sI[0]["test_wall_s"] * sI[0]["inertial_number"] / r["inertial_number"] for r in sI],
        "k--",
        label="cost ~ 1/I",
    )
    a2.set_xlabel(f"1/I (2D, N = {n_acc}, {100 * strain:g} % strain)")
    a2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "protocols_cost.png", dpi=120)
    plt.close(fig)
    print(f"wrote {out / 'protocols_cost.csv'}, protocols_accuracy.csv/png, protocols_cost.png")
    return rows


if __name__ == "__main__":
    main()
