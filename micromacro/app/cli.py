"""The ``micromacro`` command line: the front door to all four packages.

Each sub-command lives in the module that owns it and exposes ``main(argv) -> int`` (or the
function named after ``module:``); this file only dispatches, importing the module when its
command is used (so ``micromacro fit`` does not pay for compiling the DEM).
"""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "demo": (
        "micromacro.app.demo",
        "run the main job: campaign, coarse-graining, fits, continuum, report",
    ),
    "run": ("dem.cli", "run a DEM scene or element-test protocol from a TOML file"),
    "cg": ("micromacro.app.cg_cli", "coarse-grain a trajectory into fields or averages"),
    "campaign": ("micromacro.app.campaign", "run a sweep of element tests on Dask"),
    "fit": ("constitutive.cli", "fit the micro-macro laws and write a material card"),
    "solve": ("continuum.cli", "solve a continuum problem from a TOML file and a material card"),
    "predict": (
        "micromacro.app.predict",
        "integrate a model of a material card along an element-test protocol",
    ),
    "compare": (
        "micromacro.app.predict:compare_main",
        "rms errors of a model time series against a DEM one",
    ),
}


def _usage() -> str:
    lines = ["usage: micromacro COMMAND [ARGS...]", "", "commands:"]
    lines += [f"  {name:<9} {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "micromacro COMMAND --help shows the options of a command."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``micromacro COMMAND ARGS...`` to the command's module; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    if argv[0] in ("-V", "--version"):
        from micromacro import __version__

        print(f"micromacro {__version__}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"micromacro: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    target, _, func = COMMANDS[name][0].partition(":")
    module = importlib.import_module(target)
    return int(getattr(module, func or "main")(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
