"""The material card: exact JSON round trip, refusal by name, builder units, units read on
load (converted to SI or refused by entry name), quality flags."""

import json

import numpy as np
import pytest

from constitutive import CardError, MaterialCard
from constitutive.builder import PARAMETERS, CardBuilder
from constitutive.card import Parameter
from constitutive.units import UNITS


def _card():
    b = CardBuilder("sand", dim=2, source="campaign.nc")
    b.add(
        "friction_angle",
        np.float64(0.5123456789012345),
        0.01,
        model="mohr-coulomb",
        validity={"pressure": np.array([2e4, 1e3, 5e3])},
    )
    b.add("cohesion", 120.0, None)
    b.add("particle_density", 2650.0, 0.0)
    b.add("solid_fraction", 0.81, 0.004)
    b.micro.update({"mu": np.float64(0.5), "seeds": np.arange(3)})
    return b.build()


def test_card_round_trips_json_exactly(tmp_path):
    card = _card()
    path = card.save(tmp_path / "card.json")
    again = MaterialCard.load(path)
    assert again == card
    assert again.to_dict() == card.to_dict()
    assert json.loads(path.read_text()) == json.loads(json.dumps(card.to_dict()))
    assert again.parameters["friction_angle"].value == 0.5123456789012345  # bit for bit
    assert MaterialCard.from_dict(json.loads(card.to_attrs()["material_card"])) == card


def test_builder_units_and_validity():
    card = _card()
    assert card.parameters["cohesion"].units == "N/m"
    assert card.parameters["particle_density"].units == "kg/m^2"
    assert card.bulk_density() == 0.81 * 2650.0
    assert card.parameters["friction_angle"].validity == {"pressure": [1e3, 2e4]}
    b3 = CardBuilder(dim=3)
    b3.add("cohesion", 1.0)
    assert b3.parameters["cohesion"].units == "Pa"
    assert set(PARAMETERS) >= {
        "youngs_modulus",
        "poisson_ratio",
        "bulk_modulus",
        "shear_modulus",
        "cohesion",
        "friction_angle",
        "friction_angle_critical",
        "dilatancy_angle",
        "mu_s",
        "mu_2",
        "I_0",
        "beta_s",
        "s_max",
        "beta_F",
        "A_max",
        "c0",
        "particle_density",
        "solid_fraction",
        "particle_diameter",
    }
    assert "density" not in PARAMETERS and "volume_fraction" not in PARAMETERS


def test_card_refuses_missing_parameters_by_name():
    card = _card()
    assert card.require("cohesion", "friction_angle") == {
        "cohesion": 120.0,
        "friction_angle": 0.5123456789012345,
    }
    with pytest.raises(CardError, match=r"'mu_s', 'I_0' for mu\(I\)"):
        card.require("mu_s", "friction_angle", "I_0", model="mu(I)")


def test_builder_refuses_bad_entries():
    b = CardBuilder(dim=2)
    with pytest.raises(CardError, match="not a finite number"):
        b.add("cohesion", np.nan)
    with pytest.raises(CardError, match="not a known card name"):
        b.add("my_parameter", 1.0)
    b.add("my_parameter", 1.0, units="1", description="a custom one")
    assert b.build().parameters["my_parameter"].description == "a custom one"


def _loaded(entry: dict, name: str = "cohesion") -> MaterialCard:
    d = _card().to_dict()
    d["parameters"][name] = {"value": 1.0, **entry}
    return MaterialCard.from_dict(d)


def test_units_are_converted_to_si_on_load():
    card = _loaded({"value": 20.0, "stderr": 0.5, "units": "kN/m"})
    assert card["cohesion"] == 20e3 and card.parameters["cohesion"].stderr == 500.0
    assert card.parameters["cohesion"].units == "N/m"
    b3 = MaterialCard({"cohesion": Parameter(20.0, 1.0, "kPa")})
    assert b3["cohesion"] == 2e4 and b3.parameters["cohesion"].units == "Pa"
    assert MaterialCard({"youngs_modulus": Parameter(0.2, units="GPa")})["youngs_modulus"] == 2e8
    rho = MaterialCard({"particle_density": Parameter(2.65, units="g/cm^3")})
    assert rho["particle_density"] == pytest.approx(2650.0, rel=1e-15)
    assert MaterialCard({"particle_diameter": Parameter(1.5, units="mm")})[
        "particle_diameter"
    ] == pytest.approx(1.5e-3, rel=1e-15)


