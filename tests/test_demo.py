"""`micromacro demo --quick` end to end: every contract file exists and is valid, the report
names every stage, and each stage's command re-runs from the files of the stage before.

The quick demo runs the same stages as the full one on smaller samples (100 disks, 5 % axial
strain); the physics checked here holds at that size: the coarse-grained stress integrates
to the DEM's virial (an identity), the footing's limit load approaches Prandtl's from above
(finite-element limit analysis on a finite mesh), the predictions of the held-out test start
from the prepared isotropic stress and, while elastic, rise at the plane-strain biaxial modulus
of the card.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from constitutive.card import MaterialCard
from continuum.elastoplastic.anisotropic import CRITICAL_STATE_ENTRIES, Anisotropic
from contracts import validate
from micromacro.app.cli import main as cli
from micromacro.trajectory import read_trajectory, validate_trajectory


def _demo(out, *stages):
    argv = ["demo", "--out", str(out), "--quick", "--no-progress", "--workers", "2", *stages]
    code = cli(argv)
    assert code == 0, (
        (out / "demo-error.txt").read_text() if (out / "demo-error.txt").exists() else ""
    )


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    """The quick demo in two invocations, each stage once: ``--to fit``, then ``--from
    predict``, which reads only the files the first part wrote (the card's modification
    time before and after the second part)."""
    out = tmp_path_factory.mktemp("demo") / "micromacro-demo"
    _demo(out, "--to", "fit")
    card = out / "fit" / "card.json"
    info = {"out": out, "report_after_fit": (out / "report.md").exists()}
    info["card_mtime"] = [card.stat().st_mtime_ns]
    info["stages_after_fit"] = list(json.loads((out / "demo-stages.json").read_text()))
    _demo(out, "--from", "predict")
    info["card_mtime"].append(card.stat().st_mtime_ns)
    return info


@pytest.fixture(scope="module")
def demo(parts):
    return parts["out"]


def _in(path, argv):
    old = os.getcwd()
    os.chdir(path)
    try:
        return cli(argv)
    finally:
        os.chdir(old)


def test_trajectory_and_time_series_are_valid(demo):
    ds = read_trajectory(demo / "state" / "trajectory.nc")
    validate_trajectory(ds)  # contract 1
    assert ds.sizes["frame"] >= 2 and ds.sizes["spatial"] == 2
    ds.close()
    with xr.open_dataset(demo / "state" / "timeseries.nc") as ts:  # contract 2
        for v in ("stress", "strain", "pressure", "deviatoric_stress_fraction", "volume_fraction"):
            assert v in ts and ts[v].attrs.get("units") is not None


def test_campaigns_have_their_sweep_dims_and_every_run_finished(demo):
    with xr.open_dataset(demo / "friction" / "campaign.nc") as ds:
        assert {"mu", "confining_pressure", "seed"} <= set(ds.dims)
        assert ds.sizes["mu"] == 4 and ds.sizes["confining_pressure"] == 3
        assert (ds["run_status"] == "ok").all()
        assert ds.attrs["Conventions"] == "CF-1.10"
    with xr.open_dataset(demo / "cohesive" / "campaign.nc") as ds:
        assert "confining_pressure" in ds.dims and (ds["run_status"] == "ok").all()
        assert float(ds.attrs["scene_kc_over_k2"]) > 0  # the adhesive (Luding) point
    with xr.open_dataset(demo / "friction.nc") as ds:  # what `micromacro fit` reads
        assert "time" in ds.dims and "record" not in ds.dims


def test_cg_fields_have_units_and_integrate_to_the_dem_virial(demo):
    with xr.open_dataset(demo / "fields.nc") as f:
        for v in ("density", "volume_fraction", "stress", "contact_stress", "velocity"):
            assert v in f, v
            assert f[v].attrs.get("units") and f[v].attrs.get("long_name"), v
        sig = f["stress"].isel(time=-1) if "time" in f["stress"].dims else f["stress"]
        mean = sig.mean(("x", "y")).values
    with xr.open_dataset(demo / "state" / "trajectory.nc") as t:
        virial = t["stress"].isel(frame=-1).values
    # periodic cell, C2 kernel: the grid mean of the CG stress is the volume average
    np.testing.assert_allclose(mean, virial, rtol=1e-3, atol=1e-3 * np.abs(virial).max())


def test_card_loads_with_cohesion_and_friction_angle(demo):
    card = MaterialCard.load(demo / "fit" / "card.json")
    v = card.require("cohesion", "friction_angle", "youngs_modulus", "poisson_ratio")
    assert 0.1 < v["friction_angle"] < math.pi / 2
    assert v["cohesion"] >= 0
    assert list((demo / "fit").glob("*mohr_coulomb.png"))
    # every entry carries its uncertainty, or says it has none; a fitted entry its quality
    for k, p in card.parameters.items():
        assert p.stderr is not None or "no_stderr" in p.flags or "degenerate" in p.flags, k
    for k in ("beta_s", "s_max", "beta_F", "A_max", "cohesion", "friction_angle"):
        assert card.parameters[k].quality, k
    # an anisotropy entry is a mean of sound per-test fits, or flagged degenerate
    for k in ("beta_F", "A_max"):
        p = card.parameters[k]
        assert "degenerate" in p.flags or (p.stderr is not None and p.stderr < abs(p.value)), k
    # the invalid entries are named in both reports
    for k in card.invalid():
        assert f"`{k}`" in (demo / "report.md").read_text()
        assert f"- {k}:" in (demo / "fit" / "report.md").read_text()


def test_footing_limit_load_against_prandtl(demo):
    with xr.open_dataset(demo / "continuum" / "footing.nc") as ds:
        assert ds.attrs["status"] == "converged"
        assert ds["pressure"].attrs["units"] and ds["settlement"].attrs["units"]
        ratio, nc = float(ds.attrs["bearing_ratio"]), float(ds.attrs["prandtl_nc"])
        phi = MaterialCard.load(demo / "footing-card.json")["friction_angle"]
    from continuum.elastoplastic.problems import prandtl_nc

    assert nc == pytest.approx(prandtl_nc(phi), rel=1e-12)
    # an upper bound on a coarse mesh (h = B/10 at the edge): within 15 % above Prandtl
    assert 0.99 * nc <= ratio <= 1.15 * nc


def test_report_names_every_stage_and_its_command(demo):
    text = (demo / "report.md").read_text()
    for heading in ("Element tests", "Coarse-graining", "material card", "Held-out", "footing"):
        assert heading in text
    for cmd in (
        "micromacro campaign friction.toml",
        "micromacro cg ",
        "micromacro fit ",
        "micromacro run heldout.toml --out heldout",
        "micromacro predict fit/card.json heldout.toml --model anisotropic",
        "micromacro compare heldout/timeseries.nc predict/anisotropic/timeseries.nc",
        "micromacro solve footing.toml",
        "micromacro solve footing-anisotropic.toml",
    ):
        assert cmd in text
    for png in (
        "stress_strain.png",
        "cg_fields.png",
        "friction_map.png",
        "heldout.png",
        "footing.png",
        "footing_models.png",
    ):
        assert (demo / "figures" / png).is_file() and f"figures/{png}" in text


def test_refit_of_the_demo_campaigns_reproduces_the_card(demo):
    stages = json.loads((demo / "demo-stages.json").read_text())
    cmd = stages["fit"]["commands"][0].split()
    assert cmd[:2] == ["micromacro", "fit"]
    argv = ["fit", *[a if a != "fit" else "refit" for a in cmd[2:]]]
    assert _in(demo, argv) == 0
    a = MaterialCard.load(demo / "fit" / "card.json")
    b = MaterialCard.load(demo / "refit" / "card.json")
    assert b["friction_angle"] == pytest.approx(a["friction_angle"], rel=1e-9)
    assert b["cohesion"] == pytest.approx(a["cohesion"], abs=1e-9)


def test_stage_commands_rerun_from_the_files(demo):
    # the campaign resumes: every run is there, nothing is re-run (the stages after fit ran
    # from the files of the first part: test_from_predict_runs_from_the_fit_files)
    runs = sorted((demo / "friction" / "runs").glob("*.nc"))
    before = [p.stat().st_mtime_ns for p in runs]
    assert _in(demo, ["campaign", "friction.toml", "--out", "friction", "--no-progress"]) == 0
    assert [p.stat().st_mtime_ns for p in runs] == before


MODELS = ("anisotropic", "drucker-prager", "mohr-coulomb")


def _series(demo):
    dem = xr.load_dataset(demo / "heldout" / "timeseries.nc")
    return dem, {m: xr.load_dataset(demo / "predict" / m / "timeseries.nc") for m in MODELS}


def test_heldout_series_are_contract_2_and_start_from_the_prepared_stress(demo):
    import tomllib

    h = tomllib.loads((demo / "heldout.toml").read_text())
    p = h["scene"]["pressure"]
    fitted = json.loads((demo / "demo-config.json").read_text())["cohesive"]["pressure"]
    assert min(fitted) < p < max(fitted) and p not in fitted  # held out: between, not fitted
    dem, preds = _series(demo)
    validate(dem, "timeseries")
    assert dem.attrs["protocol"] == "biaxial" and float(dem.attrs["scene_kc_over_k2"]) > 0
    # the DEM's prepared sample is at the scene pressure up to its servo (measured 0.2 %;
    # a regression guard on the preparation)
    assert abs(float(dem["pressure"][0]) / p - 1) < 0.02
    for m, ds in preds.items():
        validate(ds, "timeseries")
        assert ds.attrs["model"] == m and ds.attrs["protocol"] == "biaxial"
        # predict starts from the isotropic stress p I at zero strain, exactly
        np.testing.assert_allclose(ds["stress"].values[0], p * np.eye(2), rtol=0, atol=1e-12 * p)
        np.testing.assert_array_equal(ds["strain"].values[0], np.zeros((2, 2)))
        assert abs(float(ds["deviatoric_stress_fraction"][0])) < 1e-12
        # the laterals are held at p all along (stress control of the biaxial test)
        np.testing.assert_allclose(ds["stress"].values[:, 0, 0], p, rtol=1e-9)
    assert float(preds["anisotropic"]["anisotropy"][0]) == 0.0  # isotropic initial structure
    assert np.isnan(preds["drucker-prager"]["anisotropy"]).all()  # no fabric: not predicted


def test_perfectly_plastic_predictions_start_at_the_plane_strain_biaxial_modulus(demo):
    # the first strain increment is elastic for both (far from the yield stress): with the
    # laterals held, d s_yy / d e_yy = 4 K2 G / (K2 + G), the 2D card's Young's modulus
    # (predict's plane-strain equivalent K3 = K2 - G/3 has exactly this response)
    card = MaterialCard.load(demo / "fit" / "card.json")
    K, G = card["bulk_modulus"], card["shear_modulus"]
    _, preds = _series(demo)
    for m in ("drucker-prager", "mohr-coulomb"):
        ds = preds[m]
        ds_yy = float(ds["stress"][1, 1, 1] - ds["stress"][0, 1, 1])
        e_yy = float(ds["strain"][1, 1, 1])
        assert e_yy > 0
        assert ds_yy / e_yy == pytest.approx(4 * K * G / (K + G), rel=1e-9), m


def test_compare_table_has_finite_errors_for_every_model(demo):
    dem, preds = _series(demo)
    text = (demo / "report.md").read_text()
    x = dem["strain"].values[:, 1, 1]
    for m, ds in preds.items():
        res = json.loads((demo / "predict" / m / "compare.json").read_text())
        err = res["normalised_rms_error"]
        want = ("pressure", "deviatoric_stress", "deviatoric_stress_fraction")
        want += ("anisotropy",) if m == "anisotropic" else ()
        assert set(want) <= set(err) and all(math.isfinite(err[v]) and err[v] > 0 for v in want)
        # the pressure error again from the two files: the prediction interpolated on the
        # DEM's axial strains within the prediction's (the DEM overshoots the target strain
        # by a step), rms over the DEM's range there
        xm = ds["strain"].values[:, 1, 1]
        ok = x <= xm.max() * (1 + 1e-12)
        a = dem["pressure"].values[ok]
        b = np.interp(x[ok], xm, ds["pressure"].values)
        rms = np.sqrt(np.mean((b - a) ** 2)) / (a.max() - a.min())
        assert err["pressure"] == pytest.approx(rms, rel=1e-9), m
        assert (
            f"| {m} | {100 * err['pressure']:.1f} | {100 * err['deviatoric_stress']:.1f} |" in text
        )


def test_anisotropic_footing_beside_mohr_coulomb(demo):
    import tomllib

    a = tomllib.loads((demo / "footing-anisotropic.toml").read_text())["problem"]
    b = tomllib.loads((demo / "footing.toml").read_text())["problem"]
    assert a["model"] == "anisotropic" and "model" not in b
    assert a["card"] == b["card"] and a["settlement"] == b["settlement"]
    # the card's critical state is read by the anisotropic model only when its entries are
    # valid; else the model says why it left it out, and so does the report
    card = MaterialCard.load(demo / "footing-card.json")
    model = Anisotropic.from_card(card)
    valid = all(k in card and k not in card.invalid() for k in CRITICAL_STATE_ENTRIES)
    assert model.critical_state == valid or model.notes
    for n in model.notes:
        assert f"anisotropic model: {n}" in (demo / "report.md").read_text()
    with (
        xr.open_dataset(demo / "continuum" / "footing-anisotropic.nc") as an,
        xr.open_dataset(demo / "continuum" / "footing.nc") as mc,
    ):
        q_lim = float(an.attrs["limit_pressure"])
        assert math.isfinite(q_lim) and q_lim > 0
        assert an.attrs["status"] in ("converged", "failed")  # failed: the last converged step
        for ds in (an, mc):  # weightless, no surcharge: no pressure at zero settlement
            assert float(ds["settlement"][0]) == 0.0
            assert abs(float(ds["pressure"][0])) < 1e-12 * q_lim
        # monotone loading: where the Mohr-Coulomb curve rises, so does the anisotropic one
        assert np.all(np.diff(mc["pressure"].values) >= 0)
        assert np.all(np.diff(an["pressure"].values) > 0)
        assert float(an["settlement"][-1]) <= a["settlement"] * 1.000001
    text = (demo / "report.md").read_text()
    assert f"| anisotropic | {q_lim:.4g} |" in text


def test_from_predict_runs_from_the_fit_files(parts):
    # the second part (--from predict: predict, continuum, report) ran on the first part's
    # files (--to fit: dem, cg, fit, and no report): the card was not rewritten, and every
    # stage's record is there once, in order
    assert parts["stages_after_fit"] == ["dem", "cg", "fit"]
    assert not parts["report_after_fit"]
    before, after = parts["card_mtime"]
    assert after == before
    stages = json.loads((parts["out"] / "demo-stages.json").read_text())
    assert list(stages) == ["dem", "cg", "fit", "predict", "continuum"]


def test_bad_option_and_missing_stage_input_are_clear(tmp_path, capsys):
    assert cli(["demo", "--workers", "0", "--out", str(tmp_path)]) == 2
    assert "--workers" in capsys.readouterr().err
    # a stage range that is not one: one line naming it, exit 2, nothing run
    for argv, words in (
        (["--from", "fits"], "--from 'fits': must be one of dem, cg, fit"),
        (["--to", "solve"], "--to 'solve': must be one of"),
        (["--from", "predict", "--to", "cg"], "--to 'cg' comes before --from 'predict'"),
    ):
        assert cli(["demo", "--out", str(tmp_path / "bad"), *argv]) == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1, err
    assert not (tmp_path / "bad").exists()
    # a stage started without the previous stage's files stops with a message naming them
    assert cli(["demo", "--out", str(tmp_path / "empty"), "--from", "cg", "--quick"]) == 1
    err = capsys.readouterr().err
    assert "trajectory.nc" in err and "'cg'" in err
    assert Path(tmp_path / "empty" / "report.md").is_file()
