"""Fits of the micro-macro laws (lmfit); each returns a :class:`~constitutive.fitting.FitResult`.

Inputs are plain arrays (one value per test or sweep point, with optional one-sigma
uncertainties ``sigma``); :mod:`constitutive.extract` gets them from contract-2 datasets.
Rows with a non-finite value (a failed or NaN-padded test) are dropped before fitting and
counted (``FitResult.dropped``); a ``sigma`` with a missing entry makes the fit unweighted.
Every parameter is bounded by its law's validity (:data:`MAXIMA` for the anisotropy laws):

=====================  ====================================================================
law                    bounds
=====================  ====================================================================
anisotropy laws        rate > 0; ``0 <= s_max < 1``; ``0 <= A_max <= 4/3`` (the fabric
                       anisotropy ``2 (F1 - F_d)/tr F`` is at most 1 in 2D, 4/3 in 3D)
Mohr-Coulomb           ``0 <= phi < pi/2``; ``c`` free (its sign is the result: a cohesion
                       that is not significantly positive is reported so by the pipeline)
cohesion law           ``c0 >= 0``
friction-angle map     ``0 <= phi_0, phi_inf <= pi/2``, ``mu_c, mu_rc > 0``, ``dphi_r >= 0``
mu(I)                  ``mu_s > 0``, ``mu_2 = mu_s + dmu`` with ``dmu > 0``, ``I_0 > 0``
moduli power laws      ``q0 > 0``
state dependence       ``q0 > 0``
=====================  ====================================================================

Stresses positive in compression, SI units (N/m in 2D), angles in radians.
"""

from __future__ import annotations

import numpy as np

from constitutive import laws
from constitutive.fitting import FitError, FitResult, ParamSpec, fit


def _arr(name, v):
    a = np.asarray(v, dtype=float).ravel()
    if a.size == 0:
        raise FitError(f"{name} is empty")
    return a


def _finite(*arrays):
    ok = np.ones(arrays[0].shape, bool)
    for a in arrays:
        if a is not None and np.ndim(a):
            ok &= np.isfinite(a)
    return ok


#: validity range of the maximum of the anisotropy laws (by the result's symbol)
MAXIMA = {"s_max": (0.0, 1.0), "A_max": (0.0, 4.0 / 3.0)}
#: smallest accepted value of a parameter that must be > 0 (lmfit bounds are closed)
TINY = 1e-12


def _dropped(ok) -> int:
    return int(np.size(ok) - np.count_nonzero(ok))


def _clean(sigma, ok):
    """Drop sigma if any is missing (unweighted fit then), else select the rows."""
    if sigma is None:
        return None
    s = np.broadcast_to(np.asarray(sigma, dtype=float).ravel(), ok.shape)[ok]
    return s if np.all(np.isfinite(s) & (s > 0)) else None


