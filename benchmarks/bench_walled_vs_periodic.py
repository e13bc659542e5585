"""The walled biaxial box against the periodic biaxial cell: peak friction angle against N.

Both tests run on the same preparation (frictionless isotropic compression to the scene
pressure, friction switched on, relaxed; for the box the periodic images are cut by walls and
the box compressed back to the pressure before friction is switched on), at the same
inertial number (the box at the peak rate of its cosine law), mu = 0.5, 2D bidisperse disks,
8 % axial strain. Printed side by side per N and seed: the periodic cell's peak angle
asin((s1 - s2)/(s1 + s2)) from its virial stress (the peak rule of ``dem.protocols``: the
first maximum of the ratio smoothed over 0.01 of e_D that stands out of the noise, see
docs/element-tests.md "The peak"; rows measured before it, without ``peak_rule = 1``, hold the
largest raw sample), the box's from its virial over the box area
(equal to the wall stress up to the inertial part), from its core stress (farther than two
diameters from the walls) and from the wall forces F/A alone, the difference walled -
periodic, the volume fractions (periodic, box core, boundary layer within one diameter of a
wall) and the wall friction mobilisation (sum |f_t| / sum f_n over the wall contacts).

    python benchmarks/bench_walled_vs_periodic.py                # N = 200, 800 (3 seeds), 3200
    python benchmarks/bench_walled_vs_periodic.py --quick        # toy size, ~20 s
    python benchmarks/bench_walled_vs_periodic.py --plot-only    # table and chart from the CSV
    python benchmarks/bench_walled_vs_periodic.py --sizes 3200 --append   # one more row

A pair that fails is printed as FAILED and left out of the CSV.

Writes benchmarks/results/protocols_walled_vs_periodic.csv and .png (``--out`` elsewhere).
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from tqdm.auto import tqdm  # noqa: E402

from dem.protocols import run_protocol  # noqa: E402

OUT = Path(__file__).resolve().parent / "results"
NAME = "protocols_walled_vs_periodic"
FIELDS = [
    "N",
    "seed",
    "wall_friction",
    "strain",
    "inertial_number",
    "periodic_peak_deg",
    "periodic_residual_deg",
    "periodic_strain_at_peak",
    "periodic_peak_is_maximum",
    "walled_peak_deg",
    "walled_core_peak_deg",
    "walled_walls_peak_deg",
    "walled_residual_deg",
    "walled_strain_at_peak",
    "walled_peak_is_maximum",
    "difference_deg",
    "periodic_volume_fraction",
    "walled_core_volume_fraction",
    "walled_layer_volume_fraction",
    "walled_box_volume_fraction",
    "wall_tangential_ratio_max",
    "periodic_inertial_number",
    "walled_inertial_number",
    "periodic_wall_time_s",
    "walled_wall_time_s",
    "peak_rule",
]


def run_pair(
    N: int,
    seed: int,
    strain: float = 0.08,
    inertial_number: float = 1e-3,
    outputs=60,
    wall_friction: bool = False,
):
    """One periodic and one walled biaxial test on the same scene; a CSV row (dict)."""
    base = {"N": N, "seed": seed, "strain": strain, "inertial_number": inertial_number}
    t = time.perf_counter()
    per = run_protocol({**base, "type": "biaxial", "outputs": outputs})
    t_per = time.perf_counter() - t
    t = time.perf_counter()
    wal = run_protocol(
        {**base, "type": "walled_biaxial", "outputs": outputs, "wall_friction": wall_friction}
    )
    t_wal = time.perf_counter() - t
    p, w = per.attrs, wal.attrs
    return {
        "N": N,
        "seed": seed,
        "wall_friction": int(wall_friction),
        "strain": strain,
        "inertial_number": inertial_number,
        "periodic_peak_deg": p["friction_angle_peak_deg"],
        "periodic_residual_deg": p["friction_angle_residual_deg"],
        "periodic_strain_at_peak": p["strain_at_peak"],
        "periodic_peak_is_maximum": int(p["peak_kind"] == "maximum"),
        "walled_peak_deg": w["friction_angle_peak_deg"],
        "walled_core_peak_deg": w["friction_angle_peak_core_deg"],
        "walled_walls_peak_deg": w["friction_angle_peak_walls_deg"],
        "walled_residual_deg": w["friction_angle_residual_deg"],
        "walled_strain_at_peak": w["strain_at_peak"],
        "walled_peak_is_maximum": int(w["peak_kind"] == "maximum"),
        "difference_deg": w["friction_angle_peak_deg"] - p["friction_angle_peak_deg"],
        "periodic_volume_fraction": p["prepared_volume_fraction"],
        "walled_core_volume_fraction": w["core_volume_fraction"],
        "walled_layer_volume_fraction": w["boundary_layer_volume_fraction"],
        "walled_box_volume_fraction": w["prepared_volume_fraction"],
        "wall_tangential_ratio_max": w["wall_tangential_ratio_max"],
        "periodic_inertial_number": p["inertial_number_achieved"],
        "walled_inertial_number": w["inertial_number_achieved"],
        "periodic_wall_time_s": t_per,
        "walled_wall_time_s": t_wal,
        "peak_rule": 1,
    }


def read_csv(path):
    """The rows of a CSV written by :func:`write_csv`."""
    with open(path) as fh:
        rows = [
            {k: float(v) if v not in ("", None) else float("nan") for k, v in r.items()}
            for r in csv.DictReader(fh)
        ]
    for r in rows:
        r["N"], r["seed"] = int(r["N"]), int(r["seed"])
        # rows measured before the walls could be frictionless had frictional walls
        r["wall_friction"] = int(r.get("wall_friction", 1))
        # rows measured before the peak rule hold the largest raw sample (peak_rule 0)
        r["peak_rule"] = int(np.nan_to_num(r.get("peak_rule", 0.0)))
    return rows


def write_csv(rows, path):
    """All rows so far (rewritten after every pair, so a late failure loses nothing)."""
    with open(path, "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=FIELDS, restval="")
        wr.writeheader()
        wr.writerows(rows)


def summary(rows):
    """Per N (and wall type): mean and standard deviation over seeds of both peaks, of their
    strains and of the difference, from the rows of the current peak rule where a group has
    any (else from its old rows, flagged ``peak_rule = 0``)."""
    out = []
    keys = ("periodic_peak_deg", "walled_peak_deg", "periodic_strain_at_peak")
    keys += ("walled_strain_at_peak",)
    for wf, N in sorted({(r["wall_friction"], r["N"]) for r in rows}):
        sel = [r for r in rows if r["N"] == N and r["wall_friction"] == wf]
        if any(r["peak_rule"] for r in sel):  # the current rule's rows replace the old ones
            sel = [r for r in sel if r["peak_rule"]]
        col = {k: np.array([r[k] for r in sel]) for k in keys}
        diff = np.array([r["difference_deg"] for r in sel])
        sd = lambda a: float(np.std(a, ddof=1)) if a.size > 1 else float("nan")  # noqa: E731
        out.append(
            {
                "N": N,
                "wall_friction": wf,
                "seeds": len(sel),
                "periodic": float(col["periodic_peak_deg"].mean()),
                "periodic_sd": sd(col["periodic_peak_deg"]),
                "walled": float(col["walled_peak_deg"].mean()),
                "walled_sd": sd(col["walled_peak_deg"]),
                "diff": float(diff.mean()),
                "diff_sd": sd(diff),
                "periodic_strain": float(col["periodic_strain_at_peak"].mean()),
                "periodic_strain_sd": sd(col["periodic_strain_at_peak"]),
                "walled_strain": float(col["walled_strain_at_peak"].mean()),
                "walled_strain_sd": sd(col["walled_strain_at_peak"]),
                "peak_rule": int(sel[0]["peak_rule"]),
            }
        )
    return out


def plot(rows, summ, path):
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))

    def curve(ax, ss, key, **kw):
        """mean +- sd over seeds of ``key`` against N, one point per summary row"""
        ax.errorbar(
            [s["N"] for s in ss],
            [s[key] for s in ss],
            yerr=[0 if math.isnan(s[key + "_sd"]) else s[key + "_sd"] for s in ss],
            capsize=3,
            **kw,
        )

    styles = {0: ("frictionless walls", "s", "C1"), 1: ("frictional walls", "^", "C2")}
    per = {}
    for s in summ:  # the periodic cell does not depend on the walls: one curve
        per.setdefault(s["N"], s)
    Np = sorted(per)
    curve(a1, [per[n] for n in Np], "periodic", marker="o", color="C0", label="periodic cell")
    for wf, (lab, m, col) in styles.items():
        ss = [s for s in summ if s["wall_friction"] == wf]
        if not ss:
            continue
        curve(a1, ss, "walled", marker=m, color=col, label=f"walled box, {lab}")
        curve(a2, ss, "diff", marker=m, color=col, label=f"{lab}: mean +- sd over seeds")
        rr = [r for r in rows if r["wall_friction"] == wf]
        new = {r["N"] for r in rr if r["peak_rule"]}  # the rows the summary used, as there
        rr = [r for r in rr if r["peak_rule"] or r["N"] not in new]
        a2.scatter(
            [r["N"] for r in rr], [r["difference_deg"] for r in rr], marker="x", color=col, s=15
        )
    a1.set_xscale("log")
    a1.set_xlabel("N (2D bidisperse disks)")
    a1.set_ylabel("peak friction angle [deg]")
    a1.set_title("mu = 0.5, I = 1e-3, 8 % axial strain")
    a1.legend(fontsize=8)
    a2.axhline(0.0, color="k", lw=0.8)
    a2.set_xscale("log")
    a2.set_xlabel("N")
    a2.set_ylabel("peak angle, walled - periodic [deg] (x: each seed)")
    a2.legend(fontsize=8)
    for ax in (a1, a2):
        ax.minorticks_off()
        ax.set_xticks(Np, [str(int(n)) for n in Np])
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="toy size (smoke test)")
    ap.add_argument("--out", type=Path, default=OUT, help="results folder")
    ap.add_argument("--sizes", type=int, nargs="*", help="N values instead of the default plan")
    ap.add_argument("--seeds", type=int, nargs="*", help="seeds for --sizes (default 0)")
    ap.add_argument("--plot-only", action="store_true", help="table and chart from the CSV")
    ap.add_argument("--append", action="store_true", help="add to the rows of the CSV")
    ap.add_argument(
        "--wall-friction", action="store_true", help="frictional walls (default: frictionless)"
    )
    args = ap.parse_args(argv)
    if args.quick:
        plan, strain, outputs = [(60, 0)], 0.02, 8
    else:
        plan = [(200, s) for s in (0, 1, 2)] + [(800, s) for s in (0, 1, 2)] + [(3200, 0)]
        strain, outputs = 0.08, 60
    if args.plot_only:  # the table and the chart again from the CSV
        report(read_csv(args.out / f"{NAME}.csv"), args.out)
        return 0
    if args.sizes:
        plan = [(N, s) for N in args.sizes for s in (args.seeds or [0])]
    args.out.mkdir(parents=True, exist_ok=True)
    rows = read_csv(args.out / f"{NAME}.csv") if args.append else []
    for N, seed in tqdm(plan, desc="walled vs periodic", unit="pair"):
        try:
            r = run_pair(N, seed, strain=strain, outputs=outputs, wall_friction=args.wall_friction)
        except (RuntimeError, ValueError) as e:  # a failed run is reported, not hidden
            tqdm.write(f"N = {N:5d} seed {seed}: FAILED: {e}")
            continue
        rows.append(r)
        write_csv(rows, args.out / f"{NAME}.csv")
        tqdm.write(
            f"N = {N:5d} seed {seed}: periodic {r['periodic_peak_deg']:5.1f} deg, walled "
            f"{r['walled_peak_deg']:5.1f} (core {r['walled_core_peak_deg']:5.1f}, F/A "
            f"{r['walled_walls_peak_deg']:5.1f}), walled - periodic {r['difference_deg']:+5.1f}; "
            f"phi periodic {r['periodic_volume_fraction']:.4f} core "
            f"{r['walled_core_volume_fraction']:.4f} layer {r['walled_layer_volume_fraction']:.4f}"
            f"; times {r['periodic_wall_time_s']:.0f} s / {r['walled_wall_time_s']:.0f} s"
        )
    if not rows:
        return 1
    report(rows, args.out)
    return 0


def report(rows, out):
    """Print the per-N table and write the chart."""
    summ = summary(rows)
    print(
        f"\n{'walls':>12} {'N':>6} {'seeds':>5} {'periodic':>14} {'walled':>14} "
        f"{'walled-periodic':>16} {'e_D at peak: periodic':>22} {'walled':>16}"
    )
    for s in summ:
        walls = "frictional" if s["wall_friction"] else "frictionless"
        print(
            f"{walls:>12} {s['N']:6d} {s['seeds']:5d} {s['periodic']:7.2f} +- "
            f"{s['periodic_sd']:4.2f} "
            f"{s['walled']:7.2f} +- {s['walled_sd']:4.2f} {s['diff']:+9.2f} +- {s['diff_sd']:4.2f}"
            f" {s['periodic_strain']:13.4f} +- {s['periodic_strain_sd']:6.4f}"
            f" {s['walled_strain']:7.4f} +- {s['walled_strain_sd']:6.4f}"
            + ("" if s["peak_rule"] else "  (largest raw sample: rows before the peak rule)")
        )
    plot(rows, summ, out / f"{NAME}.png")


if __name__ == "__main__":
    raise SystemExit(main())
