"""No module of ``ddpg_jax`` or ``envs`` imports one that imports it back, deferred imports included.

The graph is read from the source with ``ast``: every ``import`` and ``from ... import``
statement of a file, at module level or inside a function, that names a module of these
packages is an edge to that module (``from pkg import name`` goes to ``pkg.name`` when that is
a module, else to ``pkg``'s ``__init__``). The parent packages that Python initialises on
the way to a submodule are not edges: every package's ``__init__`` re-exports its
submodules, which would otherwise make each of them a circle.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ddpg_jax", "envs")


def modules() -> dict[str, Path]:
    """Every module of PACKAGES by its dotted name (a package by its own name, for its ``__init__``)."""
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def imported(name: str, path: Path, known: set[str]) -> set[str]:
    """The modules of ``known`` that the file of module ``name`` imports anywhere in it."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    targets = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            candidates = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from . import x, from ..a import b
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            candidates = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        else:
            continue
        for candidate in candidates:
            while candidate and candidate not in known:  # import a.b.c of an attribute c: the module a.b
                candidate = candidate.rpartition(".")[0]
            if candidate and candidate != name:
                targets.add(candidate)
    return targets


def import_graph() -> dict[str, set[str]]:
    found = modules()
    return {name: imported(name, path, set(found)) for name, path in found.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as ``[a, b, ..., a]``, or None (depth-first search, three colours)."""
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = "done"
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_packages_import_graph_has_no_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_graph_sees_deferred_and_from_imports():
    """The reader itself: a function-level import, ``from pkg import module`` and ``import a.b`` are all edges."""
    graph = import_graph()
    assert "ddpg_jax.train" in graph["ddpg_jax.memory"]  # deferred, inside member_estimate
    assert "ddpg_jax.algorithms" in graph["ddpg_jax.train"]  # from ddpg_jax import algorithms
    assert "envs.swimmer" in graph["envs"]  # deferred, inside _swimmer
    assert "envs.planar_chain" in graph["envs.swimmer"]  # from envs import planar_chain
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_the_command_line_starts_without_gymnaxs_environments_and_gymnax_still_imports_whole():
    """``envs`` loads gymnax's base class and spaces alone (gymnax's package imports seaborn and SciPy's statistics
    through its Pong); a later ``import gymnax`` is the whole package, with the same classes. In a new process: this
    one has imported gymnax already."""
    import subprocess
    import sys

    probe = (
        "import sys\n"
        "import ddpg_jax.cli, envs\n"
        "print(sorted(m for m in ('gymnax', 'gymnax.environments', 'seaborn', 'scipy.stats') if m in sys.modules))\n"
        "binders = lambda: sum(type(f).__name__ == '_BindOnImport' for f in sys.meta_path)\n"
        "envs.base.gymnax_base()  # as each environment module calls it\n"
        "print(binders())\n"
        "import gymnax\n"
        "print(binders())\n"
        "from gymnax.environments import environment, spaces\n"
        "env, params = gymnax.make('Pendulum-v1')\n"
        "print(issubclass(envs.MountainCarContinuous, environment.Environment), gymnax.environments.spaces is spaces,\n"
        "      isinstance(env.action_space(params), spaces.Box), isinstance(envs.make('MountainCarContinuous-v0')[0], environment.Environment))\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == ["[]", "1", "0", "True True True True"]  # one finder, gone once it has bound them
