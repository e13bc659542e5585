"""The memory estimate counts the engine's real arrays, and a run that cannot fit is refused
before anything is allocated.

Exact identity: :func:`dem.memory.engine_bytes` equals the bytes of the arrays a new
Simulation holds (its neighbour-pair slots exactly; its per-particle arrays with the scene's
own, which the estimate adds). Peak RSS against the estimate is measured by
``benchmarks/bench_memory.py`` (docs/cli.md: measured/estimate 0.65-1.23).
"""

from __future__ import annotations

import numpy as np
import pytest
from dem_helpers import lattice_packing, periodic_scene

from dem.memory import InsufficientMemoryError, available_bytes, check_memory, engine_bytes
from dem.simulation import Simulation


def _nbytes(arrays) -> int:
    out = 0
    for a in arrays:
        out += _nbytes(a) if isinstance(a, list | tuple) else a.nbytes
    return out


@pytest.mark.parametrize("dim", [2, 3])
def test_the_estimate_counts_the_engine_arrays(dim):
    r, x, v, box = lattice_packing(
        dim, [6] * dim if dim == 2 else [3] * 3, np.random.default_rng(1)
    )
    sim = Simulation(periodic_scene(r, x, v, box))
    est = engine_bytes(sim.N, dim)
    pairs = _nbytes([sim.nl[0][1], sim.nl[1][1], sim.h, sim.rec[0]])
    assert pairs == est["pairs"]  # every per-slot array, bytes for bytes
    per_particle = [
        sim.radius,
        sim.mass,
        sim.inertia,
        sim.s,
        sim.v,
        sim.f,
        sim.f_prev,
        sim.dv,
        sim.s_ref,
        sim.w,
        sim.tq,
        sim.fixed,
        sim.ids,
        sim.level,
        sim.nl[0][0],
        sim.nl[1][0],
    ]
    scene = sim.scene.particles
    held = _nbytes(per_particle) + scene.position.nbytes + scene.radius.nbytes
    # the estimate adds the rebuild's cell index and order (2 int64 per particle, made in
    # the kernel) and rounds the lists' N + 1 row starts to N
    assert est["particles"] - held == 8 * 2 * sim.N - 2 * 8


def test_a_run_that_cannot_fit_is_refused_with_the_estimate():
    need = check_memory(1000, 3, available=2**40)
    assert need == engine_bytes(1000, 3)["total"] + 200 * 2**20
    with pytest.raises(InsufficientMemoryError, match=r"scene.N = 10\*\*9: 1000000000 part"):
        check_memory(10**9, 3, what="scene.N = 10**9", available=16 * 2**30)
    with pytest.raises(InsufficientMemoryError, match=r"need about 2.6.e\+03 GiB .*, 16 GiB avail"):
        check_memory(10**9, 3, available=16 * 2**30)
    have = available_bytes()
    assert have is None or have > 0
