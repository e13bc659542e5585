"""Parameter studies of continuum runs on the campaign layer (continuum.study)."""

import json
import math

import numpy as np
import pytest

from constitutive.card import MaterialCard, Parameter
from micromacro.app.campaign import Campaign, CampaignError, run_campaign

TASK = "continuum.study:solve_point"
PROBLEM = """
[problem]
type = "footing"
order = 2
h_edge = 0.2
h_far = 1.0
settlement = 0.08
"""


@pytest.fixture()
def files(tmp_path):
    card = MaterialCard(
        {
            "youngs_modulus": Parameter(1e7, units="Pa"),
            "poisson_ratio": Parameter(0.3),
            "cohesion": Parameter(10.0, units="kPa"),
            "friction_angle": Parameter(0.0, units="rad"),
            "dilatancy_angle": Parameter(0.0, units="rad"),
        },
        name="clay",
    )
    card.save(tmp_path / "clay.json")
    (tmp_path / "footing.toml").write_text(PROBLEM)
    return tmp_path


def _campaign(files, sweep, units=None):
    text = (
        "[campaign]\nname = 'study'\n"
        f"task = '{TASK}'\n[campaign.sweep]\n"
        + "".join(f'"{k}" = {json.dumps(v)}\n' for k, v in sweep.items())
        + "[protocol]\nproblem = 'footing.toml'\ncard = 'clay.json'\n"
    )
    if units:
        text += "[protocol.units]\n" + "".join(f'"{k}" = "{u}"\n' for k, u in units.items())
    path = files / "camp.toml"
    path.write_text(text)
    return Campaign.from_toml(path)


@pytest.fixture(scope="module")
def client():
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, processes=False, dashboard_address=None) as lc, Client(lc) as c:
        yield c


def test_study_runs_each_point_as_a_direct_solve_would(files, client, tmp_path_factory):
    camp = _campaign(files, {"card.friction_angle": [0.0, 20.0]}, {"card.friction_angle": "deg"})
    out = tmp_path_factory.mktemp("out")
    ds = run_campaign(camp, out, client=client, progress=False)
    assert (ds.run_status == "ok").all() and (ds.converged == 1).all()
    assert ds["limit_pressure"].attrs["units"] == "Pa"
    # the campaign passes the point unchanged: the same numbers as a direct solve, bit for bit
    from continuum.cli import load_config, run

    card = MaterialCard.load(files / "clay.json")
    cfg = load_config(files / "footing.toml")
    for phi_deg in (0.0, 20.0):
        c = card.with_parameters(friction_angle=Parameter(phi_deg, units="deg"))
        direct, _, ok = run(cfg, c, None)
        got = ds.sel({"card.friction_angle": phi_deg}).isel(seed=0)
        assert ok
        assert float(got.limit_pressure) == direct.attrs["limit_pressure"]
        n = direct.sizes["step"]
        assert np.array_equal(got.pressure.values[:n], direct.pressure.values)
        assert np.isnan(got.pressure.values[n:]).all()  # shorter runs padded with NaN
        # Prandtl: c N_c with N_c = 5.14 (phi = 0), 14.83 (phi = 20 deg); a coarse P2 mesh
        # stopped at 8 % settlement (regression guard, not a convergence claim)
        nc = 2 + math.pi if phi_deg == 0 else 14.835
        assert float(got.prandtl_pressure) == pytest.approx(1e4 * nc, rel=1e-3)
        assert float(got.limit_pressure) / float(got.prandtl_pressure) == pytest.approx(1, abs=0.15)


@pytest.mark.parametrize(
    "sweep, units, named",
    [
        ({"card.friction_angel": [0.1, 0.2]}, None, "did you mean 'card.friction_angle'"),
        ({"problem.widht": [1.0, 2.0]}, None, "widht"),
        ({"card.cohesion": [1.0, 2.0]}, {"card.cohesion": "furlongs"}, "furlongs"),
        ({"card.cohesion": [1.0, 2.0]}, {"card.cohesion": "deg"}, "deg"),
        ({"mesh_size": [1.0, 2.0]}, None, "mesh_size"),
        ({"card.friction_angle": [0.1, "steep"]}, None, "steep"),
    ],
)
def test_a_bad_point_is_refused_before_anything_starts(files, sweep, units, named):
    camp = _campaign(files, sweep, units)
    out = files / "out"
    with pytest.raises(CampaignError) as e:
        run_campaign(camp, out, client=object(), progress=False)  # never used
    assert named in str(e.value)
    assert not out.exists()  # nothing written, nothing submitted
