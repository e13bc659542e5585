"""REV averages: exact fabric of lattices, virial of a packing in balance, rattlers (the
frictionless and the frictional rule), fabric with and without rattlers, spin."""

import numpy as np
import pytest

from micromacro.averages import find_rattlers, rattler_min_contacts, volume_average
from micromacro.cg import Grid, coarse_grain
from micromacro.moduli import lattice
from micromacro.trajectory import TrajectoryBuilder


def lattice_frame(kind, n):
    pos, cell, pairs, branch = lattice(kind, n)
    d = cell.shape[0]
    b = TrajectoryBuilder(
        np.full(len(pos), 0.5), np.ones(len(pos)), dim=d, cell=cell, periodic=[1] * d
    )
    return b.add_frame(
        0.0, pos, contact_i=pairs[:, 0], contact_j=pairs[:, 1], contact_force=-branch * 2.0
    )


@pytest.mark.parametrize(
    "kind,n,z,nu",
    [
        ("square", 4, 4, np.pi / 4),
        ("hexagonal", 3, 6, np.pi / (2 * np.sqrt(3))),
        ("fcc", 2, 12, np.pi / (3 * np.sqrt(2))),
    ],
)
def test_fabric_of_lattices_is_exact(kind, n, z, nu):
    frame = lattice_frame(kind, n)
    avg = volume_average(frame)
    d = frame.dim
    assert avg["volume_fraction"].item() == pytest.approx(nu, rel=1e-12)
    assert avg["coordination_number"].item() == z
    assert avg["coordination_number_nonrattler"].item() == z
    # each particle: sum_c n n = (Z/d) I, so F = nu Z / d I, deviator 0
    np.testing.assert_allclose(avg["fabric"].values, nu * z / d * np.eye(d), atol=1e-12)
    np.testing.assert_allclose(avg["fabric_deviator"].values, 0.0, atol=1e-12)
    assert avg["anisotropy"].item() == pytest.approx(0.0, abs=1e-12)
    # no rattlers in a lattice: the non-rattler network is the whole network
    np.testing.assert_array_equal(avg["fabric_nonrattler"].values, avg["fabric"].values)
    assert avg["rattler_fraction"].item() == 0.0
    # repulsive force 2 |l| = 2 on every contact: pressure = (1/(dV)) sum f l = nu-free check
    vol = frame.cell_volume
    assert avg["pressure"].item() == pytest.approx(2.0 * frame.n_contacts / (d * vol), rel=1e-12)
    assert avg["mean_repulsive_force"].item() == pytest.approx(2.0)
    # CG fabric integrates to the same (Lucy on a periodic grid)
    if d == 2:
        ds = coarse_grain(frame, Grid.for_cell(frame, 48), "lucy", 0.6)
        cg = ds["fabric"].mean(["x", "y"]).values  # midpoint rule: O(h^4.5) error
        np.testing.assert_allclose(cg, avg["fabric"].values, atol=2e-5)


def test_stack_under_gravity_virial_equals_weight_height_moment():
    """Column of N spheres on a floor: sigma_zz V = sum of contact f l = m g sum_k k*d + wall
    term; exactly m g d N(N-1)/2 + N m g r (the floor contact's half branch r)."""
    N, r, m, g = 6, 0.5, 2.0, 9.81
    b = TrajectoryBuilder(
        np.full(N, r), np.full(N, m), dim=3, cell=np.diag([4.0, 4.0, 10.0]), periodic=[1, 1, 0],
        wall_normal=[[0, 0, 1.0]],
    )  # fmt: skip
    pos = np.column_stack([np.full(N, 2.0), np.full(N, 2.0), r + 2 * r * np.arange(N)])
    ci = list(range(N - 1)) + [0]
    cj = list(range(1, N)) + [-1]
    f = [[0, 0, -(N - 1 - k) * m * g] for k in range(N - 1)] + [[0, 0, N * m * g]]
    frame = b.add_frame(
        0.0, pos, contact_i=ci, contact_j=cj, contact_force=f, wall_position=[[0, 0, 0]]
    )
    avg = volume_average(frame)
    expected = (m * g * 2 * r * N * (N - 1) / 2 + N * m * g * r) / frame.cell_volume
    assert avg["stress"].sel(i="z", j="z").item() == pytest.approx(expected, rel=1e-12)
    # = sum_p m g z_p / V: the weight moment (the exact virial identity for a static packing)
    assert expected == pytest.approx(m * g * pos[:, 2].sum() / frame.cell_volume, rel=1e-12)


