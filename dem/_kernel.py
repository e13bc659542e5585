"""Template of the compiled DEM step loop.

This file is never imported under its own name by the engine. :mod:`dem.kernels` copies it
into a cache folder with the block between the ``features`` markers replaced by the scene's
feature flags, and imports that copy; Numba then compiles (and caches on disk) a kernel for
exactly that combination of features. A flag that is off is a compile-time constant, so the
branch it guards is removed by the compiler and costs nothing at run time.

Conventions inside the kernels
------------------------------
* Positions are kept in reduced (cell) coordinates ``s``, real positions are ``x = H s`` with
  ``H`` the cell matrix (columns are the cell vectors). Velocities ``v`` are peculiar velocities
  (relative to the affine flow ``L x`` of the cell), so ``ds/dt = H^-1 v`` and ``dH/dt = L H``.
* ``n`` is the unit vector from the centre of i to the centre of j; the overlap is
  ``delta = r_i + r_j - |x_j - x_i|``; forces accumulated in ``f[i]`` are forces on i.
* ``prm`` holds the contact parameters at the indices ``P_*`` below (SI units).
* Stresses are positive in compression: ``sigma = -(1/V) sum_c f_ij (x) l_ij``.
"""

import numpy as np
from numba import njit, prange

# <features>
DIM = 3
NORMAL = 0  # 0 linear spring-dashpot, 1 Hertz, 2 Luding hysteretic adhesive
DAMP_MODE = 1  # 0 constant gamma [kg/s], 1 from e_n (gamma = c sqrt(m_eff)), 2 per unit mass
FRICTION = True
ROLLING = False
TORSION = False
VDW = False
WALLS = False
GRAVITY = False
PX = True
PY = True
PZ = True
DEFORM = False
ENERGY = False
FASTMATH = True
THREADED = False
# </features>

ROT = 3 if DIM == 3 else 1
_FM = {"contract", "nsz", "arcp", "afn", "reassoc"} if FASTMATH else False

# Slots of prm, en and info and the status codes: defined in dem.layout; this block is
# replaced by dem.kernels.layout_block() in every generated kernel (tests check it is equal)
# <layout>
P_KN = 0
P_DAMP = 1
P_KT = 2
P_GT = 3
P_MUS = 4
P_MUD = 5
P_KR = 6
P_GR = 7
P_MUR = 8
P_KO = 9
P_GO = 10
P_MUO = 11
P_K2MAX = 12
P_KC = 13
P_PHIF = 14
P_FVDW = 15
P_RVDW = 16
P_GX = 17
P_GY = 18
P_GZ = 19
P_MAXOVL = 20
P_DC0 = 21
P_DC1 = 22
P_DC2 = 23
P_SQK = 24
NPRM = 25
OK = 0
NL_OVERFLOW = 1
WALL_OVERFLOW = 2
BLOWUP_NAN = 3
BLOWUP_OVERLAP = 4
BLOWUP_ENERGY = 5
E_DISS = 0
E_WALL = 1
E_CELL = 2
E_GRAV = 3
E_PRESC = 4
E_ELASTIC = 5
E_XW = 6
E_START = 15
E_FLOOR = 16
NEN = 17
I_STEPS = 0
I_BUFFER = 1
I_BUILDS = 2
I_PAIRS = 3
I_WALL_PAIRS = 4
I_STATUS = 5
NINFO = 8
# </layout>
#: a run stops when kinetic + rotational + elastic + dissipated energy exceeds the start energy
#: plus the work put in by more than this fraction of the turnover (the balance itself closes
#: to ~1e-3 at dt = t_c/50)
E_TOL = 0.1


@njit(cache=True, fastmath=_FM, inline="always")
def _min_image(d, periodic):
    if periodic:
        return d - np.floor(d + 0.5)
    return d


@njit(cache=True)
def cell_counts(H, cut):
    """Cells per axis in reduced coordinates so that a cell is at least ``cut`` wide."""
    Hi = np.linalg.inv(H)
    n = np.ones(DIM, np.int64)
    for a in range(DIM):
        row = 0.0
        for b in range(DIM):
            row += Hi[a, b] * Hi[a, b]
        width = 1.0 / np.sqrt(row)
        n[a] = max(1, int(width / cut))
    return n


@njit(cache=True)
def _cell_of(s, i, a, n):
    c = int(np.floor(s[i, a] * n[a]))
    if c < 0:
        c = 0
    if c >= n[a]:
        c = n[a] - 1
    return c


@njit(cache=True, inline="always")
def _carry(old, olo, ohi, key, new, m):
    """Entry ``m`` of the list ``new`` takes the history of the entry of ``old`` with index
    ``key`` in the (sorted) row ``olo <= o < ohi`` of ``old``, found by binary search, if the
    contact was listed there; else a fresh (zero) history."""
    o = olo
    hi = ohi
    while o < hi:
        mid = (o + hi) // 2
        if old.index[mid] < key:
            o = mid + 1
        else:
            hi = mid
    found = o < ohi and old.index[o] == key
    for a in range(DIM):
        if FRICTION:
            new.tangential[m, a] = old.tangential[o, a] if found else 0.0
        if ROLLING:
            new.rolling[m, a] = old.rolling[o, a] if found else 0.0
    if TORSION:
        new.torsion[m] = old.torsion[o] if found else 0.0
    if NORMAL == 2:
        new.max_overlap[m] = old.max_overlap[o] if found else 0.0


