"""The notebooks run top to bottom (a fresh kernel each, outputs not written back)."""

import os
import time
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from helpers import DATA, ROOT

NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
TIMES = {}


def test_the_four_notebooks_are_there():
    assert [p.name for p in NOTEBOOKS] == ["01_quickstart.ipynb", "02_pose_model.ipynb", "03_research.ipynb",
                                           "04_training.ipynb"]
    for path in NOTEBOOKS:  # committed without outputs
        nb = nbformat.read(path, as_version=4)
        assert all(not c.get("outputs") and c.get("execution_count") is None for c in nb.cells if c.cell_type == "code")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, monkeypatch):
    # the kernel inherits the environment: the test run's compilation cache and data folder
    monkeypatch.setenv("JAXMOC_CACHE", os.environ.get("JAXMOC_CACHE", str(ROOT / ".jax_cache")))
    monkeypatch.setenv("JAXMOC_DATA", str(DATA))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(path, as_version=4)
    start = time.perf_counter()
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    TIMES[path.name] = time.perf_counter() - start
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "every notebook shows at least one picture"
    if path.name == "01_quickstart.ipynb":  # the viewer page, inline: its whole HTML in an iframe
        pages = [o["data"]["text/html"] for o in outputs if "jaxmoc-data" in o.get("data", {}).get("text/html", "")]
        assert len(pages) == 1 and pages[0].startswith("<iframe srcdoc=")
    print(f"{path.name}: {TIMES[path.name]:.1f} s")