def test_rattlers_removed_iteratively():
    frame = lattice_frame("square", 4)
    ci, cj = frame.contact_i, frame.contact_j
    # cut all contacts of particle 0 but one: it becomes a rattler; others keep >= 3
    drop = np.flatnonzero((ci == 0) | (cj == 0))[1:]
    keep = np.setdiff1d(np.arange(len(ci)), drop)
    frame.contact_i, frame.contact_j = ci[keep], cj[keep]
    frame.contact_force, frame.contact_branch = (
        frame.contact_force[keep],
        frame.contact_branch[keep],
    )
    r = find_rattlers(frame)
    assert r[0] and r.sum() == 1
    avg = volume_average(frame)
    z_nr = avg["coordination_number_nonrattler"].item()
    n_pairs_nr = len(keep) - 1
    assert z_nr == pytest.approx(2 * n_pairs_nr / 15)


def line_with_dangling_pair(n=6, height=10.0):
    """A row of n unit disks along x closing on itself through the periodic cell (each has two
    diametrically opposite contacts), and a dangling pair A-B stacked along y on disk 0."""
    pos = [[k + 0.5, 5.0] for k in range(n)] + [[0.5, 6.0], [0.5, 7.0]]
    ci = list(range(n)) + [0, n]
    cj = [(k + 1) % n for k in range(n)] + [n, n + 1]
    b = TrajectoryBuilder(
        np.full(n + 2, 0.5), np.ones(n + 2), dim=2, cell=np.diag([float(n), height]),
        periodic=[1, 1],
    )  # fmt: skip
    br = np.array([[1.0, 0.0]] * n + [[0.0, 1.0]] * 2)
    return b.add_frame(0.0, np.array(pos), contact_i=ci, contact_j=cj, contact_force=-br)


def test_rattler_rule_follows_the_contact_law():
    """Statics: one contact force cannot be balanced, so the dangling pair is removed with
    either law (B has one contact, then A has one); the row's disks keep two opposite
    contacts, enough with friction (equal, opposite, collinear forces) but below the d + 1
    that frictionless disks in general position need, and with them disk 0 falls too."""
    n = 6
    frame = line_with_dangling_pair(n)
    assert rattler_min_contacts(2, False) == 3 and rattler_min_contacts(2, True) == 2
    assert rattler_min_contacts(3, False) == 4 and rattler_min_contacts(3, True) == 2
    assert find_rattlers(frame).all()  # default: frictionless, d + 1
    fr = find_rattlers(frame, frictional=True)
    assert fr.tolist() == [False] * n + [True, True]
    assert find_rattlers(frame, min_contacts=2).tolist() == fr.tolist()
    with pytest.raises(ValueError, match="min_contacts"):
        find_rattlers(frame, min_contacts=0)

    # fabric of ALL contacts: F = (1/V) sum_c (V_i + V_j) n n, equal disks: F_xx : F_yy = n : 2
    vp, vol = np.pi / 4, float(n) * 10.0
    for frictional in (False, True):
        avg = volume_average(frame, frictional=frictional)
        np.testing.assert_allclose(avg["fabric"].values, np.diag([n, 2]) * 2 * vp / vol, atol=1e-14)
        assert avg["anisotropy"].item() == pytest.approx(2 * (n - 2) / (n + 2), rel=1e-12)
    # without rattlers: frictionless, nothing is left (NaN, never a silent 0) ...
    avg = volume_average(frame)
    assert avg["rattler_fraction"].item() == 1.0
    np.testing.assert_array_equal(avg["fabric_nonrattler"].values, 0.0)
    assert np.isnan(avg["anisotropy_nonrattler"].item())
    assert np.isnan(avg["coordination_number_nonrattler"].item())
    # ... frictional: the row alone, all along x (a = 2 (F1 - F2)/tr F = 2), Z = 2
    avg = volume_average(frame, frictional=True)
    assert avg["rattler_fraction"].item() == pytest.approx(2 / (n + 2))
    np.testing.assert_allclose(avg["fabric_nonrattler"].values, np.diag([n, 0]) * 2 * vp / vol)
    assert avg["anisotropy_nonrattler"].item() == pytest.approx(2.0, rel=1e-12)
    assert avg["coordination_number_nonrattler"].item() == pytest.approx(2.0)
    assert avg.attrs["rattler_min_contacts"] == 2


def test_eigen_rotation_vanishes_for_rigid_rotation():
    rng = np.random.default_rng(4)
    n, w = 50, 0.3
    pos = rng.uniform(0, 10, (n, 2))
    vel = w * np.column_stack([-pos[:, 1], pos[:, 0]])  # rigid rotation, W = w
    b = TrajectoryBuilder(np.full(n, 0.2), np.ones(n), dim=2, cell=np.eye(2) * 10, periodic=[0, 0])
    frame = b.add_frame(0.0, pos, vel, np.full((n, 1), w))
    avg = volume_average(frame)
    assert avg["mean_rotation"].item() == pytest.approx(w)
    assert avg["eigen_rotation"].item() == pytest.approx(0.0, abs=1e-12)
    # kinetic stress about the mean velocity, positive in compression
    assert np.all(np.linalg.eigvalsh(avg["kinetic_stress"].values) > 0)
