"""VTK export for ParaView: the files read back (meshio) with the trajectory's numbers."""

import re
import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest

from micromacro.app.cli import main as cli
from micromacro.trajectory import TrajectoryBuilder, TrajectoryError, write_trajectory
from micromacro.vtk_export import write_vtk


def trajectory(dim):
    """Four particles in a periodic cell (x periodic, y walled below): a pair contact inside
    the cell, one through the periodic x boundary, one with the floor; a second frame with the
    cell sheared and no contacts."""
    r = np.array([0.5, 0.5, 0.6, 0.4])
    mass = np.array([1.0, 2.0, 3.0, 4.0])
    cell = np.diag([4.0, 5.0, 6.0][:dim])
    floor = np.zeros((1, dim))
    floor[0, 1] = 1.0
    b = TrajectoryBuilder(
        r, mass, dim=dim, cell=cell, periodic=[1, 0, 1][:dim], wall_normal=floor,
        species=[0, 1, 1, 2],
    )  # fmt: skip
    x = np.array([[0.9, 1.0, 1.0], [1.8, 1.0, 1.0], [3.5, 2.0, 1.0], [0.45, 2.0, 1.0]])[:, :dim]
    rng = np.random.default_rng(3)
    v = rng.normal(size=(4, dim))
    w = rng.normal(size=(4, 1 if dim == 2 else 3))
    f = rng.normal(size=(3, dim))
    b.add_frame(
        0.25, x, v, w, contact_i=[0, 2, 1], contact_j=[1, 3, -1], contact_force=f,
        wall_position=np.zeros((1, dim)),
    )  # fmt: skip
    sheared = cell.copy()
    sheared[0, 1] = 0.5
    b.add_frame(0.5, x + 0.01, v, w, cell=sheared)
    return b.to_dataset(), x, v, w, f, r, mass


