"""The report of ``micromacro demo``: ``report.md`` and ``figures/*.png`` in its output folder.

Every figure is drawn from the files the stages wrote (the contract-2 campaigns, the
contract-3 fields, the card, the continuum dataset), never from numbers held in memory, so
the report can be re-made with ``micromacro demo --out DIR --from report``. The
speed-against-accuracy charts of ``benchmarks/results/`` are copied when the package runs
from a source checkout (an installed wheel does not carry them; the report says so).

Conventions: stresses positive in compression; in 2D stresses are N/m; angles in degrees in
the figures and tables, radians in the card.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np

from contracts.atomic import save_figure_atomic, write_text_atomic

BENCHMARK_PNGS = {
    "cg_accuracy_full.png": "coarse-graining: error against cost for kernels and widths",
    "continuum_ep_footing.png": "footing: error against Prandtl vs mesh size and element order",
    "continuum_ep_scaling.png": "elastic assembly and solve rates vs DOFs",
    "continuum_flow_split_bottom.png": "split-bottom flow: error and wall time vs mesh, P1/P2",
    "dem_scaling.png": "DEM cost per particle-step and memory against N",
    "dem_accuracy.png": "DEM error against time step",
}


def _plt():
    # no backend is chosen here: scripts and CI set MPLBACKEND=Agg, notebooks keep theirs
    import matplotlib.pyplot as plt

    return plt


def _given_axes(ax, n, what):
    """The ``n`` Axes a caller passed as ``ax`` (one Axes when n == 1, else a sequence)."""
    axs = [ax] if n == 1 and not isinstance(ax, (list, tuple, np.ndarray)) else list(ax)
    if len(axs) != n:
        raise ValueError(f"ax: {what} draws on {n} Axes, got {len(axs)}")
    return axs[0].figure, axs


def _one_axes(ax, figsize, what):
    """``(fig, axes, made_here)``: a new figure of one Axes, or the one Axes given as ``ax``."""
    if ax is None:
        fig, a = _plt().subplots(figsize=figsize)
        return fig, a, True
    fig, (a,) = _given_axes(ax, 1, what)
    return fig, a, False


def _row_axes(ax, n, figsize, what):
    """``(fig, axes, made_here)``: a new figure of ``n`` Axes in a row, or the ``n`` Axes
    given as ``ax``."""
    if ax is None:
        fig, axs = _plt().subplots(1, n, figsize=figsize)
        return fig, list(axs), True
    fig, axs = _given_axes(ax, n, what)
    return fig, axs, False


def _residual_axes(ax, figsize, what):
    """``(fig, (data, residuals), made_here)``: a new figure of a data Axes over a residual
    Axes sharing x, or the two Axes given as ``ax``."""
    if ax is None:
        fig, axs = _plt().subplots(
            2, 1, figsize=figsize, sharex=True, gridspec_kw={"height_ratios": [3, 1]}
        )
        return fig, tuple(axs), True
    fig, axs = _given_axes(ax, 2, what)
    return fig, tuple(axs), False


def _done(fig, path, made_here):
    """Write ``path`` if given (closing a figure made here); return the figure."""
    if made_here:
        fig.tight_layout()
    if path is not None:
        save_figure_atomic(fig, path, dpi=110)
        if made_here:
            _plt().close(fig)
    return fig


def benchmark_dir() -> Path | None:
    """``benchmarks/results`` of the source checkout this package runs from, if any."""
    here = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
    return here if here.is_dir() else None


# ------------------------------------------------------------------------------ figures
def _axial(ds):
    """Axial (last-axis) Hencky strain of each record, compression positive."""
    ax = ds["strain"].coords["i"].values[-1]
    return ds["strain"].sel(i=ax, j=ax)


def plot_stress_strain(friction, cohesive, path=None, *, ax=None):
    """Stress ratio s_D and volumetric strain against axial strain, every test of both
    campaigns (colour: mu; line style: confining pressure; black: the cohesive point).

    ``path``: write a PNG there; ``ax``: two Axes to draw on (s_D, volumetric strain),
    default a new figure. Returns the :class:`matplotlib.figure.Figure`.
    """
    plt = _plt()
    fig, axs, made = _row_axes(ax, 2, (11, 4.2), "plot_stress_strain")
    cmap = plt.get_cmap("viridis")
    pressures = friction["confining_pressure"].values
    styles = ["-", "--", ":", "-."]
    mus = friction["mu"].values
    for a, mu in enumerate(mus):
        for b, p in enumerate(pressures):
            t = friction.sel(mu=mu, confining_pressure=p).isel(seed=0)
            e = _axial(t)
            kw = dict(color=cmap(a / max(len(mus) - 1, 1)), ls=styles[b % 4], lw=1.2)
            lab = f"mu = {mu:g}" if b == 0 else None
            axs[0].plot(e, t["deviatoric_stress_fraction"], label=lab, **kw)
            axs[1].plot(e, t["volumetric_strain"], **kw)
    if "target_strain" in cohesive.dims:  # preloaded tests: the compression ones here
        cohesive = cohesive.sel(target_strain=cohesive["target_strain"].max())
    for b, p in enumerate(cohesive["confining_pressure"].values):
        t = cohesive.sel(confining_pressure=p).isel(seed=0)
        lab = "cohesive, preloaded (mu = 0.5)" if b == 0 else None
        kw = dict(color="k", ls=styles[b % 4], lw=1.0)
        axs[0].plot(_axial(t), t["deviatoric_stress_fraction"], label=lab, **kw)
        axs[1].plot(_axial(t), t["volumetric_strain"], **kw)
    for b, p in enumerate(pressures):
        axs[1].plot([], [], color="grey", ls=styles[b % 4], label=f"p = {p:g} N/m")
    axs[0].set(xlabel="axial strain", ylabel="s_D = (s1 - s2)/(s1 + s2)", title="stress ratio")
    axs[1].set(
        xlabel="axial strain",
        ylabel="volumetric strain e_V (compression > 0)",
        title="volume change",
    )
    axs[0].legend(fontsize=8)
    axs[1].legend(fontsize=8)
    return _done(fig, path, made)


def plot_cg_fields(fields, path=None, *, ax=None):
    """Volume fraction, pressure and sigma_yy of a contract-3 dataset (last time).

    ``path``: write a PNG there; ``ax``: three Axes to draw on, default a new figure.
    Returns the :class:`matplotlib.figure.Figure`.
    """
    f = fields.isel(time=-1) if "time" in fields.dims else fields
    sig = f["stress"]
    p = 0.5 * (sig.sel(i="x", j="x") + sig.sel(i="y", j="y"))
    maps = [
        (f["volume_fraction"], "volume fraction", "1"),
        (p, "pressure tr(sigma)/2", sig.attrs.get("units", "")),
        (sig.sel(i="y", j="y"), "sigma_yy (axial)", sig.attrs.get("units", "")),
    ]
    fig, axs, made = _row_axes(ax, 3, (13, 4), "plot_cg_fields")
    for a, (da, title, units) in zip(axs, maps, strict=True):
        da = da.transpose("y", "x")
        x, y = f["x"].values * 1e3, f["y"].values * 1e3
        im = a.pcolormesh(x, y, da.values, shading="auto")
        a.set_aspect("equal")
        a.set(xlabel="x [mm]", ylabel="y [mm]", title=title)
        fig.colorbar(im, ax=a, label=units, shrink=0.8)
    if made:
        fig.suptitle(
            f"coarse-grained fields ({fields.attrs.get('kernel', '')}, "
            f"w = {float(fields.attrs.get('width', np.nan)):.3g} m)"
        )
    return _done(fig, path, made)


def friction_map(friction_nc):
    """Re-fit the friction-angle map of the friction campaign (the same fit as in
    ``micromacro fit``, without the incremental model); returns ``(mc_table, fit)``."""
    import xarray as xr

    from constitutive import pipeline

    with xr.open_dataset(friction_nc) as ds:
        a = pipeline.analyse(ds.load(), source=Path(friction_nc).name, incremental=False)
    return a.tables.get("mohr_coulomb"), a.fits.get("friction_map")


def _plot_friction_map(ax, axr, mc, fit, cohesive_phi=None):
    mu = mc["mu"].values
    phi = np.degrees(mc["friction_angle"].values)
    err = np.degrees(mc["friction_angle_stderr"].values)
    ax.errorbar(mu, phi, yerr=err, fmt="o", color="C0", label="DEM peak (Mohr-Coulomb)")
    if fit is not None:
        m = np.linspace(0, max(mu) * 1.05, 200)
        ax.plot(
            m, np.degrees(fit(mu=m)), color="C1", label="phi_0 + (phi_inf - phi_0)(1-e^-mu/mu_c)"
        )
        axr.plot(mu, np.degrees(fit.residual), "o", color="C1")
        axr.axhline(0, color="grey", lw=0.8)
    if cohesive_phi is not None:
        ax.plot([0.5], [math.degrees(cohesive_phi)], "k*", ms=10, label="cohesive point (card)")
    ax.set(ylabel="peak friction angle [deg]", title="friction angle against contact friction")
    ax.legend(fontsize=8, loc="lower right")
    axr.set(xlabel="contact friction mu", ylabel="residual [deg]")


def plot_friction(mc, fit, path=None, cohesive_phi=None, *, ax=None):
    """Peak friction angle against contact friction (Mohr-Coulomb table ``mc``), the
    friction-map ``fit`` and its residuals; ``cohesive_phi`` [rad] marks the cohesive point.

    ``path``: write a PNG there; ``ax``: two Axes to draw on (map, residuals), default a
    new figure. Returns the :class:`matplotlib.figure.Figure`.
    """
    fig, (a, axr), made = _residual_axes(ax, (5.5, 5), "plot_friction")
    _plot_friction_map(a, axr, mc, fit, cohesive_phi)
    return _done(fig, path, made)


def cohesion_envelope(cohesive_nc):
    """Re-fit the Mohr-Coulomb envelope of the cohesive campaign (the fit of
    ``micromacro fit``); returns ``(peaks, fit)``: the axial peak states
    (:func:`constitutive.extract.axial_peak_state`) and the Mohr-Coulomb
    :class:`~constitutive.fitting.FitResult` at the reference point (None if not fitted)."""
    import xarray as xr

    from constitutive import pipeline

    with xr.open_dataset(cohesive_nc) as ds:
        a = pipeline.analyse(ds.load(), source=Path(cohesive_nc).name, incremental=False)
    pk = a.tables.get("axial_peak", a.tables.get("peak"))
    return pk, a.fits.get("mohr_coulomb")


def plot_cohesion_envelope(peaks, fit, path=None, *, ax=None):
    """The DEM peak states of the cohesive campaign in the s-t plane (``s = (s1 + s3)/2``,
    ``t = (s1 - s3)/2``; compression tests as circles, extension / tension tests as
    triangles) with the fitted Mohr-Coulomb envelope ``t = c cos(phi) + s sin(phi)`` and its
    uniaxial tensile strength.

    ``path``: write a PNG there; ``ax``: an Axes to draw on, default a new figure. Returns
    the :class:`matplotlib.figure.Figure`.
    """
    from constitutive import laws

    fig, a, made = _one_axes(ax, (5.5, 4.2), "plot_cohesion_envelope")
    s1, s3 = peaks["major"].values.ravel(), peaks["minor"].values.ravel()
    ext = peaks["extension"].values.ravel() if "extension" in peaks else np.zeros_like(s1, bool)
    s, t = 0.5 * (s1 + s3), 0.5 * (s1 - s3)
    a.plot(s[~ext], t[~ext], "o", color="C0", label="DEM peaks, compression")
    if ext.any():
        a.plot(s[ext], t[ext], "^", color="C3", label="DEM peaks, extension / tension")
    if fit is not None:
        c, phi = fit.params["cohesion"], fit.params["friction_angle"]
        sc = fit.stderr.get("cohesion") or 0.0
        T = float(laws.mohr_coulomb_tensile_strength(c, phi))
        lo = min(float(np.nanmin(s)), -T / 2) * 1.1 if np.isfinite(s).any() else -T
        x = np.linspace(min(lo, 0.0), float(np.nanmax(s)) * 1.05, 100)
        a.plot(
            x,
            c * math.cos(phi) + x * math.sin(phi),
            color="C1",
            label=f"Mohr-Coulomb: c = {c:.3g} +- {sc:.2g}, phi = {math.degrees(phi):.1f} deg",
        )
        a.plot([-T / 2], [T / 2], "kx", ms=8, label=f"its uniaxial tension T = {T:.3g}")
    a.axvline(0, color="grey", lw=0.6)
    a.axhline(0, color="grey", lw=0.6)
    a.set(
        xlabel="s = (s1 + s3)/2",
        ylabel="t = (s1 - s3)/2",
        title="peak envelope of the preloaded adhesive samples",
    )
    a.legend(fontsize=7, loc="upper left")
    return _done(fig, path, made)


def cohesion_law_table(mc, fit) -> list[str]:
    """Markdown rows: the Mohr-Coulomb cohesion of every point of an adhesive-law sweep (``mc``,
    the ``mohr_coulomb`` table of :func:`constitutive.pipeline.analyse` with dims
    ``k1_over_k2`` and ``kc_over_k2``) against the law ``c0 (1 - k1/k2)/(1 + k2/kc)`` of
    ``fit``, with the residual in units of the point's standard error."""
    from constitutive import laws

    t = mc.stack(point=["k1_over_k2", "kc_over_k2"])
    c0 = fit.params["c0"]
    L = [
        "| k1/k2 | kc/k2 | DEM c [N/m] | stderr | phi [deg] | law c [N/m] | (DEM - law)/stderr |",
        "|---|---|---|---|---|---|---|",
    ]
    for k in range(t.sizes["point"]):
        r = t.isel(point=k)
        k1, kc = float(r["k1_over_k2"]), float(r["kc_over_k2"])
        c, sc = float(r["cohesion"]), float(r["cohesion_stderr"])
        law = float(laws.cohesion_law(k1, kc, c0))
        L.append(
            f"| {k1:g} | {kc:g} | {c:.3g} | {sc:.2g} | "
            f"{math.degrees(float(r['friction_angle'])):.1f} | {law:.3g} | {(c - law) / sc:+.1f} |"
        )
    return L


