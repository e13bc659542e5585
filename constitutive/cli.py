"""``micromacro fit``: fit the micro-macro laws to campaign datasets and write a material card.

Usage::

    micromacro fit CAMPAIGN.nc [MORE.nc ...] --out DIR [--name NAME] [--at DIM=VALUE ...]
                   [--particle-density RHO] [--particle-diameter D]
                   [--peak-window N] [--steady-fraction F] [--allow-invalid]

Writes ``DIR/card.json`` (the material card, contract 4), one PNG per fit (data, model,
residuals) and ``DIR/report.md`` (every fit with standard errors and correlations, what
could not be fitted and why, the card as a table with each entry's quality flags). A card
with an invalid entry (a blocking flag, :data:`constitutive.card.BLOCKING`) is not written
(exit code 2, one line per entry naming it and why) unless ``--allow-invalid`` is given;
the report is written either way. See ``docs/constitutive.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from constitutive.card import CardError
from constitutive.extract import DataError
from constitutive.fitting import FitError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="micromacro fit",
        description="Fit the micro-macro laws to element-test campaigns (contract-2 netCDF) "
        "and write a material card, fit plots and a report.",
    )
    p.add_argument("datasets", nargs="+", help="campaign or element-test netCDF files")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--name", default=None, help="card name (default: first file's stem)")
    p.add_argument(
        "--at",
        action="append",
        default=[],
        metavar="DIM=VALUE",
        help="reference point of the sweep for the card (repeatable; default: middle)",
    )
    p.add_argument(
        "--particle-density",
        type=float,
        default=None,
        help="particle material density, kg/m^3 (kg/m^2 in 2D); default: dataset attr",
    )
    p.add_argument(
        "--particle-diameter",
        type=float,
        default=None,
        help="mean particle diameter, m; default: dataset attr",
    )
    p.add_argument(
        "--peak-window",
        type=int,
        default=5,
        help="samples of the running mean whose maximum is the peak (default 5)",
    )
    p.add_argument(
        "--steady-fraction",
        type=float,
        default=0.3,
        help="last fraction of each test averaged for the critical state (default 0.3)",
    )
    p.add_argument("--no-incremental", action="store_true", help="skip the incremental model")
    p.add_argument(
        "--allow-invalid",
        action="store_true",
        help="write the card even when entries are flagged invalid (poor or degenerate fits)",
    )
    return p


def _parse_at(items) -> dict[str, float]:
    at = {}
    for it in items:
        key, sep, val = it.partition("=")
        if not sep or not key:
            raise ValueError(f"--at wants DIM=VALUE, got {it!r}")
        try:
            at[key.strip()] = float(val)
        except ValueError:
            raise ValueError(f"--at {key}: value {val!r} is not a number") from None
    return at


def main(argv: list[str] | None = None) -> int:
    """``micromacro fit CAMPAIGN.nc``: fit the laws, write the material card; exit code."""
    args = _parser().parse_args(argv)
    try:
        at = _parse_at(args.at)
        if args.peak_window < 1:
            raise ValueError(f"--peak-window must be >= 1, got {args.peak_window}")
        if not 0 < args.steady_fraction <= 1:
            raise ValueError(f"--steady-fraction must be in (0, 1], got {args.steady_fraction}")
        for f in args.datasets:
            if not Path(f).is_file():
                raise ValueError(f"dataset {f!r} does not exist")
    except ValueError as e:
        print(f"micromacro fit: {e}", file=sys.stderr)
        return 2

    import xarray as xr

    from constitutive import extract as ex
    from constitutive import pipeline

    analyses = []
    try:
        dims = set()
        for f in args.datasets:
            with xr.open_dataset(f) as ds:
                dims |= {ex.SWEEP_RENAMES.get(str(d), str(d)) for d in ds.dims}
        unknown = {ex.SWEEP_RENAMES.get(k, k) for k in at} - dims
        if unknown:
            raise DataError(f"--at names {sorted(unknown)}, which no dataset has as a dim")
        for f in args.datasets:
            with xr.open_dataset(f) as ds:
                ds.load()
                a = pipeline.analyse(
                    ds,
                    source=Path(f).name,
                    at=at,
                    peak_window=args.peak_window,
                    steady_fraction=args.steady_fraction,
                    incremental=not args.no_incremental,
                    strict=False,
                )
            analyses.append(a)
            print(f"{f}: {len(a.fits)} fits ({', '.join(a.fits) or 'none'})")
            for n in a.notes:
                print(f"  note: {n}")
        if not any(a.fits for a in analyses):
            raise DataError("nothing could be fitted; see the notes above")
        drop = pipeline.dropped_rows(analyses)
        print(
            f"rows with non-finite values dropped before fitting: {drop['total']}"
            + (
                f" ({', '.join(f'{k}: {v}' for k, v in drop['by_fit'].items())})"
                if drop["total"]
                else ""
            )
        )
        name = args.name or Path(args.datasets[0]).stem
        path = pipeline.write(
            analyses,
            args.out,
            name=name,
            particle_density=args.particle_density,
            particle_diameter=args.particle_diameter,
            provenance={
                "command": "micromacro fit " + " ".join(argv if argv is not None else sys.argv[1:]),
                "options": json.loads(json.dumps(vars(args))),
            },
            allow_invalid=args.allow_invalid,
        )
    except (DataError, FitError, CardError, OSError) as e:
        print(f"micromacro fit: {e}", file=sys.stderr)
        return 2
    from constitutive.card import MaterialCard

    bad = MaterialCard.load(path).invalid()
    if bad:
        print(f"warning: the card has {len(bad)} invalid entries (written: --allow-invalid):")
        for k, f in bad.items():
            print(f"  {k}: " + "; ".join(f.values()))
    print(f"wrote {path} and the fit report {Path(args.out) / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
