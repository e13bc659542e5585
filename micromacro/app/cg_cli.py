"""``micromacro cg``: coarse-grain a trajectory into fields, or average it over the cell.

Examples::

    micromacro cg run.nc -o fields.nc --kernel lucy --width 1e-3 --grid 32 32 32
    micromacro cg run.nc -o fields.nc --width 1e-3 --grid 64 64 --time-average --frames 10:
    micromacro cg run.nc -o avg.nc --average
    micromacro cg atoms.dump --local pairs.dump -o avg.nc --average --rattlers frictional
    micromacro cg atoms.dump --local pairs.dump -o fields.nc --width 1e-3 --grid 16 16 16

The grid: by default it follows each frame's cell (``--grid`` points per axis on the box
``[o, o + diag(H)]`` of every frame, a fundamental domain also of a sheared cell), so a
deforming cell is resolved frame by frame; if the cell changes, the output carries reduced
coordinates (see :mod:`micromacro.cg.stream`). ``--fixed-grid`` takes the first selected
frame's box for all frames, and ``--lower``/``--upper`` give a fixed box (m) explicitly.

The same from Python: :func:`micromacro.cg.stream.coarse_grain_trajectory` and
:func:`micromacro.averages.volume_average`.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import xarray as xr

from contracts.atomic import write_atomic


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="micromacro cg", description=__doc__.split("\n")[0])
    p.add_argument("trajectory", help="contract-1 netCDF file, or a LAMMPS atom dump")
    p.add_argument("-o", "--output", required=True, help="output netCDF file")
    p.add_argument("--local", help="LAMMPS local dump of contacts (with an atom dump)")
    p.add_argument("--local-columns", help='JSON map, e.g. {"i": "c_pp[1]", ...}')
    p.add_argument(
        "--dim", type=int, default=3, choices=(2, 3), help="dimension of a LAMMPS dump (2 or 3)"
    )
    p.add_argument("--dt", type=float, help="time step of a LAMMPS dump without ITEM: TIME (s)")
    p.add_argument(
        "--velocity-gradient",
        help="JSON d x d matrix: the imposed velocity gradient of a LAMMPS dump's deforming box "
        "(1/s, e.g. [[0, 2.0], [0, 0]] for simple shear u_x = 2 y); a dump does not record it",
    )
    p.add_argument("--kernel", default="lucy", choices=["gaussian", "lucy", "heaviside"])
    p.add_argument("--width", type=float, help="kernel width w (m)")
    p.add_argument("--cutoff", type=float, help="Gaussian cutoff (m), default 3w")
    p.add_argument("--grid", type=int, nargs="+", help="points per axis over the cell")
    p.add_argument("--lower", type=float, nargs="+", help="grid lower corner (m), default 0")
    p.add_argument("--upper", type=float, nargs="+", help="grid upper corner (m), default cell")
    p.add_argument(
        "--fixed-grid",
        action="store_true",
        help="one lab-frame grid on the first selected frame's cell (default: follow each cell)",
    )
    p.add_argument("--contact-point", action="store_true", help="contact-point approximation")
    p.add_argument("--frames", default=":", help="python slice of frames, e.g. 10: or ::2")
    p.add_argument("--time-average", action="store_true", help="average over the frames")
    p.add_argument("--average", action="store_true", help="cell averages instead of fields")
    p.add_argument(
        "--rattlers",
        default="auto",
        choices=["auto", "frictional", "frictionless"],
        help="rattler rule of --average: fewer than 2 contacts (frictional) or d + 1 "
        "(frictionless); auto: the trajectory's scene, else tangential contact forces "
        "(a dump with normal forces only looks frictionless)",
    )
    p.add_argument("--threads", type=int, help="Numba threads")
    p.add_argument("--no-progress", action="store_true")
    return p


def _slice(text: str) -> slice:
    parts = [int(x) if x else None for x in text.split(":")]
    if len(parts) == 1:
        return slice(parts[0], parts[0] + 1)
    return slice(*parts)


def main(argv: list[str] | None = None) -> int:
    """``micromacro cg TRAJECTORY``: coarse-grain a trajectory or dump; returns the exit code."""
    args = _parser().parse_args(argv)
    from micromacro.averages import trajectory_is_frictional, volume_average
    from micromacro.cg.fields import CellGrid, Grid
    from micromacro.cg.stream import coarse_grain_trajectory
    from micromacro.trajectory import get_frame, read_trajectory, write_trajectory

    src = Path(args.trajectory)
    try:
        frames = _slice(args.frames)
    except (ValueError, TypeError):
        print(f"micromacro cg: --frames: not a slice: {args.frames!r}", file=sys.stderr)
        return 2
    tmpdir = None
    if src.suffix != ".nc":
        from micromacro.readers import read_lammps_dump

        for what, name in (("trajectory", args.trajectory), ("--local", args.local)):
            if name is not None and not Path(name).is_file():
                print(f"micromacro cg: {what} {name!r}: no such file", file=sys.stderr)
                return 2

        try:
            cols = json.loads(args.local_columns) if args.local_columns else None
            grad = json.loads(args.velocity_gradient) if args.velocity_gradient else None
            ds = read_lammps_dump(
                src, args.local, dim=args.dim, dt=args.dt, local_columns=cols,
                velocity_gradient=grad,
            )  # fmt: skip
        except ValueError as err:  # also json.JSONDecodeError and DumpFormatError
            print(f"micromacro cg: {err}", file=sys.stderr)
            return 2
        tmpdir = tempfile.TemporaryDirectory()
        src = write_trajectory(ds, Path(tmpdir.name) / "trajectory.nc")
    ds = read_trajectory(src)
    try:
        if args.average:
            nf = ds.sizes["frame"]
            fric = (
                trajectory_is_frictional(ds)
                if args.rattlers == "auto"
                else args.rattlers == "frictional"
            )
            out = xr.concat(
                [volume_average(get_frame(ds, k), frictional=fric) for k in range(nf)[frames]],
                dim="time",
                join="outer",  # force-pdf bins differ between frames
            )
        else:
            if args.width is None or args.grid is None:
                print("micromacro cg: --width and --grid are required for fields", file=sys.stderr)
                return 2
            nf = ds.sizes["frame"]
            sel = list(range(nf))[frames]
            if not sel:
                print(f"micromacro cg: --frames: {args.frames!r} selects no frame", file=sys.stderr)
                return 2
            frame0 = get_frame(ds, sel[0])
            ds.close()
            d = frame0.dim
            n = args.grid * d if len(args.grid) == 1 else args.grid
            if len(n) != d:
                print(
                    f"micromacro cg: --grid: need 1 or {d} values, got {args.grid}", file=sys.stderr
                )
                return 2
            if args.lower is None and args.upper is None and not args.fixed_grid:
                grid = CellGrid(n)
            else:
                if args.lower is None or args.upper is None:
                    Grid.for_cell(frame0, n)  # refuses a cell whose box is no fundamental domain
                lo = frame0.origin
                hi = frame0.origin + np.diag(frame0.cell)
                lower = lo if args.lower is None else np.asarray(args.lower, float)
                upper = hi if args.upper is None else np.asarray(args.upper, float)
                if lower.shape != (d,) or upper.shape != (d,):
                    print(f"micromacro cg: --lower/--upper: need {d} values", file=sys.stderr)
                    return 2
                if not np.all(upper > lower):
                    print(
                        f"micromacro cg: --upper {' '.join(map(str, upper))} must exceed "
                        f"--lower {' '.join(map(str, lower))} on every axis (m)",
                        file=sys.stderr,
                    )
                    return 2
                grid = Grid.box(lower, upper, n, centred=True)
            opts = {"contact_point": args.contact_point, "threads": args.threads}
            if args.cutoff is not None:
                opts["cutoff"] = args.cutoff
            out = coarse_grain_trajectory(
                src,
                grid,
                args.kernel,
                args.width,
                frames=frames,
                time_average=args.time_average,
                progress=not args.no_progress,
                **opts,
            )
        out.attrs["command"] = "micromacro cg " + " ".join(argv or sys.argv[1:])
        write_atomic(args.output, out.to_netcdf)
    except (ValueError, NotImplementedError) as err:
        print(f"micromacro cg: {err}", file=sys.stderr)
        return 2
    finally:
        ds.close()
        if tmpdir is not None:
            tmpdir.cleanup()
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