def plot_cohesion_law(mc, fit, path=None, *, ax=None):
    """The DEM cohesions of an adhesive-law sweep against the law's shape
    ``(1 - k1/k2)/(1 + k2/kc)`` (the law is the line ``c = c0 x``), and the residuals in units
    of each point's standard error. ``mc`` and ``fit`` as :func:`cohesion_law_table`.

    ``path``: write a PNG there; ``ax``: two Axes (data, residuals), default a new figure.
    Returns the :class:`matplotlib.figure.Figure`.
    """
    from constitutive import laws

    fig, (a, axr), made = _residual_axes(ax, (5.5, 5.5), "plot_cohesion_law")
    k1s = mc["k1_over_k2"].values
    c0 = fit.params["c0"]
    top = 0.0
    for n, k1 in enumerate(k1s):
        r = mc.sel(k1_over_k2=k1)
        kc = r["kc_over_k2"].values
        x = laws.cohesion_law(k1, kc, 1.0)
        c, sc = r["cohesion"].values, r["cohesion_stderr"].values
        a.errorbar(x, c, yerr=sc, fmt="os^dv"[n % 5], color=f"C{n}", label=f"DEM, k1/k2 = {k1:g}")
        axr.plot(x, (c - c0 * x) / sc, "os^dv"[n % 5], color=f"C{n}")
        top = max(top, float(np.nanmax(x)))
    x = np.linspace(0.0, 1.1 * top, 20)
    se = fit.stderr.get("c0") or 0.0
    a.plot(x, c0 * x, "k-", label=f"c = c0 (1 - k1/k2)/(1 + k2/kc), c0 = {c0:.3g} +- {se:.2g}")
    a.set(ylabel="Mohr-Coulomb cohesion c", title="cohesion against the adhesive contact law")
    a.legend(fontsize=7, loc="upper left")
    for y in (-2, 0, 2):
        axr.axhline(y, color="grey", lw=0.6, ls="-" if y == 0 else ":")
    axr.set(xlabel="(1 - k1/k2) / (1 + k2/kc)", ylabel="(DEM - law)/stderr")
    return _done(fig, path, made)


