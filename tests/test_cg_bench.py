"""Smoke test of the CG benchmark: its NumPy baseline computes the same fields as Numba."""

import numpy as np


def test_numpy_baseline_equals_numba_kernels(load_script):
    bench = load_script("benchmarks/bench_cg.py")
    # (the baseline takes one periodic image per grid point: keep the cell > 2 x reach)
    frame, L = bench.packing(500, 3)
    assert frame.n_contacts == 1500
    assert bench.check_numpy_matches(frame, L, 8) < 1e-10
    # the contacts are near neighbours (a packing-like network)
    assert np.linalg.norm(frame.contact_branch, axis=1).max() < 0.5 * L
