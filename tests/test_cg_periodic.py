"""Periodic images of orthorhombic and sheared (tilted, Lees-Edwards) cells.

Oracles: the fields of a periodic frame equal those of its explicit replicas (images
x + H n moving with v + L H n, contacts carried along) to round-off; an affine simple shear
gives the imposed velocity gradient everywhere, at the boundary too; the stress of a lattice
in a tilted cell is the volume-averaged virial; the mean velocity gradient of an affine field
is exact; 1 and 2 threads give bit-identical fields.
"""

import itertools

import numba as nb
import numpy as np
import pytest

from micromacro.averages import volume_average
from micromacro.cg import CoarseGrainer, Grid, coarse_grain, integrate
from micromacro.trajectory import TrajectoryBuilder, get_frame, triangular_basis


def tilted_cell(dim, L=6.0):
    """Upper-triangular cell (LAMMPS/DEM convention) with xy (and xz, yz) tilt."""
    h = np.eye(dim) * L
    h[0, 1] = 0.35 * L
    if dim == 3:
        h[0, 2], h[1, 2] = -0.2 * L, 0.15 * L
    return h


def shear_gradient(dim, rate=0.4):
    grad = np.zeros((dim, dim))
    grad[0, 1] = rate  # u_x = rate * y
    return grad


def random_frame(dim, cell, grad, n=30, seed=7, reach=0.3):
    """Random particles in the cell (origin off zero), random peculiar velocities on top of
    the affine flow, near-neighbour contacts with random forces (minimum-image branches)."""
    rng = np.random.default_rng(seed)
    origin = np.array([0.3, -0.2, 0.1][:dim])
    s = rng.uniform(0, 1, (n, dim))
    pos = origin + s @ cell.T
    vel = rng.normal(size=(n, dim)) + (pos - origin) @ grad.T
    nrot = 1 if dim == 2 else 3
    b = TrajectoryBuilder(
        rng.uniform(0.3, 0.5, n), rng.uniform(1, 2, n), dim=dim, cell=cell, periodic=[1] * dim,
        origin=origin,
    )  # fmt: skip
    ci, cj = np.triu_indices(n, 1)
    probe = b.add_frame(0.0, pos, contact_i=ci, contact_j=cj)
    near = np.linalg.norm(probe.contact_branch, axis=1) < reach * cell[-1, -1]
    b.frames.clear()
    ci, cj = ci[near], cj[near]
    assert ci.size > n // 2
    return b.add_frame(
        0.0, pos, vel, rng.normal(size=(n, nrot)), contact_i=ci, contact_j=cj,
        contact_force=rng.normal(size=(ci.size, dim)), cell_velocity_gradient=grad,
    )  # fmt: skip


def replicate(frame, k=2):
    """The periodic frame as one non-periodic frame of explicit images n in [-k, k]^d."""
    d, n = frame.dim, frame.n_particles
    h, grad = frame.cell, frame.cell_velocity_gradient
    ns = np.array(list(itertools.product(range(-k, k + 1), repeat=d)))
    index = {tuple(v): a for a, v in enumerate(ns)}
    shift = ns @ h.T
    pos = (frame.position[None] + shift[:, None]).reshape(-1, d)
    vel = (frame.velocity[None] + (shift @ grad.T)[:, None]).reshape(-1, d)
    omega = np.tile(frame.angular_velocity, (len(ns), 1))
    inv = np.linalg.inv(h)
    ci, cj, f, br = [], [], [], []
    for a, nv in enumerate(ns):
        for c in range(frame.n_contacts):
            i, j, lv = frame.contact_i[c], frame.contact_j[c], frame.contact_branch[c]
            nj = nv + np.round(inv @ (frame.position[i] + lv - frame.position[j])).astype(int)
            b = index.get(tuple(nj))
            if b is None:
                continue  # an image of j outside the replicas: far from the grid
            ci.append(a * n + i), cj.append(b * n + j), f.append(frame.contact_force[c])
            br.append(lv)
    big = np.eye(d) * 100.0
    b = TrajectoryBuilder(
        np.tile(frame.radius, len(ns)), np.tile(frame.mass, len(ns)), dim=d, cell=big,
        periodic=[0] * d, origin=np.full(d, -50.0),
    )  # fmt: skip
    return b.add_frame(
        0.0, pos, vel, omega, contact_i=ci, contact_j=cj, contact_force=f, contact_branch=br
    )


