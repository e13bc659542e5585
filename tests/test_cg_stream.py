"""Frame-by-frame coarse-graining of files, on Dask, and the ``micromacro cg`` command."""

import json

import numpy as np
import pytest
import xarray as xr

from micromacro.app.cg_cli import main
from micromacro.cg import CoarseGrainer, Grid
from micromacro.cg.stream import coarse_grain_trajectory
from micromacro.trajectory import TrajectoryBuilder, iter_frames, write_trajectory


@pytest.fixture
def traj(tmp_path):
    rng = np.random.default_rng(11)
    n, c, L = 40, 60, 8.0
    b = TrajectoryBuilder(np.full(n, 0.5), np.ones(n), dim=2, cell=np.eye(2) * L, periodic=[1, 1])
    for k in range(4):
        ci = rng.integers(0, n, c)
        cj = (ci + 1 + rng.integers(0, n - 1, c)) % n
        b.add_frame(
            0.5 * k, rng.uniform(0, L, (n, 2)), rng.normal(size=(n, 2)),
            contact_i=ci, contact_j=cj, contact_force=rng.normal(size=(c, 2)),
        )  # fmt: skip
    return write_trajectory(b.to_dataset(), tmp_path / "t.nc")


def test_stream_equals_in_memory_and_time_average(traj):
    grid = Grid.box([0, 0], [8, 8], 16)
    per = coarse_grain_trajectory(traj, grid, "lucy", 1.0, progress=False)
    avg = coarse_grain_trajectory(traj, grid, "lucy", 1.0, time_average=True, progress=False)
    ds = xr.open_dataset(traj)
    frames = list(iter_frames(ds))
    one = CoarseGrainer(grid, "lucy", 1.0).compute(frames[2]).fields
    np.testing.assert_allclose(per["stress"].isel(time=2).values, one["stress"].values)
    np.testing.assert_allclose(avg["density"].values, per["density"].mean("time").values)
    # time-averaged contact stress is linear in the frames
    np.testing.assert_allclose(
        avg["contact_stress"].values, per["contact_stress"].mean("time").values, atol=1e-14
    )
    assert per.sizes["time"] == 4 and avg.attrs["n_frames"] == 4


def test_dask_over_frames_gives_the_same(traj):
    distributed = pytest.importorskip("distributed")
    grid = Grid.box([0, 0], [8, 8], 8)
    # processes: HDF5 and Numba's workqueue threading layer are not safe across threads
    with distributed.Client(n_workers=2, threads_per_worker=1, processes=True) as client:
        dd = coarse_grain_trajectory(
            traj, grid, "lucy", 1.0, time_average=True, client=client, progress=False
        )
    local = coarse_grain_trajectory(traj, grid, "lucy", 1.0, time_average=True, progress=False)
    np.testing.assert_allclose(dd["stress"].values, local["stress"].values, atol=1e-13)


def test_cli_fields_and_averages(traj, tmp_path, capsys):
    out = tmp_path / "f.nc"
    assert (
        main(
            [
                str(traj),
                "-o",
                str(out),
                "--width",
                "1.0",
                "--grid",
                "8",
                "--frames",
                "1:3",
                "--no-progress",
            ]
        )
        == 0
    )
    ds = xr.open_dataset(out)
    assert ds.sizes["time"] == 2 and ds["stress"].attrs["units"] == "N m-1"
    assert ds.attrs["Conventions"] == "CF-1.10"
    out2 = tmp_path / "a.nc"
    assert main([str(traj), "-o", str(out2), "--average"]) == 0
    assert xr.open_dataset(out2).sizes["time"] == 4
    assert main([str(traj), "-o", str(out), "--width", "1.0", "--grid", "8", "9", "7"]) == 2
    assert "--grid: need 1 or 2 values" in capsys.readouterr().err