def plot_footing_capacity(ds, cohesion, stderr=None, nominal=None, path=None, *, ax=None):
    """The footing's limit pressure ``q_ult = (q_ult/c) c`` against the cohesion ``c``.

    On a weightless Mohr-Coulomb layer the collapse load is proportional to ``c`` at fixed
    ``phi`` (``q_ult/c`` from the finite-element solution ``ds``, Prandtl's ``N_c``): ``c = 0``
    carries nothing. Marks the card's fitted ``cohesion`` (with ``stderr``) and, when the
    footing ran on it, the ``nominal`` one. ``path``: write a PNG there; ``ax``: an Axes,
    default a new figure. Returns the :class:`matplotlib.figure.Figure`.
    """
    fig, a, made = _one_axes(ax, (5.5, 4), "plot_footing_capacity")
    ratio, nc = float(ds.attrs["bearing_ratio"]), float(ds.attrs["prandtl_nc"])
    top = 2.0 * max(cohesion, nominal or 0.0, 1e-12)
    c = np.linspace(0.0, top, 50)
    a.plot(c, ratio * c, color="C0", label=f"finite elements, q_ult/c = {ratio:.2f}")
    a.plot(c, nc * c, "k--", lw=0.8, label=f"Prandtl N_c = {nc:.2f}")
    a.errorbar(
        [cohesion],
        [ratio * cohesion],
        xerr=[stderr or 0.0],
        fmt="o",
        color="C3",
        label="fitted DEM cohesion",
    )
    if nominal is not None:
        a.plot([nominal], [ratio * nominal], "s", color="grey", label="nominal cohesion used")
    a.set(xlabel="cohesion c", ylabel="limit pressure q_ult", title="footing capacity against c")
    a.legend(fontsize=8, loc="upper left")
    return _done(fig, path, made)


