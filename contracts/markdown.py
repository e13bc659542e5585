"""The contract tables as Markdown, and the docs page kept equal to them.

``python -m contracts docs/contracts.md`` rewrites every table between the markers
``<!-- table: KEY -->`` and ``<!-- end table -->`` of that page from :mod:`contracts.table`;
a test checks that the page holds what :func:`render` makes now.
"""

from __future__ import annotations

import re
from pathlib import Path

from contracts.atomic import write_text_atomic
from contracts.table import CONTRACTS

MARKER = re.compile(r"(<!-- table: (\w+) -->\n)(.*?)(<!-- end table -->)", re.S)


def render(key: str) -> str:
    """The Markdown table of contract ``key`` (one row per variable)."""
    c = CONTRACTS[key]
    lead = "grid, " if key == "fields" else ""
    rows = [
        "| variable | dims | units 3D | units 2D | required | long name |",
        "|---|---|---|---|---|---|",
    ]

    def show(dims):
        return (lead + ", ".join(dims)).rstrip(", ") or "(scalar)"

    for v in c.variables.values():
        dims = " or ".join(show(x) for x in (v.dims, *v.alt_dims))
        if v.dims_2d is not None:
            dims += f" (2D: {show(v.dims_2d)})"
        rows.append(
            f"| `{v.name}` | {dims} | {v.units(3)} | {v.units(2)} | "
            f"{'yes' if v.required else ''} | {v.long_name.replace('|', chr(92) + '|')} |"
        )
    return "\n".join(rows) + "\n"


def update(path) -> bool:
    """Rewrite the marked tables of the page at ``path``; True if it changed."""
    path = Path(path)
    old = path.read_text()
    new = MARKER.sub(lambda m: m.group(1) + render(m.group(2)) + m.group(4), old)
    if new != old:
        write_text_atomic(path, new)
    return new != old


def tables(text: str) -> dict[str, str]:
    """``key -> table`` of the marked tables in a page's text."""
    return {m.group(2): m.group(3) for m in MARKER.finditer(text)}
