"""Quasi-static elasto-plasticity with scikit-fem: analytic solutions, rates, identities."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import skfem as fe
import xarray as xr

from constitutive.builder import PARAMETERS, CardBuilder
from constitutive.card import CardError, MaterialCard, Parameter
from continuum.elastoplastic import (
    Discretisation,
    DruckerPrager,
    Loading,
    MohrCoulomb,
    StepControl,
    isotropic_stiffness,
    model_from_card,
    solve,
    solve_linear,
)
from continuum.elastoplastic import problems as P
from continuum.elastoplastic.material import _tensor


def make_card(**kw):
    units = lambda k: CardBuilder(dim=3).units(k) if k in PARAMETERS else "1"  # SI, 3D
    return MaterialCard(
        {k: Parameter(float(v), units=units(k)) for k, v in kw.items()}, name="test"
    )


SOIL = dict(youngs_modulus=1e7, poisson_ratio=0.3, cohesion=1e4)


# ---------------------------------------------------------------- constitutive update


def _random_strains(n, rng):
    return rng.normal(size=(n, 4)) * 2e-3 - np.array([1, 1, 1, 0]) * rng.uniform(
        -1e-3, 3e-3, size=(n, 1)
    )


@pytest.mark.parametrize(
    "model",
    [
        DruckerPrager(2e7, 1e7, 1e4, 0.5, 0.2),
        DruckerPrager(2e7, 1e7, 1e4, 0.5, 0.5, match="outer", H=1e6),
        MohrCoulomb(2e7, 1e7, 1e4, 0.5, 0.2),
        MohrCoulomb(2e7, 1e7, 1e4, 0.5, 0.5),
        MohrCoulomb(2e7, 1e7, 1e4, 0.0, 0.0),
    ],
    ids=["DP-nonassoc", "DP-hardening", "MC-nonassoc", "MC-assoc", "Tresca"],
)
def test_consistent_tangent_is_the_derivative_of_the_return_map(model):
    rng = np.random.default_rng(7)
    eps = _random_strains(3000, rng)
    q = model.initial_state(len(eps))
    _, D, _ = model.update(eps, q)
    h = 1e-9
    Dfd = np.zeros_like(D)
    for j in range(4):
        e1, e2 = eps.copy(), eps.copy()
        e1[:, j] += h
        e2[:, j] -= h
        Dfd[:, :, j] = (model.update(e1, q)[0] - model.update(e2, q)[0]) / (2 * h)
    err = np.abs(D - Dfd).max(axis=(1, 2)) / np.abs(Dfd).max()
    assert err.max() < 1e-6


def test_mohr_coulomb_return_lands_on_the_surface_with_every_return_type():
    K, G, c, phi, psi = 2e7, 1e7, 1e4, 0.5, 0.2
    mc = MohrCoulomb(K, G, c, phi, psi)
    rng = np.random.default_rng(3)
    w = np.linalg.eigvalsh(_tensor(_random_strains(4000, rng), 0.5))[:, ::-1]
    st = (K - 2 * G / 3) * w.sum(1)[:, None] + 2 * G * w
    s, _, kind = mc.principal_return(st)
    assert set(np.unique(kind)) == {0, 1, 2, 3, 4}  # elastic, plane, both edges, apex
    f = (s[:, 0] - s[:, 2]) + (s[:, 0] + s[:, 2]) * math.sin(phi) - 2 * c * math.cos(phi)
    scale = np.abs(st).max()
    assert np.all(f <= 1e-9 * scale)
    assert np.all(np.abs(f[kind > 0]) <= 1e-9 * scale)
    assert np.all(np.diff(s, axis=1) <= 1e-9 * scale)  # ordering kept
    # non-associated plane return: the plastic strain increment is along the flow vector
    one = kind == 1
    De = np.full((3, 3), K - 2 * G / 3) + 2 * G * np.eye(3)
    dep = (st[one] - s[one]) @ np.linalg.inv(De).T
    N = np.array([1 + math.sin(psi), 0.0, -(1 - math.sin(psi))])
    cross = dep - (dep @ N)[:, None] * N / (N @ N)
    assert np.abs(cross).max() <= 1e-9 * np.abs(dep).max()


# ---------------------------------------------------------------- elastic convergence


def _errors(disc, u, u_exact, e_exact, D):
    b = fe.Basis(disc.mesh, disc.basis.elem, intorder=6)
    uh = b.interpolate(u)
    x = b.mapping.F(b.X)
    w = b.dx * (2 * math.pi * x[0] if disc.axisymmetric else 1.0)
    g = uh.grad
    hoop = np.array(uh)[0] / x[0] if disc.axisymmetric else 0 * g[0, 0]
    eh = np.stack([g[0, 0], g[1, 1], hoop, g[0, 1] + g[1, 0]])
    de = eh - e_exact(x[0], x[1])
    l2 = math.sqrt((((np.array(uh) - u_exact(x[0], x[1])) ** 2).sum(0) * w).sum())
    en = math.sqrt((np.einsum("ieq,ij,jeq->eq", de, D, de) * w).sum())
    return l2, en


def _rates(errs, hs):
    e, h = np.log(np.array(errs)), np.log(np.array(hs))
    return np.diff(e, axis=0) / np.diff(h)[:, None]


@pytest.mark.parametrize("order", [1, 2])
def test_plane_strain_manufactured_solution_converges_at_element_order(order):
    K, G = 5.0, 1.5
    lam, mu, pi = K - 2 * G / 3, G, math.pi
    D = isotropic_stiffness(K, G)

    def body(x, y):  # f = -div sigma for u = (sin pi x sin pi y) (1, 1)
        ss, cc = np.sin(pi * x) * np.sin(pi * y), np.cos(pi * x) * np.cos(pi * y)
        fx = -(lam + mu) * pi**2 * (cc - ss) + 2 * mu * pi**2 * ss
        return np.stack([fx, fx])

    ue = lambda x, y: np.stack([np.sin(pi * x) * np.sin(pi * y)] * 2)

    def ee(x, y):
        a, b = pi * np.cos(pi * x) * np.sin(pi * y), pi * np.sin(pi * x) * np.cos(pi * y)
        return np.stack([a, b, 0 * a, a + b])

    errs, hs = [], []
    for n in (4, 8, 16):
        m = fe.MeshTri.init_tensor(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
        d = Discretisation(m, order)
        edge = lambda x, y: (x < 1e-12) | (x > 1 - 1e-12) | (y < 1e-12) | (y > 1 - 1e-12)
        fixed = np.concatenate([d.dofs_where(edge, 0), d.dofs_where(edge, 1)])
        u, _ = solve_linear(d, D, Loading(fixed, f_ref=d.body_force(body)))
        errs.append(_errors(d, u, ue, ee, D))
        hs.append(1.0 / n)
    r = _rates(errs, hs)[-1]
    assert r[0] == pytest.approx(order + 1, abs=0.15)  # L2
    assert r[1] == pytest.approx(order, abs=0.15)  # energy


@pytest.mark.parametrize("order", [1, 2])
def test_axisymmetric_lame_cylinder_converges_at_element_order(order):
    """Thick cylinder under internal pressure, plane strain along the axis (Lame)."""
    K, G = 5.0, 1.5
    lam, mu = K - 2 * G / 3, G
    D = isotropic_stiffness(K, G)
    a, b, H, p = 1.0, 2.0, 0.5, 1.0
    Bc = p / (2 * mu * (1 / a**2 - 1 / b**2))
    Ac = mu * Bc / ((lam + mu) * b**2)
    ue = lambda r, z: np.stack([Ac * r + Bc / r, 0 * r])
    ee = lambda r, z: np.stack([Ac - Bc / r**2, 0 * r, Ac + Bc / r**2, 0 * r])
    errs, hs = [], []
    for n in (8, 16, 32) if order == 1 else (4, 8, 16):
        m = fe.MeshTri.init_tensor(np.linspace(a, b, n + 1), np.linspace(0, H, n // 2 + 1))
        d = Discretisation(m, order, axisymmetric=True)
        fixed = d.dofs_where(lambda x, y: (y < 1e-12) | (y > H - 1e-12), 1)
        inner = m.facets_satisfying(lambda x: np.abs(x[0] - a) < 1e-12)
        f = d.traction(inner, lambda x, y: np.stack([p + 0 * x, 0 * x]))
        u, _ = solve_linear(d, D, Loading(fixed, f_ref=f))
        errs.append(_errors(d, u, ue, ee, D))
        hs.append(1.0 / n)
    r = _rates(errs, hs)[-1]
    assert r[0] == pytest.approx(order + 1, abs=0.2)
    assert r[1] == pytest.approx(order, abs=0.15)


def _clamped_block(x, y, g):
    """P2 elastic block on the mesh ``x`` x ``y``, clamped at its base, under the body
    force ``g``: the discretisation and the loading."""
    d = Discretisation(fe.MeshTri.init_tensor(x, y), 2)
    fixed = np.concatenate([d.dofs_where(lambda x, y: y < 1e-12, c) for c in (0, 1)])
    return d, Loading(fixed, f_ref=d.body_force(g))


def test_cg_and_direct_solvers_agree():
    D = isotropic_stiffness(3.0, 1.0)
    d, load = _clamped_block(np.linspace(0, 1, 9), np.linspace(0, 1, 9), (0.3, -1.0))
    u1, _ = solve_linear(d, D, load, method="direct")
    u2, info = solve_linear(d, D, load, method="cg", rtol=1e-12)
    assert np.abs(u1 - u2).max() < 1e-8 * np.abs(u1).max()
    assert info["iterations"] > 1


def test_amg_preconditioned_cg_gives_the_direct_solution():
    # an elastic block under gravity, clamped at the base (SPD); the AMG-CG iterate
    # must equal the SuperLU solution to the accuracy its residual tolerance implies:
    # |u - u*| / |u*| <= cond(K) rtol, and with rtol = 1e-12 it is far below 1e-7
    D = isotropic_stiffness(1e7, 4e6)
    d, load = _clamped_block(np.linspace(0, 2, 33), np.linspace(0, 1, 17), (2e3, -1e4))
    u1, i1 = solve_linear(d, D, load, method="direct")
    u2, i2 = solve_linear(d, D, load, method="amg", rtol=1e-12)
    assert i1["method"] == "direct" and i2["method"] == "amg"
    assert np.abs(u1 - u2).max() < 1e-7 * np.abs(u1).max()
    # a multigrid preconditioner: a mesh-independent, small iteration count
    assert 1 < i2["iterations"] < 60
    # "auto" takes the direct solver at this size
    _, i3 = solve_linear(d, D, load)
    assert i3["method"] == "direct"


def test_csr_pattern_matches_scipy_coo_assembly():
    # the O(nnz) scatter map must reproduce scipy's COO -> CSR summation of duplicates
    m = fe.MeshTri.init_tensor(np.linspace(0, 1, 5), np.linspace(0, 1, 4))
    d = Discretisation(m, 2)
    rng = np.random.default_rng(1)
    D = rng.normal(size=(d.nqp, 4, 4))
    K = d.stiffness(D)
    Dq = D.reshape(d.ne, d.nq, 4, 4) * d.dx[:, :, None, None]
    Ke = np.einsum("eqia,eqij,eqjb->eab", d.B, Dq, d.B)
    rows = np.repeat(d._edofs[:, :, None], d.nbf, axis=2).ravel()
    cols = np.repeat(d._edofs[:, None, :], d.nbf, axis=1).ravel()
    import scipy.sparse as sp

    K2 = sp.coo_matrix((Ke.ravel(), (rows, cols)), shape=K.shape).tocsr()
    Ks = K.copy()
    Ks.has_sorted_indices = False
    Ks.sort_indices()
    np.testing.assert_array_equal(Ks.indices, K.indices)  # columns sorted in every row
    assert abs(K - K2).max() <= 1e-12 * abs(K2).max()
    assert K.nnz == K2.nnz


# ---------------------------------------------------------------- biaxial test


@pytest.mark.parametrize("model", ["mohr-coulomb", "drucker-prager"])
def test_biaxial_reproduces_the_material_point_to_1e8(model):
    card = make_card(
        youngs_modulus=1e8,
        poisson_ratio=0.3,
        cohesion=1e4,
        friction_angle=math.radians(30),
        dilatancy_angle=math.radians(10),
    )
    sol = P.biaxial(
        card, model=model, confining_pressure=1e5, axial_strain=0.02, control={"tol": 1e-13}
    )
    assert sol.converged
    s_point, _ = P.material_point(model_from_card(card, model), P.biaxial_path(sol))
    sig = sol.result.state.sig
    assert np.abs(sig - s_point[-1]).max() <= 1e-8 * np.abs(s_point[-1]).max()
    ds = sol.dataset
    q = ds["axial_stress"].values
    # the history of the homogeneous sample matches the point at every step
    assert np.abs(-s_point[:, 1] - q[1:]).max() <= 1e-8 * q.max()
    if model == "mohr-coulomb":
        # residual strength of Mohr-Coulomb with sigma_3 = p (compression positive)
        sf, p, c = math.sin(math.radians(30)), 1e5, 1e4
        peak = (2 * c * math.cos(math.radians(30)) + p * (1 + sf)) / (1 - sf)
        assert q[-1] == pytest.approx(peak, rel=1e-10)
        assert ds["lateral_stress"].values[-1] == pytest.approx(p, rel=1e-10)


# ---------------------------------------------------------------- strip footing


@pytest.fixture(scope="module")
def footing_runs():
    out = {}
    for phi_deg, order in ((0, 2), (30, 2), (0, 1)):
        card = make_card(
            **SOIL, friction_angle=math.radians(phi_deg), dilatancy_angle=math.radians(phi_deg)
        )
        out[phi_deg, order] = P.footing(
            card, order=order, h_edge=0.05, h_far=0.5, settlement=0.1, rough=True
        )
    return out


#: tolerances achieved on this (coarsest useful) test mesh, h = B/20 at the footing edge;
#: benchmarks/bench_continuum_ep.py shows the error falling with refinement
PRANDTL_TOL = {0: 0.06, 30: 0.08}


@pytest.mark.parametrize("phi_deg", [0, 30])
def test_footing_limit_load_against_prandtl(footing_runs, phi_deg):
    sol = footing_runs[phi_deg, 2]
    assert sol.converged
    nc = 2 + math.pi if phi_deg == 0 else 30.14
    assert P.prandtl_nc(math.radians(phi_deg)) == pytest.approx(nc, rel=1e-3)
    ratio = sol.dataset.attrs["bearing_ratio"]
    # FE limit analysis on a finite mesh bounds the collapse load from above
    assert nc * 0.99 <= ratio <= nc * (1 + PRANDTL_TOL[phi_deg])


def test_p1_locks_under_plastic_flow_and_p2_does_not(footing_runs):
    nc = 2 + math.pi
    p1 = footing_runs[0, 1].dataset
    p2 = footing_runs[0, 2].dataset
    # P1 (incompressible plastic flow on constant-strain triangles) overshoots and keeps
    # rising; P2 levels off near Prandtl
    assert p1.attrs["bearing_ratio"] > 1.25 * nc
    q1 = p1["pressure"].values
    assert q1[-1] > 1.01 * q1[-3]
    assert p2.attrs["bearing_ratio"] < 1.06 * nc


def test_secant_predictor_changes_the_iterations_not_the_solution():
    """The first Newton iterate of a step (secant: the last increment scaled; tangent: the
    prescribed increment spread with the last tangent) must not change what each step
    converges to: with the same steps (grow = 1, no cut) the two load curves of a Tresca
    footing agree to the Newton tolerance. That the secant predictor saves iterations
    near the limit load is a regression guard (measured 36 against 70 on this mesh;
    benchmarks/bench_continuum_steps.py has the study-size meshes)."""
    card = make_card(**SOIL, friction_angle=0.0, dilatancy_angle=0.0)
    runs = {}
    for ex in (False, True):
        ctl = {"extrapolate": ex, "grow": 1.0, "initial_step": 0.125}
        runs[ex] = P.footing(card, h_edge=0.25, h_far=1.0, settlement=0.1, plateau=0, control=ctl)
    a, b = (runs[ex].dataset["pressure"].values for ex in (False, True))
    assert runs[False].result.cuts == runs[True].result.cuts == 0
    assert len(a) == len(b) == 9
    np.testing.assert_allclose(b, a, rtol=1e-7, atol=1e-7 * a.max())
    assert runs[True].result.newton_iterations < 0.7 * runs[False].result.newton_iterations


def test_no_line_search_takes_the_full_newton_update():
    """``line_search = 0`` (allowed by the schema) is plain Newton, not a crash; on the
    tiny footing it reaches the limit load of the line-searched run to 1e-3 (steps differ)."""
    card = make_card(**SOIL, friction_angle=0.0, dilatancy_angle=0.0)
    q = [
        P.footing(card, h_edge=0.25, h_far=1.0, settlement=0.05, control={"line_search": n})
        for n in (0, 8)
    ]
    assert q[0].converged and q[1].converged
    assert q[0].dataset.attrs["bearing_ratio"] == pytest.approx(
        q[1].dataset.attrs["bearing_ratio"], rel=1e-3
    )


# ---------------------------------------------------------------- failure handling


def test_newton_failure_is_reported_with_the_last_converged_state(tmp_path):
    """A pressure beyond the strength of a confined sample cannot be carried."""
    c, phi, p = 1e4, math.radians(30), 1e5
    mat = MohrCoulomb(1e8 / (3 * (1 - 0.6)), 1e8 / 2.6, c, phi, phi)  # E = 1e8, nu = 0.3
    L = 1.0
    m = fe.MeshTri.init_tensor(np.linspace(0, L, 3), np.linspace(0, L, 3))
    d = Discretisation(m, 1)
    fixed = np.concatenate(
        [d.dofs_where(lambda x, y: x < 1e-9, 0), d.dofs_where(lambda x, y: y < 1e-9, 1)]
    )
    right = m.facets_satisfying(lambda x: x[0] > L - 1e-9)
    top = m.facets_satisfying(lambda x: x[1] > L - 1e-9)
    sf = math.sin(phi)
    peak = (2 * c * math.cos(phi) + p * (1 + sf)) / (1 - sf)
    f_lat = d.traction(right, lambda x, y: np.stack([-p + 0 * x, 0 * x]))
    f_top = d.traction(top, lambda x, y: np.stack([0 * x, -1.5 * peak + 0 * x]))
    res = solve(
        d,
        mat,
        Loading(fixed, f_const=f_lat, f_ref=f_top),
        1.0,
        StepControl(initial_step=0.2, min_step=1e-3, max_iter=15),
    )
    assert not res.converged
    assert "Newton failed" in res.message
    lam = res.state.lam
    assert 0 < lam < 1
    # last converged state carries at most the strength and is in equilibrium
    assert lam * 1.5 * peak <= peak * (1 + 1e-9)
    assert lam * 1.5 * peak >= 0.9 * peak
    R = d.internal_force(res.state.sig) - (f_lat + lam * f_top)
    free = np.setdiff1d(np.arange(d.N), fixed)
    assert np.linalg.norm(R[free]) <= 1e-6 * np.linalg.norm(f_top)
    # ... and it is what gets written
    from continuum.io import field_dataset, write_netcdf

    ds = field_dataset(res, problem="test", config={})
    path = write_netcdf(ds, tmp_path / "failed.nc")
    back = xr.open_dataset(path)
    assert back.attrs["status"] == "failed"
    assert back.attrs["last_converged_load_factor"] == pytest.approx(lam)
    assert back["stress"].values[:, 1, 1].mean() == pytest.approx(lam * 1.5 * peak, rel=1e-6)
    back.close()


# ---------------------------------------------------------------- card handling


def test_card_missing_a_parameter_is_refused_by_name():
    card = make_card(youngs_modulus=1e7, poisson_ratio=0.3, friction_angle=0.5, dilatancy_angle=0.1)
    with pytest.raises(CardError, match="'cohesion'.*Mohr-Coulomb"):
        model_from_card(card, "mohr-coulomb")
    with pytest.raises(CardError, match="'cohesion'"):
        P.footing(card)
    with pytest.raises(CardError, match="youngs_modulus.*bulk_modulus"):
        model_from_card(make_card(cohesion=1.0, friction_angle=0.1, dilatancy_angle=0.0), "elastic")
    with pytest.raises(CardError, match="'solid_fraction', 'particle_density'"):
        P.slope(make_card(**SOIL, friction_angle=0.3, dilatancy_angle=0.0))


def test_bulk_shear_and_youngs_poisson_give_the_same_model():
    E, nu = 1e7, 0.3
    a = model_from_card(make_card(youngs_modulus=E, poisson_ratio=nu), "elastic")
    b = model_from_card(
        make_card(bulk_modulus=E / (3 * (1 - 2 * nu)), shear_modulus=E / (2 * (1 + nu))),
        "elastic",
    )
    np.testing.assert_allclose(a.D, b.D, rtol=1e-12)
    # plane strain uniaxial-strain modulus E (1 - nu) / ((1 + nu)(1 - 2 nu))
    assert a.D[0, 0] == pytest.approx(E * (1 - nu) / ((1 + nu) * (1 - 2 * nu)), rel=1e-12)


def test_anisotropic_stiffness_from_the_card():
    C = dict(C11=3e7, C22=2e7, C33=2.5e7, C12=5e6, C13=4e6, C23=6e6, C66=7e6)
    m = model_from_card(make_card(**C), "elastic")
    assert m.D[0, 0] == C["C11"] and m.D[1, 2] == C["C23"] and m.D[3, 3] == C["C66"]
    with pytest.raises(CardError, match="anisotropic"):
        model_from_card(
            make_card(**C, **SOIL, friction_angle=0.3, dilatancy_angle=0.0), "mohr-coulomb"
        )


# ---------------------------------------------------------------- die and slope


def test_die_compaction_is_uniaxial_strain_of_the_material_point():
    card = make_card(
        youngs_modulus=1e8,
        poisson_ratio=0.25,
        cohesion=1e5,
        friction_angle=math.radians(35),
        dilatancy_angle=math.radians(5),
        solid_fraction=0.5,
        particle_density=1600.0,
    )
    sol = P.die(card, compaction=0.05, hardening=5e7, nr=2, nz=2, order=1, control={"tol": 1e-12})
    assert sol.converged
    ds = sol.dataset
    ea, sa, sr = (ds[k].values for k in ("axial_strain", "axial_stress", "radial_stress"))
    mat = model_from_card(card, "drucker-prager", match="outer", hardening=5e7)
    # axisymmetric voigt: [rr, zz, theta, rz]; uniaxial strain along z
    path = [([True] * 4, np.array([0, -e, 0, 0]), np.zeros(4)) for e in ea[1:]]
    s_point, _ = P.material_point(mat, path)
    np.testing.assert_allclose(sa[1:], -s_point[:, 1], rtol=1e-7, atol=1e-6 * sa.max())
    np.testing.assert_allclose(sr[1:], -s_point[:, 0], rtol=1e-7, atol=1e-6 * sa.max())
    nu = 0.25
    first = 1  # elastic first step: K0 = nu / (1 - nu)
    assert sr[first] / sa[first] == pytest.approx(nu / (1 - nu), rel=1e-9)
    assert ds["density"].values[np.argmax(ea)] == pytest.approx(800.0 / (1 - 0.05))
    assert np.all(np.diff(sa[: np.argmax(ea) + 1]) > 0)  # loading branch rises


def test_slope_factor_of_safety_griffiths_lane():
    """Griffiths & Lane (1999) example 1: 2:1 slope, c/(gamma H) = 0.05, phi = 20 deg,
    psi = 0, D = 1: FOS about 1.4 (their FE and Bishop-Morgenstern charts)."""
    gamma, H = 20e3, 10.0
    card = make_card(
        youngs_modulus=1e8,
        poisson_ratio=0.3,
        cohesion=0.05 * gamma * H,
        friction_angle=math.radians(20),
        dilatancy_angle=0.0,
        solid_fraction=0.6,
        particle_density=gamma / 9.81 / 0.6,
    )
    bishop = P.bishop_fos(H, 2.0, 0.05 * gamma * H, math.radians(20), gamma)
    assert bishop == pytest.approx(1.4, abs=0.04)
    sol = P.slope(card, nx=12, ny=4, order=2, fos_range=(1.2, 1.7), fos_tol=0.04)
    fos = sol.dataset.attrs["factor_of_safety"]
    assert fos == pytest.approx(bishop, rel=0.07)


# ---------------------------------------------------------------- CLI, files, docs


def test_cli_solves_a_biaxial_toml_and_writes_files(tmp_path):
    from continuum.cli import main

    card = make_card(
        youngs_modulus=1e8, poisson_ratio=0.3, cohesion=1e4, friction_angle=0.5, dilatancy_angle=0.1
    )
    card.save(tmp_path / "card.json")
    (tmp_path / "bx.toml").write_text(
        '[problem]\ntype = "biaxial"\ncard = "card.json"\nconfining_pressure = 1e5\n'
        "axial_strain = 0.01\n[solver]\ntol = 1e-10\n"
    )
    assert main([str(tmp_path / "bx.toml"), "--out", str(tmp_path / "out")]) == 0
    ds = xr.open_dataset(tmp_path / "out" / "bx.nc")
    assert ds.attrs["Conventions"] == "CF-1.10"
    assert "compression" in ds.attrs["sign_convention"]
    for v in ds.data_vars:
        assert "units" in ds[v].attrs and "long_name" in ds[v].attrs, v
    assert ds["axial_stress"].values[-1] > ds["lateral_stress"].values[-1] > 0
    ds.close()
    import meshio

    mesh = meshio.read(tmp_path / "out" / "bx.vtu")
    assert "displacement" in mesh.point_data
    (tmp_path / "bad.toml").write_text('[problem]\ntype = "biaxial"\nbogus = 1\n')
    assert main([str(tmp_path / "bad.toml"), "--card", str(tmp_path / "card.json")]) == 2


def test_netcdf_round_trip_is_identical(tmp_path):
    from continuum.io import write_netcdf

    card = make_card(
        youngs_modulus=1e8, poisson_ratio=0.3, cohesion=1e4, friction_angle=0.5, dilatancy_angle=0.1
    )
    ds = P.biaxial(card, axial_strain=0.005).dataset
    write_netcdf(ds, tmp_path / "a.nc")
    with xr.open_dataset(tmp_path / "a.nc") as back:
        xr.testing.assert_identical(back.load(), ds)


@pytest.mark.parametrize("suffix", [".vtu", ".xdmf"])
def test_vtk_and_xdmf_round_trip_mesh_and_fields(tmp_path, suffix):
    from continuum.io import read_mesh, write_mesh

    card = make_card(**SOIL, friction_angle=0.5, dilatancy_angle=0.1)
    ds = P.footing(card, order=2, h_edge=0.5, h_far=1.0, settlement=0.02).dataset
    assert ds.equivalent_plastic_strain.values.max() > 0  # a plastic state, not zeros
    m = read_mesh(write_mesh(ds, tmp_path / f"f{suffix}"))
    np.testing.assert_array_equal(m.points[:, 0], ds.x_node.values)
    np.testing.assert_array_equal(m.points[:, 1], ds.y_node.values)
    (cells,) = m.cells
    assert cells.type == "triangle"
    np.testing.assert_array_equal(cells.data, ds.triangles.values)
    np.testing.assert_array_equal(m.point_data["displacement"][:, :2], ds.displacement.values)
    for name in ("stress", "plastic_strain"):
        for (a, b), lab in zip(
            [(0, 0), (1, 1), (2, 2), (0, 1)], ["xx", "yy", "zz", "xy"], strict=True
        ):
            (v,) = m.cell_data[f"{name}_{lab}"]
            np.testing.assert_array_equal(v, ds[name].values[:, a, b])
    (v,) = m.cell_data["equivalent_plastic_strain"]
    np.testing.assert_array_equal(v, ds.equivalent_plastic_strain.values)


def _doc_blocks():
    doc = Path(__file__).resolve().parents[1] / "docs" / "continuum.md"
    text = doc.read_text().split("## Steady dense flow")[0]
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_docs_examples_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blocks = _doc_blocks()
    assert blocks
    ns = {}  # one namespace per page, as tests/test_docs.py runs them
    for code in blocks:
        exec(compile(code, "docs/continuum.md", "exec"), ns)


def test_benchmark_script_runs_at_toy_size(load_script):
    mod = load_script("benchmarks/bench_continuum_ep.py")
    rows = mod.scaling_cases(3000, quick=True)
    assert len(rows) == 1 and rows[0]["dofs"] < 3000
    assert rows[0]["cg_iterations"] > 0