def _plot_footing(ax, ds, width=1.0):
    c = float(ds.attrs["prandtl_pressure"]) / float(ds.attrs["prandtl_nc"])
    s = ds["settlement"].values / width
    q = ds["pressure"].values / c
    ax.plot(s, q, "o-", ms=3, label="finite elements (P2)")
    ax.axhline(float(ds.attrs["prandtl_nc"]), color="k", ls="--", label="Prandtl N_c(phi)")
    ax.set(xlabel="settlement / footing width", ylabel="footing pressure q / c")
    ax.set_title("strip footing on the card's material")
    ax.legend(fontsize=8, loc="lower right")


def plot_footing(ds, path=None, *, ax=None):
    """Footing pressure over cohesion against settlement over width, with Prandtl's N_c.

    ``path``: write a PNG there; ``ax``: an Axes to draw on, default a new figure. Returns
    the :class:`matplotlib.figure.Figure`.
    """
    fig, a, made = _one_axes(ax, (5.5, 4), "plot_footing")
    _plot_footing(a, ds)
    return _done(fig, path, made)


def plot_footing_models(footings, path=None, *, ax=None):
    """Load-settlement curves of the same footing with several models on one Axes:
    pressure over cohesion against settlement over width, with Prandtl's N_c.

    ``footings``: ``{label: footing dataset}`` (``micromacro solve``, the same card);
    ``path``: write a PNG there; ``ax``: an Axes to draw on, default a new figure. Returns
    the :class:`matplotlib.figure.Figure`.
    """
    fig, a, made = _one_axes(ax, (5.5, 4), "plot_footing_models")
    nc = None
    for k, (label, ds) in enumerate(footings.items()):
        c = float(ds.attrs["prandtl_pressure"]) / float(ds.attrs["prandtl_nc"])
        nc = float(ds.attrs["prandtl_nc"])
        lab = f"{label} ({ds.attrs.get('status', '')})"
        a.plot(
            ds["settlement"].values, ds["pressure"].values / c, "os^"[k % 3] + "-", ms=3, label=lab
        )
    if nc is not None:
        a.axhline(nc, color="k", ls="--", label="Prandtl N_c(phi)")
    a.set(xlabel="settlement / footing width", ylabel="footing pressure q / c")
    a.set_title("strip footing: Mohr-Coulomb and the anisotropic model")
    a.legend(fontsize=8, loc="lower right")
    return _done(fig, path, made)


#: the quantities of the held-out figure: contract-2 variable, axis label
HELDOUT_PANELS = (
    ("pressure", "p = tr(sigma)/d"),
    ("deviatoric_stress", "q = s1 - s2"),
    ("deviatoric_stress_fraction", "s_D = q / tr(sigma)"),
    ("anisotropy", "fabric anisotropy"),
)


def plot_heldout(dem, models, path=None, *, ax=None):
    """The held-out DEM test against the models' predictions: p, q, s_D and the fabric
    anisotropy against the axial (last-axis) strain, compression positive.

    ``dem``: the DEM contract-2 series; ``models``: ``{name: predicted series}``
    (``micromacro predict``); a model without fabric leaves its panel out. ``path``: write
    a PNG there; ``ax``: four Axes, default a new figure. Returns the
    :class:`matplotlib.figure.Figure`.
    """
    fig, axs, made = _row_axes(ax, 4, (15, 3.8), "plot_heldout")
    for a, (var, lab) in zip(axs, HELDOUT_PANELS, strict=True):
        a.plot(_axial(dem), dem[var], "k-", lw=1.8, label="DEM (held out)")
        for k, (name, ds) in enumerate(models.items()):
            if np.isfinite(ds[var].values).any():
                a.plot(_axial(ds), ds[var], ls="--", color=f"C{k}", label=name)
        a.set(xlabel="axial strain", ylabel=lab)
    axs[0].legend(fontsize=8)
    return _done(fig, path, made)


def plot_headline(mc, fit, footing, path=None, cohesive_phi=None, *, ax=None):
    """The demo's headline: the friction-angle map with its fit, and the footing's load
    curve against Prandtl.

    ``path``: write a PNG there; ``ax``: three Axes to draw on (map, its residuals,
    footing; the third unused when ``footing`` is None), default a new figure. Returns the
    :class:`matplotlib.figure.Figure`.
    """
    plt = _plt()
    made = ax is None
    if made:
        fig = plt.figure(figsize=(11, 4.3))
        gs = fig.add_gridspec(2, 2, height_ratios=[3, 1])
        a = fig.add_subplot(gs[0, 0])
        axr = fig.add_subplot(gs[1, 0], sharex=a)
        axf = fig.add_subplot(gs[:, 1]) if footing is not None else None
    else:
        fig, (a, axr, axf) = _given_axes(ax, 3, "plot_headline")
    _plot_friction_map(a, axr, mc, fit, cohesive_phi)
    if footing is not None:
        _plot_footing(axf, footing)
    return _done(fig, path, made)


