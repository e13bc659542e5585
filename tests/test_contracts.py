"""The one table of the file contracts (package ``contracts``) and its validator.

* The table's units in 2D and 3D follow from dimensional analysis (derived here from kg, m, s
  and Newton's law, independently of the table's strings), and the variables' quantities
  match their names.
* Every writer's output validates against the table in 2D and 3D, with the table's unit
  strings exactly: the DEM trajectory writer, the in-memory trajectory builder, the
  element-test recorder, the coarse-grainer; also after a round trip through netCDF.
* A file with a wrong unit value (another dimension's unit, a prefixed or non-SI unit) or
  wrong dims is refused, naming the variable, the unit found and the unit expected.
* Old 2D time series that labelled energies "J m-1" are read with a ContractWarning.
* docs/contracts.md holds the package's tables; the package imports nothing of ours, and
  the writers import it without breaking the import rules.
"""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from dem_helpers import frictional_bed

import contracts
from constitutive.synthetic import biaxial_campaign
from contracts import (
    FIELDS,
    QUANTITIES,
    TIMESERIES,
    TRAJECTORY,
    ContractError,
    ContractWarning,
    check_units,
    dimensions,
    validate,
)
from contracts.markdown import render, tables
from dem.simulation import Simulation
from dem.timeseries import Recorder
from micromacro.cg import Grid, coarse_grain
from micromacro.trajectory import (
    TrajectoryBuilder,
    TrajectoryError,
    read_trajectory,
    validate_trajectory,
    write_trajectory,
)

ROOT = Path(__file__).resolve().parent.parent

# ------------------------------------------------------------------ dimensional analysis
M, L, T = np.array([1, 0, 0]), np.array([0, 1, 0]), np.array([0, 0, 1])
ONE = np.zeros(3, int)


def derived(d: int) -> dict[str, np.ndarray]:
    """Exponents (kg, m, s) of each quantity in dimension d, from the definitions.

    Force is mass x acceleration in every dimension; a region's measure is L^d; density is
    mass per measure; the virial stress is force x length / measure; energy is force x
    length (work)."""
    volume = d * L
    force = M + L - 2 * T
    return {
        "dimensionless": ONE,
        "index": ONE,
        "time": T,
        "length": L,
        "volume": volume,
        "mass": M,
        "inertia": M + 2 * L,
        "density": M - volume,
        "velocity": L - T,
        "angular_velocity": -T,
        "rate": -T,
        "force": force,
        "stress": force + L - volume,
        "energy": force + L,
        "momentum_density": M - volume + L - T,
        "force_density": force - volume,
    }


@pytest.mark.parametrize("d", [2, 3])
def test_units_follow_from_dimensional_analysis(d):
    want = derived(d)
    assert set(want) == set(QUANTITIES)
    for q, units in QUANTITIES.items():
        np.testing.assert_array_equal(dimensions(units[d - 2]), want[q], err_msg=f"{q} {d}D")
    # the independent routes agree: kinetic energy m v^2 and elastic energy sigma V are
    # energies; kinetic stress rho v v is a stress (so a 2D energy in J m-1 would not be)
    w = want
    np.testing.assert_array_equal(w["mass"] + 2 * w["velocity"], w["energy"])
    np.testing.assert_array_equal(w["stress"] + w["volume"], w["energy"])
    np.testing.assert_array_equal(w["density"] + 2 * w["velocity"], w["stress"])
    assert not np.array_equal(dimensions("J m-1"), w["energy"])


def test_named_quantities():
    """A variable's quantity matches its name: *stress/pressure -> stress, *energy/work_* ->
    energy, *strain/fraction/anisotropy/fabric -> dimensionless (catches a mis-tagged row)."""
    rules = [
        (("energy", "work_"), "energy"),
        (("stress_ratio", "stress_fraction"), "dimensionless"),
        (("stress", "pressure", "servo_target"), "stress"),
        (("strain_rate",), "rate"),
        (("strain", "fraction", "anisotropy", "fabric", "ratio"), "dimensionless"),
    ]
    for c in contracts.CONTRACTS.values():
        for name, v in c.variables.items():
            for keys, q in rules:
                if any(k in name for k in keys):
                    assert v.quantity == q, (c.key, name, v.quantity)
                    break


# ------------------------------------------------------------------------ the writers
def assert_table_units(ds, contract, d):
    """Every table variable in ds carries exactly the table's units and long name."""
    for name in contract:
        if name in ds.variables:
            assert ds[name].attrs["units"] == contract[name].units(d), name
            assert ds[name].attrs["long_name"] == contract[name].long_name, name


@pytest.fixture(scope="module", params=[2, 3], ids=["2D", "3D"])
def run(request, tmp_path_factory):
    """A short DEM run (frictional bed: walls, friction, rolling, energy tracking) with a
    trajectory file and a time series of 3 samples."""
    d = request.param
    tmp = tmp_path_factory.mktemp(f"run{d}")
    sim = Simulation(frictional_bed(d, np.random.default_rng(7 + d)))
    path = tmp / "traj.nc"
    sim.run(40, output=path, every=20)
    rec = Recorder(sim)
    for _ in range(3):
        rec.observe(sim)
        sim.run(20)
    return d, path, rec.to_dataset({"protocol": "test"}), tmp


