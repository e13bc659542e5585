"""Neighbour search against an independent all-pairs search (tests/dem_helpers.py).

The engine finds contacts with a half Verlet list on a hierarchical grid, rebuilt when some
particle may have moved more than half the skin. None of that may change the physics: the
forces, a trajectory and the contact set must be those of a plain search over all pairs and
all periodic images, to round-off. Covered: a periodic packing, walls, radii spanning a factor
10 (four grid levels), and a sheared periodic cell remapped past a tilt of one half.
"""

from __future__ import annotations

import numpy as np
import pytest
from dem_helpers import (
    K,
    R,
    contact_pairs,
    lattice_packing,
    periodic_scene,
    reference_forces,
    reference_pairs,
    reference_trajectory,
    walled_scene,
)

from dem.packing import random_gas
from dem.simulation import Simulation

CELLS = {3: (3, 3, 3), 2: (8, 8)}
GRAVITY = {3: (0.0, 0.0, -9.81), 2: (0.0, -9.81)}


def rotations(rng, n, dim, scale):
    return rng.normal(0.0, scale, (n, 3 if dim == 3 else 1))


@pytest.mark.parametrize("walls", [False, True], ids=["periodic", "walls"])
@pytest.mark.parametrize("dim", [2, 3])
def test_forces_equal_all_pairs(dim, walls):
    """Normal spring-dashpot, tangential dashpot with Coulomb cap (some contacts sliding,
    some not), torques with lever arms r - delta/2: equal to the all-pairs sum."""
    rng = np.random.default_rng(1 + dim)
    r, x, v, box = lattice_packing(dim, CELLS[dim], rng, walled=walls)
    w = rotations(rng, len(x), dim, 200.0)
    e, mu, ratio = 0.5, 0.3, 0.8
    if walls:
        sc = walled_scene(r, x, v, box, e, mu, ratio, GRAVITY[dim], w=w)
    else:
        sc = periodic_scene(r, x, v, box, e, mu, ratio, w=w)
    sim = Simulation(sc)  # forces of the initial state: springs are zero, so is dt
    f, tq, sliding = reference_forces(
        sim.positions,
        sim.v,
        sim.w,
        sim.radius,
        sim.mass,
        sim.H,
        sc.domain.periodic_flags,
        K,
        e,
        mu,
        ratio,
        walls=sc.walls,
    )
    c = sim.contacts()
    n_contacts = len(c["i"])
    assert 0 < sliding < n_contacts  # both branches of the Coulomb rule are exercised
    if walls:
        assert np.sum(c["j"] < 0) > 0
    np.testing.assert_allclose(sim.f, f, rtol=0, atol=1e-12 * np.abs(f).max())
    np.testing.assert_allclose(sim.tq, tq, rtol=0, atol=1e-12 * np.abs(tq).max())


@pytest.mark.parametrize("walls", [False, True], ids=["periodic", "walls"])
@pytest.mark.parametrize("dim", [2, 3])
def test_trajectory_equals_all_pairs_velocity_verlet(dim, walls):
    """Frictionless undamped linear springs: 300 velocity-Verlet steps of the engine (with
    many Verlet-list rebuilds: skin 0.1 r) equal the all-pairs integration to round-off."""
    rng = np.random.default_rng(7 + dim)
    # speeds give overlaps of ~1e-2 r at the collisions (2D disks are heavier)
    speed = 0.2 if dim == 3 else 0.01
    r, x, v, box = lattice_packing(dim, CELLS[dim], rng, speed=speed, walled=walls)
    g = GRAVITY[dim] if walls else None
    if walls:
        sc = walled_scene(r, x, v, box, gravity=g, skin=0.1 * R)
    else:
        sc = periodic_scene(r, x, v, box, skin=0.1 * R)
    sim = Simulation(sc)
    steps = 300
    xr, vr = reference_trajectory(
        sim.positions,
        sim.v,
        sim.radius,
        sim.mass,
        box,
        sc.domain.periodic_flags,
        K,
        sim.dt,
        steps,
        walls=sc.walls,
        gravity=g,
    )
    builds = sim.list_builds
    sim.run(steps)
    assert sim.list_builds - builds >= 5  # the list was rebuilt along the way
    dx = sim.positions - xr
    per = np.array(sc.domain.periodic_flags)
    dx[:, per] -= box[per] * np.round(dx[:, per] / box[per])
    assert np.abs(dx).max() < 1e-12 * R, np.abs(dx).max() / R
    vscale = np.abs(vr).max()
    assert np.abs(sim.v - vr).max() < 1e-11 * vscale, np.abs(sim.v - vr).max() / vscale
    sure, possible = reference_pairs(sim)
    found = contact_pairs(sim)
    assert sure <= found <= possible


