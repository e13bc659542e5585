"""Readers: contract-1 round trips (netCDF and LAMMPS dumps) and a packing made by LAMMPS."""

import numpy as np
import pytest
import xarray as xr

from micromacro.app.peers.lammps import find_lammps, run_lammps
from micromacro.averages import volume_average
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
# gran/hooke (no history) with gamma_t = 0 has no tangential force despite xmu = 0.5: the
# packing is frictionless (pair/local fx fy fz of a granular style is the normal force only;
# the frictional case is tested with gran/hooke/history below).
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


def _scalar_force_dump(ds, src, dst, dist_scale=1.0):
    """Rewrite the local dump ``src`` of ``write_lammps_dump`` as LAMMPS's scalar form
    ``i j dist force`` (force = -f.n, positive repulsive, n the unit branch i -> j)."""
    out, lines, k = [], src.read_text().splitlines(), 0
    offsets = np.concatenate([[0], np.cumsum(ds["contact_count"].values)])
    while k < len(lines):
        line = lines[k]
        if line.startswith("ITEM: TIMESTEP"):
            frame = int(lines[k + 1])
        if line.startswith("ITEM: ENTRIES"):
            out.append("ITEM: ENTRIES i j dist force")
            sl = slice(offsets[frame], offsets[frame + 1])
            f = ds["contact_force"].values[sl]
            b = ds["contact_branch"].values[sl]
            dist = np.linalg.norm(b, axis=1)
            fn = -np.einsum("ci,ci->c", f, b) / dist
            for q, row in enumerate(lines[k + 1 : k + 1 + len(fn)]):
                i, j = row.split()[:2]
                out.append(f"{i} {j} {float(dist[q] * dist_scale)!r} {float(fn[q])!r}")
            k += 1 + len(fn)
            continue
        out.append(line)
        k += 1
    dst.write_text("\n".join(out) + "\n")


@pytest.mark.parametrize("dim", [2, 3])
def test_scalar_force_dump_gives_the_normal_force_vector(tmp_path, dim):
    """A local dump with the scalar pair force (``compute pair/local dist force``) is read as
    the force on i from j, ``-force * l / |l|``, with the branch l from the positions
    (minimum image): exactly the normal projection of the original force vectors."""
    ds = synthetic(dim, walls=False)
    write_lammps_dump(ds, tmp_path / "a.dump", tmp_path / "c.dump")
    _scalar_force_dump(ds, tmp_path / "c.dump", tmp_path / "s.dump")
    back = read_lammps_dump(tmp_path / "a.dump", tmp_path / "s.dump", dim=dim)
    b = ds["contact_branch"].values
    n = b / np.linalg.norm(b, axis=1)[:, None]
    fn = np.einsum("ci,ci->c", ds["contact_force"].values, n)[:, None] * n
    np.testing.assert_allclose(back["contact_force"].values, fn, rtol=0, atol=1e-14)
    np.testing.assert_allclose(back["contact_branch"].values, b, rtol=0, atol=1e-14)
    # a distance column that does not match the positions is refused, naming the contact
    _scalar_force_dump(ds, tmp_path / "c.dump", tmp_path / "w.dump", dist_scale=1.01)
    with pytest.raises(DumpFormatError, match=r"contact \d+-\d+: column 'dist'"):
        read_lammps_dump(tmp_path / "a.dump", tmp_path / "w.dump", dim=dim)


def test_missing_force_columns_advise_both_forms(tmp_path):
    ds = synthetic(3, walls=False, frames=1)
    write_lammps_dump(ds, tmp_path / "a.dump", tmp_path / "c.dump")
    text = (tmp_path / "c.dump").read_text().replace("i j fx fy fz", "i j g1 g2 g3")
    (tmp_path / "n.dump").write_text(text)
    with pytest.raises(DumpFormatError, match=r"map fx, fy\[, fz\].*map force to the column"):
        read_lammps_dump(tmp_path / "a.dump", tmp_path / "n.dump")


# gran/hooke/history without damping (see above). Frictionless with xmu = 0 (the Coulomb
# limit caps the shear force at 0), frictional with xmu = 0.5.
LAMMPS_FORMS = """
units si
atom_style sphere
boundary p p p
comm_modify vel yes
region box block 0 0.01 0 0.01 0 0.01
create_box 1 box
create_atoms 1 random 250 12345 NULL
set type 1 diameter 0.0018 density 2500
velocity all create 1e15 4321 loop geom
pair_style gran/hooke/history 1000.0 NULL 0.0 NULL {xmu} 1
pair_coeff * *
timestep 1e-6
fix 1 all nve/sphere
compute pl all pair/local fx fy fz dist force p1 p2 p3
compute pp all property/local patom1 patom2
compute pv all pressure NULL virial
thermo_style custom step c_pv[1] c_pv[2] c_pv[3] c_pv[4] c_pv[5] c_pv[6]
thermo_modify format float %.17g
thermo 100
dump a all custom 100 atoms.dump id type x y z vx vy vz omegax omegay omegaz radius mass
dump_modify a format float %.17g
dump l all local 100 pairs.dump c_pp[1] c_pp[2] c_pl[1] c_pl[2] c_pl[3] c_pl[4] c_pl[5] &
  c_pl[6] c_pl[7] c_pl[8]
dump_modify l format float %.17g
run 200
"""

