"""The import rules of ``micromacro``: the coarse-graining library apart from the application.

Each library module, imported in a fresh interpreter (so other tests' imports do not count),
loads none of the engine, the application layer, the packages downstream, Dask or tqdm; and
the application (:mod:`micromacro.app`) reaches :mod:`dem` through its public API only (a scan
of its source: no private module or name of ``dem``, no private attribute of any object, none
of the engine arrays that :mod:`dem.layout` describes).
"""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "micromacro"
APP = PACKAGE / "app"
FORBIDDEN = ("dem", "micromacro.app", "constitutive", "continuum", "dask", "distributed", "tqdm")
# the arrays the engine shares with its compiled kernel (dem.layout: Param, Energy, Info)
ENGINE_ARRAYS = {"prm", "en", "info"}
# private names of the standard library the application may use
ALLOWED_PRIVATE = {("os", "_exit")}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


LIBRARY = sorted(_module_name(p) for p in PACKAGE.rglob("*.py") if APP not in p.parents)
APP_FILES = sorted(APP.rglob("*.py"))


def test_the_library_and_the_application_are_found():
    assert {"micromacro", "micromacro.cg", "micromacro.cg.stream", "micromacro.trajectory"} <= set(
        LIBRARY
    )
    assert not [m for m in LIBRARY if m.startswith("micromacro.app")]
    assert {p.name for p in APP_FILES} >= {"cli.py", "campaign.py", "demo.py", "probes.py"}


def _loaded(module: str) -> tuple[list[str], set[str]]:
    """(forbidden packages, packages of ours) that importing ``module`` loads, in a fresh
    interpreter."""
    code = f"import json, sys, {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = json.loads(out.stdout)
    bad = sorted({f for m in loaded for f in FORBIDDEN if m == f or m.startswith(f + ".")})
    ours = {m.split(".")[0] for m in loaded} & {"dem", "constitutive", "continuum", "contracts"}
    return bad, ours


def test_the_import_check_sees_a_forbidden_import():
    assert _loaded("tqdm.auto")[0] == ["tqdm"]


@pytest.mark.parametrize("module", LIBRARY)
def test_a_library_module_loads_no_application_engine_or_scheduler(module):
    bad, ours = _loaded(module)
    assert not bad, f"importing {module} loads {bad}"
    assert ours <= {"contracts"}, (module, ours)  # the contract tables are allowed


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _violations(source: str, label: str) -> list[str]:
    """``label:line: what`` for each private reach into ``dem`` in ``source``."""
    tree = ast.parse(source, filename=label)
    found = []

    def where(node):
        return f"{label}:{node.lineno}"

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "dem" and any(_private(p) for p in parts):
                    found.append(f"{where(node)}: import {alias.name}")
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            parts = node.module.split(".")
            if parts[0] == "dem" and (
                any(_private(p) for p in parts) or any(_private(a.name) for a in node.names)
            ):
                names = ", ".join(a.name for a in node.names)
                found.append(f"{where(node)}: from {node.module} import {names}")
        elif isinstance(node, ast.Attribute):
            owner = node.value.id if isinstance(node.value, ast.Name) else None
            if _private(node.attr) and (owner, node.attr) not in ALLOWED_PRIVATE:
                found.append(f"{where(node)}: {ast.unparse(node)}")
            elif node.attr in ENGINE_ARRAYS:
                found.append(f"{where(node)}: {ast.unparse(node)} (an engine array)")
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            # task strings ("module:function") and import_module arguments
            head = node.value.split(":")[0]
            if head.startswith("dem.") and any(_private(p) for p in head.split(".")):
                found.append(f"{where(node)}: {node.value!r}")
    return found


def test_the_scan_finds_what_it_forbids():
    src = (
        "import dem._kernel\nfrom dem.simulation import _levels\nfrom dem import _kernel\n"
        "x = sim.prm[0]\ny = sim._contacts_cache\nz = 'dem._kernel:run'\nos._exit(1)\n"
        "from dem.protocols import run_protocol\nk = sim.contact_stiffness()\n"
    )
    lines = sorted(int(v.split(":")[1]) for v in _violations(src, "probe.py"))
    assert lines == [1, 2, 3, 4, 5, 6]


@pytest.mark.parametrize("path", APP_FILES, ids=lambda p: p.name)
def test_the_application_uses_the_public_api_of_dem_only(path):
    assert not _violations(path.read_text(), str(path.relative_to(PACKAGE.parent)))


# --------------------------------------------------------------- the packages' import direction
ROOT = PACKAGE.parent
OURS = {"contracts", "dem", "micromacro", "constitutive", "continuum"}
# what each package may import of ours besides itself (data flows left to right)
MAY_IMPORT = {
    "contracts": set(),
    "dem": {"contracts"},
    "micromacro": {"contracts"},  # the library; micromacro.app is the front door, below
    "micromacro.app": OURS,
    "constitutive": {"contracts"},
    "continuum": {"constitutive", "contracts"},
}


def _package_of(path: Path) -> str:
    rel = path.relative_to(ROOT).parts
    return "micromacro.app" if rel[:2] == ("micromacro", "app") else rel[0]


def _imports_of_ours(source: str) -> set[str]:
    """Packages of ours that ``source`` imports anywhere (also inside functions): the top-level
    name, or ``micromacro.app`` for the application layer."""
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            if name.startswith("micromacro.app"):
                found.add("micromacro.app")
            elif name.split(".")[0] in OURS:
                found.add(name.split(".")[0])
    return found


SOURCES = sorted(p for pkg in OURS for p in (ROOT / pkg).rglob("*.py"))


def test_the_import_scan_sees_a_late_import():
    assert _imports_of_ours("def f():\n    from dem.scene import Scene\n") == {"dem"}
    assert _imports_of_ours("from micromacro import app\n") == {"micromacro", "micromacro.app"}


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_point_from_contacts_to_continuum(path):
    """dem, the micromacro library and constitutive import only contracts of ours, continuum
    only constitutive and contracts, and only micromacro.app (the application) everything."""
    package = _package_of(path)
    own = {package, package.split(".")[0]}
    bad = _imports_of_ours(path.read_text()) - MAY_IMPORT[package] - own
    assert not bad, f"{path.relative_to(ROOT)} ({package}) imports {sorted(bad)}"
