"""Golden trajectories: the engine's results must not change unless the physics does.

Each scene of ``golden_scenes`` (13 small systems that together use every feature of the
engine: both dimensions, every normal law and damping mode, friction, rolling and torsion,
van der Waals attraction, periodic shear with a Lees-Edwards remap, stress control, fixed,
velocity- and force-controlled walls with and without friction, gravity, prescribed
particles, the hierarchical grid, Morton sorting, energy tracking, one and two threads) is
re-run and compared with the file ``tools/write_golden_trajectories.py`` wrote before: final
positions, velocities, angular velocities, forces, torques, stress, cell, walls, energies,
step count and the contact list (i, j, force, overlap), all in the scene's particle order.

Two modes, chosen from ``tests/data/golden/MANIFEST.json``:

* **bit for bit** where this machine's CPU model, codegen flags (avx, avx2, fma, avx512f),
  LLVM target and numpy/numba versions equal the manifest's: every array ``np.array_equal``,
  the same contacts in the same order. A refactoring of the engine must pass this.
* **tolerance** elsewhere (Numba compiles for the host with fastmath contraction, so another
  CPU rounds differently): every float array within ``TOL = 1e-8`` of the file, relative to
  the largest magnitude of that array, and the same contacts (a pair may be missing on one
  side only if its force is below ``TOL`` of the largest). The bound is derived from
  measured growth, a regression guard (scratch runs with the engine the files were written
  with): perturbing the initial velocities or the reduced positions by 1e-15
  relative (a few ulp), or adding 1e-16 relative noise to every velocity every 10 steps,
  moves every recorded array by at most 8.2e-11 of its magnitude over each scene's steps
  (the per-mass damped compression grew to 4.7e-10 by 400 steps, so it stops at 300, where it
  is 4.2e-11); 1e-8 leaves a factor of 100 for a CPU that rounds every operation
  differently, on a horizon still far from chaotic divergence (O(1) differences).

The threaded scene is compared to ``TOL`` only, on every machine: the machine code Numba
makes for the parallel kernel differs between the process that compiles it and one that
loads it from the on-disk cache (measured: a fresh kernel cache gives a threads=2 run that
differs from the cache-loaded one in every float array, by round-off; the next process,
loading what that one compiled, matches the file bit for bit again). The serial kernels
reproduce bit for bit either way.

Regenerate the files only in a commit that changes the physics on purpose (docs/dem.md,
"Golden trajectories").
"""

from __future__ import annotations

import json
from functools import cache

import numpy as np
import pytest
from golden_scenes import (
    GOLDEN_DIR,
    SCENES,
    THREADED_STEPS,
    machine,
    periodic3d_shear,
    record,
    run_scene,
)

from dem.simulation import Simulation

pytestmark = pytest.mark.golden

TOL = 1e-8
MANIFEST = json.loads((GOLDEN_DIR / "MANIFEST.json").read_text())
MACHINE_KEYS = ("cpu_model", "cpu_flags", "llvm_cpu", "numpy", "numba")
SAME_MACHINE = all(machine()[k] == MANIFEST.get(k) for k in MACHINE_KEYS)
NOT_BITWISE = {"periodic3d_shear_threads2"}  # fresh and cached parallel kernels differ


