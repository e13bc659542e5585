"""Cohesion from preloaded adhesive tests: the extraction on a known envelope, the protocol
(prepared at one pressure, tested at a lower one) and the sign of the cohesion on the DEM."""

import math

import numpy as np
import pytest
import xarray as xr

from constitutive import extract as ex
from constitutive import fits, laws, pipeline
from dem.protocols import ProtocolError, parse, run_protocol
from dem.protocols import preloaded as preloaded_protocol

C, PHI = 12.0, math.radians(28.0)  # the synthetic envelope [N/m, rad]
PRESSURES = [5.0, 20.0, 50.0]
STRAINS = [-0.02, 0.05]


def _failure(p, extension):
    """The axial stress at failure for the lateral stress ``p`` on the envelope (c, phi)."""
    if not extension:
        return float(laws.mohr_coulomb_major(p, C, PHI))
    s = math.sin(PHI)  # p is the major stress: s3 from s1 = 2c cos/(1-s) + s3 (1+s)/(1-s)
    return (p - 2 * C * math.cos(PHI) / (1 - s)) * (1 - s) / (1 + s)


def _preloaded_campaign(n=200):
    """A campaign of preloaded tests, lateral stress held at ``p``: the axial stress rises
    (falls, in extension) linearly to its failure value on the envelope, stays there over
    0.01 of e_D (wider than the peak's smoothing window, so that the smoothed peak is exact)
    and softens."""
    e = np.linspace(0.0, 0.04, n)
    shape = np.clip(e / 0.01, 0, 1) - 0.5 * np.clip((e - 0.02) / 0.02, 0, 1)
    stress = np.zeros((len(PRESSURES), len(STRAINS), n, 2, 2))
    strain = np.zeros_like(stress)
    for a, p in enumerate(PRESSURES):
        for b, st in enumerate(STRAINS):
            ext = st < 0
            stress[a, b, :, 0, 0] = p
            stress[a, b, :, 1, 1] = p + (_failure(p, ext) - p) * shape
            strain[a, b, :, 1, 1] = math.copysign(1, st) * e
            strain[a, b, :, 0, 0] = -math.copysign(1, st) * e / 2
    dims = ("confining_pressure", "target_strain", "time", "i", "j")
    ds = xr.Dataset(
        {
            "stress": (dims, stress, {"units": "N m-1"}),
            "strain": (dims, strain, {"units": "1"}),
            "deviatoric_strain": (dims[:3], 1.5 * np.broadcast_to(e, stress.shape[:3]).copy()),
        },
        coords={
            "confining_pressure": PRESSURES,
            "target_strain": STRAINS,
            "time": np.arange(n),
            "i": ["x", "y"],
            "j": ["x", "y"],
        },
        attrs={"protocol": "preloaded", "preparation_pressure": 100.0},
    )
    return ds


def test_axial_peak_and_envelope_exact_on_a_known_envelope():
    """Compression and extension peaks lie on tau = c + sigma tan(phi): the axial peak is the
    failure stress to round-off (in tension too, where the stress ratio is undefined), and the
    Mohr-Coulomb fit through them returns c and phi exactly; the card's cohesion is c."""
    ds = _preloaded_campaign()
    pk = ex.axial_peak_state(ds)
    for a, p in enumerate(PRESSURES):
        for b, st in enumerate(STRAINS):
            t = pk.isel(confining_pressure=a, target_strain=b)
            assert float(t["axial"]) == pytest.approx(_failure(p, st < 0), rel=1e-10, abs=1e-10)
            assert float(t["lateral"]) == pytest.approx(p, rel=1e-12)
            assert bool(t["extension"]) == (st < 0)
    assert float(pk["axial"].isel(confining_pressure=0, target_strain=0)) < 0  # a true tension test
    f = fits.fit_mohr_coulomb(pk["minor"].values.ravel(), pk["major"].values.ravel())
    assert f.params["cohesion"] == pytest.approx(C, rel=1e-8)
    assert f.params["friction_angle"] == pytest.approx(PHI, rel=1e-8)
    A = pipeline.analyse(ds, incremental=False)
    assert A.fits["mohr_coulomb"].params["cohesion"] == pytest.approx(C, rel=1e-8)
    assert A.card.parameters["cohesion"].value == pytest.approx(C, rel=1e-8)
    # the stress-ratio reading misses the tensile failure (the ratio is undefined once
    # s1 + s3 <= 0): its minor stress of the tension test is far from the tensile strength
    ratio_minor = float(ex.peak_state(ds)["minor"].isel(confining_pressure=0, target_strain=0))
    assert ratio_minor > _failure(PRESSURES[0], True) + 5.0


def test_tensile_strength_of_the_envelope():
    """T = 2c cos(phi)/(1 + sin(phi)) is the s3 of the envelope at s1 = 0."""
    T = laws.mohr_coulomb_tensile_strength(C, PHI)
    assert float(laws.mohr_coulomb_major(-T, C, PHI)) == pytest.approx(0.0, abs=1e-12)
    assert _failure(0.0, True) == pytest.approx(-T, rel=1e-12)


