"""The linear split bottom (issue 14, scene 2): the continuum's Cartesian cell and the DEM
scene of benchmarks/scene_validation.py at toy size.

Continuum: the periodic two-split cell solved on one band (``-L_x/4 <= x <= L_x/4``) on a
mesh mirror-symmetric about the split; the problem is odd about the split, so the discrete
solution is odd to round-off and the fitted band centre is on the split (exact identities,
not tolerances of the model).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from test_continuum_flow import CARD, D  # glass beads as fitted by Henann & Kamrin (2013)

from continuum.flow import solve


def linear(model, H, V=0.01, nr=32, nz=10):
    cfg = {
        "problem": {
            "type": "split_bottom",
            "geometry": "linear",
            "fill_height": H,
            "width": 12 * H,
            "velocity": V,
        },
        "model": {"name": model},
        "mesh": {"nr": nr, "nz": nz},
        "solver": {"ill_posed": "flag"},
    }
    return solve(cfg, CARD)


@pytest.mark.parametrize("model", ["local", "nonlocal"])
def test_linear_split_bottom_is_odd_about_the_split(model):
    """v_y(-x, z) = -v_y(x, z) to round-off, the band centre on the split, the bottom at
    +-V/2 and the sides (x = +-L_x/4, the symmetry lines of the periodic cell) moving with
    their bottom half at the surface within 1 % of V (the band is narrow there)."""
    V, H = 0.01, 10 * D
    ds = linear(model, H, V)
    x, z, u = ds["x"].values, ds["z"].values, ds["velocity"].values
    dist, j = cKDTree(np.c_[x, z]).query(np.c_[-x, z])
    assert dist.max() < 1e-12 * H  # the mesh is mirror-symmetric
    assert np.max(np.abs(u + u[j])) < 1e-10 * V
    assert abs(ds.attrs["band_centre_m"]) < 1e-6 * H  # the erf fit's own tolerance
    bottom = z < 1e-12
    assert np.allclose(u[bottom & (x > 0)], 0.5 * V)
    assert np.allclose(u[bottom & (x < 0)], -0.5 * V)
    side = (np.abs(x - 3 * H) < 1e-12) & (z > H - 1e-12)
    assert abs(u[side][0] - 0.5 * V) < 0.01 * V
    assert ds.attrs["geometry"] == "linear"
    assert 0 < ds.attrs["band_width_m"] < 3 * H


def test_linear_split_bottom_nonlocal_band_widens_with_depth():
    """The nonlocal band at the surface widens with the filling height (regression guard on
    the direction only: W(2H) > 1.3 W(H); the exponent is the benchmark's)."""
    w = [linear("nonlocal", h * D).attrs["band_width_m"] for h in (5, 10)]
    assert w[1] > 1.3 * w[0]


@pytest.mark.parametrize(
    "geometry, key, value",
    [("linear", "split_radius", 0.05), ("axisymmetric", "width", 0.1)],
)
def test_keys_of_the_other_geometry_are_refused(geometry, key, value):
    from continuum.flow import ConfigError

    cfg = {"problem": {"type": "split_bottom", "geometry": geometry, key: value}}
    with pytest.raises(ConfigError, match=f"problem.{key}"):
        solve(cfg, CARD)


# ------------------------------------------------------------------------------ DEM
# The DEM cell at toy size: 12 x 4 mean diameters, H = 5 d (254 spheres on 48 fixed ones),
# 3 windows of 5 sqrt(d/g) (no steady-state wait: the band is not developed at this
# size and time, so nothing about its width is asserted), then one window coarse-grained.
# Kernel: the 3D walled frictional gravity bed with rolling resistance and energy tracking
# of tests/test_dem_input.py and tests/test_dem_conservation.py.
DEM_TOY = dict(window=5.0, min_windows=3, max_windows=3, block=1, tol=0.0, average=1, samples=5)


@pytest.fixture(scope="module")
def dem():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import scene_validation as sv

    return sv.run_split_bottom(12, 4, 5.0, 0, DEM_TOY)


def test_dem_grains_on_the_base_follow_their_half(dem):
    """At the first layer above the base's crests (z = d/2), in the middle of each half
    (x = L_x/4 and 3 L_x/4, a quarter cell from both splits), the coarse-grained v_y has
    the sign of that half's base and is above 0.2 V/2: the grains in the base's pockets
    are carried along. (Below 1.5 V/2: a five-frame average of a settling layer fluctuates;
    measured 1.18 V/2 at one place, a regression guard.)"""
    x, z, vy, V = dem["x"], dem["z"], dem["vy"], dem["velocity"]
    d, Lx = dem["mean_diameter"], dem["period"][0]
    k = np.argmin(np.abs(z - 0.5 * d))
    for xq, sign in ((0.25 * Lx, 1.0), (0.75 * Lx, -1.0)):
        v = sign * vy[np.argmin(np.abs(x - xq)), k] / (0.5 * V)
        assert 0.2 < v < 1.5, (xq, v)


def test_dem_surface_velocity_is_bounded_and_odd(dem):
    """At the surface |v_y| <= V/2 (+ 0.1 V: the layer does not outrun the bottom) and the
    mean over the period within 0.05 V of 0 (the two halves are mirror images)."""
    V, u = dem["velocity"], dem["surface_velocity"]
    assert np.nanmax(np.abs(u)) < 0.6 * V  # the layer's surface, z = h - d/2
    assert abs(np.mean(u)) < 0.05 * V


@pytest.mark.parametrize(
    "width, length, height, name",
    [(11, 4, 5.0, "width"), (12, 1, 5.0, "length"), (12, 4, 0.5, "height")],
)
def test_bad_cell_is_refused_by_name(width, length, height, name):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import scene_validation as sv

    with pytest.raises(ValueError, match=name):
        sv.split_bottom_scene(width, length, height, 0)
