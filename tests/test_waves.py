"""Sound propagation: the spectra of micromacro.waves (exact identities on synthetic waves)
and the ``wave`` protocol's pre-compressed chain against its closed-form dispersion relation
and travel time (validation)."""

import math

import numpy as np
import pytest

from dem.protocols import Driver, ProtocolError, parse, run_protocol
from micromacro.waves import (
    arrival_time,
    chain_dispersion,
    dispersion_ridge,
    line_fields,
    lock_in,
    mode_frequency,
    power_spectrum,
    space_time_power,
)

NT, NX, DT, DX = 128, 32, 1e-4, 2e-3


def travelling(m0, n0, sign=1.0, amp=1.0):
    """cos(k x - sign omega t) on exact bins m0 (frequency) and n0 (wavenumber)."""
    t = DT * np.arange(NT)
    x = 0.3 + DX * np.arange(NX)  # the line needs not start at 0
    w = 2 * np.pi * m0 / (NT * DT)
    k = 2 * np.pi * n0 / (NX * DX)
    return t, x, w, k, amp * np.cos(k * x[None, :] - sign * w * t[:, None])


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_travelling_wave_power_sits_at_its_omega_k(sign):
    """Exact identity: a wave towards +x (sign +1) has all its power at (omega, k) and
    (-omega, -k); towards -x at (omega, -k) and (-omega, k) (rectangular window, exact bins)."""
    t, x, w, k, u = travelling(9, 5, sign)
    P = space_time_power(u, t, x, window="none")
    om, kk = P["angular_frequency"].values, P["wavenumber"].values
    top = np.argwhere(P.values > 1e-9 * P.values.max())
    got = {(round(om[a] / w), round(kk[b] / k)) for a, b in top}
    assert got == ({(1, 1), (-1, -1)} if sign > 0 else {(1, -1), (-1, 1)})
    ridge = dispersion_ridge(space_time_power(u, t, x), direction=int(sign))
    np.testing.assert_allclose(ridge.sel(wavenumber=k, method="nearest"), w, rtol=1e-12)


@pytest.mark.parametrize("window", ["none", "hann"])
def test_parseval_of_the_two_spectra(window):
    """Exact identities: sum P d_omega d_k / (2 pi)^2 is the window-weighted mean square of
    the detrended field; sum P df of the one-sided time spectrum that of the signal."""
    rng = np.random.default_rng(4)
    t, x, *_ = travelling(3, 2)
    u = rng.normal(size=(NT, NX)) + 2.0
    P = space_time_power(u, t, x, window=window)
    dw = 2 * np.pi / (NT * DT)
    dk = 2 * np.pi / (NX * DX)
    wt = np.hanning(NT) if window == "hann" else np.ones(NT)
    v = u - u.mean(axis=0)
    mean_sq = np.sum(wt[:, None] ** 2 * v**2) / (NX * np.sum(wt**2))
    np.testing.assert_allclose(P.sum() * dw * dk / (2 * np.pi) ** 2, mean_sq, rtol=1e-12)
    for n in (NT, NT - 1):  # even (a Nyquist bin) and odd length
        s = power_spectrum(u[:n, 0], t[:n], window=window)
        w1 = wt[:n] if window == "none" else np.hanning(n)
        y = u[:n, 0] - u[:n, 0].mean()
        df = 1.0 / (n * DT)
        np.testing.assert_allclose(s.sum() * df, np.sum(w1**2 * y**2) / np.sum(w1**2), rtol=1e-12)


def test_time_spectrum_peak_and_bad_input():
    t, _, w, _, u = travelling(11, 1)
    s = power_spectrum(u[:, 3], t, window="none")
    assert s["angular_frequency"].values[int(np.argmax(s.values))] == pytest.approx(w, rel=1e-12)
    with pytest.raises(ValueError, match="window = 'hamming': must be one of"):
        power_spectrum(u[:, 0], t, window="hamming")
    with pytest.raises(ValueError, match="time: values must be increasing and equally spaced"):
        power_spectrum(u[:, 0], t[::-1])
    with pytest.raises(ValueError, match=r"x: shape \(3,\) does not match field columns 32"):
        space_time_power(u, t, np.arange(3.0))
    with pytest.raises(ValueError, match="fraction = 0: must be in"):
        arrival_time(u[:, 0], t, 0)


