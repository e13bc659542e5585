"""Rattlers and fabric of a sheared frictional packing (issue 11).

The frictionless rattler rule (fewer than d + 1 contacts, iterated) cascades through a
frictional packing: in a 2D biaxial test at mu = 0.5 it removed every particle from
e_D ~ 0.015 on (while Z was still 3.0-3.4), and the fabric, computed over the non-rattler
network only, was exactly 0 after that; the fabric-anisotropy law was then fitted to the few
points before. Now the rule follows the contact law (2 contacts with friction, d + 1
without: :func:`dem.timeseries.rattler_min_contacts`), ``fabric``/``anisotropy`` are taken
over all force-carrying contacts and ``fabric_nonrattler``/``anisotropy_nonrattler`` over
the non-rattler network.

Samples: N = 200 bidisperse disks, mu = 0.5, periodic biaxial test at I = 1e-3 and p = 1e-3
k2, to e_D ~ 0.2 (axial Hencky strain 0.09), 40 samples, two seeds (about 25 s of CPU each,
measured under load); a frictionless one at N = 100 to a small strain.
"""

import math

import numpy as np
import pytest

from constitutive import anisotropy as alaw
from dem.protocols import run_protocol
from dem.scene import Contact, Friction, LinearNormal
from dem.timeseries import (
    anisotropy,
    fabric_tensor,
    is_frictional,
    rattler_min_contacts,
    rattlers,
)

N = 200
SEEDS = (0, 1)


def _biaxial(seed, mu, n, strain, outputs):
    return run_protocol(
        {
            "type": "biaxial",
            "N": n,
            "mu": mu,
            "strain": strain,
            "outputs": outputs,
            "inertial_number": 1e-3,
            "seed": seed,
        }
    )


@pytest.fixture(scope="module", params=SEEDS)
def sheared(request):
    return _biaxial(request.param, 0.5, N, 0.09, 40)


# ----------------------------------------------------------------------------- the rule
def test_rule_is_a_function_of_the_contact_law():
    """Statics of one disk: a single contact force cannot be balanced; two can (equal,
    opposite, along the line through both contact points) with friction, while frictionless
    forces through the centre need d + 1 in general position. A particle whose only
    remaining contact is to a rattler is a rattler too (iterated)."""
    lin = LinearNormal(stiffness=1e5)
    assert not is_frictional(Contact(lin))
    assert not is_frictional(Contact(lin, Friction(mu=0.0)))  # mu = 0: no tangential force
    assert is_frictional(Contact(lin, Friction(mu=0.5)))
    assert [rattler_min_contacts(d, f) for d in (2, 3) for f in (False, True)] == [3, 2, 4, 2]
    # a closed ring 0-1-2-3 (two contacts each) and a chain 4-5-6 hanging on disk 0
    i = np.array([0, 1, 2, 3, 0, 4, 5])
    j = np.array([1, 2, 3, 0, 4, 5, 6])
    assert rattlers(i, j, 7, 2).all()  # frictionless: the ring falls, then disk 0
    assert rattlers(i, j, 7, 2, frictional=True).tolist() == [False] * 4 + [True] * 3
    assert rattlers(i, j, 7, 2, k_min=3).all()
    with pytest.raises(ValueError, match="k_min"):
        rattlers(i, j, 7, 2, k_min=0)


# ----------------------------------------------------------------------------- frictional
def test_rattlers_stay_few_in_a_sheared_frictional_packing(sheared):
    """With the frictional rule the rattler fraction stays well below 1 at every sample: the
    sample carries its confining pressure and s_D = 0.2-0.5 through a connected network, which
    a fraction near 1 would contradict. The bound 0.3 is a loose margin over the 0.01-0.17
    measured at this N (seeds 0-2; 0.02-0.14 at N = 300): a regression guard. Exact: removing
    a particle with fewer than two contacts cannot lower the mean coordination while Z >= 2,
    so the non-rattler Z is >= Z; and every non-rattler keeps at least 2 contacts."""
    ds = sheared
    assert ds.attrs["rattler_min_contacts"] == 2
    rat = ds["rattler_fraction"].values
    z = ds["coordination_number"].values
    z_nr = ds["coordination_number_nonrattler"].values
    assert np.all(rat < 0.3), rat.max()
    assert np.all(z >= 2.0)
    assert np.all(z_nr >= z - 1e-12) and np.all(z_nr >= 2.0)


