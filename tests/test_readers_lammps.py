"""Readers: contract-1 round trips (netCDF and LAMMPS dumps) and a packing made by LAMMPS."""

import numpy as np
import pytest
import xarray as xr

from micromacro.averages import volume_average
from micromacro.peers.lammps import find_lammps, run_lammps
from micromacro.readers import DumpFormatError, read_lammps_dump, write_lammps_dump
from micromacro.trajectory import (
    TrajectoryBuilder,
    TrajectoryError,
    get_frame,
    read_trajectory,
    validate_trajectory,
    write_trajectory,
)


def synthetic(dim=3, frames=3, seed=7, walls=True, sheared=False):
    """Random frames; ``sheared``: a cell with growing xy tilt (and xz, yz in 3D) whose
    origin is off zero, fully periodic (binary fractions, so the box bounds are exact)."""
    rng = np.random.default_rng(seed)
    n, c = 12, 20
    L = 5.0
    normal = np.eye(dim)[-1:] if walls else None
    b = TrajectoryBuilder(
        rng.uniform(0.2, 0.4, n),
        rng.uniform(1.0, 2.0, n),
        dim=dim,
        cell=np.eye(dim) * L,
        periodic=[True] * dim if sheared else [True] * (dim - 1) + [False],
        wall_normal=normal,
        origin=np.full(dim, -0.5) if sheared else None,
        attrs={"seed": seed},
    )
    nrot = 1 if dim == 2 else 3
    for k in range(frames):
        ci = rng.integers(0, n, c)
        cj = (ci + 1 + rng.integers(0, n - 1, c)) % n
        if walls:
            cj[:3] = -1
        cell = np.eye(dim) * L
        if sheared:
            cell[0, 1] = 0.625 * k
            if dim == 3:
                cell[0, 2], cell[1, 2] = -0.25 * k, 0.5
        b.add_frame(
            0.1 * k,
            rng.uniform(0, L, (n, dim)),
            rng.normal(size=(n, dim)),
            rng.normal(size=(n, nrot)),
            contact_i=ci,
            contact_j=cj,
            contact_force=rng.normal(size=(c, dim)),
            wall_position=np.zeros((1, dim)) if walls else None,
            wall_force=rng.normal(size=(1, dim)) if walls else None,
            cell=cell,
            cell_velocity_gradient=np.eye(dim, k=1) * 0.5 if sheared else None,
        )
    return b.to_dataset()


def strip(ds):
    ds = ds.copy()
    ds.attrs = {}
    return ds


@pytest.mark.parametrize("dim", [2, 3])
def test_netcdf_round_trip_identical(tmp_path, dim):
    ds = synthetic(dim)
    path = write_trajectory(ds, tmp_path / "t.nc")
    back = read_trajectory(path).load()
    xr.testing.assert_identical(back, ds)
    assert back["contact_count"].attrs["sample_dimension"] == "contact"
    f1 = get_frame(back, 1)
    k0 = int(ds["contact_count"][0])
    np.testing.assert_array_equal(
        f1.contact_force, ds["contact_force"].values[k0 : k0 + f1.n_contacts]
    )


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("sheared", [False, True])
def test_lammps_dump_round_trip_unchanged(tmp_path, dim, sheared):
    ds = synthetic(dim, sheared=sheared, walls=not sheared)
    if sheared:
        assert ds["cell"].values[-1, 0, 1] != 0 and ds["cell_origin"].values[0] == -0.5
    write_lammps_dump(ds, tmp_path / "a.dump", tmp_path / "c.dump")
    # a dump does not record the box's velocity gradient: it is given back explicitly
    grad = ds["velocity_gradient"].values if sheared else None
    back = read_lammps_dump(
        tmp_path / "a.dump", tmp_path / "c.dump", dim=dim, velocity_gradient=grad
    )
    keep = [v for v in ds.variables if v != "species"]
    xr.testing.assert_identical(strip(back[keep]), strip(ds[keep]))


