"""Peak memory of DEM runs against the estimate of :func:`dem.memory.engine_bytes`.

Each run is a fresh process (so the peak RSS is its own): a dense periodic lattice (fcc in
3D, hexagonal in 2D, neighbours overlapping by 2e-3 R) of N particles, frictional linear law,
``STEPS`` steps; it prints its peak RSS (``resource.getrusage``, kB on Linux). The smallest
run, after a first one that compiles the kernel, gives the baseline (interpreter, numpy,
Numba, the cached kernel); the engine's share
of a larger run is its peak less that baseline, compared with the estimate.

    python benchmarks/bench_memory.py            # 2D and 3D, small and medium N
"""

from __future__ import annotations

import json
import subprocess
import sys

STEPS = 200
CHILD = r"""
import json, resource, sys
import numpy as np
from dem.packing import lattice
from dem.scene import Contact, Domain, Friction, LinearNormal, Particles, Scene
from dem.simulation import Simulation
from dem.layout import Info

dim, cells = int(sys.argv[1]), int(sys.argv[2])
R = 1e-3
x, box = lattice("fcc" if dim == 3 else "hexagonal", [cells] * dim, 2 * R)
rng = np.random.default_rng(1)
r = R * (1 + 1e-3) * rng.uniform(0.99, 1.01, len(x))
x = (x + rng.normal(0, 0.02 * R, x.shape)) % np.asarray(box)
scene = Scene(
    Particles(r, x, density=2500.0),
    Contact(LinearNormal(stiffness=1e4), Friction(mu=0.5)),
    Domain(lo=(0.0,) * dim, hi=tuple(float(b) for b in box)),
)
sim = Simulation(scene)
sim.run(int(sys.argv[3]))
print(json.dumps({"N": sim.N, "peak_kB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "slots": int(sim.cap), "pairs": int(sim.info[Info.PAIRS])}))
"""


def measure(dim: int, cells: int) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(dim), str(cells), str(STEPS)],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    from dem.memory import engine_bytes

    for dim, sizes in ((2, (4, 60, 300)), (3, (3, 10, 24))):
        measure(dim, sizes[0])  # compiles the kernel (Numba's compile peak is not the run's)
        base = measure(dim, sizes[0])
        print(f"{dim}D baseline N = {base['N']}: peak {base['peak_kB'] / 1024:.0f} MiB")
        for cells in sizes[1:]:
            m = measure(dim, cells)
            got = (m["peak_kB"] - base["peak_kB"]) * 1024
            est = engine_bytes(m["N"], dim)["total"]
            print(
                f"{dim}D N = {m['N']}: peak {m['peak_kB'] / 1024:.0f} MiB, engine share "
                f"{got / 2**20:.1f} MiB, estimate {est / 2**20:.1f} MiB, measured/estimate "
                f"{got / est:.2f} (slots {m['slots']}, {m['slots'] / m['N']:.1f} per particle)"
            )


if __name__ == "__main__":
    main()
