"""Checkpoints and restarts: a run split at a checkpoint equals the uninterrupted run bit for
bit (contact history, energy accumulators and controller state included), and the checkpoint
file is written atomically.

The split falls between two Verlet-list rebuilds, so the restart's own rebuild (the list is
rebuilt before the first step) sees a different reference configuration than the run it
continues: the physics must not depend on it.
"""

from __future__ import annotations

import numpy as np
import pytest
from dem_helpers import (
    R,
    assert_bitwise_equal,
    frictional_bed,
    lattice_packing,
    luding_cluster,
    periodic_scene,
    snapshot,
)

from dem.simulation import Simulation

STEPS, SPLIT = 500, 173


def split_run(make_sim, tmp_path, steps=STEPS, split=SPLIT, setup=None):
    """Run ``steps`` uninterrupted and as ``split`` + checkpoint + restart + the rest.
    ``setup(sim)`` is applied to both runs before the first step (controllers)."""
    a = make_sim()
    b = make_sim()
    if setup is not None:
        setup(a)
        setup(b)
    a.run(steps)
    b.run(split)
    path = b.save_checkpoint(tmp_path / "state.npz")
    del b
    c = Simulation.from_checkpoint(path)
    assert c.step_count == split
    c.run(steps - split)
    return a, c


@pytest.mark.parametrize("dim", [2, 3])
def test_restart_is_bitwise_with_friction_and_rolling(dim, tmp_path):
    scene = frictional_bed(dim, np.random.default_rng(10 + dim))
    a, c = split_run(lambda: Simulation(scene), tmp_path)
    sa, sc = snapshot(a), snapshot(c)
    # the history is really there: sliding and sticking springs, rolling springs, energy lost
    assert np.abs(sa["contact_tangential_spring"]).max() > 0
    assert np.abs(sa["contact_rolling_spring"]).max() > 0
    assert sa["energy_dissipated"] > 0
    assert a.list_builds >= 3  # rebuilt during the run, at other steps than the restart's
    assert_bitwise_equal(sa, sc)


def test_restart_is_bitwise_with_luding_law(tmp_path):
    scene = luding_cluster(np.random.default_rng(3))
    a, c = split_run(lambda: Simulation(scene), tmp_path, steps=1500, split=617)
    sa, sc = snapshot(a), snapshot(c)
    # plastic history: the un/re-loading branch has a force-free overlap of its own
    assert sa["contact_max_overlap"].max() > 0
    assert np.any(sa["contact_overlap"] < sa["contact_max_overlap"])
    assert_bitwise_equal(sa, sc)


def servo_cell(rng, dim):
    speed = 0.05 if dim == 3 else 0.002
    r, x, v, box = lattice_packing(dim, (3, 3, 3) if dim == 3 else (8, 8), rng, speed=speed)
    return periodic_scene(r, x, v, box, e=0.5, mu=0.3, seed=7, skin=0.1 * R)


@pytest.mark.parametrize("dim", [2, 3])
def test_restart_is_bitwise_with_servo_controlled_cell(dim, tmp_path):
    """The cell follows a target pressure by servo (sigma_aa of the virial); the
    controller's state, the current L and the cell's work go into the checkpoint. The
    uninterrupted run writes checkpoints itself (``checkpoint_every``) and one of them is
    the restart point."""
    scene = servo_cell(np.random.default_rng(20 + dim), dim)
    probe = Simulation(scene)
    p0 = float(np.trace(probe.stress())) / dim
    target = 3.0 * p0

    def setup(sim):
        for a in range(dim):
            sim.set_stress_control(a, target, gain=20.0 / target, max_rate=20.0)

    a = Simulation(scene)
    setup(a)
    every = 150
    a.run(STEPS, checkpoint=tmp_path / "every.npz", checkpoint_every=every)
    last = STEPS // every * every
    c = Simulation.from_checkpoint(tmp_path / "every.npz")
    assert c.step_count == last
    c.run(STEPS - last)
    # and a hand-made split at a step that is no multiple of anything
    b = Simulation(scene)
    setup(b)
    b.run(SPLIT)
    b.save_checkpoint(tmp_path / "split.npz")
    d = Simulation.from_checkpoint(tmp_path / "split.npz")
    d.run(STEPS - SPLIT)
    sa = snapshot(a)
    assert np.any(a.L != 0) and sa["energy_work_cell"] != 0  # the servo acted
    assert np.trace(a.stress()) / dim > p0
    assert_bitwise_equal(sa, snapshot(c))
    assert_bitwise_equal(sa, snapshot(d))


def test_contacts_right_after_restart_equal_the_saved_state(tmp_path):
    """``contacts()`` of a restored run describes the saved state (forces, overlaps and
    springs), before any step."""
    scene = frictional_bed(3, np.random.default_rng(13))
    a = Simulation(scene)
    a.run(SPLIT)
    path = a.save_checkpoint(tmp_path / "state.npz")
    c = Simulation.from_checkpoint(path)
    ca, cc = a.contacts(), c.contacts()
    oa, oc = np.lexsort((ca["j"], ca["i"])), np.lexsort((cc["j"], cc["i"]))
    for key in ("i", "j", "overlap", "tangential_spring", "rolling_spring"):
        assert np.array_equal(ca[key][oa], cc[key][oc]), key
    assert np.array_equal(ca["force"][oa], cc["force"][oc]), "force"


# --------------------------------------------------------------------------- atomic writes
def small_sim():
    return Simulation(servo_cell(np.random.default_rng(1), 3))


def test_failed_checkpoint_write_keeps_the_previous_file(tmp_path, monkeypatch):
    """A write that fails half-way (disk full) raises and leaves the previous checkpoint at
    the path intact and loadable: the file is replaced only once it is complete."""
    sim = small_sim()
    sim.run(50)
    path = sim.save_checkpoint(tmp_path / "state.npz")
    good = path.read_bytes()
    sim.run(50)

    def full_disk(fh, **arrays):
        fh.write(b"PK\x03\x04 partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez", full_disk)
    with pytest.raises(OSError, match="No space"):
        sim.save_checkpoint(path)
    monkeypatch.undo()
    assert path.read_bytes() == good
    assert Simulation.from_checkpoint(path).step_count == 50


def test_failed_checkpoint_write_leaves_no_partial_file(tmp_path, monkeypatch):
    sim = small_sim()
    folder = tmp_path / "ck"
    folder.mkdir()

    def full_disk(fh, **arrays):
        fh.write(b"PK\x03\x04 partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez", full_disk)
    with pytest.raises(OSError):
        sim.save_checkpoint(folder / "state.npz")
    assert sorted(p.name for p in folder.iterdir()) == []


def test_checkpoint_into_unwritable_place_raises_and_leaves_nothing(tmp_path):
    """A checkpoint path under a regular file (no folder can be made there) raises before
    anything is written."""
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("x")
    sim = small_sim()
    with pytest.raises(OSError):
        sim.save_checkpoint(blocker / "state.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["not-a-folder"]
    assert blocker.read_text() == "x"