# ------------------------------------------------------------------------------ report
def _fmt_card(card_path: Path) -> list[str]:
    """The card's table (:func:`constitutive.pipeline.card_table`, with the model column)
    and, when it has invalid entries, why the demo wrote it all the same."""
    from constitutive.card import MaterialCard
    from constitutive.pipeline import card_table

    card = MaterialCard.load(card_path)
    lines = card_table(card, heading=None, model=True)
    bad = card.invalid()
    if bad:
        lines += [
            "",
            f"**{len(bad)} card entries are invalid** ({', '.join(bad)}): the demo writes the card "
            "with `--allow-invalid` so that the chain runs on; no continuum model of the demo "
            "reads them unless said below. Why: the quality flags above.",
        ]
    return lines


def write_report(out, records, cfg: dict, failed=None) -> Path:
    """Write ``out/report.md`` and its figures for the stages in ``records`` (StageRecord of
    :mod:`micromacro.app.demo`); ``failed`` = (stage, message) of a stage that stopped the demo."""
    import xarray as xr

    out = Path(out)
    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    done = {r.name: r for r in records}
    L = ["# micromacro demo: report", ""]
    mode = "quick (`--quick`)" if cfg.get("quick") else "full"
    L += [
        f"Run: {mode}. Every file named here is in this folder; the commands under each stage "
        "re-run that stage alone from the files of the stage before (run them from this "
        "folder). Stresses are positive in compression; in 2D they are forces per unit "
        "length (N/m).",
        "",
    ]
    if failed:
        L += [f"**Stage `{failed[0]}` failed:** `{failed[1]}`", ""]
        L += [f"Continue with `micromacro demo --out {out} --from {failed[0]}`.", ""]
    L += ["| stage | wall time [s] | result |", "|---|---|---|"]
    for r in records:
        L.append(f"| {r.name} | {r.seconds:.1f} | {r.summary} |")
    L.append("")
    mc = fit = footing = None
    coh_phi = None
    card_path = out / "fit" / "card.json"
    if card_path.is_file():
        from constitutive.card import MaterialCard

        coh_phi = MaterialCard.load(card_path).parameters["friction_angle"].value

    if "dem" in done:
        r = done["dem"]
        p = cfg["protocol"]
        L += ["## 1. Element tests on the DEM (contracts 1 and 2)", ""]
        L += [
            f"2D biaxial tests (`{p['type']}`, {p['N']} bidisperse disks, periodic cell, "
            f"axial strain {p['strain']}, inertial number {p['inertial_number']}): the friction "
            f"sweep mu = {cfg['friction']['mu']} x confining pressure "
            f"{cfg['friction']['pressure']} N/m (`friction.toml`), and a cohesive point "
            f"(Luding law, {cfg['cohesive']}; `cohesive.toml`): protocol `preloaded`, every "
            "sample prepared at the one preparation pressure, unloaded to its tested "
            "confining pressure and compressed (strain > 0) or extended (strain < 0: a "
            "tension test at the lowest pressure), so that all its peaks share one adhesion "
            f"and one envelope; {cfg['campaign']['repetitions']} seed(s) per point. One run "
            f"({cfg['state']}) was repeated with a trajectory (`state.toml`).",
            "",
            f"Campaign wall times: friction {r.data.get('friction_seconds', 0):.1f} s "
            f"({r.data.get('friction_runs', '?')} runs), cohesive "
            f"{r.data.get('cohesive_seconds', 0):.1f} s ({r.data.get('cohesive_runs', '?')} runs).",
            "",
        ]
        for name in ("friction", "cohesive"):
            if r.data.get(f"{name}_flagged"):
                L += [
                    f"**Flagged:** {r.data[f'{name}_flagged']} run(s) of the {name} campaign: "
                    f"{', '.join(r.data.get(f'{name}_flags', []))} (`run_flags` in "
                    f"`{name}/campaign.nc`; the flags are described in docs/element-tests.md).",
                    "",
                ]
        try:
            with (
                xr.open_dataset(out / "friction.nc") as fr,
                xr.open_dataset(out / "cohesive.nc") as co,
            ):
                plot_stress_strain(fr.load(), co.load(), figs / "stress_strain.png")
            L += ["![stress-strain curves](figures/stress_strain.png)", ""]
        except Exception as e:  # noqa: BLE001 - a figure that cannot be drawn is reported
            L += [f"(stress-strain figure not drawn: {e})", ""]
        L += _files_and_commands(r)
        L += [
            "`micromacro fit` reads contract-2 datasets with a `time` dim; `campaign.nc` "
            "stacks the runs along a positional `record` dim, so `friction.nc` and "
            "`cohesive.nc` are the campaigns with `record` named `time` (the "
            "`--fit-ready` lines above).",
            "",
        ]
    if "cg" in done:
        r = done["cg"]
        d = r.data
        L += ["## 2. Coarse-graining (contract 3)", ""]
        L += [
            f"The last frame of `state/trajectory.nc` (frame {d['frames'] - 1}, t = "
            f"{d['time']:.4g} s), Lucy kernel, w = {d['width']:.3g} m. Mean CG pressure "
            f"{d['mean_pressure_cg']:.5g} N/m; the DEM's virial in the trajectory "
            f"{d['dem_pressure']:.5g} N/m; the cell average of `micromacro.averages` "
            f"{d['average_pressure']:.5g} N/m. Mean CG volume fraction "
            f"{d['mean_volume_fraction_cg']:.4f} (particles / cell "
            f"{d['dem_volume_fraction']:.4f}).",
            "",
        ]
        try:
            with xr.open_dataset(out / "fields.nc") as f:
                plot_cg_fields(f.load(), figs / "cg_fields.png")
            L += ["![CG fields](figures/cg_fields.png)", ""]
        except Exception as e:  # noqa: BLE001
            L += [f"(CG figure not drawn: {e})", ""]
        L += _files_and_commands(r)
    if "fit" in done:
        r = done["fit"]
        L += ["## 3. Fits and the material card (contract 4)", ""]
        L += [
            "`micromacro fit` with the cohesive campaign first: the card's cohesion, friction "
            "angle and moduli are those of the cohesive material's Mohr-Coulomb and moduli "
            "fits (at the middle pressure); the friction sweep adds the friction-angle map "
            "and the entries the cohesive set lacks. Every fit's plot (data, model, residuals) "
            "and report is in `fit/` (`fit/report.md`).",
            "",
        ]
        try:
            mc, fit = friction_map(out / "friction.nc")
            if mc is not None:
                plot_friction(mc, fit, figs / "friction_map.png", coh_phi)
                L += ["![friction map](figures/friction_map.png)", ""]
                rows = [
                    "| mu | peak phi [deg] | stderr | Mohr-Coulomb intercept c [N/m] |",
                    "|---|---|---|---|",
                ]
                for k, mu in enumerate(mc["mu"].values):
                    c, sc = mc["cohesion"].values[k], mc["cohesion_stderr"].values[k]
                    sig = (
                        "significantly > 0"
                        if c > 2 * sc
                        else "consistent with 0"
                        if c >= -2 * sc
                        else "significantly < 0: curved envelope, not a cohesion"
                    )
                    rows.append(
                        f"| {mu:g} | {math.degrees(mc['friction_angle'].values[k]):.2f} | "
                        f"{math.degrees(mc['friction_angle_stderr'].values[k]):.2f} | "
                        f"{c:.3g} +- {sc:.2g} ({sig}) |"
                    )
                rows += [
                    "",
                    "The disks of the friction sweep are cohesionless: their Mohr-Coulomb "
                    "intercepts are fit results with errors, not cohesions; the card never "
                    "holds a negative cohesion (see its `cohesion` entry's quality).",
                ]
                L += rows + [""]
            if fit is not None:
                pr = {k: v for k, v in fit.params.items()}
                L += [
                    "Friction-angle map: "
                    + ", ".join(
                        f"{k} = {math.degrees(v) if k.startswith('phi') else v:.3g}"
                        + (" deg" if k.startswith("phi") else "")
                        for k, v in pr.items()
                    ),
                    "",
                ]
        except Exception as e:  # noqa: BLE001
            L += [f"(friction-map figure not drawn: {e})", ""]
        L += _cohesion_section(out, figs)
        pngs = sorted((out / "fit").glob("*.png"))
        if pngs:
            L += ["Fit plots: " + ", ".join(f"[{p.name}](fit/{p.name})" for p in pngs), ""]
        L += _fmt_card(card_path) + [""]
        L += _files_and_commands(r)
    if "predict" in done:
        L += _predict_section(out, figs, done["predict"], cfg)
    if "continuum" in done:
        r = done["continuum"]
        d = r.data
        L += ["## 5. Continuum: strip footing with the card", ""]
        L += [
            f"Rigid rough strip footing on a weightless Mohr-Coulomb layer (P2 triangles, "
            f"h = {cfg['footing']['h_edge']} B at the footing edge), with the card's E, nu, "
            f"phi = {math.degrees(d['friction_angle']):.2f} deg and c = {d['cohesion']:.4g}. "
            f"Limit load q_ult/c = **{d['bearing_ratio']:.3f}** against Prandtl "
            f"N_c(phi) = **{d['prandtl_nc']:.3f}** "
            f"({100 * (d['bearing_ratio'] / d['prandtl_nc'] - 1):+.1f} %; the finite-element "
            "collapse load approaches Prandtl from above as the mesh is refined, see "
            "docs/continuum.md). Status: " + d["status"] + ".",
            "",
        ]
        if d.get("notes"):
            L += [
                "How `footing-card.json` differs from `fit/card.json`, and what the models "
                "leave out of it:",
                "",
            ]
            L += [f"- {n}" for n in d["notes"]] + [""]
        if "cohesion_fitted" in d:
            L += [
                "The cohesion is "
                + (
                    "a nominal one: the fitted DEM cohesion "
                    f"{d['cohesion_fitted']:.4g} +- {d['cohesion_fitted_stderr'] or 0:.2g} "
                    "is not significantly > 0."
                    if d.get("nominal_cohesion_used")
                    else "the fitted DEM cohesion "
                    f"{d['cohesion_fitted']:.4g} +- {d['cohesion_fitted_stderr'] or 0:.2g} "
                    "(significantly > 0; no nominal value)."
                )
                + " A weightless layer's limit load is proportional to c at fixed phi, "
                f"q_ult = {d['bearing_ratio']:.3f} c = **{d['limit_pressure']:.4g}** N/m here; "
                "without cohesion (c = 0) the same footing carries nothing.",
                "",
            ]
        try:
            with xr.open_dataset(out / "continuum" / "footing.nc") as ds:
                footing = ds.load()
            plot_footing(footing, figs / "footing.png")
            L += ["![footing](figures/footing.png)", ""]
            if "cohesion_fitted" in d:
                plot_footing_capacity(
                    footing,
                    d["cohesion_fitted"],
                    d["cohesion_fitted_stderr"],
                    d["cohesion"] if d.get("nominal_cohesion_used") else None,
                    figs / "footing_capacity.png",
                )
                L += ["![footing capacity](figures/footing_capacity.png)", ""]
        except Exception as e:  # noqa: BLE001
            L += [f"(footing figure not drawn: {e})", ""]
        if "anisotropic" in d:
            L += _footing_models(out, figs, d)
        L += _files_and_commands(r)
    if mc is not None:
        try:
            plot_headline(mc, fit, footing, figs / "headline.png", coh_phi)
        except Exception:  # noqa: BLE001 - the headline is a convenience
            pass
    L += _benchmarks(figs)
    L += [
        "## Re-running",
        "",
        "All stages again: `micromacro demo --out DIR` (add `--from STAGE` to start at "
        "`dem`, `cg`, `fit`, `predict`, `continuum` or `report` with the files already there). "
        "Stage by stage, from this folder:",
        "",
        "```bash",
    ]
    for r in records:
        L += r.commands
    L += ["```", ""]
    path = out / "report.md"
    write_text_atomic(path, "\n".join(L) + "\n")
    return path


