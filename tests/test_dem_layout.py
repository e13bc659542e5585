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
    assert {"run", "rebuild_only", "forces", "_rebuild"} <= set(names)


def test_the_shared_part_has_no_feature_flags():
    """What every kernel imports from :mod:`dem._kernel_shared` (compiled once for all
    feature sets) reads no feature flag and no layout constant of the head: whatever it
    depends on is passed in as an argument."""
    import ast

    src = kernels._SHARED.read_text()
    flags = set(Features.__dataclass_fields__)
    head = {n for n in vars(kernels.get_kernel(Features(DIM=2))) if n.isupper()}
    used = {n.id for n in ast.walk(ast.parse(src)) if isinstance(n, ast.Name)}
    assert not used & (flags | head)
    assert kernels._SHARED_IMPORT in kernels.template_source()
    # two feature sets call the one function (its flags are arrays, not constants, so that
    # Numba compiles it once: one signature for all, checked when the change was measured)
    a = kernels.get_kernel(Features(DIM=2))
    b = kernels.get_kernel(Features(DIM=3, FRICTION=True, WALLS=True))
    assert a.rebuild is b.rebuild is kernels.shared_module().rebuild
    assert a._REBUILD_FLAGS.dtype == b._REBUILD_FLAGS.dtype == "int64"


def test_each_part_imports_on_its_own():
    """A part is a module of its own (its import block names what it uses of the others)."""
    import importlib

    for part in kernels.PARTS:
        importlib.import_module(f"dem._kernel_parts.{part}")
