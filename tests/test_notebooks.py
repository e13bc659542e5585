"""The notebooks of examples/ run (nbclient), show their plots inline and are stored without
outputs.

nbclient (with nbformat and ipykernel, in the ``test`` extra) executes each notebook in a
fresh Jupyter kernel, as a user's Jupyter would: a cell that raises fails the test with the
cell's traceback. The kernel is started without ``MPLBACKEND`` (which CI sets to Agg), so
matplotlib takes the notebook's inline backend: a plot must come back as an ``image/png``
output, which also checks that no module of ours forces a backend on import. The DEM in the
notebooks uses the kernels' feature sets of the test suite (2D frictional disks, the docs'
element tests), so only the first run of a set compiles.
"""

import json
import shutil
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
NOTEBOOKS = sorted(EXAMPLES.glob("*.ipynb"))
PLOTS = {  # notebook -> number of inline images it must show
    "01_element_test": 1,
    "02_coarse_grain_lammps": 1,
    "03_fit_card": 2,
    "04_continuum": 1,
    "05_waves": 1,
}


def test_every_notebook_is_listed():
    assert sorted(p.stem for p in NOTEBOOKS) == sorted(PLOTS)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_stored_without_outputs(path):
    book = json.loads(path.read_text())
    for k, cell in enumerate(book["cells"]):
        if cell["cell_type"] != "code":
            continue
        assert cell["outputs"] == [], f"{path.name} cell {k}: outputs stored"
        assert cell["execution_count"] is None, f"{path.name} cell {k}: execution count stored"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_and_plots_inline(path, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    work = tmp_path / "examples"
    shutil.copytree(EXAMPLES, work, ignore=shutil.ignore_patterns("*.ipynb", ".ipynb_checkpoints"))
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel chooses: inline
    book = nbformat.read(path, as_version=4)
    # after the notebook, its kernel tells the backend matplotlib ended up with
    book.cells.append(
        nbformat.v4.new_code_cell("import matplotlib; print(matplotlib.get_backend())")
    )
    client = nbclient.NotebookClient(
        book, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(work)}}
    )
    client.execute()
    images = [
        out
        for cell in book.cells
        if cell.cell_type == "code"
        for out in cell.outputs
        if out.output_type in ("display_data", "execute_result") and "image/png" in out["data"]
    ]
    assert len(images) >= PLOTS[path.stem], f"{path.name}: {len(images)} inline plots"
    backend = book.cells[-1].outputs[0]["text"].strip()
    assert "inline" in backend, f"{path.name}: matplotlib backend {backend!r}"