def _fmt_pct(x) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{100 * x:.1f}"


def _predict_section(out: Path, figs: Path, r, cfg: dict) -> list[str]:
    """The held-out prediction: what was run, the error table (from ``compare.json``) and the
    figure (from the time series)."""
    import xarray as xr

    h = cfg["heldout"]
    co = cfg["cohesive"]
    L = ["## 4. Held-out prediction: DEM against the card's models", ""]
    L += [
        f"One DEM test that is in neither fitted campaign (`heldout.toml`): a {h['type']} "
        f"test of the cohesive point's contact law (mu = {co['mu']}, k1/k2 = "
        f"{co['k1_over_k2']}, kc/k2 = {co['kc_over_k2']}) at the confining pressure "
        f"{h['pressure']:g} N/m, between the fitted ones {co['pressure']}, prepared at that "
        f"pressure (the fitted tests were preloaded at {co['preparation_pressure']:g} N/m and "
        f"unloaded), {cfg['protocol']['N']} disks, axial strain {h['strain']}, inertial "
        f"number {h['inertial_number']} (DEM {r.data.get('dem_seconds', math.nan):.1f} s). "
        "`micromacro predict` integrates each model of the card (`fit/card.json`) along "
        "the same control, from the isotropic stress of the scene pressure at zero strain; "
        "`micromacro compare` interpolates the prediction on the DEM's samples. The table is "
        "the rms difference over the whole path, divided by the DEM's range of the quantity "
        "(Drucker-Prager and Mohr-Coulomb have no fabric).",
        "",
        "| model | p % | q % | s_D % | fabric anisotropy % | model s |",
        "|---|---|---|---|---|---|",
    ]
    for flag, why in r.data.get("heldout_flags", {}).items():
        L[-2:-2] = [f"**Flagged:** the held-out DEM test is `{flag}`: {why}.", ""]
    errs = r.data.get("errors", {})
    for m, e in errs.items():
        L.append(
            f"| {m} | {_fmt_pct(e.get('pressure'))} | {_fmt_pct(e.get('deviatoric_stress'))} | "
            f"{_fmt_pct(e.get('deviatoric_stress_fraction'))} | "
            f"{_fmt_pct(e.get('anisotropy'))} | {r.data.get(f'{m}_seconds', math.nan):.1f} |"
        )
    L.append("")
    q = {m: e.get("deviatoric_stress", math.nan) for m, e in errs.items()}
    if q:
        best = min(q, key=lambda m: q[m] if np.isfinite(q[m]) else math.inf)
        a = q.get("anisotropic", math.nan)
        L += [
            f"Read honestly: the smallest error in q is {best}'s ({_fmt_pct(q[best])} %); the "
            f"anisotropic model's is {_fmt_pct(a)} %, "
            + ("within" if a < 0.10 else "not within")
            + " the issue's goal of 10 %. These are one small sample and one seed; the "
            "held-out benchmark (`benchmarks/bench_heldout.py`; its measured table is in "
            'docs/validation.md, "Held-out predictions") predicts six tests at N = 300.',
            "",
        ]
    for n in r.data.get("notes", []):
        L += [f"What a model left out of the card: {n}.", ""]
    try:
        with xr.open_dataset(out / "heldout" / "timeseries.nc") as dem:
            dem = dem.load()
        preds = {}
        for m in errs:
            with xr.open_dataset(out / "predict" / m / "timeseries.nc") as ds:
                preds[m] = ds.load()
        plot_heldout(dem, preds, figs / "heldout.png")
        L += ["![held-out prediction](figures/heldout.png)", ""]
    except Exception as e:  # noqa: BLE001 - a figure that cannot be drawn is reported
        L += [f"(held-out figure not drawn: {e})", ""]
    return L + _files_and_commands(r)


