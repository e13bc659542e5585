"""Kernel part: neighbour search. The hierarchical cell grid (counting sort), the half Verlet
pair list and the wall list, each built into the other buffer of a double-buffered
:class:`~dem.layout.ContactList` with the contact history carried over, and the Verlet
criterion that says when to rebuild."""

# <imports>
import numpy as np
from numba import njit

from dem._kernel import (
    _FM,
    DEFORM,
    DIM,
    FRICTION,
    I_BUILDS,
    I_PAIRS,
    I_STATUS,
    I_WALL_PAIRS,
    NL_OVERFLOW,
    NORMAL,
    ORTHO,
    PX,
    PY,
    PZ,
    ROLLING,
    TORSION,
    WALL_OVERFLOW,
    WALLS,
    _entries,
    _min_image,
)

# </imports>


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
    contact was listed there; else a fresh (zero) history. Without a history (a frictionless
    linear or Hertz law) there is nothing to carry: the search is compiled out."""
    if not (FRICTION or ROLLING or TORSION or NORMAL == 2):
        return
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
    h00, h01, h02, h10, h11, h12, h20, h21, h22 = _entries(H, True)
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
def _counted(n, info, slot, overflow):
    """Store a list's length ``n`` in ``info[slot]``; a negative ``n`` (``-needed``) is an
    overflow: the length needed is stored and the status set to ``overflow``. True if listed."""
    if n < 0:
        info[slot] = -n
        info[I_STATUS] = overflow
        return False
    info[slot] = n
    return True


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
    if not _counted(npair, info, I_PAIRS, NL_OVERFLOW):
        return False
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
        if not _counted(nwl, info, I_WALL_PAIRS, WALL_OVERFLOW):
            return False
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
    if ORTHO:
        x0 = H[0, 0] * d0
        x1 = H[1, 1] * d1
        dd = x0 * x0 + x1 * x1
        if DIM == 3:
            x2 = H[2, 2] * d2
            dd += x2 * x2
        return dd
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
