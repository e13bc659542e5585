"""Moduli: affine (Voigt) estimate vs exact lattice moduli and relaxed strain probes."""

import numpy as np
import pytest

from micromacro.moduli import (
    SpringNetwork,
    affine_stiffness,
    anisotropy_moduli,
    isotropic_moduli,
    lattice,
    linear_elastic_probe,
    probe_stiffness,
    to_voigt,
)

KN, KT = 2.0, 0.7


def test_probes_recover_linear_elastic_stand_in():
    for dim in (2, 3):
        c = probe_stiffness(linear_elastic_probe(1.5, 0.8), dim, amplitude=1e-4)
        mod = isotropic_moduli(c)
        assert mod["bulk_modulus"] == pytest.approx(1.5 + 2 * 0.8 / dim, rel=1e-10)
        assert mod["shear_modulus"] == pytest.approx(0.8, rel=1e-10)


def exact_voigt(kind, kn, kt):
    """Closed-form stiffness of the lattices (nearest-neighbour distance 1), from the sums
    over contact directions: hexagonal sum n_x^4 = 9/4, n_x^2 n_y^2 = 3/4, n_x^2 = 3 per
    particle (area sqrt3/2); square 2, 0, 2 (area 1); FCC 2, 1, 4 (volume 1/sqrt2)."""
    if kind == "hexagonal":
        s = 1 / np.sqrt(3)
        c11, c12, c66 = s * (9 * kn + 3 * kt) / 4, s * 3 * (kn - kt) / 4, s * 3 * (kn + kt) / 4
        return np.array([[c11, c12, 0], [c12, c11, 0], [0, 0, c66]])
    if kind == "square":
        return np.array([[kn, 0, 0], [0, kn, 0], [0, 0, kt / 2]])
    v = 1 / np.sqrt(2)  # FCC: C = (1/(2v)) [ (kn-kt) S4 + kt S2 terms ]
    c11 = (2 * (kn - kt) + 4 * kt) / (2 * v)
    c12 = (kn - kt) / (2 * v)
    c44 = ((kn - kt) + 0.25 * (4 + 4) * kt) / (2 * v)
    c = np.zeros((6, 6))
    c[:3, :3] = c12
    np.fill_diagonal(c[:3, :3], c11)
    c[3:, 3:] = np.eye(3) * c44
    return c


@pytest.mark.parametrize("kind,n", [("square", 3), ("hexagonal", 3), ("fcc", 2)])
def test_affine_equals_exact_lattice_moduli_and_relaxed_probes(kind, n):
    pos, cell, pairs, branch = lattice(kind, n)
    vol = abs(np.linalg.det(cell))
    affine = affine_stiffness(branch, KN, KT, vol)
    np.testing.assert_allclose(to_voigt(affine), exact_voigt(kind, KN, KT), atol=1e-12)
    net = SpringNetwork(pos, np.full(len(pos), 0.5), pairs, branch, vol, KN, KT)
    probed = probe_stiffness(net, len(cell), amplitude=1e-6)
    np.testing.assert_allclose(probed, affine, atol=1e-8 * np.abs(affine).max())


def test_hexagonal_central_springs_isotropic_lame():
    """Central springs on a hexagonal lattice: lambda = mu = sqrt3 k / 4 (2D)."""
    pos, cell, pairs, branch = lattice("hexagonal", 3)
    c = affine_stiffness(branch, 1.0, 0.0, abs(np.linalg.det(cell)))
    mod = isotropic_moduli(c)
    mu = np.sqrt(3) / 4
    assert mod["shear_modulus"] == pytest.approx(mu, rel=1e-12)
    assert mod["bulk_modulus"] == pytest.approx(mu + mu, rel=1e-12)  # lambda + mu in 2D


def test_disordered_network_relaxes_below_voigt_bound():
    """Remove bonds at random: non-affine relaxation lowers the stiffness, so
    C_affine - C_probe is positive semi-definite (Voigt upper bound), and strictly lower."""
    rng = np.random.default_rng(0)
    pos, cell, pairs, branch = lattice("hexagonal", 4)
    keep = rng.random(len(pairs)) > 0.2
    vol = abs(np.linalg.det(cell))
    net = SpringNetwork(pos, np.full(len(pos), 0.5), pairs[keep], branch[keep], vol, 1.0, 0.5)
    probed = to_voigt(probe_stiffness(net, 2, amplitude=1e-5))
    affine = to_voigt(affine_stiffness(branch[keep], 1.0, 0.5, vol))
    ev = np.linalg.eigvalsh(affine - probed)
    assert ev.min() > -1e-10 and ev.max() > 1e-2
    # halving the amplitude changes nothing for a linear network (probe convergence)
    probed2 = to_voigt(probe_stiffness(net, 2, amplitude=5e-6))
    np.testing.assert_allclose(probed2, probed, atol=1e-8)


def test_anisotropy_C1_C2_of_stretched_lattice():
    """A rectangular lattice with stiffer springs along y: C2 (major direction of the
    fabric weighting) > C1, A = C2 - C1 = k_y - k_x for unit spacings."""
    pos, cell, pairs, branch = lattice("square", 3)
    vertical = np.abs(branch[:, 1]) > 0.5
    kn = np.where(vertical, 3.0, 1.0)
    c = affine_stiffness(branch, kn, 0.0, abs(np.linalg.det(cell)))
    ref = np.diag([1.0, 2.0])  # major axis y
    an = anisotropy_moduli(c, ref)
    assert an["C1"] == pytest.approx(1.0) and an["C2"] == pytest.approx(3.0)
    assert an["A"] == pytest.approx(2.0) and an["C3"] == pytest.approx(0.0, abs=1e-12)