def _footing_models(out: Path, figs: Path, d: dict) -> list[str]:
    """The anisotropic footing beside the Mohr-Coulomb one: table and one plot."""
    import xarray as xr

    a = d["anisotropic"]
    L = [
        "The same footing (card `footing-card.json`, settlement) with the anisotropic model "
        f"(`footing-anisotropic.toml`), on a coarser mesh (h = {a['h_edge']} B at the edge, "
        f"{a['h_far']} B far away: the rate model costs about ten times more per point; "
        f"{a['seconds']:.1f} s). The rate model has no yield surface: its 'limit pressure' "
        "is the pressure at the last converged settlement. How much of the difference "
        "below comes from its strength bound `kappa |dev sigma| <= s_max d p*` (not "
        "Mohr-Coulomb's surface), its volume-shear coupling, its rate form or the coarser "
        "mesh is not measured here.",
        "",
        "| model | limit pressure [N/m] | q_ult / c | settlement reached [B] | last slope "
        "(dq/q)/(ds/B) | status |",
        "|---|---|---|---|---|---|",
    ]
    with (
        xr.open_dataset(out / "continuum" / "footing.nc") as mc,
        xr.open_dataset(out / "continuum" / "footing-anisotropic.nc") as an,
    ):
        mc, an = mc.load(), an.load()
    slopes = {}
    for label, ds in (("Mohr-Coulomb", mc), ("anisotropic", an)):
        q, s = ds["pressure"].values, ds["settlement"].values  # width B = 1 m
        slopes[label] = (q[-1] - q[-2]) / q[-1] / (s[-1] - s[-2]) if q.size > 2 else math.nan
        L.append(
            f"| {label} | {float(ds.attrs['limit_pressure']):.4g} | "
            f"{float(ds.attrs['bearing_ratio']):.2f} | {float(s[-1]):.3g} | "
            f"{slopes[label]:.3g} | {ds.attrs.get('status', '')} |"
        )
    L.append("")
    if slopes["anisotropic"] > 0.1:
        L += [
            "The anisotropic footing's load is still rising at the end of the settlement "
            f"(last normalised slope {slopes['anisotropic']:.2g}, against "
            f"{slopes['Mohr-Coulomb']:.2g} for Mohr-Coulomb): its number is the pressure at "
            "that settlement, not a collapse load.",
            "",
        ]
    if a["status"] != "converged":
        L += [f"Anisotropic footing: {a['message']}", ""]
    try:
        plot_footing_models({"Mohr-Coulomb": mc, "anisotropic": an}, figs / "footing_models.png")
        L += ["![footing: both models](figures/footing_models.png)", ""]
    except Exception as e:  # noqa: BLE001
        L += [f"(footing comparison not drawn: {e})", ""]
    return L


