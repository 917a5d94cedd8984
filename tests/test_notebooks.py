"""The notebooks run top to bottom at their tiny size on the CPU (the committed ones are built from notebooks/build.py)."""

import importlib.util
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).parent.parent / "notebooks"


def _build_module():
    spec = importlib.util.spec_from_file_location("notebook_build", NOTEBOOKS / "build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


BUILD = _build_module()


@pytest.mark.parametrize("name", list(BUILD.NOTEBOOKS))
def test_committed_notebook_is_built_from_build_py(name):
    committed = nbformat.read(NOTEBOOKS / name, as_version=4)
    fresh = BUILD.build(name)
    assert [c.source for c in committed.cells] == [c.source for c in fresh.cells], f"run python notebooks/build.py ({name})"


@pytest.mark.slow
@pytest.mark.parametrize("name", list(BUILD.NOTEBOOKS))
def test_notebook_executes_tiny(name, monkeypatch, tmp_path):
    monkeypatch.setenv("DDPG_JAX_NOTEBOOK_SIZE", "tiny")
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = BUILD.build(name)
    NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert images, "every notebook shows at least one figure"