def test_validation_names_the_variable():
    ds = synthetic()
    bad = ds.copy()
    bad["contact_count"] = bad["contact_count"] + 1
    with pytest.raises(TrajectoryError, match="contact_count"):
        validate_trajectory(bad)
    with pytest.raises(TrajectoryError, match="radius"):
        TrajectoryBuilder([-1.0], [1.0], dim=2, cell=np.eye(2), periodic=[1, 1])
    b = TrajectoryBuilder([1.0, 1.0], [1.0, 1.0], dim=2, cell=np.eye(2) * 9, periodic=[1, 1])
    with pytest.raises(TrajectoryError, match="contact_j"):
        b.add_frame(0.0, np.zeros((2, 2)), contact_i=[0], contact_j=[5])


def test_malformed_dump_names_the_line(tmp_path):
    ds = synthetic(3, frames=1)
    write_lammps_dump(ds, tmp_path / "a.dump", tmp_path / "c.dump")
    lines = (tmp_path / "a.dump").read_text().splitlines()
    lines[12] = " ".join(lines[12].split()[:-2])  # drop two columns of the 4th atom
    (tmp_path / "bad.dump").write_text("\n".join(lines) + "\n")
    with pytest.raises(DumpFormatError, match=r"bad\.dump:13: data row: expected 14 columns"):
        read_lammps_dump(tmp_path / "bad.dump")


# No damping: LAMMPS evaluates pair/local forces at dump time with end-of-step velocities,
# while its virial used the mid-step ones, so velocity-dependent forces would differ by O(dt).
LAMMPS_PACKING = """
units si
atom_style sphere
boundary p p p
comm_modify vel yes
region box block 0 0.01 0 0.01 0 0.01
create_box 1 box
create_atoms 1 random 250 12345 NULL
set type 1 diameter 0.0018 density 2500
velocity all create 1e15 4321 loop geom
pair_style gran/hooke 1000.0 NULL 0.0 NULL 0.5 1
pair_coeff * *
timestep 1e-6
fix 1 all nve/sphere
compute pl all pair/local fx fy fz
compute pp all property/local patom1 patom2
compute pv all pressure NULL virial
thermo_style custom step c_pv[1] c_pv[2] c_pv[3] c_pv[4] c_pv[5] c_pv[6]
thermo_modify format float %.17g
thermo 100
dump a all custom 100 atoms.dump id type x y z vx vy vz omegax omegay omegaz radius mass
dump_modify a format float %.17g
dump l all local 100 pairs.dump c_pp[1] c_pp[2] c_pl[1] c_pl[2] c_pl[3]
dump_modify l format float %.17g
run 200
"""


@pytest.mark.peer
@pytest.mark.skipif(find_lammps() is None, reason="LAMMPS (lmp) not installed")
def test_lammps_packing_stress_matches_lammps_pressure_tensor(tmp_path):
    run_lammps(LAMMPS_PACKING, tmp_path)
    ds = read_lammps_dump(
        tmp_path / "atoms.dump",
        tmp_path / "pairs.dump",
        dt=1e-6,
        local_columns={
            "i": "c_pp[1]",
            "j": "c_pp[2]",
            "fx": "c_pl[1]",
            "fy": "c_pl[2]",
            "fz": "c_pl[3]",
        },
    )
    log = (tmp_path / "log.lammps").read_text().splitlines()
    start = next(k for k, line in enumerate(log) if line.split()[:1] == ["Step"])
    rows = {}
    for line in log[start + 1 :]:
        parts = line.split()
        if len(parts) != 7 or not parts[0].isdigit():
            break
        rows[int(parts[0])] = np.array([float(p) for p in parts[1:]])
    assert set(rows) == {0, 100, 200}
    for k in range(ds.sizes["frame"]):
        frame = get_frame(ds, k)
        assert frame.n_contacts > 100
        # every pair once: no duplicated (i, j)
        key = np.sort(np.stack([frame.contact_i, frame.contact_j], 1), axis=1)
        assert len(np.unique(key, axis=0)) == frame.n_contacts
        sig = volume_average(frame)["contact_stress"].values  # compression positive
        pxx, pyy, pzz, pxy, pxz, pyz = rows[round(frame.time / 1e-6)]
        lam = np.array([[pxx, pxy, pxz], [pxy, pyy, pyz], [pxz, pyz, pzz]])
        np.testing.assert_allclose(sig, lam, rtol=1e-8, atol=1e-8 * np.abs(lam).max())