def fit_exponential_approach(
    strain,
    q,
    sigma=None,
    q0: float | None = None,
    name: str = "anisotropy",
    symbols=("beta", "q_max"),
) -> FitResult:
    """Fit ``dq/de_D = beta (q_max - q)`` in its integrated form to one test's time series.

    ``q(e_D) = q_max - (q_max - q_0) exp(-beta (e_D - e_D[0]))``.

    Parameters
    ----------
    strain : array_like
        Deviatoric strain ``e_D`` (compression positive), increasing.
    q : array_like
        Deviatoric stress fraction ``s_D`` or structural anisotropy ``A``.
    q0 : float, optional
        Fix the initial value (e.g. 0 for an isotropic start); default: fitted.
    symbols : (str, str)
        Names of the rate and the maximum in the result (``("beta_s", "s_max")``, ...).
    """
    e, y = _arr("strain", strain), _arr("q", q)
    if e.shape != y.shape:
        raise FitError(f"{name}: strain and q differ in length ({e.size} vs {y.size})")
    ok = _finite(e, y)
    e, y, sg = e[ok], y[ok], _clean(sigma, ok)
    nd = _dropped(ok)
    if e.size < 4:
        raise FitError(f"{name}: {e.size} finite samples, need at least 4")
    e = e - e[0]
    rate, top = symbols
    span = np.ptp(e)
    if not span > 0:
        raise FitError(f"{name}: deviatoric strain does not change")
    y_end = float(np.mean(y[-max(2, y.size // 10) :]))
    y_start = float(y[0]) if q0 is None else float(q0)
    # start: the strain where half of the change is reached
    half = y_start + 0.5 * (y_end - y_start)
    i = int(np.argmax((y - half) * np.sign(y_end - y_start + 1e-300) >= 0))
    beta0 = np.log(2.0) / max(e[i], span / 50)

    def model(strain, **p):
        return laws.exponential_approach(strain, p[rate], p[top], p["q_0"])

    model.__signature__ = _signature(["strain", rate, top, "q_0"])
    lo, hi = MAXIMA.get(top, (-np.inf, np.inf))
    return fit(
        name,
        f"q = {top} - ({top} - q_0) exp(-{rate} e_D)",
        model,
        {"strain": e},
        y,
        {
            rate: ParamSpec(beta0, min=TINY),
            top: ParamSpec(float(np.clip(y_end, lo, hi)) if lo < hi else y_end, min=lo, max=hi),
            "q_0": ParamSpec(y_start, vary=q0 is None),
        },
        sigma=sg,
        labels={"strain": "deviatoric strain e_D", "y": name},
        dropped=nd,
    )


def fit_mohr_coulomb(minor, major, sigma=None) -> FitResult:
    """Cohesion and friction angle from peak principal stresses at several confinements.

    Fits ``s1 = 2 c cos(phi)/(1 - sin(phi)) + s3 (1 + sin(phi))/(1 - sin(phi))``: the
    Mohr-Coulomb envelope ``tau = c + sigma tan(phi)`` tangent to the Mohr circles of the
    peak states, written in principal stresses (equivalently the s-t form
    ``(s1 - s3)/2 = c cos(phi) + (s1 + s3)/2 sin(phi)``). The minor stress ``s3`` is the
    controlled confinement and ``s1`` the measured peak, so errors are in ``s1`` only (no
    errors-in-variables bias, unlike a regression of t on s).

    Parameters
    ----------
    minor, major : array_like
        ``s3`` and ``s1`` at the peak, compression positive (Pa, or N/m in 2D).
    sigma : array_like, optional
        Uncertainty of ``s1``.

    Returns
    -------
    FitResult with ``cohesion`` (stress units) and ``friction_angle`` (rad).
    """
    s3, s1 = _arr("minor", minor), _arr("major", major)
    ok = _finite(s3, s1)
    s3, s1, sg = s3[ok], s1[ok], _clean(sigma, ok)
    nd = _dropped(ok)
    if s3.size < 3 or np.unique(s3).size < 2:
        raise FitError(f"mohr-coulomb: need >= 3 peak states at >= 2 confinements, got {s3.size}")
    slope, icpt = np.polyfit(s3, s1, 1)
    slope = max(slope, 1.0 + 1e-6)
    sphi = (slope - 1) / (slope + 1)
    phi0 = float(np.arcsin(sphi))
    c0 = float(icpt * (1 - sphi) / (2 * np.cos(phi0)))
    return fit(
        "mohr-coulomb",
        "s1 = 2c cos(phi)/(1-sin(phi)) + s3 (1+sin(phi))/(1-sin(phi))",
        laws.mohr_coulomb_major,
        {"minor": s3},
        s1,
        {
            "cohesion": ParamSpec(c0),
            "friction_angle": ParamSpec(phi0, min=0.0, max=np.pi / 2 - 1e-6),
        },
        sigma=sg,
        labels={"minor": "minor principal stress s3", "y": "major principal stress s1 at peak"},
        dropped=nd,
    )


def fit_cohesion(k1_over_k2, kc_over_k2, cohesion, sigma=None) -> FitResult:
    """Fit ``c = c0 (1 - k1/k2)/(1 + k2/kc)`` across a sweep of the adhesive contact law.

    ``c0`` is the cohesion of the limit ``k1/k2 -> 0`` and ``kc -> infinity`` (see
    :func:`constitutive.laws.cohesion_law`); units of the stress (Pa, or N/m in 2D).
    """
    k1, kc, c = (
        _arr("k1_over_k2", k1_over_k2),
        _arr("kc_over_k2", kc_over_k2),
        _arr("cohesion", cohesion),
    )
    k1, kc, c = np.broadcast_arrays(k1, kc, c)
    ok = _finite(k1, kc, c)
    k1, kc, c, sg = k1[ok], kc[ok], c[ok], _clean(sigma, ok)
    nd = _dropped(ok)
    if np.any(kc < 0) or np.any((k1 < 0) | (k1 > 1)):
        raise FitError("cohesion: need kc_over_k2 >= 0 and 0 <= k1_over_k2 <= 1")
    shape = laws.cohesion_law(k1, kc, 1.0)
    if not np.any(shape > 0):
        raise FitError("cohesion: all points have kc = 0 or k1 = k2: c0 is not identifiable")
    c_start = float(np.sum(shape * c) / np.sum(shape * shape))
    return fit(
        "cohesion",
        "c = c0 (1 - k1/k2) / (1 + k2/kc)",
        laws.cohesion_law,
        {"kc_over_k2": kc, "k1_over_k2": k1},
        c,
        {"c0": ParamSpec(c_start if c_start > 0 else 0.1 * float(np.max(np.abs(c))), min=0.0)},
        sigma=sg,
        min_points=2,
        labels={"kc_over_k2": "kc/k2", "k1_over_k2": "k1/k2", "y": "cohesion c"},
        dropped=nd,
    )


def fit_friction_saturation(mu, phi, sigma=None, name: str = "friction angle") -> FitResult:
    """Fit ``phi(mu) = phi_0 + (phi_inf - phi_0)(1 - exp(-mu/mu_c))`` (angles in rad).

    Grows with the contact friction ``mu`` and saturates at ``phi_inf`` for ``mu >> mu_c``.
    """
    m, y = _arr("mu", mu), _arr("phi", phi)
    ok = _finite(m, y)
    m, y, sg = m[ok], y[ok], _clean(sigma, ok)
    nd = _dropped(ok)
    if np.unique(m).size < 3:
        raise FitError(f"{name}: need >= 3 distinct mu values, got {np.unique(m).size}")
    order = np.argsort(m)
    lo, hi = float(y[order[0]]), float(y[order[-1]])
    return fit(
        name,
        "phi = phi_0 + (phi_inf - phi_0)(1 - exp(-mu/mu_c))",
        lambda mu, phi_0, phi_inf, mu_c: laws.saturating(mu, phi_0, phi_inf, mu_c),
        {"mu": m},
        y,
        {
            "phi_0": ParamSpec(lo, min=0.0, max=np.pi / 2),
            "phi_inf": ParamSpec(hi, min=0.0, max=np.pi / 2),
            "mu_c": ParamSpec(max(float(np.median(m)) / 2, 1e-3), min=1e-6),
        },
        sigma=sg,
        labels={"mu": "contact friction mu", "y": f"{name} (rad)"},
        dropped=nd,
    )


def fit_friction_map(mu, mu_r, phi, sigma=None, name: str = "friction-angle map") -> FitResult:
    """Fit :func:`constitutive.laws.friction_map` over a (mu, mu_r) sweep (angles in rad)."""
    m, r, y = np.broadcast_arrays(_arr("mu", mu), _arr("mu_r", mu_r), _arr("phi", phi))
    ok = _finite(m, r, y)
    m, r, y, sg = m[ok], r[ok], y[ok], _clean(sigma, ok)
    nd = _dropped(ok)
    if np.unique(m).size < 3 or np.unique(r).size < 2:
        raise FitError(f"{name}: need >= 3 distinct mu and >= 2 distinct mu_r values")
    base = fit_friction_saturation(
        m[r == r.min()], y[r == r.min()], None if sg is None else sg[r == r.min()]
    )
    top_r = float(np.max(y[r == r.max()]))
    return fit(
        name,
        "phi = phi_0 + (phi_inf + dphi_r (1 - exp(-mu_r/mu_rc)) - phi_0)(1 - exp(-mu/mu_c))",
        laws.friction_map,
        {"mu": m, "mu_r": r},
        y,
        {
            "phi_0": ParamSpec(base.params["phi_0"], min=0.0, max=np.pi / 2),
            "phi_inf": ParamSpec(base.params["phi_inf"], min=0.0, max=np.pi / 2),
            "mu_c": ParamSpec(base.params["mu_c"], min=1e-6),
            "dphi_r": ParamSpec(max(top_r - base.params["phi_inf"], 1e-3), min=0.0),
            "mu_rc": ParamSpec(
                max(float(np.median(r[r > 0])) / 2 if np.any(r > 0) else 0.1, 1e-4), min=1e-6
            ),
        },
        sigma=sg,
        labels={"mu": "contact friction mu", "mu_r": "rolling resistance mu_r", "y": "phi (rad)"},
        dropped=nd,
    )


def fit_mu_of_I(inertial_number, mu, sigma=None) -> FitResult:
    """Fit the mu(I) rheology ``mu = mu_s + (mu_2 - mu_s)/(1 + I_0/I)``.

    Bounded by the law's validity: ``mu_s > 0``, ``I_0 > 0`` and ``mu_2 = mu_s + dmu`` with
    ``dmu > 0`` (so ``mu_2 > mu_s`` always; ``dmu`` is reported with the others).

    Parameters
    ----------
    inertial_number : array_like
        Steady-state inertial numbers (> 0) of simple-shear tests.
    mu : array_like
        Steady-state stress ratios (shear over normal stress).
    """
    I, m = _arr("inertial_number", inertial_number), _arr("mu", mu)
    ok = _finite(I, m)
    I, m, sg = I[ok], m[ok], _clean(sigma, ok)
    nd = _dropped(ok)
    if np.any(I <= 0):
        raise FitError("mu(I): inertial numbers must be > 0")
    if np.unique(I).size < 4:
        raise FitError(f"mu(I): need >= 4 distinct inertial numbers, got {np.unique(I).size}")
    order = np.argsort(I)
    lo, hi = float(m[order[0]]), float(m[order[-1]])
    mu_s0 = max(lo, 1e-3)
    return fit(
        "mu(I)",
        "mu = mu_s + (mu_2 - mu_s)/(1 + I_0/I), mu_2 = mu_s + dmu",
        lambda inertial_number, mu_s, dmu, I_0, mu_2: laws.mu_of_I(
            inertial_number, mu_s, mu_s + dmu, I_0
        ),
        {"inertial_number": I},
        m,
        {
            "mu_s": ParamSpec(mu_s0, min=TINY),
            "dmu": ParamSpec(max(1.2 * hi + 1e-3 - mu_s0, 1e-3), min=TINY),
            "I_0": ParamSpec(float(np.exp(np.mean(np.log(I)))), min=TINY),
            "mu_2": ParamSpec(0.0, expr="mu_s + dmu"),
        },
        sigma=sg,
        labels={"inertial_number": "inertial number I", "y": "mu"},
        dropped=nd,
    )


def fit_power_law(
    pressure, modulus, sigma=None, p0: float | None = None, name: str = "modulus"
) -> FitResult:
    """Fit ``q = q0 (p/p0)^n`` (pressure dependence of a bulk or shear modulus).

    ``p0`` is fixed: by default the geometric mean of the pressures, which makes ``q0`` the
    modulus at the centre of the data and nearly uncorrelated with ``n``. Stress units.
    Without ``sigma`` the errors are taken as relative (``sigma = q`` up to the scale that
    the reduced chi-square sets), as fits to moduli spanning decades need.
    """
    p, q = _arr("pressure", pressure), _arr("modulus", modulus)
    ok = _finite(p, q)
    p, q, sg = p[ok], q[ok], _clean(sigma, ok)
    nd = _dropped(ok)
    known = sg is not None
    if np.any(p <= 0) or np.any(q <= 0):
        raise FitError(f"{name}: pressures and moduli must be > 0")
    if np.unique(p).size < 2:
        raise FitError(f"{name}: need >= 2 distinct pressures")
    if sg is None:  # relative errors: moduli span decades
        sg = np.abs(q)
    ref = float(np.exp(np.mean(np.log(p)))) if p0 is None else float(p0)
    n0, lq = np.polyfit(np.log(p / ref), np.log(q), 1)
    return fit(
        name,
        "q = q0 (p/p0)^n",
        laws.power_law,
        {"pressure": p},
        q,
        {
            "q0": ParamSpec(float(np.exp(lq)), min=TINY),
            "n": ParamSpec(float(n0)),
            "p0": ParamSpec(ref, vary=False),
        },
        sigma=sg,
        labels={"pressure": "pressure p", "y": name},
        noise_known=known,
        dropped=nd,
    )


def fit_state_dependence(volume_fraction, pressure, q, sigma=None, name: str = "beta") -> FitResult:
    """Fit ``q = q0 (p/p0)^n_p exp(k_nu (nu - nu0))`` across a sweep.

    The dependence of an anisotropy-law parameter (``beta_s``, ``s_max``, ``beta_F``,
    ``A_max``) on the volume fraction ``nu`` and the pressure ``p`` of each test. ``p0`` (the
    geometric mean pressure) and ``nu0`` (the mean volume fraction) are fixed references. A
    variable that does not vary in the data has its exponent fixed at 0, and so has ``k_nu``
    when the volume fraction is (almost) a function of the pressure in the data
    (``|corr(log p, nu)| > 0.99``: the two effects cannot be told apart). Without ``sigma``
    the errors are taken as relative.
    """
    nu, p, y = np.broadcast_arrays(
        _arr("volume_fraction", volume_fraction), _arr("pressure", pressure), _arr(name, q)
    )
    ok = _finite(nu, p, y)
    nu, p, y, sg = nu[ok], p[ok], y[ok], _clean(sigma, ok)
    nd = _dropped(ok)
    known = sg is not None
    if np.any(p <= 0) or np.any(y <= 0):
        raise FitError(f"{name}: pressures and values must be > 0")
    if sg is None:  # relative errors
        sg = np.abs(y)
    p0, nu0 = float(np.exp(np.mean(np.log(p)))), float(np.mean(nu))
    vary_p = np.ptp(np.log(p)) > 1e-9
    vary_nu = np.ptp(nu) > 1e-9
    if vary_p and vary_nu and abs(np.corrcoef(np.log(p), nu)[0, 1]) > 0.99:
        vary_nu = False  # nu is a function of p in these data: only the pressure exponent
    cols = (
        [np.ones_like(y)] + ([np.log(p / p0)] if vary_p else []) + ([nu - nu0] if vary_nu else [])
    )
    coef = np.linalg.lstsq(np.column_stack(cols), np.log(y), rcond=None)[0]
    n_p = float(coef[1]) if vary_p else 0.0
    k_nu = float(coef[-1]) if vary_nu else 0.0
    return fit(
        name,
        f"{name} = q0 (p/p0)^n_p exp(k_nu (nu - nu0))",
        laws.state_dependence,
        {"volume_fraction": nu, "pressure": p},
        y,
        {
            "q0": ParamSpec(float(np.exp(coef[0])), min=TINY),
            "n_p": ParamSpec(n_p, vary=bool(vary_p)),
            "k_nu": ParamSpec(k_nu, vary=bool(vary_nu)),
            "p0": ParamSpec(p0, vary=False),
            "nu0": ParamSpec(nu0, vary=False),
        },
        sigma=sg,
        labels={"volume_fraction": "volume fraction nu", "pressure": "pressure p", "y": name},
        noise_known=known,
        dropped=nd,
    )


def _signature(names):
    import inspect

    return inspect.Signature(
        [inspect.Parameter(n, inspect.Parameter.POSITIONAL_OR_KEYWORD) for n in names]
    )


__all__ = [
    "FitResult",
    "fit_cohesion",
    "fit_exponential_approach",
    "fit_friction_map",
    "fit_friction_saturation",
    "fit_mohr_coulomb",
    "fit_mu_of_I",
    "fit_power_law",
    "fit_state_dependence",
]
