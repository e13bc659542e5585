"""The incremental scalar model of the biaxial box (eigen-system of stress and strain).

In the eigen-system of the biaxial (or triaxial) box, the state is two stresses and two
strains (compression positive)::

    sigma_V = pressure = tr(sigma)/d        eps_V = volumetric_strain = tr(eps)
    sigma_D = deviatoric_stress = s1 - s3    eps_D = deviatoric_strain = e1 - e3

and the lecture's incremental model is::

    d sigma_V = f (E d eps_V + A d eps_D)
    d sigma_D = f (A d eps_V + B (1 - s_D/s_max) d eps_D)

``E`` is the bulk modulus (``dp/d eps_V`` at ``eps_D`` fixed), ``B`` twice the shear modulus
(``B = d(s1-s3)/d(e1-e3) = 2G`` for isotropic elasticity), ``A`` the coupling of volumetric
and deviatoric response that anisotropy brings (zero for an isotropic state). The factor
``1 - s_D/s_max``, with ``s_D = sigma_D/(d sigma_V)`` the deviatoric stress fraction, is the
continuous approach to plastic flow: under constant pressure it reproduces the anisotropy
law ``d s_D/d eps_D = beta_s (s_max - s_D)`` with ``beta_s = B/(d sigma_V s_max)``
(``saturating=False`` drops it: linear elasticity). ``f = (sigma_V/p_ref)^n`` lets the
moduli grow with pressure (``n = 0``, the default, keeps them constant).

The model is integrated along a prescribed strain path (the measured ``eps_V(t)``,
``eps_D(t)``) with classical Runge-Kutta (RK4), the strain increment of each sample interval
applied linearly (a small Numba kernel, cached).
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass

import numba
import numpy as np

from constitutive.fitting import FitError, FitResult, ParamSpec, data_and_residual_axes, fit
from contracts.atomic import save_figure_atomic


@dataclass(frozen=True)
class StrainPathTest:
    """One element test in the eigen-system: strain path and measured stresses.

    Arrays of equal length (samples in time), compression positive. Units: strains 1,
    stresses Pa (N/m in 2D).
    """

    eps_V: np.ndarray
    eps_D: np.ndarray
    sigma_V: np.ndarray
    sigma_D: np.ndarray
    name: str = ""

    def __post_init__(self):
        arrs = [
            np.asarray(getattr(self, k), dtype=float)
            for k in ("eps_V", "eps_D", "sigma_V", "sigma_D")
        ]
        n = arrs[0].size
        for k, a in zip(("eps_V", "eps_D", "sigma_V", "sigma_D"), arrs, strict=True):
            if a.ndim != 1 or a.size != n:
                raise FitError(
                    f"test {self.name!r}: {k} must be 1-D of length {n}, got shape {a.shape}"
                )
            if not np.all(np.isfinite(a)):
                raise FitError(f"test {self.name!r}: {k} has non-finite values")
            object.__setattr__(self, k, a)
        if n < 3:
            raise FitError(f"test {self.name!r}: need >= 3 samples, got {n}")

    @classmethod
    def from_dataset(cls, ds, name: str = "") -> StrainPathTest:
        """From one contract-2 test (only the ``time`` dim left); NaN samples are dropped."""
        from constitutive.extract import require

        keys = ("volumetric_strain", "deviatoric_strain", "pressure", "deviatoric_stress")
        require(ds, keys, purpose="the incremental model")
        a = [np.asarray(ds[k].values, dtype=float).ravel() for k in keys]
        ok = np.all([np.isfinite(x) for x in a], axis=0)
        return cls(*(x[ok] for x in a), name=name)


def integrate(
    eps_V, eps_D, sigma_V0, sigma_D0, E, A, B, s_max=np.inf, n=0.0, p_ref=1.0, dim=2, substeps=1
):
    """Stresses along a strain path from the incremental model (RK4).

    Parameters
    ----------
    eps_V, eps_D : array_like
        Strain path (samples), compression positive.
    sigma_V0, sigma_D0 : float
        Initial pressure and deviatoric stress.
    E, A, B : float
        Incremental moduli (stress units).
    s_max : float
        Maximal deviatoric stress fraction (``inf``: no saturation).
    n, p_ref : float
        Pressure exponent of the moduli and its reference pressure.
    dim : int
        2 or 3 (enters ``s_D = sigma_D/(dim sigma_V)``).
    substeps : int
        RK4 steps per sample interval.

    Returns
    -------
    (sigma_V, sigma_D) : ndarray
    """
    eV = np.ascontiguousarray(eps_V, dtype=float)
    eD = np.ascontiguousarray(eps_D, dtype=float)
    inv_smax = 0.0 if not np.isfinite(s_max) else 1.0 / s_max
    return _integrate_kernel(
        eV,
        eD,
        float(sigma_V0),
        float(sigma_D0),
        float(E),
        float(A),
        float(B),
        inv_smax,
        float(n),
        float(p_ref),
        1.0 / dim,
        int(substeps),
    )


@numba.njit(cache=True)
def _rate(v, d, dv, dd, E, A, B, inv_smax, n, p_ref, inv_d):
    if v <= 0.0:  # loss of confinement: no stiffness
        return 0.0, 0.0
    f = (v / p_ref) ** n if n != 0.0 else 1.0
    sat = 1.0 - d * inv_d / v * inv_smax
    return f * (E * dv + A * dd), f * (A * dv + B * sat * dd)


@numba.njit(cache=True)
def _integrate_kernel(eV, eD, sV, sD, E, A, B, inv_smax, n, p_ref, inv_d, substeps):
    out_V = np.empty(eV.size)
    out_D = np.empty(eV.size)
    out_V[0], out_D[0] = sV, sD
    c = (E, A, B, inv_smax, n, p_ref, inv_d)
    bound = 1e3 * max(abs(sV), abs(sD), 1.0)
    for k in range(1, eV.size):
        dv = (eV[k] - eV[k - 1]) / substeps
        dd = (eD[k] - eD[k - 1]) / substeps
        for _ in range(substeps):
            a1v, a1d = _rate(sV, sD, dv, dd, *c)
            a2v, a2d = _rate(sV + 0.5 * a1v, sD + 0.5 * a1d, dv, dd, *c)
            a3v, a3d = _rate(sV + 0.5 * a2v, sD + 0.5 * a2d, dv, dd, *c)
            a4v, a4d = _rate(sV + a3v, sD + a3d, dv, dd, *c)
            nV = sV + (a1v + 2.0 * a2v + 2.0 * a3v + a4v) / 6.0
            nD = sD + (a1d + 2.0 * a2d + 2.0 * a3d + a4d) / 6.0
            if np.isfinite(nV) and np.isfinite(nD) and abs(nV) < bound and abs(nD) < bound:
                sV, sD = nV, nD  # else: a run-away parameter set; the state freezes
        out_V[k], out_D[k] = sV, sD
    return out_V, out_D


class IncrementalFit(FitResult):
    """Fit of the incremental model; ``predict`` integrates it along a new strain path."""

    tests: list[StrainPathTest]
    dim: int

    def predict(self, test_or_eps_V, eps_D=None, sigma_V0=None, sigma_D0=None, substeps=1):
        """Stresses along a strain path (a :class:`StrainPathTest`, starting from its first
        sample, or from the fitted initial state if it is one of the fitted tests; or the
        arrays and initial values)."""
        if isinstance(test_or_eps_V, StrainPathTest):
            t = test_or_eps_V
            eV, eD, v0, d0 = t.eps_V, t.eps_D, t.sigma_V[0], t.sigma_D[0]
            for k, u in enumerate(self.tests):  # a fitted test starts from its fitted state
                if u is t and f"sigma_V0_{k}" in self.params:
                    v0, d0 = self.params[f"sigma_V0_{k}"], self.params[f"sigma_D0_{k}"]
        else:
            eV, eD, v0, d0 = test_or_eps_V, eps_D, sigma_V0, sigma_D0
        p = self.params
        return integrate(
            eV,
            eD,
            v0,
            d0,
            p["E"],
            p["A"],
            p["B"],
            p.get("s_max", np.inf),
            p.get("n", 0.0),
            p.get("p_ref", 1.0),
            self.dim,
            substeps,
        )

    def plot(self, path=None, title=None, extra: list[StrainPathTest] | None = None, *, ax=None):
        """Data and model, residuals below, for each fitted test.

        ``sigma_V`` and ``sigma_D`` are drawn against the strain distance from the start;
        ``extra`` tests (held out) are drawn dashed.

        Parameters
        ----------
        path : path-like, optional
            Write a PNG there (a figure made here is then closed).
        title : str, optional
        extra : list of StrainPathTest, optional
        ax : matplotlib.axes.Axes or (Axes, Axes), optional
            Draw on these: one Axes gets data and model only, a pair (data, residuals)
            gets both. Default: a new figure with both panels.

        Returns
        -------
        matplotlib.figure.Figure
        """
        import matplotlib.pyplot as plt

        fig, ax, axr, made = data_and_residual_axes(ax)
        colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        items = [(t, False) for t in self.tests] + [(t, True) for t in (extra or [])]
        for k, (t, held) in enumerate(items):
            c = colors[k % len(colors)]
            mV, mD = self.predict(t)
            x = np.hypot(t.eps_V - t.eps_V[0], t.eps_D - t.eps_D[0])
            ls = "--" if held else "-"
            tag = f"{t.name or k}" + (" (held out)" if held else "")
            ax.plot(x, t.sigma_V, ".", color=c, ms=2, alpha=0.5)
            ax.plot(x, t.sigma_D, "x", color=c, ms=2, alpha=0.5)
            ax.plot(x, mV, ls, color=c, label=f"{tag}: sigma_V")
            ax.plot(x, mD, ls, color=c, lw=2.5, alpha=0.6, label=f"{tag}: sigma_D")
            if axr is not None:
                axr.plot(x, t.sigma_V - mV, ".", color=c, ms=2)
                axr.plot(x, t.sigma_D - mD, "x", color=c, ms=2)
        xlabel = "strain from the start, sqrt(e_V^2 + e_D^2)"
        ax.set_ylabel("stress")
        if axr is not None:
            axr.axhline(0, color="k", lw=0.8)
            axr.set_ylabel("residual")
            axr.set_xlabel(xlabel)
        else:
            ax.set_xlabel(xlabel)
        ax.legend(fontsize=6)
        ax.set_title(title or f"incremental model: {self.formula}", fontsize=8, wrap=True)
        if path is not None:
            save_figure_atomic(fig, path, dpi=110)
            if made:
                plt.close(fig)
        return fig


def fit_incremental(
    tests: list[StrainPathTest],
    dim: int = 2,
    saturating: bool = True,
    pressure_exponent: bool = False,
    p_ref: float | None = None,
    max_nfev: int = 4000,
    fit_initial: bool = True,
) -> IncrementalFit:
    """Fit ``E, A, B`` (and ``s_max``, ``n``) to several tests at once.

    The model is integrated from each test's measured initial stresses along its measured
    strain path; the residuals of ``sigma_V`` and ``sigma_D`` of all tests are minimised
    together (unweighted, both are stresses). Tests should span different strain paths (for
    instance an isotropic compression, ``eps_D = 0``, and a deviatoric test, ``eps_V = 0``),
    or ``E``, ``A`` and ``B`` are not separately identifiable.

    Parameters
    ----------
    tests : list of StrainPathTest
    dim : int
        2 or 3.
    saturating : bool
        Fit ``s_max`` (else linear model, ``s_max = inf``).
    pressure_exponent : bool
        Fit ``n`` in ``f = (sigma_V/p_ref)^n`` (else ``n = 0``).
    p_ref : float, optional
        Reference pressure (default: mean initial pressure of the tests).
    max_nfev : int
        Cap on model integrations.
    fit_initial : bool
        Fit each test's initial ``sigma_V``, ``sigma_D`` too (``sigma_V0_k``, ``sigma_D0_k``;
        else the first samples are taken, whose noise then biases the moduli).
    """
    if dim not in (2, 3):
        raise FitError(f"dim must be 2 or 3, got {dim!r}")
    tests = list(tests)
    if not tests:
        raise FitError("incremental model: no tests given")
    if p_ref is None:
        p_ref = float(np.mean([t.sigma_V[0] for t in tests]))
    y = np.concatenate([np.concatenate([t.sigma_V, t.sigma_D]) for t in tests])
    names = ["sample", "E", "A", "B"] + (["s_max"] if saturating else []) + ["n", "p_ref"]
    starts = [f"{w}_{k}" for k in range(len(tests)) for w in ("sigma_V0", "sigma_D0")]
    names += starts

    def model(sample, **p):
        out = []
        for k, t in enumerate(tests):
            v, d = integrate(
                t.eps_V,
                t.eps_D,
                p[f"sigma_V0_{k}"],
                p[f"sigma_D0_{k}"],
                p["E"],
                p["A"],
                p["B"],
                p.get("s_max", np.inf),
                p["n"],
                p["p_ref"],
                dim,
            )
            out += [v, d]
        return np.concatenate(out)

    model.__signature__ = inspect.Signature(
        [inspect.Parameter(k, inspect.Parameter.POSITIONAL_OR_KEYWORD) for k in names]
    )
    # start values: secant slopes
    slopes = _start_moduli(tests)
    params = {
        "E": ParamSpec(slopes[0], min=0.0),
        "A": ParamSpec(0.0),
        "B": ParamSpec(slopes[1], min=0.0),
        "n": ParamSpec(0.0, min=-1.0, max=3.0, vary=pressure_exponent),
        "p_ref": ParamSpec(p_ref, vary=False),
    }
    for k, t in enumerate(tests):  # initial stresses: fitted, not taken from one noisy sample
        m = min(5, t.sigma_V.size)
        tol = 0.05 * float(np.max(np.abs(t.sigma_V)))  # the start is known to within noise
        v0, d0 = float(np.mean(t.sigma_V[:m])), float(np.mean(t.sigma_D[:m]))
        params[f"sigma_V0_{k}"] = ParamSpec(v0, v0 - tol, v0 + tol, vary=fit_initial)
        params[f"sigma_D0_{k}"] = ParamSpec(d0, d0 - tol, d0 + tol, vary=fit_initial)
        if not fit_initial:
            params[f"sigma_V0_{k}"].value = float(t.sigma_V[0])
            params[f"sigma_D0_{k}"].value = float(t.sigma_D[0])
    if saturating:
        smax = max(float(np.max(t.sigma_D / (dim * t.sigma_V))) for t in tests)
        params["s_max"] = ParamSpec(max(1.2 * smax, 1e-3), min=1e-3, max=1.0)
    formula = (
        "dsigma_V = f (E de_V + A de_D), dsigma_D = f (A de_V + B"
        + (" (1 - s_D/s_max)" if saturating else "")
        + " de_D)"
        + (", f = (sigma_V/p_ref)^n" if pressure_exponent else "")
    )
    res = fit(
        "incremental model",
        formula,
        model,
        {"sample": np.arange(y.size, dtype=float)},
        y,
        {k: params[k] for k in names[1:]},
        max_nfev=max_nfev,
    )
    out = IncrementalFit(**{f: getattr(res, f) for f in res.__dataclass_fields__})
    out.tests = tests
    out.dim = dim
    return out


def _start_moduli(tests):
    """Rough E and B from least squares of the stress increments on the strain increments."""
    dV = np.concatenate([np.diff(t.sigma_V) for t in tests])
    dD = np.concatenate([np.diff(t.sigma_D) for t in tests])
    eV = np.concatenate([np.diff(t.eps_V) for t in tests])
    eD = np.concatenate([np.diff(t.eps_D) for t in tests])
    M = np.column_stack([eV, eD])
    E, _ = np.linalg.lstsq(M, dV, rcond=None)[0] if np.any(M) else (1.0, 0.0)
    _, B = np.linalg.lstsq(M, dD, rcond=None)[0] if np.any(M) else (0.0, 1.0)
    return max(float(E), 1e-6), max(float(B), 1e-6)


def relative_error(test: StrainPathTest, prediction) -> float:
    """RMS of the prediction error of (sigma_V, sigma_D) over the RMS of the stresses."""
    v, d = prediction
    err = np.concatenate([test.sigma_V - v, test.sigma_D - d])
    ref = np.concatenate([test.sigma_V, test.sigma_D])
    return float(np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(ref**2)))