PAIR = {"i": "c_pp[1]", "j": "c_pp[2]"}
VECTOR = {"fx": "c_pl[1]", "fy": "c_pl[2]", "fz": "c_pl[3]"}
SCALAR = {"dist": "c_pl[4]", "force": "c_pl[5]"}
SHEAR = {"ftx": "c_pl[6]", "fty": "c_pl[7]", "ftz": "c_pl[8]"}


def _lammps_virial(tmp_path):
    """LAMMPS's pressure tensor per timestep, as a (3, 3) array whose (a, b) entry is
    sum (x_i - x_j)_b f_a / V (LAMMPS's pxy = sum delx fy): our sigma_ab convention."""
    log = (tmp_path / "log.lammps").read_text().splitlines()
    start = next(k for k, line in enumerate(log) if line.split()[:1] == ["Step"])
    out = {}
    for line in log[start + 1 :]:
        parts = line.split()
        if len(parts) != 7 or not parts[0].isdigit():
            break
        pxx, pyy, pzz, pxy, pxz, pyz = (float(p) for p in parts[1:])
        out[int(parts[0])] = np.array([[pxx, 0, 0], [pxy, pyy, 0], [pxz, pyz, pzz]])
    return out


def _stresses(tmp_path, cols):
    ds = read_lammps_dump(
        tmp_path / "atoms.dump", tmp_path / "pairs.dump", dt=1e-6, local_columns=cols
    )
    return [volume_average(get_frame(ds, k))["contact_stress"].values for k in range(3)]


@pytest.mark.peer
@pytest.mark.skipif(find_lammps() is None, reason="LAMMPS (lmp) not installed")
def test_lammps_scalar_force_dump_frictionless(tmp_path):
    """Frictionless packing: the stress from ``pair/local dist force`` (scalar, read as
    -force * l/|l| with l from the atom dump, minimum image) equals the stress from
    ``pair/local fx fy fz`` and LAMMPS's own pressure tensor to round-off (all 9 entries:
    central forces give a symmetric stress)."""
    run_lammps(LAMMPS_FORMS.format(xmu=0.0), tmp_path)
    virial = _lammps_virial(tmp_path)
    scalar, vector = _stresses(tmp_path, PAIR | SCALAR), _stresses(tmp_path, PAIR | VECTOR)
    for k, step in enumerate((0, 100, 200)):
        lam = virial[step]
        lam = lam + np.tril(lam, -1).T
        tol = 1e-12 * np.abs(lam).max()
        np.testing.assert_allclose(scalar[k], vector[k], rtol=0, atol=tol)
        np.testing.assert_allclose(scalar[k], lam, rtol=0, atol=tol)


@pytest.mark.peer
@pytest.mark.skipif(find_lammps() is None, reason="LAMMPS (lmp) not installed")
def test_lammps_scalar_force_dump_frictional(tmp_path):
    """Frictional packing (mu = 0.5). LAMMPS's granular ``pair/local force`` and
    ``fx fy fz`` are both the normal force only, so (1) the scalar and the vector form give
    the same stress to round-off, (2) adding the shear force ``p1 p2 p3`` (``ftx fty ftz``)
    gives LAMMPS's pressure tensor to round-off (lower triangle: with tangential forces the
    contact stress is not symmetric, and LAMMPS reports sum delx fy as pxy), and (3) the
    normal-only stress still has LAMMPS's mean pressure exactly, since a tangential force
    is perpendicular to the branch (tr(f_t x l) = 0), but misses the deviatoric part of the
    shear forces (which is what the scalar dump cannot hold)."""
    run_lammps(LAMMPS_FORMS.format(xmu=0.5), tmp_path)
    virial = _lammps_virial(tmp_path)
    scalar, vector = _stresses(tmp_path, PAIR | SCALAR), _stresses(tmp_path, PAIR | VECTOR)
    full = _stresses(tmp_path, PAIR | SCALAR | SHEAR)
    low = np.tril(np.ones((3, 3), bool))
    for k, step in enumerate((0, 100, 200)):
        lam = virial[step]
        tol = 1e-12 * np.abs(lam).max()
        np.testing.assert_allclose(scalar[k], vector[k], rtol=0, atol=tol)
        np.testing.assert_allclose(full[k][low], lam[low], rtol=0, atol=tol)
        assert np.trace(scalar[k]) == pytest.approx(np.trace(lam), rel=1e-12)
        if step > 0:  # shear forces have built up from the contacts' tangential history
            assert np.abs(scalar[k] - full[k]).max() > 1e-4 * np.abs(lam).max()
