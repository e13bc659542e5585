r"""Signal analysis of waves: power spectra of station signals and frequency-wavenumber
power of a coarse-grained field on a line of points (the lecture notes' "signal analysis":
time-FFT, frequency-space diagrams, dispersion relations).

Conventions (all functions)
---------------------------
Angular frequency :math:`\omega` [rad/s] and wavenumber :math:`k` [rad/m]. The space-time
transform of a field :math:`u(t, x)` sampled at :math:`t_m = m\,\Delta t`,
:math:`x_n = x_0 + n\,\Delta x` is

.. math::

   \hat u(\omega, k) = \sum_m \sum_n w_m\, u(t_m, x_n)\, e^{+i\omega t_m}\, e^{-i k x_n},

so that a wave travelling towards :math:`+x`, :math:`\cos(k_0 x - \omega_0 t)`, has its power
at :math:`(\omega_0, k_0)` and :math:`(-\omega_0, -k_0)`: with :math:`\omega > 0`, power at
:math:`k > 0` travels towards :math:`+x` and power at :math:`k < 0` towards :math:`-x`.
:math:`w_m` is a time window (``"hann"`` by default; ``"none"``: rectangular); the line is
taken periodic (the cell of a periodic sample) and is not windowed unless asked.

Normalisation: power spectral densities, such that the sum over all bins of
:math:`P\,\Delta\omega\,\Delta k / (2\pi)^2` (two-sided) equals the window-weighted mean
square :math:`\sum_{m,n} w_m^2 u_{mn}^2 / (N_x \sum_m w_m^2)` of the field (Parseval; with the
rectangular window, the plain mean square). Likewise the one-sided time spectrum
:func:`power_spectrum` has :math:`\sum P\,\Delta f` equal to the window-weighted mean square
of the signal (:math:`\Delta f = 1 / (N_t \Delta t)` in Hz).

:func:`line_fields` coarse-grains a contract-1 trajectory onto a line of points along the
propagation axis (averaged over the cross-section), the input of these transforms;
:func:`layer_displacement` gives the mean displacement of the particles in slabs along it
(no kernel: the displacement field of long waves). For a monochromatic source,
:func:`lock_in` reads a station's complex amplitude at the source frequency, with the
convention ``u(t) = c + Re(A exp(-i omega t))``: a wave ``U cos(k x - omega t)`` has
``A(x) = U exp(+i k x)``, so the phase of A grows by k per metre along the direction of
travel, and an evanescent field's |A| falls as ``exp(-kappa x)``.
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

WINDOWS = ("hann", "none")
AXES = ("x", "y", "z")


def _window(name: str, n: int, what: str) -> np.ndarray:
    if name not in WINDOWS:
        raise ValueError(f"{what} = {name!r}: must be one of {WINDOWS}")
    return np.hanning(n) if name == "hann" else np.ones(n)


def _spacing(coord, name: str) -> float:
    c = np.asarray(coord, float)
    if c.ndim != 1 or c.size < 2:
        raise ValueError(f"{name}: needs at least 2 equally spaced values, got shape {c.shape}")
    d = np.diff(c)
    h = float(np.mean(d))
    if not (h > 0 and np.all(np.abs(d - h) <= 1e-6 * abs(h))):
        raise ValueError(f"{name}: values must be increasing and equally spaced")
    return h


def _coord(dim: str, values, units: str, long_name: str):
    return (dim, values, {"units": units, "long_name": long_name})


def power_spectrum(signal, time, window: str = "hann", detrend: bool = True) -> xr.DataArray:
    r"""One-sided power spectral density of a station signal (the lecture notes' time-FFT).

    Parameters
    ----------
    signal : array_like, shape (nt,)
        The signal, e.g. a coarse-grained stress at one station [Pa; N/m in 2D], sampled at
        ``time``.
    time : array_like, shape (nt,)
        Equally spaced sample times [s].
    window : {"hann", "none"}
        Time window :math:`w_m` applied before the transform.
    detrend : bool
        Subtract the signal's mean first (the static pre-stress of a station).

    Returns
    -------
    xarray.DataArray
        ``power`` [signal units squared per Hz] on ``frequency`` f >= 0 [Hz] (with the
        ``angular_frequency`` :math:`\omega = 2\pi f` [rad/s] as a second coordinate):
        :math:`P(f_n) = c_n\,\Delta t\,|X_n|^2 / \sum_m w_m^2`, :math:`X_n = \sum_m w_m x_m
        e^{-2\pi i f_n t_m}`, with :math:`c_n = 2` except at f = 0 and at the Nyquist
        frequency (1). Then :math:`\sum_n P_n \Delta f = \sum_m w_m^2 x_m^2 / \sum_m w_m^2`
        (Parseval; the mean square for ``window = "none"``).
    """
    x = np.asarray(signal, float)
    if x.ndim != 1 or x.size < 4:
        raise ValueError(f"signal: needs a 1D series of at least 4 samples, got shape {x.shape}")
    t = np.asarray(time, float)
    if t.shape != x.shape:
        raise ValueError(f"time: shape {t.shape} differs from the signal's {x.shape}")
    dt = _spacing(t, "time")
    if detrend:
        x = x - x.mean()
    w = _window(window, x.size, "window")
    X = np.fft.rfft(w * x)
    p = dt * np.abs(X) ** 2 / np.sum(w**2)
    p[1:] *= 2.0
    if x.size % 2 == 0:
        p[-1] /= 2.0  # the Nyquist bin has no negative twin
    f = np.fft.rfftfreq(x.size, dt)
    return xr.DataArray(
        p,
        dims=("frequency",),
        coords={
            "frequency": _coord("frequency", f, "Hz", "frequency"),
            "angular_frequency": _coord("frequency", 2 * np.pi * f, "rad s-1", "angular frequency"),
        },
        name="power",
        attrs={
            "long_name": "one-sided power spectral density",
            "units": "(signal units)2 Hz-1",
            "window": window,
            "detrend": int(bool(detrend)),
            "normalisation": "sum(power) * df = window-weighted mean square of the signal",
        },
    )


def space_time_power(
    field, time, x, window: str = "hann", window_x: str = "none", detrend: bool = True
) -> xr.DataArray:
    r"""Frequency-wavenumber power of a field on a line of points over frames (the
    frequency-space diagram; its ridge is the dispersion relation :math:`\omega(k)`).

    Parameters
    ----------
    field : array_like, shape (nt, nx)
        The field at ``time`` (rows) and ``x`` (columns), e.g. a coarse-grained stress
        component or velocity along the propagation axis.
    time : array_like, shape (nt,)
        Equally spaced frame times [s].
    x : array_like, shape (nx,)
        Equally spaced positions along the line [m]; the line is treated as periodic.
    window, window_x : {"hann", "none"}
        Windows over time (default Hann) and over x (default none: a periodic cell).
    detrend : bool
        Subtract the time mean at every point first (the static field).

    Returns
    -------
    xarray.DataArray
        ``power`` [field units squared times s m] on ``angular_frequency`` [rad/s] and
        ``wavenumber`` [rad/m], both two-sided and increasing (zero-centred):
        :math:`P = \Delta t\,\Delta x\,|\hat u(\omega, k)|^2 / (N_x \sum_m w_m^2)` with the
        transform and the sign convention of the module text (power at :math:`\omega > 0,
        k > 0` travels towards +x). :math:`\sum P\,\Delta\omega\,\Delta k / (2\pi)^2` is the
        window-weighted mean square of the field.
    """
    u = np.asarray(field, float)
    if u.ndim != 2 or min(u.shape) < 2:
        raise ValueError(f"field: needs shape (nt, nx) with nt, nx >= 2, got {u.shape}")
    t = np.asarray(time, float)
    xs = np.asarray(x, float)
    if t.shape != (u.shape[0],):
        raise ValueError(f"time: shape {t.shape} does not match field rows {u.shape[0]}")
    if xs.shape != (u.shape[1],):
        raise ValueError(f"x: shape {xs.shape} does not match field columns {u.shape[1]}")
    dt = _spacing(t, "time")
    dx = _spacing(xs, "x")
    if detrend:
        u = u - u.mean(axis=0)
    wt = _window(window, u.shape[0], "window")
    wx = _window(window_x, u.shape[1], "window_x")
    nt, nx = u.shape
    a = np.fft.fft(u * wt[:, None] * wx[None, :], axis=1)  # e^{-i k x_n} (x from x_0)
    a = np.fft.ifft(a, axis=0) * nt  # e^{+i omega t_m}
    p = dt * dx * np.abs(a) ** 2 / (np.sum(wt**2) * np.sum(wx**2))
    omega = np.fft.fftfreq(nt, dt) * 2 * np.pi
    k = np.fft.fftfreq(nx, dx) * 2 * np.pi
    p = np.fft.fftshift(p)
    return xr.DataArray(
        p,
        dims=("angular_frequency", "wavenumber"),
        coords={
            "angular_frequency": _coord(
                "angular_frequency", np.fft.fftshift(omega), "rad s-1", "angular frequency"
            ),
            "wavenumber": _coord("wavenumber", np.fft.fftshift(k), "rad m-1", "wavenumber"),
        },
        name="power",
        attrs={
            "long_name": "frequency-wavenumber power spectral density",
            "units": "(field units)2 s m",
            "window": window,
            "window_x": window_x,
            "sign_convention": "exp(+i omega t - i k x): omega, k > 0 travels towards +x",
            "normalisation": (
                "sum(power) d_omega d_k / (2 pi)^2 = window-weighted mean square of the field"
            ),
        },
    )


def dispersion_ridge(power: xr.DataArray, direction: int = 0) -> xr.DataArray:
    r"""The dispersion relation read off a frequency-wavenumber power: at every wavenumber
    :math:`k > 0`, the angular frequency :math:`\omega > 0` of the largest power.

    Parameters
    ----------
    power : xarray.DataArray
        The output of :func:`space_time_power`.
    direction : {0, +1, -1}
        +1: waves towards +x only (power at k > 0); -1: towards -x (power at -k, reported at
        +k); 0: both (the sum of the two).

    Returns
    -------
    xarray.DataArray
        :math:`\omega(k)` [rad/s] on ``wavenumber`` k > 0 [rad/m]; the resolution is the bin
        width :math:`\Delta\omega = 2\pi / (N_t \Delta t)` (the maximum is refined by a
        parabola through the three bins around it).
    """
    if direction not in (0, 1, -1):
        raise ValueError(f"direction = {direction!r}: must be 0, +1 or -1")
    om = power["angular_frequency"].values
    k = power["wavenumber"].values
    pos_w = om > 0
    pos_k = k > 0
    p = power.values
    kp = k[pos_k]
    plus = p[:, pos_k]
    minus = np.stack([p[:, np.argmin(np.abs(k + kk))] for kk in kp], axis=1)
    sel = {1: plus, -1: minus, 0: plus + minus}[direction][pos_w]
    w = om[pos_w]
    out = np.empty(kp.size)
    for c in range(kp.size):
        m = int(np.argmax(sel[:, c]))
        out[c] = w[m]
        if 0 < m < w.size - 1:
            y0, y1, y2 = np.log(sel[m - 1 : m + 2, c] + 1e-300)
            den = y0 - 2 * y1 + y2
            if den < 0:
                out[c] = w[m] + 0.5 * (y0 - y2) / den * (w[1] - w[0])
    return xr.DataArray(
        out,
        dims=("wavenumber",),
        coords={"wavenumber": _coord("wavenumber", kp, "rad m-1", "wavenumber")},
        name="angular_frequency",
        attrs={"units": "rad s-1", "long_name": "angular frequency of the power maximum"},
    )


def chain_dispersion(k, stiffness: float, mass: float, spacing: float) -> np.ndarray:
    r"""Dispersion relation of a linear chain of masses ``mass`` [kg] joined by springs
    ``stiffness`` [N/m] at ``spacing`` a [m]: :math:`\omega = 2\sqrt{k_n/m}\,|\sin(k a/2)|`
    [rad/s] at wavenumbers ``k`` [rad/m]. Its long-wavelength speed is
    :math:`a\sqrt{k_n/m}`, the largest frequency :math:`2\sqrt{k_n/m}` at
    :math:`k = \pi / a`."""
    return 2.0 * math.sqrt(stiffness / mass) * np.abs(np.sin(0.5 * np.asarray(k, float) * spacing))


def arrival_time(
    signal, time, fraction: float = 0.5, detrend: bool = True, until: float | None = None
) -> float:
    """First time [s] at which ``|signal - signal[0]|`` reaches ``fraction`` of its largest
    value (linear interpolation between samples): the arrival of a pulse at a station.

    Parameters
    ----------
    signal, time : array_like, shape (nt,)
        The station signal and its times [s].
    fraction : float
        Threshold in (0, 1] of the signal's largest excursion.
    detrend : bool
        Measure from the first sample (the static value before the pulse).
    until : float, optional
        Only the samples up to this time [s] count (the largest value included): excludes
        later arrivals, e.g. reflections or the other half of a pulse in a periodic sample.
    """
    x = np.asarray(signal, float)
    t = np.asarray(time, float)
    if x.ndim != 1 or t.shape != x.shape or x.size < 2:
        raise ValueError(f"signal, time: need equal 1D shapes, got {x.shape} and {t.shape}")
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction = {fraction!r}: must be in (0, 1]")
    a = np.abs(x - x[0]) if detrend else np.abs(x)
    if until is not None:
        keep = t <= until
        if keep.sum() < 2:
            raise ValueError(f"until = {until!r}: fewer than 2 samples before it")
        a, t = a[keep], t[keep]
    top = a.max()
    if not top > 0:
        raise ValueError("signal: constant, no arrival")
    m = int(np.argmax(a >= fraction * top))
    if m == 0:
        return float(t[0])
    f0, f1 = a[m - 1], a[m]
    return float(t[m - 1] + (fraction * top - f0) / (f1 - f0) * (t[m] - t[m - 1]))


def lock_in(signal, time, frequency: float, start: float | None = None, end: float | None = None):
    r"""Complex amplitude of a signal at a known frequency (a lock-in amplifier): the least
    squares fit of :math:`u(t) = c + a\cos\omega t + b\sin\omega t` over the samples with
    ``start <= t <= end``, returned as :math:`A = a + i b`, so that
    :math:`u \approx c + \mathrm{Re}(A e^{-i\omega t})` (see the module text).

    Parameters
    ----------
    signal : array_like, shape (nt,) or (nt, n)
        One station's signal, or ``n`` stations' as columns (any units).
    time : array_like, shape (nt,)
        Sample times [s] (need not be equally spaced).
    frequency : float
        The frequency f [Hz] (omega = 2 pi f), e.g. a vibrating source's.
    start, end : float, optional
        The window [s] (default: all samples); it should hold whole periods of the steady
        state (the fit is exact for a pure tone on any window of more than half a period,
        but a transient inside the window biases it).

    Returns
    -------
    complex or ndarray of complex, shape (n,)
        A in the signal's units: ``abs(A)`` the amplitude, ``angle(A)`` the phase [rad].
    """
    u = np.asarray(signal, float)
    t = np.asarray(time, float)
    if u.ndim not in (1, 2) or u.shape[0] != t.size or t.ndim != 1:
        raise ValueError(
            f"signal, time: need shapes (nt,) or (nt, n) and (nt,), got {u.shape}, {t.shape}"
        )
    if not (np.isfinite(frequency) and frequency > 0):
        raise ValueError(f"frequency = {frequency!r}: must be a number > 0")
    keep = np.ones(t.size, bool)
    if start is not None:
        keep &= t >= start
    if end is not None:
        keep &= t <= end
    omega = 2.0 * math.pi * frequency
    tk = t[keep]
    if tk.size < 4 or omega * np.ptp(tk) < math.pi:
        raise ValueError(
            f"start, end = {start!r}, {end!r}: the window needs at least 4 samples and half a "
            f"period (has {tk.size} samples over {np.ptp(tk) if tk.size else 0.0:.4g} s)"
        )
    basis = np.stack([np.ones_like(tk), np.cos(omega * tk), np.sin(omega * tk)], axis=1)
    coef = np.linalg.lstsq(basis, u[keep], rcond=None)[0]
    return coef[1] + 1j * coef[2]


def mode_frequency(field, time, x, mode: int, fmax: float, fmin: float = 0.0) -> float:
    r"""Frequency [Hz] of the spatial Fourier mode ``mode`` of a field on a periodic line:
    the frequency over ``fmin < f <= fmax`` of the least-squares fit
    :math:`c + a\cos 2\pi f t + b\sin 2\pi f t` (as :func:`lock_in`'s) with the smallest
    residual, to the real and imaginary parts of the mode's complex amplitude
    :math:`a(t) = \sum_n u(t, x_n) e^{-i k x_n}`, :math:`k = 2\pi\,` ``mode`` / L (on a
    grid of 2000 frequencies, then refined three times around the best).

    Unlike :func:`dispersion_ridge`, whose resolution is the bin ``1 / (N_t \Delta t)``,
    this resolves the frequency of one dominant tone far below the bin (a least-squares
    fit): the long-wavelength speed ``2 pi f / k`` of a pulse from a record of a few periods.
    Near-degenerate tones closer than a bin are not separated.

    Parameters
    ----------
    field : array_like, shape (nt, nx)
        The field at ``time`` (rows) and ``x`` (columns), e.g. :func:`layer_displacement`.
    time : array_like, shape (nt,)
        Frame times [s].
    x : array_like, shape (nx,)
        Equally spaced positions [m] over the periodic length L = nx dx.
    mode : int
        The mode number n >= 1 (wavenumber 2 pi n / L).
    fmax, fmin : float
        The frequency band searched [Hz], 0 <= fmin < fmax.
    """
    u = np.asarray(field, float)
    xs = np.asarray(x, float)
    if u.ndim != 2 or xs.shape != (u.shape[1],):
        raise ValueError(f"field, x: need shapes (nt, nx) and (nx,), got {u.shape}, {xs.shape}")
    if isinstance(mode, bool) or not isinstance(mode, int | np.integer) or mode < 1:
        raise ValueError(f"mode = {mode!r}: must be an integer >= 1")
    if not 0 <= fmin < fmax:
        raise ValueError(f"fmin, fmax = {fmin!r}, {fmax!r}: need 0 <= fmin < fmax")
    dx = _spacing(xs, "x")
    k = 2.0 * math.pi * mode / (xs.size * dx)
    a = u @ np.exp(-1j * k * (xs - xs[0]))
    parts = np.stack([a.real, a.imag], axis=1)

    t = np.asarray(time, float)
    if t.shape != (u.shape[0],):
        raise ValueError(f"time: shape {t.shape} does not match field rows {u.shape[0]}")

    def misfit(f):  # residual of the least-squares fit c + a cos + b sin, both parts
        w = 2.0 * math.pi * f
        basis = np.stack([np.ones_like(t), np.cos(w * t), np.sin(w * t)], axis=1)
        r = parts - basis @ np.linalg.lstsq(basis, parts, rcond=None)[0]
        return float(np.sum(r**2))

    def power(f):
        return -misfit(f)

    grid = np.linspace(fmin, fmax, 2001)[1:]
    for _ in range(3):
        p = [power(f) for f in grid]
        m = int(np.argmax(p))
        lo, hi = grid[max(m - 1, 0)], grid[min(m + 1, grid.size - 1)]
        grid = np.linspace(lo, hi, 41)
    return float(grid[int(np.argmax([power(f) for f in grid]))])


def layer_displacement(trajectory, layers: int, *, axis: int = 0) -> xr.DataArray:
    """Mean displacement of the particles in equal slabs along ``axis`` over the frames of a
    contract-1 trajectory: the displacement field of a wave along that axis (no kernel).

    Parameters
    ----------
    trajectory : path
        Contract-1 netCDF file (any DEM; the cell must be rectangular and fixed).
    layers : int
        Slabs of equal thickness ``h = length / layers`` along ``axis``, centred on
        ``origin + j h`` (j = 0 ... layers - 1; slab 0 is centred on the cell's origin, the
        wave protocol's source, and wraps around the periodic boundary); a particle belongs
        to the slab of its centre in frame 0.
    axis : int
        The propagation axis (0: x).

    Returns
    -------
    xarray.DataArray
        ``displacement`` [m] on dims ``time``, the axis' name (the slabs' centres [m]) and
        ``spatial`` (the displacement's components): the mean over the slab's particles of
        ``x(t) - x(0)``, unwrapped frame to frame by the minimum image along periodic axes
        (a particle moves less than half the cell between frames). ``particles`` (the slab's
        count) is a coordinate; an empty slab is NaN.
    """
    from micromacro.trajectory import read_trajectory

    if isinstance(layers, bool) or not isinstance(layers, int | np.integer) or layers < 1:
        raise ValueError(f"layers = {layers!r}: must be an integer >= 1")
    with read_trajectory(trajectory) as ds:
        x = ds["position"].values
        cell = ds["cell"].values[0]
        per = ds["periodic"].values.astype(bool) if "periodic" in ds else np.ones(x.shape[2], bool)
        origin = (
            np.asarray(ds["cell_origin"].values, float) if "cell_origin" in ds else 0.0 * cell[0]
        )
        time = ds["time"].values
    d = x.shape[2]
    if not 0 <= axis < d:
        raise ValueError(f"axis = {axis!r}: must be in [0, {d - 1}]")
    if np.max(np.abs(cell - np.diag(np.diag(cell)))) > 1e-12 * np.max(np.abs(cell)):
        raise ValueError("trajectory: the cell must be rectangular for slabs along an axis")
    edges = np.diag(cell)
    step = np.diff(x, axis=0)
    for a in range(d):
        if per[a]:
            step[..., a] -= edges[a] * np.round(step[..., a] / edges[a])
    u = np.concatenate([np.zeros_like(x[:1]), np.cumsum(step, axis=0)])
    h = edges[axis] / layers
    s = (x[0, :, axis] - origin[axis] + 0.5 * h) % edges[axis]
    slab = np.minimum((s / h).astype(int), layers - 1)
    count = np.bincount(slab, minlength=layers)
    out = np.stack(
        [
            np.stack([np.bincount(slab, u[f, :, a], layers) for a in range(d)], -1)
            for f in range(len(time))
        ]
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        out = out / count[None, :, None]
    name = AXES[axis]
    centres = origin[axis] + h * np.arange(layers)
    return xr.DataArray(
        out,
        dims=("time", name, "spatial"),
        coords={
            "time": _coord("time", time, "s", "time"),
            name: _coord(name, centres, "m", f"slab centre along {name}"),
            "spatial": ("spatial", list(AXES[:d])),
            "particles": (name, count, {"units": "1", "long_name": "particles in the slab"}),
        },
        name="displacement",
        attrs={"units": "m", "long_name": "mean particle displacement since the first frame"},
    )


def _progress(items, show: bool):
    if not show:
        return items
    from tqdm.auto import tqdm

    return tqdm(items, desc="coarse-graining")


def line_fields(
    trajectory,
    points: int,
    *,
    axis: int = 0,
    width: float | None = None,
    across: int = 1,
    kernel: str = "lucy",
    frames=None,
    progress: bool = False,
) -> xr.Dataset:
    """Coarse-grain a contract-1 trajectory onto a line along ``axis`` over its frames,
    averaged over the cross-section: the station signals of a wave run.

    Parameters
    ----------
    trajectory : path
        Contract-1 netCDF file (any DEM; the cell must be rectangular and fixed).
    points : int
        Equally spaced points along ``axis`` over the cell's length (periodic: the first at
        the cell's origin, spacing length / points).
    axis : int
        The propagation axis (0: x).
    width : float, optional
        Kernel width w [m] (default: the mean particle radius).
    across : int
        Lines per other axis, equally spaced over the cell (cell-centred); the fields are
        averaged over them (1: one line through the cell's centre).
    kernel : str
        As for :class:`micromacro.cg.CoarseGrainer`.
    frames : slice or sequence of int, optional
        Frames to use (default all).
    progress : bool
        A progress bar over frames.

    Returns
    -------
    xarray.Dataset
        The coarse-grained fields of contract 3 (``stress``, ``velocity``, ``density``, ...;
        stress positive in compression) on dims ``time`` and the axis' name (``x``, ``y`` or
        ``z``), averaged over the ``across`` lines; attrs as :func:`coarse_grain_trajectory`'s
        plus ``line_axis`` and ``lines_averaged``. The trajectory is read into memory.
    """
    from micromacro.cg import CoarseGrainer, Grid
    from micromacro.trajectory import get_frame, read_trajectory

    if isinstance(points, bool) or not isinstance(points, int | np.integer) or points < 2:
        raise ValueError(f"points = {points!r}: must be an integer >= 2")
    if isinstance(across, bool) or not isinstance(across, int | np.integer) or across < 1:
        raise ValueError(f"across = {across!r}: must be an integer >= 1")
    with read_trajectory(trajectory) as ds:
        ds = ds.load()  # a wave run's frames are read many times over: from memory
    d = ds.sizes["spatial"]
    cell = ds["cell"].values[0]
    origin = np.asarray(ds["cell_origin"].values, float) if "cell_origin" in ds else np.zeros(d)
    r_mean = float(ds["radius"].values.mean())
    if not 0 <= axis < d:
        raise ValueError(f"axis = {axis!r}: must be in [0, {d - 1}]")
    if np.max(np.abs(cell - np.diag(np.diag(cell)))) > 1e-12 * np.max(np.abs(cell)):
        raise ValueError("trajectory: the cell must be rectangular for a line of stations")
    edges = np.diag(cell)
    width = r_mean if width is None else float(width)
    axes = []
    for a in range(d):
        if a == axis:
            axes.append(origin[a] + edges[a] * np.arange(points) / points)
        else:
            axes.append(origin[a] + edges[a] * (np.arange(across) + 0.5) / across)
    nf = ds.sizes["frame"]
    idx = np.atleast_1d(np.arange(nf)[slice(None) if frames is None else frames])
    if idx.size == 0:
        raise ValueError(f"frames: selection {frames!r} is empty for {nf} frames")
    name = AXES[axis]
    others = [AXES[a] for a in range(d) if a != axis]
    cg = CoarseGrainer(Grid(tuple(axes)), kernel, width)
    offsets = np.concatenate([[0], np.cumsum(ds["contact_count"].values)])
    rows = []
    for k in _progress(idx.tolist(), progress):
        frame = get_frame(ds, k, offsets=offsets)
        one = cg.compute(frame).fields
        attrs = dict(one.attrs)
        rows.append(one.mean(dim=others, keep_attrs=True).expand_dims(time=[frame.time]))
    out = xr.concat(rows, dim="time", combine_attrs="override")
    out.attrs.update(attrs)
    out["time"].attrs.update({"units": "s", "long_name": "time"})
    out.attrs["line_axis"] = name
    out.attrs["lines_averaged"] = int(across ** (d - 1))
    return out.transpose("time", name, ...)
