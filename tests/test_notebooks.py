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


def _run_install_cell(monkeypatch, cwd: Path, repository: str | None) -> list:
    """The notebooks' install cell where ddpg_jax is missing: the pip commands it runs (recorded, not run)."""
    import subprocess

    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ddpg_jax" else real_find_spec(name, *a))
    commands = []
    monkeypatch.setattr(subprocess, "run", lambda command, **kwargs: commands.append(command))
    monkeypatch.chdir(cwd)
    if repository is None:
        monkeypatch.delenv("DDPG_JAX_REPOSITORY", raising=False)
    else:
        monkeypatch.setenv("DDPG_JAX_REPOSITORY", repository)
    exec(BUILD.INSTALL, {})
    return commands


def test_install_cell_installs_the_clone_it_runs_in(monkeypatch):
    commands = _run_install_cell(monkeypatch, NOTEBOOKS, repository="git+https://example.invalid/ddpg-jax")
    assert [c[-1] for c in commands] == [str(NOTEBOOKS.parent)]  # the clone, not the variable


def test_install_cell_outside_a_clone_uses_the_repository_or_says_what_to_set(monkeypatch, tmp_path):
    assert [c[-1] for c in _run_install_cell(monkeypatch, tmp_path, "git+https://example.invalid/ddpg-jax")] == [
        "git+https://example.invalid/ddpg-jax"]
    with pytest.raises(SystemExit, match="set os.environ\\['DDPG_JAX_REPOSITORY'\\]") as info:
        _run_install_cell(monkeypatch, tmp_path, repository=None)
    assert "\n" not in str(info.value)


def test_rebuilding_keeps_a_real_runs_outputs(tmp_path):
    """``build.py`` without --execute keeps the committed outputs of unchanged cells, and the
    install cell's (the card a run printed) whatever its source; a changed cell loses its own."""
    name = "01_quickstart.ipynb"
    committed = nbformat.read(NOTEBOOKS / name, as_version=4)
    edited = BUILD.build(name)
    edited.cells[1].source += "\n# an edited install line"
    edited.cells[3].source += "\n# an edited cell"
    BUILD._carry_outputs(NOTEBOOKS / name, edited)
    assert edited.cells[1].outputs == committed.cells[1].outputs and committed.cells[1].outputs  # the card stays
    assert edited.cells[4].outputs == committed.cells[4].outputs and committed.cells[4].outputs
    assert committed.cells[3].outputs and not edited.cells[3].outputs  # its source changed: its old outputs would mislead