@njit(cache=True)
def build_neighbors(s, H, radius, level, level_cut, skin, reach, old, new):
    """Half Verlet list on a hierarchical grid into the :class:`~dem.layout.ContactList`
    ``new``, carrying the contact history over from the list ``old``.

    Each unordered pair appears once, in the row of the particle on the finer level (the lower
    index on the same level). Rows are sorted by column, so keys ``i*N + j`` are globally sorted
    and the history of the previous list is found by binary search.

    Returns the number of pairs, or ``-needed`` when ``nbr`` is too small.
    """
    N = s.shape[0]
    nlev = level_cut.shape[0]
    periodic = (PX, PY, PZ)
    old_start = old.start
    start = new.start
    nbr = new.index
    # counting sort of particles into the cells of each level
    ncell = np.zeros((nlev, DIM), np.int64)
    offs = np.zeros(nlev + 1, np.int64)
    for lv in range(nlev):
        nc = cell_counts(H, level_cut[lv])
        tot = 1
        for a in range(DIM):
            ncell[lv, a] = nc[a]
            tot *= nc[a]
        offs[lv + 1] = offs[lv] + tot
    cstart = np.zeros(offs[nlev] + 1, np.int64)
    cid = np.empty(N, np.int64)
    for i in range(N):
        lv = level[i]
        c = 0
        for a in range(DIM):
            c = c * ncell[lv, a] + _cell_of(s, i, a, ncell[lv])
        cid[i] = offs[lv] + c
        cstart[cid[i] + 1] += 1
    for c in range(offs[nlev]):
        cstart[c + 1] += cstart[c]
    fill = cstart[:-1].copy()
    cpart = np.empty(N, np.int64)
    for i in range(N):
        cpart[fill[cid[i]]] = i
        fill[cid[i]] += 1

    cap = nbr.shape[0]
    npair = 0
    h00 = H[0, 0]
    h01 = H[0, 1]
    h10 = H[1, 0]
    h11 = H[1, 1]
    h02 = h12 = h20 = h21 = h22 = 0.0
    if DIM == 3:
        h02 = H[0, 2]
        h12 = H[1, 2]
        h20 = H[2, 0]
        h21 = H[2, 1]
        h22 = H[2, 2]
    row = np.empty(256, np.int64)
    ci = np.empty(3, np.int64)
    old_n = old_start[N] if old_start.shape[0] == N + 1 else 0
    for i in range(N):
        start[i] = npair
        nrow = 0
        li = level[i]
        ri = radius[i]
        for lv in range(li, nlev):
            nc = ncell[lv]
            for a in range(DIM):
                ci[a] = _cell_of(s, i, a, nc)
            r0 = -1 if nc[0] >= 3 else 0
            r0e = 2 if nc[0] >= 3 else nc[0]
            r1 = -1 if nc[1] >= 3 else 0
            r1e = 2 if nc[1] >= 3 else nc[1]
            r2 = 0
            r2e = 1
            if DIM == 3:
                r2 = -1 if nc[2] >= 3 else 0
                r2e = 2 if nc[2] >= 3 else nc[2]
            for d0 in range(r0, r0e):
                c0 = ci[0] + d0 if nc[0] >= 3 else d0
                if c0 < 0 or c0 >= nc[0]:
                    if not periodic[0]:
                        continue
                    c0 = c0 % nc[0]
                for d1 in range(r1, r1e):
                    c1 = ci[1] + d1 if nc[1] >= 3 else d1
                    if c1 < 0 or c1 >= nc[1]:
                        if not periodic[1]:
                            continue
                        c1 = c1 % nc[1]
                    for d2 in range(r2, r2e):
                        cc = c0 * nc[1] + c1
                        if DIM == 3:
                            c2 = ci[2] + d2 if nc[2] >= 3 else d2
                            if c2 < 0 or c2 >= nc[2]:
                                if not periodic[2]:
                                    continue
                                c2 = c2 % nc[2]
                            cc = cc * nc[2] + c2
                        c = offs[lv] + cc
                        for k in range(cstart[c], cstart[c + 1]):
                            j = cpart[k]
                            if lv == li and j <= i:
                                continue
                            d0s = _min_image(s[j, 0] - s[i, 0], PX)
                            d1s = _min_image(s[j, 1] - s[i, 1], PY)
                            d2s = 0.0
                            if DIM == 3:
                                d2s = _min_image(s[j, 2] - s[i, 2], PZ)
                            dx = h00 * d0s + h01 * d1s + h02 * d2s
                            dy = h10 * d0s + h11 * d1s + h12 * d2s
                            dz = h20 * d0s + h21 * d1s + h22 * d2s
                            cut = ri + radius[j] + skin + reach
                            if dx * dx + dy * dy + dz * dz < cut * cut:
                                if nrow == row.shape[0]:
                                    grown = np.empty(2 * nrow, np.int64)
                                    grown[:nrow] = row
                                    row = grown
                                row[nrow] = j
                                nrow += 1
        # insertion sort of the row (short), then copy out with history
        for a in range(1, nrow):
            key = row[a]
            b = a - 1
            while b >= 0 and row[b] > key:
                row[b + 1] = row[b]
                b -= 1
            row[b + 1] = key
        if npair + nrow > cap:
            npair += nrow
            continue
        # old row of i
        olo = 0
        ohi = 0
        if old_n > 0:
            olo = old_start[i]
            ohi = old_start[i + 1]
        for a in range(nrow):
            j = row[a]
            nbr[npair] = j
            _carry(old, olo, ohi, j, new, npair)
            npair += 1
    start[N] = min(npair, cap)
    if npair > cap:
        return -npair
    return npair


@njit(cache=True)
def build_wall_list(s, H, radius, wall_n, wall_p, skin, reach, old, new):
    """Particles within reach of each planar wall, sorted by (wall, particle), into the
    :class:`~dem.layout.ContactList` ``new``; the history is carried over from ``old``."""
    N = s.shape[0]
    old_wstart = old.start
    wstart = new.start
    wi = new.index
    nw = wall_n.shape[0]
    cap = wi.shape[0]
    m = 0
    for w in range(nw):
        wstart[w] = min(m, cap)
        olo = old_wstart[w]
        ohi = old_wstart[w + 1]
        for i in range(N):
            x0 = 0.0
            for a in range(DIM):
                xa = 0.0
                for b in range(DIM):
                    xa += H[a, b] * s[i, b]
                x0 += wall_n[w, a] * xa
            gap = x0 - wall_p[w] - radius[i]
            if gap < skin + reach:
                if m < cap:
                    wi[m] = i
                    _carry(old, olo, ohi, i, new, m)
                m += 1
    wstart[nw] = min(m, cap)
    if m > cap:
        return -m
    return m


@njit(cache=True, inline="always")
def _scalars(prm, fr):
    """The contact parameters as a tuple of scalars: held in registers by the pair loops, where
    loads from ``prm`` could not be hoisted (any store to a float array might alias it). The
    friction coefficients (sliding, rolling, torsion) are multiplied by ``fr``: 0 gives a
    frictionless contact (a frictionless wall), 1 the scene's law unchanged."""
    return (
        prm[0],
        prm[1],
        prm[2],
        prm[3],
        prm[4] * fr,
        prm[5] * fr,
        prm[6],
        prm[7],
        prm[8] * fr,
        prm[9],
        prm[10],
        prm[11] * fr,
        prm[12],
        prm[13],
        prm[14],
        prm[15],
        prm[16],
        prm[17],
        prm[18],
        prm[19],
        prm[20],
        prm[21],
        prm[22],
        prm[23],
        prm[24],
    )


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
def _spring_slider(hist, c, nx, ny, nz, ux, uy, uz, k, g, lim_static, lim_dynamic, dt):
    """A tangential spring-dashpot-slider (sliding friction, rolling resistance) whose spring
    is ``hist[c]`` [m], updated in place, driven by the relative velocity ``u`` [m/s] in the
    plane normal to ``n``.

    The spring is first rotated into the current tangent plane, keeping its length
    (objective), then incremented by ``u dt``. The trial force is ``-k s - g u`` [N]; beyond the
    Coulomb limit ``lim_static`` [N] the contact slides: the force is scaled to
    ``lim_dynamic`` and the spring reset to be consistent with it. Returns the force (3
    components), the energy dissipated over the step [J] and the energy left in the spring [J]
    (both 0 without ``ENERGY``)."""
    sx = hist[c, 0]
    sy = hist[c, 1]
    sz = hist[c, 2] if DIM == 3 else 0.0
    s2 = sx * sx + sy * sy + sz * sz
    sn = sx * nx + sy * ny + sz * nz
    sx -= sn * nx
    sy -= sn * ny
    sz -= sn * nz
    p2 = sx * sx + sy * sy + sz * sz
    if p2 > 0.0:
        scale = np.sqrt(s2 / p2)
        sx *= scale
        sy *= scale
        sz *= scale
    e_old = 0.0
    if ENERGY:
        e_old = 0.5 * k * (sx * sx + sy * sy + sz * sz)
    sx += ux * dt
    sy += uy * dt
    sz += uz * dt
    fx = -k * sx - g * ux
    fy = -k * sy - g * uy
    fz = -k * sz - g * uz
    f2 = fx * fx + fy * fy + fz * fz
    slide = f2 > lim_static * lim_static
    if slide:
        r = lim_dynamic / np.sqrt(f2)
        fx *= r
        fy *= r
        fz *= r
        sx = -(fx + g * ux) / k
        sy = -(fy + g * uy) / k
        sz = -(fz + g * uz) / k
    hist[c, 0] = sx
    hist[c, 1] = sy
    if DIM == 3:
        hist[c, 2] = sz
    e_diss = 0.0
    e_new = 0.0
    if ENERGY:
        e_new = 0.5 * k * (sx * sx + sy * sy + sz * sz)
        if slide:
            # work of the force on the slip minus the change of the stored energy
            e_diss = -(fx * ux + fy * uy + fz * uz) * dt - (e_new - e_old)
        else:
            # sticking: the spring's work over the step is exactly its energy change (the
            # increment is the exact relative displacement); the dashpot dissipates
            e_diss = g * (ux * ux + uy * uy + uz * uz) * dt
    return fx, fy, fz, e_diss, e_new


