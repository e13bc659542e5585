"""Coarse-grain trajectories frame by frame (files larger than memory), optionally on Dask.

:func:`coarse_grain_trajectory` opens a contract-1 file lazily and loads one frame at a
time. With ``client`` (a ``dask.distributed.Client``, e.g. the one campaigns use) every
frame becomes a task that opens the file on the worker (the path must be visible there)
and returns the frame's raw sums; time averages are reduced as results arrive, per-frame
fields are concatenated along ``time`` in frame order.

The grid is either fixed in the lab frame (a :class:`~micromacro.cg.fields.Grid`) or follows
each frame's cell (a :class:`~micromacro.cg.fields.CellGrid`, for a deforming cell). With a
cell grid and a cell that changes between frames, the per-frame output has the reduced
coordinates ``(k + 1/2)/n`` (units "1") as its ``x, y[, z]`` index coordinates and the
points' positions as the coordinates ``x_position(time, x)`` ... (m); a time average is taken
at fixed reduced coordinates (co-moving) and its ``x, y[, z]`` are the time-averaged
positions (m). A cell that does not change gives the ordinary output (``x, y[, z]`` in m).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import xarray as xr

from micromacro.cg.fields import AXES, CellGrid, CoarseGrainer, Grid
from micromacro.trajectory import get_frame, read_trajectory


def _progress(items, show: bool, desc: str):
    """``items`` behind a tqdm bar when ``show`` (tqdm is imported only then)."""
    if not show:
        return items
    from tqdm.auto import tqdm

    return tqdm(items, desc=desc)


def _grid_of(grid, frame) -> Grid:
    return grid.for_frame(frame) if isinstance(grid, CellGrid) else grid


def _frame_sums(path, k, grid, kernel, width, options):
    ds = read_trajectory(path)
    try:
        frame = get_frame(ds, k)
        g = _grid_of(grid, frame)
        cg = CoarseGrainer(g, kernel, width, **options)
        return cg._raw_sums(frame), frame.time, g
    finally:
        ds.close()


def coarse_grain_trajectory(
    path: str | os.PathLike,
    grid: Grid,
    kernel: str = "lucy",
    width: float = 1.0,
    *,
    frames=None,
    time_average: bool = False,
    client=None,
    progress: bool = True,
    **options,
) -> xr.Dataset:
    """Coarse-grain the frames of a trajectory file.

    Parameters
    ----------
    path : path
        Contract-1 netCDF file.
    grid : Grid or CellGrid
        Fixed points (m), or a grid that follows each frame's cell (see the module text).
    kernel, width, **options
        As for :class:`micromacro.cg.CoarseGrainer`.
    frames : slice or sequence of int, optional
        Frames to use (default all).
    time_average : bool
        Return one time-averaged dataset (see :mod:`micromacro.cg.fields`) instead of one
        dataset per frame stacked along ``time``.
    client : dask.distributed.Client, optional
        Spread the frames over a Dask cluster. Use process workers with one thread each
        (HDF5 and Numba's default threading layer are not thread-safe); each task then runs
        the kernels on one Numba thread unless ``threads`` is given.
    progress : bool
        Show a tqdm progress bar.
    """
    path = Path(path)
    with read_trajectory(path) as ds:
        nf = ds.sizes["frame"]
    idx = list(range(nf))
    if isinstance(frames, slice):
        idx = idx[frames]
    elif frames is not None:
        idx = [int(k) % nf for k in np.atleast_1d(frames)]
    if not idx:
        raise ValueError(f"frames: selection {frames!r} is empty for {nf} frames")
    if not isinstance(grid, (Grid, CellGrid)):
        raise TypeError(f"grid: expected a Grid or CellGrid, got {type(grid).__name__}")
    if client is not None:
        options = dict(options)
        options["threads"] = options.get("threads") or 1
        futures = [
            client.submit(_frame_sums, str(path), k, grid, kernel, width, options, pure=False)
            for k in idx
        ]
        results = _gather(futures, progress)
    else:
        results = _local(path, idx, grid, kernel, width, options, progress)
    results = list(results)
    grids = [g for _, _, g in results]
    moving = any(
        not all(np.array_equal(a, b) for a, b in zip(g.axes, grids[0].axes, strict=True))
        for g in grids
    )
    if time_average:
        mean_grid = grids[0]
        if moving:
            mean_grid = Grid(tuple(np.mean([g.axes[a] for g in grids], axis=0)
                                   for a in range(grids[0].dim)))  # fmt: skip
        acc = CoarseGrainer(mean_grid, kernel, width, **options)
        for sums, t, _ in results:
            acc.add_sums(sums, [t])
        out = acc.fields
        out.attrs["grid"] = (
            "cell (co-moving, time average at fixed reduced coordinates)"
            if (moving)
            else ("cell" if isinstance(grid, CellGrid) else "fixed")
        )
        return out
    out = []
    for sums, t, g in results:
        one = CoarseGrainer(g, kernel, width, **options).add_sums(sums, [t]).fields
        if moving:
            one = _to_reduced(one, grid)
        out.append(one.expand_dims(time=[t]))
    merged = xr.concat(
        out, dim="time", coords="different", compat="equals", combine_attrs="drop_conflicts"
    )
    merged["time"].attrs.update({"units": "s", "long_name": "time"})
    merged.attrs["grid"] = (
        "cell (x, y[, z]: reduced coordinates; x_position ...: positions)"
        if moving
        else ("cell" if isinstance(grid, CellGrid) else "fixed")
    )
    return merged


def _to_reduced(ds: xr.Dataset, grid: CellGrid) -> xr.Dataset:
    """Relabel a frame's fields by reduced coordinates; positions become x_position, ..."""
    d = sum(a in ds.dims for a in AXES)
    red = grid.reduced(d)
    new = {}
    for a in AXES[:d]:
        new[f"{a}_position"] = (a, ds[a].values, {"units": "m", "long_name": f"{a} of the point"})
    ds = ds.assign_coords(new)
    return ds.assign_coords(
        {a: (a, s, {"units": "1", "long_name": f"reduced cell coordinate {a}"})
         for a, s in zip(AXES[:d], red, strict=True)}
    )  # fmt: skip


def _local(path, idx, grid, kernel, width, options, progress):
    """Frames one at a time from one open file handle."""
    fixed = None if isinstance(grid, CellGrid) else CoarseGrainer(grid, kernel, width, **options)
    with read_trajectory(path) as ds:
        offsets = np.concatenate([[0], np.cumsum(ds["contact_count"].values)])
        for k in _progress(idx, progress, "coarse-graining"):
            frame = get_frame(ds, k, offsets=offsets)
            g = _grid_of(grid, frame)
            cg = fixed or CoarseGrainer(g, kernel, width, **options)
            yield cg._raw_sums(frame), frame.time, g


def _gather(futures, progress):
    """Yield results in submission order (needed for stacking), releasing each when done."""
    for fut in _progress(futures, progress, "coarse-graining (dask)"):
        yield fut.result()
        fut.release()
