"""Numba scatter kernel: particle and contact-segment sums onto a regular grid.

One routine, :func:`scatter`, adds for every item ``k`` (a particle, a contact point, or a
contact segment from ``start[k]`` to ``start[k] + seg[k]``) its properties times the kernel
(``phi`` at a point, or its exact line integral ``psi`` along a segment) to the grid
points within its support, and optionally ``gprops`` times the kernel gradient. The cost
is O(N x kernel support): the grid-index range covered by an item is computed directly from
the grid's origin and spacing (a regular grid is its own bin structure), so no far-apart
pair of item and grid point is ever visited.

Periodic images are not handled here: the caller passes the images (ghosts) that reach the
grid (:func:`periodic_images`), so the kernel is the same for orthorhombic and sheared
(tilted, Lees-Edwards) cells, and any cutoff is allowed.

Parallelism without races or per-thread buffers (STYLE.md): the grid is cut into chunks of
planes along its longest axis, and each chunk (one per ``prange`` iteration, several per
thread) is owned by one thread, which adds the contributions of every item that reaches it,
clipped to its own planes. No grid point is written by two threads, there is one output
array and one parallel launch, and no kernel value is computed twice (only the index range
of an item that straddles two chunks is). Items are sorted by grid cell (locality); every
grid point sums its items in that one order whatever the number of chunks or threads, so
the results on 1 and n threads are bit-identical.

Everything is 3D: 2D data are padded with ``z = 0`` and a grid with a single ``z`` point;
the kernel normalisation carries the dimension.
"""

from __future__ import annotations

import itertools
import math

import numba as nb
import numpy as np

from micromacro.cg.kernels import _dphi_over_r, _phi, _psi


@nb.njit(cache=True, inline="always")
def _index_range(lo, hi, origin, h, n):
    """Grid indices k with lo <= origin + k h <= hi, as [k0, k1)."""
    if n == 1:
        if lo <= origin <= hi:
            return 0, 1
        return 0, 0
    k0 = int(math.ceil((lo - origin) / h))
    k1 = int(math.floor((hi - origin) / h)) + 1
    if k0 < 0:
        k0 = 0
    if k1 > n:
        k1 = n
    return k0, k1


@nb.njit(cache=True, inline="always")
def _scatter_one(k, start, seg, props, gprops, segments, origin, spacing, shape, kind, w, c, a,
                 lim_lo, lim_hi, out, gout):  # fmt: skip
    """Add item k's contribution to out (G, P) and gout (G, Pg, 3), on the grid-index box
    [lim_lo, lim_hi) only."""
    np_ = props.shape[1]
    npg = gprops.shape[1]
    ny, nz = shape[1], shape[2]
    c2 = c * c
    x0, y0, z0 = start[k, 0], start[k, 1], start[k, 2]
    bx, by, bz = 0.0, 0.0, 0.0
    if segments:
        bx, by, bz = seg[k, 0], seg[k, 1], seg[k, 2]
    ix0, ix1 = _index_range(min(x0, x0 + bx) - c, max(x0, x0 + bx) + c, origin[0], spacing[0],
                            shape[0])  # fmt: skip
    ix0, ix1 = max(ix0, lim_lo[0]), min(ix1, lim_hi[0])
    if ix1 <= ix0:
        return
    iy0, iy1 = _index_range(min(y0, y0 + by) - c, max(y0, y0 + by) + c, origin[1], spacing[1], ny)
    iy0, iy1 = max(iy0, lim_lo[1]), min(iy1, lim_hi[1])
    if iy1 <= iy0:
        return
    iz0, iz1 = _index_range(min(z0, z0 + bz) - c, max(z0, z0 + bz) + c, origin[2], spacing[2], nz)
    iz0, iz1 = max(iz0, lim_lo[2]), min(iz1, lim_hi[2])
    r2 = 0.0
    for ix in range(ix0, ix1):
        dx = origin[0] + ix * spacing[0] - x0
        for iy in range(iy0, iy1):
            dy = origin[1] + iy * spacing[1] - y0
            dxy = dx * dx + dy * dy
            if not segments and dxy >= c2:
                continue
            base = (ix * ny + iy) * nz
            for iz in range(iz0, iz1):
                dz = origin[2] + iz * spacing[2] - z0
                if segments:
                    val = _psi(-dx, -dy, -dz, bx, by, bz, kind, w, c, a)
                    if val == 0.0:
                        continue
                else:
                    r2 = dxy + dz * dz
                    if r2 >= c2:
                        continue
                    val = _phi(r2, kind, w, c, a)
                g = base + iz
                for q in range(np_):
                    out[g, q] += val * props[k, q]
                if npg > 0:
                    dp = _dphi_over_r(r2, kind, w, c, a)
                    for q in range(npg):
                        v = dp * gprops[k, q]
                        gout[g, q, 0] += v * dx
                        gout[g, q, 1] += v * dy
                        gout[g, q, 2] += v * dz