FIELDS = ["density", "momentum", "velocity_gradient", "kinetic_stress", "contact_stress",
          "fabric", "coordination_number", "spin_density", "volume_fraction"]  # fmt: skip


@pytest.mark.parametrize(
    "dim,kernel,n",
    [(2, "lucy", 12), (2, "gaussian", 12), (3, "lucy", 5)],
)
def test_periodic_images_equal_explicit_replicas(dim, kernel, n):
    """A sheared periodic cell, deforming with u = L x: every field on the grid (boundary
    layer included) equals that of the explicit images, to round-off."""
    cell, grad = tilted_cell(dim), shear_gradient(dim)
    frame = random_frame(dim, cell, grad)
    grid = Grid.for_cell(frame, n)
    w = 0.9 if kernel == "lucy" else 0.6  # cutoffs 1.8 and 1.8 m, cell 6 m
    per = coarse_grain(frame, grid, kernel, w)
    rep = coarse_grain(replicate(frame), grid, kernel, w)
    for name in FIELDS:
        a, b = per[name].values, rep[name].values
        assert np.array_equal(np.isnan(a), np.isnan(b)), name
        tol = 1e-11 * np.nanmax(np.abs(b))
        np.testing.assert_allclose(a, b, rtol=0, atol=tol, err_msg=name)
    # the images matter: the same particles without the periodic images differ
    alone = frame.periodic.copy()
    frame.periodic = np.zeros(dim, bool)
    iso = coarse_grain(frame, grid, kernel, w)
    frame.periodic = alone
    assert (
        np.abs(iso["density"].values - per["density"].values).max()
        > 0.1 * per["density"].values.max()
    )


def test_wide_kernel_sums_all_images():
    """A cutoff above half the period sums several images of each particle: the integral of
    the density over the cell is still the total mass (spectral midpoint rule)."""
    cell = tilted_cell(2, L=4.0)
    frame = random_frame(2, cell, np.zeros((2, 2)), n=20)
    w = 1.5  # cutoff 8.6 w ~ 13 m: three periods
    ds = coarse_grain(frame, Grid.for_cell(frame, 24), "gaussian", w, cutoff=8.6 * w)
    assert integrate(ds, "density") == pytest.approx(frame.mass.sum(), rel=1e-12)
    rep = coarse_grain(replicate(frame, k=4), Grid.for_cell(frame, 24), "gaussian", w,
                       cutoff=8.6 * w)  # fmt: skip
    np.testing.assert_allclose(ds["density"].values, rep["density"].values, rtol=1e-12)


def sheared_lattice(dim, m=6, a=1.0, tilt=0.37, rate=0.4, k=5.0, tangential=0.3):
    """Square (cubic) lattice sheared along x, in a periodic cell of m x m (x m) sites whose
    tilt keeps it a Bravais lattice; velocities the affine simple shear u_x = rate*(y - o_y);
    nearest-neighbour contacts with repulsive normal and a tangential force part."""
    basis = np.eye(dim) * a
    basis[0, 1] = tilt * a  # second lattice vector leans along x
    cell = basis * m
    grad = shear_gradient(dim, rate)
    origin = np.full(dim, 0.25)
    idx = np.array(list(itertools.product(range(m), repeat=dim)))
    pos = origin + (idx + 0.3) @ basis.T
    # (wrapping into the cell is the CG's job: these lie inside it already)
    vel = (pos - origin) @ grad.T + np.array([0.1, -0.2, 0.05][:dim])
    site = {tuple(v): p for p, v in enumerate(idx)}
    ci, cj, br = [], [], []
    for p, v in enumerate(idx):
        for ax in range(dim):
            nv = v.copy()
            nv[ax] = (nv[ax] + 1) % m
            ci.append(p), cj.append(site[tuple(nv)]), br.append(basis[:, ax])
    br = np.array(br)
    perp = np.zeros_like(br)
    perp[:, 0], perp[:, 1] = -br[:, 1], br[:, 0]
    force = -k * br + tangential * perp
    b = TrajectoryBuilder(
        np.full(len(pos), 0.45 * a), np.ones(len(pos)), dim=dim, cell=cell,
        periodic=[1] * dim, origin=origin,
    )  # fmt: skip
    frame = b.add_frame(
        0.0, pos, vel, contact_i=ci, contact_j=cj, contact_force=force, contact_branch=br,
        cell_velocity_gradient=grad,
    )  # fmt: skip
    return frame, grad