def test_dem_trajectory_writer_follows_the_table(run):
    d, path, _, _ = run
    with xr.open_dataset(path) as ds:
        assert validate(ds, TRAJECTORY) == d
        assert_table_units(ds, TRAJECTORY, d)
        assert ds["stress"].attrs["units"] == ("N m-1" if d == 2 else "Pa")
        assert ds["elastic_energy"].attrs["units"] == "J"
        for name in TRAJECTORY.required:
            assert name in ds.variables, name


def test_recorder_follows_the_table(run):
    d, _, ts, tmp = run
    assert validate(ts, TIMESERIES) == d
    assert ts.attrs["protocol"] == "test" and ts.attrs["dimension"] == d
    assert_table_units(ts, TIMESERIES, d)
    assert ts["kinetic_energy"].attrs["units"] == "J"  # was "J m-1" in 2D
    assert ts["pressure"].attrs["units"] == ("N m-1" if d == 2 else "Pa")
    ts.to_netcdf(tmp / "ts.nc")
    with xr.open_dataset(tmp / "ts.nc") as back:
        assert validate(back, TIMESERIES) == d


def test_recorder_extras_take_the_table_attrs(run):
    """A protocol's extra variable that the table lists gets the table's attributes (and the
    dataset keeps the protocol's attrs); declared in another dimension's unit, it is refused."""
    d = run[0]
    sim = Simulation(frictional_bed(d, np.random.default_rng(1)))
    stress = TIMESERIES["shear_stress"].units(d)
    rec = Recorder(sim, extra={"shear_stress": (stress, "tau"), "own": ("m", "own variable")})
    rec.observe(sim, shear_stress=0.0, own=1.0)
    ds = rec.to_dataset({"protocol": "test", "seed": 3})
    assert ds.attrs["protocol"] == "test" and ds.attrs["seed"] == 3
    assert ds["shear_stress"].attrs == TIMESERIES["shear_stress"].attrs(d)
    assert ds["own"].attrs == {"units": "m", "long_name": "own variable"}
    other = "Pa" if d == 2 else "N m-1"
    rec = Recorder(sim, extra={"shear_stress": (other, "shear stress")})
    rec.observe(sim, shear_stress=0.0)
    with pytest.raises(ContractError, match="shear_stress: the protocol declares units"):
        rec.to_dataset()


def builder_dataset(d):
    rng = np.random.default_rng(d)
    n = 12
    b = TrajectoryBuilder(
        np.full(n, 0.5), rng.uniform(1, 2, n), dim=d, cell=np.eye(d) * 4, periodic=[1] * d
    )
    b.add_frame(
        0.0,
        rng.uniform(0, 4, (n, d)),
        rng.normal(size=(n, d)),
        contact_i=[0, 1],
        contact_j=[1, 2],
        contact_force=rng.normal(size=(2, d)),
        contact_tangential_spring=np.zeros((2, d)),
    )
    return b, b.to_dataset()


@pytest.mark.parametrize("d", [2, 3])
def test_builder_and_coarse_grainer_follow_the_table(d, tmp_path):
    b, ds = builder_dataset(d)
    assert validate(ds, TRAJECTORY) == d
    assert_table_units(ds, TRAJECTORY, d)
    write_trajectory(ds, tmp_path / "t.nc")
    back = read_trajectory(tmp_path / "t.nc")
    assert validate(back, TRAJECTORY) == d
    back.close()
    f = coarse_grain(b.frames[0], Grid.for_cell(b.frames[0], 6), "gaussian", 1.0)
    assert validate(f, FIELDS) == d
    assert_table_units(f, FIELDS, d)
    assert f["momentum"].attrs["units"] == ("kg m-1 s-1" if d == 2 else "kg m-2 s-1")


@pytest.mark.parametrize("d", [2, 3])
def test_synthetic_campaign_follows_the_table(d):
    """constitutive.synthetic writes contract-2 campaigns for tests and the demo (it said
    "J/m" for 2D energies)."""
    ds = biaxial_campaign({"mu": [0.3]}, seeds=(0,), dim=d, n_time=20)
    check_units(ds, TIMESERIES, d)
    assert_table_units(ds, TIMESERIES, d)
    assert ds["elastic_energy"].attrs["units"] == "J"


# ------------------------------------------------------------------------ refusals
# (name, a wrong unit, the unit of the table) per dimension
WRONG = {
    2: [
        ("stress", "Pa", "N m-1"),  # the other dimension's unit
        ("radius", "furlong", "m"),  # not SI
        ("kinetic_energy", "J m-1", "J"),  # the old time-series label, refused in contract 1
    ],
    3: [
        ("stress", "N m-1", "Pa"),
        ("contact_force", "kN", "N"),  # a prefix is not understood, so refused
        ("mass", "kg m-1", "kg"),
    ],
}