@nb.njit(cache=True, parallel=True)
def _scatter_chunks(start, seg, props, gprops, segments, order, first, last, row_lo, row_hi, axis,
                    origin, spacing, shape, kind, w, c, a, out, gout):  # fmt: skip
    for ch in nb.prange(row_lo.size):
        lim_lo = np.zeros(3, np.int64)
        lim_hi = shape.copy()
        lim_lo[axis] = row_lo[ch]
        lim_hi[axis] = row_hi[ch]
        for idx in range(first[ch], last[ch]):
            _scatter_one(order[idx], start, seg, props, gprops, segments, origin, spacing, shape,
                         kind, w, c, a, lim_lo, lim_hi, out, gout)  # fmt: skip


def scatter(start, props, origin, spacing, shape, kernel_params, *, seg=None, gprops=None):
    """Sum item properties times the kernel onto a regular grid (race-free, threaded).

    Parameters
    ----------
    start : (N, 3) float64
        Item positions (points) or segment starts, m (2D: z = 0).
    props : (N, P) float64
        Values to spread; ``out[g] = sum_k props[k] phi(r_g - start_k)`` for points, and with
        ``psi_k(r) = int_0^1 phi(r - start_k - s seg_k) ds`` for segments.
    origin, spacing : (3,) float64
        Grid point ``(i, j, l)`` is ``origin + (i, j, l) * spacing``.
    shape : (3,) int64
    kernel_params : (kind, w, c, a)
        From :meth:`micromacro.cg.kernels.Kernel.params`.
    seg : (N, 3) float64, optional
        Segment vectors (m); points if omitted.
    gprops : (N, Pg) float64, optional
        Points only: ``gout[g] = sum_k gprops[k] grad phi(r_g - start_k)`` (1/m).

    Returns
    -------
    out : (G, P) float64, gout : (G, Pg, 3) float64 with ``G = prod(shape)`` (x slowest).
    The number of threads is Numba's current setting.
    """
    kind, w, c, a = kernel_params
    start = np.ascontiguousarray(start, dtype=np.float64)
    props = np.ascontiguousarray(props, dtype=np.float64)
    n = start.shape[0]
    segments = seg is not None
    seg = np.zeros((0, 3)) if seg is None else np.ascontiguousarray(seg, dtype=np.float64)
    if gprops is None or segments:
        gprops = np.zeros((n, 0))
    gprops = np.ascontiguousarray(gprops, dtype=np.float64)
    shape = np.asarray(shape, dtype=np.int64)
    origin = np.asarray(origin, dtype=np.float64)
    spacing = np.asarray(spacing, dtype=np.float64)
    g_total = int(np.prod(shape))
    out = np.zeros((g_total, props.shape[1]))
    gout = np.zeros((g_total, gprops.shape[1], 3))
    if n == 0:
        return out, gout
    order, first, last, row_lo, row_hi, axis = _chunks(
        start, seg if segments else None, origin, spacing, shape, c, 4 * nb.get_num_threads()
    )
    _scatter_chunks(start, seg, props, gprops, segments, order, first, last, row_lo, row_hi, axis,
                    origin, spacing, shape, int(kind), float(w), float(c), float(a), out,
                    gout)  # fmt: skip
    return out, gout