@pytest.mark.parametrize("dim", [2, 3])
def test_affine_shear_in_tilted_cell_gives_imposed_gradient_everywhere(dim):
    """u_x = gammadot y in a tilted periodic cell: the CG velocity gradient is the imposed
    one at every grid point, the first and last rows (within a kernel width of the sheared
    boundary) included. A smooth Gaussian (cutoff 7w, w = lattice spacing) makes the lattice
    discreteness error (~exp(-2 pi^2)) and the truncation error (~exp(-24.5)) small."""
    m = 6 if dim == 2 else 4
    frame, grad = sheared_lattice(dim, m=m)
    grid = Grid.for_cell(frame, 12 if dim == 2 else 5)
    ds = coarse_grain(frame, grid, "gaussian", 1.0, cutoff=7.0)
    lg = ds["velocity_gradient"].values.reshape(-1, dim, dim)
    err = np.abs(lg - grad).max() / grad[0, 1]
    assert err < 1e-6, err  # measured 2e-7 (2D), the lattice term w^2 G^2 exp(-G^2 w^2 / 2)
    # the grid reaches the boundary: points within w of it were checked
    y = ds["y"].values
    assert y.min() - frame.origin[1] < 1.0 and frame.origin[1] + frame.cell[1, 1] - y.max() < 1.0
    # the oracle can fail: images that ignore the velocity jump L H n across the boundary
    frame.cell_velocity_gradient = np.zeros((dim, dim))
    bad = coarse_grain(frame, grid, "gaussian", 1.0, cutoff=7.0)["velocity_gradient"].values
    assert np.abs(bad.reshape(-1, dim, dim) - grad).max() > 0.5 * grad[0, 1]


@pytest.mark.parametrize("dim", [2, 3])
def test_stress_of_lattice_in_tilted_cell_is_volume_averaged_virial(dim):
    frame, _ = sheared_lattice(dim, m=6 if dim == 2 else 4)
    avg = volume_average(frame)
    virial = -np.einsum("ca,cb->ab", frame.contact_force, frame.contact_branch)
    virial /= frame.cell_volume
    np.testing.assert_allclose(avg["contact_stress"].values, virial, rtol=1e-12)
    assert abs(virial[0, 1] - virial[1, 0]) > 0.01 * abs(virial[0, 0])  # not symmetric
    ds = coarse_grain(frame, Grid.for_cell(frame, 12 if dim == 2 else 5), "gaussian", 1.0,
                      cutoff=6.0)  # fmt: skip
    sc = ds["contact_stress"].values.reshape(-1, dim, dim)
    np.testing.assert_allclose(sc, np.broadcast_to(virial, sc.shape), atol=1e-6 * abs(virial).max())
    # and the integral over the box, a fundamental domain of the sheared lattice
    np.testing.assert_allclose(
        integrate(ds, "contact_stress") / frame.cell_volume, virial,
        atol=1e-9 * abs(virial).max(),
    )  # fmt: skip


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("tilted", [False, True])
def test_mean_velocity_gradient_of_affine_field_is_exact(dim, tilted):
    """volume_average: the velocity gradient of u = L (x - o) + u0 in a periodic cell,
    stored as our DEM stores it (peculiar velocities + the cell's L), is L to round-off."""
    rng = np.random.default_rng(3 + dim)
    cell = tilted_cell(dim) if tilted else np.eye(dim) * 6.0
    grad = rng.normal(size=(dim, dim))
    frame = random_frame(dim, cell, grad, n=40)
    frame.velocity = (frame.position - frame.origin) @ grad.T + 0.3
    b = TrajectoryBuilder(frame.radius, frame.mass, dim=dim, cell=cell, periodic=[1] * dim,
                          origin=frame.origin)  # fmt: skip
    b.add_frame(0.0, frame.position, frame.velocity - (frame.position - frame.origin) @ grad.T,
                cell_velocity_gradient=grad)  # fmt: skip
    ds = b.to_dataset()
    ds["velocity"].attrs["long_name"] = "particle velocity (peculiar: relative to the cell flow)"
    back = get_frame(ds, 0)
    np.testing.assert_allclose(back.velocity, frame.velocity, atol=1e-13)
    avg = volume_average(back)
    np.testing.assert_allclose(avg["velocity_gradient"].values, grad, atol=1e-12)
    np.testing.assert_allclose(avg["cell_velocity_gradient"].values, grad, atol=0)
    # particles wrapped across the sheared boundary keep the field exact: shift a few by a
    # lattice vector, their velocities by the jump L H n (what a Lees-Edwards code does)
    nvec = np.zeros((frame.n_particles, dim))
    nvec[:10, -1] = 1.0
    back.position = back.position + nvec @ cell.T
    back.velocity = back.velocity + nvec @ cell.T @ grad.T
    pos, vel = back.wrapped()
    np.testing.assert_allclose(pos, frame.position, atol=1e-12)
    np.testing.assert_allclose(vel, frame.velocity, atol=1e-12)
    avg = volume_average(back)
    np.testing.assert_allclose(avg["velocity_gradient"].values, grad, atol=1e-12)


