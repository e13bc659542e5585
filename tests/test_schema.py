"""One schema per input file: unknown keys refused with the nearest name, the docs' key tables
and the editors' JSON Schemas current, a campaign that refuses a bad sweep point before it
starts anything, and property-based tests of every config loader (random mutations of valid
files give a valid result or a user error of the project, never another exception or a
hang)."""

from __future__ import annotations

import copy
import json
import math
import tomllib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from micromacro.app.cli import is_user_error

# ------------------------------------------------------------------------------ valid files
SCENE = {
    "dimension": 2,
    "seed": 3,
    "particles": {
        "density": 2000.0,
        "generate": {"count": 12, "distribution": "uniform", "r_min": 4e-4, "r_max": 6e-4},
    },
    "contact": {
        "normal": {"model": "linear", "stiffness": 1e4, "restitution": 0.5},
        "friction": {"mu": 0.3},
    },
    "domain": {"lo": [0.0, 0.0], "hi": [0.01, 0.01], "periodic": [True, False]},
    "walls": [{"normal": [0.0, 1.0], "position": 0.0, "friction": False}],
    "gravity": [0.0, -9.81],
}
PROTOCOL = {
    "protocol": {"type": "biaxial", "strain": 0.1, "inertial_number": 1e-3, "outputs": 20},
    "scene": {"dimension": 2, "N": 100, "mu": 0.5, "pressure": 100.0, "seed": 1},
}
DIE = {  # a type with its own ranges and a cross-field rule
    "protocol": {"type": "die", "strain": 0.1, "control": "stress", "stress": 500.0},
    "scene": {"N": 60, "mu": 0.3},
}
WAVE = {
    "protocol": {"type": "wave", "geometry": "chain", "layers": 16, "amplitude": 1e-4},
    "scene": {"N": 60},
}
CAMPAIGN = {
    "campaign": {"name": "c", "repetitions": 2, "seed": 1, "sweep": {"mu": [0.1, 0.5]}},
    "protocol": {"type": "biaxial", "N": 50, "strain": 0.05},
    "cluster": {"n_workers": 2},
}
FLOW = {
    "problem": {"type": "split_bottom", "split_radius": 0.08, "outer_radius": 0.1},
    "model": {"name": "nonlocal"},
    "mesh": {"order": 2, "nr": 32},
    "solver": {"tol": 1e-7},
    "output": {"formats": ["netcdf"]},
}
FOOTING = {
    "problem": {"type": "footing", "h_edge": 0.1, "rough": True, "extent": [4.0, 2.0]},
    "solver": {"linear": "gmres", "max_iter": 20},
}
CARD = {
    "format": "micromacro-material-card",
    "version": 1,
    "name": "m",
    "parameters": {
        "friction_angle": {"value": 30.0, "stderr": 1.0, "units": "deg", "validity": {}},
        "cohesion": {"value": 1.0, "units": "kPa", "validity": {"pressure": [1e3, 1e5]}},
    },
    "micro": {"mu": 0.5},
}


def _demo_defaults() -> dict:
    """The shipped demo configuration as the demo validates it (``[quick]`` taken out)."""
    from importlib import resources

    doc = tomllib.loads(resources.files("micromacro.app.data").joinpath("demo.toml").read_text())
    doc.pop("quick", None)
    return {**doc, "quick": False}


DEMO = _demo_defaults()


def load_scene(d):
    from dem.scene import Scene

    return Scene.from_dict(d)


def load_protocol(d):
    from dem.protocols import parse

    return parse(d)


def load_campaign(d):
    from micromacro.app.campaign import Campaign

    return Campaign.from_dict(d)


def load_problem(d):
    from continuum.schema import check_problem_file

    return check_problem_file(d)


def load_flow(d):
    from continuum.flow.problems import _validate

    return _validate(d)


def load_card(d):
    from constitutive.card import MaterialCard

    return MaterialCard.from_dict(d)


