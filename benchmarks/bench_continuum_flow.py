"""Benchmark: steady dense flow, mesh size and element order against error and wall time.

Split-bottom cell (nonlocal fluidity, H/R_s = 0.29): band centre R_c and width W at the surface
for P1 and P2 meshes, error against the finest P2 solution (the reference), wall time, and
throughput (DOFs x Newton iterations per second). Side by side: R_c against the
Fenistein-van Hecke law (the experimental peer). Inclined plane (local mu(I)): L2 error against
the Bagnold profile per DOF and per second.

``--against REV``: the same code at git revision ``REV`` (e.g. the commit before the shared
Numba assembly, when the flows used scikit-fem forms) and the checkout side by side, each in
its own process, interleaved ``--reps`` times (medians): CPU time of one evaluation of the
nonlocal system's fields, residual and Jacobian (the assembly of a Newton iteration) and of
whole solves, with their Newton iterations.

``--scale``: the split bottom (P2, nonlocal and local) on meshes up to about 1e5 DOFs per
field, each solve in its own process: DOFs, Newton iterations, CPU time, CPU per Newton
iteration, unknowns x iterations per CPU second, and peak memory (the process's maximum
resident set).

Writes benchmarks/results/continuum_flow_split_bottom.{csv,png},
benchmarks/results/continuum_flow_bagnold.csv, (``--against``)
benchmarks/results/continuum_flow_against.csv and (``--scale``)
benchmarks/results/continuum_flow_scale.csv.

Usage: python benchmarks/bench_continuum_flow.py [--quick | --short] [--against REV] [--scale]
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import skfem as fem  # noqa: E402
from tqdm import tqdm  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _against import against, report_against  # noqa: E402

from constitutive.card import MaterialCard, Parameter  # noqa: E402
from continuum.flow import MuI, fenistein_centre, solve  # noqa: E402
from continuum.flow.solvers import NonlocalSystem  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
RS, RO, H, D = 0.085, 0.12, 0.025, 1.5e-3


def card():
    mu_s, b, I0 = 0.3819, 0.9377, 0.279  # Henann & Kamrin (2013), glass beads
    return MaterialCard(
        {
            "mu_s": Parameter(mu_s),
            "mu_2": Parameter(mu_s + b * I0),
            "I_0": Parameter(I0),
            "particle_density": Parameter(2450.0, units="kg m-3"),
            "solid_fraction": Parameter(0.6),
            "particle_diameter": Parameter(D, units="m"),
        },
        name="glass beads (Henann & Kamrin 2013)",
    )


def split_run(nr, order, c):
    cfg = {
        "problem": {
            "type": "split_bottom",
            "fill_height": H,
            "split_radius": RS,
            "outer_radius": RO,
            "angular_velocity": 0.05,
        },
        "model": {"name": "nonlocal", "nonlocal_amplitude": 0.48},
        "mesh": {"nr": nr, "nz": max(4, round(0.3 * nr)), "order": order},
    }
    t0 = time.perf_counter()
    ds = solve(cfg, c)
    wall = time.perf_counter() - t0
    a = ds.attrs
    return dict(
        order=order,
        nr=nr,
        nz=cfg["mesh"]["nz"],
        dofs=int(a["dofs"]),
        newton_iterations=int(a["newton_iterations"]),
        wall_s=wall,
        R_c=a["band_centre_m"],
        W=a["band_width_m"],
    )


def _split_config(nr, nz, order, model="nonlocal"):
    return {
        "problem": {"type": "split_bottom", "fill_height": H},
        "model": {"name": model, "nonlocal_amplitude": 0.48},
        "mesh": {"nr": nr, "nz": nz, "order": order},
        "solver": {"ill_posed": "flag"},
    }


def measure(quick):
    """CPU times (s) of the nonlocal system's assembly and of whole solves, with Newton
    iterations: the numbers ``--against`` compares. Uses only API that predates the shared
    assembly."""
    ep = _ep_bench()
    c = card()
    rh = MuI.from_card(c)
    out = {}
    meshes = [(1, 16, 5)] if quick else [(1, 64, 20), (2, 32, 10)]
    for order, nr, nz in meshes:
        mesh = fem.MeshTri.init_tensor(np.linspace(0, RO, nr + 1), np.linspace(0, H, nz + 1))
        el = fem.ElementTriP1() if order == 1 else fem.ElementTriP2()
        b = fem.Basis(mesh, el, intorder=2 * order + 2)
        radius = lambda x: x[0]  # torque balance: shear factor and volume weight r
        sy = NonlocalSystem(
            b,
            rh,
            pressure=lambda x: 0.6 * 2450.0 * 9.81 * (H - x[1]),
            shear_factor=radius,
            weight=radius,
            force=lambda x: np.zeros_like(x[0]),
            delta=1e-4,
            g_scale=0.3,
            g_background=1e-7,
        )
        sy.ell2 = (0.48 * D) ** 2
        rng = np.random.default_rng(1)
        z = np.concatenate([0.05 * rng.random(b.N), rng.normal(size=b.N)])
        q = sy.fields(z)
        key = f"nonlocal P{order} {nr}x{nz} ({b.N} DOFs/field)"
        out[f"{key}: fields (s)"] = ep._cpu(sy.fields, z)
        out[f"{key}: residual (s)"] = ep._cpu(sy.residual, q)
        out[f"{key}: Jacobian (s)"] = ep._cpu(sy.jacobian, q)
    runs = {
        "split nonlocal P1 64x20": _split_config(64, 20, 1),
        "split nonlocal P2 32x10": _split_config(32, 10, 2),
        "split local P2 32x10": _split_config(32, 10, 2, "local"),
        "plane local P2 64": {
            "problem": {"type": "inclined_plane", "angle": 25.0, "depth": 0.02},
            "mesh": {"order": 2, "elements": 64},
        },
    }
    if quick:
        runs = {
            "split nonlocal P1 16x5": _split_config(16, 5, 1),
            "plane local P2 8": {
                "problem": {"type": "inclined_plane", "angle": 25.0, "depth": 0.02},
                "mesh": {"order": 2, "elements": 8},
            },
        }
    for key, cfg in runs.items():
        t0 = time.process_time()
        ds = solve(cfg, c)
        out[f"{key}: solve (s)"] = time.process_time() - t0
        out[f"{key}: Newton iterations"] = int(ds.attrs["newton_iterations"])
    return out


#: ``--scale``: (model, nr) of each solve; nz = 0.3 nr, P2 (nr = 256: 79,515 DOFs per field)
SCALE_PLAN = [("nonlocal", n) for n in (32, 64, 128, 192, 256)] + [
    ("local", n) for n in (32, 64, 128)
]


def scale_point(model: str, nr: int) -> dict:
    """One split-bottom solve of ``--scale`` (run in a child process): its figures and the
    process's peak resident memory."""
    import resource

    cfg = _split_config(nr, max(4, round(0.3 * nr)), 2, model)
    t0 = time.process_time()
    ds = solve(cfg, card())
    cpu = time.process_time() - t0
    dofs, its = int(ds.attrs["dofs"]), int(ds.attrs["newton_iterations"])
    unknowns = dofs * (2 if model == "nonlocal" else 1)
    return dict(
        model=model,
        order=2,
        nr=nr,
        nz=cfg["mesh"]["nz"],
        dofs_per_field=dofs,
        unknowns=unknowns,
        newton_iterations=its,
        cpu_s=cpu,
        cpu_per_iteration_s=cpu / max(its, 1),
        unknown_iterations_per_cpu_s=unknowns * its / cpu,
        peak_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        R_c_over_R_s=ds.attrs["band_centre_m"] / RS,
        W_over_d=ds.attrs["band_width_m"] / D,
    )


