"""One declarative schema per input file: the helpers every package's schema is written with.

Each input file of the toolkit (scene, protocol, campaign, continuum problem, material card,
demo configuration) is declared once, as a :class:`Schema` (a pydantic v2 model with
``extra="forbid"``): its keys, their types, ranges and units, its cross-field rules and one
line of documentation per key. From that one declaration come

- the check of a file before any work (:func:`validate`): an unknown key is refused with the
  nearest allowed name (``protocol.strian = 0.1: unknown key; did you mean 'strain'?``), a
  wrong type or a value out of range with the key, the value and what is valid, in one line,
  raised as the caller's own error class (``SceneError``, ``ProtocolError``, ...);
- the key tables of the guides (:func:`key_table`, written into ``docs/`` by
  ``tools/build_schema_docs.py``);
- a JSON Schema for editors (:func:`json_schema`, committed under ``contracts/schemas/`` and
  printed by ``micromacro schema KIND``).

Why pydantic: it is a kept, widely used library whose models hold keys, types, ranges, units
(as ``json_schema_extra``), defaults, documentation and cross-field rules in one place; it
exports JSON Schema itself, so the editors' schema cannot drift from the check; its error
records carry the location, the input and the violated bound, enough for one-line messages
in the toolkit's own words. The schemas check what a file says; what needs the numbers of a
whole sample (particles inside the box, a cell wider than the interaction range) stays with
the objects built from it.

This module imports nothing of ours (``dem``, ``micromacro``, ``constitutive`` and
``continuum`` may all use it).
"""

from __future__ import annotations

import difflib
import json
import math
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError
from pydantic import model_validator as _model_validator
from pydantic_core import PydanticCustomError

__all__ = [
    "Flag",
    "Integer",
    "Real",
    "Schema",
    "Text",
    "field",
    "from_dataclass",
    "json_schema",
    "json_schema_text",
    "key",
    "default_text",
    "key_table",
    "message",
    "nearest",
    "plain",
    "range_text",
    "rule",
    "tagged",
    "type_word",
    "units_of",
    "validate",
]


def nearest(key: str, allowed) -> str | None:
    """The allowed name closest to ``key`` (a typo's likely meaning), or None."""
    hit = difflib.get_close_matches(str(key), sorted(map(str, allowed)), n=1, cutoff=0.6)
    return hit[0] if hit else None


def _integral(v):
    """An integer, or an integral float such as ``400.0`` (TOML and sweeps write both);
    anything else (a bool, a string, 2.5) is left for pydantic to refuse."""
    if isinstance(v, float) and math.isfinite(v) and v == int(v):
        return int(v)
    return v


#: a finite number (an int is accepted; a bool or a string is not)
Real = Annotated[float, Field(strict=True, allow_inf_nan=False)]
#: an integer (an integral float such as 400.0 is accepted; a bool is not)
Integer = Annotated[int, BeforeValidator(_integral), Field(strict=True)]
#: true or false
Flag = Annotated[bool, Field(strict=True)]
#: a string
Text = Annotated[str, Field(strict=True)]


def field(default: Any = ..., doc: str = "", units: str | None = None, **constraints) -> Any:
    """A key of a schema: its default (``...``: required), one line of documentation, its
    units (``"m"``, ``"Pa"``, ``"1"``; shown in the key tables and the JSON Schema) and
    pydantic's constraints (``gt``, ``ge``, ``lt``, ``le``, ``min_length``, ...)."""
    extra = {"units": units} if units else None
    return Field(default, description=doc, json_schema_extra=extra, **constraints)


def rule(key: str | None, value: Any, why: str) -> PydanticCustomError:
    """The error of a cross-field rule, for a schema's ``model_validator``: ``key`` (relative
    to the table the validator checks; None for the table itself), its value and why it is
    refused. Raise what it returns."""
    return PydanticCustomError("rule", "{why}", {"key": key, "value": value, "why": why})


