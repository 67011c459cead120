"""The notebooks in notebooks/: committed with their outputs stripped, and each one runs top
to bottom without an error and renders its figures inline.

Executing them is slow (each takes 1.5-3 minutes on the 2-core development machine, most of
it compiling the solves), so those tests are marked `slow`; the check that the committed
files carry no outputs is cheap and always runs.  The notebooks write their files under
$TETHER_JAX_NOTEBOOK_OUT (here a temporary folder) instead of out/notebooks/.
"""

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
CELL_TIMEOUT_S = 900  # one cell: the longest (a full tuning run) takes ~2.5 min here


def test_the_four_notebooks_exist():
    names = [p.name for p in NOTEBOOKS]
    assert names == [
        "01_reproduce_paper.ipynb",
        "02_monte_carlo.ipynb",
        "03_gain_tuning.ipynb",
        "04_explore.ipynb",
    ]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{path.name}: cell {i} has outputs"
            assert cell.execution_count is None, f"{path.name}: cell {i} has a count"
        assert "execution" not in cell.metadata, f"{path.name}: cell {i} has timings"
    text = "\n".join(c.source for c in nb.cells if c.cell_type == "markdown")
    assert "Settings" in text  # the clearly marked settings cell at the top


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, tmp_path, monkeypatch):
    from nbclient import NotebookClient

    monkeypatch.setenv("TETHER_JAX_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "agg")  # no display; `%matplotlib inline` overrides it
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(
        nb,
        timeout=CELL_TIMEOUT_S,
        kernel_name="python3",
        allow_errors=False,
        resources={"metadata": {"path": str(path.parent)}},
    )
    client.execute()  # raises CellExecutionError on the first failing cell
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 2, f"{path.name}: {len(images)} inline figure(s)"