def polydisperse_radii(dim, rng):
    """Radii from r0 to exactly 10 r0: a few large, some intermediate, many small (four
    levels of the hierarchical grid), and a periodic box about 60 r0 wide."""
    r0 = 0.5 * R
    if dim == 3:
        counts = (6, 20, 500)
        box = 46 * r0
    else:
        counts = (3, 8, 90)
        box = 60 * r0
    big = r0 * np.exp(rng.uniform(np.log(5), np.log(10), counts[0]))
    mid = r0 * np.exp(rng.uniform(np.log(2), np.log(5), counts[1]))
    small = r0 * np.exp(rng.uniform(0, np.log(2), counts[2]))
    r = np.concatenate([big, mid, small])
    r[0], r[-1] = 10 * r0, r0
    return r, np.full(dim, box)


@pytest.mark.parametrize("dim", [2, 3])
def test_polydisperse_one_to_ten_finds_all_pairs_contacts(dim):
    """Radii spanning a factor 10 (hierarchical grid with four levels): compressed from a gas
    into a dense state, the contact set equals the all-pairs set at every checked state."""
    rng = np.random.default_rng(3)
    r, box = polydisperse_radii(dim, rng)
    assert r.max() / r.min() == pytest.approx(10.0)
    x = random_gas(r, box, rng)
    v = rng.normal(0.0, 0.01, x.shape)
    sim = Simulation(periodic_scene(r, x, v, box, e=0.5, seed=3))
    assert len(np.unique(sim.level)) == 4
    vol = np.sum(np.pi * r**2) if dim == 2 else np.sum(4 / 3 * np.pi * r**3)
    phi0 = vol / sim.volume
    target = 0.8 if dim == 2 else 0.58
    rate = 20.0 if dim == 3 else 2.0  # overlaps stay ~1e-2 r0 (2D disks are heavier)
    steps = int(np.log(target / phi0) / (dim * rate) / sim.dt)
    sim.set_velocity_gradient(-rate * np.eye(dim))
    checks = 8
    sizes, kinds = [], set()
    lv = sim.level
    for _ in range(checks):
        sim.run(steps // checks)
        sure, possible = reference_pairs(sim)
        found = contact_pairs(sim)
        assert sure <= found <= possible, (sure - found, found - possible)
        sizes.append(len(found))
        kinds |= {(int(min(lv[i], lv[j])), int(max(lv[i], lv[j]))) for i, j in found}
    assert vol / sim.volume == pytest.approx(target, rel=0.02)
    # contacts within the finest level and between the finest and the coarsest were checked
    assert {(0, 0), (0, 3)} <= kinds and len(kinds) >= 4, kinds
    print("\n contacts at the checks:", sizes)
    assert sizes[-1] >= 30, sizes


def sheared_gas(dim, rng, box, phi0):
    """A gas of radii 0.8-1.2 R at volume fraction phi0 in the periodic ``box`` [m], under
    simple shear L_xy (x velocity grows with y) and a slight compression."""
    box = np.asarray(box, float)
    vol_box = np.prod(box)
    mean_vol = np.pi * R**2 if dim == 2 else 4 / 3 * np.pi * R**3
    n = int(phi0 * vol_box / (mean_vol * 1.04))
    r = R * rng.uniform(0.8, 1.2, n)
    x = random_gas(r, box, rng)
    sim = Simulation(periodic_scene(r, x, rng.normal(0, 0.01, x.shape), box, e=0.5))
    rate = 300.0 if dim == 3 else 30.0  # 2D disks: heavier, slower contacts
    L = np.zeros((dim, dim))
    L[0, 1] = rate
    L -= 0.05 * rate * np.eye(dim)
    sim.set_velocity_gradient(L)
    return sim, rate


def check_sheared_contacts(sim, steps, checks, bound_tilt):
    tilts, total = [], 0
    for _ in range(checks):
        sim.run(steps // checks)
        tilt = sim.H[0, 1] / sim.H[0, 0]
        tilts.append(tilt)
        if bound_tilt:
            assert abs(tilt) <= 0.5 + 1e-9, f"tilt {tilt:.3f} beyond 1/2: cell not remapped"
        sure, possible = reference_pairs(sim)
        found = contact_pairs(sim)
        total += len(found)
        assert sure <= found <= possible, (sure - found, found - possible)
    assert total > 2 * checks, total  # there were contacts to find
    return tilts


@pytest.mark.parametrize("dim", [2, 3])
def test_sheared_cell_finds_all_pairs_contacts(dim):
    """Simple shear L_xy = gamma_dot (with a slight compression) to a shear strain of 0.8:
    the contacts of the tilted cell stay the all-pairs set (all images searched)."""
    rng = np.random.default_rng(4)
    sim, rate = sheared_gas(dim, rng, np.full(dim, 16 * R), 0.3 if dim == 3 else 0.45)
    steps = int(0.8 / rate / sim.dt)
    check_sheared_contacts(sim, steps, 10, bound_tilt=False)


@pytest.mark.parametrize("dim", [2, 3])
def test_sheared_cell_is_remapped_past_half_tilt(dim):
    """A cell 7 r wide along x (2.6 interaction ranges) and 21 r along y, sheared to a strain
    of 1 (tilt H_xy / H_xx = 3): the cell is remapped whenever the tilt passes 1/2 (it stays
    within [-1/2, 1/2]), and the contacts stay the all-pairs set, also where an unremapped
    cell would be thinner than twice the interaction range."""
    rng = np.random.default_rng(5)
    box = np.array([7.0, 21.0, 10.0][:dim]) * R
    sim, rate = sheared_gas(dim, rng, box, 0.33 if dim == 3 else 0.5)
    steps = int(1.0 / rate / sim.dt)
    tilts = check_sheared_contacts(sim, steps, 20, bound_tilt=True)
    assert min(tilts) < 0 < max(tilts), tilts  # flipped from +1/2 to -1/2


def test_diagonal_cell_kernel_reproduces_the_general_one():
    """The diagonal-cell specialisation (``ORTHO``: branch vectors, displacements and the
    drift per axis, no matrix products), which a run of at least
    ``Simulation.ortho_min_particles`` particles takes while the cell and its velocity
    gradient are diagonal, gives the general kernel's trajectory through a static stretch and
    an isotropic stress-controlled compression (the servo sets only diagonal entries): the
    same list builds, every array within TOL = 1e-8 of its largest magnitude, the bound the
    golden trajectories use for a kernel that rounds differently (fastmath reassociation
    rounds the shorter expressions differently: measured 1 ulp in positions, at most 3e-10
    of the largest angular velocity after 300 steps). A shear makes the run take the general
    kernel."""
    rng = np.random.default_rng(11)
    r, x, v, box = lattice_packing(3, CELLS[3], rng)
    w = rotations(rng, len(r), 3, 1.0)
    sims = []
    for min_n in (10**9, 0):  # the general kernel, then the specialisation
        sim = Simulation(periodic_scene(r, x, v, box, e=0.5, mu=0.3, damping_ratio=0.5, w=w))
        sim.ortho_min_particles = min_n
        sims.append(sim)
    general, ortho = sims
    assert general._run_kernel() is general.kernel
    assert ortho._run_kernel().ORTHO and not general.kernel.ORTHO
    p0 = float(np.trace(general.stress())) / 3
    for sim in sims:
        sim.run(150)
        for a in range(3):  # compress towards twice the pressure, at most 1e-4 per step
            rate = 1e-4 / sim.dt
            sim.set_stress_control(a, 2 * p0, rate / p0, rate)
        sim.run(150)
    tol = 1e-8
    for name in ("s", "v", "w", "f", "tq", "H", "L"):
        a, b = getattr(general, name), getattr(ortho, name)
        assert np.abs(a - b).max() <= tol * np.abs(a).max(), name
    sig_g, sig_o = general.stress(), ortho.stress()
    assert np.abs(sig_g - sig_o).max() <= tol * np.abs(sig_g).max()
    assert general.list_builds == ortho.list_builds
    assert np.trace(ortho.stress()) / 3 > 1.2 * p0  # it did compress
    L = np.zeros((3, 3))
    L[0, 1] = 1.0
    ortho.release_stress_control()
    ortho.set_velocity_gradient(L)
    assert ortho._run_kernel() is ortho.kernel