def _chunks(start, seg, origin, spacing, shape, c, nchunks):
    """Sort the items by grid cell and cut the grid into chunks of planes along its longest
    axis; for each chunk, the range of sorted items that can reach it.

    Returns ``order`` (item indices, x-cell slowest), ``first``/``last`` (per chunk, a
    range into ``order``), ``row_lo``/``row_hi`` (the chunk's planes) and the axis.
    """
    axis = int(np.argmax(shape))
    n_axis = int(shape[axis])
    lo = start if seg is None else np.minimum(start, start + seg)
    ext = 0.0 if seg is None else float(np.abs(seg[:, axis]).max())
    h = np.where(shape > 1, spacing, np.inf)
    cells = np.floor((lo - origin) / h)
    cells = np.clip(np.nan_to_num(cells), -1, shape).astype(np.int64)
    # sort key: the cell along the chunk axis first, then the other two (x-major layout)
    others = [a for a in range(3) if a != axis]
    m = shape + 2
    key = ((cells[:, axis] + 1) * m[others[0]] + cells[:, others[0]] + 1) * m[others[1]] + (
        cells[:, others[1]] + 1
    )
    order = np.argsort(key, kind="stable").astype(np.int64)
    sorted_cell = cells[order, axis]
    nch = max(1, min(int(nchunks), n_axis))
    bounds = np.linspace(0, n_axis, nch + 1).round().astype(np.int64)
    row_lo, row_hi = bounds[:-1], bounds[1:]
    if n_axis > 1:
        reach_lo = (c + ext) / spacing[axis]
        reach_hi = c / spacing[axis]
        kmin = np.floor(row_lo - reach_lo).astype(np.int64) - 1
        kmax = np.floor(row_hi - 1 + reach_hi).astype(np.int64) + 1
    else:
        kmin = np.full(nch, -2, np.int64)
        kmax = np.full(nch, n_axis + 2, np.int64)
    first = np.searchsorted(sorted_cell, kmin, side="left").astype(np.int64)
    last = np.searchsorted(sorted_cell, kmax, side="right").astype(np.int64)
    return order, first, last, row_lo, row_hi, axis


def image_shifts(cell, periodic, lo, hi, reach, extent_lo, extent_hi):
    """Lattice vectors ``H n`` whose images of the items can reach the box [lo, hi].

    Parameters
    ----------
    cell : (d, d)
        Cell matrix H (columns = cell vectors), m.
    periodic : (d,) bool
        Only periodic cell vectors generate images.
    lo, hi : (d,)
        Box of the grid points, m.
    reach : float
        Cutoff plus the largest segment extent, m.
    extent_lo, extent_hi : (d,)
        Bounding box of the items themselves, m.

    Returns
    -------
    (S, d) float array of shifts, ``n = 0`` first, and the (S, d) integers n.
    """
    d = cell.shape[0]
    inv = np.linalg.inv(cell)
    # the items' bounding box, shifted by H n, must meet the grid box widened by reach
    corners = np.array(list(itertools.product(*[(0.0, 1.0)] * d)))
    a = np.asarray(lo) - reach - np.asarray(extent_hi)
    b = np.asarray(hi) + reach - np.asarray(extent_lo)
    # H n in [a, b]: bound n through the reduced coordinates of that box's corners
    s = (a + corners * (b - a)) @ inv.T
    nlo = np.where(periodic, np.floor(s.min(0)) - 1, 0).astype(int)
    nhi = np.where(periodic, np.ceil(s.max(0)) + 1, 0).astype(int)
    ns = np.array(
        list(itertools.product(*[range(x, y + 1) for x, y in zip(nlo, nhi, strict=True)]))
    )
    shifts = ns @ cell.T
    keep = np.all((shifts >= a - 1e-12 * np.abs(a).max()) & (shifts <= b + 1e-12 * np.abs(b).max()),
                  axis=1)  # fmt: skip
    keep |= np.all(ns == 0, axis=1)
    ns, shifts = ns[keep], shifts[keep]
    first = np.argsort(np.abs(ns).sum(1), kind="stable")
    return shifts[first], ns[first]


def periodic_images(cell, periodic, lo, hi, reach, start, seg=None):
    """The items and their periodic images that reach the grid box [lo, hi].

    Parameters
    ----------
    cell, periodic, lo, hi, reach
        As for :func:`image_shifts`.
    start : (N, d)
        Item positions (or segment starts), wrapped into the cell, m.
    seg : (N, d), optional
        Segment vectors, m.

    Returns
    -------
    index : (M,) int
        Source item of each image (the items themselves come first, all of them).
    shift : (M, d) float
        Lattice vector ``H n`` of each image, m (add it to ``start``).

    The velocity of an image in a cell deforming with velocity gradient L is
    ``v + L shift``.
    """
    start = np.asarray(start, float)
    d = start.shape[1]
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    if seg is None:
        elo = ehi = start
    else:
        elo, ehi = np.minimum(start, start + seg), np.maximum(start, start + seg)
    if start.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros((0, d))
    shifts, _ = image_shifts(cell, periodic, lo, hi, reach, elo.min(0), ehi.max(0))
    idx = [np.arange(start.shape[0])]
    sh = [np.zeros((start.shape[0], d))]
    for t in shifts[1:]:
        inside = np.all((elo + t <= hi + reach) & (ehi + t >= lo - reach), axis=1)
        k = np.flatnonzero(inside)
        if k.size:
            idx.append(k)
            sh.append(np.broadcast_to(t, (k.size, d)))
    return np.concatenate(idx), np.concatenate(sh)