def test_lock_in_recovers_a_tone_exactly():
    """Exact identity: for u = c + U cos(k x - omega t) the lock-in amplitude on any window of
    more than half a period, unevenly sampled, is U exp(i k x) (the module's convention)."""
    rng = np.random.default_rng(2)
    t = np.sort(rng.uniform(0.0, 1.0, 300))
    f, k, x = 7.3, 2.0, np.array([0.0, 0.4, 1.1])
    u = 0.5 + 2.0 * np.cos(k * x[None, :] - 2 * np.pi * f * t[:, None])
    A = lock_in(u, t, f, start=0.21, end=0.83)
    np.testing.assert_allclose(A, 2.0 * np.exp(1j * k * x), rtol=1e-12)
    with pytest.raises(ValueError, match="the window needs at least 4 samples and half a"):
        lock_in(u, t, f, start=0.5, end=0.52)
    with pytest.raises(ValueError, match="frequency = 0: must be a number > 0"):
        lock_in(u, t, 0)


def test_wave_protocol_input_errors():
    with pytest.raises(ProtocolError, match=r"protocol.geometry = 'tube': must be one of"):
        parse({"type": "wave", "geometry": "tube"})
    with pytest.raises(ProtocolError, match=r"protocol.polarisation = 'SH': must be one of"):
        parse({"type": "wave", "polarisation": "SH"})
    with pytest.raises(ProtocolError, match=r"protocol.layers = 4: must be >= 6"):
        parse({"type": "wave", "layers": 4})
    with pytest.raises(ProtocolError, match=r"protocol.amplitude = 0.5: must be <= 0.1"):
        parse({"type": "wave", "amplitude": 0.5})
    with pytest.raises(ProtocolError, match=r"protocol.frequency: source = 'vibrating' needs"):
        parse({"type": "wave", "source": "vibrating"})
    with pytest.raises(ProtocolError, match=r"protocol.ramp = 0: must be > 0"):
        parse({"type": "wave", "source": "vibrating", "frequency": 1e3, "ramp": 0})
    cfg = {"type": "wave", "geometry": "chain", "source": "vibrating", "frequency": 1e6}
    drv = Driver(parse({**cfg, "mu": 0.0, "distribution": "monodisperse", "duration": 1.0}))
    with pytest.raises(ProtocolError, match=r"protocol.frequency = 1000000.0: the period is"):
        drv.drive(drv.start())


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """A pre-compressed chain of 32 disks (linear, frictionless, undamped: the 2D periodic
    feature set of the element tests), pulse at x = 0, 160 frames over 40 t_c."""
    out = tmp_path_factory.mktemp("chain")
    cfg = {
        "type": "wave",
        "geometry": "chain",
        "layers": 32,
        "duration": 40.0,
        "outputs": 160,
        "trajectory": True,
        "dimension": 2,
        "distribution": "monodisperse",
        "mu": 0.0,
    }
    ds = run_protocol(cfg, out_dir=out)
    f = line_fields(out / "trajectory.nc", 64, width=0.5 * ds.attrs["layer_spacing"])
    return ds, f


def test_chain_dispersion_against_the_closed_form(chain):
    """Validation: the ridge of the space-time power of sigma_xx is
    omega = 2 sqrt(k_n/m) |sin(k a / 2)| within a quarter of the frequency bin at every
    resolved k (measured: 0.024 bin at 40 t_c; the bin is 3.7 % of omega_max), up to
    and beyond the zone edge pi/a (the lattice's aliased branch). Contacts never open: the
    coordination number stays 2."""
    ds, f = chain
    assert ds["coordination_number"].values.min() == 2.0
    assert "inertial_number_achieved" not in ds.attrs  # nothing is sheared
    a, m, kn = ds.attrs["layer_spacing"], ds.attrs["mean_mass"], 1e5
    sxx = f["stress"].sel(i="x", j="x").values
    P = space_time_power(sxx, f["time"].values, f["x"].values)
    ridge = dispersion_ridge(P)
    k = ridge["wavenumber"].values
    dw = float(np.diff(P["angular_frequency"].values)[0])
    err = np.abs(ridge.values - chain_dispersion(k, kn, m, a))
    assert err.max() < 0.25 * dw, (err.max() / dw, dw)
    assert 2 * math.sqrt(kn / m) / dw > 20  # the bin resolves the branch (27 bins)