def test_angles_in_degrees_and_radians():
    deg = _loaded({"value": 30.0, "stderr": 1.0, "units": "deg"}, "friction_angle")
    assert deg["friction_angle"] == pytest.approx(np.pi / 6, rel=1e-15)
    assert deg.parameters["friction_angle"].units == "rad"
    assert deg.parameters["friction_angle"].stderr == pytest.approx(np.pi / 180, rel=1e-15)
    # a small angle in degrees is not taken for radians
    small = _loaded({"value": 1.2, "units": "deg"}, "dilatancy_angle")
    assert small["dilatancy_angle"] == pytest.approx(0.020943951023931952, rel=1e-15)
    rad = _loaded({"value": 0.5, "units": "rad"}, "friction_angle")
    assert rad["friction_angle"] == 0.5
    # the JSON of a converted card holds SI: loading it again changes nothing
    assert MaterialCard.from_dict(deg.to_dict()) == deg


@pytest.mark.parametrize(
    "name, units, quantity",
    [
        ("cohesion", "furlongs", None),
        ("friction_angle", "Pa", "angle"),
        ("friction_angle", "1", "angle"),
        ("cohesion", "deg", "stress"),
        ("my_custom", "parsecs", None),
    ],
)
def test_unknown_or_wrong_units_are_refused_by_entry_name(name, units, quantity):
    with pytest.raises(CardError) as e:
        _loaded({"value": 3.0, "units": units}, name)
    msg = str(e.value)
    assert repr(name) in msg and repr(units) in msg and "accepted" in msg
    if quantity == "angle":
        assert "'rad'" in msg and "'deg'" in msg
    if quantity is None:
        assert all(repr(u) in msg for u in ("Pa", "kPa", "N/m", "rad", "deg", "m", "mm"))


def test_units_table_has_the_listed_spellings():
    for u in ("Pa", "kPa", "MPa", "GPa", "N/m", "kN/m", "kg/m^3", "g/cm^3", "deg", "rad"):
        assert u in UNITS
    for u in ("1", "-", "dimensionless", "m", "mm", "um", "s"):
        assert u in UNITS


def test_card_mixing_2d_and_3d_units_is_refused():
    with pytest.raises(CardError, match="mixes 2D units"):
        MaterialCard(
            {"cohesion": Parameter(1.0, units="N/m"), "shear_modulus": Parameter(1.0, units="Pa")}
        )


def test_quality_flags_make_an_entry_invalid():
    ok = Parameter(1.0, 0.1, quality={"valid": True, "flags": {}})
    zero = Parameter(
        0.0, 3.0, "Pa", quality={"valid": True, "flags": {"consistent_with_zero": "c = -1 +- 3"}}
    )
    bad = Parameter(1.0, None, quality={"valid": False, "flags": {"no_stderr": "mu(I): no stderr"}})
    card = MaterialCard({"mu_s": ok, "cohesion": zero, "mu_2": bad})
    assert ok.valid and zero.valid and not bad.valid
    assert card.invalid() == {"mu_2": {"no_stderr": "mu(I): no stderr"}}
    assert MaterialCard.from_dict(card.to_dict()) == card