def test_central_force_hexagonal_lattice_with_and_without_rotations():
    """k_t = 0 on a triangular (hexagonal) lattice of springs k, spacing a (2D).

    From first principles: the triangular lattice has 3 bonds per particle, along
    theta = 0, 60, 120 deg, and an area sqrt3/2 a^2 per particle. A central spring
    stretched affinely stores (k/2) (a n.e.n)^2, so C_ijkl = (k a^2 / A) sum n_i n_j n_k n_l
    with sum cos^4 = 1 + 1/16 + 1/16 = 9/8, sum cos^2 sin^2 = 2 * 3/16 = 3/8:
    C11 = (9/8) k / (sqrt3/2) = 3 sqrt3 k / 4, C12 = C66 = sqrt3 k / 4 (independent of a).
    The affine field is exact: every particle is a centre of inversion symmetry, so the
    affine forces on it cancel and the relaxation has nothing to do. With k_t = 0 the
    rotations carry no stiffness: the relaxed moduli must not depend on ``rotations``
    (this used to fail: "Factor is exactly singular")."""
    k, a = 2.5, 0.3
    pos, cell, pairs, branch = lattice("hexagonal", 4, spacing=a)
    vol = abs(np.linalg.det(cell))
    exact = np.array(
        [
            [3 * np.sqrt(3) * k / 4, np.sqrt(3) * k / 4, 0],
            [np.sqrt(3) * k / 4, 3 * np.sqrt(3) * k / 4, 0],
            [0, 0, np.sqrt(3) * k / 4],
        ]
    )
    probed = {}
    for rot in (True, False):
        net = SpringNetwork(pos, np.full(len(pos), a / 2), pairs, branch, vol, k, 0.0, rot)
        probed[rot] = to_voigt(probe_stiffness(net, 2, amplitude=1e-6))
        np.testing.assert_allclose(probed[rot], exact, atol=1e-9 * k)
    np.testing.assert_allclose(probed[True], probed[False], atol=1e-12 * k)


def test_central_force_square_lattice_has_zero_shear_modulus():
    """Square lattice, central springs only: C11 = C22 = k, C12 = 0 and C66 = 0 exactly
    (shear is a floppy mode: it stretches no spring to first order). The network is
    singular (floppy modes), so this runs through the least-squares branch."""
    pos, cell, pairs, branch = lattice("square", 5)
    vol = abs(np.linalg.det(cell))
    for rot in (True, False):
        net = SpringNetwork(pos, np.full(len(pos), 0.5), pairs, branch, vol, 3.0, 0.0, rot)
        c = to_voigt(probe_stiffness(net, 2, amplitude=1e-6))
        np.testing.assert_allclose(c, np.diag([3.0, 3.0, 0.0]), atol=1e-9)


@pytest.mark.parametrize(
    "kind,n,dilution", [("hexagonal", 6, 0.3), ("hexagonal", 6, 0.5), ("fcc", 2, 0.5)]
)
def test_diluted_central_force_network_rotations_do_not_matter(kind, n, dilution):
    """A diluted central-force network (k_t = 0) relaxes non-affinely and may have floppy
    modes and particles without contacts. Rotations carry no stiffness: rotations=True and
    False give the same moduli, both below the Voigt bound, and the same as a dense
    pseudo-inverse solve of the same equilibrium equations (an independent solver)."""
    rng = np.random.default_rng(3)
    pos, cell, pairs, branch = lattice(kind, n)
    keep = rng.random(len(pairs)) > dilution
    vol = abs(np.linalg.det(cell))
    d = len(cell)
    args = (pos, np.full(len(pos), 0.5), pairs[keep], branch[keep], vol, 1.0, 0.0)
    c_rot = probe_stiffness(SpringNetwork(*args, rotations=True), d, amplitude=1e-6)
    net = SpringNetwork(*args, rotations=False)
    c_tr = probe_stiffness(net, d, amplitude=1e-6)
    np.testing.assert_allclose(c_rot, c_tr, atol=1e-10)
    kpinv = np.linalg.pinv(net.K.toarray(), rcond=1e-10, hermitian=True)
    net._solve = lambda rhs: kpinv @ rhs
    np.testing.assert_allclose(probe_stiffness(net, d, amplitude=1e-6), c_tr, atol=1e-10)
    affine = to_voigt(affine_stiffness(branch[keep], 1.0, 0.0, vol))
    ev = np.linalg.eigvalsh(affine - to_voigt(c_tr))
    assert ev.min() > -1e-10 and ev.max() > 1e-2


def test_spring_network_refuses_negative_stiffness():
    pos, cell, pairs, branch = lattice("square", 2)
    with pytest.raises(ValueError, match="k_t"):
        SpringNetwork(pos, np.full(len(pos), 0.5), pairs, branch, 4.0, 1.0, -1.0)


@pytest.mark.parametrize("kind,n", [("square", 3), ("hexagonal", 3), ("fcc", 2)])
def test_central_force_lattices_relaxed_equal_exact_with_and_without_rotations(kind, n):
    """k_t = 0 on the three Bravais lattices: the relaxed moduli equal the closed forms of
    exact_voigt(kind, k_n, 0) (square: C66 = 0, a floppy shear; FCC: C44 = C12 = k_n/sqrt2)
    whether or not rotations are requested."""
    pos, cell, pairs, branch = lattice(kind, n)
    vol = abs(np.linalg.det(cell))
    for rot in (True, False):
        net = SpringNetwork(pos, np.full(len(pos), 0.5), pairs, branch, vol, KN, 0.0, rot)
        probed = to_voigt(probe_stiffness(net, len(cell), amplitude=1e-6))
        np.testing.assert_allclose(probed, exact_voigt(kind, KN, 0.0), atol=1e-9 * KN)
