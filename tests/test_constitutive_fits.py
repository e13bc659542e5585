"""Each fit recovers known parameters from noisy synthetic data within its standard errors."""

import numpy as np
import pytest

from constitutive import fits, laws
from constitutive.fitting import FitError
from constitutive.incremental import StrainPathTest, fit_incremental, integrate, relative_error


def within(result, truth, k=3.0):
    for name, value in truth.items():
        s = result.stderr[name]
        assert s is not None and s > 0, name
        assert abs(result.params[name] - value) < k * s, (name, result.params[name], value, s)


def test_exponential_approach_recovers_beta_and_max():
    rng = np.random.default_rng(11)
    e = np.linspace(0, 0.15, 150)
    q = laws.exponential_approach(e, 40.0, 0.35, 0.0) + rng.normal(0, 0.004, e.size)
    r = fits.fit_exponential_approach(e, q, symbols=("beta_s", "s_max"))
    within(r, {"beta_s": 40.0, "s_max": 0.35, "q_0": 0.0})
    # fixing the start leaves the others free and reduces their errors
    r0 = fits.fit_exponential_approach(e, q, q0=0.0, symbols=("beta_s", "s_max"))
    assert r0.stderr["q_0"] is None and r0.stderr["beta_s"] < r.stderr["beta_s"]
    within(r0, {"beta_s": 40.0, "s_max": 0.35})


def test_exponential_approach_solves_the_rate_law():
    # d q/d e = beta (q_max - q): the integrated law satisfies the ODE (central differences)
    e = np.linspace(0, 0.2, 2001)
    q = laws.exponential_approach(e, 25.0, 0.4, 0.1)
    dq = np.gradient(q, e)
    assert np.allclose(dq[1:-1], 25.0 * (0.4 - q[1:-1]), rtol=1e-4)


def test_mohr_coulomb_recovers_cohesion_and_angle():
    rng = np.random.default_rng(3)
    s3 = np.repeat([2e3, 5e3, 1e4, 2e4], 4)
    s1 = laws.mohr_coulomb_major(s3, 800.0, 0.52) + rng.normal(0, 150.0, s3.size)
    r = fits.fit_mohr_coulomb(s3, s1, sigma=150.0)
    within(r, {"cohesion": 800.0, "friction_angle": 0.52})


def test_mohr_coulomb_envelope_touches_circles():
    # s-t form: (s1-s3)/2 = c cos(phi) + (s1+s3)/2 sin(phi), i.e. the envelope is tangent
    c, phi = 300.0, 0.6
    s3 = np.array([1e3, 4e3])
    s1 = laws.mohr_coulomb_major(s3, c, phi)
    t, s = (s1 - s3) / 2, (s1 + s3) / 2
    assert np.allclose(t, c * np.cos(phi) + s * np.sin(phi))
    # distance from circle centre to the line tau = c + sigma tan(phi) equals the radius
    dist = (s * np.tan(phi) + c) * np.cos(phi)
    assert np.allclose(dist, t)


def test_stderr_matches_scatter_of_repeated_fits():
    """The reported standard error is the spread of the estimates over noise realisations."""
    I = np.logspace(-3, 0, 12)
    est, err = [], []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        mu = laws.mu_of_I(I, 0.38, 0.64, 0.28) + rng.normal(0, 0.01, I.size)
        r = fits.fit_mu_of_I(I, mu)
        est.append([r.params[k] for k in ("mu_s", "mu_2", "I_0")])
        err.append([r.stderr[k] for k in ("mu_s", "mu_2", "I_0")])
    ratio = np.std(est, axis=0, ddof=1) / np.mean(err, axis=0)
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio
    assert np.all(
        np.abs(np.mean(est, axis=0) - [0.38, 0.64, 0.28]) < 3 * np.mean(err, 0) / np.sqrt(40) + 0.01
    )


def test_mu_of_I_recovers_parameters_and_limits():
    rng = np.random.default_rng(5)
    I = np.logspace(-3.5, 0.5, 15)
    mu = laws.mu_of_I(I, 0.38, 0.64, 0.28) + rng.normal(0, 0.005, I.size)
    r = fits.fit_mu_of_I(I, mu, sigma=0.005)
    within(r, {"mu_s": 0.38, "mu_2": 0.64, "I_0": 0.28})
    assert laws.mu_of_I(0.28, 0.38, 0.64, 0.28) == pytest.approx(0.51)  # half-way at I = I_0
    with pytest.raises(FitError, match="inertial numbers must be > 0"):
        fits.fit_mu_of_I(np.r_[0.0, I[1:]], mu)


