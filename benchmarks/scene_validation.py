"""DEM and continuum on the same scenes (issue 14): does the upscaling predict anything?

    python benchmarks/scene_validation.py SCENE [--quick] [--out DIR] [--seed S]

SCENE is one of ``die``, ``chute``, ``split-bottom`` (the last two are not implemented yet
and say so). Each scene is one function that runs the DEM scene, fits a card from a
*different* DEM campaign (element tests in a periodic cell), solves the continuum problem
with that card and returns a :class:`SceneResult`; :func:`report` writes the comparison
(``scene_<name>[_quick].csv``, ``_curves.csv``, ``.md``, ``.png`` in the output folder,
default ``benchmarks/results``) and prints, as the last line, the scene's DEM-continuum
error and both wall times.

**die** (uniaxial compaction, loading and unloading):

1. Card: a campaign (:class:`micromacro.app.campaign.Campaign`, run serially with
   :func:`~micromacro.app.campaign.execute_run`, stacked with
   :func:`~micromacro.app.campaign.collect`) of 2D periodic biaxial tests at mu = 0.5 and
   three confining pressures spanning the die's stresses, fitted with
   :func:`constitutive.pipeline.analyse` at the middle pressure.
2. DEM: the ``die`` protocol (:mod:`dem.protocols.die`) with frictionless walls (the
   continuum's boundary conditions) and with frictional walls (the particles' law: the
   Janssen die), on one shared preparation.
   The DEM's own material point beside them: the periodic uniaxial test on the same
   sample (lateral strain exactly zero, no walls).
3. Continuum: :func:`continuum.elastoplastic.problems.die` (axisymmetric, frictionless walls)
   with the card's plane-strain equivalent moduli (:func:`micromacro.app.predict.
   plane_strain_card`: uniaxial strain of an isotropic solid has the same K0 and
   constrained modulus in plane strain and in the axisymmetric die), Mohr-Coulomb and
   Drucker-Prager matched in triaxial compression (the die's stress state), from the DEM's
   initial wall stresses. The anisotropic rate model of a 2D card lives in its own plane
   (its docstring: "a 2D card in axisymmetry is meaningless"; the die problem does not
   refuse it, it returns numbers), so it is run at the material point of the periodic
   uniaxial test instead (:func:`micromacro.app.predict.predict`), which is the
   frictionless die's homogeneous state in 2D.
4. Compared: K0 (tangent, the loading's second half), the loading and unloading
   stiffnesses (tangent), the compaction curve. Last line: the relative error of K0 of
   Mohr-Coulomb against the frictionless-walled DEM die, in %.
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_heldout import command_line, cpu_model  # noqa: E402

OUT = Path(__file__).resolve().parent / "results"
SCENES = ("die", "chute", "split-bottom")


class SceneNotImplemented(RuntimeError):
    """A scene of the issue that this script does not run yet."""


@dataclass
class SceneResult:
    """What a scene hands to :func:`report`.

    ``rows``: one dict per source (a DEM run or a continuum model) of scalar results;
    ``curves``: ``{source: {name: array}}`` for the curves CSV; ``error``: ``(label, value
    in %)`` of the headline DEM-continuum error; ``dem_seconds`` and ``continuum_seconds``:
    the wall times of the DEM scene and of the continuum solve (the card's campaign is
    ``card_seconds``); ``plot``: ``f(fig) -> None`` draws the comparison; ``notes``: lines
    of the report; ``card``: the fitted material card."""

    name: str
    rows: list[dict]
    curves: dict
    error: tuple[str, float]
    dem_seconds: float
    continuum_seconds: float
    card_seconds: float
    plot: object
    notes: list[str] = field(default_factory=list)
    card_table: list[str] = field(default_factory=list)
    card: object = None


# ------------------------------------------------------------------------------ the card
def fit_card(protocol: dict, pressures, seeds: int, work: Path):
    """Fit a card from a periodic campaign of ``protocol`` over ``pressures``; returns
    ``(card, seconds)``: the sum of the runs' own wall times (their ``wall_time`` attrs, so
    that runs found in ``work`` and reused count as well) and the fit's."""
    import xarray as xr

    from constitutive import extract, pipeline
    from micromacro.app.campaign import Campaign, collect, execute_run

    camp = Campaign(
        name="scene_card",
        protocol=protocol,
        sweep={"pressure": [float(p) for p in pressures]},
        repetitions=seeds,
        seed=0,
        retries=0,
    )
    runs_dir = work / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    for run in camp.runs():
        if (runs_dir / f"{run['id']}.nc").exists():
            continue
        rec = execute_run(camp.task, camp.protocol, run, str(runs_dir), camp.retries)
        if rec["status"] != "ok":
            raise RuntimeError(f"card run {run['params']} seed {run['seed']}: {rec['error']}")
    dem_seconds = 0.0
    for run in camp.runs():
        with xr.open_dataset(runs_dir / f"{run['id']}.nc") as one:
            dem_seconds += float(one.attrs["wall_time"])
    t0 = time.perf_counter()
    ds = extract.prepare(collect(camp, work))
    ref = {"confining_pressure": float(pressures[len(pressures) // 2])}
    card = pipeline.analyse(ds, source="scene_card", at=ref).card.build()
    return card, dem_seconds + time.perf_counter() - t0


# ------------------------------------------------------------------------------ die
DIE_SIZES = {
    True: dict(N=150, fit_N=100, fit_strain=0.05, strain=0.01, outputs=40, fit_outputs=40),
    False: dict(N=800, fit_N=300, fit_strain=0.10, strain=0.02, outputs=80, fit_outputs=80),
}
DIE_MU = 0.5
DIE_PRESSURES = (100.0, 300.0, 900.0)  # N/m: the die loads from 100 N/m to several times it
DIE_MODELS = ("mohr-coulomb", "drucker-prager")


def scene_die(quick: bool, seed: int, work: Path, sizes: dict | None = None) -> SceneResult:
    """The die (see the module docstring); ``sizes`` overrides entries of ``DIE_SIZES``."""
    from continuum.elastoplastic.problems import die as continuum_die
    from dem.protocols import parse, run_protocol, shared_preparations
    from dem.protocols.die import compaction_results
    from micromacro.app.predict import plane_strain_card, predict

    s = {**DIE_SIZES[quick], **(sizes or {})}
    fit_protocol = dict(
        type="biaxial",
        dimension=2,
        N=s["fit_N"],
        mu=DIE_MU,
        strain=s["fit_strain"],
        inertial_number=1e-3,
        outputs=s["fit_outputs"],
    )
    print(f"card: {len(DIE_PRESSURES)} periodic biaxial tests, N = {s['fit_N']}", flush=True)
    card, t_card = fit_card(fit_protocol, DIE_PRESSURES, 1, work)

    base = dict(
        type="die",
        N=s["N"],
        mu=DIE_MU,
        strain=s["strain"],
        outputs=s["outputs"],
        seed=seed,
        inertial_number=1e-3,
    )
    print(f"DEM die, N = {s['N']}, frictionless and frictional walls", flush=True)
    dem, t_dem = {}, 0.0
    with shared_preparations():
        for name, wf in (("DEM frictionless walls", False), ("DEM frictional walls", True)):
            t0 = time.perf_counter()
            dem[name] = run_protocol({**base, "wall_friction": wf})
            t_dem += time.perf_counter() - t0
        # the same sample's material point: the periodic uniaxial test, lateral strain zero
        uni = {k: v for k, v in base.items() if k not in ("type", "strain")}
        uni.update(type="uniaxial", path=[s["strain"], 0.0])
        periodic = run_protocol(uni)

    rows, curves = [], {}
    ref = dem["DEM frictionless walls"]
    a_ref = ref.attrs
    for name, ds in dem.items():
        a = ds.attrs
        rows.append(
            dict(
                source=name,
                k0_tangent=a["k0_tangent"],
                k0_secant=a["k0_secant"],
                loading_stiffness=a["loading_stiffness"],
                unloading_stiffness=a["unloading_stiffness"],
                peak_axial_stress=a["peak_axial_stress"],
                transmission=a["transmission"],
                janssen_transmission=a["janssen_transmission"],
                volume_fraction=a["prepared_volume_fraction"],
                wall_seconds=a["wall_time"],
            )
        )
        curves[name] = {
            "axial_strain": ds["strain"].values[:, 1, 1],
            "axial_stress": ds["axial_stress"].values,
            "lateral_stress": ds["lateral_stress"].values,
            "bottom_stress": ds["bottom_stress"].values,
            "volume_fraction": ds["volume_fraction"].values,
        }

    sig = periodic["stress"].values
    ea = periodic["strain"].values[:, 1, 1]
    label = "DEM periodic uniaxial"
    res = compaction_results(ea, sig[:, 1, 1], sig[:, 0, 0])
    rows.append(
        dict(
            source=label,
            **res,
            volume_fraction=periodic.attrs["prepared_volume_fraction"],
            wall_seconds=periodic.attrs["wall_time"],
        )
    )
    curves[label] = {
        "axial_strain": ea,
        "axial_stress": sig[:, 1, 1],
        "lateral_stress": sig[:, 0, 0],
        "volume_fraction": periodic["volume_fraction"].values,
    }
    s_ax0 = float(ref["axial_stress"].values[0])
    s_lat0 = float(ref["lateral_stress"].values[0])
    width = float(ref["box_width"].values[0])
    height = float(ref["box_height"].values[0])
    ps_card = plane_strain_card(card)
    t_cont = float("nan")  # the headline model's (Mohr-Coulomb), warm
    notes = [
        f"DEM initial wall stresses: axial {s_ax0:.4g}, lateral {s_lat0:.4g} N/m; box "
        f"{width * 1e3:.3g} x {height * 1e3:.3g} mm (the continuum die: radius W/2, height H).",
    ]
    for model in DIE_MODELS:
        label = f"continuum {model}"
        kw = dict(
            radius=0.5 * width,
            height=height,
            compaction=float(a_ref["peak_axial_strain"]),
            model=model,
            match="outer",
            nr=2,
            nz=2,
            order=1,
            initial_stress=[s_lat0, s_ax0, s_lat0, 0.0],
            control={"initial_step": 0.05, "max_step": 0.05},
        )
        try:
            t0 = time.perf_counter()
            continuum_die(ps_card, **kw)  # cold: imports and compilation
            cold = time.perf_counter() - t0
            t0 = time.perf_counter()
            sol = continuum_die(ps_card, **kw)
            dt = time.perf_counter() - t0
        except Exception as e:  # recorded: a model the problem refuses
            notes.append(f"{label}: refused by the die problem: {type(e).__name__}: {e}"[:300])
            rows.append(dict(source=label, error=f"{type(e).__name__}: {e}"[:200]))
            continue
        if model == DIE_MODELS[0]:
            t_cont = dt
        c = sol.dataset
        ea = np.asarray(c["axial_strain"].values, float)
        sa = np.asarray(c["axial_stress"].values, float)
        sl = np.asarray(c["radial_stress"].values, float)
        res = compaction_results(ea, sa, sl)
        if not sol.converged:
            notes.append(f"{label}: not converged ({sol.result.message})")
        rows.append(dict(source=label, **res, wall_seconds=dt, cold_seconds=cold))
        curves[label] = {"axial_strain": ea, "axial_stress": sa, "lateral_stress": sl}

    # the anisotropic model at the material point of the periodic uniaxial test (2D)
    label = "anisotropic (material point)"
    cfg = dict(
        type="uniaxial",
        N=s["N"],
        mu=DIE_MU,
        path=[float(a_ref["peak_axial_strain"]), 0.0],
        pressure=s_ax0,
        inertial_number=1e-3,
        outputs=s["outputs"],
    )
    t0 = time.perf_counter()
    try:
        pred = predict(card, parse(cfg), "anisotropic")
        sig = pred["stress"].values
        ea = pred["strain"].values[:, 1, 1]
        res = compaction_results(ea, sig[:, 1, 1], sig[:, 0, 0])
        rows.append(dict(source=label, **res, wall_seconds=time.perf_counter() - t0))
        curves[label] = {
            "axial_strain": ea,
            "axial_stress": sig[:, 1, 1],
            "lateral_stress": sig[:, 0, 0],
        }
    except Exception as e:  # recorded
        notes.append(f"{label}: {type(e).__name__}: {e}"[:300])
        rows.append(dict(source=label, error=f"{type(e).__name__}: {e}"[:200]))

    per = next(r for r in rows if r["source"] == "DEM periodic uniaxial")
    for r in rows:
        for key in ("k0_tangent", "loading_stiffness", "unloading_stiffness"):
            if key in r and np.isfinite(r[key]):
                r[f"{key}_error_pct"] = 100.0 * (r[key] / a_ref[key] - 1.0)
        if "k0_tangent" in r:
            r["k0_tangent_error_vs_periodic_pct"] = 100.0 * (
                r["k0_tangent"] / per["k0_tangent"] - 1
            )
    rows = [{"source": r["source"], "particles": s["N"], "seed": seed, **r} for r in rows]
    mc = next((r for r in rows if r["source"] == "continuum mohr-coulomb"), {})
    err = mc.get("k0_tangent_error_pct", float("nan"))

    def plot(fig):
        axs = fig.subplots(1, 3)
        for n, (name, cv) in enumerate(curves.items()):
            style = dict(
                color=f"C{n}",
                ls="-" if name.startswith("DEM") else (":" if "drucker" in name else "--"),
            )
            axs[0].plot(cv["axial_strain"], cv["axial_stress"], label=name, **style)
            if name == "DEM frictional walls":
                axs[0].plot(
                    cv["axial_strain"],
                    cv["bottom_stress"],
                    color=f"C{n}",
                    ls="-.",
                    label=name + ", bottom wall",
                )
            k = int(np.argmax(cv["axial_strain"]))
            sl = slice(1, k + 1)
            axs[1].plot(
                cv["axial_stress"][sl],
                cv["lateral_stress"][sl] / cv["axial_stress"][sl],
                label=name,
                **style,
            )
        axs[0].set_xlabel("axial strain")
        axs[0].set_ylabel("axial (top wall) stress [N/m]")
        axs[0].set_title("compaction curve: top-wall stress, loading and unloading")
        axs[0].legend(fontsize=7)
        axs[1].set_xlabel("axial stress [N/m]")
        axs[1].set_ylabel("lateral / axial stress")
        axs[1].set_title("stress ratio during loading (K0 at large stress)")
        ok = [r for r in rows if "k0_tangent" in r]
        x = np.arange(len(ok))
        for j, (key, lab) in enumerate(
            (
                ("k0_tangent", "K0"),
                ("loading_stiffness", "loading stiffness"),
                ("unloading_stiffness", "unloading stiffness"),
            )
        ):
            y = [r[key] / a_ref[key] for r in ok]
            axs[2].bar(x + (j - 1) * 0.27, y, 0.27, label=lab)
        axs[2].axhline(1.0, color="k", lw=0.8)
        axs[2].set_xticks(x, [r["source"] for r in ok], rotation=30, ha="right", fontsize=7)
        axs[2].set_ylabel("over the frictionless-walled DEM die")
        axs[2].legend(fontsize=7)
        fig.suptitle(
            f"die compaction, 2D, DEM N = {s['N']} (card from {len(DIE_PRESSURES)} biaxial "
            f"tests, N = {s['fit_N']}); {cpu_model()}"
        )

    from constitutive import pipeline

    return SceneResult(
        name="die",
        rows=rows,
        curves=curves,
        error=("relative error of K0 (Mohr-Coulomb vs DEM, frictionless walls)", err),
        dem_seconds=t_dem,
        continuum_seconds=t_cont,
        card_seconds=t_card,
        plot=plot,
        notes=notes,
        card_table=pipeline.card_table(card),
        card=card,
    )


def scene_chute(quick: bool, seed: int, work: Path, sizes: dict | None = None) -> SceneResult:
    raise SceneNotImplemented("scene 'chute' is not implemented yet (issue 14, scene 1)")


def scene_split_bottom(
    quick: bool, seed: int, work: Path, sizes: dict | None = None
) -> SceneResult:
    raise SceneNotImplemented("scene 'split-bottom' is not implemented yet (issue 14, scene 2)")


RUNNERS = {"die": scene_die, "chute": scene_chute, "split-bottom": scene_split_bottom}


# ------------------------------------------------------------------------------ reporting
def _fmt(v):
    if isinstance(v, float):
        return f"{v:.5g}"
    return v


def report(res: SceneResult, out: Path, tag: str, command: str) -> str:
    """Write the CSVs, the table and the figure of ``res`` to ``out``; return the last
    line (the headline error and the wall times)."""
    out.mkdir(parents=True, exist_ok=True)
    stem = f"scene_{res.name.replace('-', '_')}{tag}"
    keys = list(dict.fromkeys(k for r in res.rows for k in r))
    with open(out / f"{stem}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in res.rows:
            w.writerow({k: _fmt(v) for k, v in r.items()})
    with open(out / f"{stem}_curves.csv", "w", newline="") as f:
        w = csv.writer(f)
        names = sorted({k for cv in res.curves.values() for k in cv})
        w.writerow(["source", "sample", *names])
        for src, cv in res.curves.items():
            n = len(next(iter(cv.values())))
            for k in range(n):
                w.writerow([src, k, *(f"{cv[m][k]:.6g}" if m in cv else "" for m in names)])
    fig = plt.figure(figsize=(16, 5))
    res.plot(fig)
    fig.tight_layout()
    fig.savefig(out / f"{stem}.png", dpi=90)
    plt.close(fig)
    label, value = res.error
    last = (
        f"{res.name}: {label} = {value:.1f} %; DEM wall time {res.dem_seconds:.1f} s, "
        f"continuum wall time {res.continuum_seconds:.2f} s"
    )
    cols = [k for k in keys if k not in ("source", "error")]
    lines = [
        f"Scene `{res.name}`: `{command}` on {cpu_model()}; the card's campaign "
        f"{res.card_seconds:.0f} s, DEM {res.dem_seconds:.1f} s, continuum "
        f"{res.continuum_seconds:.2f} s.",
        "",
        "| source | " + " | ".join(cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for r in res.rows:
        cells = [str(_fmt(r.get(k, ""))) for k in cols]
        lines.append(f"| {r['source']} | " + " | ".join(cells) + " |")
    lines += ["", *res.notes, "", "Card:", "", *[f"    {x}" for x in res.card_table], "", last]
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    return last


def die_cost_chart(out: Path) -> Path | None:
    """Accuracy against cost of the die's K0 from every ``scene_die*.csv`` in ``out``: the
    error of each DEM die (frictionless walls) and of each continuum model against the
    largest DEM die (the best estimate of the bulk's K0 there is), against its wall time.
    Writes ``scene_die_cost.csv`` and ``.png``; None when no file has a DEM die."""
    rows = []
    for path in sorted(out.glob("scene_die*.csv")):
        if path.stem.endswith(("_curves", "_cost")):
            continue
        with open(path) as f:
            rows += [dict(r, file=path.name) for r in csv.DictReader(f)]
    dem = [r for r in rows if r["source"] == "DEM frictionless walls"]
    if not dem:
        return None
    ref = max(dem, key=lambda r: (int(r["particles"]), -int(r.get("seed") or 0)))
    k_ref = float(ref["k0_tangent"])
    pts = []
    for r in rows:
        if r["source"] in (
            "DEM frictionless walls",
            "continuum mohr-coulomb",
            "DEM periodic uniaxial",
        ):
            if not r.get("k0_tangent"):
                continue
            err = 100.0 * abs(float(r["k0_tangent"]) / k_ref - 1.0)
            pts.append(
                dict(
                    source=r["source"],
                    particles=int(r["particles"]),
                    seed=int(r.get("seed") or 0),
                    k0_tangent=float(r["k0_tangent"]),
                    error_pct=err,
                    wall_seconds=float(r["wall_seconds"]),
                    file=r["file"],
                )
            )
    with open(out / "scene_die_cost.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(pts[0]))
        w.writeheader()
        for r in pts:
            w.writerow({k: _fmt(v) for k, v in r.items()})
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for src, mk in (
        ("DEM frictionless walls", "o"),
        ("DEM periodic uniaxial", "s"),
        ("continuum mohr-coulomb", "^"),
    ):
        sel = [r for r in pts if r["source"] == src]
        ax.scatter(
            [r["wall_seconds"] for r in sel],
            [max(r["error_pct"], 0.1) for r in sel],
            marker=mk,
            label=src,
        )
        for r in sel:
            ax.annotate(
                f"N={r['particles']}",
                (r["wall_seconds"], max(r["error_pct"], 0.1)),
                fontsize=7,
                xytext=(3, 3),
                textcoords="offset points",
            )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel(f"|K0 / K0(DEM die, N = {ref['particles']}) - 1| [%] (0.1: the reference)")
    ax.set_title("die: K0 accuracy against cost")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "scene_die_cost.png", dpi=90)
    plt.close(fig)
    return out / "scene_die_cost.png"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scene", choices=SCENES)
    ap.add_argument("--quick", action="store_true", help="toy sizes (minutes)")
    ap.add_argument("--out", type=Path, default=OUT, help="output folder")
    ap.add_argument("--seed", type=int, default=0, help="seed of the DEM scene")
    ap.add_argument("--work", type=Path, default=None, help="keep the card's campaign here")
    ap.add_argument("--n", type=int, default=None, help="particles of the DEM scene")
    args = ap.parse_args(argv)
    sizes = {"N": args.n} if args.n else None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            work = args.work or Path(tmp)
            res = RUNNERS[args.scene](args.quick, args.seed, work, sizes)
    except SceneNotImplemented as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    flags = (
        ("--quick", args.quick),
        (f"--n {args.n}", args.n),
        (f"--seed {args.seed}", args.seed),
    )
    command = command_line("scene_validation.py " + args.scene, flags)
    tag = "".join(
        t
        for t, on in (
            ("_quick", args.quick),
            (f"_n{args.n}", args.n),
            (f"_seed{args.seed}", args.seed),
        )
        if on
    )
    last = report(res, args.out, tag, command)
    if args.scene == "die":
        die_cost_chart(args.out)
    print(last)
    return 0


if __name__ == "__main__":
    sys.exit(main())
