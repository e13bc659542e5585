"""Tangential contact laws against analytic results: oblique impacts on a wall (sticking and
sliding), a sphere on an incline, rolling resistance. 2D (disks) and 3D (spheres).

All scenes share one kernel per dimension (friction + rolling + walls + gravity, periodic along
the wall's plane): oblique impacts use zero gravity and mu_r = 0 (no rolling resistance).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dem.scene import Contact, Domain, Friction, LinearNormal, Particles, Resistance, Scene, Wall
from dem.simulation import Simulation

R = 1e-3
RHO = 2500.0
K = 1e4


def props(dim):
    m = RHO * (4.0 / 3.0 * math.pi * R**3 if dim == 3 else math.pi * R**2)
    inertia = (0.4 if dim == 3 else 0.5) * m * R**2
    return m, inertia, 1.0 + m * R**2 / inertia  # q = 7/2 (spheres) or 3 (disks)


def floor_scene(dim, pos, vel, omega, friction, rolling, gravity, e=1.0, wall_friction=True):
    """One particle above a floor wall (normal +y in 2D, +z in 3D), periodic along the floor."""
    up = dim - 1
    lo = (-5 * R,) * dim
    hi = (5 * R,) * (dim - 1) + (20 * R,)
    lo = lo[:-1] + (0.0,)
    per = (True,) * (dim - 1) + (False,)
    normal = tuple(1.0 if a == up else 0.0 for a in range(dim))
    law = LinearNormal(stiffness=K, restitution=e) if e < 1 else LinearNormal(stiffness=K)
    return Scene(
        Particles(
            R,
            np.array([pos], float),
            density=RHO,
            velocity=np.array([vel], float),
            angular_velocity=np.array([omega], float).reshape(1, -1),
        ),
        Contact(law, friction, rolling),
        Domain(lo=lo, hi=hi, periodic=per),
        walls=(Wall(normal=normal, position=0.0, friction=wall_friction),),
        gravity=tuple(gravity),
        track_energy=True,
    )


def contact_point_velocity(sim, dim):
    """Tangential (x) velocity of the particle's lowest point."""
    if dim == 3:
        return sim.v[0, 0] - R * sim.w[0, 1]
    return sim.v[0, 0] + R * sim.w[0, 0]


def impact(dim, u0, vn, mu, kt, e=1.0, steps_per_tc=200):
    m, _, _ = props(dim)
    w0 = math.sqrt(K / m)
    ln = math.log(e)
    eta = -ln * w0 / math.sqrt(math.pi**2 + ln**2)
    # dt divides the contact duration: the dashpot's jump at contact then costs no O(dt) error
    dt = math.pi / math.sqrt(w0**2 - eta**2) / steps_per_tc
    pos = np.zeros(dim)
    pos[-1] = R + 2.5 * vn * dt
    vel = np.zeros(dim)
    vel[0], vel[-1] = u0, -vn
    fr = Friction(mu=mu, stiffness=kt)
    ro = Resistance(mu=0.0, stiffness=kt)
    sc = floor_scene(dim, pos, vel, np.zeros(3 if dim == 3 else 1), fr, ro, np.zeros(dim), e)
    sim = Simulation(sc, dt=dt)
    n = int(3 * math.pi / w0 / dt) + 10
    sim.run(n)
    assert sim.positions[0, -1] > R  # separated
    return sim


