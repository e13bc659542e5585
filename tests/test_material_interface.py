"""The one state interface of the continuum materials: initial stress, closed forms, identity
with the stress-free models, and the problems driven by a model object."""

from __future__ import annotations

import importlib.util
import math

import numpy as np
import pytest

from constitutive.builder import PARAMETERS, CardBuilder
from constitutive.card import MaterialCard, Parameter
from continuum.elastoplastic import (
    STATE_COLUMNS,
    DruckerPrager,
    LinearElastic,
    MohrCoulomb,
    Step,
    drive,
    isotropic_stiffness,
    model_from_card,
)
from continuum.elastoplastic import problems as P

K, G, C, PHI, PSI = 2e7, 1e7, 1e4, 0.5, 0.2
#: a cohesive-frictional card (SI, 3D)
SOIL = dict(youngs_modulus=1e8, poisson_ratio=0.3, cohesion=1e4)


def make_card(**kw):
    units = lambda k: CardBuilder(dim=3).units(k) if k in PARAMETERS else "1"
    return MaterialCard({k: Parameter(float(v), units=units(k)) for k, v in kw.items()}, name="t")


MODELS = {
    "LE": LinearElastic.isotropic(K, G),
    "DP": DruckerPrager(K, G, C, PHI, PSI),
    "DP-outer-H": DruckerPrager(K, G, C, PHI, PHI, match="outer", H=1e6),
    "MC": MohrCoulomb(K, G, C, PHI, PSI),
}


def _strains(n, rng):
    return rng.normal(size=(n, 4)) * 2e-3 - np.array([1, 1, 1, 0]) * rng.uniform(
        -1e-3, 3e-3, size=(n, 1)
    )


@pytest.mark.parametrize("name", list(MODELS))
def test_zero_initial_stress_is_the_stress_free_return_map_exactly(name):
    m = MODELS[name]
    rng = np.random.default_rng(1)
    eps = _strains(500, rng)
    q = m.initial_state(len(eps))
    assert q.shape == (500, m.nstate) and not q.any()
    q_copy = q.copy()
    sig, D, q_new = m.update(eps, q)
    z = np.zeros_like(eps)
    sig0, D0, ep0, al0 = m._return_map(eps, z, np.zeros(len(eps)))
    assert np.array_equal(sig, sig0) and np.array_equal(D, D0)
    assert np.array_equal(q_new[:, STATE_COLUMNS["eps_p"]], ep0)
    assert np.array_equal(q_new[:, STATE_COLUMNS["alpha"]], al0)
    assert np.array_equal(q, q_copy)  # the converged state is not modified


@pytest.mark.parametrize("name", list(MODELS))
def test_initial_stress_is_sigma0_plus_elastic_strain_and_shifts_the_tangent(name):
    m = MODELS[name]
    rng = np.random.default_rng(2)
    n = 400
    s0 = np.array([-3e4, -5e4, -4e4, 2e3])  # inside every surface (tension positive)
    q = m.initial_state(n, s0)
    sig_0, _, _ = m.update(np.zeros((n, 4)), q)
    np.testing.assert_allclose(sig_0, np.broadcast_to(s0, (n, 4)), rtol=0, atol=1e-9 * 5e4)
    eps = _strains(n, rng)
    sig, D, q1 = m.update(eps, q)
    De = isotropic_stiffness(K, G)
    ep = q1[:, STATE_COLUMNS["eps_p"]]
    np.testing.assert_allclose(sig, s0 + (eps - ep) @ De.T, rtol=0, atol=1e-8 * np.abs(sig).max())
    # the tangent is the stress-free one (checked against finite differences in
    # test_continuum_ep) at the shifted strain eps + De^-1 sigma0, exactly
    z = np.zeros_like(eps)
    _, D_free, _, _ = m._return_map(eps + s0 @ np.linalg.inv(De).T, z, np.zeros(n))
    np.testing.assert_allclose(D, D_free, rtol=0, atol=1e-9 * np.abs(D_free).max())