def test_chain_travel_time_is_n_layers_sqrt_m_over_k(chain):
    """Validation: the pulse front (a quarter of the station's peak stress) advances one layer
    per sqrt(m/k_n) = (sqrt 2 / pi) t_c: the arrival time's slope over stations 4 to 14
    layers away within 10 % (the dispersive front broadens as n^(1/3); measured 1.00)."""
    ds, f = chain
    m, tc = ds.attrs["mean_mass"], ds.attrs["contact_time"]
    tau = math.sqrt(m / 1e5)
    assert tau == pytest.approx(math.sqrt(2) / math.pi * tc, rel=1e-9)
    sxx = f["stress"].sel(i="x", j="x").values
    t = f["time"].values
    n = np.arange(4, 15, 2)  # stations n a along +x (64 points: every second is a site)
    ta = [arrival_time(sxx[:, 2 * j], t, 0.25) for j in n]
    slope = np.polyfit(n, ta, 1)[0]
    assert slope / tau == pytest.approx(1.0, abs=0.1)


def test_wave_keys_do_not_shadow_scene_keys():
    """A flat config routes scene keys to the scene: a protocol key of the same name would
    be unreachable from a flat dict (as ``restitution`` was before it became
    ``wave_restitution``)."""
    from dataclasses import fields

    from dem.protocols.config import SCENE_KEYS
    from dem.protocols.wave import Wave

    assert not {f.name for f in fields(Wave)} & SCENE_KEYS
    cfg = parse({"type": "wave", "restitution": 0.9, "wave_restitution": 0.8})
    assert cfg.scene.restitution == 0.9 and cfg.protocol.wave_restitution == 0.8


@pytest.mark.parametrize("pol, speed2", [("P", 9 / 8), ("S", 3 / 8)])
def test_triangular_lattice_speeds_from_its_elastic_constants(tmp_path, pol, speed2):
    """Validation: in the frictionless triangular lattice (nearest-neighbour springs k_n,
    spacing a) C_xxxx = 9/8 and C_xyxy = 3/8 of rho a^2 k_n / m, so long P and S waves run
    at c0 sqrt(9/8) and c0 sqrt(3/8), c0 = a sqrt(k_n/m). The ridge of the space-time power
    at the longest wavelength of the sample (24 layers: k a = 0.26, where the lattice's
    dispersion is below 0.3 %) gives that speed within 1 % (measured -0.26 % (P), -0.08 %
    (S); the frequency bin is 0.17 (P) and 0.29 (S) of omega there). 41 frames over 60 t_c
    are enough: the Bravais lattice has no other branch at k1 that could alias onto it.
    The toolkit's affine moduli of the run's
    contacts (k_t = 0: frictionless) equal the closed form to 1e-6 (an exact identity up to
    the pre-stress)."""
    from micromacro.moduli import affine_stiffness

    cfg = {"type": "wave", "geometry": "lattice", "layers": 24, "cross": 3, "mu": 0.0}
    cfg.update(distribution="monodisperse", polarisation=pol, duration=60.0, outputs=40)
    drv = Driver(parse({**cfg, "trajectory": True}), out_dir=tmp_path)
    ds = drv.run()
    a, m = ds.attrs["layer_spacing"], ds.attrs["mean_mass"]
    c0 = a * math.sqrt(1e5 / m)
    f = line_fields(tmp_path / "trajectory.nc", 24, width=0.5 * a)
    s = f["stress"].sel(i="x", j="x" if pol == "P" else "y").values
    ridge = dispersion_ridge(space_time_power(s, f["time"].values, f["x"].values))
    k1 = float(ridge["wavenumber"][0])
    speed = float(ridge[0]) / k1
    assert speed / c0 == pytest.approx(math.sqrt(speed2), rel=0.01)
    c = drv.sim.contacts()
    pair = (c["j"] >= 0) & (c["overlap"] > 0)
    C = affine_stiffness(c["branch"][pair], 1e5, 0.0, drv.sim.volume)
    rho = ds.attrs["sample_particles"] * m / drv.sim.volume
    cij = C[0, 0, 0, 0] if pol == "P" else C[0, 1, 0, 1]
    assert cij / (rho * c0**2) == pytest.approx(speed2, rel=1e-6)