def test_fabric_anisotropy_nonzero_aligned_and_smooth(sheared):
    """The fabric of all force-carrying contacts, at every one of the 41 samples:

    * non-zero anisotropy (it was exactly 0 from e_D ~ 0.015 on), with the major fabric
      direction along the compression axis y once sheared (e_D > 0.01): contacts gather along
      the major compressive stress (Oda 1972; Rothenburg and Bathurst 1989);
    * smooth: the rms sample-to-sample jump is below 2/sqrt(C), the rms difference of a
      between two *independent* networks of C contacts (each of <cos 2 theta>,
      <sin 2 theta> has variance 1/(2C)); successive quasi-static samples share most of
      their contacts, so they differ less. The largest jump is below half the range of a
      over the test (a regression guard: a collapse of the counted network is a jump of the
      whole range; measured <= 0.3 of it);
    * the fabric alone carries part of the strength (Rothenburg-Bathurst: s_D ~ (a + a_n +
      a_t)/2 with a_n, a_t >= 0 in compression): a/2 < s_D on average at the end;
    * exact: the non-rattler fabric differs from the full one by the k contacts taken out,
      |a_nr - a| <= 4 k / (C - k) (both fabrics have trace 1, the k removed n n have trace k).
    """
    ds = sheared
    a = ds["anisotropy"].values
    F = ds["fabric"].values
    e = ds["deviatoric_strain"].values
    assert np.all(np.isfinite(a)) and np.all(a > 0.0)
    np.testing.assert_allclose(np.trace(F, axis1=1, axis2=2), 1.0, rtol=1e-12)
    sheared_ = e > 0.01
    assert np.all(F[sheared_, 1, 1] > F[sheared_, 0, 0])

    C = ds["coordination_number"].values * N / 2
    jumps = np.diff(a)
    assert math.sqrt(np.mean(jumps**2)) < np.mean(2.0 / np.sqrt(C))
    assert np.abs(jumps).max() < 0.5 * np.ptp(a)

    s_d = ds["deviatoric_stress_fraction"].values
    late = e > 0.5 * e[-1]
    assert 0.5 * a[late].mean() < s_d[late].mean()

    a_nr = ds["anisotropy_nonrattler"].values
    rat = ds["rattler_fraction"].values
    c_nr = ds["coordination_number_nonrattler"].values * N * (1 - rat) / 2
    k = C - c_nr
    assert np.all(np.isfinite(a_nr))
    assert np.all(np.abs(a_nr - a) <= 4 * k / (C - k) + 1e-12)


def test_fabric_law_fitted_over_the_whole_test(sheared):
    """dA/de_D = beta_F (A_max - A) on the fabric anisotropy, by default over ALL samples
    (the pipeline's default, :data:`constitutive.anisotropy.UNTIL`), with finite standard
    errors; the stress law keeps its pre-peak range."""
    ds = sheared
    r = alaw.fit_test(ds, "anisotropy")
    assert r.y.size == ds.sizes["time"]
    for q in ("beta_F", "A_max"):
        assert np.isfinite(r.params[q]) and r.params[q] > 0
        assert r.stderr[q] is not None and np.isfinite(r.stderr[q])
        assert r.stderr[q] < r.params[q]  # relative standard error below 1
    # A_max lies within the range the fabric anisotropy covers over the test
    assert ds["anisotropy"].min() < r.params["A_max"] < ds["anisotropy"].max()
    table = alaw.fit_campaign(ds, "anisotropy")
    assert float(table["A_max"]) == pytest.approx(r.params["A_max"])
    assert alaw.fit_test(ds).y.size < ds.sizes["time"]  # s_D: to its peak


# ----------------------------------------------------------------------------- frictionless
def test_frictionless_packing_keeps_the_d_plus_1_rule():
    """mu = 0: the rule is d + 1 (= 3). Exact: every non-rattler keeps >= 3 contacts, so Z
    without rattlers is >= 3 wherever a backbone exists. The relaxed isotropic start has few
    rattlers (a few % in frictionless disk packings above jamming; < 0.2 asserted); under
    shear the marginal frictionless network can lose half its particles for a sample during
    a plastic event (0.51 once at N = 200), so the sheared samples are not bounded here."""
    ds = run_protocol(
        {
            "type": "biaxial",
            "N": 100,
            "mu": 0.0,
            "strain": 0.01,
            "outputs": 5,
            "inertial_number": 1e-3,
            "seed": 3,
        }
    )
    assert ds.attrs["rattler_min_contacts"] == 3
    rat = ds["rattler_fraction"].values
    assert rat[0] < 0.2
    backbone = rat < 1
    assert np.all(ds["coordination_number_nonrattler"].values[backbone] >= 3.0)
    assert np.all(np.isfinite(ds["anisotropy"].values))


def test_fabric_functions_agree_with_the_averages_module():
    """dem.timeseries and micromacro.averages define the anisotropy the same way (for equal
    disks the volume weights cancel): 2 (F1 - F_d)/tr F."""
    from micromacro.averages import volume_average
    from micromacro.trajectory import TrajectoryBuilder

    rng = np.random.default_rng(2)
    n = 40
    pos = rng.uniform(0, 10, (n, 2))
    i = rng.integers(0, n, 120)
    j = (i + rng.integers(1, n, 120)) % n
    br = pos[j] - pos[i]
    b = TrajectoryBuilder(np.full(n, 0.1), np.ones(n), dim=2, cell=np.eye(2) * 10, periodic=[0, 0])
    fr = b.add_frame(0.0, pos, contact_i=i, contact_j=j, contact_force=-br)
    avg = volume_average(fr)
    assert avg["anisotropy"].item() == pytest.approx(anisotropy(fabric_tensor(br, 2)), rel=1e-12)
