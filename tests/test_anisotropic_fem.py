"""The anisotropic rate model in the continuum's problems: the homogeneous element against
the material-point driver, the die's wall-stress ratio against its closed form, the footing's
hypoelastic limit and mesh convergence, the structure fields and ``micromacro solve``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from constitutive.builder import CardBuilder
from constitutive.card import CardError
from continuum import cli
from continuum.elastoplastic import problems as P
from continuum.elastoplastic.anisotropic import Anisotropic

P0 = 1e5  # confinement / surcharge / fill prestress (Pa)


def card(**extra):
    """A 3D (Pa) card with the anisotropic model's entries (no cohesion)."""
    b = CardBuilder("t", dim=3)
    vals = dict(bulk_modulus=2e7, shear_modulus=1.5e7, s_max=0.3, beta_s=60.0, beta_F=40.0)
    vals.update(A_max=0.3)
    vals.update(extra)
    for k, v in vals.items():
        b.add(k, v, **({"units": "1", "description": k} if k == "anisotropy_coupling" else {}))
    b.micro.update(mu=0.3)
    return b.build()


def test_homogeneous_element_equals_the_material_point_driver():
    # one square of two P1 triangles: the state is uniform, so the FEM's load steps are
    # the material point's increments and the stresses agree to the Newton tolerance
    sol = P.biaxial(
        card(),
        model="anisotropic",
        initial_stress=True,
        confining_pressure=P0,
        axial_strain=0.02,
        cells=1,
    )
    assert sol.converged
    ds = sol.dataset
    sig, _ = P.material_point(
        sol.result.model, P.biaxial_path(sol), sigma0=-P0 * np.array([1.0, 1.0, 1.0, 0.0])
    )
    assert np.abs(-sig[:, 1] - ds.axial_stress.values[1:]).max() < 1e-8 * P0 * 3
    assert np.abs(-sig[:, 2] - ds.out_of_plane_stress.values[1:]).max() < 1e-8 * P0 * 3
    assert np.abs(ds.lateral_stress.values - P0).max() < 1e-8 * P0
    # the structure grew along the axial direction (compression-positive fabric yy > xx)
    f = ds.fabric.values
    assert np.allclose(np.trace(f, axis1=1, axis2=2), 1.0, atol=1e-12)
    assert np.all(f[:, 1, 1] > f[:, 0, 0])
    assert ds.anisotropy.values.min() > 0.2


def test_zero_stress_without_cohesion_is_refused_by_name():
    with pytest.raises(ValueError, match="no stiffness"):
        P.die(card(), model="anisotropic", nr=1, nz=1, order=1)


def test_a_2d_card_is_refused_by_the_axisymmetric_die():
    # the model of a 2D card lives in its plane (disks, N/m): no axisymmetric die of it
    b = CardBuilder("disks", dim=2)
    for k, v in dict(bulk_modulus=2e4, shear_modulus=1.5e4, s_max=0.3, beta_s=60.0).items():
        b.add(k, v)
    for k, v in dict(beta_F=40.0, A_max=0.3).items():
        b.add(k, v)
    b.micro.update(mu=0.3)
    with pytest.raises(CardError, match="2D card"):
        P.die(b.build(), model="anisotropic", initial_stress=[1e2, 1e2, 1e2, 0.0], nr=1, nz=1)


def test_die_wall_stress_ratio_follows_the_saturation_closed_form():
    # frictionless die, isotropic fill prestress: the uniaxial strain eps has e_D = eps and
    # a fixed direction, so the stress fraction s_D = (s_a - s_r)/(s_a + 2 s_r) follows
    # s_max (1 - exp(-beta_s eps)) exactly (saturation of the ratio, any volume path), and
    # the wall-stress ratio s_r/s_a = (1 - s_D)/(1 + 2 s_D) tends to (1-s_max)/(1+2 s_max)
    c = card()
    sol = P.die(
        c,
        model="anisotropic",
        initial_stress=[P0, P0, P0, 0.0],
        compaction=0.1,
        nr=1,
        nz=1,
        order=1,
    )
    assert sol.converged
    ds = sol.dataset
    load = ds.axial_strain.values[: int(np.argmax(ds.axial_strain.values)) + 1]
    s_D = 0.3 * (1.0 - np.exp(-60.0 * load))
    ratio = ds.radial_stress.values[: load.size] / ds.axial_stress.values[: load.size]
    # the rms sub-step error of RK4 (2e-4 strain) is far below 1e-6
    assert np.abs(ratio - (1 - s_D) / (1 + 2 * s_D)).max() < 1e-6
    assert ds.attrs["wall_stress_ratio"] == pytest.approx((1 - s_D[-1]) / (1 + 2 * s_D[-1]))
    # unloading ends at the fill's punch pressure with a residual wall pressure above it
    assert ds.axial_stress.values[-1] <= P0
    assert ds.radial_stress.values[-1] > P0


