"""The API reference is complete: every public class and function has a docstring, and
docs/api.md is what tools/build_api_docs.py makes of them now."""

import inspect

import pytest


@pytest.fixture(scope="module")
def api(load_script):
    return load_script("tools/build_api_docs.py")


def test_every_public_object_has_a_docstring(api):
    missing = [
        f"{m.__name__}.{n}"
        for m in api.public_modules()
        for n, o in api.public_objects(m)
        if not inspect.getdoc(o)
    ]
    assert not missing, f"public objects without a docstring: {missing}"


def test_api_reference_is_current(api, repo_root):
    assert (repo_root / "docs" / "api.md").read_text() == api.render(), (
        "docs/api.md is stale: run python tools/build_api_docs.py"
    )