@njit(cache=True, fastmath=_FM, inline="always")
def _contact(delta, n, vr, wi, wj, ri, rj, meff, aeff, prm, lst, c, dt, en, dvn):
    """Force and torques of one contact; updates its history, entry ``c`` of the
    :class:`~dem.layout.ContactList` ``lst``, in place.

    ``n`` is the unit vector from i to j, ``vr`` the translational v_i - v_j, ``wi``, ``wj``
    the angular velocities (3 components each; in 2D only the z one is used); rj is the radius
    of j (0 for a wall, which then contributes no rotation). Returns the force on i
    (fx, fy, fz), the torques on i and j (3 components each; in 2D only the z one is used) and
    the normal elastic force.
    """
    nx, ny, nz = n
    vrx, vry, vrz = vr
    wix, wiy, wiz = wi
    wjx, wjy, wjz = wj
    ht, hr, ho, hm = lst.tangential, lst.rolling, lst.torsion, lst.max_overlap
    # ---- normal ----
    vn = vrx * nx + vry * ny + vrz * nz  # approach rate d(delta)/dt
    kn = prm[P_KN]
    epot = 0.0
    fdiss_n = 0.0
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
    # The dashpot acts on the approach rate at the end of the step, predicted from the half-step
    # rate with each particle's net force extrapolated linearly, f(t+dt) ~ 2 f(t) - f(t-dt)
    # (``dvn``). With the half-step rate alone the dashpot lags by dt/2, an error eta*dt in e_n
    # (1.4 % at t_c/50); the prediction removes it, and it has no static bias (a particle in
    # equilibrium has no net force). The force is the dashpot's impulse over the step's
    # interval divided by dt (:func:`_dashpot`): where a contact opens or closes within a step
    # the linear dashpot's jump then costs no first-order error.
    vd = vn + dvn
    gn = _dashpot_coefficient(meff, aeff, prm, dt)
    fd = _dashpot(delta, vd, gn, dt)
    fn = fel + fd
    if ENERGY:
        fdiss_n = fd * vd * dt
    if FRICTION:
        # the tangential dashpot's gamma_t is damping_ratio times the normal gamma at this
        # overlap (linear with e_n: without the discrete correction)
        if NORMAL == 1:
            gn *= np.sqrt(np.sqrt(delta))
        elif NORMAL == 0 and DAMP_MODE == 1:
            gn = prm[P_DAMP] * np.sqrt(meff)
    fx = -fn * nx
    fy = -fn * ny
    fz = -fn * nz
    tix = tiy = tiz = 0.0
    tjx = tjy = tjz = 0.0
    # normal force that sets the Coulomb limits
    fcoul = fn
    if NORMAL == 2:
        fcoul = fel + prm[P_KC] * delta
    if fcoul < 0.0:
        fcoul = 0.0
    # ---- sliding friction ----
    if FRICTION:
        # relative velocity of the contact point: v_i - v_j + (a_i w_i + a_j w_j) x n, with
        # the branch lengths a_i = r_i - delta/2 to the contact point (a_i + a_j = |l_ij|), so
        # a rigid rotation of the pair gives no tangential motion and the torques conserve
        # angular momentum; a wall (rj = 0) is external and does not rotate: a_i = r_i there
        ai = ri
        aj = 0.0
        if rj > 0.0:
            ai = ri - 0.5 * delta
            aj = rj - 0.5 * delta
        ox = ai * wix + aj * wjx
        oy = ai * wiy + aj * wjy
        oz = ai * wiz + aj * wjz
        cx = oy * nz - oz * ny
        cy = oz * nx - ox * nz
        cz = ox * ny - oy * nx
        vtx = vrx + cx - vn * nx
        vty = vry + cy - vn * ny
        vtz = vrz + cz - vn * nz
        if DAMP_MODE == 0:
            gt = prm[P_GT]
        elif DAMP_MODE == 2:
            gt = prm[P_GT] * meff
        else:
            gt = prm[P_GT] * gn
        ftx, fty, ftz, e_diss, e_new = _spring_slider(
            ht,
            c,
            nx,
            ny,
            nz,
            vtx,
            vty,
            vtz,
            prm[P_KT],
            gt,
            prm[P_MUS] * fcoul,
            prm[P_MUD] * fcoul,
            dt,
        )
        if ENERGY:
            fdiss_n += e_diss
            epot += e_new
        fx += ftx
        fy += fty
        fz += ftz
        # torques: on i at a_i n, on j at -a_j n with force -ft
        tix += ai * (ny * ftz - nz * fty)
        tiy += ai * (nz * ftx - nx * ftz)
        tiz += ai * (nx * fty - ny * ftx)
        tjx += aj * (ny * ftz - nz * fty)
        tjy += aj * (nz * ftx - nx * ftz)
        tjz += aj * (nx * fty - ny * ftx)
    # ---- rolling resistance ----
    if ROLLING:
        ox = wix - wjx
        oy = wiy - wjy
        oz = wiz - wjz
        # v_r = a n x (w_i - w_j)
        vx = aeff * (ny * oz - nz * oy)
        vy = aeff * (nz * ox - nx * oz)
        vz = aeff * (nx * oy - ny * ox)
        lim = prm[P_MUR] * fcoul
        frx, fry, frz, e_diss, e_new = _spring_slider(
            hr, c, nx, ny, nz, vx, vy, vz, prm[P_KR], prm[P_GR], lim, lim, dt
        )
        if ENERGY:
            fdiss_n += e_diss
            epot += e_new
        # torque on i: -a n x f_r, on j: +a n x f_r
        qx = aeff * (ny * frz - nz * fry)
        qy = aeff * (nz * frx - nx * frz)
        qz = aeff * (nx * fry - ny * frx)
        tix -= qx
        tiy -= qy
        tiz -= qz
        tjx += qx
        tjy += qy
        tjz += qz
    # ---- torsion resistance (3D) ----
    if TORSION and DIM == 3:
        won = (wix - wjx) * nx + (wiy - wjy) * ny + (wiz - wjz) * nz
        vo = aeff * won
        ko = prm[P_KO]
        go = prm[P_GO]
        so = ho[c]
        e_old = 0.5 * ko * so * so
        so += vo * dt
        fo = -ko * so - go * vo
        lim = prm[P_MUO] * fcoul
        slide = abs(fo) > lim
        if slide:
            fo = lim if fo > 0.0 else -lim
            so = -(fo + go * vo) / ko
        ho[c] = so
        if ENERGY:
            e_new = 0.5 * ko * so * so
            if slide:
                fdiss_n += -fo * vo * dt - (e_new - e_old)
            else:
                fdiss_n += go * vo * vo * dt
            epot += e_new
        tix += aeff * fo * nx
        tiy += aeff * fo * ny
        tiz += aeff * fo * nz
        tjx -= aeff * fo * nx
        tjy -= aeff * fo * ny
        tjz -= aeff * fo * nz
    if ENERGY:
        en[E_DISS] += fdiss_n
        en[E_ELASTIC] += epot
    return fx, fy, fz, tix, tiy, tiz, tjx, tjy, tjz, fel


