"""Write the key tables of docs/ and the JSON Schemas of docs/schemas/ from the input schemas.

    python tools/build_schema_docs.py           # rewrite what is out of date
    python tools/build_schema_docs.py --check   # exit 1 (and name them) if anything is

Every table of keys in the guides sits between two markers::

    <!-- schema:NAME -->
    ...generated...
    <!-- /schema:NAME -->

and is made from the schema that validates the file (:mod:`contracts.schema`), so the docs
cannot drift from the check. ``docs/schemas/KIND.schema.json`` is the JSON Schema of each kind
of input file (what ``micromacro schema KIND`` prints), for editors.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SCHEMAS = DOCS / "schemas"
MARK = re.compile(
    r"(<!-- schema:(?P<name>[\w.-]+) -->\n)(?P<body>.*?)(<!-- /schema:(?P=name) -->)", re.S
)


def _tables(parts) -> str:
    from contracts.schema import key_table

    out = []
    for title, model, prefix in parts:
        out.append(f"{title}\n\n{key_table(model, prefix)}")
    return "\n\n".join(out)


def _scene():
    from dem import schema as s

    return _tables(
        [
            ("Top level (or in `[scene]`):", s.SceneOptions, ""),
            ("`[particles]`:", s.Particles, "particles."),
            ("`[particles.generate]`:", s.Generate, "particles.generate."),
            ('`[contact.normal]`, `model = "linear"`:', s.LinearNormal, "contact.normal."),
            ('`[contact.normal]`, `model = "hertz"`:', s.HertzNormal, "contact.normal."),
            ('`[contact.normal]`, `model = "luding"`:', s.LudingNormal, "contact.normal."),
            ("`[contact.friction]`:", s.Friction, "contact.friction."),
            ("`[contact.rolling]` and `[contact.torsion]`:", s.Resistance, "contact.rolling."),
            ("`[domain]`:", s.Domain, "domain."),
            ("`[[walls]]` (each):", s.Wall, "walls[k]."),
        ]
    )


def _protocol_scene():
    from dem.protocols.schema import scene_schema

    return _tables([("`[scene]` (flat keys; a campaign sweeps them by name):", scene_schema(), "")])


def _protocol():
    """One row per declaration of a ``[protocol]`` key (a key whose range or meaning depends
    on the type has a row for each), with the types that take it and their defaults; then
    the cross-field rules and the types they apply to, and the rules across the tables of a
    run."""
    from contracts.schema import default_text, range_text, type_word, units_of
    from dem.protocols import config
    from dem.protocols.schema import rule_types, run_rules, type_rules

    rows = [
        "| key | types | type | default | range | units | meaning |",
        "|---|---|---|---|---|---|---|",
    ]
    groups: dict[tuple, list] = {}
    for t in config.TYPES:
        for name, info in config.protocol_schema(t).model_fields.items():
            kind = "string" if name == "type" else type_word(info)
            what = (name, kind, range_text(info), units_of(info), info.description or "")
            groups.setdefault(what, []).append((t, info))
    order = list(dict.fromkeys(what[0] for what in groups))  # a key's rows together
    for (name, kind, bounds, units, doc), entries in sorted(
        groups.items(), key=lambda g: order.index(g[0][0])
    ):
        types = [t for t, _ in entries]
        defaults = {t: i.get_default(call_default_factory=True) for t, i in entries}
        if name == "type":
            shown, default = "every", "`biaxial`"
        else:
            shown = "every" if len(types) == len(config.TYPES) else ", ".join(types)
            values = {repr(v) for v in defaults.values()}
            if len(values) == 1:
                default = default_text(next(iter(defaults.values())))
            else:
                default = "; ".join(f"{t}: {default_text(v)}" for t, v in defaults.items())
        doc = doc.replace("|", "\\|")
        rows.append(f"| `{name}` | {shown} | {kind} | {default} | {bounds} | {units} | {doc} |")
    for title, rules_of in (
        ("Rules across keys:", type_rules),
        ("Rules across `[protocol]` and `[scene]` (checked with the scene's defaults):", run_rules),
    ):
        rows += ["", title, ""]
        for r, types in rule_types(rules_of).items():
            what = " ".join((r.__doc__ or r.__name__).split()).replace("``", "`")
            rows.append(f"- {', '.join(types)}: {what}.")
    return "\n".join(rows)


def _campaign():
    from micromacro.app import schemas as s

    return _tables(
        [
            ("`[campaign]`:", s.CampaignTable, "campaign."),
            ("`[cluster]` (optional):", s.ClusterTable, "cluster."),
        ]
    )


def _flow():
    from continuum import schema as s

    return _tables(
        [
            ('`[problem]`, `type = "inclined_plane"`:', s.InclinedPlane, "problem."),
            ('`[problem]`, `type = "split_bottom"`:', s.SplitBottom, "problem."),
            ("`[model]`:", s.FlowModel, "model."),
            ("`[mesh]`:", s.FlowMesh, "mesh."),
            ("`[solver]`:", s.FlowSolver, "solver."),
        ]
    )


def _elastoplastic():
    from continuum import schema as s

    parts = [
        (
            f'`[problem]`, `type = "{t}"` (the keywords of `{t}()`):',
            s.ep_problem_schema(t),
            "problem.",
        )
        for t in s.EP_TYPES
    ]
    parts.append(("`[solver]` (`StepControl`):", s.step_schema(), "solver."))
    parts.append(("`[output]` (every problem):", s.Output, "output."))
    return _tables(parts)


def _card():
    from constitutive import schema as s

    return _tables(
        [("The document:", s.CardFile, ""), ("Each entry `parameters.NAME`:", s.Entry, "")]
    )


def _demo():
    from micromacro.app import schemas as s

    parts = [("Tables:", s.DemoConfig, "")]
    for name in (
        "campaign",
        "friction",
        "state",
        "cg",
        "heldout",
        "footing",
        "footing_anisotropic",
    ):
        model = s.DemoConfig.model_fields[name].annotation
        parts.append((f"`[{name}]`:", model, f"{name}."))
    return _tables(parts)


def _files():
    from micromacro.app.schemas import KINDS

    rows = ["| kind | file | JSON Schema |", "|---|---|---|"]
    for kind, (_, what) in KINDS.items():
        rows.append(
            f"| `{kind}` | {what} | [`schemas/{kind}.schema.json`](schemas/{kind}.schema.json),"
            f" `micromacro schema {kind}` |"
        )
    return "\n".join(rows)


BLOCKS = {
    "scene": _scene,
    "protocol": _protocol,
    "protocol-scene": _protocol_scene,
    "campaign": _campaign,
    "flow": _flow,
    "elastoplastic": _elastoplastic,
    "card": _card,
    "demo": _demo,
    "files": _files,
}


def render_page(text: str) -> str:
    """``text`` with every marked block regenerated."""

    def sub(m):
        name = m.group("name")
        if name not in BLOCKS:
            raise SystemExit(f"unknown schema block {name!r}; known: {', '.join(BLOCKS)}")
        return f"{m.group(1)}{BLOCKS[name]()}\n{m.group(4)}"

    return MARK.sub(sub, text)


def json_schemas() -> dict[Path, str]:
    """Every kind's JSON Schema file and its text."""
    from contracts.schema import json_schema_text
    from micromacro.app.schemas import KINDS, schema_model

    return {SCHEMAS / f"{k}.schema.json": json_schema_text(schema_model(k)) for k in KINDS}


def outputs() -> dict[Path, str]:
    """Every file this tool writes, with the text it should have now."""
    out = {}
    for page in sorted(DOCS.glob("*.md")):
        text = page.read_text()
        if MARK.search(text):
            out[page] = render_page(text)
    out.update(json_schemas())
    return out


def stale() -> list[Path]:
    """The files that differ from what the schemas make now."""
    return [p for p, t in outputs().items() if not p.exists() or p.read_text() != t]


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--check" in argv:
        bad = stale()
        for p in bad:
            print(f"out of date: {p.relative_to(ROOT)}", file=sys.stderr)
        return 1 if bad else 0
    SCHEMAS.mkdir(exist_ok=True)
    for p, t in outputs().items():
        if not p.exists() or p.read_text() != t:
            p.write_text(t)
            print(f"wrote {p.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