@pytest.mark.parametrize("pol, speed2", [("P", 1.0), ("S", 0.5)])
def test_fcc_lattice_speeds_from_its_elastic_constants(tmp_path, pol, speed2):
    """Validation (closed form): the frictionless fcc crystal with its cube axes along x, y,
    z (nearest-neighbour springs k_n, spacing a, cube edge A = a sqrt 2) has C_xxxx = 1 and
    C_xyxy = 1/2 of rho a^2 k_n / m, so long P and S waves along x run at c0 and c0 / sqrt 2,
    c0 = a sqrt(k_n / m). Its modes along x are exact: with the bond's normal stiffness
    k_n and, for the compressed bond, the transverse stiffness k_p = -k_n delta / a
    (delta = d - a the overlap), omega^2 = (1 - cos(k A / 2)) c / m with c = 4 (k_n + k_p)
    (P) and 2 k_n + 6 k_p (S): the long-wave limit of that is the elastic constants' speed,
    and at k1 the lattice's dispersion lowers it by 0.64 %. The velocity Verlet integrator
    runs at (2 / dt) arcsin(omega dt / 2).

    16 atomic planes x 2 x 2 cubic cells (128 spheres, the 3D feature set of the jamming
    and triaxial tests in test_protocols_modes.py), 30 t_c, 60 outputs: ``mode_frequency``
    of the slab-mean displacement (one slab per plane) at modes 1 to 4 (k A / 4 = pi n /
    16, 4 to 21 periods) equals that frequency within 1e-6 (measured 1.3e-8, the fit's
    frequency grid). Each term is resolved: without k_p the frequency at k1 is off by
    5e-4 (P) and 1.5e-3 (S), without the integrator's dispersion by 2.5e-5 and 1.3e-5
    (3.3e-4 and 1.6e-4 at mode 4). The speed 2 pi f / k at k1 is the elastic constants'
    speed within 1 % (measured -0.69 % (P), -0.79 % (S): the lattice's dispersion and
    k_p), and ``affine_stiffness`` of the run's contacts (k_t = 0) equals those constants
    to 1e-6."""
    from micromacro.moduli import affine_stiffness
    from micromacro.waves import layer_displacement

    cfg = {"type": "wave", "geometry": "lattice", "dimension": 3, "layers": 16, "cross": 2}
    cfg.update(mu=0.0, distribution="monodisperse", polarisation=pol, duration=30.0)
    drv = Driver(parse({**cfg, "outputs": 60, "trajectory": True}), out_dir=tmp_path)
    ds = drv.run()
    a, m, dt = ds.attrs["layer_spacing"], ds.attrs["mean_mass"], drv.sim.dt
    k_n = 1e5
    k_p = -k_n * (2 * drv.spec.radius - a) / a
    stiff = 4 * (k_n + k_p) if pol == "P" else 2 * k_n + 6 * k_p
    A, L = a * math.sqrt(2), 8 * a * math.sqrt(2)
    assert ds.attrs["sample_length"] == pytest.approx(L, rel=1e-12)
    u = layer_displacement(tmp_path / "trajectory.nc", 16)
    comp = u.sel(spatial="x" if pol == "P" else "y").values
    t, x = u["time"].values, u["x"].values
    c0 = a * math.sqrt(k_n / m)
    for n in (1, 2, 3, 4):
        k = 2 * math.pi * n / L
        w = math.sqrt(stiff / m * (1 - math.cos(k * A / 2)))
        w = 2 / dt * math.asin(w * dt / 2)  # velocity Verlet
        f = mode_frequency(
            comp, t, x, n, fmax=1.7 * w / (2 * math.pi), fmin=0.6 * w / (2 * math.pi)
        )
        assert 2 * math.pi * f == pytest.approx(w, rel=1e-6), n
        if n == 1:
            assert 2 * math.pi * f / k / c0 == pytest.approx(math.sqrt(speed2), rel=0.01)
    assert ds["coordination_number"].values.min() == 12.0  # no contact opened
    c = drv.sim.contacts()
    pair = (c["j"] >= 0) & (c["overlap"] > 0)
    C = affine_stiffness(c["branch"][pair], k_n, 0.0, drv.sim.volume)
    rho = ds.attrs["sample_particles"] * m / drv.sim.volume
    cij = C[0, 0, 0, 0] if pol == "P" else C[0, 1, 0, 1]
    assert cij / (rho * c0**2) == pytest.approx(speed2, rel=1e-6)


