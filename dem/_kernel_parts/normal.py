"""Kernel part: the normal contact laws. The elastic force of the linear, Hertz and Luding laws
(chosen by ``NORMAL``), the normal dashpot averaged over the step's impulse interval, and the
van der Waals attraction."""

# <imports>
import numpy as np
from numba import njit

from dem._kernel import (
    _FM,
    DAMP_MODE,
    ENERGY,
    NORMAL,
    P_DAMP,
    P_DC0,
    P_DC1,
    P_DC2,
    P_FVDW,
    P_K2MAX,
    P_KC,
    P_KN,
    P_PHIF,
    P_RVDW,
    P_SQK,
)

# </imports>


@njit(cache=True, fastmath=_FM, inline="always")
def _elastic_normal(delta, aeff, prm, hm, c):
    """The elastic normal force [N] (repulsive positive) of a contact with overlap ``delta``
    [m] and reduced radius ``aeff`` [m], and its elastic energy [J] (0 without ``ENERGY``), by
    the law ``NORMAL``: linear ``k delta``; Hertz ``(4/3) E* sqrt(a delta) delta``; Luding's
    hysteretic adhesive law (loading on k1, unloading and reloading on k2 that grows with the
    largest overlap so far ``hm[c]``, updated in place, up to k2max at the plastic limit; the
    adhesive branch ``-kc delta``)."""
    kn = prm[P_KN]
    epot = 0.0
    if NORMAL == 0:
        fel = kn * delta
        if ENERGY:
            epot = 0.5 * kn * delta * delta
    elif NORMAL == 1:
        sq = np.sqrt(aeff * delta)
        fel = kn * sq * delta
        if ENERGY:
            epot = 0.4 * fel * delta
    else:
        k1 = kn
        k2max = prm[P_K2MAX]
        kc = prm[P_KC]
        dmax = hm[c]
        phif = prm[P_PHIF]
        k2 = k2max
        dstar = np.inf
        if phif > 0.0:
            dstar = k2max / (k2max - k1) * phif * 2.0 * aeff
            if dmax < dstar:
                k2 = k1 + (k2max - k1) * dmax / dstar
        d0 = (1.0 - k1 / k2) * dmax
        fel = k2 * (delta - d0)
        if fel >= k1 * delta:
            if delta >= dstar:
                # beyond the plastic limit delta* the contact is elastic on k2max, from the
                # force-free overlap of the limit state (Luding 2008): no more loading on k1
                hm[c] = dstar
                k2 = k2max
                fel = k2max * (delta - (1.0 - k1 / k2max) * dstar)
            else:
                fel = k1 * delta
                if delta > dmax:
                    hm[c] = delta
        elif fel <= -kc * delta:
            fel = -kc * delta
        if ENERGY:
            epot = 0.5 * fel * fel / k2
    return fel, epot


@njit(cache=True, fastmath=_FM, inline="always")
def _dashpot_coefficient(meff, aeff, prm, dt):
    """The normal dashpot's coefficient of a pair: gamma [kg/s] of ``gamma d(delta)/dt`` for the
    linear and Luding laws; for Hertz ``c`` [kg s^-1 m^-1/4] of ``c delta^(1/4) d(delta)/dt``.

    With e_n given for the linear law (``DAMP_MODE == 1``), gamma carries the factor
    ``1 + x^2 (a0 + a1 x + a2 x^2)``, ``x = omega_0 dt``, that makes the discrete binary
    collision return e_n (computed once by the simulation; it is 1 + O(dt^2), and 1 at dt = 0)."""
    if NORMAL == 1:
        return prm[P_DAMP] * np.sqrt(meff * prm[P_KN] * np.sqrt(aeff))
    if DAMP_MODE == 0:
        return prm[P_DAMP]
    if DAMP_MODE == 2:
        return prm[P_DAMP] * meff
    sq = np.sqrt(meff)
    g = prm[P_DAMP] * sq
    if NORMAL == 0:
        x = prm[P_SQK] * dt / sq
        g *= 1.0 + x * x * (prm[P_DC0] + x * (prm[P_DC1] + x * prm[P_DC2]))
    return g


@njit(cache=True, fastmath=_FM, inline="always")
def _interval_overlaps(delta, hv):
    """The overlaps ``delta + hv`` and ``delta - hv`` at the ends of the step's impulse
    interval [m], where the pair is in contact (0 where it is not)."""
    a = delta + hv
    b = delta - hv
    if a < 0.0:
        a = 0.0
    if b < 0.0:
        b = 0.0
    return a, b


@njit(cache=True, fastmath=_FM, inline="always")
def _dashpot(delta, vd, g, dt):
    """Normal dashpot force [N] (compression positive) over the step, averaged over the step's
    impulse interval ``[t - dt/2, t + dt/2]`` of velocity Verlet.

    The dashpot force is ``dG(delta(t))/dt`` with ``G(delta) = int_0^delta gamma(u) du`` for
    ``delta > 0`` (0 outside contact): its impulse over the interval is exactly
    ``G(delta(t + dt/2)) - G(delta(t - dt/2))``, with the overlaps at the interval's ends
    estimated as ``delta +- vd dt/2`` (``vd``: the predicted approach rate at t). Where the pair is
    in contact over the whole interval this is the plain ``gamma(delta) vd`` (linear, Luding:
    exactly); where the contact opens or closes within it, the force is its share of the
    interval, so the jump of the linear dashpot at delta = 0 costs no first-order error.
    A pair just outside contact (``-|vd| dt/2 < delta <= 0``) receives its share too.
    """
    hv = 0.5 * dt * vd
    if NORMAL == 1:
        # G = (4/5) c delta^(5/4); the difference of fifth powers of q = a^(1/4), p = b^(1/4)
        # divided by that of fourth powers, so that nothing cancels when a ~ b
        a, b = _interval_overlaps(delta, hv)
        q = np.sqrt(np.sqrt(a))
        p = np.sqrt(np.sqrt(b))
        qp = q + p
        if qp <= 0.0:
            return 0.0
        q2 = q * q
        p2 = p * p
        ratio = (q2 * q2 + q2 * q * p + q2 * p2 + q * p2 * p + p2 * p2) / (qp * (q2 + p2))
        if delta >= abs(hv):
            return 0.8 * g * vd * ratio
        return 0.8 * g * (a - b) / dt * ratio
    if delta >= abs(hv):
        return g * vd
    a, b = _interval_overlaps(delta, hv)
    return g * (a - b) / dt


@njit(cache=True, fastmath=_FM, inline="always")
def _vdw(delta, prm):
    """Non-contact van der Waals type attraction, as a (negative) normal force."""
    f0 = prm[P_FVDW]
    if delta >= 0.0:
        return -f0
    ra = prm[P_RVDW]
    if delta > -ra:
        return -f0 * (1.0 + delta / ra)
    return 0.0