def load(name: str) -> dict[str, np.ndarray]:
    with np.load(GOLDEN_DIR / f"{name}.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@cache
def fresh(name: str) -> dict[str, np.ndarray]:
    """Scene ``name`` run now (once per session: the threads test reuses the runs)."""
    return run_scene(name)


def _contact_differences(ref: dict, new: dict, tol: float) -> list[str]:
    """The contact lists agree to ``tol``: the same pairs (a pair on one side only if its
    force is below ``tol`` of the largest), their forces and overlaps within ``tol``."""
    fmax = np.abs(ref["contact_force"]).max(initial=0.0)
    omax = np.abs(ref["contact_overlap"]).max(initial=0.0)

    def table(rec):
        return {
            (int(i), int(j)): (f, o)
            for i, j, f, o in zip(
                rec["contact_i"],
                rec["contact_j"],
                rec["contact_force"],
                rec["contact_overlap"],
                strict=True,
            )
        }

    a, b = table(ref), table(new)
    bad = []
    for pair in a.keys() ^ b.keys():
        f, _ = a.get(pair) or b.get(pair)
        if np.abs(f).max() > tol * fmax:
            bad.append(f"contact {pair} on one side only (|f| = {np.abs(f).max():.3g} N)")
    for pair in a.keys() & b.keys():
        (fa, oa), (fb, ob) = a[pair], b[pair]
        if np.abs(fa - fb).max() > tol * fmax or abs(oa - ob) > tol * omax:
            bad.append(f"contact {pair}: force {fa} vs {fb}, overlap {oa} vs {ob}")
    return bad


def differences(ref: dict, new: dict, exact: bool, tol: float = TOL) -> list[str]:
    """What differs between two records: any bit (``exact``), or beyond ``tol`` relative to
    each array's largest magnitude (integer arrays, names and step counts exactly)."""
    if ref.keys() != new.keys():
        return [f"keys {sorted(ref.keys() ^ new.keys())}"]
    bad = []
    contacts = [k for k in ref if k.startswith("contact_")]
    for k in ref:
        a, b = ref[k], new[k]
        if a.shape != b.shape or a.dtype != b.dtype:
            bad.append(f"{k}: shape/dtype {a.shape} {a.dtype} vs {b.shape} {b.dtype}")
        elif exact or a.dtype.kind != "f":
            if not np.array_equal(a, b) and not (k in contacts and not exact):
                bad.append(f"{k}: not bit for bit equal")
        elif k not in contacts:
            err = np.abs(a - b).max(initial=0.0)
            scale = np.abs(a).max(initial=0.0)
            if not err <= tol * scale:
                bad.append(f"{k}: max difference {err:.3g}, {err / scale:.3g} relative > {tol}")
    if not exact:
        bad += _contact_differences(ref, new, tol)
    return bad


def test_manifest_lists_every_scene():
    """The files are the scenes' (a scene added without its file, or a file left over from
    a removed scene, fails) and the manifest says where they were written."""
    assert MANIFEST["scenes"] == sorted(SCENES)
    assert sorted(p.stem for p in GOLDEN_DIR.glob("*.npz")) == sorted(SCENES)
    for key in (*MACHINE_KEYS, "commit"):
        assert key in MANIFEST, key


@pytest.mark.parametrize("name", list(SCENES))
def test_trajectory_equals_golden_file(name):
    ref, new = load(name), fresh(name)
    # the scene does what it is there for: it ran its steps and has contacts at the end
    assert int(new["step_count"]) >= (THREADED_STEPS if "threads" in name else 300)
    assert len(new["contact_i"]) > 0
    exact = SAME_MACHINE and name not in NOT_BITWISE
    bad = differences(ref, new, exact=exact)
    mode = "bit for bit" if exact else f"to {TOL:g} (another machine or the threaded kernel)"
    assert not bad, f"{name} differs from its golden file ({mode}):\n" + "\n".join(bad[:20])


def test_bit_for_bit_mode_detects_a_one_ulp_time_step_change():
    """The comparison can fail: the shear scene with dt one ulp larger differs from the same
    scene run now, bit for bit (and agrees to TOL: a 1-ulp change is the kind of rounding
    difference the tolerance mode must absorb)."""
    name = "periodic3d_shear"
    sim, protocol = SCENES[name]()
    dt = np.nextafter(sim.dt, np.inf)
    bumped = Simulation(sim.scene, dt=dt)
    assert bumped.dt != sim.dt
    protocol(bumped)
    a, b = fresh(name), record(bumped)
    assert differences(a, b, exact=True)
    assert not differences(a, b, exact=False)


def test_two_threads_agree_with_one_thread():
    """The threaded force kernel (each thread sums a block of the half list into its own
    buffer) differs from one thread only in summation order: the same contacts and every
    array within TOL (the round-off growth measured for the 1e-15 perturbation, 2e-11 here),
    but not bit for bit (else the threaded kernel would not be what ran)."""
    two = fresh("periodic3d_shear_threads2")
    one = run_scene("", build=lambda: periodic3d_shear(threads=1, steps=THREADED_STEPS))
    assert int(one["step_count"]) == int(two["step_count"]) == THREADED_STEPS
    assert not differences(one, two, exact=False)
    assert differences(one, two, exact=True)
