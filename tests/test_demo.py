"""`micromacro demo --quick` end to end: every contract file exists and is valid, the report
names every stage, and each stage's command re-runs from the files of the stage before.

The quick demo runs the same stages as the full one on smaller samples (100 disks, 5 % axial
strain); the physics checked here holds at that size: the coarse-grained stress integrates
to the DEM's virial (an identity), and the footing's limit load approaches Prandtl's from above
(finite-element limit analysis on a finite mesh).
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
from micromacro.app.cli import main as cli
from micromacro.trajectory import read_trajectory, validate_trajectory


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "micromacro-demo"
    code = cli(["demo", "--out", str(out), "--quick", "--no-progress", "--workers", "2"])
    assert code == 0, (
        (out / "demo-error.txt").read_text() if (out / "demo-error.txt").exists() else ""
    )
    return out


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
    for heading in ("Element tests", "Coarse-graining", "material card", "footing"):
        assert heading in text
    for cmd in (
        "micromacro campaign friction.toml",
        "micromacro cg ",
        "micromacro fit ",
        "micromacro solve footing.toml",
    ):
        assert cmd in text
    for png in ("stress_strain.png", "cg_fields.png", "friction_map.png", "footing.png"):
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
    # the campaign resumes: every run is there, nothing is re-run
    runs = sorted((demo / "friction" / "runs").glob("*.nc"))
    before = [p.stat().st_mtime_ns for p in runs]
    assert _in(demo, ["campaign", "friction.toml", "--out", "friction", "--no-progress"]) == 0
    assert [p.stat().st_mtime_ns for p in runs] == before
    # the footing from its TOML and the card
    assert _in(demo, ["solve", "footing.toml", "--card", "footing-card.json", "--out", "re"]) == 0
    with (
        xr.open_dataset(demo / "re" / "footing.nc") as a,
        xr.open_dataset(demo / "continuum" / "footing.nc") as b,
    ):
        assert a.attrs["bearing_ratio"] == pytest.approx(b.attrs["bearing_ratio"], rel=1e-9)


def test_bad_option_and_missing_stage_input_are_clear(tmp_path, capsys):
    assert cli(["demo", "--workers", "0", "--out", str(tmp_path)]) == 2
    assert "--workers" in capsys.readouterr().err
    # a stage started without the previous stage's files stops with a message naming them
    assert cli(["demo", "--out", str(tmp_path / "empty"), "--from", "cg", "--quick"]) == 1
    err = capsys.readouterr().err
    assert "trajectory.nc" in err and "'cg'" in err
    assert Path(tmp_path / "empty" / "report.md").is_file()