def test_critical_state_above_the_peak_is_flagged_invalid_with_its_reason(tmp_path):
    """A fit can give a critical friction angle at or above the peak one (a cohesive
    material: the peak angle is the Mohr-Coulomb one, the critical one the cohesionless
    reading), or no dilation from the peak to the critical state: the pipeline flags those
    entries ``inconsistent`` (blocking), with the reason, and leaves consistent ones alone;
    the card is refused by ``write`` unless ``allow_invalid``."""
    from constitutive import pipeline

    b = CardBuilder("t", dim=2)
    b.add("friction_angle", 0.50, 0.01, quality={"valid": True, "flags": {}})
    b.add("friction_angle_critical", 0.55, 0.01, quality={"valid": True, "flags": {}})
    b.add("peak_volumetric_strain", -0.010, 0.001)
    b.add("critical_volumetric_strain", -0.008, 0.001)
    why = pipeline.flag_critical_state(b)
    assert set(why) == {"friction_angle_critical", "critical_volumetric_strain"}
    card = b.build()
    assert set(card.invalid()) == set(why)
    assert (
        "31.51 deg is not below the peak friction_angle 28.65 deg" in why["friction_angle_critical"]
    )
    assert card.invalid()["friction_angle_critical"] == {
        "inconsistent": why["friction_angle_critical"]
    }
    assert "peak_volumetric_strain -0.01" in why["critical_volumetric_strain"]
    assert card.parameters["friction_angle_critical"].value == 0.55  # the value is kept
    a = pipeline.Analysis(source="t.nc", dim=2, reference={}, card=b)
    with pytest.raises(CardError, match="friction_angle_critical: the critical friction"):
        pipeline.write([a], tmp_path / "fit")
    assert not (tmp_path / "fit" / "card.json").exists()
    written = MaterialCard.load(pipeline.write([a], tmp_path / "fit", allow_invalid=True))
    assert set(written.invalid()) == set(why)
    # consistent entries: no flag; equal angles (no peak above the critical state): flagged
    ok = CardBuilder("t", dim=2)
    ok.add("friction_angle", 0.50, 0.01)
    ok.add("friction_angle_critical", 0.45, 0.01)
    ok.add("peak_volumetric_strain", -0.010, 0.001)
    ok.add("critical_volumetric_strain", -0.015, 0.001)
    assert pipeline.flag_critical_state(ok) == {} and ok.build().invalid() == {}
    ok.add("friction_angle_critical", 0.50, 0.01)
    assert list(pipeline.flag_critical_state(ok)) == ["friction_angle_critical"]
    # an earlier flag is kept beside the new one
    b2 = CardBuilder("t", dim=2)
    b2.add("friction_angle", 0.5, 0.01)
    b2.add(
        "friction_angle_critical", 0.6, None, quality={"valid": False, "flags": {"no_stderr": "x"}}
    )
    pipeline.flag_critical_state(b2)
    assert set(b2.build().invalid()["friction_angle_critical"]) == {"no_stderr", "inconsistent"}


def test_card_table_one_row_per_entry_with_its_quality():
    """The one rendering of a card (fit report, demo report, benchmarks): a row per entry,
    angles also in degrees, the quality tag and every flag with its reason."""
    from constitutive.pipeline import card_table

    b = CardBuilder("t", dim=2)
    b.add("friction_angle", 0.5, 0.01, model="mohr-coulomb", quality={"flags": {}})
    b.add("mu_s", 0.3, None, quality={"flags": {"no_stderr": "one run"}})
    b.add("cohesion", 0.0, 1.0, quality={"flags": {"consistent_with_zero": "c = -1 +- 1"}})
    b.add("particle_density", 2000.0, 0.0, model="input (exact)")
    b.add("s_max", 0.3)
    card = b.build()
    lines = card_table(card)
    assert lines[:3] == ["## Material card", "", "| parameter | value | stderr | units | quality |"]
    rows = [x for x in lines if x.startswith("| ") and not x.startswith("| parameter")]
    assert len(rows) == len(card.parameters)
    assert "| friction_angle | 0.5 (28.65 deg) | 0.01 | rad | ok |" in lines
    assert "| mu_s | 0.3 |  | 1 | **INVALID**: no_stderr |" in lines
    assert "| cohesion | 0 | 1 | N/m | consistent_with_zero |" in lines
    assert "| particle_density | 2000 | 0 | kg/m^2 | input |" in lines
    assert "| s_max | 0.3 |  | 1 | not judged |" in lines
    assert (
        "- `mu_s` no_stderr: one run" in lines
        and "- `cohesion` consistent_with_zero: c = -1 +- 1" in lines
    )
    with_model = card_table(card, heading=None, model=True)
    assert with_model[0].endswith("| quality | model |")
    assert "| friction_angle | 0.5 (28.65 deg) | 0.01 | rad | ok | mohr-coulomb |" in with_model