def load_demo(d):
    from contracts.schema import validate
    from micromacro.app.demo import DemoError
    from micromacro.app.schemas import DemoConfig

    return validate(DemoConfig, d, error=DemoError, source="demo.toml")


LOADERS = {
    "scene": (load_scene, SCENE),
    "protocol": (load_protocol, PROTOCOL),
    "protocol-die": (load_protocol, DIE),
    "protocol-wave": (load_protocol, WAVE),
    "campaign": (load_campaign, CAMPAIGN),
    "problem-flow": (load_problem, FLOW),
    "problem-footing": (load_problem, FOOTING),
    "flow": (load_flow, FLOW),
    "card": (load_card, CARD),
    "demo": (load_demo, DEMO),
}


@pytest.mark.parametrize("kind", LOADERS)
def test_the_valid_files_load(kind):
    load, doc = LOADERS[kind]
    assert load(copy.deepcopy(doc)) is not None


# ------------------------------------------------------------------------------ unknown keys
TYPOS = [
    ("scene", ("contact", "normal"), "stifness", 1e4, "contact.normal.stifness", "'stiffness'"),
    ("scene", ("domain",), "periodc", [True, True], "domain.periodc", "'periodic'"),
    ("protocol", ("protocol",), "strian", 0.1, "protocol.strian", "'strain'"),
    ("protocol", ("scene",), "kt_over_k", 0.3, "scene.kt_over_k", "'kt_over_k2'"),
    ("campaign", ("campaign",), "repetition", 2, "campaign.repetition", "'repetitions'"),
    ("campaign", ("cluster",), "n_worker", 2, "cluster.n_worker", "'n_workers'"),
    ("problem-flow", ("mesh",), "band_frac", 0.5, "mesh.band_frac", "'band_fraction'"),
    ("problem-footing", ("problem",), "h_edg", 0.1, "problem.h_edg", "'h_edge'"),
    ("card", ("parameters", "cohesion"), "stderrr", 1.0, "cohesion.stderrr", "'stderr'"),
]


@pytest.mark.parametrize("kind, table, key, value, named, hint", TYPOS, ids=[t[4] for t in TYPOS])
def test_an_unknown_key_is_refused_with_the_nearest_name(kind, table, key, value, named, hint):
    load, doc = LOADERS[kind]
    doc = copy.deepcopy(doc)
    t = doc
    for k in table:
        t = t[k]
    t[key] = value
    with pytest.raises(Exception) as e:
        load(doc)
    msg = str(e.value)
    assert is_user_error(e.value), repr(e.value)
    assert named in msg and repr(value) in msg and f"did you mean {hint}?" in msg, msg
    assert "\n" not in msg


def test_messages_name_the_key_the_value_and_what_is_valid():
    from dem.protocols import ProtocolError, parse

    with pytest.raises(ProtocolError, match=r"^scene\.restitution = 1\.5: must be <= 1"):
        parse({"type": "biaxial", "restitution": 1.5})
    with pytest.raises(ProtocolError, match=r"^scene\.phi0 = 0\.4: must be <= 0\.35 in 3D"):
        parse({"type": "biaxial", "dimension": 3, "phi0": 0.4})
    with pytest.raises(ProtocolError, match=r"^scene\.N = 2\.5: must be an integer"):
        parse({"type": "biaxial", "N": 2.5})
    assert parse({"type": "biaxial", "N": 300.0}).scene.N == 300  # an integral float is N