def test_wrong_unit_is_refused_by_name(run):
    d = run[0]
    with xr.open_dataset(run[1]) as ds:
        ds = ds.load()
    for name, bad, good in WRONG[d]:
        wrong = ds.copy()
        wrong[name].attrs = {**ds[name].attrs, "units": bad}
        msg = f"{name}: units '{bad}', expected '{good}' for a {d}D file"
        with pytest.raises(ContractError, match=msg):
            validate(wrong, TRAJECTORY)
        with pytest.raises(TrajectoryError, match=msg):
            validate_trajectory(wrong)
    validate(ds, TRAJECTORY)  # the untouched file passes


def test_wrong_unit_in_a_file_is_refused_on_reading(tmp_path):
    _, ds = builder_dataset(2)
    ds["contact_force"].attrs["units"] = "N m-1"
    ds.to_netcdf(tmp_path / "bad.nc")
    with pytest.raises(TrajectoryError, match="contact_force: units 'N m-1', expected 'N'"):
        read_trajectory(tmp_path / "bad.nc")


def test_equivalent_spelling_passes_missing_units_does_not():
    _, ds = builder_dataset(3)
    ds["velocity"].attrs["units"] = "m/s"
    ds["inertia"].attrs["units"] = "kg.m^2"
    validate(ds, TRAJECTORY)
    del ds["radius"].attrs["units"]
    with pytest.raises(ContractError, match="radius: missing attribute 'units'"):
        validate(ds, TRAJECTORY)


def test_wrong_dims_and_missing_variables_are_refused_by_name():
    _, ds = builder_dataset(2)
    with pytest.raises(ContractError, match="contact_force: required variable missing"):
        validate(ds.drop_vars("contact_force"), TRAJECTORY)
    bad = ds.assign(mass=("frame", np.ones(ds.sizes["frame"]), ds["mass"].attrs))
    with pytest.raises(ContractError, match=r"mass: expected dims \('particle',\)"):
        validate(bad, TRAJECTORY)


def test_old_2d_energy_label_is_read_with_a_warning(run):
    """Time series written before the table labelled 2D energies "J m-1"; the values were
    J all along (m v^2 / 2 of kg masses), so readers accept them and say so. A 3D file with
    that label is refused."""
    d, _, ts, _ = run
    old = ts.copy()
    old["kinetic_energy"].attrs["units"] = "J m-1"
    if d == 2:
        with pytest.warns(ContractWarning, match="kinetic_energy: units 'J m-1' is the old label"):
            assert validate(old, TIMESERIES) == 2
    else:
        with pytest.raises(ContractError, match="kinetic_energy: units 'J m-1', expected 'J'"):
            validate(old, TIMESERIES)


def test_campaign_stacking_validates(run):
    """A campaign stacks time series along sweep dims, with time as a positional record
    (as micromacro.app.campaign does it; the dimension then comes from the size of i)."""
    d, _, ts, _ = run
    one = ts.reset_index("time").reset_coords("time").rename_dims({"time": "record"})
    stacked = xr.concat(
        [one, one], dim=xr.DataArray([0.3, 0.5], dims="mu", name="mu"), combine_attrs="drop"
    )
    for v in stacked.data_vars:  # micromacro.app.campaign copies the run's attrs back
        stacked[v].attrs = dict(ts[v].attrs)
    assert "dimension" not in stacked.attrs and stacked["time"].dims == ("mu", "record")
    assert stacked["stress"].dims == ("mu", "record", "i", "j")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert validate(stacked, TIMESERIES) == d


# ------------------------------------------------------------------------ docs, imports
def test_docs_hold_the_package_tables():
    text = (ROOT / "docs" / "contracts.md").read_text()
    found = tables(text)
    assert set(found) == set(contracts.CONTRACTS)
    for key, table in found.items():
        assert table == render(key), (
            f"docs/contracts.md: table {key} is stale: run python -m contracts"
        )


OURS = {"contracts", "dem", "micromacro", "constitutive", "continuum"}


@pytest.mark.parametrize(
    ("module", "allowed"),
    [
        ("contracts.markdown", {"contracts"}),  # the table imports nothing of ours
        ("dem.io", {"dem", "contracts"}),
        ("dem.timeseries", {"dem", "contracts"}),
        ("micromacro.trajectory", {"micromacro", "contracts"}),
        ("micromacro.cg", {"micromacro", "contracts"}),
        ("constitutive.synthetic", {"constitutive", "contracts"}),
    ],
)
def test_import_rules_hold_with_the_table(module, allowed):
    """The writers and readers import the table, and still nothing else of ours that the
    import rules forbid (a fresh interpreter, so other tests' imports do not count)."""
    code = (
        f"import json, sys, {module}; "
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    found = set(json.loads(out.stdout)) & OURS
    assert found == allowed, (module, found)