def test_cohesion_law_recovers_c0_and_grows_with_kc():
    rng = np.random.default_rng(8)
    k1, kc = np.meshgrid([0.2, 0.5, 0.8], [0.05, 0.2, 1.0, 5.0, 20.0])
    c_true = laws.cohesion_law(k1, kc, 1500.0)
    c = c_true + rng.normal(0, 20.0, c_true.shape)
    r = fits.fit_cohesion(k1, kc, c, sigma=20.0)
    within(r, {"c0": 1500.0})
    # grows monotonically with kc, saturating at c0 (1 - k1/k2); vanishes without adhesion
    kk = np.logspace(-3, 4, 50)
    cc = r(kc_over_k2=kk, k1_over_k2=np.full_like(kk, 0.5))
    assert np.all(np.diff(cc) > 0)
    assert cc[-1] == pytest.approx(0.5 * r.params["c0"], rel=1e-3)
    assert laws.cohesion_law(0.5, 0.0, 1500.0) == 0.0
    # and as the formula says: doubling kc from kc = k2 raises c by the factor 4/3
    assert laws.cohesion_law(0.5, 2.0, 1.0) / laws.cohesion_law(0.5, 1.0, 1.0) == pytest.approx(
        4 / 3
    )


def test_friction_angle_grows_with_mu_and_saturates():
    rng = np.random.default_rng(2)
    mu = np.array([0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 2.0])
    phi = laws.saturating(mu, 0.30, 0.55, 0.15) + rng.normal(0, 0.005, mu.size)
    r = fits.fit_friction_saturation(mu, phi, sigma=0.005)
    within(r, {"phi_0": 0.30, "phi_inf": 0.55, "mu_c": 0.15})
    grid = np.linspace(0, 3, 301)
    f = r(mu=grid)
    slope = np.gradient(f, grid)
    assert np.all(slope > 0)  # grows
    assert slope[-1] < 1e-3 * slope[0]  # saturates
    assert f[-1] == pytest.approx(r.params["phi_inf"], abs=1e-4)


def test_friction_map_with_rolling_resistance():
    rng = np.random.default_rng(4)
    mu, mur = np.meshgrid([0.0, 0.05, 0.1, 0.2, 0.4, 0.7, 1.0], [0.0, 0.02, 0.05, 0.1, 0.3])
    truth = {"phi_0": 0.3, "phi_inf": 0.5, "mu_c": 0.15, "dphi_r": 0.15, "mu_rc": 0.06}
    phi = laws.friction_map(mu, mur, **truth) + rng.normal(0, 0.005, mu.shape)
    r = fits.fit_friction_map(mu, mur, phi, sigma=0.005)
    within(r, truth)
    # rolling resistance raises the saturation level, and saturates too
    top = r(mu=np.full(4, 10.0), mu_r=np.array([0.0, 0.1, 1.0, 10.0]))
    assert np.all(np.diff(top) >= 0) and top[-1] - top[-2] < 1e-4


def test_power_law_moduli():
    rng = np.random.default_rng(6)
    p = np.repeat(np.logspace(3, 5, 5), 3)
    K = laws.power_law(p, 2e6, 0.5, 1e4) * (1 + rng.normal(0, 0.03, p.size))
    r = fits.fit_power_law(p, K, p0=1e4)
    within(r, {"q0": 2e6, "n": 0.5})
    # default reference: geometric mean; the exponent does not depend on it
    r2 = fits.fit_power_law(p, K)
    assert r2.params["n"] == pytest.approx(r.params["n"], rel=1e-5)


def test_state_dependence_of_anisotropy_parameters():
    rng = np.random.default_rng(9)
    nu = rng.uniform(0.78, 0.84, 30)
    p = rng.choice([2e3, 1e4, 5e4], 30)
    b = laws.state_dependence(nu, p, 50.0, -0.2, 12.0, 1e4, 0.8) * (1 + rng.normal(0, 0.02, 30))
    r = fits.fit_state_dependence(nu, p, b, name="beta_s")
    within(r, {"n_p": -0.2, "k_nu": 12.0})
    q_at = laws.state_dependence(r.params["nu0"], r.params["p0"], 50.0, -0.2, 12.0, 1e4, 0.8)
    assert abs(r.params["q0"] - q_at) < 3 * r.stderr["q0"]