@njit(cache=True, fastmath=_FM, inline="always")
def _forget(lst, c, prm, en):
    """A contact has opened: clear its history, entry ``c`` of ``lst``. The energy its springs
    still held (a damped contact opens with a tangential spring -gamma_t v_t / k_t, since the
    Coulomb limit is zero there) is released: it is booked as dissipated, so the energy
    balance closes."""
    ht, hr, ho, hm = lst.tangential, lst.rolling, lst.torsion, lst.max_overlap
    if ENERGY:
        e = 0.0
        if FRICTION:
            for a in range(DIM):
                e += 0.5 * prm[P_KT] * ht[c, a] * ht[c, a]
        if ROLLING:
            for a in range(DIM):
                e += 0.5 * prm[P_KR] * hr[c, a] * hr[c, a]
        if TORSION:
            e += 0.5 * prm[P_KO] * ho[c] * ho[c]
        en[E_DISS] += e
    if FRICTION:
        for a in range(DIM):
            ht[c, a] = 0.0
    if ROLLING:
        for a in range(DIM):
            hr[c, a] = 0.0
    if TORSION:
        ho[c] = 0.0
    if NORMAL == 2:
        hm[c] = 0.0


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


@njit(cache=True, fastmath=_FM, inline="always")
def _opened(lst, c, delta, vd, meff, aeff, prm, dt, band, en):
    """A listed contact that is not (or no longer) touching, ``delta <= 0``: its history is
    cleared (:func:`_forget`). Returns whether it is within the dashpot's reach over the
    step's impulse interval (``band > 0`` and ``delta + |vd| dt/2 > 0``; ``vd`` the predicted
    approach rate [m/s]) and then its share of the dashpot force [N] (:func:`_dashpot`, booked
    as dissipated), which the caller applies along the normal."""
    _forget(lst, c, prm, en)
    if band > 0.0 and delta + abs(vd) * (0.5 * dt) > 0.0:
        fd = _dashpot(delta, vd, _dashpot_coefficient(meff, aeff, prm, dt), dt)
        if ENERGY:
            en[E_DISS] += fd * vd * dt
        return True, fd
    return False, 0.0


@njit(cache=True, fastmath=_FM, inline="always")
def _with_vdw(fx, fy, fz, delta, nx, ny, nz, prm):
    """The force ``f`` on i plus the van der Waals attraction (:func:`_vdw`) along ``n``."""
    fa = _vdw(delta, prm)
    return fx - fa * nx, fy - fa * ny, fz - fa * nz


@njit(cache=True, fastmath=_FM, inline="always")
def _add_torque(tq, i, x, y, z):
    """Add the torque ``(x, y, z)`` [N m] to particle i (in 2D its z component only)."""
    if DIM == 3:
        tq[i, 0] += x
        tq[i, 1] += y
        tq[i, 2] += z
    else:
        tq[i, 0] += z


@njit(cache=True, inline="always")
def _record(rec_f, rec_d, c, delta, fx, fy, fz):
    """Record entry ``c`` of a contact list: the force on i [N] and the overlap [m]."""
    rec_d[c] = delta
    rec_f[c, 0] = fx
    rec_f[c, 1] = fy
    if DIM == 3:
        rec_f[c, 2] = fz


@njit(cache=True, inline="always")
def _entries(M, on):
    """The entries of a DIM x DIM matrix as 9 scalars, row by row (zeros beyond DIM, and all
    zeros unless ``on``): the pair loops keep the cell and its velocity gradient in registers."""
    e00 = e01 = e02 = e10 = e11 = e12 = e20 = e21 = e22 = 0.0
    if on:
        e00 = M[0, 0]
        e01 = M[0, 1]
        e10 = M[1, 0]
        e11 = M[1, 1]
        if DIM == 3:
            e02 = M[0, 2]
            e12 = M[1, 2]
            e20 = M[2, 0]
            e21 = M[2, 1]
            e22 = M[2, 2]
    return e00, e01, e02, e10, e11, e12, e20, e21, e22


@njit(cache=True, inline="always")
def _add_entries(M, e00, e01, e02, e10, e11, e12, e20, e21, e22):
    """Add 9 scalars (row by row) into the DIM x DIM matrix ``M``."""
    M[0, 0] += e00
    M[0, 1] += e01
    M[1, 0] += e10
    M[1, 1] += e11
    if DIM == 3:
        M[0, 2] += e02
        M[1, 2] += e12
        M[2, 0] += e20
        M[2, 1] += e21
        M[2, 2] += e22


