"""Torsion resistance against its closed form: a sphere spinning about the vertical on a floor.

The law (dem/_kernel.py, docs/dem.md "Rolling and torsion resistance"): a spring-dashpot-slider
on the torsion velocity ``v_o = R_eff (w_i - w_j) . n`` with force ``f_o = -k_o xi_o - gamma_o
v_o``, limited to ``|f_o| <= mu_o f_n``, acting as the torque ``R_eff f_o n`` on i. At a wall
``R_eff = r`` (the wall does not rotate). A sphere resting on the floor (f_n = m g exactly: it
starts at its static overlap) and spinning at w0 about the normal has no tangential slip
(``(w x n) = 0``: friction does nothing), so once the spring has saturated (a time
``mu_o m g / (k_o r w0)``, under one step here) the torque is the constant ``mu_o m g r``:

    dw/dt = -mu_o m g r / I = -(5/2) mu_o g / r          (I = 2/5 m r^2),

independent of k_o and gamma_o, until the sphere stops.

How it stops follows from the same law. Without damping the slider slides until w = 0 (at
t_stop = w0 / alpha, plus half the sub-step build-up), and the spring, then at the limit,
recoils elastically: the sphere oscillates by +-theta_0 = mu_o m g / (k_o r) about the
spring's rest angle (it turns back by at most 2 theta_0, |w| <= theta_0 omega_o =
mu_o m g / sqrt(k_o I)), and never slides again. With a dashpot the slide ends earlier, where
the spring's growth k_o r w dt no longer outruns the dashpot's decrease gamma_o r alpha dt,
at w_s = gamma_o alpha / k_o; then the sphere creeps to rest on the time scale gamma_o / k_o,
and with critical damping it never turns back.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dem.scene import Contact, Domain, Friction, LinearNormal, Particles, Resistance, Scene, Wall
from dem.simulation import Simulation

RHO, K, G = 2500.0, 1e4, 9.81
W0, K_O = 20.0, K / 10


def spinning_sphere(r, mu_o, zeta):
    """Sphere of radius r on the floor spinning at W0 about z; torsion damping ``zeta`` times
    critical for the mode I theta'' = -k_o r^2 theta - gamma_o r^2 theta'."""
    m = RHO * 4.0 / 3.0 * math.pi * r**3
    inertia = 0.4 * m * r**2
    gamma_o = zeta * 2.0 * math.sqrt(K_O * inertia) / r
    scene = Scene(
        Particles(
            r,
            np.array([[0.0, 0.0, r - m * G / K]]),  # static overlap: f_n = m g from the start
            density=RHO,
            velocity=np.zeros((1, 3)),
            angular_velocity=np.array([[0.0, 0.0, W0]]),
        ),
        Contact(
            LinearNormal(stiffness=K, restitution=0.3),
            Friction(mu=0.5),
            None,
            Resistance(mu=mu_o, stiffness=K_O, damping=gamma_o),
        ),
        Domain(lo=(-5 * r, -5 * r, 0.0), hi=(5 * r, 5 * r, 20 * r), periodic=(True, True, False)),
        walls=(Wall(normal=(0.0, 0.0, 1.0), position=0.0),),
        gravity=(0.0, 0.0, -G),
    )
    dt = math.pi * math.sqrt(m / K) / 50  # t_c / 50
    sim = Simulation(scene, dt=dt)
    alpha = mu_o * m * G * r / inertia  # expected deceleration [rad/s^2]
    return sim, m, inertia, gamma_o, alpha


def sliding_slope(sim, t_stop):
    """dw/dt fitted between 10 % and 90 % of the stop time."""
    ts, ws = [], []
    chunk = max(1, int(0.04 * t_stop / sim.dt))
    sim.run(int(0.1 * t_stop / sim.dt))
    while sim.time < 0.9 * t_stop:
        sim.run(chunk)
        ts.append(sim.time)
        ws.append(sim.w[0, 2])
    return np.polyfit(ts, ws, 1)[0]


def history(sim, duration):
    """(t, w_z) after every step for ``duration`` seconds."""
    out = []
    for _ in range(int(duration / sim.dt)):
        sim.run(1)
        out.append((sim.time, sim.w[0, 2]))
    return np.array(out).T


@pytest.mark.parametrize("r,mu_o", [(1e-3, 0.1), (2e-3, 0.03)])
def test_undamped_spin_down_closed_form_then_elastic_recoil_only(r, mu_o):
    sim, m, inertia, _, alpha = spinning_sphere(r, mu_o, zeta=0.0)
    t_stop = W0 / alpha
    slope = sliding_slope(sim, t_stop)
    assert abs(-slope / alpha - 1) < 1e-3, (slope, -alpha)
    assert abs(sim.w[0, :2]).max() < 1e-9 * W0  # the spin stays about the normal
    assert abs(sim.v[0]).max() < 1e-9 * W0 * r  # no slip: friction does nothing
    t, w = history(sim, 0.6 * t_stop)
    k = int(np.argmax(w <= 0.0))
    assert k > 0, "it did not stop"
    t_zero = t[k] - (t[k] - t[k - 1]) * w[k] / (w[k] - w[k - 1])
    assert abs(t_zero / t_stop - 1) < 1e-3, (t_zero, t_stop)
    lim = mu_o * m * G
    theta0, w_el = lim / (K_O * r), lim / math.sqrt(K_O * inertia)
    after = w[k - 1 :]
    angle = np.concatenate([[0.0], np.cumsum(0.5 * (after[1:] + after[:-1]) * sim.dt)])
    assert np.abs(after).max() <= 1.001 * w_el, (np.abs(after).max(), w_el)
    assert -angle.min() <= 2.002 * theta0, (angle.min(), theta0)  # no reverse sliding
    # and no forward sliding either: only the partial step before the zero crossing, in
    # which w < alpha dt, turns it forward
    assert angle.max() <= 2 * alpha * sim.dt**2, (angle.max(), alpha * sim.dt**2)
    assert -angle.min() > 1.9 * theta0  # the recoil is there: it is the spring's


def test_damped_spin_down_comes_to_rest_without_turning_back():
    r, mu_o = 1e-3, 0.1
    sim, m, inertia, gamma_o, alpha = spinning_sphere(r, mu_o, zeta=1.0)
    t_stop = W0 / alpha
    slope = sliding_slope(sim, t_stop)
    assert abs(-slope / alpha - 1) < 1e-3, (slope, -alpha)
    w_s, tau = gamma_o * alpha / K_O, gamma_o / K_O
    assert w_s < 0.05 * W0  # the slide covers most of the spin-down
    t, w = history(sim, 0.2 * t_stop + 40 * tau)
    assert w.min() >= 0.0  # it never turns back
    k = int(np.argmax(w <= 2 * w_s))  # the closed form holds down to near w_s
    assert abs(t[k] / ((W0 - 2 * w_s) / alpha) - 1) < 1e-3, (t[k], (W0 - 2 * w_s) / alpha)
    at_rest = t > t[k] + 30 * tau
    assert at_rest.any() and w[at_rest].max() < 1e-6 * W0  # and it stays at rest
