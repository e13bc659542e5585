"""Load stepping of the elasto-plastic solver near the limit load, before and after.

Settlement-controlled rough footings on the meshes of the tests and of the circular
footing's study, each solved twice in this one run: with the tangent predictor of every
step (``StepControl(extrapolate=False)``, the solver before the secant predictor) and with
the secant predictor (the default, the last converged increment scaled to the step).
Printed side by side: the limit load q / c, load steps, step cuts, Newton iterations of
the converged steps and CPU time (``time.process_time``; the machine may be shared).

Cases: strip, Tresca (phi = 0) and Mohr-Coulomb (phi = psi = 30 deg), P2, h_edge = B/20
(the mesh of tests/test_continuum_ep.py); circular, Tresca, P2, h_edge = B/40, B/80 and B/160
(reference N_c = 6.0482, rough). Card E = 1e7 Pa, nu = 0.3, c = 1e4 Pa.

Writes ``benchmarks/results/continuum_steps.csv``.

Usage: ``python benchmarks/bench_continuum_steps.py [--quick]``
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _against import write_csv  # noqa: E402

from constitutive.card import MaterialCard, Parameter  # noqa: E402
from continuum.elastoplastic import problems as P  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def card(phi_deg):
    phi = math.radians(phi_deg)
    return MaterialCard(
        {
            "youngs_modulus": Parameter(1e7, units="Pa"),
            "poisson_ratio": Parameter(0.3),
            "cohesion": Parameter(1e4, units="Pa"),
            "friction_angle": Parameter(phi, units="rad"),
            "dilatancy_angle": Parameter(phi, units="rad"),
        },
        name="soil",
    )


def cases(quick):
    if quick:
        return [("strip", 0, 0.25), ("circular", 0, 0.25)]
    return [
        ("strip", 0, 0.05),
        ("strip", 30, 0.05),
        ("circular", 0, 0.025),
        ("circular", 0, 0.0125),
        ("circular", 0, 0.00625),
    ]


def run(shape, phi, h, extrapolate):
    t0 = time.process_time()
    sol = P.footing(
        card(phi),
        order=2,
        h_edge=h,
        h_far=0.5,
        settlement=0.1,
        shape=shape,
        control={"extrapolate": extrapolate},
    )
    cpu = time.process_time() - t0
    r = sol.result
    return {
        "q_c": sol.dataset.attrs["bearing_ratio"],
        "steps": len(r.history) - 1,
        "cuts": r.cuts,
        "iterations": r.newton_iterations,
        "cpu_s": cpu,
        "dofs": r.disc.N,
        "converged": r.converged,
    }


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="coarse meshes (smoke test)")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    rows = []
    head = (
        f"{'shape':>8} {'phi':>3} {'h/B':>7} {'dofs':>6} | {'q/c before':>10} {'after':>7}"
        f" {'ratio':>7} | {'steps':>5} {'':>3} {'cuts':>4} {'':>3} {'Newton it':>9} {'':>4}"
        f" {'CPU s':>6} {'':>6} {'ratio':>5}"
    )
    print(head)
    for shape, phi, h in cases(args.quick):
        b = run(shape, phi, h, False)
        a = run(shape, phi, h, True)
        rows.append(
            {"shape": shape, "phi_deg": phi, "h_edge": h}
            | {f"{k}_before": v for k, v in b.items()}
            | {f"{k}_after": v for k, v in a.items()}
        )
        print(
            f"{shape:>8} {phi:>3} {h:>7.4g} {a['dofs']:>6} | {b['q_c']:>10.4f} {a['q_c']:>7.4f}"
            f" {a['q_c'] / b['q_c']:>7.4f} | {b['steps']:>5} {a['steps']:>3} {b['cuts']:>4}"
            f" {a['cuts']:>3} {b['iterations']:>9} {a['iterations']:>4} {b['cpu_s']:>6.1f}"
            f" {a['cpu_s']:>6.1f} {a['cpu_s'] / b['cpu_s']:>5.2f}",
            flush=True,
        )
    write_csv(
        rows,
        Path(args.out) / ("continuum_steps_quick.csv" if args.quick else "continuum_steps.csv"),
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
