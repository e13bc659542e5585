"""``micromacro fit`` end to end on synthetic campaigns, its errors, and the docs example."""

import re
from pathlib import Path

import numpy as np
import pytest

from constitutive import MaterialCard, synthetic
from constitutive.cli import main

DOCS = Path(__file__).resolve().parents[1] / "docs" / "constitutive.md"


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    d = tmp_path_factory.mktemp("campaigns")
    fr = synthetic.biaxial_campaign(
        {"mu": [0.0, 0.1, 0.3, 1.0], "confining_pressure": [5e3, 1e4, 2e4]},
        seeds=(0, 1),
        n_time=400,
    )
    fr.to_netcdf(d / "friction.nc")
    co = synthetic.biaxial_campaign(
        {"k1_over_k2": [0.2, 0.8], "kc_over_k2": [0.2, 1.0, 5.0], "confining_pressure": [5e3, 2e4]},
        seeds=(0, 1),
        n_time=400,
    )
    co.to_netcdf(d / "cohesion.nc")
    synthetic.simple_shear_campaign([1e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0], seeds=(0, 1)).to_netcdf(
        d / "shear.nc"
    )
    return d


def test_fit_end_to_end(campaigns, tmp_path):
    mat = synthetic.SyntheticMaterial()
    out = tmp_path / "out"
    files = [str(campaigns / f) for f in ("friction.nc", "cohesion.nc", "shear.nc")]
    assert main([*files, "--out", str(out), "--at", "mu=0.3", "--name", "demo"]) == 0
    card = MaterialCard.load(out / "card.json")
    v = card.require(
        "friction_angle",
        "friction_angle_critical",
        "cohesion",
        "c0",
        "mu_s",
        "mu_2",
        "I_0",
        "beta_s",
        "s_max",
        "beta_F",
        "A_max",
        "bulk_modulus",
        "shear_modulus",
        "youngs_modulus",
        "poisson_ratio",
        "dilatancy_angle",
        "solid_fraction",
        "particle_density",
        "particle_diameter",
    )
    assert v["friction_angle"] == pytest.approx(mat.friction_angle(0.3, 0.0), abs=0.01)
    assert v["friction_angle_critical"] == pytest.approx(
        mat.friction_angle_critical(0.3, 0.0), abs=0.005
    )
    c0 = card.parameters["c0"]
    assert abs(c0.value - mat.c0) < 3 * c0.stderr + 0.05 * mat.c0
    assert v["mu_s"] == pytest.approx(0.38, abs=0.01) and v["I_0"] == pytest.approx(0.28, rel=0.1)
    assert v["particle_density"] == mat.particle_density
    assert card.bulk_density() == v["solid_fraction"] * mat.particle_density
    # good synthetic data: no entry is invalid, every entry has a standard error, and the
    # one flag is the cohesion of this cohesionless material (kc = 0), consistent with zero
    assert card.invalid() == {}
    assert all(p.stderr is not None for p in card.parameters.values())
    flagged = {k: p.flags for k, p in card.parameters.items() if p.flags}
    assert list(flagged) == ["cohesion"] and list(flagged["cohesion"]) == ["consistent_with_zero"]
    assert v["cohesion"] == 0.0 and mat.cohesion(mat.k1_over_k2, mat.kc_over_k2) == 0.0
    assert card.provenance["dropped_rows"] == {"total": 0, "by_fit": {}}
    assert card.parameters["friction_angle"].validity["pressure"][0] < 6e3
    assert card.micro["mu"] == 0.3
    # plots and the report
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert "friction_mohr_coulomb.png" in pngs and "cohesion_cohesion_law.png" in pngs
    assert "shear_mu_of_I.png" in pngs and "friction_incremental.png" in pngs
    report = (out / "report.md").read_text()
    held = float(re.search(r"incremental_heldout_relative_rms_error: ([0-9.e-]+)", report).group(1))
    # Regression guard, not validation: the scalar incremental model's held-out error is
    # fragile (measured on synthetic seed pairs (0, 1) / (2, 3) / (4, 5), fitting up to 0.8 of
    # the peak strain: 0.042 / 0.046 / 0.044 fitted alone, 0.24 through this CLI on (0, 1);
    # up to the peak itself 0.04-0.56). The 10 % goal of a held-out prediction is the
    # anisotropic model's (issue 13).
    assert held < 0.3
    assert "corr(" in report


