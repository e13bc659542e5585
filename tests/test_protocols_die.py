"""The die protocol: uniaxial compaction between fixed walls, loaded and unloaded.

Toy size: N = 150 bidisperse disks (2D, mu = 0.5, the walled box's preparation and its
kernels: 2D walls with and without wall friction, as tests/test_protocols.py and
tests/test_protocols_walled.py), 1 % axial strain at I = 1e-3, 40 samples. The frictionless
and the frictional die share the periodic preparation.

Which bounds are physics and which are regression guards is said at each assertion. Measured
when written (seed 0): frictionless walls K0 (tangent) 0.47, transmission 1.003, unloading /
loading stiffness 1.08; frictional walls K0 0.36, transmission 0.636 against Janssen's
0.640, unloading / loading stiffness 1.71, mobilised wall friction 0.46 (mu = 0.5).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dem.protocols import ProtocolError, parse, run_protocol, shared_preparations

BASE = {"type": "die", "N": 150, "strain": 0.01, "outputs": 40, "seed": 0}


@pytest.fixture(scope="module")
def dies():
    with shared_preparations():
        return {
            "frictionless": run_protocol({**BASE, "wall_friction": False}),
            "frictional": run_protocol({**BASE, "wall_friction": True}),
            "stress": run_protocol(
                {**BASE, "wall_friction": True, "control": "stress", "stress": 500.0}
            ),
        }


def _loading(ds):
    ea = ds["strain"].values[:, 1, 1]
    return int(np.argmax(ea))


def test_bad_config_is_refused_by_name():
    for bad, key in (
        ({"strain": 0.0}, "protocol.strain"),
        ({"strain": 0.5}, "protocol.strain"),
        ({"control": "force"}, "protocol.control"),
        ({"control": "stress"}, "protocol.stress"),
        ({"stress": -1.0}, "protocol.stress"),
        ({"unload": 1.5}, "protocol.unload"),
        ({"wall_friction": 0.3}, "protocol.wall_friction"),
    ):
        with pytest.raises(ProtocolError, match=key.replace(".", r"\.")):
            parse({**BASE, **bad})


def test_force_balance_top_minus_bottom_is_the_side_wall_load(dies):
    """Newton's third law on the whole sample (no gravity): the top wall's force minus the
    bottom wall's is the axial force the side walls take (their friction), up to the
    particles' inertia sum m a. Physics (an identity); the 3 % is that inertia while the
    wall accelerates and decelerates on its cosine law (measured at most 1.7 %; with a
    linear speed ramp instead, 6-10 % at the first sample)."""
    for name, ds in dies.items():
        top = ds["axial_stress"].values
        bot = ds["bottom_stress"].values
        shear = ds["side_wall_shear"].values
        k = _loading(ds)
        sel = slice(1, k + 1)
        err = np.abs(top - bot - shear)[sel] / top[sel]
        print(f"\n{name}: force balance error max {err.max():.4f}")
        assert err.max() < 0.03, (name, err)


def test_frictionless_walls_transmit_the_whole_load(dies):
    """No wall friction: the side walls carry no tangential force (exactly zero, the normal
    law alone) and the bottom wall sees the top wall's stress (force balance; 1 % for the
    inertia at the end of loading, measured 0.3 %)."""
    ds = dies["frictionless"]
    assert np.all(ds["side_wall_friction"].values[1:] == 0.0)
    assert np.all(ds["side_wall_shear"].values == 0.0)
    assert ds.attrs["transmission"] == pytest.approx(1.0, abs=0.01)


def test_k0_between_the_active_limit_and_one(dies):
    """K0 (tangent, the loading's second half): physics bounds, the axial stress is the
    major one (K0 < 1) and the lateral stress cannot fall below the active limit
    (1 - sin phi) / (1 + sin phi) of the sample's strength; phi = 35 deg is above every
    2D peak friction angle measured at mu = 0.5 (29.7 +- 0.9 deg at N = 200, the walled
    box's table in docs/element-tests.md), so the bound is 0.27. Regression guard: the
    measured 0.47 within 0.08 (Jaky's 1 - sin phi is 0.50 at 30 deg)."""
    k0 = dies["frictionless"].attrs["k0_tangent"]
    s = math.sin(math.radians(35.0))
    assert (1 - s) / (1 + s) < k0 < 1.0
    assert k0 == pytest.approx(0.48, abs=0.08)  # regression guard


def test_wall_friction_follows_janssen(dies):
    """Frictional walls: the bottom wall sees less than the top wall (physics: the side
    walls carry the difference), the mobilised wall friction sum |f_t| / sum f_n never
    exceeds the contact friction mu = 0.5 (Coulomb, contact by contact), and the
    transmission follows Janssen's exp(-mu' K H P / A) with the measured mu' and K
    (P / A = 2 / W for the two walls of a 2D die) within 5 % (a model: it assumes K and mu'
    uniform along the height; measured 0.6 %)."""
    for name in ("frictional", "stress"):
        a = dies[name].attrs
        mob = dies[name]["side_wall_friction"].values[1:]
        print(f"\n{name}: transmission {a['transmission']:.3f}, J {a['janssen_transmission']:.3f}")
        assert a["transmission"] < 0.9
        assert np.all(mob <= 0.5 + 1e-9)
        assert a["transmission"] == pytest.approx(a["janssen_transmission"], rel=0.05)


def test_unloading_is_stiffer_than_loading_with_wall_friction(dies):
    """On unloading the wall friction reverses: the side walls then hold the sample down
    and the top-wall stress falls faster than it rose (physics: the hysteresis of a
    frictional die; here the bulk itself is nearly elastic at 1 % strain, so the ratio 1.3
    asked is the walls'; measured 1.71). With frictionless walls the two slopes agree
    within 15 % (regression guard; measured 1.08)."""
    a = dies["frictional"].attrs
    assert a["unloading_stiffness"] > 1.3 * a["loading_stiffness"]
    b = dies["frictionless"].attrs
    assert b["unloading_stiffness"] == pytest.approx(b["loading_stiffness"], rel=0.15)


def test_volume_fraction_follows_the_box(dies):
    """The particles' volume is constant: the volume fraction is phi_0 exp(e_V) with e_V
    the box's Hencky volumetric strain, the axial one in the die (an identity, to
    round-off)."""
    for ds in dies.values():
        phi = ds["volume_fraction"].values
        ea = ds["strain"].values[:, 1, 1]
        np.testing.assert_allclose(phi, phi[0] * np.exp(ea), rtol=1e-9)
        np.testing.assert_allclose(ds["strain"].values[:, 0, 0], 0.0, atol=1e-12)


def test_stress_control_reaches_its_target(dies):
    """The top wall's force servo follows the ramp to 500 N/m: the loading's largest
    stress within 5 % of it (regression guard of the servo's lag), then unloads."""
    ds = dies["stress"]
    k = _loading(ds)
    top = ds["axial_stress"].values
    assert top.max() == pytest.approx(500.0, rel=0.05)
    assert top[-1] < 0.5 * top[k]