def test_a_packing_source_leaves_out_its_rattlers(monkeypatch):
    """Exact rule (regression guard of the plumbing): the source of a packing is its slab
    of one mean diameter at x = 0 without the rattlers of ``_rattlers`` (a kicked rattler
    flies on at v_0). The 60-disk packing of the checkpoint test repeated twice, one more
    slab particle declared a rattler: the attrs count it, and after one step the kicked
    particles move at v_0 while it stays (nearly) at rest."""
    cfg = {"type": "wave", "geometry": "packing", "copies": 2, "N": 60, "mu": 0.0}
    cfg.update(friction_off_while_compressing=False, relax_ratio=1e-2)
    cfg.update(duration=0.01, outputs=1)
    drv = Driver(parse(cfg))
    sim = drv.start()
    rat = drv._rattlers(sim)
    d_mean = 2.0 * float(np.mean(sim.radius))
    slab = sim.positions[:, 0] - sim.origin[0] < d_mean
    planted = int(np.flatnonzero(slab & ~rat)[0])
    rat[planted] = True
    monkeypatch.setattr(drv, "_rattlers", lambda s: rat)
    sim, _ = drv.drive(sim)
    assert drv.info["source_rattlers_left_out"] == np.count_nonzero(slab & rat) >= 1
    assert drv.info["source_particles"] == np.count_nonzero(slab & ~rat)
    v0 = drv.info["source_velocity"]
    assert np.allclose(sim.v[slab & ~rat, 0], v0, rtol=0.01)
    assert abs(sim.v[planted, 0]) < 0.01 * v0


def test_polydisperse_lattice_relaxes_to_rest_before_the_pulse():
    """A polydisperse lattice is out of balance as built; ``relax`` minimises it. Regression
    guard (a bound from this code's output: 5.5e-16 measured at 50 t_c, Delta a = 0.002
    against compression 1e-3; the largest net force 1.6e-8 of the mean contact force):
    kinetic / elastic energy below 1e-6, the net force below 1e-6, the sample handed to
    the pulse at rest, the radii within radius (1 +- Delta a); then the pulse finds its
    source layer."""
    cfg = {"type": "wave", "geometry": "lattice", "layers": 24, "cross": 3, "mu": 0.0}
    cfg.update(distribution="monodisperse", polydispersity=0.002, relax=50.0)
    cfg.update(duration=1.0, outputs=2)
    drv = Driver(parse(cfg))
    sim = drv.start()
    assert drv.info["relaxed_energy_ratio"] < 1e-6
    assert drv.info["relaxed_force_imbalance"] < 1e-6
    assert not np.any(sim.v) and not np.any(sim.w)
    r0 = drv.spec.radius
    assert np.all(np.abs(sim.radius / r0 - 1) <= 0.002) and np.ptp(sim.radius) > 0
    # the source is the layer at x = 0 (3 sites of 6 rows), also where relaxation moved
    # some of its particles across the periodic boundary (a bug found by the benchmark)
    drv.drive(sim)
    assert drv.info["source_particles"] == 3