@pytest.mark.parametrize("dim", [2, 3])
def test_oblique_impact_sticking_and_sliding(dim):
    """Undamped normal spring and k_t = k_n / q: the tangential oscillation of the contact
    point has the normal one's frequency, so f_t / f_n is constant during the impact. It
    sticks throughout for psi = u0 / (q mu v_n) <= 1 (contact-point velocity reversed,
    u_f = -u0) and slides throughout above (u_f = u0 - 2 q mu v_n; the centre loses
    2 mu v_n)."""
    m, _, q = props(dim)
    mu, vn = 0.3, 0.01
    for psi in (0.3, 0.8, 1.25, 3.0):
        u0 = psi * q * mu * vn
        sim = impact(dim, u0, vn, mu, K / q)
        uf = contact_point_velocity(sim, dim)
        expect = -u0 if psi <= 1 else u0 - 2 * q * mu * vn
        assert abs(uf - expect) < 2e-3 * u0, (psi, uf, expect)
        assert abs(sim.v[0, -1] / vn - 1) < 1e-3  # normal restitution 1
        if psi > 1:
            assert abs((u0 - sim.v[0, 0]) / (2 * mu * vn) - 1) < 1e-3


def test_oblique_impact_sliding_with_normal_damping():
    """Sliding throughout: the tangential impulse is mu times the compressive part of the
    normal impulse (the dashpot pulls at the end of the contact, where friction is off)."""
    dim = 3
    m, _, q = props(dim)
    mu, vn, e = 0.2, 0.01, 0.5
    # fast enough for the spring to exceed mu f_n in the first step (the dashpot makes f_n
    # jump to gamma v_n at contact), so that it slides from the start
    u0 = 100 * q * mu * vn
    sim = impact(dim, u0, vn, mu, K / q, e=e, steps_per_tc=400)
    w0 = math.sqrt(K / m)
    ln = math.log(e)
    eta = -ln * w0 / math.sqrt(math.pi**2 + ln**2)
    w = math.sqrt(w0**2 - eta**2)
    # delta(t) = vn/w exp(-eta t) sin(w t); the force m (-delta'') changes sign at t*
    ts = (math.pi - math.atan2(2 * eta * w, w**2 - eta**2)) / w
    ddot = vn / w * math.exp(-eta * ts) * (w * math.cos(w * ts) - eta * math.sin(w * ts))
    j_plus = vn - ddot  # compressive normal impulse / m
    assert j_plus > (1 + e) * vn
    assert abs(sim.v[0, -1] / (e * vn) - 1) < 1e-3
    assert abs((u0 - sim.v[0, 0]) / (mu * j_plus) - 1) < 2e-3, (u0 - sim.v[0, 0], mu * j_plus)


def resting(
    dim, gravity, friction, rolling, vel=None, omega=None, steps_per_tc=50, wall_friction=True
):
    m, _, _ = props(dim)
    g = np.asarray(gravity, float)
    pos = np.zeros(dim)
    pos[-1] = R - m * abs(g[-1]) / K
    vel = np.zeros(dim) if vel is None else vel
    omega = np.zeros(3 if dim == 3 else 1) if omega is None else omega
    sc = floor_scene(dim, pos, vel, omega, friction, rolling, g, e=0.3, wall_friction=wall_friction)
    dt = math.pi * math.sqrt(m / K) / steps_per_tc
    return Simulation(sc, dt=dt)


