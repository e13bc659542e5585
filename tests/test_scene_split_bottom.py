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

from constitutive.card import MaterialCard, Parameter
from continuum.flow import solve

# glass beads as fitted by Henann & Kamrin (2013)
MU_S, B, I0, D, RHO = 0.3819, 0.9377, 0.279, 1.5e-3, 2450.0
CARD = MaterialCard(
    {
        "mu_s": Parameter(MU_S, model="mu(I)"),
        "mu_2": Parameter(MU_S + B * I0, model="mu(I)"),
        "I_0": Parameter(I0, model="mu(I)"),
        "particle_density": Parameter(RHO, units="kg m-3"),
        "solid_fraction": Parameter(0.6),
        "particle_diameter": Parameter(D, units="m"),
    },
    name="glass beads",
)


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