# ------------------------------------------------------------------------------ per-type ranges
# (type, key, refused value, words of the message: the key, the value and the valid range);
# the same key has a different range in another type, and a value inside it is accepted there
PER_TYPE = [
    ("die", "strain", 0.4, "protocol.strain = 0.4: must be <= 0.3", ("walled_biaxial", 0.4)),
    ("die", "strain", 0.0, "protocol.strain = 0.0: must be > 0", None),
    ("walled_biaxial", "strain", 0.6, "protocol.strain = 0.6: must be <= 0.5", ("biaxial", 0.6)),
    ("simple_shear", "strain", -0.1, "protocol.strain = -0.1: must be > 0", ("tension", -0.1)),
    ("biaxial", "strain", -0.1, "protocol.strain = -0.1: must be >= 0", ("preloaded", -0.1)),
    ("uniaxial", "path", [0.1, -0.1], "protocol.path[1] = -0.1: must be >= 0", None),
    ("isobaric", "path", [0.1, 0.1], "protocol.path = [0.1, 0.1]: successive targets", None),
    ("tension", "strain", 0.0, "protocol.strain = 0.0: must not be 0", None),
    ("cyclic", "amplitude", 0.6, "protocol.amplitude = 0.6: must be <= 0.5", None),
    ("wave", "amplitude", 0.2, "protocol.amplitude = 0.2: must be <= 0.1", ("cyclic", 0.2)),
    ("cyclic", "cycles", 0, "protocol.cycles = 0: must be > 0", None),
    ("cyclic", "mode", "torsion", "protocol.mode = 'torsion': must be one of 'axial'", None),
    ("isotropic", "fast_until", 0.99, "protocol.fast_until = 0.99: must be <= 0.95", None),
    ("prepare", "volume_fraction", 0.01, "protocol.volume_fraction = 0.01: must be >= 0.05", None),
    ("isotropic", "start", "liquid", "protocol.start = 'liquid': must be one of", None),
    ("isobaric", "control_every", 0, "protocol.control_every = 0: must be >= 1", None),
    ("preloaded", "preparation_pressure", -1.0, "preparation_pressure = -1.0: must be > 0", None),
    ("die", "stress", -1.0, "protocol.stress = -1.0: must be > 0", None),
    ("die", "control", "stress", "protocol.stress: control = 'stress' needs a target", None),
    ("die", "unload", 1.5, "protocol.unload = 1.5: must be <= 1", None),
    ("die", "wall_friction", 0.3, "protocol.wall_friction = 0.3: must be true or false", None),
    ("wave", "layers", 4, "protocol.layers = 4: must be >= 6", None),
    ("wave", "layers", 6.5, "protocol.layers = 6.5: must be an integer", None),
    ("wave", "compression", 0.2, "protocol.compression = 0.2: must be <= 0.1", None),
    ("wave", "polydispersity", -0.1, "protocol.polydispersity = -0.1: must be >= 0", None),
    ("wave", "wave_restitution", 0.0, "protocol.wave_restitution = 0.0: must be > 0", None),
    ("wave", "relax", -1.0, "protocol.relax = -1.0: must be >= 0", None),
    ("wave", "geometry", "tube", "protocol.geometry = 'tube': must be one of 'chain'", None),
]


@pytest.mark.parametrize(
    "type_, key, value, words, elsewhere", PER_TYPE, ids=[f"{t[0]}.{t[1]}" for t in PER_TYPE]
)
def test_a_per_type_range_is_refused_with_its_range(type_, key, value, words, elsewhere):
    """Each type's own range, from the schema, in one line naming the key, the value and
    the range, through the Python API and the validation of the file alike; where another
    type gives the key another range, the same value is valid there."""
    from dem.protocols import ProtocolError, parse
    from dem.protocols.config import TYPES

    with pytest.raises(ProtocolError) as e:
        parse({"type": type_, key: value})
    assert words in str(e.value) and "\n" not in str(e.value), str(e.value)
    with pytest.raises(ProtocolError) as e2:  # the dataclass itself, made from Python
        TYPES[type_](**{key: value})
    assert words in str(e2.value), str(e2.value)
    if elsewhere is not None:
        other, ok = elsewhere
        assert getattr(parse({"type": other, key: ok}).protocol, key) == ok