@pytest.mark.parametrize("dim", [2, 3])
def test_incline_sticks_below_atan_mu_and_slides_above(dim):
    """Rolling blocked by a rolling resistance mu_r > tan(theta): a block on an incline.
    Below atan(mu) it stays; above, it slides with g (sin - mu_d cos)."""
    g0 = 9.81
    mu, mu_d = 0.5, 0.4
    fr = Friction(mu=mu, mu_dynamic=mu_d, damping_ratio=0.5)
    m, inertia, _ = props(dim)
    # rolling dashpot near critical for the rocking mode (I + m r^2) theta'' = -r^2 k_r theta
    ro = Resistance(mu=1.5, stiffness=K / 10, damping=math.sqrt(K / 10 * (inertia + m * R**2)) / R)
    for theta_deg, sticks in ((15.0, True), (24.0, True), (30.0, False), (40.0, False)):
        th = math.radians(theta_deg)
        g = np.zeros(dim)
        g[0], g[-1] = g0 * math.sin(th), -g0 * math.cos(th)
        sim = resting(dim, g, fr, ro)
        n = 20_000
        sim.run(n // 2)
        x1, v1, t1 = sim.positions[0, 0], sim.v[0, 0], sim.time
        sim.run(n // 2)
        v2, t2 = sim.v[0, 0], sim.time
        assert abs(sim.w[0]).max() * R < 1e-3 * abs(v2) + 1e-9  # it does not roll
        if sticks:
            assert abs(v2) < 1e-6 * g0 * t2, (theta_deg, v2)
            assert abs(sim.positions[0, 0] - x1) < 1e-9
        else:
            a = (v2 - v1) / (t2 - t1)
            expect = g0 * (math.sin(th) - mu_d * math.cos(th))
            assert abs(a / expect - 1) < 1e-3, (theta_deg, a, expect)


@pytest.mark.parametrize("dim", [2, 3])
def test_rolling_resistance_decelerates_as_predicted(dim):
    """A particle rolling without slip on the floor under gravity: once the rolling spring
    saturates, the torque mu_r r f_n is constant and dv/dt = -mu_r g m r^2 / (I + m r^2)."""
    m, inertia, _ = props(dim)
    g0, mu_r, v0 = 9.81, 0.05, 0.02
    vel = np.zeros(dim)
    vel[0] = v0
    omega = np.zeros(3 if dim == 3 else 1)
    if dim == 3:
        omega[1] = v0 / R  # u = v_x - r w_y = 0
    else:
        omega[0] = -v0 / R  # u = v_x + r w_z = 0
    g = np.zeros(dim)
    g[-1] = -g0
    fr = Friction(mu=0.5, damping_ratio=0.5)
    ro = Resistance(mu=mu_r, stiffness=K / 10, damping=0.0)
    sim = resting(dim, g, fr, ro, vel, omega)
    expect = -mu_r * g0 * m * R**2 / (inertia + m * R**2)
    t_stop = v0 / -expect
    sim.run(int(0.05 * t_stop / sim.dt))
    ts, vs, us = [], [], []
    for _ in range(20):
        sim.run(int(0.02 * t_stop / sim.dt))
        ts.append(sim.time)
        vs.append(sim.v[0, 0])
        us.append(contact_point_velocity(sim, dim))
    a = np.polyfit(ts, vs, 1)[0]
    assert vs[-1] > 0.5 * v0  # still rolling
    assert abs(a / expect - 1) < 2e-3, (a, expect)
    assert np.max(np.abs(us)) < 5e-3 * v0  # no slip beyond the tangential spring's play


@pytest.mark.parametrize("dim", [2, 3])
def test_frictionless_wall_lets_a_sliding_particle_slide(dim):
    """A particle sliding without spin on the floor under gravity. On a frictional wall it
    slides, then rolls without slip at v0 (q - 1) / q (angular momentum about the contact
    point: 5/7 v0 for a sphere, 2/3 v0 for a disk); on the same wall with ``friction=False``
    nothing acts tangentially: the velocity stays v0 and the spin stays zero."""
    m, inertia, q = props(dim)
    v0 = 0.05
    vel = np.zeros(dim)
    vel[0] = v0
    g = np.zeros(dim)
    g[-1] = -9.81
    fr = Friction(mu=0.5, damping_ratio=0.5)
    t_slide = v0 / (q * 0.5 * 9.81)  # the slide sheds v0 / q at the rate mu g
    out = {}
    for wall_friction in (True, False):
        sim = resting(dim, g, fr, None, vel=vel, wall_friction=wall_friction)
        sim.run(int(10 * t_slide / sim.dt))
        out[wall_friction] = (sim.v[0, 0], np.abs(sim.w[0]).max())
    v_roll, _ = out[True]
    assert abs(v_roll / (v0 * (q - 1) / q) - 1) < 2e-3, (v_roll, v0 * (q - 1) / q)
    v_free, w_free = out[False]
    assert abs(v_free - v0) <= 1e-12 * v0 and w_free == 0.0, (v_free, w_free)
