"""A run's spec from what the user wrote: a Python config file, then ``--set`` and the seed flags over it.

:func:`load_config_file` executes the file and reads its ``config``, ``sweep``, ``seeds``,
``sweep_mode``, ``tied``, ``name``, ``base_seed``, ``solve_threshold``, ``pbt`` and
``schedule`` (a misspelt name is refused, not ignored); :func:`parse_assignments` types
each ``--set FIELD=VALUE`` by its field; :func:`apply_overrides` puts them over the file's.
Everything wrong is a :class:`~ddpg_jax.run_spec.UsageError`: one line for the user, and
nothing has been written.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import json
import math
import os
import re
import runpy
import types
from pathlib import Path
from typing import Any, Mapping, Sequence

from ddpg_jax import pbt as pbt_lib
from ddpg_jax import renamed
from ddpg_jax.config import FIELDS, Config, ConfigError, check_field_name
from ddpg_jax.run_spec import RunSpec, UsageError

CONFIG_FILE_NAMES = ("config", "sweep", "seeds", "sweep_mode", "tied", "name", "base_seed", "solve_threshold", "pbt", "schedule")
_NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


# --------------------------------------------------------------------------- config files
def load_config_file(path: str | Path) -> RunSpec:
    """Execute a Python config file and read its ``config``, ``sweep``, ``seeds``, ... (see --help)."""
    path = Path(path)
    if not path.is_file():
        raise UsageError(f"config file {str(path)!r} {'is a directory' if path.is_dir() else 'does not exist'}")
    try:
        with _hard_exits_raise():
            namespace = runpy.run_path(str(path), run_name="__ddpg_jax_config__")
    except _HardExit as e:
        raise UsageError(f"{path} called os.{e.how}({e.code}) while it was read; a config file only defines config, sweep, seeds, ...") from None
    except SyntaxError as e:
        raise UsageError(f"{path}:{e.lineno}: syntax error: {e.msg}") from None
    except ConfigError as e:
        raise UsageError(f"{path}: {e}") from None
    except OSError as e:
        raise UsageError(f"cannot read config file {str(path)!r}: {e.strerror or e}") from None
    except SystemExit as e:  # exit() in a config file would otherwise end the program silently
        raise UsageError(f"{path} called exit({'' if e.code is None else repr(e.code)}) while it was read; "
                         "a config file only defines config, sweep, seeds, ...") from None
    except KeyboardInterrupt:
        raise UsageError(f"interrupted while reading {path} (KeyboardInterrupt)") from None
    except Exception as e:
        old = renamed.old_name_in(e)  # Config(members_per_chunk=4): say what it is called now
        raise UsageError(f"{path}: {renamed.message(old)}" if old else f"{path} raised {type(e).__name__}: {e}") from None
    except BaseException as e:  # e.g. GeneratorExit or a BaseException of its own: still bad input, not a crash
        raise UsageError(f"{path} raised {type(e).__name__}{f': {e}' if str(e) else ''} while it was read") from None
    _check_config_file_names(path, namespace)

    config = namespace.get("config")
    if config is None:
        raise UsageError(f"{path} defines no `config`; assign one, e.g. `config = ddpg_jax.Config(noise='ou')`")
    if not isinstance(config, Config):
        raise UsageError(f"{path}: `config` must be a ddpg_jax.Config, got {type(config).__name__}")
    sweep = namespace.get("sweep", {})
    if not isinstance(sweep, Mapping):
        raise UsageError(f"{path}: `sweep` must be a dict of field -> list of values, got {type(sweep).__name__}")
    sweep = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in sweep.items()}  # numpy arrays welcome
    spec = RunSpec(
        config=config,
        sweep=sweep,
        sweep_mode=_typed(path, namespace, "sweep_mode", str, "grid"),
        tied=dict(_typed(path, namespace, "tied", Mapping, {})),
        seeds=_typed(path, namespace, "seeds", int, 1),
        base_seed=_typed(path, namespace, "base_seed", int, 0),
        name=_typed(path, namespace, "name", str, _name_from_stem(path.stem)),
        solve_threshold=_typed(path, namespace, "solve_threshold", (int, float), None),
        pbt=_typed(path, namespace, "pbt", pbt_lib.PBT, None),
        schedule=_schedule(path, namespace.get("schedule")),
    )
    if spec.solve_threshold is not None and not math.isfinite(spec.solve_threshold):
        raise UsageError(f"{path}: `solve_threshold` must be a finite number, got {spec.solve_threshold!r}")
    if not _NAME_PATTERN.match(spec.name):
        raise UsageError(f"{path}: name {spec.name!r} must be letters, digits, '.', '_' or '-' (it names the run directory)")
    return spec


def _schedule(path: Path, value) -> pbt_lib.Schedule | None:
    """A config file's ``schedule``: a path to a JSON file (e.g. a PBT run's pbt_schedule.json), a dict, or a Schedule."""
    if value is None or isinstance(value, pbt_lib.Schedule):
        return value
    if isinstance(value, (str, os.PathLike)):
        try:
            value = json.loads(Path(value).read_text())
        except OSError as e:
            raise UsageError(f"{path}: cannot read schedule {str(value)!r}: {e.strerror or e}") from None
        except ValueError as e:
            raise UsageError(f"{path}: schedule {str(value)!r} is not JSON ({e})") from None
    try:
        return pbt_lib.Schedule.from_json(value)
    except ConfigError as e:
        raise UsageError(f"{path}: {e}") from None


class _HardExit(BaseException):
    """``os._exit`` or ``os.abort`` called by a config file, raised instead of ending the process."""

    def __init__(self, how: str, code: Any = ""):
        super().__init__(how, code)
        self.how, self.code = how, code


@contextlib.contextmanager
def _hard_exits_raise():
    """While a config file runs, ``os._exit`` and ``os.abort`` raise :class:`_HardExit` instead of ending the process.

    They end the process without unwinding, so no ``except`` sees them. The other way to
    catch them, running the file in a child process first, would run its side effects twice
    and pay a second interpreter's start (jax's import included) on every run; replacing the
    two functions for the file's run costs nothing and restores them however it ends.
    (A config file that kills its own process with a signal still can.)
    """
    saved = os._exit, os.abort

    def hard_exit(code):
        raise _HardExit("_exit", code)

    def abort():
        raise _HardExit("abort")

    os._exit, os.abort = hard_exit, abort
    try:
        yield
    finally:
        os._exit, os.abort = saved


def _name_from_stem(stem: str) -> str:
    """The default run name: the file's stem, with what cannot name a directory portably made '_'."""
    name = re.sub(r"[^A-Za-z0-9._-]", "_", stem).lstrip("._-")
    return name or "run"