def test_fitted_map_grows_with_mu_and_saturates(campaigns, tmp_path):
    import xarray as xr

    from constitutive import pipeline

    with xr.open_dataset(campaigns / "friction.nc") as ds:
        a = pipeline.analyse(ds.load(), source="friction.nc", incremental=False)
    f = a.fits["friction_map"]
    mu = np.linspace(0, 3, 61)
    phi = f(mu=mu)
    assert np.all(np.diff(phi) > 0) and (phi[-1] - phi[-2]) < 1e-3 * (phi[1] - phi[0])
    mat = synthetic.SyntheticMaterial()
    assert f.params["phi_inf"] == pytest.approx(mat.phi_inf, abs=0.015)


def test_errors_name_what_is_missing(campaigns, tmp_path, capsys):
    import xarray as xr

    ds = xr.open_dataset(campaigns / "friction.nc").load()
    ds.drop_vars(["stress", "pressure", "deviatoric_stress"]).to_netcdf(tmp_path / "bad.nc")
    assert main([str(tmp_path / "bad.nc"), "--out", str(tmp_path / "o")]) == 2
    assert "'stress'" in capsys.readouterr().err
    ds.isel(time=0).to_netcdf(tmp_path / "notime.nc")
    assert main([str(tmp_path / "notime.nc"), "--out", str(tmp_path / "o")]) == 2
    assert "dimensions 'time'" in capsys.readouterr().err
    assert main([str(tmp_path / "missing.nc"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert (
        main([str(campaigns / "friction.nc"), "--out", str(tmp_path / "o"), "--at", "phi=1"]) == 2
    )
    assert "'phi'" in capsys.readouterr().err


def test_docs_example_runs(tmp_path, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", DOCS.read_text(), flags=re.S)
    assert blocks
    monkeypatch.chdir(tmp_path)
    ns = {}
    for b in blocks:
        exec(compile(b, str(DOCS), "exec"), ns)


def _noise_campaign(path, rng_seed=3):
    """A shear campaign whose steady stress ratios are noise, independent of I (mean 0.44,
    spread 0.05 between tests, each with a small standard error), and one test NaN."""
    ds = synthetic.simple_shear_campaign([1e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0], seeds=(0, 1))
    rng = np.random.default_rng(rng_seed)
    st = ds["stress"].values.copy()
    p = st[..., 1, 1].mean()
    off = 0.44 + 0.05 * rng.standard_normal(st.shape[:-3] + (1,))
    xy = p * (off + 0.02 * rng.standard_normal(st.shape[:-2]))
    st[..., 0, 1] = st[..., 1, 0] = xy
    st[0, 0] = np.nan  # one failed test: its row is dropped and counted
    ds["stress"] = ds["stress"].copy(data=st)
    ds.to_netcdf(path)
    return path


def test_pure_noise_is_refused_and_flagged(tmp_path, capsys):
    f = str(_noise_campaign(tmp_path / "noise.nc"))
    out = tmp_path / "o"
    assert main([f, "--out", str(out)]) == 2
    cap = capsys.readouterr()
    assert "rows with non-finite values dropped before fitting: 1 (noise:mu_of_I: 1)" in cap.out
    err = cap.err
    assert "refusing to write an invalid card" in err and "--allow-invalid" in err
    assert len(err.strip().splitlines()) == 1  # one line: every invalid entry with why
    lines = [ln.strip() for ln in err.strip().split("flagged): ", 1)[1].split(" | ")]
    named = {ln.split(":")[0] for ln in lines}
    assert {"mu_s", "mu_2", "I_0"} <= named
    assert any(ln.startswith("mu_2:") and "reduced chi-square" in ln for ln in lines)
    assert not (out / "card.json").exists() and (out / "report.md").is_file()
    assert "INVALID" in (out / "report.md").read_text()
    # asked for: written, every mu(I) entry flagged, mu_2 > mu_s by construction
    assert main([f, "--out", str(out), "--allow-invalid"]) == 0
    assert "invalid entries" in capsys.readouterr().out
    card = MaterialCard.load(out / "card.json")
    assert set(card.invalid()) >= {"mu_s", "mu_2", "I_0"}
    q = card.parameters["mu_2"].quality
    assert q["valid"] is False and q["reduced_chi_square"] > q["chi_square_threshold"]
    assert q["dropped_rows"] == 1
    assert card["mu_2"] > card["mu_s"] > 0 and card["I_0"] > 0
    assert card.provenance["dropped_rows"]["total"] == 1
