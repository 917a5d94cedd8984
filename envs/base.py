"""What every environment module may share without importing the registry (``envs/__init__.py``) back."""

import contextlib
import importlib.abc
import importlib.machinery
import importlib.util
import io
import re
import sys
from pathlib import Path

# MuJoCo MJX's import (brax's too, which imports it) prints these for its optional Warp backend,
# which this project never uses: on every Swimmer run, two lines that read like errors.
_OPTIONAL_BACKEND_NOISE = re.compile(r"^Failed to import (mujoco_)?warp: ")


class EnvWarning(UserWarning):
    """A warning of an environment's own, one line (the command line prints it as one ``warning:`` line)."""


@contextlib.contextmanager
def without_optional_backend_noise():
    """Import inside this block: MJX's "Failed to import warp" lines are dropped, anything else it prints is kept."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):
            yield
    finally:
        kept = [line for line in captured.getvalue().splitlines(keepends=True) if not _OPTIONAL_BACKEND_NOISE.match(line)]
        sys.stdout.write("".join(kept))


_GYMNAX_BASE = ("environment", "spaces")


def gymnax_base():
    """gymnax's ``environment`` and ``spaces`` modules: the base class and spaces of every environment here.

    Loaded as themselves (``gymnax.environments.environment`` and ``.spaces``) but without gymnax's package
    ``__init__``, which imports every environment gymnax ships: its Pong imports seaborn and SciPy's statistics, which
    nothing here needs, into every process that imports an environment. A later ``import gymnax`` finds the two
    modules already loaded, so its classes and ours are the same classes. Where gymnax is imported already, or its
    files are not where a package keeps them, this is an ordinary import.
    """
    names = {short: f"gymnax.environments.{short}" for short in _GYMNAX_BASE}
    if all(name in sys.modules for name in names.values()):  # every call after the first, or gymnax imported whole
        return tuple(sys.modules[name] for name in names.values())
    spec = None if "gymnax" in sys.modules else importlib.util.find_spec("gymnax")  # finds, does not import
    folder = spec and spec.submodule_search_locations and Path(spec.submodule_search_locations[0]) / "environments"
    if not folder or not all((folder / f"{short}.py").is_file() for short in names):
        from gymnax.environments import environment, spaces

        return environment, spaces
    sys.meta_path.insert(0, _BindOnImport())
    for short, name in names.items():
        if name not in sys.modules:
            module_spec = importlib.util.spec_from_file_location(name, folder / f"{short}.py")
            module = importlib.util.module_from_spec(module_spec)
            sys.modules[name] = module
            try:
                module_spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[name]
                raise
    return tuple(sys.modules[name] for name in names.values())


class _BindOnImport(importlib.abc.MetaPathFinder):
    """When ``gymnax.environments`` is imported after all, it gets the modules :func:`gymnax_base` loaded as its
    attributes, as their ordinary import would have given it."""

    def find_spec(self, name, path, target=None):
        if name != "gymnax.environments":
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is not None and spec.loader is not None:
            exec_module = spec.loader.exec_module

            def bind_then_exec(module):
                for child in _GYMNAX_BASE:
                    setattr(module, child, sys.modules[f"gymnax.environments.{child}"])
                exec_module(module)

            spec.loader.exec_module = bind_then_exec
        return spec
