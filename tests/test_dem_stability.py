"""Time-step limit, blow-up detection, and energy conservation of the undamped integration.

The limit of velocity Verlet is ``omega dt < 2`` for the stiffest mode of a contact between
the two smallest particles: the normal one, ``omega^2 = k / m_eff``, and the tangential one,
``omega^2 = k_t (1/m_i + 1/m_j + r_i^2/I_i + r_j^2/I_j)`` (the notes). A dt beyond it is refused
before anything is compiled; a run that becomes unphysical stops with :class:`BlowUpError` and
keeps the state at the start of its last good chunk on disk.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from dem_helpers import (
    RHO,
    K,
    R,
    assert_bitwise_equal,
    coordination,
    jammed_packing,
    lattice_packing,
    masses,
    periodic_scene,
)
from dem_helpers import snapshot as state
from test_dem_collisions import pair_scene

from dem.scene import Contact, Domain, Friction, LinearNormal, Particles, Scene, SceneError
from dem.simulation import BlowUpError, Simulation, TimeStepError


def pair_limit(dim, kt=None):
    """2 / omega_max of two smallest particles of radius R (normal and tangential modes)."""
    m = float(masses(R, dim))
    inertia = (0.4 if dim == 3 else 0.5) * m * R**2
    w2 = 2 * K / m
    if kt is not None:
        w2 = max(w2, kt * (2 / m + 2 * R**2 / inertia))
    return 2 / math.sqrt(w2)


def two_spheres(dim, friction=None):
    x = np.zeros((2, dim))
    x[1, 0] = 3 * R
    dom = Domain(lo=(-0.05,) * dim, hi=(0.05,) * dim, periodic=(False,) * dim)
    return Scene(Particles(R, x, density=RHO), Contact(LinearNormal(stiffness=K), friction), dom)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("kt", [None, K], ids=["frictionless", "stiff-tangential"])
def test_dt_beyond_the_limit_is_refused_naming_the_limit(dim, kt):
    friction = None if kt is None else Friction(mu=0.5, stiffness=kt)
    limit = pair_limit(dim, kt)
    if kt is not None:  # k_t = k: the tangential mode is the stiffer one (7/2 or 3 times)
        assert limit < pair_limit(dim)
    scene = two_spheres(dim, friction)
    for dt in (1.01 * limit, 3 * limit):
        with pytest.raises(TimeStepError) as err:
            Simulation(scene, dt=dt)
        assert f"{limit:.4g}" in str(err.value), (str(err.value), limit)
    with pytest.raises(TimeStepError, match="dt"):
        Simulation(scene, dt=-1e-6)
    with pytest.raises(TimeStepError, match="dt"):
        Simulation(scene, dt=float("nan"))


def test_dt_just_below_the_limit_is_accepted_with_a_warning():
    with pytest.warns(UserWarning, match="t_c/10"):
        sim = Simulation(two_spheres(3), dt=0.99 * pair_limit(3))
    assert sim.dt_limit == pytest.approx(pair_limit(3), rel=1e-12)


def head_on(dim, v_step=0.38, before=34):
    """Two particles closing at v0 with v0 dt = v_step R, dt = 0.95 of the limit, the gap
    closed after ``before + 0.4`` steps: the first overlap, ``0.6 v_step R``, is reached in
    step ``before + 1``, before any force has acted. Each particle moves less than half the
    skin (0.4 R) per step, so the pair is in the Verlet list in time. The contact is undamped:
    a dashpot acts on a pair within ``|v| dt/2`` of touching (its share of the step's impulse
    interval) and would slow the pair before the overlap this test needs."""
    dt = 0.95 * pair_limit(dim)
    v0 = v_step * R / dt
    law = LinearNormal(stiffness=K)
    scene = pair_scene(dim, law, v0, (before + 0.4) * v0 * dt)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # beyond t_c/10, on purpose
        return Simulation(scene, dt=dt)


@pytest.mark.parametrize("dim", [2, 3])
def test_overlap_blow_up_stops_the_run_and_keeps_the_last_good_chunk(dim, tmp_path):
    path = tmp_path / "blowup.npz"
    sim = head_on(dim)
    with pytest.raises(BlowUpError) as err:
        sim.run(100, chunk=10, checkpoint=path)
    msg = str(err.value)
    # the first overlap 0.6 * 0.38 R = 0.228 R > max_overlap = 0.2 R: caught in that step
    assert "overlap beyond max_overlap" in msg and "step 35" in msg, msg
    assert "overlap / radius = 0.228" in msg, msg
    assert f"{sim.dt_limit:.4g}" in msg
    assert err.value.checkpoint == path and path.exists()
    good = Simulation.from_checkpoint(path)
    assert good.step_count == 30  # the start of the chunk that blew up
    # it is the state a clean run has after 30 steps, bit for bit
    ref = head_on(dim)
    ref.run(30)
    assert_bitwise_equal(state(ref), state(good))
    # and it blows up again in the same step
    with pytest.raises(BlowUpError, match="step 35"):
        good.run(20, chunk=10, checkpoint=tmp_path / "again.npz")


def test_blow_up_without_a_checkpoint_path_saves_in_the_working_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sim = head_on(3)
    with pytest.raises(BlowUpError) as err:
        sim.run(100, chunk=20)
    assert (tmp_path / err.value.checkpoint).exists()
    assert Simulation.from_checkpoint(tmp_path / err.value.checkpoint).step_count == 20


@pytest.mark.parametrize("key", ["velocity", "angular_velocity", "position"])
def test_nan_in_the_initial_state_is_refused_by_particles(key):
    """A NaN never reaches the engine: Particles refuses it, naming the key."""
    x = np.array([[0.0, 0.0, 0.0], [3 * R, 0.0, 0.0]])
    data = {"velocity": np.zeros((2, 3)), "angular_velocity": np.zeros((2, 3)), "position": x}
    data[key] = data[key].copy()
    data[key][1, 0] = np.nan
    with pytest.raises(SceneError, match=f"particles.{key}"):
        Particles(R, density=RHO, **data)
    with pytest.raises(SceneError, match="particles.radius"):
        Particles([R, np.nan], x, density=RHO)


@pytest.mark.parametrize("dim", [2, 3])
def test_nan_arising_in_a_run_stops_it(dim, tmp_path):
    """A non-finite velocity that appears in the state (here: written into it between two
    runs) stops the next step with the non-finite status."""
    sim = head_on(dim, v_step=0.01, before=100)
    sim.run(10)
    sim.v[0, 0] = np.nan
    with pytest.raises(BlowUpError, match="non-finite") as err:
        sim.run(10, checkpoint=tmp_path / "nan.npz")
    assert "step 11" in str(err.value)


def test_energy_growing_without_work_stops_the_run(tmp_path):
    """dt_limit is the limit of one pair; an fcc packing (12 contacts a particle) has
    stiffer modes and is unstable at 0.9 dt_limit. With max_overlap = 1 out of the way, the
    energy detector (energy growing with no work put in) stops it, with the last good state
    on disk. The undamped 1e5-step run below shows it does not fire on a stable run."""
    rng = np.random.default_rng(2)
    r, x, v, box = lattice_packing(3, (3, 3, 3), rng, speed=1e-3)
    scene = periodic_scene(r, x, v, box)
    probe = Simulation(scene)
    sim = Simulation(
        Scene(scene.particles, scene.contact, scene.domain, max_overlap=1.0, track_energy=True),
        dt=0.9 * probe.dt_limit,
    )
    with pytest.raises(BlowUpError) as err:
        sim.run(5000, chunk=50, checkpoint=tmp_path / "e.npz")
    status = str(err.value).split("Last good state")[0]
    assert "energy growing" in status, status
    good = Simulation.from_checkpoint(err.value.checkpoint)
    assert good.step_count < sim.step_count


# --------------------------------------------------------------------------- conservation
@pytest.mark.parametrize("dim", [2, 3])
def test_undamped_dense_packing_conserves_energy_over_1e5_steps(dim, tmp_path):
    """Frictionless, e_n = 1, jammed periodic packing (overlaps ~1e-3 r, more than 2d
    contacts per non-rattler), shaken with a kinetic energy of 0.2 times its elastic energy:
    kinetic + elastic energy is conserved over 1e5 steps of dt = t_c/50.

    Tolerance: velocity Verlet conserves a shadow energy; the true energy of a contact
    oscillates about it with a relative amplitude (omega dt)^2 / 4 = (pi/50)^2 / 4 = 1e-3, so
    the deviation stays below 1e-3 of the total, and the drift (no secular growth: the mean
    of the last tenth against the first) below 5e-4."""
    prep = jammed_packing(dim, 100, seed=1)
    c = prep.contacts()
    assert coordination(prep) > 2 * dim  # jammed (isostatic: 2d)
    vol = np.sum(4 / 3 * np.pi * prep.radius**3 if dim == 3 else np.pi * prep.radius**2)
    lo, hi = (0.62, 0.68) if dim == 3 else (0.80, 0.88)  # random close packing near 0.64 / 0.84
    assert lo < vol / prep.volume < hi, vol / prep.volume
    assert 3e-4 * R < c["overlap"].mean() < 5e-3 * R
    rng = np.random.default_rng(1)
    v = rng.normal(size=prep.v.shape)
    v -= (prep.mass[:, None] * v).sum(0) / prep.mass.sum()
    v *= np.sqrt(2 * 0.2 * prep.energies()["elastic"] / np.sum(prep.mass[:, None] * v**2))
    sim = Simulation(periodic_scene(prep.radius, prep.positions, v, prep.H))
    assert sim.dt == pytest.approx(sim.t_c / 50, rel=1e-12)  # the default
    e = sim.energies()
    e0 = e["kinetic"] + e["elastic"]
    energy = []
    for _ in range(100):
        sim.run(1000, checkpoint=tmp_path / "blowup.npz")
        e = sim.energies()
        energy.append(e["kinetic"] + e["elastic"])
        assert e["dissipated"] == 0.0 and e["rotational"] == 0.0
    assert sim.step_count == 100_000
    dev = (np.array(energy) - e0) / e0
    drift = dev[-10:].mean() - dev[:10].mean()
    print(f"\n {dim}D: max |dE|/E = {np.abs(dev).max():.2e}, drift {drift:+.2e}")
    assert np.abs(dev).max() < 1e-3
    assert abs(drift) < 5e-4
    assert len(sim.contacts()["i"]) > sim.N  # still a dense packing
