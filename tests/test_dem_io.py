"""Trajectory files (dem.io.TrajectoryWriter) against contract 1 of DESIGN.md.

Dims, variables and their dims and ``units`` as in the one table of the contract
(:data:`contracts.TRAJECTORY`, for the run's dimension), ``long_name`` on every variable,
``Conventions = CF-1.10``, provenance attrs, the ragged contact array (``contact_count`` with
``sample_dimension = "contact"``) whose per-frame slices are ``sim.contacts()`` at that
frame; readable by xarray and by :mod:`micromacro.trajectory`; a failing run still closes
its file, under its final name, with the frames written so far.
"""

from __future__ import annotations

import json
import warnings

import netCDF4
import numpy as np
import pytest
import xarray as xr
from dem_helpers import frictional_bed, luding_cluster
from test_dem_stability import head_on

from contracts import TRAJECTORY, validate
from dem import __version__
from dem.io import CONTACT_CHUNK
from dem.simulation import BlowUpError, Simulation
from micromacro.trajectory import get_frame, read_trajectory, validate_trajectory

HISTORY = ("tangential_spring", "rolling_spring", "torsion_spring", "max_overlap")


def record_run(sim, path, steps, every):
    """Run with a trajectory file; return the contacts, positions and times that
    ``sim`` had at each written frame (captured between chunks)."""
    seen = [(sim.time, sim.positions.copy(), sim.contacts(), sim.wall_f.copy())]

    def grab(s):
        if s.step_count % every == 0:
            seen.append((s.time, s.positions.copy(), s.contacts(), s.wall_f.copy()))

    sim.run(steps, output=path, every=every, callback=grab)
    return seen


def check_contract(ds, sim, history):
    d = sim.dim
    assert ds.attrs["Conventions"] == "CF-1.10"
    assert ds.sizes["spatial"] == d and ds.sizes["rotational"] == (3 if d == 3 else 1)
    assert ds.sizes["particle"] == sim.N and ds.sizes["wall"] == sim.n_walls
    # the one table of contract 1: required variables, dims, units of this dimension
    assert validate(ds, TRAJECTORY) == d
    for name in [*TRAJECTORY.required, *(n for n in TRAJECTORY if n.startswith("wall_"))]:
        assert name in ds.variables, name
    for name in TRAJECTORY:
        if name in ds.variables:
            assert ds[name].dims == TRAJECTORY[name].dims, (name, ds[name].dims)
            assert ds[name].attrs["units"] == TRAJECTORY[name].units(d), name
    assert ds["stress"].attrs["units"] == ("Pa" if d == 3 else "N m-1")
    for k in history:
        assert "contact_" + k in ds.variables, k
    for k in set(HISTORY) - set(history):  # only the history the scene uses
        assert "contact_" + k not in ds.variables, k
    for name, var in ds.variables.items():
        assert var.attrs.get("long_name"), f"{name}: no long_name"
        assert "units" in var.attrs, f"{name}: no units"
    assert ds["contact_count"].attrs["sample_dimension"] == "contact"
    assert int(ds["contact_count"].sum()) == ds.sizes["contact"]
    # provenance: package version, the full input as JSON, seed, dt
    assert ds.attrs["package_version"] == __version__
    assert json.loads(ds.attrs["scene"])["contact"]["friction"]["mu"] == pytest.approx(0.4)
    assert ds.attrs["dt"] == sim.dt
    assert "seed" in ds.attrs


@pytest.mark.parametrize("dim", [2, 3])
def test_trajectory_follows_contract_1(dim, tmp_path):
    sim = Simulation(frictional_bed(dim, np.random.default_rng(30 + dim)))
    path = tmp_path / "traj.nc"
    every, steps = 40, 200
    seen = record_run(sim, path, steps, every)
    assert path.exists() and sorted(tmp_path.iterdir()) == [path]  # no temporary file left
    with xr.open_dataset(path) as ds:
        check_contract(ds, sim, ("tangential_spring", "rolling_spring"))
        assert ds.sizes["frame"] == steps // every + 1 == len(seen)
        np.testing.assert_array_equal(ds["radius"].values, sim.radius)
        np.testing.assert_array_equal(ds["mass"].values, sim.mass)
        np.testing.assert_array_equal(ds["wall_normal"].values, sim.wall_n)
        counts = ds["contact_count"].values
        off = np.concatenate([[0], np.cumsum(counts)])
        for k, (t, x, c, wf) in enumerate(seen):
            assert ds["time"].values[k] == t
            np.testing.assert_array_equal(ds["position"].values[k], x)
            np.testing.assert_array_equal(ds["wall_force"].values[k], wf)
            sl = slice(off[k], off[k + 1])
            assert counts[k] == len(c["i"])
            for key, var in (
                ("i", "contact_i"),
                ("j", "contact_j"),
                ("force", "contact_force"),
                ("branch", "contact_branch"),
                ("overlap", "contact_overlap"),
                ("tangential_spring", "contact_tangential_spring"),
                ("rolling_spring", "contact_rolling_spring"),
            ):
                np.testing.assert_array_equal(ds[var].values[sl], c[key], err_msg=f"{k} {key}")
        assert np.any(ds["contact_j"].values < 0)  # wall contacts, j = -1 - wall
        assert ds["contact_j"].values.min() >= -sim.n_walls
    # every contact variable is stored in chunks of many contacts: netCDF's default, one
    # contact per chunk, made 1e6 contacts take 24 s to write and 24 s to read (0.2 s now)
    with netCDF4.Dataset(path) as nc:
        for name, var in nc.variables.items():
            if var.dimensions[:1] == ("contact",):
                assert var.chunking()[0] == CONTACT_CHUNK >= 4096, name
    # micromacro reads and validates it, frame by frame
    ds = read_trajectory(path)
    validate_trajectory(ds)
    last = get_frame(ds, -1)
    c = seen[-1][2]
    assert len(last.contact_i) == len(c["i"])
    np.testing.assert_array_equal(last.contact_force, c["force"])
    ds.close()


def test_luding_trajectory_carries_the_plastic_history(tmp_path):
    sim = Simulation(luding_cluster(np.random.default_rng(3)))
    path = tmp_path / "luding.nc"
    seen = record_run(sim, path, 600, 200)
    with xr.open_dataset(path) as ds:
        assert "contact_max_overlap" in ds and "contact_tangential_spring" not in ds
        assert ds["contact_max_overlap"].dims == ("contact",)
        assert ds["contact_max_overlap"].attrs["units"] == "m"
        off = np.concatenate([[0], np.cumsum(ds["contact_count"].values)])
        k = len(seen) - 1
        np.testing.assert_array_equal(
            ds["contact_max_overlap"].values[off[k] : off[k + 1]], seen[k][2]["max_overlap"]
        )
        assert ds.sizes.get("wall", 0) == 0  # no walls (xarray drops the empty dim)
    validate_trajectory(read_trajectory(path))


def test_blown_up_run_still_closes_its_trajectory(tmp_path):
    """BlowUpError in step 35 (see test_dem_stability.head_on): the frames of steps 0, 10,
    20 and 30 are in the file, under its final name, and it is valid."""
    sim = head_on(3)
    path = tmp_path / "run.nc"
    with pytest.raises(BlowUpError):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            sim.run(100, output=path, every=10, chunk=10, checkpoint=tmp_path / "b.npz")
    assert path.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.npz", "run.nc"]
    ds = read_trajectory(path)
    np.testing.assert_allclose(ds["time"].values, np.arange(4) * 10 * sim.dt, rtol=1e-12)
    assert ds.sizes["frame"] == 4
    ds.close()