class Schema(BaseModel):
    """Base of every input-file schema: unknown keys are refused, with the nearest allowed
    name; the model is frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=False)

    @_model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data):
        if isinstance(data, dict) and cls.model_config.get("extra") != "allow":
            allowed = set(cls.model_fields)
            for key in data:
                if key not in allowed:
                    hint = nearest(key, allowed)
                    why = "unknown key" + (f"; did you mean {hint!r}?" if hint else "")
                    why += f" (allowed: {', '.join(sorted(allowed))})"
                    raise rule(str(key), data[key], why)
        return data


# --------------------------------------------------------------------------- error messages
_TAGS: set[str] = set()  # tags of tagged unions: pydantic puts them in an error's location
_BRANCHES = {"float", "int", "bool", "str", "none", "list", "dict", "tuple"}  # union members


def tagged(*tags: str) -> None:
    """Declare the tags of a tagged union (pydantic's discriminator values), so that error
    locations leave them out (``contact.normal.stiffness``, not ``contact.normal.linear...``)."""
    _TAGS.update(tags)


def _path(loc, table: bool = False) -> str:
    """The dotted key of an error's location; ``table``: the location is a table (a rule's
    key follows), else its last part is the key itself (``solver.linear``, even where
    ``linear`` is also a tag)."""
    out = ""
    for n, part in enumerate(loc):
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in _TAGS and (table or n < len(loc) - 1):
            continue  # a tagged union's branch, not a key
        elif part in _BRANCHES or "[" in part:
            continue  # a union's branch, not a key
        elif part.startswith("function-"):
            continue  # a validator's wrapper
        else:
            out += f".{part}" if out else str(part)
    return out


def _bound(e: dict) -> str:
    ctx = e.get("ctx", {})
    t = e["type"]
    words = {
        "greater_than": f"must be > {ctx.get('gt')}",
        "greater_than_equal": f"must be >= {ctx.get('ge')}",
        "less_than": f"must be < {ctx.get('lt')}",
        "less_than_equal": f"must be <= {ctx.get('le')}",
        "finite_number": "must be a finite number",
        "float_type": "must be a number",
        "float_parsing": "must be a number",
        "int_type": "must be an integer",
        "int_from_float": "must be an integer",
        "int_parsing": "must be an integer",
        "bool_type": "must be true or false",
        "bool_parsing": "must be true or false",
        "string_type": "must be a string",
        "list_type": "must be a list",
        "tuple_type": "must be a list",
        "dict_type": "must be a table",
        "model_type": "must be a table",
        "model_attributes_type": "must be a table",
        "missing": "missing (required)",
        "too_short": f"must have at least {ctx.get('min_length')} item(s)",
        "too_long": f"must have at most {ctx.get('max_length')} item(s)",
        "literal_error": f"must be one of {ctx.get('expected')}",
        "union_tag_invalid": f"must be one of {ctx.get('expected_tags')}",
        "union_tag_not_found": f"missing key {ctx.get('discriminator')}",
    }
    if t in words:
        return words[t]
    if t == "value_error":
        return str(ctx.get("error", e["msg"]))
    return e["msg"][:1].lower() + e["msg"][1:]


def _show(v) -> str:
    text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def message(e: dict, where: str = "") -> str:
    """One line from one pydantic error record: ``key = value: what is valid``."""
    path = _path(e["loc"], table=e["type"] in ("rule", "union_tag_invalid"))
    if where:
        path = f"{where}.{path}" if path else where
    if e["type"] == "rule":
        ctx = e["ctx"]
        key = ctx.get("key")
        if key is not None:
            full = f"{path}.{key}" if path else key
            if ctx["value"] is None:
                return f"{full}: {ctx['why']}"
            return f"{full} = {_show(ctx['value'])}: {ctx['why']}"
        return f"{path or '(file)'}: {ctx['why']}"
    if e["type"] == "union_tag_invalid":  # a callable discriminator named after its key
        name = str(e["ctx"].get("discriminator", "")).strip("'").removesuffix("()")
        return f"{path}.{name} = {_show(e['ctx'].get('tag'))}: {_bound(e)}"
    if e["type"] in ("missing", "union_tag_not_found"):
        return f"{path}: {_bound(e)}"
    return f"{path} = {_show(e.get('input'))}: {_bound(e)}"


def _first(errors: list[dict]) -> dict:
    """The error to report: a rule or an unknown key before a type error of a union branch,
    and otherwise the first one pydantic found."""
    for e in errors:
        if e["type"] == "rule":
            return e
    return errors[0]


def validate(model: type[Schema], data: Any, *, where: str = "", error=ValueError, source=None):
    """``data`` checked against ``model``: the model instance, or ``error`` (the caller's
    error class) with one line naming the file ``source`` (if given), the key, the value and
    what is valid. ``where`` prefixes the keys (``"scene"`` gives ``scene.mu``)."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        line = message(_first(exc.errors(include_url=False)), where)
        raise error(f"{source}: {line}" if source else line) from None


