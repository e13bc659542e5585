"""Our DEM's simple shear through micromacro: a tilted, deforming periodic cell whose file
stores peculiar velocities, a cell origin and the cell's velocity gradient."""

import numpy as np
import pytest

from micromacro.averages import volume_average
from micromacro.cg import Grid, coarse_grain, integrate
from micromacro.trajectory import get_frame, read_trajectory, triangular_basis

dem = pytest.importorskip("dem")


def test_dem_simple_shear_fields_match_the_dem_virial(tmp_path):
    from dem_helpers import lattice_packing, periodic_scene

    from dem.simulation import Simulation

    rng = np.random.default_rng(2)
    r, x, v, box = lattice_packing(2, (6, 4), rng, overlap=5e-3, speed=0.01)
    sim = Simulation(periodic_scene(r, x, v, box, e=0.5))
    grad = np.zeros((2, 2))
    grad[0, 1] = 30.0  # u_x = 30 y (1/s)
    sim.set_velocity_gradient(grad)
    path = tmp_path / "shear.nc"
    sim.run(600, output=path, every=300)
    with read_trajectory(path) as ds:
        fr = get_frame(ds, -1)
        dem_stress = ds["stress"].isel(frame=-1).values
        peculiar = ds["velocity"].isel(frame=-1).values
    assert fr.cell[0, 1] != 0.0, "the cell did not tilt"
    np.testing.assert_array_equal(fr.cell_velocity_gradient, grad)
    vol = fr.cell_volume
    # full velocities: peculiar + the cell's affine flow
    np.testing.assert_allclose(
        fr.velocity, peculiar + (fr.position - fr.origin) @ grad.T, rtol=1e-14, atol=1e-14
    )
    avg = volume_average(fr)
    m = fr.mass
    mean = (m[:, None] * peculiar).sum(0) / m.sum()
    # the DEM's kinetic part is about the cell flow (not the mean): add the mean's share
    kin_dem = avg["kinetic_stress"].values + m.sum() * np.outer(mean, mean) / vol
    scale = np.abs(dem_stress).max()
    np.testing.assert_allclose(
        avg["contact_stress"].values + kin_dem, dem_stress, rtol=0, atol=1e-10 * scale
    )
    # CG on the tilted cell's box (a fundamental domain): the integral of the contact stress
    # is the DEM's contact virial (spectral quadrature of a periodic field)
    w = 1.2 * 2 * r.mean()
    ds = coarse_grain(fr, Grid.for_cell(fr, 32), "gaussian", w, cutoff=8.6 * w)
    np.testing.assert_allclose(
        integrate(ds, "contact_stress") / vol, avg["contact_stress"].values,
        rtol=0, atol=1e-9 * scale,
    )  # fmt: skip
    # the DEM stores its sheared cell in a non-triangular basis (its tilt remap also takes the
    # tilted y vector off x): the box of the triangular basis still covers the lattice once
    tri = triangular_basis(fr.cell, fr.periodic)
    assert tri[1, 0] == 0.0 and abs(np.linalg.det(tri)) == pytest.approx(vol, rel=1e-12)
    assert integrate(ds, "density") == pytest.approx(m.sum(), rel=1e-12)