def test_threads_give_bit_identical_fields():
    """The slab colouring sums every grid point in the same order on 1 and 2 threads."""
    if nb.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs 2 Numba threads")
    cell = np.eye(3) * 12.0
    frame = random_frame(3, cell, np.zeros((3, 3)), n=600, reach=0.08)
    grid = Grid.for_cell(frame, 16)
    one = CoarseGrainer(grid, "lucy", 1.0, threads=1).compute(frame).fields
    two = CoarseGrainer(grid, "lucy", 1.0, threads=2).compute(frame).fields
    for name in ("density", "velocity_gradient", "contact_stress", "fabric"):
        np.testing.assert_array_equal(one[name].values, two[name].values, err_msg=name)


@pytest.mark.parametrize("dim", [2, 3])
def test_any_basis_of_a_sheared_lattice_gives_the_same_fields(dim):
    """A cell stored in another basis of its lattice (as our DEM's tilt remap leaves it):
    triangular_basis recovers the LAMMPS-style basis, and the fields are unchanged."""
    cell, grad = tilted_cell(dim), shear_gradient(dim)
    frame = random_frame(dim, cell, grad)
    u = np.eye(dim, dtype=int)
    u[1, 0] = -1  # x vector minus the tilted y vector: not triangular any more
    if dim == 3:
        u[2, 1] = 1
    other = cell @ u
    assert np.any(np.tril(other, -1) != 0) and round(abs(np.linalg.det(u))) == 1
    tri = triangular_basis(other, [True] * dim)
    np.testing.assert_allclose(np.diag(tri), np.diag(cell), rtol=1e-12)
    grid = Grid.for_cell(frame, 8)
    ref = coarse_grain(frame, grid, "lucy", 0.9)
    frame.cell = other
    np.testing.assert_allclose(Grid.for_cell(frame, 8).axes[0], grid.axes[0], rtol=1e-12)
    again = coarse_grain(frame, grid, "lucy", 0.9)
    for name in FIELDS:
        np.testing.assert_allclose(again[name].values, ref[name].values, rtol=1e-10,
                                   atol=1e-12, err_msg=name)  # fmt: skip


