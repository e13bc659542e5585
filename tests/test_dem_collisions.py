"""Binary collisions against analytic results: linear spring-dashpot, Hertz, Luding; LAMMPS.

Each collision is integrated step by step (``sim.run(1)``); the contact duration is measured
from the zero crossings of the overlap, interpolated linearly between steps, and the restitution
from the relative normal velocity once the particles have separated.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from dem.contact_laws import luding_first_restitution, luding_k2, luding_sticking_velocity
from dem.scene import Contact, Domain, HertzNormal, LinearNormal, LudingNormal, Particles, Scene
from dem.simulation import Simulation

R = 1e-3  # m
RHO = 2500.0  # kg/m^3 (kg/m^2 in 2D)


def mass(dim: int, r: float = R) -> float:
    return RHO * (4.0 / 3.0 * math.pi * r**3 if dim == 3 else math.pi * r**2)


def pair_scene(dim, normal, v0, gap):
    """Two equal particles on the x axis, ``gap`` apart, approaching at relative speed v0."""
    x = np.zeros((2, dim))
    x[0, 0], x[1, 0] = -R - gap / 2, R + gap / 2
    v = np.zeros((2, dim))
    v[0, 0], v[1, 0] = v0 / 2, -v0 / 2
    dom = Domain(lo=(-0.05,) * dim, hi=(0.05,) * dim, periodic=(False,) * dim)
    return Scene(Particles(R, x, density=RHO, velocity=v), Contact(normal), dom)


def collide(scene, dt, max_steps=200_000):
    """Run a two-particle collision; return (e_n, t_c, max overlap, sim).

    ``t_c`` from the overlap's zero crossings interpolated between steps; ``e_n`` from the
    relative velocity after separation.
    """
    sim = Simulation(scene, dt=dt)
    r = sim.radius

    def overlap():
        x = sim.positions
        return r[0] + r[1] - float(np.linalg.norm(x[1] - x[0]))

    v0 = float(np.linalg.norm(sim.v[1] - sim.v[0]))
    d_prev, t_prev = overlap(), sim.time
    t_in = t_out = None
    dmax = 0.0
    for _ in range(max_steps):
        sim.run(1)
        d = overlap()
        dmax = max(dmax, d)
        if t_in is None and d > 0 >= d_prev:
            t_in = t_prev + (sim.time - t_prev) * (-d_prev) / (d - d_prev)
        elif t_in is not None and d <= 0 < d_prev:
            t_out = t_prev + (sim.time - t_prev) * d_prev / (d_prev - d)
            break
        d_prev, t_prev = d, sim.time
    else:
        return 0.0, math.inf, dmax, sim
    sim.run(1)
    n = (sim.positions[1] - sim.positions[0]) / np.linalg.norm(sim.positions[1] - sim.positions[0])
    e = float(np.dot(sim.v[1] - sim.v[0], n)) / v0
    return e, t_out - t_in, dmax, sim


def linear_analytic(k, meff, e):
    """t_c and gamma of the linear spring-dashpot with restitution e (the notes' formulas)."""
    # exp(-eta t_c) = e, t_c = pi / sqrt(w0^2 - eta^2)  =>  eta = -ln(e) w0 / sqrt(pi^2 + ln^2 e)
    w0 = math.sqrt(k / meff)
    eta = -math.log(e) * w0 / math.sqrt(math.pi**2 + math.log(e) ** 2)
    return math.pi / math.sqrt(w0**2 - eta**2), 2 * meff * eta


def linear_collision(dim, e, steps_per_tc, v0=0.1, k=1e4, phase=0.5):
    """Collision on the linear law at dt = t_c/steps_per_tc, contact starting ``phase`` dt
    after a step (phase 0.5: mid-step)."""
    meff = mass(dim) / 2
    tc, _ = linear_analytic(k, meff, e)
    dt = tc / steps_per_tc
    sc = pair_scene(dim, LinearNormal(stiffness=k, restitution=e), v0, (3 + phase) * v0 * dt)
    e_num, tc_num, _, _ = collide(sc, dt)
    return e_num, tc_num, tc


@pytest.mark.parametrize("dim", [2, 3])
def test_linear_restitution_and_duration(dim):
    for e in (0.3, 0.8):
        for phase in (0.2, 0.5, 0.8):
            e_num, tc_num, tc = linear_collision(dim, e, 50, phase=phase)
            assert abs(e_num / e - 1) < 1e-3, (e, phase, e_num)
            assert abs(tc_num / tc - 1) < 1e-3, (e, phase, tc_num, tc)


def hertz_constant() -> float:
    """t_c v^(1/5) (m^2/(R E^2))^(-1/5) for f = (4/3) E sqrt(R) delta^1.5, from energy
    conservation: t_c = 2 (delta_max / v) int_0^1 dx / sqrt(1 - x^(5/2)),
    delta_max = (15 m v^2 / (16 E sqrt R))^(2/5)."""
    integral = quad(lambda x: 1.0 / math.sqrt(1.0 - x**2.5), 0.0, 1.0, limit=200)[0]
    return 2.0 * integral * (15.0 / 16.0) ** 0.4


def test_hertz_duration_and_velocity_independent_restitution():
    assert abs(hertz_constant() - 2.87) < 0.005  # the textbook constant
    law = HertzNormal(youngs_modulus=1e7, poisson_ratio=0.3, restitution=0.6)
    meff, reff = mass(3) / 2, R / 2
    es = []
    for v0 in (0.03, 0.3, 3.0):
        tc = hertz_constant() * (meff**2 / (reff * law.effective_modulus**2 * v0)) ** 0.2
        dt = tc / 200
        e_num, tc_num, dmax, _ = collide(pair_scene(3, law, v0, 3.5 * v0 * dt), dt)
        # the dashpot lengthens the contact; check the elastic limit with e -> 1 below
        es.append(e_num)
        assert abs(e_num / 0.6 - 1) < 2e-3, (v0, e_num)
    assert max(es) - min(es) < 1e-3, es
    elastic = HertzNormal(youngs_modulus=1e7, poisson_ratio=0.3, restitution=1.0)
    for v0 in (0.03, 0.3, 3.0):
        tc = hertz_constant() * (meff**2 / (reff * elastic.effective_modulus**2 * v0)) ** 0.2
        dt = tc / 100
        e_num, tc_num, dmax, _ = collide(pair_scene(3, elastic, v0, 3.5 * v0 * dt), dt)
        assert abs(tc_num / tc - 1) < 0.01, (v0, tc_num, tc)
        assert abs(e_num - 1) < 1e-3, (v0, e_num)


def luding_collision(law, v0, steps_per_tc=400):
    meff = mass(3) / 2
    dt = math.pi * math.sqrt(meff / law.k2max) / steps_per_tc
    gap = 3.5 * v0 * dt + (law.vdw_range if law.vdw_range else 0.0)
    return collide(pair_scene(3, law, v0, gap), dt)


def test_luding_first_impact_restitution():
    k1, k2max = 1e4, 5e4
    # no dashpot, no adhesion, phi_f = 0: e_n = sqrt(k1/k2max)
    e, _, _, _ = luding_collision(LudingNormal(k1=k1, k2max=k2max), 0.1)
    assert abs(e / math.sqrt(k1 / k2max) - 1) < 1e-3, e
    # phi_f > 0: k2 depends on the maximum overlap reached, which depends on the velocity
    law = LudingNormal(k1=k1, k2max=k2max, phi_f=0.05)
    for v0 in (0.1, 0.5):
        e, _, dmax, _ = luding_collision(law, v0)
        k2 = luding_k2(k1, k2max, 0.05, dmax, R / 2)
        assert k1 < k2 < k2max
        assert abs(e / math.sqrt(k1 / k2) - 1) < 2e-3, (v0, e, math.sqrt(k1 / k2))
    # adhesion kc: the notes' e_n^(1); check the oracle's closed form against the energy
    # balance (loading k1, unloading k2 to delta_0, tension on k2 then along -kc delta)
    kc = 2e3
    d0 = 1 - k1 / k2max  # delta_0 / delta_max
    dmin = k2max * d0 / (k2max + kc)
    lost = k2max * (d0 - dmin) ** 2 + kc * dmin**2
    e_energy = math.sqrt((k1**2 / k2max - lost) / k1)
    assert abs(luding_first_restitution(k1, k2max, kc) - e_energy) < 1e-12
    e, _, _, _ = luding_collision(LudingNormal(k1=k1, k2max=k2max, kc=kc), 0.1)
    assert abs(e / e_energy - 1) < 1e-3, (e, e_energy)


def test_luding_sticking_velocity_with_van_der_waals():
    k1, k2max, kc, f0, ra = 1e4, 5e4, 2e3, 2e-3, 2e-5
    meff = mass(3) / 2
    law = LudingNormal(k1=k1, k2max=k2max, kc=kc, vdw_force=f0, vdw_range=ra)
    v_stick = luding_sticking_velocity(k1, k2max, kc, f0, ra, meff)
    # independent energy balance: the impact reaches delta with (1/2)k1 d^2 - f0 d =
    # (1/2) m v^2 + f0 ra / 2; the particles leave the contact with a d^2 - f0 d and escape
    # the attraction's well f0 ra / 2
    a = 0.5 * k1**2 / k2max - 0.5 * k2max * kc * (1 - k1 / k2max) ** 2 / (k2max + kc)

    def v_final(v):
        e0 = 0.5 * meff * v**2 + 0.5 * f0 * ra
        d = (f0 + math.sqrt(f0**2 + 2 * k1 * e0)) / k1
        ek = a * d**2 - f0 * d - 0.5 * f0 * ra
        return math.sqrt(2 * ek / meff) if ek > 0 else 0.0

    assert v_final(0.99 * v_stick) == 0.0 < v_final(1.01 * v_stick)
    # below: stays together (the gap never exceeds the range after the first impact)
    v0 = 0.9 * v_stick
    _, _, _, sim = luding_collision(law, v0, steps_per_tc=200)
    gaps = []
    for _ in range(40):
        sim.run(int(ra / (v0 * sim.dt)) + 1)
        gaps.append(np.linalg.norm(sim.positions[1] - sim.positions[0]) - 2 * R)
    assert max(gaps) < ra, max(gaps)
    # above: separates with the predicted velocity (measured well outside the range)
    v0 = 1.5 * v_stick
    e, _, _, sim = luding_collision(law, v0, steps_per_tc=200)
    steps = int(3 * ra / (0.1 * v0 * sim.dt)) + 1
    sim.run(steps)
    x = sim.positions
    assert np.linalg.norm(x[1] - x[0]) - 2 * R > ra
    v_rel = float(np.linalg.norm(sim.v[1] - sim.v[0]))
    assert abs(v_rel / v_final(v0) - 1) < 5e-3, (v_rel, v_final(v0))


# --------------------------------------------------------------------------- LAMMPS
def lammps_collision(k, gn, v0, dt, gap, workdir):
    """The same head-on collision in LAMMPS (pair gran/hooke, no friction, no history)."""
    from micromacro.app.peers.lammps import run_lammps

    nsteps = int((gap / v0 + 3 * math.pi * math.sqrt(mass(3) / 2 / k)) / dt) + 5
    script = f"""
units si
atom_style sphere
atom_modify map array
dimension 3
boundary f f f
newton off
comm_modify vel yes
region box block -0.05 0.05 -0.05 0.05 -0.05 0.05
create_box 1 box
create_atoms 1 single {-R - gap / 2:.17g} 0 0
create_atoms 1 single {R + gap / 2:.17g} 0 0
set atom * diameter {2 * R:.17g} density {RHO:.17g}
velocity all set 0 0 0
set atom 1 vx {v0 / 2:.17g}
set atom 2 vx {-v0 / 2:.17g}
pair_style gran/hooke {k:.17g} 0.0 {gn:.17g} 0.0 0.0 0
pair_coeff * *
neighbor {R:.6g} bin
fix 1 all nve/sphere
timestep {dt:.17g}
variable gap equal x[2]-x[1]-{2 * R:.17g}
variable vr equal vx[2]-vx[1]
fix out all print 1 "$(step) ${{gap}} ${{vr}}" file traj.txt screen no
run {nsteps}
"""
    run_lammps(script, workdir)
    a = np.loadtxt(workdir / "traj.txt", comments="#")
    step, gapv, vr = a[:, 0], a[:, 1], a[:, 2]
    ov = -gapv
    i_in = int(np.argmax(ov > 0))
    i_out = i_in + int(np.argmax(ov[i_in:] <= 0))
    t = step * dt

    def cross(i):
        return t[i - 1] + (t[i] - t[i - 1]) * ov[i - 1] / (ov[i - 1] - ov[i])

    return -vr[-1] / vr[0], cross(i_out) - cross(i_in)


@pytest.mark.peer
def test_head_on_collision_matches_lammps(tmp_path):
    from micromacro.app.peers.lammps import find_lammps

    if find_lammps() is None:
        pytest.skip("LAMMPS (lmp) is not installed")
    k, v0 = 1e4, 0.1
    meff = mass(3) / 2
    # gamma = gn m_eff (LAMMPS' gran/hooke convention), chosen for e_n = 0.5
    _, gamma = linear_analytic(k, meff, 0.5)
    gn = gamma / meff  # 1/s
    eta = gn / 2
    tc = math.pi / math.sqrt(k / meff - eta**2)
    e_exact = math.exp(-eta * tc)
    rows = []
    for n in (50, 1000):
        dt = tc / n
        gap = 3.5 * v0 * dt
        e_l, tc_l = lammps_collision(k, gn, v0, dt, gap, tmp_path / f"n{n}")
        sc = pair_scene(3, LinearNormal(stiffness=k, damping_per_mass=gn), v0, gap)
        e_o, tc_o, _, _ = collide(sc, dt)
        rows.append((n, e_l / e_exact - 1, e_o / e_exact - 1, tc_l / tc - 1, tc_o / tc - 1))
    print("\n dt=t_c/N  e_n err LAMMPS  e_n err ours  t_c err LAMMPS  t_c err ours")
    for r in rows:
        print("  {:5d}   {:+.2e}     {:+.2e}    {:+.2e}     {:+.2e}".format(*r))
    n, el, eo, tl, to = rows[1]  # t_c/1000: both agree with the analytic value
    assert abs(el) < 1e-3 and abs(eo) < 1e-3 and abs(tl) < 1e-3 and abs(to) < 1e-3
    assert abs(el - eo) < 1e-3 and abs(tl - to) < 1e-3
    n, el, eo, tl, to = rows[0]  # t_c/50: LAMMPS' half-step dashpot is first order (~eta dt)
    assert abs(eo) < 1e-3 and abs(to) < 1e-3
    assert abs(el) < 2 * eta * tc / n


def test_luding_impact_beyond_the_plastic_limit():
    """An impact fast enough to pass delta* = k2max/(k2max - k1) phi_f 2 r_eff loads on k1 up
    to delta*, then elastically on k2max (Luding 2008): no plastic overlap beyond the limit.
    Energy: m v^2/2 = k1 delta*^2/2 + k2max [(dm - d0*)^2 - (delta* - d0*)^2]/2 with
    d0* = (1 - k1/k2max) delta*; all of k2max (dm - d0*)^2/2 comes back."""
    k1, k2max, phi_f = 1e4, 5e4, 0.01
    law = LudingNormal(k1=k1, k2max=k2max, phi_f=phi_f)
    dstar = k2max / (k2max - k1) * phi_f * 2 * (R / 2)
    d0 = (1 - k1 / k2max) * dstar
    meff = mass(3) / 2
    v0 = 3.0 * dstar * math.sqrt(k1 / meff)  # three times the speed that just reaches delta*
    e, _, dmax, _ = luding_collision(law, v0)
    kin = 0.5 * meff * v0**2
    dm = d0 + math.sqrt((kin - 0.5 * k1 * dstar**2) * 2 / k2max + (dstar - d0) ** 2)
    e_exact = math.sqrt(0.5 * k2max * (dm - d0) ** 2 / kin)
    assert dmax > dstar
    assert abs(dmax / dm - 1) < 1e-3, (dmax, dm)
    assert abs(e / e_exact - 1) < 2e-3, (e, e_exact)


# --------------------------------------------------------------------------- many pairs at once
SIZE_RATIOS = (1.0, 1.5, 2.0, 3.0, 5.0, 10.0)


def pair_sweep(e, ratios=SIZE_RATIOS, phases=8, steps_per_tc=None, per_mass=False, k=1e4, v0=0.1):
    """Independent head-on collisions in one scene: for each size ratio q (a sphere of radius R
    against one of radius q R) ``phases`` pairs whose contacts start at phases (j + 1/2)/phases
    of a step, far apart in a big box. dt is the default (t_c/50 of two spheres of radius R)
    or t_c(R, R)/steps_per_tc.

    Returns the relative errors of e_n and t_c of every pair against the closed forms
    ``t_c = pi / sqrt(k/m_eff - eta^2)``, ``e_n = exp(-eta t_c)`` of its own m_eff and gamma
    (with ``per_mass`` the law is given by gamma/m_eff, LAMMPS style, chosen for e_n at
    R:R). t_c is measured exactly from the straight free flights: the contact starts at
    gap/v0 (the pair flies freely from the start) and ends where the line of the separated
    pair's overlap, delta(t) = delta_end + u (t - t_end), crosses zero.
    """
    m0 = mass(3)
    tc0, gamma0 = linear_analytic(k, m0 / 2, e) if e < 1 else (math.pi * math.sqrt(m0 / 2 / k), 0)
    if per_mass:
        law = LinearNormal(stiffness=k, damping_per_mass=gamma0 / (m0 / 2))
    else:
        law = LinearNormal(stiffness=k, restitution=e)
    dt = None if steps_per_tc is None else tc0 / steps_per_tc
    dt_used = tc0 / 50 if dt is None else dt
    q = np.repeat(np.asarray(ratios, float), phases)
    ph = np.tile((np.arange(phases) + 0.5) / phases, len(ratios))
    npair = len(q)
    gap = (2.0 + ph) * v0 * dt_used
    side = int(math.ceil(npair ** (1 / 3)))
    spacing = 2.5 * R * (1 + max(ratios)) + 10 * R
    cells = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    centre = (cells[:npair] + 0.5) * spacing
    ra, rb = np.full(npair, R), q * R
    ma, mb = mass(3, ra), mass(3, rb)
    x = np.concatenate([centre, centre])
    x[:npair, 0] -= ra + gap / 2
    x[npair:, 0] += rb + gap / 2
    v = np.zeros_like(x)
    v[:npair, 0] = v0 * mb / (ma + mb)  # no net momentum: the pairs stay in their cells
    v[npair:, 0] = -v0 * ma / (ma + mb)
    hi = (side * spacing,) * 3
    dom = Domain(lo=(0.0,) * 3, hi=hi, periodic=(False,) * 3)
    sc = Scene(Particles(np.concatenate([ra, rb]), x, density=RHO, velocity=v), Contact(law), dom)
    sim = Simulation(sc, dt=dt)
    assert math.isclose(sim.dt, dt_used, rel_tol=1e-12)
    meff = ma * mb / (ma + mb)
    gamma = gamma0 / (m0 / 2) * meff if per_mass else gamma0 / math.sqrt(m0 / 2) * np.sqrt(meff)
    eta = gamma / (2 * meff)
    tc = np.pi / np.sqrt(k / meff - eta**2)
    e_exact = np.exp(-eta * tc)
    sim.run(int(math.ceil((1.3 * tc.max() + 4 * dt_used) / dt_used)))
    xs = sim.to_scene_order(sim.positions)
    vs = sim.to_scene_order(sim.v)
    delta = ra + rb - (xs[npair:, 0] - xs[:npair, 0])
    u = vs[:npair, 0] - vs[npair:, 0]  # approach rate d(delta)/dt
    assert np.all(u < 0) and np.all(delta < -np.abs(u) * dt_used)  # all separated, free
    t_out = sim.time - delta / u
    t_in = gap / v0
    return -u / v0 / e_exact - 1.0, (t_out - t_in) / tc - 1.0, sim


@pytest.mark.parametrize("e", [0.1, 0.3, 0.5, 0.9, 1.0])
def test_restitution_and_duration_at_the_default_dt_for_every_size_ratio_and_phase(e):
    """At the default dt = t_c/50 of the smallest pair, every pair of size ratio 1:1 ... 1:10
    (t_c/dt from 50 to 71), at every phase of the contact's start within a step, has e_n and t_c
    within 1e-3 of the closed forms (before the step-averaged dashpot, a contact ending at
    another phase than it started cost up to 2.4e-2 in e_n at e_n = 0.3)."""
    err_e, err_t, sim = pair_sweep(e, phases=12)
    assert sim.dt == pytest.approx(sim.t_c / 50, rel=1e-12)
    assert np.abs(err_e).max() < 1e-3, np.abs(err_e).max()
    assert np.abs(err_t).max() < 1e-3, np.abs(err_t).max()


@pytest.mark.parametrize("per_mass", [False, True], ids=["restitution", "damping_per_mass"])
def test_restitution_and_duration_are_second_order_at_any_phase(per_mass):
    """Worst error over contact phases and size ratios 1:1 and 1:3, at t_c/dt = 25.3 ... 200.7
    (no whole numbers, so the errors of the contact's start and end do not cancel): fitted order
    >= 1.8 in dt for e_n and t_c, with e_n given (the dashpot's discrete correction on) and with
    gamma/m_eff given (the scheme alone)."""
    ratios = np.array([25.3, 50.5, 62.33, 100.5, 200.7])
    for e in (0.3, 0.7):
        we, wt = [], []
        for n in ratios:
            err_e, err_t, _ = pair_sweep(
                e, ratios=(1.0, 3.0), phases=8, steps_per_tc=n, per_mass=per_mass
            )
            we.append(np.abs(err_e).max())
            wt.append(np.abs(err_t).max())
        order_e = np.polyfit(np.log(1 / ratios), np.log(we), 1)[0]
        order_t = np.polyfit(np.log(1 / ratios), np.log(wt), 1)[0]
        assert order_e >= 1.8, (e, order_e, we)
        assert order_t >= 1.8, (e, order_t, wt)
