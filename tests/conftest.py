"""The test suite's two tiers and its one compile cache.

* ``python -m pytest -n 2`` runs the quick tier: every test not marked ``slow``, the loop a
  contributor runs between two edits;
* ``python -m pytest -n 2 --all`` runs the whole suite: what CI runs, the README's command.
  (``-m EXPRESSION`` picks tests by marker as usual, and then takes precedence.)

Compiled programs are kept on disk in one place for every test module and for every
command-line process a test starts (``JAX_COMPILATION_CACHE_DIR`` is exported to them), so
each program compiles once per machine, not once per module or process: every program, not only
those that take JAX's default second to compile, since many processes compile the same small ones.

The suite's processes, and every Python process they start, compile the same code in less time than
a user's process would: the CPU's threefry hash lowered unrolled, as JAX lowers it on GPUs, instead of
as a five-step loop (``tests/startup/sitecustomize.py``), and XLA's CPU code generation without its
fusion emitters (``SUITE_XLA_FLAGS``). Random draws keep their bits (``tests/test_conftest.py``), but
XLA fuses and rounds some float arithmetic differently, so a run of thousands of steps ends in numbers
a user's process matches to float rounding, not to the last bit. What the tests check does not depend on
that: each compares runs of the suite's own processes, or holds to a tolerance. A test that compares
with numbers written by a user's process starts its process as a user's (``as_a_user_would``), and
``--xla-defaults`` runs the whole suite as a user's processes: CI's second run does.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import jax

# XLA's CPU code generation without its fusion emitters: a trainer's chunk compiles in about two thirds of the time
# (benchmarks/RESULTS.md, the test suite).
SUITE_XLA_FLAGS = "--xla_cpu_use_fusion_emitters=false"
STARTUP = Path(__file__).parent / "startup"  # first on the PYTHONPATH of the processes the tests start
XLA_CACHE = Path(os.environ.get("JAX_COMPILATION_CACHE_DIR") or Path(tempfile.gettempdir()) / "ddpg_jax_test_xla_cache")


def pytest_addoption(parser):
    parser.addoption("--all", action="store_true", help="the whole suite: the slow tests too")
    parser.addoption("--xla-defaults", action="store_true",
                     help="compile as a user's process does: JAX's own threefry lowering and XLA's default flags")


def pytest_configure(config):
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(XLA_CACHE)  # the command-line processes the tests start
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    jax.config.update("jax_compilation_cache_dir", str(XLA_CACHE))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    if config.getoption("--xla-defaults"):
        return
    if SUITE_XLA_FLAGS not in os.environ.get("XLA_FLAGS", "") and _xla_accepts(SUITE_XLA_FLAGS):
        os.environ["XLA_FLAGS"] = xla_flags(SUITE_XLA_FLAGS)  # before this process's backend starts; its children too
    os.environ["PYTHONPATH"] = os.pathsep.join([str(STARTUP), *_paths_but_startup(os.environ)])  # the processes the tests start
    unroll_threefry_on_the_cpu()


def _load_startup():
    spec = importlib.util.spec_from_file_location("suite_startup", STARTUP / "sitecustomize.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


unroll_threefry_on_the_cpu = _load_startup().unroll_threefry_on_the_cpu


def _xla_accepts(flags: str) -> bool:
    """Whether this jax's XLA knows ``flags`` (it aborts a process on one it does not know)."""
    probe = subprocess.run([sys.executable, "-c", "import jax; jax.devices('cpu')"], capture_output=True, timeout=120,
                           env={**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"})
    return probe.returncode == 0


def xla_flags(*extra: str) -> str:
    """``XLA_FLAGS`` for a process a test starts: this process's (the suite's) and ``extra`` (a number of host devices)."""
    return " ".join([*os.environ.get("XLA_FLAGS", "").split(), *extra])


def _paths_but_startup(env) -> list[str]:
    """``env``'s ``PYTHONPATH`` entries, without the suite's start-up folder."""
    return [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p and Path(p).resolve() != STARTUP.resolve()]


def as_a_user_would(env: dict) -> dict:
    """``env`` for a process that starts as a user's would: without the suite's start-up on its ``PYTHONPATH`` or its
    XLA flags."""
    paths, flags = _paths_but_startup(env), [f for f in env.get("XLA_FLAGS", "").split() if f != SUITE_XLA_FLAGS]
    env = {k: v for k, v in env.items() if k not in ("PYTHONPATH", "XLA_FLAGS")}
    if paths:
        env["PYTHONPATH"] = os.pathsep.join(paths)
    if flags:
        env["XLA_FLAGS"] = " ".join(flags)
    return env


def pytest_collection_modifyitems(config, items):
    if config.getoption("--all") or config.getoption("markexpr"):
        return
    slow = [item for item in items if item.get_closest_marker("slow")]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if not item.get_closest_marker("slow")]