def _path_test(eV, eD, truth, rng, noise, name):
    v, d = integrate(eV, eD, 1e4, 0.0, dim=2, substeps=8, **truth)
    return StrainPathTest(
        eV, eD, v + rng.normal(0, noise, v.size), d + rng.normal(0, noise, d.size), name
    ), (v, d)


def test_incremental_model_predicts_a_held_out_test():
    rng = np.random.default_rng(12)
    truth = {"E": 2e5, "A": -1.5e4, "B": 1.2e5, "s_max": 0.3}
    n, noise = 150, 20.0
    iso, _ = _path_test(np.linspace(0, 0.02, n), np.zeros(n), truth, rng, noise, "isotropic")
    dev, _ = _path_test(np.zeros(n), np.linspace(0, 0.2, n), truth, rng, noise, "deviatoric")
    eV, eD = np.linspace(0, -0.03, n), np.linspace(0, 0.15, n)  # dilatant biaxial path
    mix, (v, d) = _path_test(eV, eD, truth, rng, noise, "held out")
    r = fit_incremental([iso, dev], dim=2)
    within(r, truth)
    pv, pd = r.predict(eV, eD, 1e4, 0.0)
    err = np.sqrt(np.mean(np.concatenate([pv - v, pd - d]) ** 2))
    assert err < noise  # the prediction is closer to the truth than one noisy sample
    # the linear model (no saturation) cannot: its error is an order of magnitude larger
    lin = fit_incremental([iso, dev], dim=2, saturating=False)
    assert relative_error(mix, lin.predict(mix)) > 5 * relative_error(mix, r.predict(mix))


def test_incremental_integration_converges_at_fourth_order():
    truth = {"E": 2e5, "A": 3e4, "B": 1.5e5, "s_max": 0.35}
    eV, eD = np.linspace(0, 0.01, 11), np.linspace(0, 0.2, 11)
    ref = integrate(eV, eD, 1e4, 0.0, substeps=256, **truth)[1][-1]
    e = [abs(integrate(eV, eD, 1e4, 0.0, substeps=m, **truth)[1][-1] - ref) for m in (2, 4, 8)]
    rates = np.log2(np.array(e[:-1]) / np.array(e[1:]))
    assert np.all(rates > 3.6), rates


def test_fit_refuses_bad_input():
    with pytest.raises(FitError, match="distinct inertial numbers"):
        fits.fit_mu_of_I([0.1, 0.2], [0.4, 0.5])
    with pytest.raises(FitError, match="1 data points"):
        fits.fit_cohesion([0.5], [1.0], [100.0])
    # non-finite rows (failed or padded tests) are dropped, not fitted
    assert fits.fit_power_law([1e3, 1e4, 1e5, np.inf], [1.0, 2.0, 4.0, 5.0]).ndata == 3
    with pytest.raises(FitError, match="2 data points"):
        fits.fit_power_law([1e3, 1e4, np.nan], [1.0, 2.0, 3.0])
    with pytest.raises(FitError, match="distinct mu"):
        fits.fit_friction_saturation([0.1, 0.1, 0.1, 0.2], [0.3, 0.3, 0.3, 0.4])


def test_plot_writes_png(tmp_path):
    rng = np.random.default_rng(1)
    I = np.logspace(-3, 0, 10)
    r = fits.fit_mu_of_I(I, laws.mu_of_I(I, 0.38, 0.64, 0.28) + rng.normal(0, 0.005, I.size))
    r.plot(tmp_path / "muI.png")  # returns the Figure (tests/test_plots.py)
    assert (tmp_path / "muI.png").stat().st_size > 1000
    assert "mu_s" in r.report() and "corr(" in r.report()


