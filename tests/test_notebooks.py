"""The notebooks in notebooks/: the four expected ones exist, are committed without outputs,
open with a title cell, and execute top to bottom without writing into their working dir."""

from pathlib import Path

import nbformat
import pytest

FOLDER = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(FOLDER.glob("*.ipynb"))
EXPECTED = ["01_quickstart", "02_gp_models", "03_ablation", "04_guarantee"]


def test_the_expected_notebooks_exist():
    assert [p.stem for p in NOTEBOOKS] == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_committed_clean(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code, f"{path.name} has no code cell"
    dirty = [i for i, c in enumerate(nb.cells) if c.cell_type == "code"
             and (c.get("outputs") or c.get("execution_count") is not None)]  # fmt: skip
    assert not dirty, f"{path.name} is committed with outputs (cells {dirty})"
    first = nb.cells[0]
    assert first.cell_type == "markdown" and first.source.startswith("# "), (
        f"{path.name} does not open with a title cell"
    )
    assert "torch.set_num_threads(1)" in code[0].source, f"{path.name}: one thread, at the top"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path):
    from nbclient import NotebookClient  # jupyter's client: seconds to import, slow tier only

    nb = nbformat.read(path, as_version=4)
    NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": tmp_path}}
    ).execute()
    # every file a notebook writes goes to its own temporary directory, none to its working dir
    assert not list(tmp_path.iterdir()), sorted(p.name for p in tmp_path.iterdir())