def plain(obj: Any) -> Any:
    """A dataclass's fields (or any nesting of arrays, tuples and numpy scalars) as plain
    Python values, for :func:`validate` of an object made from Python."""
    if hasattr(obj, "__dataclass_fields__"):
        return {k: plain(getattr(obj, k)) for k in obj.__dataclass_fields__}
    if hasattr(obj, "tolist") and hasattr(obj, "dtype"):
        return obj.tolist()
    if isinstance(obj, tuple | list):
        return [plain(o) for o in obj]
    if isinstance(obj, dict):
        return {k: plain(v) for k, v in obj.items()}
    return obj


# --------------------------------------------------------------------------- docs and editors
def json_schema(model: type[Schema]) -> dict:
    """The JSON Schema (draft 2020-12) of a file, for editors (an infinite default, which JSON
    cannot hold, is written ``"inf"``, as TOML spells it)."""

    def finite(v):
        if isinstance(v, float) and not math.isfinite(v):
            return str(v)
        if isinstance(v, dict):
            return {k: finite(x) for k, x in v.items()}
        if isinstance(v, list):
            return [finite(x) for x in v]
        return v

    return finite(model.model_json_schema())


def json_schema_text(model: type[Schema]) -> str:
    """:func:`json_schema` as the text committed and printed (sorted keys, newline-ended)."""
    return json.dumps(json_schema(model), indent=1, sort_keys=True) + "\n"


def type_word(info) -> str:
    """A short type word (``number``, ``list of number``, ...) for one field of a schema."""
    return _schema_kind(info.annotation)


def _schema_kind(annotation) -> str:
    from pydantic import TypeAdapter

    try:
        js = TypeAdapter(annotation).json_schema()
    except Exception:  # noqa: BLE001 - a type the adapter cannot show: its name
        return getattr(annotation, "__name__", str(annotation))
    return _js_kind(js)


def _js_kind(js: dict) -> str:
    if "anyOf" in js:
        kinds = [_js_kind(s) for s in js["anyOf"] if s.get("type") != "null"]
        return " or ".join(dict.fromkeys(kinds))
    if "enum" in js:
        return " / ".join(json.dumps(v) for v in js["enum"])
    if "const" in js:
        return json.dumps(js["const"])
    t = js.get("type")
    if t == "array":
        inner = _js_kind(js.get("items", {})) if js.get("items") else "value"
        return f"list of {inner}"
    if t == "object" or "$ref" in js or "properties" in js:
        return "table"
    return {
        "number": "number",
        "integer": "integer",
        "boolean": "true/false",
        "string": "string",
    }.get(t, t or "any")


def range_text(info) -> str:
    """The bounds of one field of a schema (``> 0, <= 1``; a list's items' bounds as ``each
    >= 0``), or an empty string."""
    parts = _bounds(info.metadata)
    if not parts:
        items = _item_metadata(info.annotation)
        parts = [f"each {b}" for b in _bounds(items)]
    return ", ".join(parts)