@pytest.mark.parametrize("dim", [2, 3])
def test_files_read_back_with_the_same_numbers(tmp_path, dim):
    ds, x, v, w, f, r, mass = trajectory(dim)
    files = write_vtk(ds, tmp_path)
    assert [p.name for p in files[:3]] == ["particles.pvd", "contacts.pvd", "cell.pvd"]
    assert len(files) == 3 + 3 * 2 and all(p.is_file() for p in files)

    p = meshio.read(tmp_path / "particles_000000.vtu")
    pad = np.zeros((4, 3))
    pad[:, :dim] = x
    np.testing.assert_array_equal(p.points, pad)
    np.testing.assert_array_equal(p.point_data["radius"], r)
    np.testing.assert_array_equal(p.point_data["mass"], mass)
    np.testing.assert_array_equal(p.point_data["velocity"][:, :dim], v)
    assert np.all(p.point_data["velocity"][:, dim:] == 0)
    if dim == 2:  # the spin of a disk is about z
        np.testing.assert_array_equal(p.point_data["angular_velocity"][:, 2], w[:, 0])
        assert np.all(p.point_data["angular_velocity"][:, :2] == 0)
    else:
        np.testing.assert_array_equal(p.point_data["angular_velocity"], w)
    np.testing.assert_array_equal(p.point_data["particle_id"], np.arange(4))
    np.testing.assert_array_equal(p.point_data["type"], [0, 1, 1, 2])
    # Newton's third law by hand: 0 <- 1 (f0), 2 <- 3 (f1), 1 <- floor (f2)
    want = np.array([f[0], -f[0] + f[2], f[1], -f[1]])
    np.testing.assert_allclose(p.point_data["force"][:, :dim], want, rtol=0, atol=1e-15)
    assert p.cells[0].type == "vertex" and len(p.cells[0].data) == 4

    c = meshio.read(tmp_path / "contacts_000000.vtu")
    cd = {k: val[0] for k, val in c.cell_data.items()}
    # three contacts, the one through the periodic boundary (2 - 3) drawn as two halves
    np.testing.assert_array_equal(cd["contact"], [0, 1, 2, 1])
    np.testing.assert_array_equal(cd["crosses_boundary"], [0, 1, 0, 1])
    np.testing.assert_array_equal(cd["i"], [0, 2, 1, 2])
    np.testing.assert_array_equal(cd["j"], [1, 3, -1, 3])
    seg = c.points[c.cells[0].data]  # (lines, 2 ends, 3)
    branch = np.array(ds["contact_branch"][:3].values)
    np.testing.assert_allclose(seg[0, :, :dim], [x[0], x[1]], atol=1e-15)  # centre to centre
    np.testing.assert_allclose(seg[1, :, :dim], [x[2], x[2] + branch[1] / 2], atol=1e-15)
    np.testing.assert_allclose(seg[3, :, :dim], [x[3], x[3] - branch[1] / 2], atol=1e-15)
    # the two halves end at the contact point and its image one cell vector away
    np.testing.assert_allclose(seg[1, 1] - seg[3, 1], [4.0, 0.0, 0.0], atol=1e-15)
    on_floor = x[1].copy()
    on_floor[1] = 0.0  # the wall contact ends at the contact point on the floor
    np.testing.assert_allclose(seg[2, :, :dim], [x[1], on_floor], atol=1e-15)
    np.testing.assert_allclose(cd["force"][:3, :dim], f, atol=0)
    np.testing.assert_allclose(cd["branch"][:3, :dim], branch, atol=0)
    n = branch / np.linalg.norm(branch, axis=1)[:, None]
    np.testing.assert_allclose(cd["normal"][:3, :dim], n, atol=1e-15)
    fn = np.sum(f * n, axis=1)
    np.testing.assert_allclose(cd["normal_force"][:3], -fn, atol=1e-15)
    np.testing.assert_allclose(
        cd["normal_force_vector"][:3] + cd["tangential_force"][:3], cd["force"][:3], atol=1e-15
    )
    np.testing.assert_allclose(np.sum(cd["tangential_force"][:3, :dim] * n, axis=1), 0, atol=1e-15)
    np.testing.assert_allclose(cd["overlap"][:3], ds["contact_overlap"][:3].values, atol=0)

    # the sheared cell of frame 1: its corners are o + H s
    cell = meshio.read(tmp_path / "cell_000001.vtu")
    h = np.array(ds["cell"][1].values)
    s = cell.points[:, :dim] @ np.linalg.inv(h).T
    assert set(map(tuple, np.round(s, 12))) == set(
        map(tuple, np.array(np.meshgrid(*[[0, 1]] * dim)).reshape(dim, -1).T.astype(float))
    )
    # a frame without contacts: a valid, empty file (meshio's reader refuses empty arrays)
    root = ET.parse(tmp_path / "contacts_000001.vtu").getroot()
    assert root.find(".//Piece").get("NumberOfCells") == "0"

    # the collection lists the frames with their times, in order
    pvd = ET.parse(tmp_path / "particles.pvd").getroot()
    rows = [(e.get("timestep"), e.get("file")) for e in pvd.iter("DataSet")]
    assert rows == [("0.25", "particles_000000.vtu"), ("0.5", "particles_000001.vtu")]


def test_cli_writes_the_frames(tmp_path, capsys):
    ds, *_ = trajectory(3)
    src = write_trajectory(ds, tmp_path / "run.nc")
    assert cli(["vtk", str(src), "--out", str(tmp_path / "out"), "--frames", "1:"]) == 0
    assert "wrote 1 frames" in capsys.readouterr().out
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == [
        "cell.pvd", "cell_000001.vtu", "contacts.pvd", "contacts_000001.vtu",
        "particles.pvd", "particles_000001.vtu",
    ]  # fmt: skip
    # default folder beside the input
    assert cli(["vtk", str(src)]) == 0
    assert (tmp_path / "run_vtk" / "particles_000000.vtu").is_file()


def test_bad_input_is_one_line(tmp_path, capsys):
    assert cli(["vtk", str(tmp_path / "missing.nc"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("micromacro vtk: ") and "missing.nc" in err and err.count("\n") == 1
    with pytest.raises(SystemExit) as exit_:
        cli(["vtk", str(tmp_path / "missing.nc"), "--frames", "a:b"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "argument --frames: not a slice: 'a:b'" in err and err.count("\n") == 1
    ds, *_ = trajectory(2)
    with pytest.raises(TrajectoryError, match=re.escape("frames: slice(5, None, None)")):
        write_vtk(ds, tmp_path, frames=slice(5, None))