def footing(c, model, settlement, h_edge=0.25, **kw):
    return P.footing(
        c,
        model=model,
        settlement=settlement,
        h_edge=h_edge,
        h_far=1.0,
        extent=(3.0, 2.0),
        plateau=0,
        **kw,
    )


def test_footing_isotropic_structure_reduces_to_the_hypoelastic_solution():
    # A_max = 0 and no coupling keep the structure isotropic; with the deviatoric modulus
    # 2 G0 and n_K = 0 the model is hypoelastic with (K0, G0) plus the saturation term,
    # of the order of the strain; from the isotropic surcharge stress the footing's extra
    # pressure then equals the linear-elastic one up to a difference linear in the load
    c = card(A_max=0.0, anisotropy_coupling=0.0)
    m = Anisotropic.from_card(c, deviatoric="shear_modulus")
    err = []
    for s in (1e-4, 5e-5):
        an = footing(c, m, s, surcharge=P0, k0=1.0)
        el = footing(c, "elastic", s)
        q_an = an.dataset.pressure.values[-1] - P0
        q_el = el.dataset.pressure.values[-1]
        err.append(q_an / q_el - 1.0)
    assert abs(err[0]) < 0.02
    assert err[1] / err[0] == pytest.approx(0.5, abs=0.05)  # -> 0: the hypoelastic limit


def test_footing_load_converges_under_mesh_refinement():
    # pressure at a settlement of 1 % of the width, edge element 0.25, 0.125, 0.0625 m:
    # the differences fall by about 2.8 (observed order ~1.5; the footing edge is singular)
    q = [
        footing(card(), "anisotropic", 0.01, h, surcharge=P0).dataset.pressure.values[-1]
        for h in (0.25, 0.125, 0.0625)
    ]
    d1, d2 = q[0] - q[1], q[1] - q[2]
    order = math.log2(d1 / d2)
    assert 1.0 < order < 2.5
    assert abs(d2) < 0.01 * q[2]


def test_solve_cli_takes_the_anisotropic_model(tmp_path):
    c = card()
    c.save(tmp_path / "card.json")
    (tmp_path / "die.toml").write_text(
        '[problem]\ntype = "die"\ncard = "card.json"\nmodel = "anisotropic"\n'
        "initial_stress = [1e5, 1e5, 1e5, 0.0]\nnr = 1\nnz = 1\norder = 1\n"
        'compaction = 0.02\n[output]\nformats = ["netcdf"]\n'
    )
    assert cli.main([str(tmp_path / "die.toml")]) == 0
    import xarray as xr

    with xr.open_dataset(tmp_path / "die.nc") as ds:
        assert "fabric" in ds and "anisotropy" in ds
        assert 0.44 < ds.attrs["wall_stress_ratio"] < 1.0


def test_slope_factor_of_safety_exceeds_the_mohr_coulomb_one():
    # strength reduction of s_max as atan(tan(phi)/F) with phi of the triaxial-compression
    # match s_max = 2 sin(phi)/(3 - sin(phi)); the card's Mohr-Coulomb entries carry the
    # same phi (23.0 deg) and c. The model's bound kappa |dev sigma| <= s_max d p* is a
    # circular cone through the triaxial-compression corners of Mohr-Coulomb, so it is
    # stronger at the plane-strain Lode angles and its factor of safety is larger than
    # Bishop's (and than the finite-element Mohr-Coulomb one, 1.78 on a 12 x 4 mesh)
    phi = math.asin(3 * 0.3 / 2.3)
    c = card(
        cohesion=1e4,
        friction_angle=phi,
        dilatancy_angle=0.0,
        solid_fraction=0.6,
        particle_density=2650.0,
    )
    sol = P.slope(
        c,
        model="anisotropic",
        nx=8,
        ny=3,
        fos_range=(1.8, 2.6),
        fos_tol=0.2,
        control=dict(initial_step=0.5, max_step=0.5, min_step=0.1, max_iter=10, max_substeps=100),
    )
    ds = sol.dataset
    fos, bishop = ds.attrs["factor_of_safety"], ds.attrs["bishop_factor_of_safety"]
    assert fos > bishop
    # regression guard of the measured value (2.1 here; 2.16 on 12 x 4 with the default
    # step control): the cone's plane-strain excess over Mohr-Coulomb is not 60 %
    assert fos < 1.6 * bishop
    assert "fabric" in ds and float(ds.anisotropy.max()) > 0


