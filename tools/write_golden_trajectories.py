"""Write the golden trajectories of the DEM engine: ``tests/data/golden/<scene>.npz`` and
``MANIFEST.json``.

    python tools/write_golden_trajectories.py [--commit SHA] [--only NAME ...]

Each scene of ``tests/golden_scenes.py`` (small systems that together use every feature of
the engine) is run by its fixed protocol, and its final state is saved: positions,
velocities, angular velocities, forces, torques, stress, cell, walls, energies, step count and
the recorded contact list, all in the scene's particle order. ``tests/test_dem_golden.py``
re-runs them and compares: bit for bit on a machine with the CPU model and codegen flags of
the manifest, to a stated tolerance on any other.

Regenerate only in a commit that changes the physics on purpose, and say so in its message
(see docs/dem.md, "Golden trajectories").
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import numpy as np  # noqa: E402
from golden_scenes import GOLDEN_DIR, SCENES, git_commit, machine, run_scene  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--commit", help="commit the files are written at (default: git HEAD)")
    ap.add_argument("--only", nargs="+", choices=sorted(SCENES), help="rewrite these scenes")
    ap.add_argument("--out", type=Path, default=GOLDEN_DIR, help="folder (default: %(default)s)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.only or SCENES:
        rec = run_scene(name)
        np.savez_compressed(args.out / f"{name}.npz", **rec)
        print(f"{name}: {int(rec['step_count'])} steps, {len(rec['contact_i'])} contacts")
    manifest = {
        **machine(),
        "python": sys.version.split()[0],
        "commit": args.commit or git_commit(ROOT),
        "scenes": sorted(p.stem for p in args.out.glob("*.npz")),
    }
    (args.out / "MANIFEST.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