@njit(cache=True, fastmath=_FM)
def _rows(lo, hi, p, f, tq, H, L, pairs, prm, dt, band, en, sig, rec, vir, rec_f, rec_d):
    """Pair forces of the rows ``lo <= i < hi`` of the list ``pairs``, for the particles ``p``
    (a :class:`~dem.layout.Particles`), added into ``f``, ``tq``, ``sig``, ``en``.

    Every list entry belongs to one row, so its history slot is written by one caller only;
    ``f``/``tq`` of the partners ``j`` may be any particle's: threads give their own buffers.
    ``band`` [m] bounds ``|vd| dt/2`` of every pair (0 without a dashpot): pairs closer than
    that to touching may receive a share of the dashpot (:func:`_dashpot`).
    Returns the largest overlap / smaller radius.
    """
    s, v, w, radius, mass, dv = p.s, p.v, p.w, p.radius, p.mass, p.dv
    start, nbr = pairs.start, pairs.index
    pt = _scalars(prm, 1.0)
    h00, h01, h02, h10, h11, h12, h20, h21, h22 = _entries(H, True)
    l00, l01, l02, l10, l11, l12, l20, l21, l22 = _entries(L, DEFORM)
    reach = 0.0
    if VDW:
        reach = prm[P_RVDW]
    if band > reach:
        reach = band
    maxov = 0.0
    s00 = s01 = s02 = s10 = s11 = s12 = s20 = s21 = s22 = 0.0
    for i in range(lo, hi):
        ri = radius[i]
        mi = mass[i]
        fix = 0.0
        fiy = 0.0
        fiz = 0.0
        tix = 0.0
        tiy = 0.0
        tiz = 0.0
        si0 = s[i, 0]
        si1 = s[i, 1]
        si2 = s[i, 2] if DIM == 3 else 0.0
        vix = v[i, 0]
        viy = v[i, 1]
        viz = v[i, 2] if DIM == 3 else 0.0
        dvi0 = dv[i, 0]
        dvi1 = dv[i, 1]
        dvi2 = dv[i, 2] if DIM == 3 else 0.0
        wix = wiy = wiz = 0.0
        if DIM == 3:
            wix = w[i, 0]
            wiy = w[i, 1]
            wiz = w[i, 2]
        else:
            wiz = w[i, 0]
        for c in range(start[i], start[i + 1]):
            j = nbr[c]
            d0 = _min_image(s[j, 0] - si0, PX)
            d1 = _min_image(s[j, 1] - si1, PY)
            d2 = 0.0
            if DIM == 3:
                d2 = _min_image(s[j, 2] - si2, PZ)
            lx = h00 * d0 + h01 * d1 + h02 * d2
            ly = h10 * d0 + h11 * d1 + h12 * d2
            lz = h20 * d0 + h21 * d1 + h22 * d2
            r2 = lx * lx + ly * ly + lz * lz
            rsum = ri + radius[j]
            cut = rsum + reach
            if r2 >= cut * cut:
                _forget(pairs, c, pt, en)
                if rec:
                    rec_d[c] = rsum - np.sqrt(r2)
                    for a in range(DIM):
                        rec_f[c, a] = 0.0
                continue
            dist = np.sqrt(r2)
            inv = 1.0 / dist
            nx = lx * inv
            ny = ly * inv
            nz = lz * inv
            delta = rsum - dist
            mj = mass[j]
            meff = mi * mj / (mi + mj)
            # relative velocity, including the affine flow of the cell: L (x_i - x_j) = -L l
            vrx = vix - v[j, 0]
            vry = viy - v[j, 1]
            vrz = 0.0
            if DIM == 3:
                vrz = viz - v[j, 2]
            if DEFORM:
                vrx -= l00 * lx + l01 * ly + l02 * lz
                vry -= l10 * lx + l11 * ly + l12 * lz
                vrz -= l20 * lx + l21 * ly + l22 * lz
            wjx = wjy = wjz = 0.0
            if DIM == 3:
                wjx = w[j, 0]
                wjy = w[j, 1]
                wjz = w[j, 2]
            else:
                wjz = w[j, 0]
            fx = fy = fz = 0.0
            dvn = (
                (dvi0 - dv[j, 0]) * nx
                + (dvi1 - dv[j, 1]) * ny
                + ((dvi2 - dv[j, 2]) * nz if DIM == 3 else 0.0)
            )
            rj = radius[j]
            aeff = ri * rj / rsum
            if delta > 0.0:
                ov = delta / min(ri, rj)
                if ov > maxov:
                    maxov = ov
                fx, fy, fz, qix, qiy, qiz, qjx, qjy, qjz, fel = _contact(
                    delta,
                    (nx, ny, nz),
                    (vrx, vry, vrz),
                    (wix, wiy, wiz),
                    (wjx, wjy, wjz),
                    ri,
                    rj,
                    meff,
                    aeff,
                    pt,
                    pairs,
                    c,
                    dt,
                    en,
                    dvn,
                )
                tix += qix
                tiy += qiy
                tiz += qiz
                _add_torque(tq, j, qjx, qjy, qjz)
            else:
                # just outside contact: the dashpot's share of the step's interval. It is
                # applied to both particles but is no contact: not recorded, not in the
                # contact virial (so the recorded network and the stress stay consistent)
                near, fd = _opened(
                    pairs,
                    c,
                    delta,
                    vrx * nx + vry * ny + vrz * nz + dvn,
                    meff,
                    aeff,
                    pt,
                    dt,
                    band,
                    en,
                )
                if near:
                    fix -= fd * nx
                    fiy -= fd * ny
                    fiz -= fd * nz
                    f[j, 0] += fd * nx
                    f[j, 1] += fd * ny
                    if DIM == 3:
                        f[j, 2] += fd * nz
            if VDW:
                fx, fy, fz = _with_vdw(fx, fy, fz, delta, nx, ny, nz, pt)
            fix += fx
            fiy += fy
            fiz += fz
            f[j, 0] -= fx
            f[j, 1] -= fy
            if DIM == 3:
                f[j, 2] -= fz
            if vir:
                s00 -= fx * lx
                s01 -= fx * ly
                s10 -= fy * lx
                s11 -= fy * ly
                if DIM == 3:
                    s02 -= fx * lz
                    s12 -= fy * lz
                    s20 -= fz * lx
                    s21 -= fz * ly
                    s22 -= fz * lz
            if rec:
                _record(rec_f, rec_d, c, delta, fx, fy, fz)
        f[i, 0] += fix
        f[i, 1] += fiy
        if DIM == 3:
            f[i, 2] += fiz
        _add_torque(tq, i, tix, tiy, tiz)
    _add_entries(sig, s00, s01, s02, s10, s11, s12, s20, s21, s22)
    return maxov


