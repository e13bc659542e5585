"""One result type for every fit: parameters, standard errors, correlations and a plot.

All fits in :mod:`constitutive` are weighted non-linear least squares done by ``lmfit``. The
standard errors are lmfit's (the covariance from the Jacobian at the optimum, scaled by the
reduced chi-square, so they stay meaningful when the data's uncertainties are only known up
to a factor, or not at all).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import lmfit
import numpy as np


class FitError(ValueError):
    """A fit cannot be done on the data given (too few points, bad values, no convergence)."""


@dataclass
class ParamSpec:
    """Start value and bounds of one fit parameter (``vary=False`` fixes it)."""

    value: float
    min: float = -np.inf
    max: float = np.inf
    vary: bool = True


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

    # ------------------------------------------------------------------ reporting
    def report(self) -> str:
        """A plain-text summary: formula, values +- stderr, correlations, chi-square."""
        lines = [f"## {self.name}", f"model: {self.formula}"]
        lines.append(f"data points: {self.ndata}, reduced chi-square: {self.redchi:.4g}")
        if not self.success:
            lines.append(f"WARNING: fit did not converge: {self.message}")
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
        made = ax is None
        if made:
            fig, (ax, axr) = plt.subplots(
                2,
                1,
                figsize=(6.4, 6.0),
                sharex=True,
                gridspec_kw={"height_ratios": [3, 1]},
                layout="constrained",
            )
        elif isinstance(ax, (list, tuple)):
            ax, axr = ax
            fig = ax.figure
        else:
            fig, axr = ax.figure, None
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
            fig.savefig(path, dpi=110)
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
    nfree = sum(s.vary for s in specs.values())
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
        p.add(k, value=s.value, min=s.min, max=s.max, vary=s.vary)
    try:
        res = model.fit(
            y, p, weights=weights, nan_policy="raise", scale_covar=True, max_nfev=max_nfev, **xs
        )
    except ValueError as e:  # lmfit: the model produced NaN
        raise FitError(f"{name}: the fit failed: {e}") from e
    values = {k: float(v.value) for k, v in res.params.items()}
    stderr = {
        k: (float(v.stderr) if v.vary and v.stderr is not None and np.isfinite(v.stderr) else None)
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
        fixed={k: s.value for k, s in specs.items() if not s.vary},
        lmfit_result=res,
    )