def test_relax_brings_a_tiled_packing_to_force_balance():
    """Validation (force balance is the definition of a static state): the 60-disk packing
    of the checkpoint test repeated twice, as tiled out of balance (largest net force 1.4e-2
    of the mean contact force), relaxed for 200 t_c by ``relax``'s quenched dynamics, has a
    largest net force below 1e-6 of the mean contact force (1.4e-10 measured). The quench
    it replaces (velocities zeroed every 2 t_c for the same 200 t_c) left 3.1e-3 on the same
    sample; below 1e-6 it needs some 100 times longer. The attr is the imbalance of the
    sample handed to the pulse, recomputed here from its contact forces."""
    cfg = {"type": "wave", "geometry": "packing", "copies": 2, "N": 60, "mu": 0.0}
    cfg.update(friction_off_while_compressing=False, relax_ratio=1e-2, relax=200.0)
    cfg.update(duration=0.01, outputs=1)
    drv = Driver(parse(cfg))
    sim = drv.start()
    assert sim.N == 120 and not np.any(sim.v) and not np.any(sim.w)
    c = sim.contacts()
    pair = (c["j"] >= 0) & (c["overlap"] > 0)
    net = np.zeros((sim.N, 2))
    np.add.at(net, c["i"][pair], c["force"][pair])
    np.add.at(net, c["j"][pair], -c["force"][pair])
    mean = np.mean(np.linalg.norm(c["force"][pair], axis=1))
    imbalance = np.max(np.linalg.norm(net, axis=1)) / mean
    assert imbalance < 1e-6
    assert drv.info["relaxed_force_imbalance"] == pytest.approx(imbalance, rel=1e-9)
    from dem.protocols.wave import force_imbalance

    assert force_imbalance(sim) == pytest.approx(imbalance, rel=1e-9)
    assert drv.info["relax_quenches"] > 0 and drv.info["relaxed_energy_ratio"] < 1e-12


def vibrated_chain(tmp_path, ratio, layers, duration_tau, ramp):
    """A pre-compressed chain (linear, frictionless, undamped) with its particle at x = 0
    vibrating along x at ``ratio`` times the cut-off omega_max = 2 sqrt(k_n/m): the lock-in
    amplitudes of the particles' displacements over the source's, at stations n a."""
    from micromacro.waves import layer_displacement

    base = {"type": "wave", "geometry": "chain", "layers": layers, "mu": 0.0}
    base.update(distribution="monodisperse", source="vibrating", trajectory=True, ramp=ramp)
    spec = parse({**base, "frequency": 1.0}).scene
    m = spec.density * math.pi * spec.radius**2
    tau = math.sqrt(m / spec.k2)
    f = ratio * 2.0 / tau / (2 * math.pi)
    tc = math.pi * tau / math.sqrt(2)
    cfg = {**base, "frequency": f, "duration": duration_tau * tau / tc}
    ds = run_protocol({**cfg, "outputs": int(4 * duration_tau)}, out_dir=tmp_path)
    assert ds["coordination_number"].values.min() == 2.0  # no contact opened
    u = layer_displacement(tmp_path / "trajectory.nc", layers)
    return ds, u["time"].values, u.sel(spatial="x").values, f, tau