def test_cli_grid_follows_a_deforming_cell(tmp_path):
    """A cell compressed and sheared frame by frame: the default grid is each frame's own
    cell, so the density integrates to the total mass in every frame (frame 0's grid would
    cover more than the later, smaller cells); fields match a per-frame CoarseGrainer."""
    rng = np.random.default_rng(5)
    n, L = 50, 8.0
    s = rng.uniform(0, 1, (n, 2))
    b = TrajectoryBuilder(np.full(n, 0.4), rng.uniform(1, 2, n), dim=2, cell=np.eye(2) * L,
                          periodic=[1, 1])  # fmt: skip
    for k in range(3):
        cell = np.array([[L * (1 - 0.1 * k), 0.2 * k * L], [0.0, L * (1 - 0.05 * k)]])
        b.add_frame(0.1 * k, s @ cell.T, rng.normal(size=(n, 2)), cell=cell)
    path = write_trajectory(b.to_dataset(), tmp_path / "deform.nc")
    out = tmp_path / "f.nc"
    args = [str(path), "-o", str(out), "--width", "1.0", "--grid", "20", "--no-progress"]
    assert main(args) == 0
    ds = xr.open_dataset(out).load()
    assert ds["x"].attrs["units"] == "1" and ds["x_position"].dims == ("time", "x")
    frames = list(iter_frames(xr.open_dataset(path)))
    for k, fr in enumerate(frames):
        rho = ds["density"].isel(time=k)
        h = np.diag(fr.cell) / 20
        assert float(rho.sum()) * h.prod() == pytest.approx(fr.mass.sum(), rel=1e-4)
        grid = Grid.for_cell(fr, 20)
        np.testing.assert_allclose(ds["x_position"].isel(time=k).values, grid.axes[0])
        one = CoarseGrainer(grid, "lucy", 1.0).compute(fr).fields
        np.testing.assert_allclose(rho.values, one["density"].values, rtol=1e-12)
    # frame 0's box for all frames (the old default, now explicit): the integral is off
    args[2] = str(tmp_path / "fixed.nc")
    assert main(args + ["--fixed-grid"]) == 0
    fixed = xr.open_dataset(args[2]).load()
    assert fixed["x"].attrs["units"] == "m"
    m2 = float(fixed["density"].isel(time=2).sum()) * (L / 20) ** 2
    assert abs(m2 / frames[2].mass.sum() - 1) > 0.1
    # a co-moving time average keeps the reduced grid
    args[2] = str(tmp_path / "avg.nc")
    assert main(args + ["--time-average"]) == 0
    avg = xr.open_dataset(args[2]).load()
    np.testing.assert_allclose(avg["density"].values, ds["density"].mean("time").values)


def _ring(tmp_path, tangential: float, scene=None):
    """Six disks on a ring, each touching its two neighbours: two contacts per particle, so
    none is a rattler by the frictional rule (< 2) and all are by the frictionless one
    (< d + 1 = 3). The contact forces push apart along the branch, plus ``tangential`` of
    that at right angles."""
    n, L = 6, 10.0
    ang = 2 * np.pi * np.arange(n) / n
    x = 5.0 + np.stack([np.cos(ang), np.sin(ang)], axis=1)
    b = TrajectoryBuilder(np.full(n, 0.5001), np.ones(n), dim=2, cell=np.eye(2) * L,
                          periodic=[1, 1])  # fmt: skip
    i = np.arange(n)
    j = (i + 1) % n
    br = x[j] - x[i]
    u = br / np.linalg.norm(br, axis=1)[:, None]
    f = -u + tangential * np.stack([-u[:, 1], u[:, 0]], axis=1)
    b.add_frame(0.0, x, np.zeros((n, 2)), contact_i=i, contact_j=j, contact_force=f,
                contact_branch=br)  # fmt: skip
    ds = b.to_dataset()
    if scene is not None:
        ds.attrs["scene"] = json.dumps(scene)
    return write_trajectory(ds, tmp_path / f"ring{tangential}.nc")


@pytest.mark.parametrize(
    "tangential, rule, min_contacts",
    [(0.0, "auto", 3), (0.3, "auto", 2), (0.0, "frictional", 2), (0.3, "frictionless", 3)],
)
def test_cli_average_rattler_rule_follows_the_contact_law(tmp_path, tangential, rule, min_contacts):
    path = _ring(tmp_path, tangential)
    out = tmp_path / "avg.nc"
    assert main([str(path), "-o", str(out), "--average", "--rattlers", rule]) == 0
    ds = xr.open_dataset(out)
    assert ds.attrs["rattler_min_contacts"] == min_contacts
    assert float(ds["rattler_fraction"].values.ravel()[0]) == (1.0 if min_contacts == 3 else 0.0)


def test_the_scene_of_a_dem_trajectory_names_its_contact_law(tmp_path):
    """A trajectory written by dem carries its scene: mu > 0 there is frictional even where no
    frame has a tangential force (all contacts sticking at zero tangential load)."""
    from micromacro.averages import trajectory_is_frictional

    law = {"normal": {"model": "linear"}, "friction": {"mu": 0.5}}
    assert trajectory_is_frictional(xr.open_dataset(_ring(tmp_path, 0.0, {"contact": law})))
    law = {"normal": {"model": "linear"}, "friction": None}
    assert not trajectory_is_frictional(xr.open_dataset(_ring(tmp_path, 0.3, {"contact": law})))
