"""Kernel part: the velocity-Verlet integrator. The two half kicks and the drift over the
particles (on several threads when ``THREADED``), and the power of the deforming cell."""

# <imports>
import numpy as np
from numba import njit, prange

from dem._kernel import (
    _FM,
    DIM,
    E_XW,
    ENERGY,
    GRAVITY,
    ORTHO,
    P_GX,
    PX,
    PY,
    PZ,
    ROT,
    THREADED,
    WALLS,
)
from dem._kernel_parts.neighbours import (
    _moved2,
)

# </imports>


@njit(cache=True, fastmath=_FM)
def _cell_power(sig, L, en):
    """Power of the cell's affine flow on the contacts [W].

    ``sum_pairs f_ij . L l_ij - sum_walls f_iw . L x_i = -(sig + X_w) : L``, with ``sig`` the
    contact virial sum and ``X_w = sum_walls f_iw (x) x_c``: walls do not follow the affine flow,
    so their contacts take the flow's velocity at the contact point, ``L x_c``, not only the
    virial's ``L (x_c - x_i)``.
    """
    p = 0.0
    for a in range(DIM):
        for b in range(DIM):
            t = sig[a, b]
            if WALLS:
                t += en[E_XW + 3 * a + b]
            p -= t * L[a, b]
    return p


@njit(cache=True, fastmath=_FM, inline="always")
def _first_half(lo, hi, s, v, w, f, tq, f_prev, dv, mass, inertia, fixed, Hinv, Hn, s_ref, dt, prm):
    """Particles ``lo <= i < hi``: first half kick, drift (``ds = H^-1 v dt`` with the cell at
    the start of the step, ``Hinv``), wrap, the dashpots' predictor ``dv`` (see
    :func:`_contact`), ``f_prev = f``, forces cleared. Returns the largest squared displacement
    since the list build (with the cell ``Hn`` at the end of the step), gravity's power and the
    prescribed particles' power at the half step [W], and the largest ``|v + dv|^2`` [m^2/s^2]
    (the predicted velocity at the end of the step, which bounds the dashpots' band)."""
    hdt = 0.5 * dt
    dmax2 = 0.0
    pg = 0.0
    pp = 0.0
    umax2 = 0.0
    for i in range(lo, hi):
        free = fixed[i] == 0
        if free:
            im = hdt / mass[i]
            for a in range(DIM):
                fa = f[i, a]
                v[i, a] += fa * im
                # the dashpots' prediction of the coming half kick: net force extrapolated
                dv[i, a] = im * (2.0 * fa - f_prev[i, a])
                if GRAVITY:  # the net force: a particle resting under gravity has none
                    v[i, a] += hdt * prm[P_GX + a]
                    dv[i, a] += hdt * prm[P_GX + a]
            ii = hdt / inertia[i]
            for a in range(ROT):
                w[i, a] += tq[i, a] * ii
        else:
            for a in range(DIM):
                dv[i, a] = 0.0
        u2 = 0.0
        for a in range(DIM):
            u = v[i, a] + dv[i, a]
            u2 += u * u
        umax2 = max(umax2, u2)
        if ENERGY:
            # gravity's work over the drift is exact with the half-step velocity
            if not free:
                for a in range(DIM):
                    pp -= f[i, a] * v[i, a]
            elif GRAVITY:
                for a in range(DIM):
                    pg += mass[i] * prm[P_GX + a] * v[i, a]
        for a in range(DIM):
            f_prev[i, a] = f[i, a]
            f[i, a] = 0.0
        for a in range(ROT):
            tq[i, a] = 0.0
        if ORTHO:
            for a in range(DIM):
                ds = Hinv[a, a] * v[i, a]
                s[i, a] += ds * dt
        else:
            for a in range(DIM):
                ds = 0.0
                for b in range(DIM):
                    ds += Hinv[a, b] * v[i, b]
                s[i, a] += ds * dt
        if PX:
            s[i, 0] -= np.floor(s[i, 0])
        if PY:
            s[i, 1] -= np.floor(s[i, 1])
        if DIM == 3 and PZ:
            s[i, 2] -= np.floor(s[i, 2])
        dmax2 = max(dmax2, _moved2(i, s, s_ref, Hn))
    return dmax2, pg, pp, umax2