@njit(cache=True, fastmath=_FM)
def _walls(p, cell, walls, wl, prm, dt, band, out, rec):
    """Wall contact forces of the list ``wl`` (same laws, the wall flat and infinitely
    massive), added into ``p.f``, ``p.tq``, ``cell.sig``, ``out.en`` and ``walls.force``; a
    wall with ``walls.friction[w] == 0`` is frictionless (the normal law alone). With
    ``band > 0`` (a dashpot) a particle just short of a wall receives its share of the
    dashpot, as a pair. With ``rec`` the entries' forces and overlaps go to ``out``."""
    s, v, w, f, tq, radius, mass, dv = p.s, p.v, p.w, p.f, p.tq, p.radius, p.mass, p.dv
    H, L, sig = cell.H, cell.L, cell.sig
    wall_n, wall_p, wall_v = walls.normal, walls.position, walls.velocity
    wall_f, wall_fric = walls.force, walls.friction
    wstart, wi = wl.start, wl.index
    en, rec_wf, rec_wd = out.en, out.wall_force, out.wall_overlap
    pt1 = _scalars(prm, 1.0)
    pt0 = _scalars(prm, 0.0)
    h00, h01, h02, h10, h11, h12, h20, h21, h22 = _entries(H, True)
    l00, l01, l02, l10, l11, l12, l20, l21, l22 = _entries(L, DEFORM)
    maxov = 0.0
    s00 = s01 = s02 = s10 = s11 = s12 = s20 = s21 = s22 = 0.0
    # ---- planar walls: same contact laws, wall as infinitely massive and flat ----
    if WALLS:
        nw = wall_n.shape[0]
        for wv in range(nw):
            for a in range(DIM):
                wall_f[wv, a] = 0.0
            # a frictionless wall: the normal law alone (zero friction coefficients)
            pt = pt1 if wall_fric[wv] != 0.0 else pt0
            nwx = wall_n[wv, 0]
            nwy = wall_n[wv, 1]
            nwz = wall_n[wv, 2] if DIM == 3 else 0.0
            for c in range(wstart[wv], wstart[wv + 1]):
                i = wi[c]
                ri = radius[i]
                xi = h00 * s[i, 0] + h01 * s[i, 1]
                yi = h10 * s[i, 0] + h11 * s[i, 1]
                zi = 0.0
                if DIM == 3:
                    xi += h02 * s[i, 2]
                    yi += h12 * s[i, 2]
                    zi = h20 * s[i, 0] + h21 * s[i, 1] + h22 * s[i, 2]
                gap = nwx * xi + nwy * yi + nwz * zi - wall_p[wv]
                delta = ri - gap
                # n from the particle towards the wall
                nx = -nwx
                ny = -nwy
                nz = -nwz
                vrx = v[i, 0] - wall_v[wv, 0]
                vry = v[i, 1] - wall_v[wv, 1]
                vrz = 0.0
                if DIM == 3:
                    vrz = v[i, 2] - wall_v[wv, 2]
                if DEFORM:
                    vrx += l00 * xi + l01 * yi + l02 * zi
                    vry += l10 * xi + l11 * yi + l12 * zi
                    vrz += l20 * xi + l21 * yi + l22 * zi
                wix = wiy = wiz = 0.0
                if DIM == 3:
                    wix = w[i, 0]
                    wiy = w[i, 1]
                    wiz = w[i, 2]
                else:
                    wiz = w[i, 0]
                fx = fy = fz = 0.0
                dvn = dv[i, 0] * nx + dv[i, 1] * ny + (dv[i, 2] * nz if DIM == 3 else 0.0)
                if delta > 0.0:
                    ov = delta / ri
                    if ov > maxov:
                        maxov = ov
                    fx, fy, fz, qix, qiy, qiz, qjx, qjy, qjz, fel = _contact(
                        delta,
                        (nx, ny, nz),
                        (vrx, vry, vrz),
                        (wix, wiy, wiz),
                        (0.0, 0.0, 0.0),
                        ri,
                        0.0,
                        mass[i],
                        ri,
                        pt,
                        wl,
                        c,
                        dt,
                        en,
                        dvn,
                    )
                    _add_torque(tq, i, qix, qiy, qiz)
                else:
                    # as for pairs: applied (and felt by the wall), not recorded
                    near, fd = _opened(
                        wl,
                        c,
                        delta,
                        vrx * nx + vry * ny + vrz * nz + dvn,
                        mass[i],
                        ri,
                        pt,
                        dt,
                        band,
                        en,
                    )
                    if near:
                        f[i, 0] -= fd * nx
                        f[i, 1] -= fd * ny
                        wall_f[wv, 0] += fd * nx
                        wall_f[wv, 1] += fd * ny
                        if DIM == 3:
                            f[i, 2] -= fd * nz
                            wall_f[wv, 2] += fd * nz
                if VDW:
                    fx, fy, fz = _with_vdw(fx, fy, fz, delta, nx, ny, nz, pt)
                f[i, 0] += fx
                f[i, 1] += fy
                wall_f[wv, 0] -= fx
                wall_f[wv, 1] -= fy
                if DIM == 3:
                    f[i, 2] += fz
                    wall_f[wv, 2] -= fz
                # moment arm of a wall contact: x_c - x_i = gap n (one particle only)
                bl = gap
                if ENERGY and DEFORM:
                    xc = (xi + gap * nx, yi + gap * ny, zi + gap * nz)
                    fc = (fx, fy, fz)
                    for a in range(DIM):
                        for b in range(DIM):
                            en[E_XW + 3 * a + b] += fc[a] * xc[b]
                s00 -= fx * nx * bl
                s01 -= fx * ny * bl
                s10 -= fy * nx * bl
                s11 -= fy * ny * bl
                if DIM == 3:
                    s02 -= fx * nz * bl
                    s12 -= fy * nz * bl
                    s20 -= fz * nx * bl
                    s21 -= fz * ny * bl
                    s22 -= fz * nz * bl
                if rec:
                    _record(rec_wf, rec_wd, c, delta, fx, fy, fz)
    _add_entries(sig, s00, s01, s02, s10, s11, s12, s20, s21, s22)
    return maxov


@njit(cache=True, inline="always")
def _clear_contact_energies(en):
    """Clear the energy slots that hold the value of the last force evaluation."""
    if ENERGY:
        en[E_ELASTIC] = 0.0
        for k in range(9):
            en[E_XW + k] = 0.0


@njit(cache=True, fastmath=_FM)
def forces(p, cell, pairs, prm, dt, band, out, rec, vir):
    """All pair contact forces and torques (walls: :func:`_walls`, called after it by
    :func:`run`); returns the largest overlap relative to the smaller radius.

    ``p.dv`` (N, d) is each particle's predicted velocity change over the coming half kick,
    ``dt/2 (2 f(t) - f(t - dt)) / m``, used by the dashpots (see :func:`_contact`).

    ``cell.sig`` receives the contact virial sum ``-sum_c f_ij (x) l_ij`` (not divided by
    volume; compression positive; summed only with ``vir``). With ``rec`` the force on i and the
    overlap of every list entry are written to ``out.pair_force``, ``out.pair_overlap``.
    ``p.f`` and ``p.tq`` are added to: the caller clears them.
    """
    N = p.s.shape[0]
    sig = cell.sig
    for a in range(DIM):
        for b in range(DIM):
            sig[a, b] = 0.0
    _clear_contact_energies(out.en)
    return _rows(
        0,
        N,
        p,
        p.f,
        p.tq,
        cell.H,
        cell.L,
        pairs,
        prm,
        dt,
        band,
        out.en,
        sig,
        rec,
        vir,
        out.pair_force,
        out.pair_overlap,
    )


