"""The card's densities: particle_density and solid_fraction apart, one bulk density
(solid_fraction * particle_density) that every continuum reader uses for the weight.

Physics: the pressure of a steady layer on an incline is its weight above,
``P = rho_bulk g (H - z) cos(theta)``, and the shear stress ``tau = rho_bulk g (H - z)
sin(theta)`` (momentum balance, exact for any rheology); the slope's self-weight is
``gamma = rho_bulk g``. Before the fix the flow solver multiplied the card's bulk density
by the solid fraction again (P and tau low by that factor).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from constitutive.card import CardError, MaterialCard, Parameter
from continuum.flow.problems import ConfigError, solve

PHI, RHO_P, D = 0.58, 2450.0, 1.5e-3
MU_S, B, I0 = 0.3819, 0.9377, 0.279  # glass beads (Henann & Kamrin 2013)
G = 9.81


def flow_card(**extra):
    p = {
        "mu_s": Parameter(MU_S),
        "mu_2": Parameter(MU_S + B * I0),
        "I_0": Parameter(I0),
        "particle_density": Parameter(RHO_P, units="kg/m^3"),
        "solid_fraction": Parameter(PHI),
        "particle_diameter": Parameter(D, units="m"),
        **extra,
    }
    return MaterialCard(p, name="glass beads")


def test_bulk_density_is_the_product_and_needs_both_entries():
    card = flow_card()
    assert card.bulk_density() == PHI * RHO_P
    with pytest.raises(CardError, match="'solid_fraction'.*for slope"):
        MaterialCard({"particle_density": Parameter(RHO_P, units="kg/m^3")}).bulk_density(
            model="slope"
        )


def test_bare_density_is_refused_with_what_to_write_instead():
    d = flow_card().to_dict()
    d["parameters"]["density"] = {"value": 1421.0, "units": "kg/m^3"}
    with pytest.raises(
        CardError, match="'density' is ambiguous.*'particle_density'.*'solid_fraction'"
    ):
        MaterialCard.from_dict(d)
    with pytest.raises(CardError, match="'volume_fraction' is named 'solid_fraction'"):
        MaterialCard({"volume_fraction": Parameter(0.6)})


@pytest.mark.parametrize("angle", [22.0, 25.0])
def test_inclined_layer_pressure_and_shear_stress_are_the_bulk_weight(angle):
    H = 0.02
    cfg = {
        "problem": {"type": "inclined_plane", "angle": angle, "depth": H},
        "solver": {"ill_posed": "flag"},
    }
    ds = solve(cfg, flow_card())
    z = ds["z"].values
    th = math.radians(angle)
    w = PHI * RHO_P * G * (H - z)
    inner = z < H * (1 - 1e-9)  # the surface has P = tau = 0
    np.testing.assert_allclose(ds["pressure"].values[inner], (w * math.cos(th))[inner], rtol=1e-6)
    assert np.all(np.abs(ds["pressure"].values[~inner]) <= 1e-9 * w.max())
    tau = ds["shear_stress"].values
    # tau = mu(I) P from the discrete solution: momentum balance at the DOFs
    np.testing.assert_allclose(tau[inner], (w * math.sin(th))[inner], rtol=1e-6)


def test_flow_config_volume_fraction_contradicting_the_card_is_refused():
    cfg = {
        "problem": {"type": "inclined_plane", "angle": 25.0},
        "model": {"volume_fraction": 0.6},
    }
    with pytest.raises(ConfigError, match="model.volume_fraction = 0.6.*solid_fraction = 0.58"):
        solve(cfg, flow_card())


def test_slope_self_weight_is_bulk_density_times_g():
    """The slope's unit weight enters Bishop's factor of safety, recorded with the FE one:
    it must be rho_bulk g (an identity of the inputs; the FE solve is coarse and cheap)."""
    from continuum.elastoplastic import problems as P

    gamma, Hs = 20e3, 10.0
    card = MaterialCard(
        {
            "youngs_modulus": Parameter(1e8, units="Pa"),
            "poisson_ratio": Parameter(0.3),
            "cohesion": Parameter(0.05 * gamma * Hs / 1e3, units="kPa"),
            "friction_angle": Parameter(20.0, units="deg"),
            "dilatancy_angle": Parameter(0.0, units="rad"),
            "solid_fraction": Parameter(0.6),
            "particle_density": Parameter(gamma / G / 0.6 / 1e3, units="g/cm^3"),
        }
    )
    assert card.bulk_density() == pytest.approx(gamma / G, rel=1e-12)
    sol = P.slope(card, height=Hs, nx=6, ny=2, order=1, fos_range=(0.8, 2.5), fos_tol=0.4)
    want = P.bishop_fos(Hs, 2.0, 0.05 * gamma * Hs, math.radians(20), gamma)
    assert sol.dataset.attrs["bishop_factor_of_safety"] == pytest.approx(want, rel=1e-12)
    # the weight of the grains alone (rho_p g) would give a different factor
    wrong = P.bishop_fos(Hs, 2.0, 0.05 * gamma * Hs, math.radians(20), gamma / 0.6)
    assert abs(want - wrong) > 0.1 * want