def _item_metadata(annotation) -> list:
    """The constraints of a list's items (``list[Annotated[float, Field(ge=0)]]``), or []."""
    from typing import get_args, get_origin

    if get_origin(annotation) is not list or not get_args(annotation):
        return []
    item = get_args(annotation)[0]
    return [m for a in get_args(item)[1:] for m in getattr(a, "metadata", [a])]


def _bounds(metadata) -> list[str]:
    parts = []
    for m in metadata:
        for attr, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
            v = getattr(m, attr, None)
            if v is not None:
                parts.append(f"{sym} {v:g}" if isinstance(v, int | float) else f"{sym} {v}")
        n = getattr(m, "min_length", None)
        if n:
            parts.append(f"at least {n}")
    return parts


def default_text(value) -> str:
    """A default as a key table shows it: ``none``, ``(table)`` or the value in backticks."""
    if value is None:
        return "none"
    if isinstance(value, BaseModel):
        return "(table)"
    return f"`{json.dumps(value) if not isinstance(value, float) else f'{value:g}'}`"


def units_of(info) -> str:
    """The units declared for one field of a schema (empty if none)."""
    return (info.json_schema_extra or {}).get("units", "") if info.json_schema_extra else ""


def _default(info) -> str:
    if info.is_required():
        return "required"
    return default_text(info.get_default(call_default_factory=True))


def key_table(model: type[Schema], prefix: str = "", skip: tuple[str, ...] = ()) -> str:
    """The markdown table of a file's (or a table's) keys: key, type, default, range, units
    and what it is, from the schema (``prefix`` is prepended to the key names)."""
    rows = ["| key | type | default | range | units | meaning |", "|---|---|---|---|---|---|"]
    for name, info in model.model_fields.items():
        if name in skip:
            continue
        doc = (info.description or "").replace("|", "\\|")
        rows.append(
            f"| `{prefix}{name}` | {type_word(info)} | {_default(info)} | {range_text(info)} | "
            f"{units_of(info)} | {doc} |"
        )
    return "\n".join(rows)


# --------------------------------------------------------------------------- from a dataclass
_PLAIN_TYPES = {
    "float": Real,
    "int": Integer,
    "bool": Flag,
    "str": Text,
    "tuple": list[Real],
    "float | None": Real | None,
    "int | None": Integer | None,
}


def key(type_=None, doc: str = "", units: str | None = None, **constraints) -> dict:
    """One key of :func:`from_dataclass`'s table: its type (None: from the dataclass's
    annotation), documentation, units and constraints (``gt``, ``ge``, ``lt``, ``le``)."""
    return {"type": type_, "doc": doc, "units": units, "constraints": constraints}


def from_dataclass(cls, keys: dict[str, dict], *, name: str, base=None, rules=(), doc=None) -> type:
    """A :class:`Schema` for the fields of dataclass ``cls``: the defaults are the
    dataclass's own (so the Python API and the file cannot disagree), types, documentation,
    units and ranges come from ``keys`` (name -> :func:`key`; a field not listed gets the
    type of its annotation), and ``rules`` are ``model_validator(mode="after")`` functions
    of the cross-field rules; ``doc`` is the model's description (in its JSON Schema)."""
    from dataclasses import MISSING, fields

    from pydantic import create_model, model_validator

    spec = {}
    for f in fields(cls):
        if f.name.startswith("_") or not f.init:
            continue
        k = keys.get(f.name) or key()
        t = k["type"]
        if t is None:
            ann = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
            t = _PLAIN_TYPES.get(ann, Any)
        if f.default is not MISSING:
            default = list(f.default) if isinstance(f.default, tuple) else f.default
        elif f.default_factory is not MISSING:
            default = f.default_factory()
        else:
            default = ...
        spec[f.name] = (t, field(default, k["doc"], k["units"], **k["constraints"]))
    validators = {fn.__name__: model_validator(mode="after")(fn) for fn in rules}
    return create_model(
        name, __base__=base or Schema, __doc__=doc, __validators__=validators, **spec
    )