@njit(cache=True, fastmath=_FM, parallel=True)
def forces_threaded(p, cell, pairs, prm, dt, band, out, rec, vir):
    """:func:`forces` on ``T = fb.shape[0]`` threads (``fb, tb, sb, eb, ob = out.threads``):
    each takes a block of list rows with about the same number of entries and adds into its
    own buffers (``sb``, ``eb``; forces and torques: thread 0 into ``p.f``, ``p.tq`` (cleared by
    the caller), thread t > 0 into ``fb[t]``, ``tb[t]``, which are then added per particle and
    cleared): no two threads write the same memory."""
    f, tq = p.f, p.tq
    start = pairs.start
    H, L = cell.H, cell.L
    en, rec_f, rec_d = out.en, out.pair_force, out.pair_overlap
    fb, tb, sb, eb, ob = out.threads
    N = p.s.shape[0]
    T = fb.shape[0]
    npair = start[N]
    for t in prange(T):
        # the rows of block t: the entries [t npair / T, (t + 1) npair / T)
        lo = np.searchsorted(start, (t * npair) // T, side="left")
        hi = np.searchsorted(start, ((t + 1) * npair) // T, side="left")
        if t == 0:
            lo = 0
        if t == T - 1:
            hi = N
        for a in range(DIM):
            for b in range(DIM):
                sb[t, a, b] = 0.0
        for k in range(NEN):
            eb[t, k] = 0.0
        ob[t] = _rows(
            lo,
            hi,
            p,
            f if t == 0 else fb[t],
            tq if t == 0 else tb[t],
            H,
            L,
            pairs,
            prm,
            dt,
            band,
            eb[t],
            sb[t],
            rec,
            vir,
            rec_f,
            rec_d,
        )
    # the other threads' buffers added per particle, each cleared for the next call as it is read
    for i in prange(N):
        for a in range(DIM):
            acc = f[i, a]
            for t in range(1, T):
                acc += fb[t, i, a]
                fb[t, i, a] = 0.0
            f[i, a] = acc
        for a in range(ROT):
            acc = tq[i, a]
            for t in range(1, T):
                acc += tb[t, i, a]
                tb[t, i, a] = 0.0
            tq[i, a] = acc
    maxov = 0.0
    sig = cell.sig
    for a in range(DIM):
        for b in range(DIM):
            acc = 0.0
            for t in range(T):
                acc += sb[t, a, b]
            sig[a, b] = acc
    if ENERGY:
        _clear_contact_energies(en)
        for t in range(T):
            en[E_DISS] += eb[t, E_DISS]
            en[E_ELASTIC] += eb[t, E_ELASTIC]
    for t in range(T):
        maxov = max(maxov, ob[t])
    return maxov


@njit(cache=True)
def _volume(H):
    return abs(np.linalg.det(H))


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


@njit(cache=True)
def _rebuild(buf, s, H, radius, walls, lists, reach, info):
    """Rebuild the pair (and wall) lists from buffer ``buf`` of ``lists`` (a
    :class:`~dem.layout.Lists`) into the other one, carrying the history over, and take the
    Verlet references; False on overflow (``info`` says which list needs how much)."""
    npair = build_neighbors(
        s,
        H,
        radius,
        lists.level,
        lists.level_cut,
        lists.skin,
        reach,
        lists.pairs[buf],
        lists.pairs[1 - buf],
    )
    if npair < 0:
        info[I_PAIRS] = -npair
        info[I_STATUS] = NL_OVERFLOW
        return False
    info[I_PAIRS] = npair
    if WALLS:
        nwl = build_wall_list(
            s,
            H,
            radius,
            walls.normal,
            walls.position,
            lists.skin,
            reach,
            lists.walls[buf],
            lists.walls[1 - buf],
        )
        if nwl < 0:
            info[I_WALL_PAIRS] = -nwl
            info[I_STATUS] = WALL_OVERFLOW
            return False
        info[I_WALL_PAIRS] = nwl
        for wv in range(walls.position.shape[0]):
            lists.wall_ref[wv] = walls.position[wv]
    N = s.shape[0]
    for i in range(N):
        for a in range(DIM):
            lists.s_ref[i, a] = s[i, a]
    for a in range(DIM):
        for b in range(DIM):
            lists.H_ref[a, b] = H[a, b]
    info[I_BUILDS] += 1
    return True


@njit(cache=True, fastmath=_FM, inline="always")
def _moved2(i, s, s_ref, H):
    """Squared distance [m^2] particle i moved since the list build, in the cell ``H``."""
    d0 = _min_image(s[i, 0] - s_ref[i, 0], PX)
    d1 = _min_image(s[i, 1] - s_ref[i, 1], PY)
    d2 = 0.0
    if DIM == 3:
        d2 = _min_image(s[i, 2] - s_ref[i, 2], PZ)
    dd = 0.0
    for a in range(DIM):
        xa = H[a, 0] * d0 + H[a, 1] * d1
        if DIM == 3:
            xa += H[a, 2] * d2
        dd += xa * xa
    return dd


@njit(cache=True, fastmath=_FM)
def _disp2(lo, hi, s, s_ref, H):
    """Largest squared displacement [m^2] of particles ``lo <= i < hi`` since the list build."""
    dmax2 = 0.0
    for i in range(lo, hi):
        dmax2 = max(dmax2, _moved2(i, s, s_ref, H))
    return dmax2


@njit(cache=True)
def _list_stale(dmax2, H, H_ref, wall_p, wall_p_ref, skin, cut_max, band):
    """Verlet criterion at the current positions: could some pair have closed in by more than
    the skin since the build (``dmax2``: the largest squared displacement, plus the cell's
    deformation acting on the longest list distance ``cut_max``), less the dashpots' band
    (pairs up to ``band`` apart must be listed)?"""
    dmax = np.sqrt(dmax2)
    strain = 0.0
    if DEFORM:
        Fm = H @ np.linalg.inv(H_ref)
        for a in range(DIM):
            for b in range(DIM):
                e = Fm[a, b] - (1.0 if a == b else 0.0)
                strain += e * e
        strain = np.sqrt(strain)
    if 2.0 * dmax + strain * cut_max + band > skin:
        return True
    if WALLS:
        for wv in range(wall_p.shape[0]):
            if abs(wall_p[wv] - wall_p_ref[wv]) + dmax + band > 0.5 * skin:
                return True
    return False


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


@njit(cache=True)
def run(nsteps, dt, need_build, rec, p, cell, walls, lists, prm, out):
    """Advance ``nsteps`` velocity-Verlet steps, the whole loop compiled.

    The records (:mod:`dem.layout`) are read and written in place: ``p`` the
    :class:`~dem.layout.Particles`, ``cell`` the :class:`~dem.layout.Cell`, ``walls`` the
    :class:`~dem.layout.Walls`, ``lists`` the :class:`~dem.layout.Lists`, ``out`` the
    :class:`~dem.layout.Output`; ``prm`` the :class:`~dem.layout.Param` vector. ``need_build``
    (0/1) forces a list build before the first step; with ``rec`` (0/1) the contacts of the
    last step are recorded into ``out``.

    With ``nsteps == 0`` it only (re)builds the lists and evaluates the forces at the current
    state with ``dt = 0`` (no spring increments): that primes a new run.

    Lists and histories are double buffered (``lists.pairs``, ``lists.walls``);
    ``info[I_BUFFER]`` says which is current (0 or 1) on entry and on return. ``out.info``
    receives the :class:`~dem.layout.Info` slots: steps done and rebuilds (accumulated),
    the current buffer, pairs and wall entries (or the capacity needed on overflow) and the
    status. Returns the largest overlap / radius seen.

    Stress-controlled cell axes (``cell.mask[a] != 0``) get
    ``L[a, a] = -gain * (target - sigma_aa)`` from the virial stress after each step
    (compression positive), clipped to ``+-max_rate``. Walls in mode 2 move along their normal
    with ``gain * (target - F)``, F the particles' push on the wall, clipped to ``max_velocity``.
    """
    s, v, w, f, tq, f_prev, dv = p.s, p.v, p.w, p.f, p.tq, p.f_prev, p.dv
    radius, mass, inertia, fixed = p.radius, p.mass, p.inertia, p.fixed
    H, L, sig = cell.H, cell.L, cell.sig
    wall_n, wall_p, wall_v, wall_f = (
        walls.normal,
        walls.position,
        walls.velocity,
        walls.force,
    )
    en, info = out.en, out.info
    s_ref = lists.s_ref
    N = s.shape[0]
    buf = info[I_BUFFER]
    fb, tb = out.threads[0], out.threads[1]
    reach = prm[P_RVDW] if VDW else 0.0
    skin = lists.skin
    nw = wall_n.shape[0]
    info[I_STATUS] = OK
    maxov_seen = 0.0
    rmax = 0.0
    for i in range(N):
        rmax = max(rmax, radius[i])
    cut_max = 2.0 * rmax + skin + reach
    prime = nsteps == 0
    hdt = 0.5 * dt
    pcell_old = _cell_power(sig, L, en) if DEFORM else 0.0
    T = fb.shape[0]
    part = np.zeros((T, 8))
    kin = np.zeros(DIM)
    ctrl_any = False
    if DEFORM:
        for a in range(DIM):
            ctrl_any = ctrl_any or cell.mask[a] != 0
    if THREADED:
        # the per-thread force buffers are cleared as they are summed: start them clear
        fb[:] = 0.0
        tb[:] = 0.0
    nrun = max(nsteps, 1)
    for step in range(nrun):
        last = step == nrun - 1
        record = rec != 0 and last
        # the virial is summed where it is used: stress control, the cell's power, the end
        vir = last or ctrl_any or (ENERGY and DEFORM)
        band = 0.0
        if prime:
            dmax2 = _disp2(0, N, s, s_ref, H)
            for i in range(N):
                for a in range(DIM):
                    dv[i, a] = 0.0
                    f_prev[i, a] = f[i, a]
                    f[i, a] = 0.0
                for a in range(ROT):
                    tq[i, a] = 0.0
        else:
            # ---- first half kick and drift, fused in one pass over the particles ----
            Hinv = np.linalg.inv(H)
            if DEFORM:
                # dH/dt = L H over the step, to second order in dt
                LH = L @ H
                LLH = L @ LH
                for a in range(DIM):
                    for b in range(DIM):
                        H[a, b] += dt * LH[a, b] + 0.5 * dt * dt * LLH[a, b]
            if WALLS:
                for wv in range(nw):
                    vn = 0.0
                    for a in range(DIM):
                        vn += wall_v[wv, a] * wall_n[wv, a]
                    wall_p[wv] += vn * dt
            dmax2, pg, pp, umax2 = _first_pass(
                s, v, w, f, tq, f_prev, dv, mass, inertia, fixed, Hinv, H, s_ref, dt, prm, part
            )
            if ENERGY:
                en[E_GRAV] += dt * pg
                en[E_PRESC] += hdt * pp
            if prm[P_DAMP] != 0.0:
                # |vd| dt/2 of any pair is below this: two particles' predicted speeds, plus
                # the affine flow over the longest list distance
                lnorm = 0.0
                if DEFORM:
                    for a in range(DIM):
                        for b in range(DIM):
                            lnorm += L[a, b] * L[a, b]
                    lnorm = np.sqrt(lnorm)
                band = hdt * (2.0 * np.sqrt(umax2) + lnorm * cut_max)
        # ---- Verlet list: rebuilt when some pair may have closed in by more than the skin ----
        rebuild = need_build != 0 or _list_stale(
            dmax2, H, lists.H_ref, wall_p, lists.wall_ref, skin, cut_max, band
        )
        need_build = 0
        if rebuild:
            if not _rebuild(buf, s, H, radius, walls, lists, reach, info):
                break
            buf = 1 - buf
        pw_old = 0.0
        if ENERGY and WALLS:
            for wv in range(nw):
                for a in range(DIM):
                    pw_old -= wall_f[wv, a] * wall_v[wv, a]
        fdt = 0.0 if prime else dt
        if THREADED:
            maxov = forces_threaded(p, cell, lists.pairs[buf], prm, fdt, band, out, record, vir)
        else:
            maxov = forces(p, cell, lists.pairs[buf], prm, fdt, band, out, record, vir)
        if WALLS:
            mw = _walls(p, cell, walls, lists.walls[buf], prm, fdt, band, out, record)
            maxov = max(maxov, mw)
        if maxov > maxov_seen:
            maxov_seen = maxov
        if prime:
            break
        # ---- second half kick, with the sums the controllers and the checks need ----
        pp, ke, tot = _second_pass(
            s, v, w, f, tq, mass, inertia, fixed, hdt, prm, kin, ctrl_any, part
        )
        if ENERGY:
            en[E_PRESC] += hdt * pp
            if WALLS:
                pw_new = 0.0
                for wv in range(nw):
                    for a in range(DIM):
                        pw_new -= wall_f[wv, a] * wall_v[wv, a]
                en[E_WALL] += 0.5 * (pw_old + pw_new) * dt
            if DEFORM:
                pc = _cell_power(sig, L, en)
                en[E_CELL] += 0.5 * (pcell_old + pc) * dt
                pcell_old = pc
        info[I_STEPS] += 1
        # ---- controllers, from the same virial stress that is written out ----
        if DEFORM and ctrl_any:
            vol = _volume(H)
            for a in range(DIM):
                if cell.mask[a] != 0:
                    saa = (sig[a, a] + kin[a]) / vol
                    rate = -cell.gain[a] * (cell.target[a] - saa)
                    rate = min(max(rate, -cell.max_rate[a]), cell.max_rate[a])
                    L[a, a] = rate
            pcell_old = _cell_power(sig, L, en)
        if WALLS:
            for wv in range(nw):
                if walls.mode[wv] == 2:
                    fnw = 0.0
                    for a in range(DIM):
                        fnw -= wall_f[wv, a] * wall_n[wv, a]
                    vel = walls.gain[wv] * (walls.target[wv] - fnw)
                    vel = min(max(vel, -walls.max_velocity[wv]), walls.max_velocity[wv])
                    for a in range(DIM):
                        wall_v[wv, a] = vel * wall_n[wv, a]
        # ---- blow-up detection ----
        if ENERGY:
            held = en[E_ELASTIC] + en[E_DISS] + ke
            work = en[E_WALL] + en[E_CELL] + en[E_GRAV] + en[E_PRESC]
            turnover = en[E_START] + abs(work) + en[E_DISS]
            if held - en[E_START] - work > E_TOL * turnover + en[E_FLOOR]:
                info[I_STATUS] = BLOWUP_ENERGY
                break
        if maxov > prm[P_MAXOVL]:
            info[I_STATUS] = BLOWUP_OVERLAP
            break
        if not np.isfinite(tot):
            info[I_STATUS] = BLOWUP_NAN
            break
    info[I_BUFFER] = buf
    return maxov_seen


@njit(cache=True)
def rebuild_only(particles, cell, walls, lists, reach, info):
    """Rebuild the lists from the current buffer into the other one (history carried over),
    touching neither forces nor history values: a restart continues bit for bit."""
    info[I_STATUS] = OK
    ok = _rebuild(info[I_BUFFER], particles.s, cell.H, particles.radius, walls, lists, reach, info)
    if ok:
        info[I_BUFFER] = 1 - info[I_BUFFER]
    return ok