@njit(cache=True, fastmath=_FM, inline="always")
def _second_half(lo, hi, s, v, w, f, tq, mass, inertia, fixed, hdt, prm, kin, want_kin):
    """Particles ``lo <= i < hi``: second half kick. Returns the prescribed particles' power
    [W], the kinetic + rotational energy [J] (``ENERGY`` only) and the sum of all positions
    and velocities (not finite if any of them is not); with ``want_kin`` adds ``sum m v_a^2``
    into ``kin[a]``."""
    pp = 0.0
    ke = 0.0
    k0 = k1 = k2 = 0.0
    tot = 0.0
    for i in range(lo, hi):
        if fixed[i] == 0:
            im = hdt / mass[i]
            for a in range(DIM):
                v[i, a] += f[i, a] * im
                if GRAVITY:
                    v[i, a] += hdt * prm[P_GX + a]
            ii = hdt / inertia[i]
            for a in range(ROT):
                w[i, a] += tq[i, a] * ii
        elif ENERGY:
            for a in range(DIM):
                pp -= f[i, a] * v[i, a]
        if ENERGY:
            for a in range(DIM):
                ke += 0.5 * mass[i] * v[i, a] * v[i, a]
            for a in range(ROT):
                ke += 0.5 * inertia[i] * w[i, a] * w[i, a]
        if want_kin:
            k0 += mass[i] * v[i, 0] * v[i, 0]
            k1 += mass[i] * v[i, 1] * v[i, 1]
            if DIM == 3:
                k2 += mass[i] * v[i, 2] * v[i, 2]
        # a NaN or an infinity anywhere makes the sum non-finite (tested by the caller, outside
        # fast-math, where a finiteness test may be folded away)
        tot += v[i, 0] + v[i, 1] + s[i, 0] + s[i, 1]
        if DIM == 3:
            tot += v[i, 2] + s[i, 2]
    kin[0] += k0
    kin[1] += k1
    if DIM == 3:
        kin[2] += k2
    return pp, ke, tot


@njit(cache=True, fastmath=_FM, parallel=THREADED)
def _first_pass(s, v, w, f, tq, f_prev, dv, mass, inertia, fixed, Hinv, Hn, s_ref, dt, prm, part):
    """:func:`_first_half` over all particles, on ``part.shape[0]`` threads when threaded."""
    N = s.shape[0]
    if THREADED:
        T = part.shape[0]
        for t in prange(T):
            a, b, c, u = _first_half(
                t * N // T,
                (t + 1) * N // T,
                s,
                v,
                w,
                f,
                tq,
                f_prev,
                dv,
                mass,
                inertia,
                fixed,
                Hinv,
                Hn,
                s_ref,
                dt,
                prm,
            )
            part[t, 0] = a
            part[t, 1] = b
            part[t, 2] = c
            part[t, 3] = u
        dmax2 = 0.0
        pg = 0.0
        pp = 0.0
        umax2 = 0.0
        for t in range(T):
            dmax2 = max(dmax2, part[t, 0])
            pg += part[t, 1]
            pp += part[t, 2]
            umax2 = max(umax2, part[t, 3])
        return dmax2, pg, pp, umax2
    return _first_half(
        0, N, s, v, w, f, tq, f_prev, dv, mass, inertia, fixed, Hinv, Hn, s_ref, dt, prm
    )


@njit(cache=True, fastmath=_FM, parallel=THREADED)
def _second_pass(s, v, w, f, tq, mass, inertia, fixed, hdt, prm, kin, want_kin, part):
    """:func:`_second_half` over all particles, on ``part.shape[0]`` threads when threaded."""
    N = s.shape[0]
    for a in range(DIM):
        kin[a] = 0.0
    if THREADED:
        T = part.shape[0]
        for t in prange(T):
            kt = part[t, 3:6]
            kt[:] = 0.0
            pp, ke, tot = _second_half(
                t * N // T,
                (t + 1) * N // T,
                s,
                v,
                w,
                f,
                tq,
                mass,
                inertia,
                fixed,
                hdt,
                prm,
                kt,
                want_kin,
            )
            part[t, 0] = pp
            part[t, 1] = ke
            part[t, 2] = tot
        pp = 0.0
        ke = 0.0
        tot = 0.0
        for t in range(T):
            pp += part[t, 0]
            ke += part[t, 1]
            tot += part[t, 2]
            for a in range(DIM):
                kin[a] += part[t, 3 + a]
        return pp, ke, tot
    return _second_half(0, N, s, v, w, f, tq, mass, inertia, fixed, hdt, prm, kin, want_kin)