def _typed(path, namespace, key, types_, default):
    value = namespace.get(key, default)
    if value is not default and (isinstance(value, bool) or not isinstance(value, types_)):
        want = types_.__name__ if isinstance(types_, type) else " or ".join(t.__name__ for t in types_)
        raise UsageError(f"{path}: `{key}` must be {want}, got {value!r}")
    return value


def _check_config_file_names(path, namespace) -> None:
    """A misspelt top-level name (``sweeps = ...``) would be silently ignored: refuse it."""
    for key, value in namespace.items():
        if key.startswith("_") or key in CONFIG_FILE_NAMES or isinstance(value, (types.ModuleType, type, types.FunctionType)):
            continue
        close = difflib.get_close_matches(key, CONFIG_FILE_NAMES, n=1, cutoff=0.8)
        if close:
            raise UsageError(f"{path} defines {key!r}, which is not read; did you mean {close[0]!r}?")


# --------------------------------------------------------------------------- --set
def parse_value(name: str, text: str) -> Any:
    """``text`` as a value of field ``name``, typed by the field's default."""
    if (why := renamed.message(name)) is not None:
        raise UsageError(f"--set {name}={text}: {why}")
    check_field_name(name)
    kind = type(FIELDS[name].default)
    try:
        if kind is bool:
            lowered = text.strip().lower()
            if lowered not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError
            return lowered in ("true", "1", "yes")
        if kind is int:
            try:
                return int(text)
            except ValueError:
                value = float(text)  # 1e5 is a fine way to write an int
                if not value.is_integer():
                    raise
                return int(value)
        if kind is float:
            return float(text)
        if kind is tuple:
            parts = [p for p in text.strip().strip("()[]").split(",") if p.strip()]
            if not parts:
                raise ValueError
            return tuple(int(p) for p in parts)
        return text
    except ValueError:
        example = {int: "an integer", float: "a number", tuple: "comma-separated integers, e.g. 64,64", bool: "true or false"}
        raise UsageError(f"--set {name}={text}: {name} takes {example.get(kind, kind.__name__)}") from None


def parse_assignments(assignments: Sequence[str]) -> dict[str, Any]:
    changes = {}
    for item in assignments:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise UsageError(f"--set {item!r}: expected field=value, e.g. --set batch_size=64")
        try:
            changes[name.strip()] = parse_value(name.strip(), text)
        except ConfigError as e:
            raise UsageError(f"--set {item}: {e}") from None
    return changes


def apply_overrides(spec: RunSpec, changes: Mapping[str, Any], seeds: int | None, base_seed: int | None = None) -> RunSpec:
    swept = sorted(set(changes) & set(spec.sweep))
    if swept:
        raise UsageError(f"--set {swept[0]} has no effect: the sweep sets {swept[0]} (edit the sweep instead)")
    try:
        config = spec.config.replace(**changes) if changes else spec.config
    except ConfigError as e:
        raise UsageError(f"invalid config: {e}") from None
    if config.eval_episodes == 0:  # allowed in Config for benchmarks; a run's summary is built from evaluations
        raise UsageError("eval_episodes=0 skips evaluation, which a run's summary and plots need; use eval_episodes >= 1")
    return dataclasses.replace(spec, config=config, seeds=spec.seeds if seeds is None else seeds,
                               base_seed=spec.base_seed if base_seed is None else base_seed)
