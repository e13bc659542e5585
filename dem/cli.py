"""``micromacro run PROTOCOL.toml [--out DIR]``: run an element test (or a plain scene).

A file with a ``[protocol]`` table is an element test (:func:`dem.protocols.run_protocol`): it
writes ``timeseries.nc`` (contract 2) and the PNG plots into ``--out`` (default: the file's
name without suffix). A file without ``[protocol]`` is a scene (``dem.scene.Scene``) run for
``--steps`` steps into ``trajectory.nc``. The input is validated completely before any work,
and a particle count whose memory estimate (:mod:`dem.memory`) exceeds the memory available
is refused before anything is allocated; an invalid file is an error message naming the key
and the value (exit status 2).

``--checkpoint-every N`` saves ``DIR/checkpoint.npz`` every ``N`` steps of the preparation
and of the test (engine state, the servo's integral, the series recorded so far, the
stage); ``--resume`` continues a killed run from it, bit for bit as the run without the
interruption.

Exit status: 0; 2 a user error; 4 the result is flagged physically empty or failed (the
``result_flags`` attribute: a sample that lost all its contacts, a servo that missed its
target), unless ``--allow-empty``.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
import warnings
from pathlib import Path

#: exit status of a run whose result is flagged (``result_flags``), without ``--allow-empty``
EXIT_FLAGGED = 4


def _parser():
    p = argparse.ArgumentParser(prog="micromacro run", description=__doc__.splitlines()[0])
    p.add_argument("file", help="protocol (or scene) TOML file")
    p.add_argument("--out", help="output folder (default: the file name without suffix)")
    p.add_argument("--steps", type=int, default=10000, help="steps for a plain scene")
    p.add_argument("--every", type=int, default=1000, help="trajectory frame interval (scene)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        metavar="N",
        help="save OUT/checkpoint.npz every N steps of an element test",
    )
    p.add_argument(
        "--resume", action="store_true", help="continue from OUT/checkpoint.npz if it exists"
    )
    p.add_argument(
        "--allow-empty",
        action="store_true",
        help=f"exit 0 even when the result is flagged (default: exit {EXIT_FLAGGED})",
    )
    return p


def _generated_count(doc: dict) -> int | None:
    """``particles.generate.count`` of a scene document, if it is an integer."""
    scene = doc.get("scene", doc)
    gen = scene.get("particles", {}).get("generate", {}) if isinstance(scene, dict) else {}
    count = gen.get("count") if isinstance(gen, dict) else None
    return count if isinstance(count, int) and not isinstance(count, bool) else None


def main(argv=None) -> int:
    """``micromacro run PROTOCOL.toml``: run an element test (or a plain scene); exit code."""
    args = _parser().parse_args(argv)
    path = Path(args.file)
    out = Path(args.out) if args.out else path.with_suffix("")
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        print(f"micromacro run: cannot read {str(path)!r}: {e}", file=sys.stderr)
        return 2
    from dem.memory import check_memory

    if "protocol" in doc:
        from dem.protocols import ProtocolError, load, run_protocol

        try:
            cfg = load(path)
        except ProtocolError as e:
            print(f"micromacro run: {e}", file=sys.stderr)
            return 2
        s = cfg.scene
        # the preparation holds two simulations while it switches friction on
        check_memory(s.N, s.dimension, copies=2, what=f"{str(path)!r}: scene.N = {s.N}")
        from dem.protocols.drivers import CHECKPOINT, EmptyResultWarning

        if args.resume and not (out / CHECKPOINT).exists():
            print(f"no checkpoint {str(out / CHECKPOINT)!r}: the run starts from the beginning")

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", EmptyResultWarning)  # printed below instead
            ds = run_protocol(
                cfg,
                out_dir=out,
                progress=not args.quiet,
                checkpoint_every=args.checkpoint_every,
                resume=args.resume,
            )
        if not args.no_plots:
            from dem.plots import plot_all

            plot_all(ds, out)
        keys = [k for k in ds.attrs if k.endswith(("_deg", "_achieved", "_steady", "_max"))]
        for k in keys:
            print(f"{k} = {ds.attrs[k]:.4g}")
        flags = ds.attrs.get("result_flags", "")
        if flags:
            import json

            for flag, why in json.loads(ds.attrs["result_flags_why"]).items():
                print(f"warning: result flagged {flag}: {why}")
            if not args.allow_empty:
                print(
                    f"micromacro run: the result is flagged ({flags}); exit {EXIT_FLAGGED} "
                    "(--allow-empty: exit 0)",
                    file=sys.stderr,
                )
                return EXIT_FLAGGED
        return 0
    if args.checkpoint_every or args.resume:
        print(
            f"micromacro run: {str(path)!r} is a plain scene: --checkpoint-every and --resume "
            "are for element tests (a [protocol] table)",
            file=sys.stderr,
        )
        return 2
    count = _generated_count(doc)
    if count is not None and count > 0:
        scene = doc.get("scene", doc)
        dim = scene.get("dimension", 3) if isinstance(scene, dict) else 3
        check_memory(
            count,
            dim if dim in (2, 3) else 3,
            what=f"{str(path)!r}: particles.generate.count = {count}",
        )
    from dem.scene import Scene, SceneError
    from dem.simulation import Simulation

    try:
        scene = Scene.from_toml(path)
    except SceneError as e:
        print(f"micromacro run: {e}", file=sys.stderr)
        return 2
    sim = Simulation(scene)
    out.mkdir(parents=True, exist_ok=True)
    sim.run(args.steps, output=out / "trajectory.nc", every=args.every, progress=not args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
