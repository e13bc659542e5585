"""The peak of an element test's loading curve: the one rule behind the ``*_peak`` attrs of a
contract-2 time series (``dem.protocols``) and behind ``constitutive.extract.peak``.

The largest raw sample is no peak: after softening, noise can exceed the first maximum, and
where the output is coarse the value depends on the output interval. The rule here smooths
over a window in strain (not in samples), takes the first prominent maximum in the top 20 % of
the smoothed range, and falls back to the plateau of an exponential approach for monotone
hardening (see :func:`peak_of_curve`).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

#: full width of the peak's smoothing window in deviatoric strain (see :func:`peak_of_curve`)
PEAK_STRAIN_WINDOW = 0.01


def smooth_in_strain(strain, y, window=0.01, min_samples=5):
    """Local linear smoothing of ``y`` against the strain path, over a window in strain.

    The abscissa is the strain path length ``lam = sum |d strain|`` over the samples where
    both are finite (the strain itself, from its first value, in a monotonic test). At each
    sample ``y`` is fitted by a straight line in ``lam`` with tricube weights
    ``(1 - (|d lam|/h)^3)^3`` over ``|d lam| < h = window/2``; where fewer than
    ``min_samples`` samples fall inside (output coarser than the window) ``h`` is widened
    there to take ``min_samples``. Two robustness iterations follow (LOWESS, Cleveland
    1979): each sample is weighted by ``(1 - (r/6s)^2)^2`` of its residual ``r``, ``s`` the
    median ``|r|`` (at least 1 % of the range of ``y``), so that a single outlying sample
    does not move the curve. The window is a strain, not a number of samples, so the
    smoothed curve does not depend on the output interval. Units: those of ``strain``
    (``window``) and ``y`` (the result).

    One rule for every reader of contract 2: ``dem.protocols`` (the ``*_peak`` attrs of a
    time series) and ``constitutive.extract`` both call this function.

    Returns
    -------
    ndarray
        The smoothed ``y`` at every sample, NaN where ``strain`` or ``y`` is not finite.
    """
    x, v = np.asarray(strain, dtype=float), np.asarray(y, dtype=float)
    out = np.full(v.shape, np.nan)
    keep = np.flatnonzero(np.isfinite(x) & np.isfinite(v))
    if keep.size == 0:
        return out
    x, v = x[keep], v[keep]
    lam = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(x)))])
    n, h = lam.size, 0.5 * float(window)
    m = int(min(max(int(min_samples), 2), n))
    i = np.arange(n)
    o = np.arange(1 - m, m)  # the m nearest samples lie within m - 1 places of a sample
    j = np.clip(i[:, None] + o, 0, n - 1)
    dist = np.where(np.abs(i[:, None] + o - j) == 0, np.abs(lam[j] - lam[:, None]), np.inf)
    hh = np.maximum(h, np.partition(dist, m - 1, axis=1)[:, m - 1] * (1 + 1e-9) + 1e-300)
    b = max(
        int(np.max(i - np.searchsorted(lam, lam - hh, "left"))),
        int(np.max(np.searchsorted(lam, lam + hh, "right") - 1 - i)),
    )
    j = i[:, None] + np.arange(-b, b + 1)  # the band of samples a window can reach
    inside = (j >= 0) & (j < n)
    j = np.clip(j, 0, n - 1)
    d = lam[j] - lam[:, None]
    kern = np.where(inside, np.clip(1.0 - (np.abs(d) / hh[:, None]) ** 3, 0.0, None) ** 3, 0.0)
    vj, rob = v[j], np.ones(n)
    for _ in range(3):  # the fit, then two robustness iterations (Cleveland 1979)
        w = kern * rob[j]
        s0, s1, s2 = w.sum(1), (w * d).sum(1), (w * d * d).sum(1)
        t0, t1 = (w * vj).sum(1), (w * d * vj).sum(1)
        det = s0 * s2 - s1 * s1
        ok = det > 1e-12 * s0 * s2
        ys = np.where(ok, (s2 * t0 - s1 * t1) / np.where(ok, det, 1.0), t0 / s0)
        r = v - ys
        scale = max(float(np.median(np.abs(r))), 0.01 * float(np.ptp(v)))
        if not scale > 0:
            break
        rob = np.clip(1.0 - (r / (6.0 * scale)) ** 2, 0.0, None) ** 2
    out[keep] = ys
    return out


def peak_of_curve(strain, y, window=0.01, min_samples=5, prominence=3.0):
    """The peak of one loading curve ``y(strain)`` (e.g. ``s_D`` against ``e_D``).

    The rule:

    1. ``y`` is smoothed over a window in strain (:func:`smooth_in_strain`, full width
       ``window``, at least ``min_samples`` samples).
    2. The noise ``sigma`` is ``1.4826 MAD`` of the residual ``y - smoothed``.
    3. The peak is the first local maximum of the smoothed curve whose fall after it, before
       the curve rises above it again (or to the end of the test), exceeds
       ``prominence * sigma`` and 1 % of the smoothed curve's range, and which lies in the
       top 20 % of that range: ``kind = "maximum"``, the value the smoothed one there.
       Later maxima, even higher ones (noise after softening, a re-hardening), are not the
       peak; a shoulder during hardening (a smaller fall) and a transient maximum early in
       the rise (below 80 % of the range) are not one either.
    4. Without such a maximum (monotone hardening, or a maximum only at the end of the test)
       the peak is the ``q_max`` of the exponential approach
       ``y = q_max - (q_max - q_0) exp(-beta lam)`` fitted to the whole curve by least
       squares (``kind = "plateau"``, index the last sample); if the curve does not bend over
       within the test (best ``beta`` at ``1/lam_end``, the lowest tried) the largest
       smoothed value (``kind = "end"``).

    One rule for every reader of contract 2: ``dem.protocols`` (the ``*_peak`` attrs of a
    time series) and ``constitutive.extract`` both call this function.

    Parameters
    ----------
    strain, y : array_like, one test
        The loading variable (deviatoric strain ``e_D``, compression positive) and the curve
        (stress ratio); samples where either is not finite are skipped.
    window : float
        Full width of the smoothing window, in the units of ``strain``.
    min_samples : int
        Fewest samples in a window (it is widened where the output is coarser).
    prominence : float
        Prominence a maximum needs, in units of the noise ``sigma``.

    Returns
    -------
    (value, index, kind) : (float, int, str)
        ``index`` into the given arrays; ``(nan, -1, "none")`` with fewer than 3 finite
        samples.
    """
    x, v = np.asarray(strain, dtype=float), np.asarray(y, dtype=float)
    keep = np.flatnonzero(np.isfinite(x) & np.isfinite(v))
    if keep.size < 3:
        return float("nan"), -1, "none"
    ys = smooth_in_strain(x[keep], v[keep], window, min_samples)
    v = v[keep]
    r = v - ys
    sigma = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    thr = max(prominence * sigma, 0.01 * float(np.ptp(ys)))
    floor = float(np.min(ys)) + 0.8 * float(np.ptp(ys))  # no transient of the initial rise
    n = ys.size
    for k in range(1, n - 1):
        if not (ys[k] > ys[k - 1] and ys[k] >= ys[k + 1]) or ys[k] < floor:
            continue
        higher = np.flatnonzero(ys[k + 1 :] > ys[k])
        end = k + 1 + (int(higher[0]) if higher.size else n - k - 1)
        if ys[k] - np.min(ys[k:end]) > thr:
            return float(ys[k]), int(keep[k]), "maximum"
    lam = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(x[keep])))])

    def fit(logb):  # y = c0 + c1 exp(-beta lam): linear in c for a given beta
        A = np.stack([np.ones_like(lam), np.exp(-np.exp(logb) * lam)], axis=1)
        c = np.linalg.lstsq(A, v, rcond=None)[0]
        return float(np.sum((A @ c - v) ** 2)), float(c[0])

    if lam[-1] > 0:
        grid = np.log(np.geomspace(1.0, 1e4, 81) / lam[-1])
        j = int(np.argmin([fit(g)[0] for g in grid]))
        if j > 0:
            lo, hi = grid[j - 1], grid[min(j + 1, grid.size - 1)]
            best = minimize_scalar(lambda g: fit(g)[0], bounds=(lo, hi), method="bounded")
            return fit(best.x)[1], int(keep[-1]), "plateau"
    k = int(np.argmax(ys))
    return float(ys[k]), int(keep[k]), "end"
