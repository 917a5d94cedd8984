"""The shape of the code a reader meets: no function too long to read at once, a host loop that only loops."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LONGEST_FUNCTION = 80  # lines, docstring included
LONGEST_DRIVER = 300


def _functions(path: Path):
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node.name, node.end_lineno - node.lineno + 1


def test_no_function_of_the_package_or_the_environments_is_longer_than_80_lines():
    long = [f"{path.relative_to(ROOT)}:{name} ({lines} lines)"
            for path in sorted([*(ROOT / "ddpg_jax").rglob("*.py"), *(ROOT / "envs").rglob("*.py")])
            for name, lines in _functions(path) if lines > LONGEST_FUNCTION]
    assert not long, long


def test_the_driver_holds_the_loop_alone():
    assert len((ROOT / "ddpg_jax" / "driver.py").read_text().splitlines()) <= LONGEST_DRIVER
