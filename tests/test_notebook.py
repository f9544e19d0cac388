"""notebooks/walkthrough.ipynb: committed clean and current, and it runs top to bottom."""

from __future__ import annotations

import importlib.util

import nbformat
import pytest
from conftest import REPO

NOTEBOOK = REPO / "notebooks" / "walkthrough.ipynb"
STAGE_MODULES = ("calibration", "pipeline.track", "pipeline.align", "pipeline.reconstruct", "pipeline.fit",
                 "pipeline.error_budget", "pipeline.report")


def _generator():
    spec = importlib.util.spec_from_file_location("make_walkthrough", REPO / "notebooks" / "make_walkthrough.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_notebook_is_clean_and_matches_its_generator():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(not c.outputs and c.execution_count is None for c in code), "outputs committed"
    assert nb == _generator().build(), "walkthrough.ipynb is stale: run python notebooks/make_walkthrough.py"
    assert code[0].metadata.get("tags") == ["parameters"] and "DURATION_S" in code[0].source


def test_notebook_executes(tmp_path):
    """Runs the whole notebook (the parameter cell keeps it to the first seconds of the sample)."""
    from nbclient import NotebookClient

    for name in STAGE_MODULES:
        pytest.importorskip(name, reason=f"needs {name}")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    sample = nb.cells[1].source.split('SAMPLE = "')[1].split('"')[0]
    if not (REPO / "sample_data" / sample / "session" / "session.toml").exists():
        pytest.skip(f"needs sample_data/{sample}/session (python sample_data/make_samples.py)")
    client = NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(REPO)}})
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert sum("image/png" in o.get("data", {}) for o in outputs) >= 3, "the plots were drawn"