def test_cohesion_law_c0_exact_on_law_data():
    k1, kc = np.meshgrid([0.25, 0.5, 0.75], [0.2, 1.0, 5.0])
    c = laws.cohesion_law(k1, kc, 37.0)
    f = fits.fit_cohesion(k1, kc, c)
    assert f.params["c0"] == pytest.approx(37.0, rel=1e-8)


def test_axial_peak_windows_agree():
    """The protocol's axial_stress_peak attr and the extraction smooth over one window."""
    assert preloaded_protocol.AXIAL_PEAK_STRAIN_WINDOW == ex.AXIAL_PEAK_STRAIN_WINDOW


def test_preparation_below_test_pressure_is_refused_before_work():
    """A rule across the tables (the run's schema): refused when the config is made, also
    against the scene's default pressure (1e-3 k2 / d_mean^(d-2) = 100 N/m here)."""
    bad = {"type": "preloaded", "preparation_pressure": 10.0, "pressure": 20.0, "N": 20}
    with pytest.raises(ProtocolError, match=r"preparation_pressure = 10.0: must be >= scene"):
        parse(bad)
    with pytest.raises(ProtocolError, match=r"must be >= scene.pressure = 100.0"):
        parse({"type": "preloaded", "preparation_pressure": 50.0})
    assert parse({**bad, "preparation_pressure": 20.0}).protocol.preparation_pressure == 20.0
    with pytest.raises(ProtocolError, match="preparation_pressure"):
        parse({"type": "preloaded", "preparation_pressure": -1.0})


# ----------------------------------------------------------------------------- on the DEM
P_PREP, P_LOW, P_HIGH = 100.0, 10.0, 40.0
ADHESIVE = {"k1_over_k2": 0.5, "kc_over_k2": 1.0}
SMALL = {
    "type": "preloaded",
    "dimension": 2,
    "N": 64,
    "mu": 0.5,
    "phi_f": 0.0,
    "seed": 3,
    "relax_ratio": 1e-3,  # a quicker preparation; the sign check does not need more
}


def _preloaded_runs(law):
    """Compression and extension at two tested pressures, all prepared at P_PREP."""
    runs = []
    for p in (P_LOW, P_HIGH):
        for strain in (0.02, -0.01):
            cfg = {**SMALL, **law, "preparation_pressure": P_PREP, "pressure": p}
            runs.append(run_protocol({**cfg, "strain": strain, "outputs": 40}))
    return runs


@pytest.fixture(scope="module")
def dem_envelopes():
    out = {}
    for name, law in (("adhesive", ADHESIVE), ("plain", {})):
        runs = _preloaded_runs(law)
        pks = [ex.axial_peak_state(ds) for ds in runs]
        minor = [float(pk["minor"]) for pk in pks]
        major = [float(pk["major"]) for pk in pks]
        out[name] = (runs, pks, fits.fit_mohr_coulomb(minor, major))
    return out


@pytest.mark.slow
def test_preloaded_protocol_tests_at_the_lower_pressure(dem_envelopes):
    """Prepared at P_PREP, tested at the lower scene pressure: the attrs say both, the
    preparation reached its pressure and the test starts at the tested one (the relaxation
    criterion of both phases: |p/p0 - 1| < 1 %)."""
    for ds in dem_envelopes["adhesive"][0]:
        a = ds.attrs
        p = a["confining_pressure"]
        assert p in (P_LOW, P_HIGH) and a["preparation_pressure"] == P_PREP
        assert a["preparation_pressure_achieved"] == pytest.approx(P_PREP, rel=0.01)
        assert float(ds["pressure"].isel(time=0)) == pytest.approx(p, rel=0.01)
        assert a["protocol"] == "preloaded"
        # the preparation's steps (loading and unloading) are the test's start time / dt:
        # each counted once (the unloading once added the loading's steps again)
        assert a["preparation_steps"] == round(float(ds.time[0]) / a["dt"])


@pytest.mark.slow
def test_adhesion_gives_a_significant_cohesion_and_no_adhesion_none(dem_envelopes):
    """A physics check of the sign (not of a value): the adhesive samples' envelope has a
    cohesion above twice its standard error and their extension test at P_LOW carries net
    axial tension; the same samples without adhesion (k1 = k2, kc = 0) have a cohesion within
    two standard errors of zero."""
    runs, pks, f = dem_envelopes["adhesive"]
    c, sc = f.params["cohesion"], f.stderr["cohesion"]
    assert c > 2 * sc, (c, sc)
    assert float(pks[1]["axial"]) < 0  # extension at P_LOW: a tensile strength
    _, _, f0 = dem_envelopes["plain"]
    c0, sc0 = f0.params["cohesion"], f0.stderr["cohesion"]
    assert abs(c0) <= 2 * sc0, (c0, sc0)