def test_initial_stress_outside_the_yield_surface_is_refused():
    with pytest.raises(ValueError, match="outside the yield surface of MohrCoulomb"):
        MohrCoulomb(K, G, C, PHI, PSI).initial_state(1, [0.0, -1e6, 0.0, 0.0])
    with pytest.raises(ValueError, match="initial stress"):
        DruckerPrager(K, G, C, PHI, PSI).initial_state(3, np.zeros((2, 4)))


@pytest.mark.parametrize("model", ["MC", "DP-outer"])
def test_triaxial_point_from_an_initial_stress_is_elastic_then_on_the_surface(model):
    """Initial isotropic stress p, axial (yy) strain prescribed, xx and zz held at p: the
    axial stress rises with Young's modulus E = 9KG/(3K+G) from p, and stays at the triaxial
    strength q_a = (p (1 + sin phi) + 2 c cos phi)/(1 - sin phi) (MC; the outer DP cone
    touches it at triaxial compression)."""
    m = (
        MohrCoulomb(K, G, C, PHI, PSI)
        if model == "MC"
        else DruckerPrager(K, G, C, PHI, 0.1, "outer")
    )
    p = 1e5
    E = 9 * K * G / (3 * K + G)
    sf = math.sin(PHI)
    q_a = (p * (1 + sf) + 2 * C * math.cos(PHI)) / (1 - sf)
    e_y = (q_a - p) / E  # yield strain
    axial = np.linspace(0, 3 * e_y, 61)[1:]
    steps = [Step([np.nan, -e, np.nan, 0.0], stress=[-p, 0.0, -p, 0.0]) for e in axial]
    out = drive(m, steps, sigma0=[-p, -p, -p, 0.0])
    s_a = -out.stress[:, 1]
    np.testing.assert_allclose(out.stress[:, [0, 2]], -p, rtol=1e-12)
    el = axial < e_y * (1 - 1e-9)
    np.testing.assert_allclose(s_a[el], p + E * axial[el], rtol=1e-12)
    np.testing.assert_allclose(s_a[axial > e_y * 1.05], q_a, rtol=1e-9)
    # the lateral strain of the elastic part: nu = (3K - 2G)/(2(3K + G))
    nu = (3 * K - 2 * G) / (2 * (3 * K + G))
    np.testing.assert_allclose(out.strain[el, 0], nu * axial[el], rtol=1e-10)


def test_biaxial_from_the_initial_stress_is_the_material_point_and_takes_a_model_object():
    card = make_card(**SOIL, friction_angle=math.radians(30), dilatancy_angle=math.radians(10))
    p = 1e5
    m = model_from_card(card, "mohr-coulomb")
    sol = P.biaxial(
        card, model=m, initial_stress=True, confining_pressure=p, control={"tol": 1e-13}
    )
    assert sol.converged
    phase = sol.dataset["phase"].values
    assert phase[0] == 1 and np.all(phase[1:] == 2)  # phase 1: only the initial state
    s_point, _ = P.material_point(m, P.biaxial_path(sol), sigma0=[-p, -p, -p, 0.0])
    q = sol.dataset["axial_stress"].values
    assert q[0] == pytest.approx(p, rel=1e-12)
    assert np.abs(-s_point[:, 1] - q[1:]).max() <= 1e-8 * q.max()
    sf = math.sin(math.radians(30))
    peak = (2 * 1e4 * math.cos(math.radians(30)) + p * (1 + sf)) / (1 - sf)
    assert q[-1] == pytest.approx(peak, rel=1e-10)
    by_name = P.biaxial(card, model="mohr-coulomb", confining_pressure=p, axial_strain=0.005)
    by_obj = P.biaxial(card, model=m, confining_pressure=p, axial_strain=0.005)
    assert np.array_equal(by_name.dataset["axial_stress"], by_obj.dataset["axial_stress"])


