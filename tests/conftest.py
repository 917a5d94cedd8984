"""The test suite's two tiers and its one compile cache.

* ``python -m pytest -n 2`` runs the quick tier: every test not marked ``slow``, the loop a
  contributor runs between two edits;
* ``python -m pytest -n 2 --all`` runs the whole suite: what CI runs, the README's command.
  (``-m EXPRESSION`` picks tests by marker as usual, and then takes precedence.)

Compiled programs are kept on disk in one place for every test module and for every
command-line process a test starts (``JAX_COMPILATION_CACHE_DIR`` is exported to them), so
each program compiles once per machine, not once per module or process: every program, not only
those that take JAX's default second to compile, since many processes compile the same small ones.

The test processes lower the CPU's threefry hash unrolled, as JAX does on GPUs, instead of as a
five-step loop: the same integer arithmetic, so the same bits (``tests/test_conftest.py`` checks
both), and XLA's CPU backend compiles a trainer's ``init``, which draws every network's parameters,
in about half the time.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import jax

XLA_CACHE = Path(os.environ.get("JAX_COMPILATION_CACHE_DIR") or Path(tempfile.gettempdir()) / "ddpg_jax_test_xla_cache")


def pytest_addoption(parser):
    parser.addoption("--all", action="store_true", help="the whole suite: the slow tests too")


def pytest_configure(config):
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(XLA_CACHE)  # the command-line processes the tests start
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    jax.config.update("jax_compilation_cache_dir", str(XLA_CACHE))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    unroll_threefry_on_the_cpu()


def unroll_threefry_on_the_cpu() -> bool:
    """JAX's GPU lowering of threefry for the CPU too (its private module: where it has moved, nothing changes)."""
    try:
        from jax._src.interpreters import mlir
        from jax._src.random import threefry2x32
    except ImportError:
        return False
    rule = getattr(threefry2x32, "_threefry2x32_lowering_rule", None)
    if rule is None:
        return False
    mlir.register_lowering(threefry2x32.threefry2x32_p, rule, platform="cpu")
    return True


def pytest_collection_modifyitems(config, items):
    if config.getoption("--all") or config.getoption("markexpr"):
        return
    slow = [item for item in items if item.get_closest_marker("slow")]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if not item.get_closest_marker("slow")]
