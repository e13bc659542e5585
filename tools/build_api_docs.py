"""Write docs/api.md, the API reference, from the docstrings of the four packages.

    python tools/build_api_docs.py [OUTPUT]

Walks every public module of ``dem``, ``micromacro``, ``constitutive`` and ``continuum``
(names without a leading underscore) and lists its public classes and functions with their
signatures and docstrings. ``public_objects()`` is also used by the test that every public
function and class has a docstring.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import sys
from pathlib import Path

PACKAGES = ("contracts", "dem", "micromacro", "constitutive", "continuum")


def public_modules():
    for name in PACKAGES:
        pkg = importlib.import_module(name)
        yield pkg
        for info in pkgutil.walk_packages(pkg.__path__, prefix=name + "."):
            if any(part.startswith("_") for part in info.name.split(".")):
                continue
            yield importlib.import_module(info.name)


def public_objects(module):
    """(name, object) of the classes and functions defined in ``module`` and public."""
    for name, obj in vars(module).items():
        if name.startswith("_"):
            continue
        if not (inspect.isclass(obj) or inspect.isfunction(obj)):
            continue
        if getattr(obj, "__module__", None) != module.__name__:
            continue
        yield name, obj


def _signature(obj) -> str:
    fields = getattr(obj, "model_fields", None)
    if inspect.isclass(obj) and isinstance(fields, dict):
        # a pydantic schema: its keys (types, ranges and units are in its key table)
        return (
            "(" + ", ".join(k if f.is_required() else f"{k}=..." for k, f in fields.items()) + ")"
        )
    try:
        return str(inspect.signature(obj))
    except (TypeError, ValueError):
        return "(...)"


def render() -> str:
    out = [
        "# API reference",
        "",
        "Generated from the docstrings by `python tools/build_api_docs.py`; do not edit.",
        "",
    ]
    for mod in public_modules():
        objs = list(public_objects(mod))
        doc = inspect.getdoc(mod) or ""
        out += [f"## `{mod.__name__}`", ""]
        if doc:
            out += [doc.split("\n\n")[0], ""]
        for name, obj in objs:
            kind = "class" if inspect.isclass(obj) else "def"
            out += [f"### `{kind} {mod.__name__}.{name}{_signature(obj)}`", ""]
            out += ["```text", inspect.getdoc(obj) or "(no docstring)", "```", ""]
    return "\n".join(out)


if __name__ == "__main__":
    default = Path(__file__).parents[1] / "docs" / "api.md"
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else default
    target.write_text(render())
    print(f"wrote {target}")