def part_scale(out: Path, quick: bool) -> None:
    """``--scale``: :data:`SCALE_PLAN` in child processes; prints and writes a CSV."""
    import subprocess

    from _against import machine

    plan = [("nonlocal", 16), ("local", 16)] if quick else SCALE_PLAN
    rows = []
    for model, nr in tqdm(plan, desc="split-bottom scale"):
        res = subprocess.run(
            [sys.executable, __file__, "--scale-point", model, str(nr)],
            capture_output=True,
            text=True,
            check=True,
        )
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    print(f"\nsplit bottom, P2, H/R_s = {H / RS:.3f}; {machine()}")
    print(
        f"{'model':>8} {'nr':>4} {'DOFs/field':>10} {'its':>4} {'CPU/s':>7} {'CPU/it/s':>8} "
        f"{'unk*it/s':>9} {'peak/MiB':>8} {'R_c/R_s':>8}"
    )
    for r in rows:
        print(
            f"{r['model']:>8} {r['nr']:>4} {r['dofs_per_field']:>10} "
            f"{r['newton_iterations']:>4} {r['cpu_s']:>7.1f} {r['cpu_per_iteration_s']:>8.3f} "
            f"{r['unknown_iterations_per_cpu_s']:>9.3g} {r['peak_rss_mib']:>8.0f} "
            f"{r['R_c_over_R_s']:>8.4f}"
        )
    _write_csv(out / "continuum_flow_scale.csv", rows)


