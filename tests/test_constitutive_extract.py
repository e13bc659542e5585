"""Macroscopic quantities from contract-2 time series: identities and known synthetic truths."""

import numpy as np
import pytest
import xarray as xr

from constitutive import extract as ex
from constitutive import synthetic


def _tensor_ds(stress, dim=2):
    axes = list("xyz"[:dim])
    return xr.Dataset(
        {"stress": (("time", "i", "j"), stress, {"units": "Pa", "long_name": "stress"})},
        coords={"time": np.arange(stress.shape[0]), "i": axes, "j": axes},
    )


def test_principal_stresses_are_objective():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(20, 3, 3))
    s = a @ np.swapaxes(a, 1, 2) + 3 * np.eye(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rotated = q @ s @ q.T
    p1 = ex.principal_stresses(_tensor_ds(s, 3)["stress"]).values
    p2 = ex.principal_stresses(_tensor_ds(rotated, 3)["stress"]).values
    assert np.allclose(p1, p2)
    assert np.all(np.diff(p1, axis=-1) <= 0)  # major first
    assert np.allclose(p1.sum(-1), np.trace(s, axis1=1, axis2=2))


def test_stress_ratio_simple_shear_and_2d_identity():
    p, tau = 1e4, 3.7e3
    s = np.broadcast_to(np.array([[p, tau], [tau, p]]), (5, 2, 2)).copy()
    ds = _tensor_ds(s)
    assert np.allclose(ex.stress_ratio(ds), tau / p)  # = sigma_xy / sigma_yy
    # in 2D the stress ratio is the deviatoric stress fraction s_D = (s1-s3)/tr(sigma)
    ds = ex.prepare(ds)
    assert np.allclose(ds["deviatoric_stress_fraction"], tau / p)
    assert np.allclose(np.sin(ex.mobilised_friction_angle(ds)), tau / p)


def test_3d_friction_angle_uses_major_and_minor():
    s1, s2, s3 = 3e4, 2e4, 1e4
    ds = _tensor_ds(np.broadcast_to(np.diag([s3, s2, s1]), (4, 3, 3)).copy(), 3)
    assert np.allclose(np.sin(ex.mobilised_friction_angle(ds)), (s1 - s3) / (s1 + s3))


def test_steady_state_mean_and_standard_error():
    """Over many realisations, the block-averaged standard error is the scatter of the means,
    also for correlated fluctuations (AR(1), correlation time ~ 10 samples)."""
    rng = np.random.default_rng(1)
    reps, n = 300, 4000
    white = rng.standard_normal((reps, n))
    ar = np.empty_like(white)
    ar[:, 0] = white[:, 0]
    for k in range(1, n):
        ar[:, k] = 0.9 * ar[:, k - 1] + np.sqrt(1 - 0.81) * white[:, k]
    ramp = np.linspace(0, 1, n)
    x = np.concatenate([np.broadcast_to(ramp, (reps, n)), 1 + 0.1 * ar], axis=1)
    m, s = ex.steady_state(xr.DataArray(x, dims=("rep", "time")), fraction=0.5, nblocks=10)
    assert float(m.std()) == pytest.approx(float(s.mean()), rel=0.3)
    assert abs(float(m.mean()) - 1.0) < 3 * float(m.std()) / np.sqrt(reps)
    # a naive standard error (independent samples) would be ~4x too small here
    assert float(s.mean()) > 3 * 0.1 / np.sqrt(n)


def test_peak_ignores_padding_and_single_spikes():
    """Without a strain the abscissa is the sample number (window 9 samples); the robustness
    iterations of the smoothing drop a one-sample spike, the NaN padding is skipped."""
    x = np.r_[np.linspace(0, 1, 50), np.linspace(1, 0.5, 50), [np.nan] * 10]
    x[20] = 3.0  # one-sample spike
    v, i = ex.peak(xr.DataArray(x, dims="time"), window=9)
    assert int(i) == pytest.approx(49, abs=2) and float(v) == pytest.approx(0.97, abs=0.03)


def test_peak_state_window_is_checked_before_work():
    ds = _tensor_ds(np.broadcast_to(np.diag([1.0, 2.0]), (5, 2, 2)).copy())
    with pytest.raises(ValueError, match="window must be an integer >= 1.*0"):
        ex.peak_state(ds, 0)
    with pytest.raises(ValueError, match="strain_window must be > 0.*-0.01"):
        ex.peak_state(ds, 5, strain_window=-0.01)


def test_prepare_renames_colliding_sweep_dims():
    ds = xr.Dataset(
        {"stress": (("pressure", "time", "i", "j"), np.ones((2, 3, 2, 2)))},
        coords={"pressure": [1e3, 2e3], "i": ["x", "y"], "j": ["x", "y"]},
    )
    out = ex.prepare(ds)
    assert "confining_pressure" in out.dims and out["pressure"].dims == (
        "confining_pressure",
        "time",
    )


def test_extracted_angles_moduli_dilatancy_match_synthetic_truth():
    mat = synthetic.SyntheticMaterial()
    ds = synthetic.biaxial_campaign(
        {"mu": [0.1, 0.5], "confining_pressure": [5e3, 2e4]}, seeds=(0, 1), noise=0.002, spread=0.0
    )
    pk, cs = ex.peak_state(ds, 5), ex.critical_state(ds)
    psi = ex.dilatancy_angle(ds)
    mod = ex.initial_moduli(ds)
    for mu in (0.1, 0.5):
        for p in (5e3, 2e4):
            sel = {"mu": mu, "confining_pressure": p}
            point = dict(mu=mu, mu_r=0.0, k1_over_k2=0.5, kc_over_k2=0.0, confining_pressure=p)
            phi_p = mat.friction_angle(mu, 0.0)
            phi_c = mat.friction_angle_critical(mu, 0.0)
            assert np.allclose(pk["friction_angle"].sel(sel), phi_p, atol=0.005)
            assert np.allclose(cs["friction_angle"].sel(sel), phi_c, atol=0.003)
            sp, sc = np.sin(phi_p), np.sin(phi_c)
            assert np.allclose(psi.sel(sel), np.arcsin((sp - sc) / (1 - sp * sc)), atol=0.01)
            G = mat.shear_modulus(point, 2)
            assert np.allclose(mod["shear_modulus"].sel(sel), G, rtol=0.1)
            # K is poorly resolved by a biaxial test (tiny elastic contraction): within errors
            K, sK = mod["bulk_modulus"].sel(sel), mod["bulk_modulus_stderr"].sel(sel)
            assert np.all(np.abs(K - mat.bulk_modulus(p)) < 3 * sK + 0.05 * K)
    assert mod["bulk_modulus"].attrs["units"] == "N m-1"  # the data's 2D stress unit


def test_require_names_what_is_missing():
    ds = xr.Dataset({"stress": (("time", "i", "j"), np.ones((2, 2, 2)))})
    with pytest.raises(ex.DataError, match="'deviatoric_strain'.*'volumetric_strain'|'seed'"):
        ex.require(ds, ["deviatoric_strain", "volumetric_strain"], dims=["seed"], purpose="test")
