"""The anisotropy laws of the lecture, per test and across a sweep.

Stress anisotropy: ``d s_D / d e_D = beta_s (s_max - s_D)``, structural anisotropy:
``d A / d e_D = beta_F (A_max - A)``, both exponential approaches in the deviatoric strain
``e_D`` (integrated: :func:`constitutive.laws.exponential_approach`). Each test gives its
``beta`` and maximum; across a sweep they are fitted as functions of the initial volume
fraction ``nu`` and the confining pressure ``p`` by
``q = q0 (p/p0)^n_p exp(k_nu (nu - nu0))`` (:func:`constitutive.fits.fit_state_dependence`).

Which anisotropy: the lecture writes the structural law for the *stiffness* anisotropy
``A = C2 - C1`` (moduli against and perpendicular to shear, from
:func:`micromacro.moduli.anisotropy_moduli`). The element-test time series carries the
*fabric* (contact-direction) anisotropy ``anisotropy = 2 (F1 - F_d)/tr F`` over all
force-carrying contacts, and that is the variable fitted here: ``beta_F`` and ``A_max`` of a
card describe the fabric anisotropy (dimensionless), not ``C2 - C1`` (a stiffness).

Fitted range (:data:`UNTIL`): the stress law up to the peak of ``s_D`` (softening after a
dense sample's peak is another mechanism); the fabric law over the whole test (the fabric
anisotropy saturates at its critical-state value, an exponential approach to the end).
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from constitutive import extract as ex
from constitutive.fits import fit_exponential_approach, fit_state_dependence
from constitutive.fitting import FitError, FitResult

LAWS = {
    # variable: (rate name, maximum name)
    "deviatoric_stress_fraction": ("beta_s", "s_max"),
    "anisotropy": ("beta_F", "A_max"),
}
# the samples each law is fitted to by default (``until`` of :func:`fit_test`)
UNTIL = {"deviatoric_stress_fraction": "peak", "anisotropy": "all"}


def fit_test(
    test: xr.Dataset, variable: str = "deviatoric_stress_fraction", until=None, window: int = 5
) -> FitResult:
    """Fit one test's anisotropy law.

    Parameters
    ----------
    test : Dataset
        One contract-2 test (only the ``time`` dim left, besides tensor dims).
    variable : str
        ``"deviatoric_stress_fraction"`` (gives ``beta_s``, ``s_max``) or ``"anisotropy"``
        (``beta_F``, ``A_max``).
    until : None, "peak", "all" or float
        Fit the samples up to the peak of the running mean (``window`` samples) of the
        variable (the law is an approach to the peak; softening after it is another
        mechanism), all samples, or those with ``e_D`` below a value. None (default): the
        law's range in :data:`UNTIL` (``s_D`` to its peak, the fabric anisotropy all).
    """
    if variable not in LAWS:
        raise ValueError(f"variable must be one of {sorted(LAWS)}, got {variable!r}")
    until = UNTIL[variable] if until is None else until
    if isinstance(until, str) and until not in ("peak", "all"):
        raise ValueError(f"until = {until!r}: must be None, 'peak', 'all' or a strain")
    ex.require(test, [variable, "deviatoric_strain"], purpose=f"the {variable} law")
    extra = [d for d in ex.sweep_dims(test[variable]) if test.sizes[d] > 1]
    if extra:
        raise FitError(f"fit_test needs one test, got dims {extra}; select a sweep point first")
    q = np.asarray(test[variable].values, dtype=float).ravel()
    e = np.asarray(test["deviatoric_strain"].values, dtype=float).ravel()
    ok = np.isfinite(q) & np.isfinite(e)
    q, e = q[ok], e[ok]
    if until == "peak":
        sm = np.convolve(q, np.ones(window) / window, mode="same") if window > 1 else q
        n = int(np.argmax(sm)) + 1
    elif until == "all":
        n = q.size
    else:
        n = int(np.sum(e <= float(until)))
    rate, top = LAWS[variable]
    return fit_exponential_approach(e[:n], q[:n], name=f"{variable} law", symbols=(rate, top))


def fit_campaign(
    ds: xr.Dataset, variable: str = "deviatoric_stress_fraction", until=None, window: int = 5
) -> xr.Dataset:
    """Per-test anisotropy-law parameters over a whole campaign (``until`` as in
    :func:`fit_test`: by default the law's own range, :data:`UNTIL`).

    Returns a dataset over the sweep dims with the rate and the maximum (e.g. ``beta_s``,
    ``s_max``), their ``*_stderr``, the initial ``volume_fraction`` and the initial
    ``pressure`` of each test. Tests whose fit fails get NaN.
    """
    ds = ex.prepare(ds)
    ex.require(ds, [variable, "deviatoric_strain"], purpose=f"the {variable} law")
    rate, top = LAWS[variable]
    dims = ex.sweep_dims(ds[variable])
    shape = tuple(ds.sizes[d] for d in dims)
    vals = np.full((*shape, 4), np.nan)
    for idx in np.ndindex(*shape):
        try:
            r = fit_test(ds.isel(dict(zip(dims, idx, strict=True))), variable, until, window)
        except FitError:
            continue
        vals[idx] = [
            r.params[rate],
            r.stderr[rate] or np.nan,
            r.params[top],
            r.stderr[top] or np.nan,
        ]
    coords = {d: ds[d] for d in dims if d in ds.coords}
    names = [rate, f"{rate}_stderr", top, f"{top}_stderr"]
    out = xr.Dataset({n: (dims, vals[..., k]) for k, n in enumerate(names)}, coords=coords)
    for v in ("volume_fraction", "pressure"):
        if v in ds:
            out[v] = ex.initial_value(ds[v]).transpose(*dims)
    return out


def fit_state(table: xr.Dataset, name: str) -> FitResult:
    """Fit ``name`` (e.g. ``"beta_s"``) of :func:`fit_campaign`'s table against volume
    fraction and pressure, weighted by the per-test standard errors."""
    for v in (name, "volume_fraction", "pressure"):
        if v not in table:
            raise FitError(f"state dependence of {name!r}: table lacks {v!r}")
    y = table[name].values.ravel()
    s = table[f"{name}_stderr"].values.ravel() if f"{name}_stderr" in table else None
    return fit_state_dependence(
        table["volume_fraction"].values.ravel(),
        table["pressure"].values.ravel(),
        y,
        sigma=s,
        name=name,
    )