def test_the_rules_across_the_tables_hold_for_a_config_made_in_python():
    """The rules across ``[protocol]`` and ``[scene]`` (the run's schema) are checked when a
    :class:`Config` is made from the dataclasses too, with the scene's defaults; each one
    only where it applies."""
    from dem.protocols import ProtocolError
    from dem.protocols.config import Config, SceneSpec
    from dem.protocols.preloaded import Preloaded
    from dem.protocols.wave import Wave

    with pytest.raises(ProtocolError, match=r"preparation_pressure = 10.0: must be >= scene.pr"):
        Config(Preloaded(preparation_pressure=10.0), SceneSpec(pressure=20.0))
    with pytest.raises(ProtocolError, match=r"must be >= scene.pressure = 100.0"):
        Config(Preloaded(preparation_pressure=50.0), SceneSpec())  # 1e-3 k2 / d^0 in 2D
    assert Config(Preloaded(), SceneSpec(pressure=20.0)).protocol.preparation_pressure is None
    with pytest.raises(ProtocolError, match=r"^protocol.layers = 7: must be even for the fcc"):
        Config(Wave(layers=7), SceneSpec(dimension=3))
    assert Config(Wave(layers=7), SceneSpec(dimension=2)).protocol.layers == 7  # triangular
    assert Config(Wave(layers=7, geometry="chain"), SceneSpec(dimension=3)).protocol.layers == 7
    with pytest.raises(ProtocolError, match="must be a Protocol and a SceneSpec"):
        Config({"type": "wave"}, SceneSpec())


def test_every_protocol_key_is_declared_with_its_meaning():
    """Every key of every built-in protocol has a declaration in the schema (its meaning in
    the key table, its range in the JSON Schema), none falls back to its annotation."""
    from dem.protocols.config import TYPES
    from dem.protocols.schema import protocol_schema

    for t in TYPES:
        for name, info in protocol_schema(t).model_fields.items():
            assert info.description, f"{t}.{name} has no declaration"


def test_the_json_schema_has_each_types_range():
    """The editors' schema is one branch per type (a tagged union on ``type``), each with
    its own bounds: the die's strain at most 0.3, the walled box's at most 0.5."""
    from micromacro.app.schemas import schema_of

    js = schema_of("protocol")
    assert js["properties"]["protocol"]["discriminator"]["propertyName"] == "type"
    d = js["$defs"]
    assert d["Protocol_die"]["properties"]["strain"]["maximum"] == 0.3
    assert d["Protocol_walled_biaxial"]["properties"]["strain"]["maximum"] == 0.5
    assert "maximum" not in d["Protocol_tension"]["properties"]["strain"]
    assert d["Protocol_biaxial"]["properties"]["path"]["items"]["minimum"] == 0
    assert "needs a target 'stress'" in d["Protocol_die"]["description"]


STEP = [
    ("tol", 0.0, "solver.tol = 0.0: must be > 0"),
    ("cut", 1.0, "solver.cut = 1.0: must be < 1"),
    ("grow", 0.9, "solver.grow = 0.9: must be >= 1"),
    ("max_iter", 2.5, "solver.max_iter = 2.5: must be an integer"),
    ("linear", "lu", "solver.linear = 'lu': must be one of 'auto'"),
]


@pytest.mark.parametrize("key, value, words", STEP, ids=[s[0] for s in STEP])
def test_step_control_is_checked_by_its_schema(key, value, words):
    """StepControl (Python) and a problem file's [solver] are refused by the one schema,
    with the same line; an integral float is taken as the integer."""
    from continuum.elastoplastic import StepControl
    from continuum.schema import ConfigError, check_problem_file

    with pytest.raises(ConfigError) as e:
        StepControl(**{key: value})
    assert words in str(e.value), str(e.value)
    doc = {**copy.deepcopy(FOOTING), "solver": {key: value}}
    with pytest.raises(ConfigError) as e:
        check_problem_file(doc)
    assert words in str(e.value), str(e.value)
    assert type(StepControl(max_iter=20.0).max_iter) is int


