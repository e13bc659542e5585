"""The examples run: every ```python block of README.md and docs/*.md, in order, per page.

(A block fenced as ```py is a fragment, shown but not run.)"""

import os
import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parent.parent / "docs"
PAGES = [DOCS.parent / "README.md", *sorted(DOCS.glob("*.md"))]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


@pytest.fixture(autouse=True)
def _restore_protocol_registry():
    """A page may register a protocol (docs/architecture.md does): the registry is global,
    so it is restored after each page, and no other test of the same process sees it."""
    from dem.protocols.config import TYPES
    from dem.protocols.drivers import DRIVERS

    saved = dict(TYPES), dict(DRIVERS)
    yield
    for registry, old in zip((TYPES, DRIVERS), saved, strict=True):
        registry.clear()
        registry.update(old)


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_doc_examples_run(page, tmp_path, monkeypatch):
    blocks = BLOCK.findall(page.read_text())
    if not blocks:
        pytest.skip(f"{page.name} has no python examples")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    ns = {"__name__": f"docs_{page.stem}"}
    for k, code in enumerate(blocks):
        try:
            exec(compile(code, f"{page.name}[block {k}]", "exec"), ns)
        except Exception as e:  # pragma: no cover - the message is the report
            raise AssertionError(f"{page.name}, example {k} failed: {e!r}\n{code}") from e
    assert os.getcwd() == str(tmp_path)
