"""Macroscopic quantities from element-test time series (contract 2).

Every function takes an ``xarray.Dataset`` (or ``DataArray``) with a ``time`` dimension and any
number of other (sweep) dimensions, and reduces over ``time`` only, so it works on one test
and on a whole campaign alike. Missing values (tests of a campaign that ran shorter and were
padded with NaN) are ignored.

Conventions (contract 2 of the design): stress and strain positive in compression; principal
stresses sorted so that ``s1`` is the major (most compressive) and ``s3`` the minor one;
``deviatoric_stress = s1 - s3``, ``deviatoric_strain = e1 - e3`` (major minus minor principal
strain, so it grows in a compression test), ``volumetric_strain = tr(eps)``, ``pressure =
tr(sigma)/d``, ``deviatoric_stress_fraction s_D = (s1 - s3)/tr(sigma)``.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from contracts.peak import PEAK_STRAIN_WINDOW, peak_of_curve, smooth_in_strain

TIME = "time"
TENSOR_DIMS = ("i", "j")
#: sweep dims that collide with contract-2 variables, and the names they are read under
SWEEP_RENAMES = {
    "pressure": "confining_pressure",
    "inertial_number": "imposed_inertial_number",
    "volume_fraction": "target_volume_fraction",
    "strain": "target_strain",
}


#: full width in e_D of the smoothing window of :func:`axial_peak_state`: adhesive samples fail
#: brittly, within a few 1e-3 of e_D after the peak, which the stress ratio's 0.01 would smooth
#: away (``dem.protocols.preloaded`` uses the same value for its ``axial_stress_peak``)
AXIAL_PEAK_STRAIN_WINDOW = 0.004


class DataError(ValueError):
    """A dataset lacks a variable or dimension that an analysis needs."""


def require(ds: xr.Dataset, variables=(), dims=(), purpose: str = "") -> None:
    """Raise :class:`DataError` naming every missing variable and dimension at once."""
    mv = [v for v in variables if v not in ds.variables]
    md = [d for d in dims if d not in ds.dims]
    if mv or md:
        what = []
        if mv:
            what.append("variables " + ", ".join(map(repr, mv)))
        if md:
            what.append("dimensions " + ", ".join(map(repr, md)))
        for_ = f" for {purpose}" if purpose else ""
        raise DataError(
            f"dataset lacks {' and '.join(what)}{for_}; it has variables "
            f"{sorted(map(str, ds.data_vars))} and dimensions {dict(ds.sizes)}"
        )


def dimension(ds: xr.Dataset) -> int:
    """Spatial dimension: the length of the tensor dim ``i``, else the attr ``dimension``."""
    if "i" in ds.sizes:
        d = int(ds.sizes["i"])
    elif "dimension" in ds.attrs:
        d = int(ds.attrs["dimension"])
    else:
        raise DataError("cannot tell the dimension: no tensor dim 'i' and no attr 'dimension'")
    if d not in (2, 3):
        raise DataError(f"dimension must be 2 or 3, got {d}")
    return d


def sweep_dims(obj) -> list[str]:
    """All dimensions except ``time`` and the tensor dims."""
    return [str(d) for d in obj.dims if d not in (TIME, *TENSOR_DIMS)]


# --------------------------------------------------------------------------- stresses
def principal_stresses(stress: xr.DataArray) -> xr.DataArray:
    """Eigenvalues of the symmetric part of a stress tensor, sorted major first.

    Parameters
    ----------
    stress : DataArray with dims ``("i", "j")`` and any others
        Stress tensor, positive in compression (Pa, or N/m in 2D).

    Returns
    -------
    DataArray
        Same dims without ``i, j``, plus ``principal`` (0 = major ``s1``, last = minor).
    """
    if "i" not in stress.dims or "j" not in stress.dims:
        raise DataError(f"stress needs dims ('i', 'j'), has {stress.dims}")
    a = stress.transpose(..., "i", "j").values
    sym = 0.5 * (a + np.swapaxes(a, -1, -2))
    bad = ~np.all(np.isfinite(sym), axis=(-1, -2))
    sym = np.where(bad[..., None, None], 0.0, sym)
    ev = np.linalg.eigvalsh(sym)[..., ::-1]
    ev = np.where(bad[..., None], np.nan, ev)
    dims = [d for d in stress.transpose(..., "i", "j").dims if d not in ("i", "j")]
    coords = {k: v for k, v in stress.coords.items() if set(v.dims) <= set(dims)}
    return xr.DataArray(
        ev,
        dims=[*dims, "principal"],
        coords=coords,
        attrs={
            "units": stress.attrs.get("units", ""),
            "long_name": "principal stresses, major first",
        },
    )


def major_minor(ds: xr.Dataset) -> tuple[xr.DataArray, xr.DataArray]:
    """Major ``s1`` and minor ``s3`` principal stress over time.

    From ``stress`` (i, j) when present; else, in 2D only, from ``pressure`` and
    ``deviatoric_stress`` (``s1,3 = p +- q/2``).
    """
    if "stress" in ds:
        ps = principal_stresses(ds["stress"])
        return ps.isel(principal=0, drop=True), ps.isel(principal=-1, drop=True)
    if "pressure" in ds and "deviatoric_stress" in ds and dimension(ds) == 2:
        p, q = ds["pressure"], ds["deviatoric_stress"]
        return p + 0.5 * q, p - 0.5 * q
    raise DataError(
        "principal stresses need variable 'stress' (i, j), or in 2D 'pressure' and "
        f"'deviatoric_stress'; dataset has {sorted(map(str, ds.data_vars))}"
    )


def stress_ratio(ds: xr.Dataset) -> xr.DataArray:
    """Mobilised stress ratio ``(s1 - s3)/(s1 + s3)`` = ``sin(phi_mobilised)``.

    It is the radius of the largest Mohr circle over the distance of its centre from the
    origin; in simple shear with equal normal stresses it equals ``sigma_xy / sigma_yy``
    (the ``mu`` of the mu(I) rheology). In 2D it equals the deviatoric stress fraction
    ``s_D``. Values where ``s1 + s3 <= 0`` (net tension) are NaN.
    """
    s1, s3 = major_minor(ds)
    den = s1 + s3
    r = ((s1 - s3) / den).where(den > 0)
    r.attrs = {"units": "1", "long_name": "mobilised stress ratio (s1-s3)/(s1+s3)"}
    return r


def mobilised_friction_angle(ds: xr.Dataset) -> xr.DataArray:
    """``phi_m = arcsin((s1 - s3)/(s1 + s3))`` over time, in radians (cohesionless reading)."""
    r = stress_ratio(ds)
    phi = np.arcsin(r.clip(-1.0, 1.0))
    phi.attrs = {"units": "rad", "long_name": "mobilised friction angle"}
    return phi


# --------------------------------------------------------------------------- reductions over time
def running_mean(da: xr.DataArray, window: int = 1, dim: str = TIME) -> xr.DataArray:
    """Centred running mean over ``window`` samples (``window=1``: unchanged)."""
    if window <= 1:
        return da
    return da.rolling({dim: int(window)}, center=True, min_periods=max(1, window // 2)).mean()


def peak(
    da: xr.DataArray,
    strain: xr.DataArray | None = None,
    window: float = PEAK_STRAIN_WINDOW,
    min_samples: int = 5,
    dim: str = TIME,
) -> tuple[xr.DataArray, xr.DataArray]:
    """The peak of each test's curve ``da(strain)`` by the rule of :func:`peak_of_curve`.

    Parameters
    ----------
    da : DataArray with dim ``dim``
        The curve, e.g. the stress ratio.
    strain : DataArray, optional
        The loading variable (deviatoric strain ``e_D``, compression positive), broadcast
        against ``da``. Without it the abscissa is the sample number and ``window`` a number
        of samples.
    window : float
        Full width of the smoothing window in the units of ``strain`` (default 0.01 in
        ``e_D``).
    min_samples : int
        Fewest samples in a window (it is widened where the output is coarser).

    Returns
    -------
    (value, index) : DataArrays without ``dim``
        The smoothed value at the first true maximum (or the plateau of the exponential-
        approach fit when the curve has none) and its index along ``dim``; all-NaN tests give
        NaN and index -1.
    """
    value, index, _ = _peaks(da, strain, window, min_samples, dim)
    return value, index


def _peaks(da, strain, window, min_samples, dim=TIME):
    """``(value, index, kind)`` of :func:`peak_of_curve` for every test of ``da``."""
    if strain is None:
        strain = xr.DataArray(np.arange(da.sizes[dim], dtype=float), dims=dim)
    da, strain = xr.broadcast(da, strain)

    def one(e, y):
        return peak_of_curve(e, y, window, min_samples)

    f = np.vectorize(one, signature="(n),(n)->(),(),()", otypes=[float, int, object])
    value, index, kind = xr.apply_ufunc(
        lambda e, y: tuple(np.asarray(a) for a in f(e, y)),
        strain,
        da,
        input_core_dims=[[dim], [dim]],
        output_core_dims=[[], [], []],
    )
    return value, index, kind.astype(str)


def steady_state(
    da: xr.DataArray, fraction: float = 0.3, nblocks: int = 5, dim: str = TIME
) -> tuple[xr.DataArray, xr.DataArray]:
    """Mean over the last ``fraction`` of each test and its standard error.

    The standard error is the standard deviation of ``nblocks`` block means over sqrt of
    ``nblocks - 1`` (block averaging: it stays honest when successive samples are correlated,
    as long as a block is longer than the correlation time). NaN padding at the end of a
    short test is skipped: the window is the last ``fraction`` of its finite samples.

    Returns
    -------
    (mean, sem) : DataArrays without ``dim``
    """
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction!r}")
    if nblocks < 2:
        raise ValueError(f"nblocks must be >= 2, got {nblocks!r}")

    def one(a):
        a = a[np.isfinite(a)]
        n = int(np.ceil(fraction * a.size))
        if n < nblocks:
            return np.nan, np.nan
        tail = a[-n:]
        blocks = np.array([b.mean() for b in np.array_split(tail, nblocks)])
        return tail.mean(), blocks.std(ddof=1) / np.sqrt(nblocks)

    mean, sem = xr.apply_ufunc(
        lambda a: tuple(np.asarray(v) for v in np.vectorize(one, signature="(n)->(),()")(a)),
        da,
        input_core_dims=[[dim]],
        output_core_dims=[[], []],
    )
    return mean, sem


def at_index(da: xr.DataArray, idx: xr.DataArray, dim: str = TIME) -> xr.DataArray:
    """``da`` at per-test indices ``idx`` along ``dim`` (index -1 gives NaN)."""
    out = da.isel({dim: idx.clip(0)})
    return out.where(idx >= 0).drop_vars(dim, errors="ignore")


def _smoothed(a, eD, w, window):
    """``a`` smoothed along ``time`` over ``w`` of ``eD`` (:func:`smooth_in_strain`)."""
    a, e = xr.broadcast(a, eD)
    return xr.apply_ufunc(
        lambda e_, y_: np.vectorize(
            lambda p, q: smooth_in_strain(p, q, w, window), signature="(n),(n)->(n)"
        )(e_, y_),
        e,
        a,
        input_core_dims=[[TIME], [TIME]],
        output_core_dims=[[TIME]],
    )


def peak_state(ds: xr.Dataset, window: int = 5, strain_window: float = PEAK_STRAIN_WINDOW):
    """State at the peak of the stress ratio ``(s1 - s3)/(s1 + s3)`` against ``e_D``.

    The peak is found by the rule of :func:`peak_of_curve` (the same as the attrs
    ``friction_angle_peak_deg`` and ``strain_at_peak`` of ``dem.protocols``): the ratio is
    smoothed over ``strain_window`` of deviatoric strain (local linear, tricube weights,
    widened to at least ``window`` samples where the output is coarser), and the peak is the
    first maximum of the smoothed curve that stands out of the noise; a curve without one
    (monotone hardening) gives the plateau of the exponential-approach fit at the last
    sample. Without ``deviatoric_strain`` the abscissa is the sample number and the window
    ``window`` samples.

    Parameters
    ----------
    ds : Dataset (contract 2)
        ``stress`` (or in 2D ``pressure`` and ``deviatoric_stress``), and
        ``deviatoric_strain``; stress positive in compression.
    window : int
        Fewest samples in a smoothing window (>= 1).
    strain_window : float
        Full width of the smoothing window in deviatoric strain (> 0).

    Returns
    -------
    Dataset
        ``major``, ``minor`` (smoothed principal stresses at the peak, units of the stress),
        ``friction_angle`` (``arcsin`` of the peak ratio, rad), ``index`` (-1 for an all-NaN
        test), ``kind`` (``"maximum"``, ``"plateau"``, ``"end"``, ``"none"``) and, when present,
        ``deviatoric_strain`` at the peak (the last sample's for a plateau).
    """
    if not (isinstance(window, int | np.integer) and window >= 1):
        raise ValueError(f"window must be an integer >= 1 (samples), got {window!r}")
    if not strain_window > 0:
        raise ValueError(f"strain_window must be > 0, got {strain_window!r}")
    s1, s3 = major_minor(ds)
    r = ((s1 - s3) / (s1 + s3)).where(s1 + s3 > 0)
    if "deviatoric_strain" in ds:
        eD, w = ds["deviatoric_strain"], strain_window
    else:
        eD, w = xr.DataArray(np.arange(ds.sizes[TIME], dtype=float), dims=TIME), float(window)
    val, idx, kind = _peaks(r, eD, w, window)

    out = xr.Dataset(
        {
            "major": at_index(_smoothed(s1, eD, w, window), idx),
            "minor": at_index(_smoothed(s3, eD, w, window), idx),
            "friction_angle": np.arcsin(val.clip(-1, 1)),
            "index": idx,
            "kind": kind,
        }
    )
    out["friction_angle"].attrs = {"units": "rad", "long_name": "peak friction angle"}
    if "deviatoric_strain" in ds:
        out["deviatoric_strain"] = at_index(ds["deviatoric_strain"], idx)
    out.attrs["peak_strain_window"] = float(w)
    return out


def _last_finite(a):
    a = a[np.isfinite(a)]
    return a[-1] if a.size else np.nan


def axial_peak_state(
    ds: xr.Dataset, window: int = 5, strain_window: float = AXIAL_PEAK_STRAIN_WINDOW
):
    """Peak state of tests with the lateral stresses held constant, compression or extension.

    The peak is that of the axial stress ``sigma_a`` (the last axis) against ``e_D``: its
    maximum in a compression test, its minimum in an extension test (tension is negative), by
    the rule of :func:`peak_of_curve` on ``+-sigma_a``. At a constant lateral stress this is the
    peak of the deviator ``|sigma_a - sigma_l|``, the state where the largest Mohr circle
    touches the failure envelope; unlike the stress ratio of :func:`peak_state` it is defined
    in net tension (``s1 + s3 <= 0``), so a direct tension test gives its tensile strength. A
    test is an extension test when its final axial strain is negative (contract 2: strain
    positive in compression).

    Parameters
    ----------
    ds : Dataset (contract 2)
        ``stress`` (i, j), ``strain`` (i, j) and ``deviatoric_strain``; stress positive in
        compression (Pa; N/m in 2D).
    window : int
        Fewest samples in a smoothing window (>= 1).
    strain_window : float
        Full width of the smoothing window in deviatoric strain (default
        :data:`AXIAL_PEAK_STRAIN_WINDOW`).

    Returns
    -------
    Dataset
        ``major`` and ``minor`` (principal stresses at the peak: the axial and the mean lateral
        stress, both smoothed as the peak is, the larger one major), ``axial`` and
        ``lateral`` (stress units), ``index``, ``kind`` and ``extension`` (bool) per test.
    """
    require(ds, ["stress", "strain", "deviatoric_strain"], purpose="the axial peak")
    d = dimension(ds)
    ax = ds["stress"].isel(i=d - 1, j=d - 1, drop=True)
    lat = sum(ds["stress"].isel(i=k, j=k, drop=True) for k in range(d - 1)) / (d - 1)
    e_ax = ds["strain"].isel(i=d - 1, j=d - 1, drop=True)
    last = xr.apply_ufunc(
        lambda a: np.vectorize(_last_finite, signature="(n)->()")(a),
        e_ax,
        input_core_dims=[[TIME]],
    )
    sign = xr.where(last < 0, -1.0, 1.0)
    eD = ds["deviatoric_strain"]
    val, idx, kind = _peaks(sign * ax, eD, strain_window, window)
    a = sign * val
    lv = at_index(_smoothed(lat, eD, strain_window, window), idx)
    out = xr.Dataset(
        {
            "major": xr.where(a >= lv, a, lv).where(idx >= 0),
            "minor": xr.where(a >= lv, lv, a).where(idx >= 0),
            "axial": a,
            "lateral": lv,
            "index": idx,
            "kind": kind,
            "extension": last < 0,
        }
    )
    units = ds["stress"].attrs.get("units", "")
    for v, ln in (("axial", "axial stress at the peak"), ("lateral", "lateral stress there")):
        out[v].attrs = {"units": units, "long_name": ln}
    return out


def critical_state(ds: xr.Dataset, fraction: float = 0.3, nblocks: int = 5) -> xr.Dataset:
    """Steady (critical-state) averages over the last ``fraction`` of each test.

    Returns ``friction_angle`` (``arcsin`` of the mean stress ratio) with ``friction_angle_sem``,
    and the means and standard errors of ``pressure``, ``volume_fraction``,
    ``inertial_number`` and the stress ratio ``mu`` when the dataset has them.
    """
    r = stress_ratio(ds)
    m, s = steady_state(r, fraction, nblocks)
    out = xr.Dataset({"mu": m, "mu_sem": s})
    out["friction_angle"] = np.arcsin(m.clip(-1, 1))
    out["friction_angle_sem"] = s / np.sqrt(np.clip(1 - m**2, 1e-12, None))
    for v in ("pressure", "volume_fraction", "inertial_number"):
        if v in ds:
            mv, sv = steady_state(ds[v], fraction, nblocks)
            out[v], out[f"{v}_sem"] = mv, sv
    return out


def initial_value(da: xr.DataArray, dim: str = TIME) -> xr.DataArray:
    """First finite value along ``dim``."""
    idx = da.notnull().argmax(dim)
    return da.isel({dim: idx}).drop_vars(dim, errors="ignore")


# --------------------------------------------------------------------------- slopes and moduli
def _poly_slope(x, y, degree=3):
    """Linear coefficient (and its stderr) of a least-squares polynomial in ``x - x[0]``.

    (A linear least-squares problem: solved directly by ``numpy.polyfit``.)
    """
    x, y = x - x[0], y - y[0]
    degree = min(degree, x.size - 3)
    if degree < 1:
        return np.nan, np.nan
    if x.size <= degree + 2:
        return np.nan, np.nan
    coef, cov = np.polyfit(x / x[-1], y, degree, cov=True)
    return float(coef[-2] / x[-1]), float(np.sqrt(max(cov[-2, -2], 0.0)) / x[-1])


def _initial_moduli_1d(eV, eD, p, q, r, upto, min_points):
    """K and G (with stderrs) from the start of one test; see :func:`initial_moduli`."""
    ok = np.isfinite(eV) & np.isfinite(eD) & np.isfinite(p) & np.isfinite(q) & np.isfinite(r)
    eV, eD, p, q, r = eV[ok], eD[ok], p[ok], q[ok], r[ok]
    nan4 = (np.nan,) * 4
    if eV.size < min_points:
        return nan4
    lam = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(eV), np.diff(eD)))])
    dr = r - r[0]
    top = np.nanmax(dr)
    if top > 0.05:  # a deviatoric loading: the window ends at upto of the peak ratio
        n = int(np.argmax(dr >= upto * top))
    else:  # (nearly) isotropic loading: at upto of the pressure change
        dp = np.abs(p - p[0])
        n = int(np.argmax(dp >= upto * dp.max())) if dp.max() > 0 else 0
    n = max(n, min_points)
    lam = lam[:n]
    if not np.ptp(lam) > 0:
        return nan4
    out = []
    for stress, strain in ((p, eV), (q, eD)):
        ds_, sds = _poly_slope(lam, stress[:n])
        de_, sde = _poly_slope(lam, strain[:n])
        if np.max(np.abs(strain[:n] - strain[0])) < 1e-3 * lam[-1]:  # strain does not move
            out += [np.nan, np.nan]
            continue
        m = ds_ / de_
        out += [
            m,
            abs(m) * np.hypot(sds / ds_ if ds_ else 0.0, (sde if np.isfinite(sde) else 0.0) / de_),
        ]
    K, sK, G2, sG2 = out
    return K, sK, 0.5 * G2, 0.5 * sG2


def fixed_axes_deviator(ds: xr.Dataset) -> xr.DataArray:
    """``s1 - s3`` measured along fixed axes: the major and minor principal directions of the
    time-averaged stress of each test.

    Unlike the difference of the eigenvalues, which noise biases upwards where the true
    deviator is small (at the isotropic start of a test), this is linear in the stress and so
    unbiased; it equals ``s1 - s3`` when the principal axes do not rotate.
    """
    sig = ds["stress"].transpose(..., TIME, "i", "j")
    a = sig.values
    mean = np.nanmean(a, axis=-3)
    w, v = np.linalg.eigh(0.5 * (mean + np.swapaxes(mean, -1, -2)))
    n1, n3 = v[..., :, -1], v[..., :, 0]
    q = np.einsum("...i,...tij,...j->...t", n1, a, n1) - np.einsum(
        "...i,...tij,...j->...t", n3, a, n3
    )
    dims = [d for d in sig.dims if d not in ("i", "j")]
    coords = {k: c for k, c in sig.coords.items() if set(c.dims) <= set(dims)}
    return xr.DataArray(
        q,
        dims=dims,
        coords=coords,
        attrs={"units": sig.attrs.get("units", ""), "long_name": "s1 - s3 on fixed axes"},
    )


def initial_moduli(ds: xr.Dataset, upto: float = 0.3, min_points: int = 6) -> xr.Dataset:
    """Bulk and shear moduli from the initial response of each test.

    At an isotropic initial state the volumetric and deviatoric responses decouple (by
    symmetry), so ``K = dp/de_V`` and ``G = (1/2) d(s1 - s3)/d(e1 - e3)`` at the start of
    loading, whatever the strain path (for isotropic elasticity ``s1 - s3 = 2 G (e1 - e3)``).
    Each of ``p``, ``e_V``, ``s1 - s3`` and ``e_D`` is fitted (lmfit, cubic polynomial) against
    the strain-path length ``lambda = int sqrt(de_V^2 + de_D^2)`` over the start of the test,
    and the moduli are ratios of the initial slopes (so a path along which ``e_V`` turns
    from contraction to dilation is handled). The window ends where the stress ratio first
    reaches ``upto`` of its peak (or, in a nearly isotropic test, where the pressure has
    changed by ``upto`` of its total change), with at least ``min_points`` samples; tests
    along which ``e_V`` (or ``e_D``) does not change give NaN for ``K`` (or ``G``).

    When the ``stress`` tensor is present, ``s1 - s3`` is taken along fixed axes
    (:func:`fixed_axes_deviator`), which noise does not bias at the isotropic start.

    Units: those of the stress (Pa, or N/m in 2D). Returns ``bulk_modulus``,
    ``shear_modulus`` and their ``*_stderr`` (from the polynomial fits). The estimate needs a
    well-sampled start of the test (tens of samples before the stress ratio reaches
    ``upto`` of its peak); moduli from small-strain probes are better when available.
    """
    require(
        ds,
        ["volumetric_strain", "deviatoric_strain", "pressure", "deviatoric_stress"],
        purpose="initial moduli",
    )
    r = stress_ratio(ds)
    q = fixed_axes_deviator(ds) if "stress" in ds.data_vars else ds["deviatoric_stress"]
    args = [ds["volumetric_strain"], ds["deviatoric_strain"], ds["pressure"], q, r]
    args = list(xr.broadcast(*args))
    f = np.vectorize(
        lambda *a: _initial_moduli_1d(*a, upto, min_points),
        signature="(n),(n),(n),(n),(n)->(),(),(),()",
    )
    K, sK, G, sG = xr.apply_ufunc(
        lambda *a: tuple(np.asarray(v) for v in f(*a)),
        *args,
        input_core_dims=[[TIME]] * 5,
        output_core_dims=[[], [], [], []],
    )
    u = ds["pressure"].attrs.get("units", "")
    for v, ln in (
        (K, "bulk modulus"),
        (sK, "standard error of the bulk modulus"),
        (G, "shear modulus"),
        (sG, "standard error of the shear modulus"),
    ):
        v.attrs = {"units": u, "long_name": f"{ln} from the initial slope"}
    return xr.Dataset(
        {
            "bulk_modulus": K,
            "bulk_modulus_stderr": sK,
            "shear_modulus": G,
            "shear_modulus_stderr": sG,
        }
    )


def prepare(ds: xr.Dataset) -> xr.Dataset:
    """Normalise a contract-2 dataset for the extraction functions.

    * A campaign's positional ``record`` dim is read as ``time`` (its ``time`` variable
      becomes ``run_time``).
    * Sweep dims named like contract-2 time series (``pressure``, ``inertial_number``,
      ``volume_fraction``: xarray cannot hold a dim and a variable of one name) are renamed
      as :data:`SWEEP_RENAMES` says (``confining_pressure``, ``imposed_inertial_number``,
      ``target_volume_fraction``).
    * ``pressure`` (``tr(sigma)/d``), ``deviatoric_stress`` (``s1 - s3``) and
      ``deviatoric_stress_fraction`` are computed from ``stress`` when missing.
    """
    if "record" in ds.dims and "time" not in ds.dims:
        # a campaign (micromacro.app.campaign) stacks runs of different lengths along a
        # positional ``record`` dim, with each run's time as a variable along it
        if "time" in ds.variables:
            ds = ds.rename_vars({"time": "run_time"})
        ds = ds.drop_vars([v for v in ("record",) if v in ds.variables])
        ds = ds.rename_dims({"record": "time"})
    for name, new in SWEEP_RENAMES.items():
        if name in ds.dims:
            if new in ds.dims:
                raise DataError(f"dataset has both dims {name!r} and {new!r}")
            ds = ds.rename({name: new})
    if "stress" not in ds.data_vars:
        return ds
    d = dimension(ds)
    sig = ds["stress"]
    add = {}
    tr = sum(sig.isel(i=k, j=k, drop=True) for k in range(d))
    if "pressure" not in ds.data_vars:
        add["pressure"] = (tr / d).assign_attrs(
            units=sig.attrs.get("units", ""), long_name="pressure tr(sigma)/d"
        )
    if "deviatoric_stress" not in ds.data_vars or "deviatoric_stress_fraction" not in ds.data_vars:
        s1, s3 = major_minor(ds)
        q = (s1 - s3).assign_attrs(units=sig.attrs.get("units", ""), long_name="s1 - s3")
        add.setdefault("deviatoric_stress", q) if "deviatoric_stress" not in ds.data_vars else None
        if "deviatoric_stress_fraction" not in ds.data_vars:
            add["deviatoric_stress_fraction"] = (q / tr).assign_attrs(
                units="1", long_name="deviatoric stress fraction (s1 - s3)/tr(sigma)"
            )
    return ds.assign(add) if add else ds


def dilatancy_angle(ds: xr.Dataset, window: int = 11, peak_window: int = 5) -> xr.DataArray:
    """Dilatancy angle at the peak of the stress ratio, in radians.

    The peak is that of :func:`peak_state` (``peak_window`` its fewest samples per smoothing
    window); for a curve without a maximum (a plateau), the last sample.

    ``sin(psi) = -(de1 + de3)/(de1 - de3)`` with ``de1, de3`` the major and minor principal
    strain increments (compression positive, so dilation gives ``psi > 0``). In 2D,
    ``de1 + de3 = de_V`` and ``de1 - de3 = de_D``, so ``sin(psi) = -de_V/de_D``, which is what
    is evaluated (the slope of ``-e_V`` against ``e_D`` by least squares over ``window``
    samples centred on the peak). In 3D the strain tensor is used when present (major and
    minor principal increments over the window); otherwise ``-de_V/de_D`` is the estimate.
    """
    require(ds, ["volumetric_strain", "deviatoric_strain"], purpose="dilatancy angle")
    idx = peak_state(ds, peak_window)["index"]
    eV, eD = ds["volumetric_strain"], ds["deviatoric_strain"]
    h = max(1, window // 2)
    use_tensor = dimension(ds) == 3 and "strain" in ds

    def one(ev, ed, i, *strain):
        i = int(i)
        if i < 0:
            return np.nan
        lo, hi = max(0, i - h), min(ev.size, i + h + 1)
        if use_tensor:
            eps = strain[0]
            d = eps[hi - 1] - eps[lo]
            w = np.linalg.eigvalsh(0.5 * (d + d.T))
            num, den = -(w[-1] + w[0]), w[-1] - w[0]
            return np.arcsin(np.clip(num / den, -1, 1)) if den > 0 else np.nan
        a, b = ed[lo:hi], -ev[lo:hi]
        ok = np.isfinite(a) & np.isfinite(b)
        if ok.sum() < 2 or np.ptp(a[ok]) == 0:
            return np.nan
        slope = np.polyfit(a[ok], b[ok], 1)[0]
        return np.arcsin(np.clip(slope, -1, 1))

    args = [eV, eD, idx]
    core = [[TIME], [TIME], []]
    if use_tensor:
        args.append(ds["strain"])
        core.append([TIME, "i", "j"])
    sig = "(n),(n),()" + (",(n,d,d)" if use_tensor else "") + "->()"
    out = xr.apply_ufunc(np.vectorize(one, signature=sig), *args, input_core_dims=core)
    out.attrs = {"units": "rad", "long_name": "dilatancy angle at the peak"}
    return out


# --------------------------------------------------------------------------- realisations
def over_seeds(da: xr.DataArray, dim: str = "seed") -> tuple[xr.DataArray, xr.DataArray]:
    """Mean over realisations and its standard error ``std/sqrt(n)`` (NaN where n < 2).

    Without a ``dim`` dimension the data are returned with a NaN standard error.
    """
    if dim not in da.dims:
        return da, xr.full_like(da, np.nan, dtype=float)
    n = da.notnull().sum(dim)
    m = da.mean(dim)
    s = (da.std(dim, ddof=1) / np.sqrt(n)).where(n >= 2)
    return m, s
