"""The test suite's two tiers and its one compile cache.

* ``python -m pytest -n 2`` runs the quick tier: every test not marked ``slow``, the loop a
  contributor runs between two edits;
* ``python -m pytest -n 2 --all`` runs the whole suite: what CI runs, the README's command.
  (``-m EXPRESSION`` picks tests by marker as usual, and then takes precedence.)

Compiled programs are kept on disk in one place for every test module and for every
command-line process a test starts (``JAX_COMPILATION_CACHE_DIR`` is exported to them), so
each program compiles once per machine, not once per module or process: every program, not only
those that take JAX's default second to compile, since many processes compile the same small ones.

The test processes, and every Python process they start, lower the CPU's threefry hash unrolled, as
JAX does on GPUs, instead of as a five-step loop: the same bits, in less compile time
(``tests/startup/sitecustomize.py`` says how, ``tests/test_conftest.py`` checks it).
"""

from __future__ import annotations

import importlib.util
import os
import tempfile
from pathlib import Path

import jax

STARTUP = Path(__file__).parent / "startup"  # first on the PYTHONPATH of the processes the tests start
XLA_CACHE = Path(os.environ.get("JAX_COMPILATION_CACHE_DIR") or Path(tempfile.gettempdir()) / "ddpg_jax_test_xla_cache")


def pytest_addoption(parser):
    parser.addoption("--all", action="store_true", help="the whole suite: the slow tests too")


def pytest_configure(config):
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(XLA_CACHE)  # the command-line processes the tests start
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    jax.config.update("jax_compilation_cache_dir", str(XLA_CACHE))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    paths = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p and Path(p).resolve() != STARTUP.resolve()]
    os.environ["PYTHONPATH"] = os.pathsep.join([str(STARTUP), *paths])  # the processes the tests start
    unroll_threefry_on_the_cpu()


def _load_startup():
    spec = importlib.util.spec_from_file_location("suite_startup", STARTUP / "sitecustomize.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


unroll_threefry_on_the_cpu = _load_startup().unroll_threefry_on_the_cpu


def without_startup(env: dict) -> dict:
    """``env`` for a process that starts as a user's would: without the suite's start-up on its ``PYTHONPATH``."""
    env = dict(env)
    paths = [p for p in env.pop("PYTHONPATH", "").split(os.pathsep) if p and Path(p).resolve() != STARTUP.resolve()]
    return {**env, "PYTHONPATH": os.pathsep.join(paths)} if paths else env


def pytest_collection_modifyitems(config, items):
    if config.getoption("--all") or config.getoption("markexpr"):
        return
    slow = [item for item in items if item.get_closest_marker("slow")]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if not item.get_closest_marker("slow")]