def test_line_and_plane_grids_are_the_full_grid_restricted():
    """Grid.line and Grid.plane evaluate the same fields as the full grid at those points
    (in a sheared periodic cell, images included)."""
    cell, grad = tilted_cell(3), shear_gradient(3)
    frame = random_frame(3, cell, grad)
    full = Grid.for_cell(frame, 6)
    ax = full.axes
    ref = coarse_grain(frame, full, "lucy", 0.9)
    line = coarse_grain(frame, Grid.line(1, ax[1], [ax[0][2], 0.0, ax[2][4]]), "lucy", 0.9)
    plane = coarse_grain(frame, Grid.plane(2, ax[0], ax[1], ax[2][0]), "lucy", 0.9)
    for name in ("density", "contact_stress", "velocity_gradient"):
        a = ref[name].values
        np.testing.assert_allclose(line[name].values[0, :, 0], a[2, :, 4], rtol=1e-12,
                                   atol=1e-14, err_msg=name)  # fmt: skip
        np.testing.assert_allclose(plane[name].values[:, :, 0], a[:, :, 0], rtol=1e-12,
                                   atol=1e-14, err_msg=name)  # fmt: skip


def test_sheared_lammps_dump_through_the_cli(tmp_path):
    """The LAMMPS path: a sheared box written as a triclinic dump, read by `micromacro cg`
    with the box's velocity gradient (which a dump does not record): the imposed gradient
    everywhere; without it the images across the sheared boundary move wrongly."""
    import json

    import xarray as xr

    from micromacro.app.cg_cli import main
    from micromacro.readers import write_lammps_dump

    b_frame, grad = sheared_lattice(2, m=6)
    b = TrajectoryBuilder(b_frame.radius, b_frame.mass, dim=2, cell=b_frame.cell,
                          periodic=[1, 1], origin=b_frame.origin)  # fmt: skip
    b.add_frame(0.0, b_frame.position, b_frame.velocity, contact_i=b_frame.contact_i,
                contact_j=b_frame.contact_j, contact_force=b_frame.contact_force,
                contact_branch=b_frame.contact_branch)  # fmt: skip
    atoms, local = tmp_path / "a.dump", tmp_path / "c.dump"
    write_lammps_dump(b.to_dataset(), atoms, local)
    args = [str(atoms), "--local", str(local), "--dim", "2", "--kernel", "gaussian",
            "--width", "1.0", "--cutoff", "7.0", "--grid", "12", "--no-progress"]  # fmt: skip
    ok, bad = tmp_path / "ok.nc", tmp_path / "bad.nc"
    assert main(args + ["-o", str(ok), "--velocity-gradient", json.dumps(grad.tolist())]) == 0
    assert main(args + ["-o", str(bad)]) == 0
    lg = xr.open_dataset(ok)["velocity_gradient"].values.reshape(-1, 2, 2)
    assert np.abs(lg - grad).max() < 1e-6 * grad[0, 1]
    lb = xr.open_dataset(bad)["velocity_gradient"].values.reshape(-1, 2, 2)
    assert np.abs(lb - grad).max() > 0.5 * grad[0, 1]
    assert main(args + ["-o", str(ok), "--velocity-gradient", "[[0, 1]]"]) == 2


def test_region_average_in_a_sheared_cell_finds_its_particles():
    """Regions are boxes in [o, o + diag]: in a tilted cell part of that box lies outside the
    tilted cell, where the particles' images are; they are found (counted by brute force)."""
    cell, grad = tilted_cell(2), shear_gradient(2)
    frame = random_frame(2, cell, grad, n=200, reach=0.05)
    lo, hi = frame.origin, frame.origin + np.diag(cell)
    whole = volume_average(frame, region=(lo, hi))
    ref = volume_average(frame)
    assert whole["density"].item() == pytest.approx(ref["density"].item(), rel=1e-12)
    # the corner outside the tilted cell (x small, y large)
    rlo, rhi = lo + [0.0, 3.0], lo + [2.0, 6.0]
    shifts = np.array([[i, j] for i in range(-2, 3) for j in range(-2, 3)]) @ cell.T
    img = frame.position[None] + shifts[:, None]
    count = np.all((img >= rlo) & (img < rhi), axis=2).sum()
    assert count > 0
    avg = volume_average(frame, region=(rlo, rhi))
    inside = np.all((img >= rlo) & (img < rhi), axis=2).any(0)
    assert avg["density"].item() == pytest.approx(frame.mass[inside].sum() / 6.0, rel=1e-12)