def test_gmres_amg_solves_the_non_symmetric_tangent():
    # the assembled tangent of the model at a general state (random structure and strain
    # increment) on a 2726-DOF P2 footing mesh is not symmetric (|K - K^T| / |K| = 0.14);
    # AMG-preconditioned GMRES agrees with SuperLU to its tolerance, CG is refused
    from continuum.elastoplastic.fem import Discretisation, linear_solve, rigid_body_modes

    m = Anisotropic.from_card(card())
    disc = Discretisation(P.footing_mesh(1.0, 0.05, 0.3, (3.0, 2.0)), 2)
    n = disc.nqp
    rng = np.random.default_rng(0)
    st = m.initial_state(n, -P0 * np.array([1, 1, 1, 0.0]), structure=rng.normal(size=(n, 4)) * 0.1)
    _, D, _ = m.update(np.array([0, -1e-3, 0, 0]) + rng.normal(size=(n, 4)) * 3e-4, st)
    K = disc.stiffness(D)
    assert abs(K - K.T).max() > 0.1 * abs(K).max()
    fixed = [disc.dofs_where(lambda x, y: y < -2 + 1e-9, c) for c in (0, 1)]
    fixed.append(disc.dofs_where(lambda x, y: (x < 1e-9) | (x > 3 - 1e-9), 0))
    free = np.setdiff1d(np.arange(disc.N), np.concatenate(fixed))
    A, b = K[free][:, free], rng.normal(size=free.size)
    x1, _ = linear_solve(A, b, "direct")
    x2, info = linear_solve(
        A, b, "gmres", rtol=1e-10, symmetric=False, near_nullspace=rigid_body_modes(disc, free)
    )
    assert info["method"] == "gmres"
    assert np.linalg.norm(A @ x2 - b) <= 1e-10 * np.linalg.norm(b) * 1.01
    assert np.abs(x1 - x2).max() < 1e-8 * np.abs(x1).max()
    with pytest.raises(ValueError, match="symmetric"):
        linear_solve(A, b, "amg", symmetric=False)


def test_newton_with_gmres_equals_newton_with_lu():
    """Exact GMRES, and the inexact Newton-Krylov GMRES with the AMG of the first tangent
    (the model has no elastic stiffness of its own), give SuperLU's footing curve."""
    c = card()
    q = []
    for lin in ("direct", "gmres", "krylov"):
        sol = footing(c, "anisotropic", 0.005, 0.25, surcharge=P0, control={"linear": lin})
        assert sol.converged
        q.append(sol.dataset.pressure.values)
        if lin == "krylov":
            assert sol.result.linear["method"] == "gmres"
    assert np.allclose(q[0], q[1], rtol=1e-8, atol=0)
    assert np.allclose(q[0], q[2], rtol=1e-7, atol=0)


def test_footing_geostatic_stress_is_balanced():
    # linear elasticity from the K0 geostatic stress of the weight and the surcharge: if
    # the initial stress balances the body force, the surcharge traction and the supports,
    # it moves nothing, and the footing pressure is q plus the weightless elastic one
    c = card(solid_fraction=0.6, particle_density=2650.0)
    geo = footing(c, "elastic", 1e-3, surcharge=P0, weight=True, k0=0.5)
    bare = footing(c, "elastic", 1e-3)
    assert geo.dataset.pressure.values[0] == pytest.approx(P0, rel=1e-12)
    assert geo.dataset.pressure.values[-1] - P0 == pytest.approx(
        bare.dataset.pressure.values[-1], rel=1e-9
    )
    assert geo.dataset.attrs["unit_weight"] == pytest.approx(0.6 * 2650.0 * 9.81)