def test_vibrated_chain_below_the_cutoff_travels_at_the_phase_speed(tmp_path):
    """Validation: a chain driven at omega = 0.8 omega_max carries the source's displacement
    amplitude unchanged (the exact solution u_n = U cos(k a n - omega t) of the sites n >= 1
    with site 0 prescribed) with the phase lag per site k a = 2 arcsin(omega / omega_max) =
    1.8546 (phase speed 0.863 a sqrt(k_n/m), against 1 at long wavelengths). Lock-in over the
    steady state at sites 0 to 8 of 96, one window (10 sqrt(m/k_n) after the ramp and the
    front at site 8, travelling at the group speed cos(k a/2) = 0.6; before anything from the
    other side, at most at the long-wave speed): amplitude within 1 % (measured 0.9995 to
    1.0020), the fitted phase per site within 0.1 % (measured 1.8539, -0.04 %; the Verlet
    integrator's own dispersion accounts for -0.03 %). A window that ends later, when the
    ramp's low frequencies from the other side (at the long-wave speed) have arrived, gives
    amplitudes off by 3 % and the phase by 0.3 %."""
    layers, ratio = 96, 0.8
    ds, t, ux, f, tau = vibrated_chain(tmp_path, ratio, layers, 80.0, 3.0)
    U = ds.attrs["source_displacement_amplitude"]
    ka, vg = 2 * math.asin(ratio), math.sqrt(1 - ratio**2)
    n = np.arange(0, 9)
    # one window for all stations: after the ramp and the front at station 8, before anything
    # from the other side (at most the long-wave speed a sqrt(k_n/m): 88 sqrt(m/k_n))
    A = lock_in(ux[:, n], t, f, 3.0 / f + 8 * tau / vg + 10 * tau)
    np.testing.assert_allclose(np.abs(A) / U, 1.0, atol=0.01)
    slope = np.polyfit(n, np.unwrap(np.angle(A)), 1)[0]
    assert slope == pytest.approx(ka, rel=1e-3)


def test_vibrated_chain_above_the_cutoff_decays_from_site_to_site(tmp_path):
    """Validation: driven at omega = 1.5 omega_max the chain does not propagate: the site
    amplitudes fall as (-1)^n exp(-kappa n), cosh(kappa / 2) = omega / omega_max
    (e^-kappa = 0.1459). With a 10-cycle ramp the ratios of the lock-in amplitudes of sites
    1/0 and 2/1 are within 1 % of -e^-kappa (measured -0.1461, -0.1460; the Verlet
    integrator's dispersion, sin(omega dt/2)/(dt/2) for omega, accounts for +0.2 %), and
    a quarter of the chain away (8 sites: e^-8kappa = 2e-7) the amplitude is below 1e-3 of
    the source's (regression guard; measured 2.3e-4: what the 10-cycle ramp leaks below the
    cut-off, which then propagates)."""
    layers, ratio = 32, 1.5
    ds, t, ux, f, tau = vibrated_chain(tmp_path, ratio, layers, 30.0, 10.0)
    U = ds.attrs["source_displacement_amplitude"]
    A = np.array([lock_in(ux[:, j], t, f, 10.0 / f + 2 * tau) for j in range(3)])
    assert A[0] / U == pytest.approx(1j, abs=1e-9)  # the prescribed source, exactly
    decay = math.exp(-2 * math.acosh(ratio))
    np.testing.assert_allclose((A[1:] / A[:-1]).real, -decay, rtol=0.01)
    np.testing.assert_allclose((A[1:] / A[:-1]).imag, 0.0, atol=0.01 * decay)
    far = abs(lock_in(ux[:, layers // 4], t, f, 10.0 / f + 2 * tau)) / U
    assert far < 1e-3, far


def test_mode_frequency_resolves_a_tone_far_below_the_bin():
    """Exact identity up to the search grid: a standing wave cos(k_2 x) cos(omega t) on a
    periodic line, 1.3 periods long (the FFT bin is 77 % of omega), plus a weaker mode 1,
    gives mode 2's frequency to 1e-6."""
    t = np.linspace(0.0, 1.3, 200)
    x = np.arange(40) * 0.05
    L = 2.0
    f2 = 1.0
    u = np.cos(2 * np.pi * 2 * x / L)[None, :] * np.cos(2 * np.pi * f2 * t)[:, None]
    u += 0.3 * np.cos(2 * np.pi * x / L)[None, :] * np.sin(2 * np.pi * 0.61 * t + 0.4)[:, None]
    assert mode_frequency(u, t, x, 2, fmax=5.0) == pytest.approx(f2, rel=1e-6)
    assert mode_frequency(u, t, x, 1, fmax=5.0) == pytest.approx(0.61, rel=1e-6)
    with pytest.raises(ValueError, match="mode = 0: must be an integer >= 1"):
        mode_frequency(u, t, x, 0, fmax=5.0)
