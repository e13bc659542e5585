"""Benchmark of the elasto-plastic continuum solver.

1. Strip footing (Tresca, phi = 0; and Mohr-Coulomb phi = 30 deg): error of the limit
   load against Prandtl and wall time for P1 / P2 and the element size at the footing edge.
2. Elastic plane-strain solve to 1e6 DOFs: set-up and assembly rates of our vectorised
   assembly against scikit-fem's own ``BilinearForm`` assembly of ``linear_elasticity``
   (the baseline), and solve rates of SuperLU (ours and ``skfem.solve``), scipy CG
   preconditioned by pyamg's smoothed-aggregation AMG, and CG with a Jacobi (diagonal)
   preconditioner, in DOFs per second.

3. ``--against REV``: the same code at git revision ``REV`` (e.g. the commit before the
   shared Numba assembly, ``continuum.assembly``) and the checkout, side by side: CPU time
   of the stiffness, internal-force and strain assembly and of whole footing solves, with
   their Newton iterations. Each side runs in its own process, the two interleaved
   ``--reps`` times; the table gives medians.

Writes ``benchmarks/results/continuum_ep_footing.csv|png``,
``benchmarks/results/continuum_ep_scaling.csv|png`` and (``--against``)
``benchmarks/results/continuum_ep_against.csv``.

Usage: ``python benchmarks/bench_continuum_ep.py [--quick] [--max-dofs N] [--against REV]``
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import skfem as fe  # noqa: E402
from skfem.models.elasticity import linear_elasticity  # noqa: E402
from tqdm import tqdm  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _against import against, report_against, write_csv  # noqa: E402

from constitutive.card import MaterialCard, Parameter  # noqa: E402
from continuum.elastoplastic import Discretisation, Loading, isotropic_stiffness  # noqa: E402
from continuum.elastoplastic import problems as P  # noqa: E402
from continuum.elastoplastic.fem import (  # noqa: E402
    AUTO_DIRECT_MAX,
    SolverFailure,
    solve_linear,
)

RESULTS = Path(__file__).resolve().parent / "results"


def footing_cases(quick):
    h_edges = (0.1, 0.05) if quick else (0.1, 0.05, 0.025)
    phis = (0,) if quick else (0, 30)
    rows = []
    cases = [(phi, o, h) for phi in phis for o in (1, 2) for h in h_edges]
    for phi, order, h in tqdm(cases, desc="footing"):
        if phi == 30 and order == 1 and h < 0.05:
            continue
        card = MaterialCard(
            {
                "youngs_modulus": Parameter(1e7, units="Pa"),
                "poisson_ratio": Parameter(0.3),
                "cohesion": Parameter(1e4, units="Pa"),
                "friction_angle": Parameter(math.radians(phi), units="rad"),
                "dilatancy_angle": Parameter(math.radians(phi), units="rad"),
            }
        )
        t0 = time.perf_counter()
        sol = P.footing(card, order=order, h_edge=h, h_far=min(0.5, 10 * h), settlement=0.1)
        wall = time.perf_counter() - t0
        ds = sol.dataset
        nc = ds.attrs["prandtl_nc"]
        rows.append(
            {
                "phi_deg": phi,
                "order": order,
                "h_edge_over_B": h,
                "dofs": ds.attrs["dofs"],
                "q_over_c": ds.attrs["bearing_ratio"],
                "prandtl_nc": nc,
                "rel_error": ds.attrs["bearing_ratio"] / nc - 1,
                "wall_s": wall,
                "newton_iterations": sol.result.newton_iterations,
                "converged": sol.converged,
            }
        )
    return rows


def _skfem_direct(d, K, f, fixed):
    """The scikit-fem way: condense the Dirichlet DOFs and call ``skfem.solve`` (scipy
    ``spsolve``, SuperLU with its default COLAMD ordering)."""
    t0 = time.perf_counter()
    x = fe.solve(*fe.condense(K, f, D=fixed))
    return x, time.perf_counter() - t0


def scaling_cases(max_dofs, quick, direct_max=6e5, jacobi_max=1.4e5):
    """Elastic plane-strain P2 block under gravity, clamped at the base, on n x n squares.

    Times (s) of: our set-up (basis, B matrices, CSR pattern), our assembly and
    scikit-fem's ``BilinearForm`` assembly; the solves with SuperLU (ours, minimum degree;
    and scikit-fem's ``solve``), AMG-preconditioned CG (set-up and iterations) and
    Jacobi-CG; every iterative solve to a relative residual of 1e-8.
    """
    rows = []
    D = isotropic_stiffness(1e7, 4e6)
    # load the compiled CSR-pattern kernel (Numba cache) before timing
    Discretisation(fe.MeshTri.init_tensor(np.linspace(0, 1, 3), np.linspace(0, 1, 3)), 2)
    ns = [16, 32, 64] if quick else [32, 64, 128, 181, 256, 362]
    nan = float("nan")
    for n in tqdm(ns, desc="scaling"):
        if 2 * (2 * n + 1) ** 2 > max_dofs:
            break
        m = fe.MeshTri.init_tensor(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
        t0 = time.perf_counter()
        d = Discretisation(m, 2)
        setup = time.perf_counter() - t0
        fixed = np.concatenate([d.dofs_where(lambda x, y: y < 1e-12, c) for c in (0, 1)])
        load = Loading(fixed, f_ref=d.body_force((0.0, -1e4)))
        t0 = time.perf_counter()
        K = d.stiffness(D)
        ours = time.perf_counter() - t0
        t0 = time.perf_counter()
        Kb = linear_elasticity(1e7 - 8e6 / 3, 4e6).assemble(d.basis)
        base = time.perf_counter() - t0
        del Kb
        row = {
            "dofs": d.N,
            "setup_s": setup,
            "assembly_s": ours,
            "skfem_assembly_s": base,
            "direct_solve_s": nan,
            "skfem_direct_solve_s": nan,
            "amg_setup_s": nan,
            "amg_solve_s": nan,
            "amg_iterations": -1,
            "cg_solve_s": nan,
            "cg_iterations": -1,
            "amg_vs_direct_max_rel_diff": nan,
            "auto_method": "",
        }
        u_ref = None
        if d.N <= direct_max:
            u_ref, info = solve_linear(d, D, load, method="direct")
            row["direct_solve_s"] = info["solve_s"]
            _, row["skfem_direct_solve_s"] = _skfem_direct(d, K, load.f_ext(d.N, 1.0), fixed)
        u, info = solve_linear(d, D, load, method="amg", rtol=1e-8)
        row["amg_setup_s"] = info["setup_s"]
        row["amg_solve_s"] = info["solve_s"] - info["setup_s"]
        row["amg_iterations"] = info["iterations"]
        if u_ref is not None:
            row["amg_vs_direct_max_rel_diff"] = float(np.abs(u - u_ref).max() / np.abs(u_ref).max())
        if d.N <= jacobi_max:
            try:
                _, info = solve_linear(d, D, load, method="cg", rtol=1e-8)
                row["cg_solve_s"], row["cg_iterations"] = info["solve_s"], info["iterations"]
            except SolverFailure as e:
                print(f"{d.N} DOFs, Jacobi-CG: {e}")
        row["auto_method"] = "direct" if d.N <= AUTO_DIRECT_MAX else "amg"
        rows.append(row)
    return rows


def _cpu(f, *args, min_time=0.5):
    """CPU seconds per call of ``f(*args)`` (repeated for at least ``min_time`` s, after a
    warm-up call)."""
    f(*args)
    n, t0 = 0, time.process_time()
    while True:
        f(*args)
        n += 1
        t = time.process_time() - t0
        if t >= min_time:
            return t / n


def measure(quick):
    """CPU times (s) of the elastic P2 assembly and of footing solves, with Newton iterations:
    the numbers ``--against`` compares. Uses only API that predates the shared assembly."""
    out = {}
    D = isotropic_stiffness(1e7, 4e6)
    rng = np.random.default_rng(0)
    for n in [8] if quick else [32, 128]:
        m = fe.MeshTri.init_tensor(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
        d = Discretisation(m, 2)
        Dq = np.ascontiguousarray(np.broadcast_to(D, (d.nqp, 4, 4)))  # one tangent per point
        u, sig = rng.normal(size=d.N), rng.normal(size=(d.nqp, 4))
        out[f"P2 {d.N} DOFs: stiffness (s)"] = _cpu(d.stiffness, Dq)
        out[f"P2 {d.N} DOFs: internal force (s)"] = _cpu(d.internal_force, sig)
        out[f"P2 {d.N} DOFs: strain (s)"] = _cpu(d.strain, u)
    card = lambda phi: MaterialCard(
        {
            "youngs_modulus": Parameter(1e7, units="Pa"),
            "poisson_ratio": Parameter(0.3),
            "cohesion": Parameter(1e4, units="Pa"),
            "friction_angle": Parameter(math.radians(phi), units="rad"),
            "dilatancy_angle": Parameter(math.radians(phi), units="rad"),
        },
        name="soil",
    )
    h = 0.25 if quick else 0.1
    for phi, order in ((0, 2), (30, 2), (0, 1)):
        t0 = time.process_time()
        sol = P.footing(card(phi), order=order, h_edge=h, h_far=0.5, settlement=0.1)
        key = f"footing P{order} phi={phi} h_edge={h}"
        out[f"{key}: solve (s)"] = time.process_time() - t0
        out[f"{key}: Newton iterations"] = sol.result.newton_iterations
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="toy sizes (smoke test)")
    ap.add_argument("--max-dofs", type=float, default=1.1e6)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--skip-footing", action="store_true", help="only the scaling part")
    ap.add_argument("--against", metavar="REV", help="compare with git revision REV, no scaling")
    ap.add_argument("--reps", type=int, default=3, help="interleaved runs per side (--against)")
    ap.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.measure:  # child process of --against: one JSON line
        print(json.dumps(measure(args.quick)))
        return 0
    if args.against:
        extra = ["--quick"] if args.quick else []
        table = against(Path(__file__).resolve(), args.against, args.reps, extra)
        report_against(table, args.against, out / "continuum_ep_against.csv")
        return 0

    frows = [] if args.skip_footing else footing_cases(args.quick)
    if frows:
        report_footing(frows, out)
    srows = scaling_cases(args.max_dofs, args.quick)
    report_scaling(srows, out)
    return 0


def report_footing(frows, out):
    write_csv(frows, out / "continuum_ep_footing.csv")
    print(
        f"{'phi':>4} {'P':>2} {'h/B':>6} {'dofs':>7} {'q/c':>8} {'N_c':>7} {'err':>7} {'wall s':>7}"
    )
    for r in frows:
        print(
            f"{r['phi_deg']:>4} {r['order']:>2} {r['h_edge_over_B']:>6.3f} {r['dofs']:>7} "
            f"{r['q_over_c']:>8.3f} {r['prandtl_nc']:>7.3f} {r['rel_error']:>+7.2%} "
            f"{r['wall_s']:>7.1f}"
        )
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for phi in sorted({r["phi_deg"] for r in frows}):
        for order in (1, 2):
            rr = [r for r in frows if r["phi_deg"] == phi and r["order"] == order]
            if not rr:
                continue
            lab = f"P{order}, phi={phi}"
            ax[0].loglog(
                [r["dofs"] for r in rr], [abs(r["rel_error"]) for r in rr], "o-", label=lab
            )
            ax[1].loglog(
                [r["wall_s"] for r in rr], [abs(r["rel_error"]) for r in rr], "o-", label=lab
            )
    ax[0].set_xlabel("DOFs")
    ax[1].set_xlabel("wall time (s)")
    for a in ax:
        a.set_ylabel("|q/c - N_c| / N_c (Prandtl)")
        a.grid(True, which="both", alpha=0.3)
        a.legend()
    fig.suptitle("rigid rough strip footing: limit load error vs mesh and element order")
    fig.tight_layout()
    fig.savefig(out / "continuum_ep_footing.png", dpi=120)


def report_scaling(srows, out):
    write_csv(srows, out / "continuum_ep_scaling.csv")
    rate = lambda n, t: n / t if t == t and t > 0 else float("nan")
    print(
        "\nrates in DOFs/s (P2 plane strain; ours | scikit-fem baseline)\n"
        f"{'dofs':>8} {'setup':>8} {'asm ours':>9} {'asm skfem':>9} {'x':>5} "
        f"{'LU ours':>8} {'LU skfem':>8} {'AMG-CG':>8} {'(setup+solve s)':>15} {'it':>3} "
        f"{'Jac-CG':>8} {'it':>5}"
    )
    for r in srows:
        n = r["dofs"]
        amg_t = r["amg_setup_s"] + r["amg_solve_s"]
        print(
            f"{n:>8} {rate(n, r['setup_s']):>8.3g} {rate(n, r['assembly_s']):>9.3g} "
            f"{rate(n, r['skfem_assembly_s']):>9.3g} "
            f"{r['skfem_assembly_s'] / r['assembly_s']:>5.1f} "
            f"{rate(n, r['direct_solve_s']):>8.3g} {rate(n, r['skfem_direct_solve_s']):>8.3g} "
            f"{rate(n, amg_t):>8.3g} {r['amg_setup_s']:>7.2f}+{r['amg_solve_s']:<7.2f} "
            f"{r['amg_iterations']:>3} {rate(n, r['cg_solve_s']):>8.3g} {r['cg_iterations']:>5}"
        )
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    dofs = np.array([r["dofs"] for r in srows])
    col = lambda k: np.array([r[k] for r in srows], dtype=float)
    for key, lab in (
        ("setup_s", "set-up (ours: basis, B, CSR pattern)"),
        ("assembly_s", "assembly (ours, vectorised)"),
        ("skfem_assembly_s", "assembly (skfem BilinearForm)"),
    ):
        ax[0].loglog(dofs, dofs / col(key), "o-", label=lab)
    ax[0].set_title("set-up and assembly")
    for t, lab in (
        (col("direct_solve_s"), "SuperLU (ours, MMD)"),
        (col("skfem_direct_solve_s"), "SuperLU (skfem.solve)"),
        (col("amg_setup_s") + col("amg_solve_s"), "AMG-CG (pyamg SA), set-up + solve"),
        (col("cg_solve_s"), "Jacobi-CG"),
    ):
        ax[1].loglog(dofs, dofs / t, "o-", label=lab)
    ax[1].axvline(AUTO_DIRECT_MAX, color="0.5", ls=":", label="auto: direct | AMG")
    ax[1].set_title("linear solve (rtol 1e-8 for CG)")
    for a in ax:
        a.set_xlabel("DOFs (P2, plane strain)")
        a.set_ylabel("DOFs per second")
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "continuum_ep_scaling.png", dpi=120)


if __name__ == "__main__":
    raise SystemExit(main())