# ------------------------------------------------------------------ validity bounds, flags
@pytest.mark.parametrize("seed", range(5))
def test_mu_of_I_on_noise_stays_valid_and_is_flagged(seed):
    """Stress ratios independent of I (pure noise, spread 0.05, stated sigma 0.002): the fit
    keeps mu_2 > mu_s > 0 and I_0 > 0 by construction and says the fit is poor."""
    rng = np.random.default_rng(seed)
    I = np.logspace(-3, 0, 10)
    mu = 0.44 + rng.normal(0, 0.05, I.size)
    r = fits.fit_mu_of_I(I, mu, sigma=0.002)
    assert r.params["mu_2"] > r.params["mu_s"] > 0 and r.params["I_0"] > 0
    q = r.assess("mu_2")
    assert not q["valid"] and "reduced_chi_square" in q["flags"]
    assert q["reduced_chi_square"] > 100 * q["chi_square_threshold"]


@pytest.mark.parametrize("seed", range(5))
def test_mu_of_I_on_good_data_has_no_flags(seed):
    rng = np.random.default_rng(100 + seed)
    I = np.logspace(-3, 0, 12)
    mu = laws.mu_of_I(I, 0.38, 0.64, 0.28) + rng.normal(0, 0.003, I.size)
    r = fits.fit_mu_of_I(I, mu, sigma=0.003)
    for p in ("mu_s", "mu_2", "I_0"):
        assert r.assess(p)["flags"] == {}, (p, r.assess(p))


def test_chi_square_threshold_is_the_0999_quantile():
    I = np.logspace(-3, 0, 10)
    r = fits.fit_mu_of_I(I, laws.mu_of_I(I, 0.38, 0.64, 0.28), sigma=0.01)
    # chi2 table: the 0.999 quantile for 7 degrees of freedom is 24.322
    assert r.chi2_threshold() == pytest.approx(24.322 / 7, rel=1e-4)
    # without a stated noise the chi-square is not tested
    assert (
        fits.fit_mu_of_I(I, laws.mu_of_I(I, 0.38, 0.64, 0.28) + 1e-3 * np.sin(I)).chi2_threshold()
        is None
    )


def test_anisotropy_maximum_is_bounded_and_a_linear_rise_is_flagged():
    """s_D rising linearly (no saturation within the data) cannot give s_max >= 1, nor a
    fabric A_max above 4/3: the maximum runs into its bound, which the flags say."""
    e = np.linspace(0, 0.05, 60)
    rng = np.random.default_rng(2)
    s = 0.05 + 12.0 * e + rng.normal(0, 0.002, e.size)  # reaches 0.65, still rising
    r = fits.fit_exponential_approach(e, s, symbols=("beta_s", "s_max"))
    assert 0 <= r.params["s_max"] <= 1 and r.params["beta_s"] > 0
    assert not r.assess("s_max")["valid"]
    a = 0.02 + 40.0 * e + rng.normal(0, 0.002, e.size)  # up to 2.0: beyond any fabric
    ra = fits.fit_exponential_approach(e, a, symbols=("beta_F", "A_max"))
    assert ra.params["A_max"] <= 4 / 3 and "at_bound" in ra.assess("A_max")["flags"]
    # a saturating law well inside the bounds: no flag
    good = laws.exponential_approach(e * 4, 60.0, 0.5, 0.0) + rng.normal(0, 0.002, e.size)
    rg = fits.fit_exponential_approach(e * 4, good, symbols=("beta_s", "s_max"))
    assert rg.assess("s_max")["flags"] == {} and rg.assess("beta_s")["flags"] == {}


def test_cohesion_law_keeps_c0_non_negative():
    k1, kc = np.meshgrid([0.2, 0.5, 0.8], [0.2, 1.0, 5.0])
    rng = np.random.default_rng(4)
    c = -50.0 + rng.normal(0, 10.0, k1.shape)  # negative "cohesions": c0 >= 0 holds
    r = fits.fit_cohesion(k1, kc, c, sigma=10.0)
    assert r.params["c0"] >= 0
    q = r.assess("c0")
    assert not q["valid"] and "at_bound" in q["flags"]


def test_dropped_rows_are_counted():
    I = np.logspace(-3, 0, 10)
    mu = laws.mu_of_I(I, 0.38, 0.64, 0.28)
    mu[[2, 5]] = np.nan
    r = fits.fit_mu_of_I(I, mu)
    assert r.dropped == 2 and r.ndata == 8 and r.assess("mu_s")["dropped_rows"] == 2
