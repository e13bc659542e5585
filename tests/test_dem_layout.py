"""The array layout shared by the driver and the compiled kernel is defined once
(:mod:`dem.layout`): the template's constants are the generated ones, the slots are distinct
and dense, and a generated kernel carries them."""

from __future__ import annotations

from dem import kernels
from dem.kernels import Features, get_kernel
from dem.layout import NEN, NINFO, NPRM, Energy, Info, Param, Status


def _template_block() -> str:
    src = kernels._TEMPLATE.read_text()
    a = src.index(kernels._LAYOUT_BEGIN) + len(kernels._LAYOUT_BEGIN)
    return src[a : src.index(kernels._LAYOUT_END)].strip()


def test_the_template_block_is_the_generated_layout():
    """Edit dem/layout.py, then paste ``dem.kernels.layout_block()`` into the template."""
    assert _template_block() == kernels.layout_block()


def test_slots_are_dense_and_distinct():
    assert sorted(map(int, Param)) == list(range(NPRM))
    assert sorted(map(int, Status)) == list(range(len(Status)))
    slots = sorted(int(e) for e in Energy if e is not Energy.XW) + list(range(Energy.XW, 15))
    assert sorted(slots) == list(range(NEN))  # XW spans 9 slots (a d x d sum, d <= 3)
    assert max(map(int, Info)) < NINFO


def test_a_generated_kernel_carries_the_layout():
    k = get_kernel(Features(DIM=2, FRICTION=True))
    for m in Param:
        assert getattr(k, f"P_{m.name}") == int(m)
    for m in Energy:
        assert getattr(k, f"E_{m.name}") == int(m)
    for m in Status:
        assert getattr(k, m.name) == int(m)
    for m in Info:
        assert getattr(k, f"I_{m.name}") == int(m)
    assert (k.NPRM, k.NEN, k.NINFO) == (NPRM, NEN, NINFO)


def test_the_parts_put_together_define_each_function_once():
    """Every module of ``dem/_kernel_parts`` is a part of the template, and the assembled
    template has no import blocks left and no function defined twice."""
    import ast

    files = {p.stem for p in kernels._PARTS_DIR.glob("*.py")} - {"__init__"}
    assert files == set(kernels.PARTS)
    src = kernels.template_source()
    assert kernels._IMPORTS_BEGIN not in src
    names = [n.name for n in ast.parse(src).body if isinstance(n, ast.FunctionDef)]
    assert len(names) == len(set(names))
    assert {"run", "rebuild_only", "forces", "build_neighbors"} <= set(names)


def test_each_part_imports_on_its_own():
    """A part is a module of its own (its import block names what it uses of the others)."""
    import importlib

    for part in kernels.PARTS:
        importlib.import_module(f"dem._kernel_parts.{part}")