def _cohesion_section(out: Path, figs: Path) -> list[str]:
    """The cohesive campaign's envelope (figure) and its peaks (table) for the report."""
    from constitutive import laws

    if not (out / "cohesive.nc").is_file():
        return []
    try:
        pk, f = cohesion_envelope(out / "cohesive.nc")
        plot_cohesion_envelope(pk, f, figs / "cohesion_envelope.png")
    except Exception as e:  # noqa: BLE001 - a figure that cannot be drawn is reported
        return [f"(cohesion envelope not drawn: {e})", ""]
    L = ["![cohesion envelope](figures/cohesion_envelope.png)", ""]
    if "axial" in pk:
        L += [
            "| tested pressure [N/m] | axial strain | lateral s at peak | axial s at peak |",
            "|---|---|---|---|",
        ]
        t = pk.isel(seed=0) if "seed" in pk.dims else pk
        t = t.transpose(*[d for d in ("confining_pressure", "target_strain") if d in t.dims])
        for idx in np.ndindex(*t["axial"].shape):
            sel = dict(zip(t["axial"].dims, idx, strict=True))
            r = t.isel(sel)
            st = float(r["target_strain"]) if "target_strain" in r.coords else float("nan")
            L.append(
                f"| {float(r['confining_pressure']):g} | {st:g} | {float(r['lateral']):.4g} | "
                f"{float(r['axial']):.4g} |"
            )
        L.append("")
    if f is not None:
        c, sc = f.params["cohesion"], f.stderr.get("cohesion") or float("nan")
        phi = f.params["friction_angle"]
        T = float(laws.mohr_coulomb_tensile_strength(c, phi))
        tens = pk["axial"].where(pk["extension"]).min() if "axial" in pk else None
        L += [
            f"Mohr-Coulomb through all peaks: c = **{c:.4g} +- {sc:.2g}** N/m "
            f"({'significantly > 0' if c > 2 * sc else 'not significantly > 0'}), phi = "
            f"{math.degrees(phi):.2f} deg; its uniaxial tensile strength "
            f"2c cos(phi)/(1 + sin(phi)) = {T:.3g} N/m"
            + (
                f", the most tensile DEM peak {float(tens):.3g} N/m."
                if tens is not None and np.isfinite(float(tens))
                else "."
            ),
            "",
        ]
    return L


def _files_and_commands(r) -> list[str]:
    out = ["Files: " + ", ".join(f"`{f}`" for f in r.files), ""]
    if r.commands:
        out += ["Re-run this stage:", "", "```bash"] + r.commands + ["```", ""]
    return out


def _benchmarks(figs: Path) -> list[str]:
    L = ["## Benchmarks: speed against accuracy", ""]
    src = benchmark_dir()
    if src is None:
        return L + [
            "The benchmark charts live in the source repository (`benchmarks/results/`, "
            "described in `benchmarks/README.md`); this installation does not carry them.",
            "",
        ]
    found = [(n, t) for n, t in BENCHMARK_PNGS.items() if (src / n).is_file()]
    extra = sorted(p.name for p in src.glob("*.png") if p.name not in BENCHMARK_PNGS)
    found += [(n, n) for n in extra]
    if not found:
        return L + ["No benchmark charts in `benchmarks/results/` yet.", ""]
    (figs / "benchmarks").mkdir(exist_ok=True)
    L += [
        "Copied from `benchmarks/results/` of the source checkout (measured by the scripts "
        "in `benchmarks/`, not by this demo):",
        "",
    ]
    for n, t in found:
        shutil.copy2(src / n, figs / "benchmarks" / n)
        L += [f"### {t}", "", f"![{t}](figures/benchmarks/{n})", ""]
    return L
