"""From a campaign dataset to fits and a material card (what ``micromacro fit`` runs).

:func:`analyse` reads one contract-2 campaign and does every fit its dims and variables allow:

============================  ===============================================================
dims / variables               fits
============================  ===============================================================
``confining_pressure`` (>=2)   Mohr-Coulomb (c, phi) per point of the other dims; moduli
                               power laws K(p), G(p); incremental model (one pressure held
                               out)
``k1_over_k2``/``kc_over_k2``  cohesion law c0, on the Mohr-Coulomb cohesions (one adhesive
                               point of a preloaded campaign: c0 of the law at that point)
attr ``protocol = preloaded``  one envelope through the compression and extension peaks
                               (``target_strain``) of each point, at the axial-stress peak
                               (:func:`constitutive.extract.axial_peak_state`)
``mu`` (>=3), ``mu_r``         friction-angle map (peak and critical state)
``imposed_inertial_number``    mu(I) from the steady states (also when the attr
                               ``protocol`` contains "shear")
``deviatoric_stress_fraction`` stress-anisotropy law per test (beta_s, s_max), and its
``anisotropy``                 state dependence; fabric-anisotropy law (beta_F, A_max)
============================  ===============================================================

(Sweep dims named ``pressure`` or ``inertial_number`` are read as ``confining_pressure``
and ``imposed_inertial_number``, see :func:`constitutive.extract.prepare`.) Values that go
into the card are taken at a *reference point* of the sweep: by default the middle
coordinate of every sweep dim, or the values given in ``at`` (nearest coordinate).
Realisations (a ``seed`` dim) are averaged; their standard error weights the fits.

Every card entry carries its standard error and its quality (``quality`` of
:class:`~constitutive.card.Parameter`): a fitted entry the fit's flags
(:meth:`~constitutive.fitting.FitResult.assess`); a mean over realisations ``no_stderr``
when there is one realisation only; a mean of per-test anisotropy fits leaves out the
degenerate tests (no standard error, relative standard error > 1, a parameter within one
standard error of its bound) and is flagged ``degenerate`` when all of them are. A
Mohr-Coulomb cohesion that is not significantly positive (``c <= 2 stderr``) is stored as
``max(c, 0)`` with its standard error and the flag ``consistent_with_zero`` (or
``negative_clipped`` when it is significantly negative, a sign of a curved envelope).
Critical-state entries that contradict the peak (a critical friction angle not below the
peak one, no dilation from the peak to the critical state) are flagged ``inconsistent``
(:func:`flag_critical_state`).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from constitutive import anisotropy, fits, laws
from constitutive import extract as ex
from constitutive.builder import CardBuilder, quality
from constitutive.card import CardError
from constitutive.fitting import FitError, FitResult
from constitutive.incremental import StrainPathTest, fit_incremental, relative_error
from contracts.atomic import write_text_atomic

PRESSURE = "confining_pressure"
#: the sweep dim of a preloaded campaign's axial strain (> 0 compression, < 0 extension)
STRAIN = "target_strain"
SEED = "seed"
#: the incremental model is fitted on each test up to this fraction of its strain at peak
HARDENING_FRACTION = 0.8


@dataclass
class Analysis:
    """Everything :func:`analyse` found in one dataset."""

    source: str
    dim: int
    reference: dict[str, float]
    fits: dict[str, FitResult] = field(default_factory=dict)
    tables: dict[str, xr.Dataset] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    card: CardBuilder | None = None
    extra_plots: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    attrs: dict[str, Any] = field(default_factory=dict)


def _reference(
    ds: xr.Dataset, at: dict[str, float] | None, strict: bool = True
) -> dict[str, float]:
    at = {ex.SWEEP_RENAMES.get(k, k): v for k, v in (at or {}).items()}
    dims = [d for d in ex.sweep_dims(ds) if d != SEED]
    unknown = set(at) - set(dims)
    if unknown and strict:
        raise ex.DataError(f"reference point names {sorted(unknown)}, not sweep dims {dims}")
    ref = {}
    for d in dims:
        c = np.asarray(ds[d].values, dtype=float) if d in ds.coords else np.arange(ds.sizes[d])
        ref[d] = (
            float(c[np.argmin(np.abs(c - at[d]))]) if d in at else float(np.sort(c)[c.size // 2])
        )
    return ref


def _sel(obj, ref, keep=()):
    """Select the reference point in all sweep dims except ``keep`` (and seed)."""
    sel = {d: v for d, v in ref.items() if d not in keep and d in obj.dims}
    return obj.sel(sel) if sel else obj


def _range(da) -> list[float]:
    a = np.asarray(da, dtype=float).ravel()
    a = a[np.isfinite(a)]
    return [float(a.min()), float(a.max())] if a.size else []


def analyse(
    ds: xr.Dataset,
    source: str = "",
    at: dict[str, float] | None = None,
    peak_window: int = 5,
    steady_fraction: float = 0.3,
    incremental: bool = True,
    strict: bool = True,
) -> Analysis:
    """Run every fit the dataset supports; see the module docstring.

    Parameters
    ----------
    ds : Dataset
        A contract-2 campaign (or a single test).
    source : str
        Name of the data (file name), recorded in the card.
    at : dict, optional
        Reference point ``{dim: value}`` for the card (default: the middle of each sweep dim).
    strict : bool
        A name in ``at`` that is not a sweep dim is an error (else it is ignored, as when one
        reference point serves several datasets).
    peak_window : int
        Samples of the running mean whose maximum is the peak.
    steady_fraction : float
        Last fraction of each test averaged for the critical (steady) state.

    Raises
    ------
    DataError
        The dataset lacks what every analysis needs (``time``, and ``stress`` or
        ``pressure`` + ``deviatoric_stress``), naming what is missing.
    """
    ds = ex.prepare(ds)  # a campaign's stacked ``record`` dim becomes ``time`` here
    ex.require(ds, dims=["time"], purpose="any fit")
    if "stress" not in ds.data_vars and not {"pressure", "deviatoric_stress"} <= set(ds.data_vars):
        ex.require(ds, ["stress"], purpose="any fit (or 'pressure' and 'deviatoric_stress' in 2D)")
    dim = ex.dimension(ds)
    ref = _reference(ds, at, strict)
    A = Analysis(source=source, dim=dim, reference=ref)
    A.attrs = {str(k): (v.item() if isinstance(v, np.generic) else v) for k, v in ds.attrs.items()}
    card = A.card = CardBuilder(name=Path(source).stem or "material", dim=dim, source=source)
    card.micro.update(ref)
    protocol = str(ds.attrs.get("protocol", ""))
    shear = "shear" in protocol.lower() or "imposed_inertial_number" in ds.dims
    dims = [d for d in ex.sweep_dims(ds) if d != SEED]

    # ------------------------------------------------------------ per-test quantities
    pk = ex.peak_state(ds, peak_window)
    cs = ex.critical_state(ds, steady_fraction)
    A.tables["peak"], A.tables["critical"] = pk, cs
    validity = {}
    if "pressure" in ds:
        validity["pressure"] = _range(ds["pressure"])
    if "volume_fraction" in ds:
        validity["volume_fraction"] = _range(ds["volume_fraction"])
    if "inertial_number" in ds:
        validity["inertial_number"] = _range(cs["inertial_number"])
    if "preparation_pressure" in ds.attrs:  # preloaded tests: the adhesion's history
        pp = float(ds.attrs["preparation_pressure"])
        validity["preparation_pressure"] = [pp, pp]
    seeds = f" ({ds.sizes[SEED]} realisations per point)" if SEED in ds.dims else ""

    if shear:
        _mu_of_I(A, ds, cs, ref, validity)
    else:
        _strength(A, ds, pk, cs, ref, dims, validity, seeds)
        _moduli(A, ds, ref, dims, validity)
        _anisotropy(A, ds, ref, validity, peak_window)
        if incremental:
            _incremental(A, ds, ref, dims)
    if "volume_fraction" in ds:
        nu = ex.initial_value(ds["volume_fraction"])
        m, s = ex.over_seeds(_sel(nu, ref))
        card.add(
            "solid_fraction",
            m,
            s,
            model="initial state of the tests" + seeds,
            validity=validity,
            quality=_mean_quality(s, "solid fraction"),
        )
    flag_critical_state(card)
    return A


def flag_critical_state(card: CardBuilder) -> dict[str, str]:
    """Flag ``inconsistent`` (a blocking flag: the entry is invalid) the critical-state
    entries of ``card`` that contradict its peak; returns ``{entry: why}``.

    * ``friction_angle_critical`` not below ``friction_angle``: a critical state at or above
      the peak; the anisotropic model's critical stress fraction ``s_c = s_max
      g(phi_c)/g(phi)`` would not be below ``s_max`` (``continuum.elastoplastic.
      anisotropic``). A cohesive material can give this: its peak angle is the
      Mohr-Coulomb one (with ``c``), its critical angle the cohesionless reading of the
      steady stress ratio.
    * ``critical_volumetric_strain`` not below ``peak_volumetric_strain`` (compression
      positive): no dilation from the peak to the critical state, so no dilatant reserve at
      the peak (``psi_p = e_V,peak - e_V,crit`` must be > 0).

    The entries keep their values and other flags; the model reads a card without its
    critical state when they are invalid (``Anisotropic.from_card``).
    """
    p = card.parameters
    why = {}
    if "friction_angle_critical" in p and "friction_angle" in p:
        phi_c, phi = p["friction_angle_critical"].value, p["friction_angle"].value
        if not phi_c < phi:
            why["friction_angle_critical"] = (
                f"the critical friction angle {np.degrees(phi_c):.2f} deg is not below the "
                f"peak friction_angle {np.degrees(phi):.2f} deg: no critical state below the "
                "peak (the anisotropic model needs s_c < s_max)"
            )
    if "critical_volumetric_strain" in p and "peak_volumetric_strain" in p:
        e_c, e_p = p["critical_volumetric_strain"].value, p["peak_volumetric_strain"].value
        if not e_p - e_c > 0:
            why["critical_volumetric_strain"] = (
                f"the critical volumetric strain {e_c:.4g} is not below the "
                f"peak_volumetric_strain {e_p:.4g} (compression positive): no dilation from "
                "the peak to the critical state (the anisotropic model's reserve at the peak "
                "must be > 0)"
            )
    for k, w in why.items():
        q = dict(p[k].quality)
        flags = {**q.pop("flags", {}), "inconsistent": w}
        q.pop("valid", None)
        p[k] = dataclasses.replace(p[k], quality=quality(flags, **q))
    return why


def _point_mean(da, ref, keep=()):
    m, s = ex.over_seeds(_sel(da, ref, keep))
    return m, s


def _mean_quality(s, what: str) -> dict:
    """Quality of a mean over realisations: flagged when it has no standard error."""
    s = float(s)
    if np.isfinite(s):
        return quality()
    return quality({"no_stderr": f"{what}: one realisation only, no standard error of the mean"})


def _significance_of_cohesion(f: FitResult) -> tuple[float, dict]:
    """The card value of a Mohr-Coulomb cohesion and its quality (never negative)."""
    c, sc = f.params["cohesion"], f.error("cohesion")
    q = f.assess("cohesion")
    flags = q["flags"]
    if sc is not None and c <= 2 * sc:
        if c >= -2 * sc:
            flags["consistent_with_zero"] = (
                f"fitted c = {c:.4g} +- {sc:.2g} is consistent with zero (c <= 2 stderr): "
                f"stored as {max(c, 0.0):.4g} +- {sc:.2g}"
            )
        else:
            flags["negative_clipped"] = (
                f"fitted c = {c:.4g} +- {sc:.2g} is significantly negative (the peak envelope "
                "is curved over these pressures): stored as 0 with the fit's standard error"
            )
        c = max(c, 0.0)
    elif sc is None and c < 0:
        flags["negative_clipped"] = f"fitted c = {c:.4g} without standard error: stored as 0"
        c = 0.0
    q["fitted_value"] = float(f.params["cohesion"])
    return c, quality(flags, **{k: v for k, v in q.items() if k not in ("valid", "flags")})


def _strength(A, ds, pk, cs, ref, dims, validity, seeds):
    card = A.card
    mc_table = None
    # preloaded tests (prepared at one pressure, tested at lower ones, in compression and in
    # extension, dem.protocols.preloaded): the peak of the axial stress, defined in tension
    # too, and one envelope through the compression and extension tests of a point
    preloaded = str(ds.attrs.get("protocol", "")) == "preloaded"
    envelope = [PRESSURE] + [d for d in (STRAIN,) if preloaded and d in ds.dims]
    mc_pk = pk
    if preloaded:
        mc_pk = A.tables["axial_peak"] = ex.axial_peak_state(ds)
    if PRESSURE in ds.dims and ds.sizes[PRESSURE] >= 2:
        others = [d for d in dims if d not in envelope]
        shape = tuple(ds.sizes[d] for d in others)
        cols = ["cohesion", "cohesion_stderr", "friction_angle", "friction_angle_stderr"]
        vals = np.full((*shape, 4), np.nan)
        ref_fit = None
        for idx in np.ndindex(*shape):
            sel = dict(zip(others, idx, strict=True))
            p = mc_pk.isel(sel)
            try:
                f = fits.fit_mohr_coulomb(p["minor"].values.ravel(), p["major"].values.ravel())
            except FitError as e:
                A.notes.append(f"mohr-coulomb at {sel}: {e}")
                continue
            vals[idx] = [
                f.params["cohesion"],
                f.stderr["cohesion"] or np.nan,
                f.params["friction_angle"],
                f.stderr["friction_angle"] or np.nan,
            ]
            if all(float(ds[d].values[i]) == ref[d] for d, i in sel.items()):
                ref_fit = f
        coords = {d: ds[d] for d in others if d in ds.coords}
        mc_table = xr.Dataset(
            {c: (others, vals[..., k]) for k, c in enumerate(cols)}, coords=coords
        )
        A.tables["mohr_coulomb"] = mc_table
        if ref_fit is not None:
            A.fits["mohr_coulomb"] = ref_fit
            c, q = _significance_of_cohesion(ref_fit)
            card.add(
                "cohesion",
                c,
                ref_fit.error("cohesion"),
                model=f"{ref_fit.name}: {ref_fit.formula}",
                validity=validity,
                quality=q,
            )
            card.add_fit("friction_angle", ref_fit, validity=validity)
        # cohesion law across the adhesive-law sweep
        kdims = [d for d in ("k1_over_k2", "kc_over_k2") if d in mc_table.dims]
        if kdims:
            t = _sel(mc_table, ref, keep=kdims)
            k1 = t["k1_over_k2"] if "k1_over_k2" in t.dims else _micro(ds, "k1_over_k2")
            kc = t["kc_over_k2"] if "kc_over_k2" in t.dims else _micro(ds, "kc_over_k2")
            if k1 is None or kc is None:
                A.notes.append(
                    "cohesion law: k1_over_k2 or kc_over_k2 is neither a dim nor an attr"
                )
            else:
                k1, kc, c = xr.broadcast(xr.DataArray(k1), xr.DataArray(kc), t["cohesion"])
                sg = t["cohesion_stderr"].broadcast_like(c)
                try:
                    f = fits.fit_cohesion(k1.values, kc.values, c.values, sg.values)
                    A.fits["cohesion_law"] = f
                    card.add_fit(
                        "c0",
                        f,
                        validity={"k1_over_k2": _range(k1), "kc_over_k2": _range(kc), **validity},
                    )
                except FitError as e:
                    A.notes.append(f"cohesion law: {e}")
        elif ref_fit is not None and preloaded:
            _c0_of_one_point(A, ds, ref_fit, validity)
    else:
        A.notes.append(
            f"no Mohr-Coulomb fit: needs a '{PRESSURE}' (or 'pressure') sweep dim with >= 2 values"
        )
    # friction-angle map over mu (and mu_r)
    if "mu" in ds.dims and ds.sizes["mu"] >= 3:
        keep = [d for d in ("mu", "mu_r") if d in ds.dims]
        if mc_table is not None:
            t = _sel(mc_table, ref, keep)
            peak_phi, peak_s = t["friction_angle"], t["friction_angle_stderr"]
        else:
            peak_phi, peak_s = _point_mean(pk["friction_angle"], ref, keep)
        crit_phi, crit_s = _point_mean(cs["friction_angle"], ref, keep)
        for key, phi, s, label in (
            ("friction_map", peak_phi, peak_s, "peak friction angle"),
            ("friction_map_critical", crit_phi, crit_s, "critical friction angle"),
        ):
            try:
                mu, phi_b = xr.broadcast(ds["mu"], phi)
                if "mu_r" in ds.dims and ds.sizes["mu_r"] >= 2:
                    mur = ds["mu_r"].broadcast_like(phi_b)
                    f = fits.fit_friction_map(
                        mu.values,
                        mur.values,
                        phi_b.values,
                        s.broadcast_like(phi_b).values,
                        name=label + " map",
                    )
                else:
                    f = fits.fit_friction_saturation(
                        mu.values, phi_b.values, s.broadcast_like(phi_b).values, name=label
                    )
                A.fits[key] = f
                sfx = "_critical" if key == "friction_map_critical" else ""
                for q in ("phi_0", "phi_inf", "mu_c", "dphi_r", "mu_rc"):
                    if q in f.params:
                        card.add_fit(q + sfx, f, q, validity={**validity, "mu": _range(ds["mu"])})
            except FitError as e:
                A.notes.append(f"{label}: {e}")
    # card: friction angles at the reference point (Mohr-Coulomb already gave the peak one)
    if "friction_angle" not in card.parameters:
        m, s = _point_mean(pk["friction_angle"], ref)
        card.add(
            "friction_angle",
            m,
            s,
            model="peak of the stress ratio (cohesionless reading)" + seeds,
            validity=validity,
            quality=_mean_quality(s, "peak friction angle"),
        )
    m, s = _point_mean(cs["friction_angle"], ref)
    how = f"steady state, last part of the tests{seeds}"
    if not np.isfinite(float(s)) and "friction_angle_sem" in cs:  # one test: its block error
        s = _sel(cs["friction_angle_sem"], ref)
        s = s.mean(SEED) if SEED in s.dims else s
        how += ", block-averaged standard error"
    card.add(
        "friction_angle_critical",
        m,
        s,
        model=how,
        validity=validity,
        quality=_mean_quality(s, "critical friction angle"),
    )
    if "volumetric_strain" in ds and "deviatoric_strain" in ds:
        psi = ex.dilatancy_angle(ds)
        A.tables["dilatancy"] = psi.to_dataset(name="dilatancy_angle")
        m, s = _point_mean(psi, ref)
        card.add(
            "dilatancy_angle",
            m,
            s,
            model=f"sin(psi) = -de_V/de_D at the peak{seeds}",
            validity=validity,
            quality=_mean_quality(s, "dilatancy angle"),
        )
        _volumetric_strains(A, ds, pk, ref, validity, seeds)


def _volumetric_strains(A, ds, pk, ref, validity, seeds):
    """The card's ``peak_volumetric_strain`` (e_V at the peak of the stress ratio) and
    ``critical_volumetric_strain`` (steady mean of e_V over the tests' last part)."""
    eV = ds["volumetric_strain"]
    idx = pk["index"]
    at_peak = eV.isel(time=idx.clip(0)).where(idx >= 0)
    steady, _ = ex.steady_state(eV)
    for name, da, how in (
        ("peak_volumetric_strain", at_peak, "e_V at the peak of the stress ratio"),
        ("critical_volumetric_strain", steady, "steady e_V, last part of the tests"),
    ):
        m, s = _point_mean(da.drop_vars("time", errors="ignore"), ref)
        if np.isfinite(float(m)):
            A.card.add(
                name,
                m,
                s,
                model=how + seeds,
                validity=validity,
                quality=_mean_quality(s, name.replace("_", " ")),
            )


def _c0_of_one_point(A, ds, f, validity):
    """``c0`` of the cohesion law from the Mohr-Coulomb cohesion of one adhesive point:
    ``c0 = c (1 + k2/kc)/(1 - k1/k2)`` with its standard error (no fit: one point gives no
    test of the law). Skipped when the point has no adhesion or its cohesion is not
    significantly positive."""
    k1, kc = _micro(ds, "k1_over_k2"), _micro(ds, "kc_over_k2")
    if k1 is None or kc is None:
        return
    shape = float(laws.cohesion_law(k1, kc, 1.0))
    c, sc = f.params["cohesion"], f.error("cohesion")
    if not shape > 0:
        A.notes.append(f"cohesion law: k1/k2 = {k1:g}, kc/k2 = {kc:g} has no adhesion: no c0")
        return
    if sc is None or not c > 2 * sc:
        A.notes.append(f"cohesion law: c = {c:.4g} +- {sc} is not significantly > 0: no c0")
        return
    A.card.add(
        "c0",
        c / shape,
        sc / shape,
        model=f"c0 = c / ((1 - k1/k2)/(1 + k2/kc)) at one point (k1/k2 = {k1:g}, kc/k2 = "
        f"{kc:g}): the law inverted, not fitted",
        validity={"k1_over_k2": [k1, k1], "kc_over_k2": [kc, kc], **validity},
        quality=quality(),
    )


def _micro(ds, name):
    if name in ds.attrs:
        return float(ds.attrs[name])
    try:
        inp = json.loads(ds.attrs.get("input", "{}"))
    except (TypeError, json.JSONDecodeError):
        return None
    for d in (inp, inp.get("material", {}), inp.get("scene", {})):
        if isinstance(d, dict) and name in d:
            return float(d[name])
    return None


def _moduli(A, ds, ref, dims, validity):
    card = A.card
    try:
        mod = ex.initial_moduli(ds)
    except ex.DataError as e:
        A.notes.append(f"moduli: {e}")
        return
    A.tables["moduli"] = mod
    p0 = ex.initial_value(ds["pressure"])
    values = {}
    if PRESSURE in ds.dims and ds.sizes[PRESSURE] >= 2:
        p_ref = None
        for name in ("bulk_modulus", "shear_modulus"):
            m, s = _point_mean(mod[name], ref, keep=[PRESSURE])
            pm, _ = _point_mean(p0, ref, keep=[PRESSURE])
            sg = s.values if np.all(np.isfinite(s.values) & (s.values > 0)) else None
            try:
                f = fits.fit_power_law(pm.values, m.values, sg, p0=p_ref, name=name)
            except FitError as e:
                A.notes.append(f"{name} power law: {e}")
                continue
            p_ref = f.params["p0"]
            A.fits[f"{name}_pressure"] = f
            values[name] = (f.params["q0"], f.stderr["q0"])
            card.add(
                name,
                f.params["q0"],
                f.stderr["q0"],
                model=f"{f.name}: {f.formula} at p = p0",
                validity=validity,
                quality=f.assess("q0"),
            )
            card.add(
                f"{name}_exponent",
                f.params["n"],
                f.stderr["n"],
                model=f"{f.name}: {f.formula}",
                validity=validity,
                quality=f.assess("n"),
            )
        if p_ref is not None:
            card.add(
                "reference_pressure",
                p_ref,
                0.0,
                model="moduli power laws: a fixed reference (geometric mean pressure), exact",
            )
    else:
        for name in ("bulk_modulus", "shear_modulus"):
            m, s = _point_mean(mod[name], ref)
            if np.isfinite(float(m)):
                values[name] = (float(m), float(s))
                card.add(
                    name,
                    m,
                    s,
                    model="initial slope of the tests",
                    validity=validity,
                    quality=_mean_quality(s, name),
                )
    if "bulk_modulus" in values and "shear_modulus" in values:
        (K, sK), (G, sG) = values["bulk_modulus"], values["shear_modulus"]
        E, nu = laws.elastic_constants(K, G, A.dim)
        h = 1e-6
        dE = [
            (laws.elastic_constants(K * (1 + h), G, A.dim)[k] - (E, nu)[k]) / (K * h)
            for k in (0, 1)
        ]
        dG = [
            (laws.elastic_constants(K, G * (1 + h), A.dim)[k] - (E, nu)[k]) / (G * h)
            for k in (0, 1)
        ]
        err = [
            np.hypot(dE[k] * (sK or 0), dG[k] * (sG or 0)) if sK and sG else None for k in (0, 1)
        ]
        how = "isotropic elasticity from bulk_modulus and shear_modulus"
        flags = {
            c: f"from {n}: {w}"
            for n in ("bulk_modulus", "shear_modulus")
            for c, w in card.parameters[n].flags.items()
        }
        if err[0] is None:
            flags.setdefault("no_stderr", "bulk_modulus or shear_modulus has no standard error")
        for key, v, e in (("youngs_modulus", E, err[0]), ("poisson_ratio", nu, err[1])):
            card.add(key, v, e, model=how, validity=validity, quality=quality(flags))


def _anisotropy(A, ds, ref, validity, window):
    for var in ("deviatoric_stress_fraction", "anisotropy"):
        if var not in ds:
            A.notes.append(f"no {var} law: variable {var!r} missing")
            continue
        table = anisotropy.fit_campaign(ds, var, window=window)  # law's range: UNTIL
        A.tables[var] = table
        rate, top = anisotropy.LAWS[var]
        _anisotropy_entries(A, table, ref, var, rate, top, validity)
        for q in (rate, top):
            try:
                f = anisotropy.fit_state(table, q)
                A.fits[f"{q}_state"] = f
            except FitError as e:
                A.notes.append(f"state dependence of {q}: {e}")
        # one example test at the reference point, for the plot
        try:
            one = _sel(ds, ref)
            if SEED in one.dims:
                one = one.isel({SEED: 0})
            A.fits[f"{var}_law"] = anisotropy.fit_test(one, var, window=window)
        except FitError as e:
            A.notes.append(f"{var} law at the reference point: {e}")


def _degenerate(v, s, bounds) -> str:
    """Why one test's fitted value ``v +- s`` is degenerate ('' when it is not)."""
    if not np.isfinite(v):
        return "no fit"
    if not (np.isfinite(s) and s > 0):
        return f"{v:.3g} without standard error"
    if not bounds[0] <= v <= bounds[1]:
        return f"{v:.3g} outside its validity [{bounds[0]:.4g}, {bounds[1]:.4g}]"
    if s > abs(v):
        return f"{v:.3g} +- {s:.2g} (relative standard error > 1)"
    for b in bounds:
        if np.isfinite(b) and abs(v - b) <= s:
            return f"{v:.3g} +- {s:.2g} within one standard error of its bound {b:.4g}"
    return ""


def _anisotropy_entries(A, table, ref, var, rate, top, validity):
    """Card entries ``rate`` and ``top``: the mean over the non-degenerate tests at the
    reference point, with its standard error; flagged ``degenerate`` when every test is."""
    t = _sel(table, ref)
    if SEED not in t.dims:
        t = t.expand_dims(SEED)
    bounds = {rate: (0.0, np.inf), top: fits.MAXIMA.get(top, (-np.inf, np.inf))}
    if top == "A_max":  # the fabric anisotropy 2 (F1 - F_d)/tr F is at most 2 (d - 1)/d
        bounds[top] = (0.0, 2.0 * (A.dim - 1) / A.dim)
    vals = {q: np.asarray(t[q].values, dtype=float).ravel() for q in (rate, top)}
    errs = {q: np.asarray(t[f"{q}_stderr"].values, dtype=float).ravel() for q in (rate, top)}
    n = vals[rate].size
    why = []
    for k in range(n):
        w = [
            f"{q} {r}" for q in (rate, top) if (r := _degenerate(vals[q][k], errs[q][k], bounds[q]))
        ]
        why.append("; ".join(w))
    good = np.array([not w for w in why])
    bad = [f"test {k}: {w}" for k, w in enumerate(why) if w]
    model = f"{var} law per test, mean over the tests at the reference point"
    for q in (rate, top):
        v, e = vals[q], errs[q]
        flags = {}
        if good.any():
            g = v[good]
            prop = float(np.sqrt(np.sum(e[good] ** 2)) / g.size)
            sem = float(np.std(g, ddof=1) / np.sqrt(g.size)) if g.size >= 2 else np.nan
            m, s = float(g.mean()), float(np.nanmax([sem, prop]))
            if bad:
                flags["dropped_tests"] = (
                    f"{len(bad)} of {n} tests left out as degenerate: " + "; ".join(bad)
                )
            nums = {"tests": int(g.size), "standard_error_of_mean": sem, "propagated": prop}
        else:
            fin = v[np.isfinite(v)]
            if fin.size == 0:
                A.notes.append(f"{q}: no test at the reference point could be fitted")
                continue
            m = float(np.median(fin))
            if fin.size >= 2:  # the scatter of the degenerate values
                s = float(np.std(fin, ddof=1) / np.sqrt(fin.size))
            else:  # one test: its own (large) standard error, if the fit gave one
                ef = e[np.isfinite(v)]
                s = float(ef[0]) if np.isfinite(ef[0]) else None
            flags["degenerate"] = (
                f"all {n} per-test fits are degenerate ({'; '.join(bad)}): the median is "
                "stored, not a mean"
            )
            nums = {"tests": 0}
        A.card.add(q, m, s, model=model, validity=validity, quality=quality(flags, **nums))


def _incremental(A, ds, ref, dims):
    if not (PRESSURE in ds.dims and ds.sizes[PRESSURE] >= 3):
        A.notes.append(f"no incremental-model prediction: needs >= 3 values of '{PRESSURE}'")
        return
    one = _sel(ds, ref, keep=[PRESSURE])
    if SEED in one.dims:
        one = one.isel({SEED: 0})
    # the model describes the hardening towards the peak: use each test up to
    # HARDENING_FRACTION of its strain at peak, decimated to at most 200 samples. Cut at the
    # peak itself, the held-out error swung from 0.04 to 0.35 (0.56 through the CLI) between
    # synthetic seed pairs (0, 1), (2, 3), (4, 5), as the peak moved by one sample; cut at
    # 0.8 of it, 0.042 / 0.046 / 0.044.
    idx = ex.peak_state(one)["index"]
    tests = []
    try:
        for k in range(one.sizes[PRESSURE]):
            n = int(idx.isel({PRESSURE: k})) + 1
            e_D = one["deviatoric_strain"].isel({PRESSURE: k}).values[:n]
            n = int(np.searchsorted(e_D, HARDENING_FRACTION * e_D[-1])) + 1
            t = one.isel({PRESSURE: k, "time": slice(0, max(n, 3))})
            t = t.isel(time=slice(None, None, max(1, t.sizes["time"] // 200)))
            p = float(one[PRESSURE].values[k])
            tests.append(StrainPathTest.from_dataset(t, name=f"p={p:.3g}"))
    except (ex.DataError, FitError) as e:
        A.notes.append(f"incremental model: {e}")
        return
    held = tests[len(tests) // 2]
    train = [t for t in tests if t is not held]
    try:
        f = fit_incremental(train, dim=A.dim, saturating=True, pressure_exponent=True)
    except FitError as e:
        A.notes.append(f"incremental model: {e}")
        return
    A.fits["incremental"] = f
    A.extra_plots["incremental"] = [held]
    A.metrics["incremental_heldout_relative_rms_error"] = relative_error(held, f.predict(held))
    A.metrics["incremental_heldout_pressure"] = float(held.sigma_V[0])
    # its card entries, when the fit judges them all valid (an invalid one would block the
    # card, and the continuum models do not need them: the anisotropic model reads them only
    # when asked to, Anisotropic.from_card(moduli="incremental"))
    names = {"p_ref": "reference_pressure", "n": "exponent"}
    names.update({q: q for q in ("E", "A", "B", "s_max") if q in f.params})
    bad = {q: sorted(f.assess(q)["flags"]) for q in names if not f.assess(q)["valid"]}
    if bad:
        A.notes.append(f"incremental model: E, A, B not written to the card, flagged {bad}")
        return
    pv = {PRESSURE: _range(xr.DataArray([t.sigma_V[0] for t in train]))}
    for q, name in names.items():
        A.card.add_fit(f"incremental_{name}", f, q, validity=pv)


def _mu_of_I(A, ds, cs, ref, validity):
    if "inertial_number" not in cs:
        A.notes.append("mu(I): variable 'inertial_number' missing")
        return
    keep = ["imposed_inertial_number"] if "imposed_inertial_number" in ds.dims else []
    t = _sel(cs, ref, keep)
    I, mu = t["inertial_number"].values.ravel(), t["mu"].values.ravel()
    s = t["mu_sem"].values.ravel()
    try:
        f = fits.fit_mu_of_I(I, mu, s)  # rows with a non-finite value are dropped there
    except FitError as e:
        A.notes.append(f"mu(I): {e}")
        return
    A.fits["mu_of_I"] = f
    for q in ("mu_s", "mu_2", "I_0"):
        A.card.add_fit(q, f, validity=validity)


def write(
    analyses: list[Analysis],
    out: str | Path,
    name: str = "material",
    particle_density: float | None = None,
    particle_diameter: float | None = None,
    provenance: dict | None = None,
    allow_invalid: bool = False,
) -> Path:
    """Write ``card.json``, one PNG per fit and ``report.md`` into ``out``; returns the card path.

    Entries of later analyses do not replace earlier ones. ``particle_density`` (of the
    grains, kg/m^3; kg/m^2 in 2D) and ``particle_diameter`` (m) are inputs, defaulting to
    the datasets' attrs ``particle_density`` and ``particle_diameter`` when present; with the
    fitted ``solid_fraction`` they give the card's bulk density
    (:meth:`~constitutive.card.MaterialCard.bulk_density`).

    Raises
    ------
    CardError
        The card has an invalid entry (:meth:`~constitutive.card.MaterialCard.invalid`) and
        ``allow_invalid`` is False: one line per entry, naming it and why. The plots and the
        report are written; the card is not.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dim = analyses[0].dim
    if any(a.dim != dim for a in analyses):
        raise ex.DataError("datasets of different dimensions cannot share one card")
    card = CardBuilder(name=name, dim=dim)
    lines = [f"# Fit report: {name}", ""]
    for a in analyses:
        for k, p in a.card.parameters.items():
            if k not in card.parameters:
                card.parameters[k] = p
        for k, v in a.card.micro.items():
            card.micro.setdefault(k, v)
    rho = particle_density if particle_density is not None else _attr(analyses, "particle_density")
    dia = (
        particle_diameter if particle_diameter is not None else _attr(analyses, "particle_diameter")
    )
    if dia is not None:
        card.add("particle_diameter", dia, 0.0, model="input (exact)")
    if rho is not None:
        card.add("particle_density", rho, 0.0, model="input (exact)")
    card.provenance.update(provenance or {})
    card.provenance["inputs"] = [
        {"source": a.source, "reference_point": a.reference, "attrs": a.attrs} for a in analyses
    ]
    card.provenance["dropped_rows"] = dropped_rows(analyses)
    flag_critical_state(card)  # again: the merged entries may come from different datasets
    built = card.build()
    bad = built.invalid()
    path = out / "card.json"
    if not bad or allow_invalid:
        built.save(path)
    for a in analyses:
        stem = Path(a.source).stem or "data"
        lines += [f"## Dataset {a.source}", "", f"reference point: {a.reference}", ""]
        for key, f in a.fits.items():
            png = out / f"{stem}_{key}.png"
            if key == "incremental":
                f.plot(png, extra=a.extra_plots.get("incremental"))
            elif key == "cohesion_law":
                f.plot(png, x="kc_over_k2", group="k1_over_k2")
            else:
                f.plot(png)
            lines += ["```", f.report(), "```", f"plot: {png.name}", ""]
        for k, v in a.metrics.items():
            lines.append(f"- {k}: {v:.4g}")
        if a.notes:
            lines += ["", "not fitted / notes:"] + [f"- {n}" for n in a.notes]
        lines.append("")
    drop = built.provenance["dropped_rows"]
    lines += [
        f"rows with non-finite values dropped before fitting: {drop['total']}"
        + (
            f" ({', '.join(f'{k}: {v}' for k, v in drop['by_fit'].items())})"
            if drop["total"]
            else ""
        ),
        "",
    ]
    lines += card_table(built)
    if bad:
        lines += [
            "",
            "**The card has invalid entries**"
            + (" (written because of --allow-invalid)." if allow_invalid else "; not written:"),
        ] + [f"- {k}: {', '.join(f)}" for k, f in bad.items()]
    write_text_atomic(out / "report.md", "\n".join(lines) + "\n")
    if bad and not allow_invalid:
        # one line, every invalid entry with why (the report lists them too)
        raise CardError(
            f"refusing to write an invalid card to {path} (--allow-invalid writes it flagged): "
            + " | ".join(f"{k}: " + "; ".join(f.values()) for k, f in bad.items())
        )
    return path


def card_table(card, heading: str | None = "## Material card", model: bool = False) -> list[str]:
    """The card as markdown lines: a table with each entry's quality, then its flags.

    Parameters
    ----------
    card : MaterialCard
    heading : str or None
        The line above the table (None: no heading).
    model : bool
        Add the column ``model`` (the law and data each entry came from).

    Returns
    -------
    list of str
        One row per entry: value (angles also in degrees), standard error, units and the
        quality: ``ok``, ``input`` (no quality record, an input or exact entry), ``not
        judged`` (no quality record otherwise) or its flags, ``**INVALID**:`` first when
        one blocks (:data:`constitutive.card.BLOCKING`); then ``- `name` code: why`` for
        every flag.
    """
    lines = [heading, ""] if heading else []
    cols = ["parameter", "value", "stderr", "units", "quality"] + (["model"] if model else [])
    lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    notes = []
    for k, p in card.parameters.items():
        se = "" if p.stderr is None else f"{p.stderr:.3g}"
        v = f"{p.value:.6g}" + (f" ({np.degrees(p.value):.2f} deg)" if p.units == "rad" else "")
        fl = p.flags
        if not p.quality:
            tag = "input" if "input" in p.model or "exact" in p.model else "not judged"
        elif not fl:
            tag = "ok"
        else:
            tag = ("**INVALID**: " if not p.valid else "") + ", ".join(fl)
            notes += [f"- `{k}` {c}: {w}" for c, w in fl.items()]
        row = [k, v, se, p.units, tag] + ([p.model] if model else [])
        lines.append("| " + " | ".join(row) + " |")
    if notes:
        lines += ["", "Quality flags:", ""] + notes
    return lines


def dropped_rows(analyses) -> dict:
    """Rows with non-finite values dropped before each fit: ``{"total", "by_fit"}``."""
    by = {
        f"{Path(a.source).stem or 'data'}:{k}": int(f.dropped)
        for a in analyses
        for k, f in a.fits.items()
        if getattr(f, "dropped", 0)
    }
    return {"total": int(sum(by.values())), "by_fit": by}


def _attr(analyses, key):
    for a in analyses:
        v = a.attrs.get(key)
        if v is not None:
            try:
                return float(v)
            except (TypeError, ValueError):
                continue
    return None
