"""One result type for every fit: parameters, standard errors, correlations and a plot.

All fits in :mod:`constitutive` are weighted non-linear least squares done by ``lmfit``. The
standard errors are lmfit's (the covariance from the Jacobian at the optimum, scaled by the
reduced chi-square, so they stay meaningful when the data's uncertainties are only known up
to a factor, or not at all).

Every parameter is bounded by its law's validity (:class:`ParamSpec` ``min``/``max``, or an
expression such as ``mu_2 = mu_s + dmu`` with ``dmu >= 0``), and :meth:`FitResult.assess`
judges each fitted parameter: no standard error, a relative standard error above 1, a free
parameter at (within one standard error of) a bound, a reduced chi-square too large for the
data's stated noise (:data:`CHI2_P`), a fit that did not converge. The flags go into the
material card's entries.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import lmfit
import numpy as np
from scipy import stats

from contracts.atomic import save_figure_atomic

#: a fit whose data have a stated noise (``sigma``, absolute) is flagged when its chi-square
#: exceeds the (1 - CHI2_P) quantile of the chi-square distribution of its degrees of freedom:
#: residuals that large arise by chance with probability below 0.1 % if the noise is as stated
CHI2_P = 1e-3


class FitError(ValueError):
    """A fit cannot be done on the data given (too few points, bad values, no convergence)."""


@dataclass
class ParamSpec:
    """Start value and bounds of one fit parameter (``vary=False`` fixes it).

    ``expr`` makes it a function of the others (lmfit expression, e.g. ``"mu_s + dmu"``): not
    free, its standard error propagated from theirs.
    """

    value: float
    min: float = -np.inf
    max: float = np.inf
    vary: bool = True
    expr: str | None = None


@dataclass
class FitResult:
    """The outcome of one fit.

    Attributes
    ----------
    name : str
        Which law was fitted (``"mu(I)"``, ``"mohr-coulomb"``, ...).
    formula : str
        The model as a formula, for reports and plots.
    params : dict
        Best-fit values of all parameters (fixed ones included).
    stderr : dict
        One-sigma standard errors (``None`` for fixed parameters or when lmfit could not
        estimate the covariance).
    correl : dict
        ``correl[a][b]`` is the correlation coefficient of the estimates of ``a`` and ``b``.
    x : dict of ndarray
        The independent variables of the data.
    y, sigma : ndarray
        The data and their one-sigma uncertainties (``None``: unweighted).
    """

    name: str
    formula: str
    func: Callable[..., Any]
    params: dict[str, float]
    stderr: dict[str, float | None]
    correl: dict[str, dict[str, float]]
    x: dict[str, np.ndarray]
    y: np.ndarray
    sigma: np.ndarray | None
    chisqr: float
    redchi: float
    success: bool
    message: str
    labels: dict[str, str] = field(default_factory=dict)
    fixed: dict[str, float] = field(default_factory=dict)
    lmfit_result: Any = field(default=None, repr=False)
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    noise_known: bool = False
    dropped: int = 0
    starts: dict[str, float] = field(default_factory=dict)

    def __repr__(self) -> str:
        """A few lines: the law, the data size and goodness of fit, the parameters with their
        standard errors (the data arrays are left out)."""
        state = "success" if self.success else f"FAILED: {self.message}"
        lines = [
            f"FitResult {self.name}: {self.formula}",
            f"  {self.ndata} points, reduced chi2 = {self.redchi:.3g}, {state}",
        ]
        for k, v in self.params.items():
            if k in self.fixed:
                lines.append(f"  {k} = {v:.4g} (fixed)")
            else:
                e = self.stderr.get(k)
                lines.append(f"  {k} = {v:.4g}" + ("" if e is None else f" +- {e:.2g}"))
        return "\n".join(lines)

    # ------------------------------------------------------------------ evaluation
    def __call__(self, **x) -> np.ndarray:
        """The fitted model at independent variables ``x`` (defaults: the data's)."""
        args = {**self.x, **{k: np.asarray(v, dtype=float) for k, v in x.items()}}
        return np.asarray(self.func(**args, **self.params), dtype=float)

    def uncertainty(self, sigma: float = 1.0, **x) -> np.ndarray:
        """One-sigma (times ``sigma``) uncertainty of the model prediction at ``x``.

        Propagates the full parameter covariance (lmfit ``eval_uncertainty``).
        """
        args = {**self.x, **{k: np.asarray(v, dtype=float) for k, v in x.items()}}
        res = self.lmfit_result
        if res is None or res.covar is None:
            return np.full(np.broadcast(*args.values()).shape, np.nan)
        return np.asarray(res.eval_uncertainty(sigma=sigma, **args), dtype=float)

    @property
    def ndata(self) -> int:
        return int(self.y.size)

    @property
    def residual(self) -> np.ndarray:
        """Data minus model (not weighted)."""
        return self.y - self()

    def value(self, name: str) -> float:
        return float(self.params[name])

    def error(self, name: str) -> float | None:
        s = self.stderr.get(name)
        return None if s is None or not math.isfinite(s) else float(s)

    @property
    def nfree(self) -> int:
        """Number of free parameters."""
        return len(self.bounds)

    def chi2_threshold(self) -> float | None:
        """Largest acceptable reduced chi-square (None: noise unknown or no degree of freedom)."""
        dof = self.ndata - self.nfree
        if not self.noise_known or dof < 1:
            return None
        return float(stats.chi2.isf(CHI2_P, dof) / dof)

    def fit_flags(self) -> dict[str, str]:
        """Flags of the whole fit: convergence, reduced chi-square, free parameters at bounds."""
        flags = {}
        if not self.success:
            flags["did_not_converge"] = f"{self.name}: {self.message}"
        thr = self.chi2_threshold()
        if thr is not None and self.redchi > thr:
            flags["reduced_chi_square"] = (
                f"{self.name}: reduced chi-square {self.redchi:.4g} > {thr:.3g} (its "
                f"{1 - CHI2_P:.1%} quantile for {self.ndata - self.nfree} degrees of freedom "
                "and the stated noise)"
            )
        at = []
        for q, (lo, hi) in self.bounds.items():
            v, s = self.params[q], self.error(q) or 0.0
            scale = max(abs(v), abs(self.starts.get(q, 0.0)), 1e-300)
            for b in (lo, hi):
                if np.isfinite(b) and abs(v - b) <= max(s, 1e-6 * max(scale, abs(b))):
                    bb = 0.0 if abs(b) < 1e-9 else b  # TINY: a bound "> 0"
                    at.append(
                        f"{q} = {v:.4g} +- {s:.2g} within one standard error of its bound {bb:.4g}"
                    )
        if at:
            flags["at_bound"] = f"{self.name}: " + "; ".join(at)
        return flags

    def assess(self, name: str) -> dict[str, Any]:
        """Quality of parameter ``name`` for a material card entry.

        Returns
        -------
        dict
            ``{"valid": bool, "flags": {code: why}, "relative_stderr", "reduced_chi_square",
            "chi_square_threshold", "noise", "dropped_rows"}``. The flags (see
            :data:`constitutive.card.BLOCKING`) are the fit's (:meth:`fit_flags`) and the
            parameter's own: ``no_stderr`` and ``relative_stderr`` (standard error > |value|;
            not for a parameter that the law lets take either sign, such as an exponent,
            for which zero is a legitimate value).
        """
        from constitutive.builder import quality

        flags = self.fit_flags()
        v, s = self.params[name], self.error(name)
        rel = None
        lo, hi = self.bounds.get(name, (0.0, np.inf))  # an expression: a positive scale
        signed = not (np.isfinite(lo) or np.isfinite(hi))
        if name not in self.fixed:
            if s is None:
                flags["no_stderr"] = f"{self.name}: no standard error for {name}"
            else:
                rel = s / abs(v) if v != 0 else float("inf")
                if rel > 1 and not signed:
                    flags["relative_stderr"] = (
                        f"{self.name}: {name} = {v:.4g} +- {s:.2g}, relative standard error "
                        f"{rel:.2g} > 1"
                    )
        thr = self.chi2_threshold()
        return quality(
            flags,
            relative_stderr=rel,
            reduced_chi_square=float(self.redchi),
            chi_square_threshold=thr,
            noise="stated (sigma)" if self.noise_known else "unknown: chi-square not tested",
            dropped_rows=int(self.dropped),
        )

    # ------------------------------------------------------------------ reporting
    def report(self) -> str:
        """A plain-text summary: formula, values +- stderr, correlations, chi-square, flags."""
        lines = [f"## {self.name}", f"model: {self.formula}"]
        thr = self.chi2_threshold()
        lines.append(
            f"data points: {self.ndata}, reduced chi-square: {self.redchi:.4g}"
            + (f" (threshold {thr:.3g})" if thr is not None else " (noise unknown: not tested)")
        )
        if self.dropped:
            lines.append(f"rows with non-finite values dropped: {self.dropped}")
        if not self.success:
            lines.append(f"WARNING: fit did not converge: {self.message}")
        flags = {**self.fit_flags()}
        for k in self.params:
            if k not in self.fixed:
                flags.update({c: w for c, w in self.assess(k)["flags"].items() if c not in flags})
        for c, w in flags.items():
            lines.append(f"FLAG {c}: {w}")
        for k, v in self.params.items():
            s = self.stderr.get(k)
            tag = " (fixed)" if k in self.fixed else ""
            err = f" +- {s:.4g}" if s is not None else ""
            lines.append(f"  {k} = {v:.6g}{err}{tag}")
        pairs = []
        for a, row in self.correl.items():
            for b, r in row.items():
                if a < b:
                    pairs.append(f"  corr({a}, {b}) = {r:+.3f}")
        if pairs:
            lines.append("correlations:")
            lines += pairs
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (no data arrays)."""
        return {
            "name": self.name,
            "formula": self.formula,
            "params": {k: float(v) for k, v in self.params.items()},
            "stderr": {k: (None if v is None else float(v)) for k, v in self.stderr.items()},
            "correl": self.correl,
            "ndata": self.ndata,
            "chisqr": float(self.chisqr),
            "redchi": float(self.redchi),
            "success": bool(self.success),
            "dropped_rows": int(self.dropped),
            "flags": self.fit_flags(),
        }

    # ------------------------------------------------------------------ plotting
    def plot(
        self,
        path=None,
        x: str | None = None,
        group: str | None = None,
        title: str | None = None,
        *,
        ax=None,
    ):
        """Draw data, model and residuals (matplotlib).

        Parameters
        ----------
        path : path-like, optional
            Write a PNG there (a figure made here is then closed).
        x : str, optional
            Independent variable on the horizontal axis (default: the first one).
        group : str, optional
            Independent variable whose distinct values are drawn as separate curves (default:
            the second one, if the data have two).
        title : str, optional
        ax : matplotlib.axes.Axes or (Axes, Axes), optional
            Draw on these: one Axes gets data and model only, a pair (data, residuals)
            gets both. Default: a new figure with both panels.

        Returns
        -------
        matplotlib.figure.Figure
        """
        import matplotlib.pyplot as plt

        names = list(self.x)
        x = x or names[0]
        if group is None and len(names) > 1:
            group = next(n for n in names if n != x)
        xv = np.broadcast_to(self.x[x], self.y.shape)
        groups = [None]
        if group is not None:
            gv = np.broadcast_to(self.x[group], self.y.shape)
            groups = list(np.unique(gv))
        fig, ax, axr, made = data_and_residual_axes(ax, sharex=True)
        colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        resid = self.residual
        for k, g in enumerate(groups):
            sel = np.ones(self.y.shape, bool) if g is None else (gv == g)
            c = colors[k % len(colors)]
            lab = None if g is None else f"{self.labels.get(group, group)} = {g:.4g}"
            err = None if self.sigma is None else np.broadcast_to(self.sigma, self.y.shape)[sel]
            many = sel.sum() > 60
            ax.errorbar(
                xv[sel],
                self.y[sel],
                yerr=None if many else err,
                fmt="." if many else "o",
                color=c,
                ms=3 if many else 5,
                alpha=0.6 if many else 1.0,
                label=lab,
            )
            xs = np.linspace(np.min(xv[sel]), np.max(xv[sel]), 200)
            if self.x[x].ndim <= 1 and all(
                np.ndim(self.x[n]) <= 1 and np.size(self.x[n]) == self.y.size for n in names
            ):
                other = {
                    n: np.full_like(xs, np.broadcast_to(self.x[n], self.y.shape)[sel][0])
                    for n in names
                    if n != x
                }
                if len(names) <= 2 and (len(names) == 1 or group is not None):
                    ax.plot(xs, self(**{x: xs}, **other), "-", color=c)
                else:
                    ax.plot(xv[sel], self()[sel], "-", color=c)
            else:
                ax.plot(xv[sel], self()[sel], "-", color=c)
            if axr is not None:
                axr.plot(xv[sel], resid[sel], ".", color=c)
        ax.set_ylabel(self.labels.get("y", "data"))
        if axr is not None:
            axr.axhline(0.0, color="k", lw=0.8)
            axr.set_ylabel("residual")
            axr.set_xlabel(self.labels.get(x, x))
        else:
            ax.set_xlabel(self.labels.get(x, x))
        pars = ", ".join(
            f"{k}={v:.3g}" + (f"±{self.stderr[k]:.2g}" if self.stderr.get(k) else "")
            for k, v in self.params.items()
            if k not in self.fixed
        )
        import textwrap

        text = title or f"{self.name}: {self.formula}\n{pars}"
        text = "\n".join(textwrap.fill(t, 90) for t in text.split("\n"))
        ax.set_title(text, fontsize=7)
        if group is not None:
            ax.legend(fontsize=7)
        if path is not None:
            save_figure_atomic(fig, path, dpi=110)
            if made:
                plt.close(fig)
        return fig


def fit(
    name: str,
    formula: str,
    func: Callable[..., Any],
    x: Mapping[str, Any],
    y,
    params: Mapping[str, ParamSpec | float],
    sigma=None,
    labels: Mapping[str, str] | None = None,
    min_points: int | None = None,
    max_nfev: int | None = None,
    noise_known: bool | None = None,
    dropped: int = 0,
) -> FitResult:
    """Weighted least-squares fit of ``y = func(**x, **params)`` with lmfit.

    Parameters
    ----------
    name, formula : str
        Name of the law and its formula (for reports).
    func : callable
        Model; its keyword arguments are the names in ``x`` and ``params``.
    x : mapping of array_like
        Independent variables (broadcastable to ``y``).
    y : array_like
        Data.
    params : mapping of ParamSpec or float
        Start values and bounds; a bare float is a free parameter without bounds.
    sigma : array_like, optional
        One-sigma uncertainty of ``y`` (weights ``1/sigma``); non-finite or non-positive
        values are an error.
    min_points : int, optional
        Minimum number of data points (default: number of free parameters + 1).
    max_nfev : int, optional
        Cap on model evaluations (a fit that hits it reports ``success = False``).
    noise_known : bool, optional
        ``sigma`` is the data's absolute noise (so the reduced chi-square is tested, see
        :data:`CHI2_P`), not only relative weights; default: ``sigma is not None``.
    dropped : int
        Rows with non-finite values the caller dropped before the fit (recorded).

    Raises
    ------
    FitError
        Non-finite data, too few points, bad sigma.
    """
    y = np.asarray(y, dtype=float).ravel()
    xs = {
        k: np.broadcast_to(np.asarray(v, dtype=float), y.shape).copy()
        if np.ndim(v)
        else np.asarray(v, dtype=float)
        for k, v in x.items()
    }
    specs = {k: (v if isinstance(v, ParamSpec) else ParamSpec(float(v))) for k, v in params.items()}
    nfree = sum(s.vary and s.expr is None for s in specs.values())
    need = nfree + 1 if min_points is None else min_points
    if y.size < need:
        raise FitError(f"{name}: {y.size} data points, need at least {need} for {nfree} parameters")
    bad = ~np.isfinite(y)
    for k, v in xs.items():
        if np.ndim(v) and not np.all(np.isfinite(v)):
            raise FitError(f"{name}: independent variable {k!r} has non-finite values")
    if bad.any():
        raise FitError(f"{name}: {int(bad.sum())} non-finite data values")
    weights = None
    if sigma is not None:
        sigma = np.broadcast_to(np.asarray(sigma, dtype=float), y.shape)
        if not np.all(np.isfinite(sigma)) or np.any(sigma <= 0):
            raise FitError(f"{name}: sigma must be finite and positive")
        weights = 1.0 / sigma
    model = lmfit.Model(func, independent_vars=list(xs))
    p = lmfit.Parameters()
    for k, s in specs.items():
        if s.expr is None:
            p.add(k, value=s.value, min=s.min, max=s.max, vary=s.vary)
    for k, s in specs.items():
        if s.expr is not None:
            p.add(k, expr=s.expr)
    try:
        res = model.fit(
            y, p, weights=weights, nan_policy="raise", scale_covar=True, max_nfev=max_nfev, **xs
        )
    except ValueError as e:  # lmfit: the model produced NaN
        raise FitError(f"{name}: the fit failed: {e}") from e
    values = {k: float(v.value) for k, v in res.params.items()}
    stderr = {
        k: (
            float(v.stderr)
            if (v.vary or v.expr) and v.stderr is not None and np.isfinite(v.stderr)
            else None
        )
        for k, v in res.params.items()
    }
    correl = {
        k: {b: float(r) for b, r in (v.correl or {}).items()}
        for k, v in res.params.items()
        if v.vary
    }
    return FitResult(
        name=name,
        formula=formula,
        func=func,
        params=values,
        stderr=stderr,
        correl=correl,
        x={k: np.asarray(v) for k, v in xs.items()},
        y=y,
        sigma=None if sigma is None else np.asarray(sigma),
        chisqr=float(res.chisqr),
        redchi=float(res.redchi),
        success=bool(res.success),
        message=str(res.message),
        labels=dict(labels or {}),
        fixed={k: s.value for k, s in specs.items() if not s.vary and s.expr is None},
        lmfit_result=res,
        bounds={k: (s.min, s.max) for k, s in specs.items() if s.vary and s.expr is None},
        noise_known=(sigma is not None) if noise_known is None else bool(noise_known),
        starts={k: float(s.value) for k, s in specs.items()},
        dropped=int(dropped),
    )


def data_and_residual_axes(ax=None, sharex=False):
    """The axes of a data-and-residual plot: ``(fig, ax, axr, made)``.

    ``ax=None`` makes a new figure with the data panel above a smaller residual panel
    (``made`` True); a pair ``(ax, axr)`` draws on the two given Axes; a single Axes draws the
    data there and no residuals (``axr`` None).
    """
    import matplotlib.pyplot as plt

    if ax is None:
        fig, (ax, axr) = plt.subplots(
            2,
            1,
            figsize=(6.4, 6.0),
            sharex=sharex,
            gridspec_kw={"height_ratios": [3, 1]},
            layout="constrained",
        )
        return fig, ax, axr, True
    if isinstance(ax, (list, tuple)):
        ax, axr = ax
        return ax.figure, ax, axr, False
    return ax.figure, ax, None, False
