"""Run by Python at the start of every process the test suite starts (``tests/conftest.py`` puts this folder first on
their ``PYTHONPATH``), and loaded by ``conftest.py`` for the test processes themselves: once ``jax`` is imported, the
CPU's threefry hash is lowered unrolled, as JAX lowers it on GPUs, instead of as a five-step loop. It is the same
integer arithmetic, so the same random bits (``tests/test_conftest.py`` checks them), and XLA's CPU backend compiles a
trainer's ``init``, which draws every network's parameters, in about half the time. jax is not imported here: a
process imports it when it would anyway, after setting what it reads at import."""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys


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


class _AfterJaxIsImported(importlib.abc.MetaPathFinder):
    """Finds ``jax`` as Python would, and registers the lowering as soon as the package has been executed."""

    def find_spec(self, name, path=None, target=None):
        if name != "jax":
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is not None and spec.loader is not None:
            execute = spec.loader.exec_module

            def exec_module(module):
                execute(module)
                unroll_threefry_on_the_cpu()

            spec.loader.exec_module = exec_module
        return spec


def _run_the_next_sitecustomize() -> None:
    """This file shadows any other ``sitecustomize`` (a distribution's): that one still runs, as it would have."""
    here = os.path.dirname(os.path.abspath(__file__))
    rest = [p for p in sys.path if os.path.abspath(p or os.curdir) != here]
    spec = importlib.machinery.PathFinder.find_spec("sitecustomize", rest)
    if spec is not None and spec.loader is not None and os.path.abspath(spec.origin or "") != os.path.abspath(__file__):
        spec.loader.exec_module(importlib.util.module_from_spec(spec))


if __name__ == "sitecustomize":  # Python's start-up, not conftest.py's import
    if "jax" in sys.modules:
        unroll_threefry_on_the_cpu()
    else:
        sys.meta_path.insert(0, _AfterJaxIsImported())
    _run_the_next_sitecustomize()
