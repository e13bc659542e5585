"""``micromacro vtk``: a trajectory's particles, contacts and cell as VTK files for ParaView.

Examples::

    micromacro vtk trajectory.nc --out vtk
    micromacro vtk trajectory.nc --out vtk --frames ::10

Writes ``particles.pvd``, ``contacts.pvd`` and ``cell.pvd`` (open them in ParaView: the
time controls then step through the frames) and one ``.vtu`` per frame of each; see
:mod:`micromacro.vtk_export` for the arrays and docs/paraview.md for a ParaView recipe. The same
from Python: :func:`micromacro.vtk_export.write_vtk`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="micromacro vtk", description=__doc__.split("\n")[0])
    p.add_argument("trajectory", help="contract-1 netCDF trajectory")
    p.add_argument("--out", help="output folder (default: TRAJECTORY's stem + _vtk beside it)")
    p.add_argument(
        "--frames", type=frame_slice, default=":", help="python slice of frames, e.g. 10: or ::2"
    )
    p.add_argument("--ascii", action="store_true", help="ASCII XML instead of compressed binary")
    return p


def frame_slice(text: str) -> slice:
    """``--frames`` as a slice (``"10:"``, ``"::2"``; one index ``"3"`` is that frame)."""
    from micromacro.app.cg_cli import _slice

    try:
        return _slice(text)
    except (ValueError, TypeError):
        raise argparse.ArgumentTypeError(f"not a slice: {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    """``micromacro vtk TRAJECTORY --out DIR``; returns the exit code."""
    args = _parser().parse_args(argv)
    from micromacro.vtk_export import write_vtk

    src = Path(args.trajectory)
    out = Path(args.out) if args.out else src.with_name(src.stem + "_vtk")
    files = write_vtk(src, out, frames=args.frames, binary=not args.ascii)
    n = (len(files) - 3) // 3
    print(f"wrote {n} frames to {out}: " + ", ".join(p.name for p in files[:3]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