def _write_csv(path: Path, rows: list[dict]) -> None:
    """Rows (dicts with the same keys) as a CSV file with a header."""
    with open(path, "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(rows[0]))
        wr.writeheader()
        wr.writerows(rows)


def _ep_bench():
    """The elasto-plastic benchmark script as a module (its CPU timer and A/B harness)."""
    import importlib.util

    path = Path(__file__).resolve().parent / "bench_continuum_ep.py"
    spec = importlib.util.spec_from_file_location("bench_continuum_ep", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="toy sizes (smoke test)")
    ap.add_argument(
        "--short",
        action="store_true",
        help="P1 nr 32/64/96, P2 nr 24/32, reference P2 nr 48 (a few minutes)",
    )
    ap.add_argument("--out", default=str(RESULTS), help="results directory")
    ap.add_argument("--against", metavar="REV", help="compare with git revision REV only")
    ap.add_argument("--reps", type=int, default=3, help="interleaved runs per side (--against)")
    ap.add_argument("--scale", action="store_true", help="split bottom to 1e5 DOFs per field")
    ap.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--scale-point", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.measure:  # child process of --against: one JSON line
        print(json.dumps(measure(args.quick)))
        return 0
    if args.scale_point:  # child process of --scale: one JSON line
        print(json.dumps(scale_point(args.scale_point[0], int(args.scale_point[1]))))
        return 0
    out.mkdir(parents=True, exist_ok=True)
    if args.scale:
        part_scale(out, args.quick)
        return 0
    if args.against:
        extra = ["--quick"] if args.quick else []
        table = against(Path(__file__).resolve(), args.against, args.reps, extra)
        report_against(table, args.against, out / "continuum_flow_against.csv")
        return 0
    c = card()
    if args.quick:
        plan, ref_plan = [(1, 24), (1, 32)], (1, 48)
        bag = [(1, 8), (2, 8)]
    elif args.short:
        plan, ref_plan = [(1, 32), (1, 64), (1, 96), (2, 24), (2, 32)], (2, 48)
        bag = [(o, n) for o in (1, 2) for n in (8, 16, 32, 64, 128)]
    else:
        plan = [(1, 32), (1, 48), (1, 64), (1, 96), (1, 128), (2, 24), (2, 32), (2, 48), (2, 64)]
        ref_plan = (2, 96)
        bag = [(o, n) for o in (1, 2) for n in (8, 16, 32, 64, 128)]

    rows = []
    for order, nr in tqdm(plan + [ref_plan], desc="split-bottom meshes"):
        rows.append(split_run(nr, order, c))
    ref = rows[-1]
    rc_fvh = fenistein_centre(H, RS)
    print(
        f"\nsplit-bottom H/R_s = {H / RS:.3f}; reference: P{ref['order']} nr={ref['nr']} "
        f"R_c = {ref['R_c'] * 1e3:.3f} mm, W = {ref['W'] * 1e3:.3f} mm; "
        f"Fenistein-van Hecke R_c = {rc_fvh * 1e3:.3f} mm"
    )
    print(
        f"{'P':>2} {'nr':>4} {'dofs':>7} {'iters':>5} {'wall/s':>7} {'dof*it/s':>9} "
        f"{'|dRc|/mm':>9} {'|dW|/mm':>8} {'Rc/Rc_FvH':>9}"
    )
    for r in rows:
        r["err_R_c"] = abs(r["R_c"] - ref["R_c"])
        r["err_W"] = abs(r["W"] - ref["W"])
        r["R_c_over_fenistein"] = r["R_c"] / rc_fvh
        r["dof_iterations_per_s"] = r["dofs"] * r["newton_iterations"] / r["wall_s"]
        print(
            f"{r['order']:>2} {r['nr']:>4} {r['dofs']:>7} {r['newton_iterations']:>5} "
            f"{r['wall_s']:>7.2f} {r['dof_iterations_per_s']:>9.3g} {r['err_R_c'] * 1e3:>9.3f} "
            f"{r['err_W'] * 1e3:>8.3f} {r['R_c_over_fenistein']:>9.4f}"
        )
    _write_csv(out / "continuum_flow_split_bottom.csv", rows)

    brows = []
    for order, n in bag:
        cfg = {
            "problem": {"type": "inclined_plane", "angle": 25.0, "depth": 0.02},
            "mesh": {"order": order, "elements": n},
        }
        t0 = time.perf_counter()
        ds = solve(cfg, c)
        wall = time.perf_counter() - t0
        brows.append(
            dict(
                order=order,
                elements=n,
                dofs=int(ds.attrs["dofs"]),
                wall_s=wall,
                l2_error=ds.attrs["relative_l2_error_vs_bagnold"],
                newton_iterations=int(ds.attrs["newton_iterations"]),
            )
        )
    print("\ninclined plane (25 deg), relative L2 error vs Bagnold")
    print(f"{'P':>2} {'n':>4} {'dofs':>5} {'wall/s':>7} {'error':>10}")
    for r in brows:
        print(
            f"{r['order']:>2} {r['elements']:>4} {r['dofs']:>5} {r['wall_s']:>7.3f} "
            f"{r['l2_error']:>10.3e}"
        )
    _write_csv(out / "continuum_flow_bagnold.csv", brows)

    fig, ax = plt.subplots(1, 3, figsize=(13, 4))
    for order, mk in ((1, "o-"), (2, "s-")):
        sel = [r for r in rows[:-1] if r["order"] == order]
        if not sel:
            continue
        ax[0].loglog(
            [r["dofs"] for r in sel],
            [max(r["err_R_c"], 1e-7) / RS for r in sel],
            mk,
            label=f"P{order}",
        )
        ax[1].loglog(
            [r["wall_s"] for r in sel],
            [max(r["err_R_c"], 1e-7) / RS for r in sel],
            mk,
            label=f"P{order}",
        )
        bs = [r for r in brows if r["order"] == order]
        ax[2].loglog([r["dofs"] for r in bs], [r["l2_error"] for r in bs], mk, label=f"P{order}")
    ax[0].set(
        xlabel="DOFs (per field)",
        ylabel="|R_c - R_c,ref| / R_s",
        title="split-bottom, nonlocal: band centre",
    )
    ax[1].set(xlabel="wall time / s", ylabel="|R_c - R_c,ref| / R_s", title="error vs cost")
    ax[2].set(xlabel="DOFs", ylabel="relative L2 error", title="inclined plane vs Bagnold")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
        a.legend()
    fig.tight_layout()
    fig.savefig(out / "continuum_flow_split_bottom.png", dpi=120)
    plt.close(fig)
    return 0


if __name__ == "__main__":
    sys.exit(main())