def test_die_with_an_initial_stress_starts_from_it():
    card = make_card(
        **{**SOIL, "poisson_ratio": 0.25, "cohesion": 1e5}, friction_angle=0.6, dilatancy_angle=0.1
    )
    s0 = [2e4, 3e4, 2e4, 0.0]  # compression positive [rr, zz, thth, rz]
    sol = P.die(card, compaction=0.002, nr=2, nz=2, order=1, unload=False, initial_stress=s0)
    ds = sol.dataset
    assert ds["axial_stress"].values[0] == pytest.approx(3e4, rel=1e-9)
    assert ds["radial_stress"].values[0] == pytest.approx(2e4, rel=1e-9)
    # elastic uniaxial strain from there: d s_zz = (K + 4G/3) d e, d s_rr = (K - 2G/3) d e
    E, nu = 1e8, 0.25
    Kb, Gb = E / (3 * (1 - 2 * nu)), E / (2 * (1 + nu))
    ea = ds["axial_strain"].values
    np.testing.assert_allclose(ds["axial_stress"].values, 3e4 + (Kb + 4 * Gb / 3) * ea, rtol=1e-8)
    np.testing.assert_allclose(ds["radial_stress"].values, 2e4 + (Kb - 2 * Gb / 3) * ea, rtol=1e-8)


def test_a_model_object_without_the_interface_is_refused_by_name():
    card = make_card(youngs_modulus=1e8, poisson_ratio=0.3)
    with pytest.raises(TypeError, match="lacks .*initial_state"):
        P.biaxial(card, model=object())
    with pytest.raises(TypeError, match="no reduced"):
        P.slope(
            make_card(
                youngs_modulus=1e8,
                poisson_ratio=0.3,
                cohesion=1e4,
                friction_angle=0.3,
                dilatancy_angle=0.0,
                solid_fraction=0.6,
                particle_density=2650.0,
            ),
            model=LinearElastic.isotropic(K, G),
        )


@pytest.mark.skipif(
    importlib.util.find_spec("continuum.elastoplastic.anisotropic") is not None,
    reason="the anisotropic model is there: its own tests cover it",
)
def test_anisotropic_key_without_the_module_is_a_clear_error():
    card = make_card(youngs_modulus=1e8, poisson_ratio=0.3)
    with pytest.raises(ValueError, match="anisotropic.*not available"):
        model_from_card(card, "anisotropic")


class _Wrapped:
    """A model with the state interface only (no internal_variables), e.g. a rate model."""

    def __init__(self, inner):
        self.inner, self.nstate = inner, inner.nstate

    def initial_state(self, n, sigma0=None):
        return self.inner.initial_state(n, sigma0)

    def update(self, eps, state):
        return self.inner.update(eps, state)


def test_footing_takes_a_model_object_and_writes_what_the_model_names(tmp_path):
    from continuum.io import write_mesh

    card = make_card(**SOIL, friction_angle=0.0, dilatancy_angle=0.0)
    kw = dict(order=1, h_edge=0.5, h_far=1.5, settlement=0.005, control={"initial_step": 0.5})
    by_name = P.footing(card, **kw).dataset
    assert "plastic_strain" in by_name and "equivalent_plastic_strain" in by_name
    # a model object, here one that names no internal variables: the same solution, and
    # the writers leave out what it does not name
    bare = P.footing(card, model=_Wrapped(model_from_card(card, "mohr-coulomb")), **kw).dataset
    for v in ("pressure", "stress", "displacement"):
        assert np.array_equal(bare[v].values, by_name[v].values)
    assert "plastic_strain" not in bare and "equivalent_plastic_strain" not in bare
    mesh = write_mesh(bare, tmp_path / "bare.vtu")
    assert mesh is not None and (tmp_path / "bare.vtu").stat().st_size > 0