# ------------------------------------------------------------------------------ campaigns
BAD_POINTS = [
    ({"sweep": {"mu": [0.3], "strian": [0.1]}}, ["strian = 0.1", "did you mean 'strain'"]),
    (
        {"points": [{"mu": 0.3}, {"mu": -0.1}]},
        ["campaign.points[1]", "scene.mu = -0.1", ">= 0"],
    ),
    (  # the rules across [protocol] and [scene] (the run's schema), per merged point
        {
            "protocol": 'type = "preloaded"\npreparation_pressure = 50.0\n',
            "sweep": {"pressure": [40.0, 80.0]},
        },
        [
            "campaign.sweep point pressure = 80.0",
            "protocol.preparation_pressure = 50.0: must be >= scene.pressure = 80.0",
        ],
    ),
    (
        {
            "protocol": 'type = "wave"\ngeometry = "lattice"\ndimension = 3\n',
            "sweep": {"layers": [8, 9]},
        },
        ["campaign.sweep point layers = 9", "protocol.layers = 9: must be even for the fcc"],
    ),
]


@pytest.mark.parametrize(
    "design, words", BAD_POINTS, ids=["key", "value", "preparation-pressure", "fcc-layers"]
)
def test_a_campaign_refuses_a_bad_point_before_it_starts_anything(
    design, words, tmp_path, monkeypatch, capsys
):
    from micromacro.app import campaign as camp
    from micromacro.app.cli import main

    def no_cluster(*a, **k):  # pragma: no cover - reached only if validation failed
        raise AssertionError("a worker was started")

    monkeypatch.setattr(camp, "_client", no_cluster)
    lines = ['[campaign]\nname = "bad"\n']
    if "sweep" in design:
        lines.append("[campaign.sweep]\n")
        lines += [f"{k} = {json.dumps(v)}\n" for k, v in design["sweep"].items()]
    else:
        for p in design["points"]:
            lines.append("[[campaign.points]]\n")
            lines += [f"{k} = {json.dumps(v)}\n" for k, v in p.items()]
    lines.append("[protocol]\n" + design.get("protocol", 'type = "biaxial"\n') + "N = 50\n")
    f = tmp_path / "bad.toml"
    f.write_text("".join(lines))
    out = tmp_path / "out"
    assert main(["campaign", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert "bad.toml" in err and all(w in err for w in words), err
    assert not out.exists()  # no run directory, no campaign.json


# ------------------------------------------------------------------------------ docs, editors
@pytest.fixture(scope="module")
def tool(load_script):
    return load_script("tools/build_schema_docs.py")


def test_the_key_tables_and_json_schemas_are_current(tool):
    bad = tool.stale()
    assert not bad, f"out of date: {bad}; run python tools/build_schema_docs.py"


def test_every_guide_block_is_made_from_a_schema(tool, repo_root):
    names = set()
    for page in (repo_root / "docs").glob("*.md"):
        names |= {m.group("name") for m in tool.MARK.finditer(page.read_text())}
    assert names == set(tool.BLOCKS)


@pytest.mark.parametrize("kind", ["scene", "protocol", "campaign", "problem", "card", "demo"])
def test_micromacro_schema_prints_the_committed_json_schema(kind, repo_root, capsys):
    from micromacro.app.cli import main

    assert main(["schema", kind]) == 0
    out = capsys.readouterr().out
    assert out == (repo_root / "docs" / "schemas" / f"{kind}.schema.json").read_text()
    js = json.loads(out)
    assert js["additionalProperties"] is False  # unknown keys are refused


def test_the_json_schema_holds_the_ranges_and_units():
    from micromacro.app.schemas import schema_of

    js = schema_of("scene")
    stiff = js["$defs"]["LinearNormal"]["properties"]["stiffness"]
    assert stiff["exclusiveMinimum"] == 0 and stiff["units"] == "N/m"


# ------------------------------------------------------------------------------ properties
def _paths(doc, prefix=()):
    """Every (path to a container, key) in a nested document."""
    items = doc.items() if isinstance(doc, dict) else enumerate(doc)
    for k, v in items:
        yield prefix, k
        if isinstance(v, dict | list) and v:
            yield from _paths(v, (*prefix, k))


def _at(doc, path):
    for k in path:
        doc = doc[k]
    return doc


WRONG = [
    -1,
    0,
    -0.5,
    2.5,
    1e30,
    math.nan,
    math.inf,
    -math.inf,
    True,
    "x",
    "",
    [],
    [1, "a"],
    {},
    {"a": 1},
]


@st.composite
def mutated(draw, doc):
    """``doc`` with one to three random mutations: a key deleted, renamed (a typo) or given a
    wrong type or an out-of-range number."""
    doc = copy.deepcopy(doc)
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(doc))
        if not paths:
            break
        path, key = draw(st.sampled_from(paths))
        box = _at(doc, path)
        op = draw(st.sampled_from(["delete", "rename", "value"]))
        if op == "delete" and isinstance(box, dict):
            del box[key]
        elif op == "rename" and isinstance(box, dict):
            new = draw(st.sampled_from([key[:-1] or "k", key + "s", key.upper(), "_" + key]))
            box[new] = box.pop(key)
        else:
            box[key] = copy.deepcopy(draw(st.sampled_from(WRONG)))
    return doc


FAST = settings(
    max_examples=60,
    deadline=2000,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def _clean(load, doc):
    try:
        load(doc)
    except Exception as e:  # noqa: BLE001 - the assertion is the point
        assert is_user_error(e), f"{type(e).__name__}: {e}"
        assert "\n" not in str(e), str(e)


@pytest.mark.parametrize("kind", LOADERS)
def test_mutated_files_give_a_result_or_a_user_error(kind):
    load, doc = LOADERS[kind]

    @FAST
    @given(mutated(doc))
    def check(d):
        _clean(load, d)

    check()


TOML_FILES = {
    "scene": (
        "dem.scene:Scene.from_toml",
        """[scene]\ndimension = 2\nseed = 3\n[scene.particles]\ndensity = 2000.0\n
[scene.particles.generate]\ncount = 12\ndistribution = "uniform"\nr_min = 4e-4\nr_max = 6e-4
[scene.contact.normal]\nstiffness = 1e4\n[scene.domain]\nlo = [0.0, 0.0]\nhi = [0.01, 0.01]\n""",
    ),
    "protocol": (
        "dem.protocols.config:load",
        '[protocol]\ntype = "biaxial"\nstrain = 0.1\n[scene]\nN = 100\nmu = 0.5\n',
    ),
    "campaign": (
        "micromacro.app.campaign:Campaign.from_toml",
        '[campaign]\nname = "c"\n[campaign.sweep]\nmu = [0.1, 0.5]\n[protocol]\ntype = "biaxial"\n',
    ),
    "problem": (
        "continuum.cli:load_config",
        '[problem]\ntype = "inclined_plane"\nangle = 22.0\n[mesh]\nelements = 16\n',
    ),
}


def _loader(spec):
    import importlib

    mod, _, name = spec.partition(":")
    obj = importlib.import_module(mod)
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


@pytest.mark.parametrize("kind", TOML_FILES)
def test_truncated_and_garbled_toml_gives_a_user_error(kind, tmp_path):
    spec, text = TOML_FILES[kind]
    load = _loader(spec)
    tomllib.loads(text)  # the file itself is valid
    path = tmp_path / f"{kind}.toml"
    path.write_text(text)
    assert load(path) is not None

    @FAST
    @given(
        st.integers(0, len(text)),
        st.text(alphabet=st.characters(codec="utf-8"), max_size=12),
        st.booleans(),
    )
    def check(cut, junk, truncate):
        path.write_text(text[:cut] if truncate else text[:cut] + junk + text[cut:])
        _clean(load, path)

    check()
