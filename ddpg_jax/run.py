"""The command line: ``python -m ddpg_jax.run config.py [options]`` trains a population into a run directory.

Everything the user gives is checked before anything is written: a bad config file,
an unknown or mistyped field, a value out of range (or not a finite float32), a sweep
over a static field, a population that cannot fit the device even one member at a
time, an existing run directory, an ``--out`` that is not a place for a new one or a
bad ``--resume`` prints one ``error: ...`` line on stderr and exits with status 2,
leaving no directory behind. The run directory is then claimed atomically and locked
while this process writes it (:mod:`ddpg_jax.run_dir`); the population is sliced to fit
the device (:mod:`ddpg_jax.memory`). Ctrl-C stops a run at its last checkpoint, SIGTERM
and ``--time-limit`` at the next chunk boundary with a checkpoint; both exit with
status 130, and ``--resume RUN_DIR`` continues the run with the same results as an
uninterrupted one. A run that finishes with diverged members (non-finite losses or
parameters) says so in a last warning line and exits with status 3.

The pieces are in their own modules: the host loop in :mod:`ddpg_jax.driver`, the
checkpoint IO in :mod:`ddpg_jax.checkpoint`, the tables, summary and plots in
:mod:`ddpg_jax.outputs`, a run's spec and its ``config.json`` in :mod:`ddpg_jax.run_dir`. This module only parses, validates and wires them.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import math
import os
import re
import runpy
import signal
import sys
import time
import types
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence, TextIO

import numpy as np

from ddpg_jax import checkpoint, driver, loggers, memory, outputs, sharding
from ddpg_jax.config import FIELDS, STATIC_FIELDS, SWEEPABLE_FIELDS, Config, ConfigError, check_field_name, field_doc
from ddpg_jax.population import Population
from ddpg_jax.run_dir import RunLock, RunSpec, UsageError, check_out_dir, claim, default_run_dir, lock, read_run_dir

EXIT_USAGE = 2
EXIT_DIVERGED = 3  # finished, every result written, but some members' losses or parameters became non-finite
EXIT_INTERRUPTED = 130
CONFIG_FILE_NAMES = ("config", "sweep", "seeds", "sweep_mode", "tied", "name", "base_seed", "solve_threshold")
_NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


# --------------------------------------------------------------------------- config files
def load_config_file(path: str | Path) -> RunSpec:
    """Execute a Python config file and read its ``config``, ``sweep``, ``seeds``, ... (see --help)."""
    path = Path(path)
    if not path.is_file():
        raise UsageError(f"config file {str(path)!r} {'is a directory' if path.is_dir() else 'does not exist'}")
    try:
        namespace = runpy.run_path(str(path), run_name="__ddpg_jax_config__")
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
        raise UsageError(f"{path} raised {type(e).__name__}: {e}") from None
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
    )
    if spec.solve_threshold is not None and not math.isfinite(spec.solve_threshold):
        raise UsageError(f"{path}: `solve_threshold` must be a finite number, got {spec.solve_threshold!r}")
    if not _NAME_PATTERN.match(spec.name):
        raise UsageError(f"{path}: name {spec.name!r} must be letters, digits, '.', '_' or '-' (it names the run directory)")
    return spec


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


def apply_overrides(spec: RunSpec, changes: Mapping[str, Any], seeds: int | None) -> RunSpec:
    swept = sorted(set(changes) & set(spec.sweep))
    if swept:
        raise UsageError(f"--set {swept[0]} has no effect: the sweep sets {swept[0]} (edit the sweep instead)")
    try:
        config = spec.config.replace(**changes) if changes else spec.config
    except ConfigError as e:
        raise UsageError(f"invalid config: {e}") from None
    if config.eval_episodes == 0:  # allowed in Config for benchmarks; a run's summary is built from evaluations
        raise UsageError("eval_episodes=0 skips evaluation, which a run's summary and plots need; use eval_episodes >= 1")
    return dataclasses.replace(spec, config=config, seeds=spec.seeds if seeds is None else seeds)


# --------------------------------------------------------------------------- run directories
def claim_run_dir(plan: "_Plan", force: bool) -> RunLock | None:
    """Create (a new run) or take (a resume) the run directory and lock it: the first write of a run.

    A directory that cannot be used as asked raises :class:`~ddpg_jax.run_dir.RunDirError`, a usage error."""
    if not sharding.is_writer():  # in a multi-host run, process 0 writes; the others only compute
        plan.run_dir = plan.run_dir or default_run_dir(plan.spec.name)
        return None
    if plan.resuming:
        return lock(plan.run_dir)
    plan.run_dir, held = claim(plan.run_dir, force, plan.spec.name)
    return held


def _population(spec: RunSpec) -> Population:
    try:
        return spec.population()
    except ConfigError as e:
        raise UsageError(str(e)) from None


def _trainer(config: Config):
    """Build the trainer now (cheap: nothing compiles yet) so that a bad environment fails before any write."""
    from ddpg_jax.train import make_train

    try:
        return make_train(config)
    except (ValueError, KeyError) as e:
        raise UsageError(f"cannot build environment {config.env!r}: {e}") from None


# --------------------------------------------------------------------------- progress
class ProgressBar:
    """A one-line text progress bar, redrawn once per chunk: the driver's ``progress_fn``.

    On a terminal the line is redrawn in place; elsewhere (a log file, CI) each update
    is a new line.
    """

    def __init__(self, stream: TextIO | None = None, width: int = 24):
        self.stream = stream or sys.stderr
        self.width = width
        self.started = time.perf_counter()
        self.in_place = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._drawn = False

    def __call__(self, step: int, metrics: Mapping[str, Any]) -> None:
        done = metrics["agent_steps"] / metrics["agent_steps_total"]
        elapsed = time.perf_counter() - self.started
        this_run = (metrics["agent_steps"] - metrics["agent_steps_start"]) / metrics["agent_steps_total"]
        filled = int(round(done * self.width))
        parts = [f"[{'#' * filled}{'-' * (self.width - filled)}] {done:4.0%}"]
        if metrics["num_slices"] > 1:
            parts.append(f"slice {metrics['slice'] + 1}/{metrics['num_slices']}")
        parts += [
            f"{metrics['env_steps']:,}/{metrics['env_steps_total']:,} env steps",
            f"{_si(metrics['time/agent_steps_per_second'])} agent-steps/s",
            f"eval {_fixed(metrics['eval/episode_return'])}",
            f"train {_fixed(metrics['train/episode_return'])}",
            *([f"{metrics['diverged']:,} of {metrics['members_total']:,} diverged"] if metrics.get("diverged") else []),
            f"{_clock(elapsed)} elapsed, ETA {_clock(elapsed * (1 - done) / this_run) if this_run else '?'}",
        ]
        self._write(" | ".join(parts))

    def note(self, text: str) -> None:
        self._write(text)

    def close(self) -> None:
        if self.in_place and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
        self._drawn = False

    def _write(self, line: str) -> None:
        self.stream.write(f"\r{line}\033[K" if self.in_place else line + "\n")
        self.stream.flush()
        self._drawn = True


def _si(x: float) -> str:
    for unit, scale in (("M", 1e6), ("k", 1e3)):
        if abs(x) >= scale:
            return f"{x / scale:.1f}{unit}"
    return f"{x:.0f}"


def _fixed(x: float) -> str:
    return "-" if x != x else f"{x:.2f}"  # NaN: no episode ended in this chunk


def _clock(seconds: float) -> str:
    minutes, s = divmod(int(round(seconds)), 60)
    h, m = divmod(minutes, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


# --------------------------------------------------------------------------- argparse
class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, our format, no usage dump
        raise UsageError(f"{message} (see --help)")


def fields_help() -> str:
    """The config fields with their defaults and docs, static then sweepable."""

    def block(title, names):
        lines = [title]
        for name in names:
            default = FIELDS[name].default
            lines.append(f"  {name} = {default!r}\n      {field_doc(name)}")
        return "\n".join(lines)

    return "\n\n".join(
        [
            block("static fields (set with --set; fixed for the whole population, each value is a new compile):", STATIC_FIELDS),
            block("sweepable fields (set with --set, or swept per member in the config file's `sweep`):", SWEEPABLE_FIELDS),
        ]
    )


CONFIG_FILE_HELP = """\
example:
  python -m ddpg_jax.run mountaincar.py --set total_steps=50000 --set hidden_sizes=64,64 --seeds 5

a config file is Python that defines:
  config = ddpg_jax.Config(...)       required: the base configuration
  sweep = {"ou_theta": [0.15, 0.25]}   optional: sweepable field -> list of values
  sweep_mode = "grid" | "zip"          optional: Cartesian product (default) or pairwise
  seeds = 5                            optional: seeds per combination (default 1)
  base_seed = 0                        optional: first seed
  name = "mountaincar-theta"           optional: names the run directory (default: file stem)
  solve_threshold = 90.0               optional: overrides the environment's known threshold

the run directory holds config.json, episodes.csv, eval.csv, losses.csv, divergence.csv, summary.csv/.md,
learning_curves.png, heatmap.png (two-field sweeps), params/ (orbax, see
ddpg_jax.checkpoint.load_params) and, while unfinished, checkpoint.npz.

memory: members_per_chunk = 0 trains as many members at once as fit the device (the plan is printed and kept in
config.json); --memory-limit SIZE plans for devices of SIZE.

exit status: 0 done; 2 bad input (nothing written); 3 done, but some members diverged (NaN or inf losses or
parameters: a last warning line, summary.csv and divergence.csv say which; every result is written);
130 stopped by Ctrl-C, SIGTERM or --time-limit, with a checkpoint (continue with --resume)."""


def _memory_size(text: str) -> int:
    try:
        return memory.parse_size(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _out_dir(text: str) -> Path:
    if not text.strip():  # Path("") is Path("."): the current directory
        raise argparse.ArgumentTypeError(f"{text!r} is empty; give a directory for the run, e.g. runs/NAME")
    return Path(text)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="python -m ddpg_jax.run",
        description="Train a population of DDPG or TD3 agents (seeds x swept hyperparameters) in one compiled program.",
        epilog=CONFIG_FILE_HELP + "\n\n" + fields_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("config_file", nargs="?", help="Python config file (see below); omit with --resume")
    parser.add_argument("--set", dest="assignments", action="append", default=[], metavar="FIELD=VALUE",
                        help="override a config field, typed by the field: --set batch_size=64 --set hidden_sizes=64,64 (repeatable)")
    parser.add_argument("--seeds", type=int, metavar="N", help="seeds per combination (overrides the file's `seeds`)")
    parser.add_argument("--out", type=_out_dir, metavar="DIR", help="run directory (default: runs/<name>-<timestamp>-<suffix>)")
    parser.add_argument("--force", action="store_true", help="replace an existing run directory (only one of run files, never the current directory or a parent)")
    parser.add_argument("--resume", type=Path, metavar="RUN_DIR", help="continue an interrupted run from its last checkpoint")
    parser.add_argument("--checkpoint-every", type=int, default=1, metavar="K", help="checkpoint every K chunks (default 1)")
    parser.add_argument("--time-limit", type=float, metavar="SECONDS",
                        help="stop at the first chunk boundary after SECONDS, with a checkpoint (exit 130; --resume continues)")
    parser.add_argument("--memory-limit", type=_memory_size, metavar="SIZE",
                        help="plan the population's slices for devices of SIZE memory each, e.g. 16GiB (default: the free "
                             "memory the device reports, or half the available host memory on the CPU)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar (the summary is still printed at the end)")
    parser.add_argument("--distributed", action="store_true",
                        help="multi-host: call jax.distributed.initialize first (SLURM/MPI detected, or DDPG_JAX_COORDINATOR, "
                             "DDPG_JAX_NUM_PROCESSES, DDPG_JAX_PROCESS_ID); every host runs the same command, process 0 writes")
    parser.add_argument("--log", action="append", default=[], choices=sorted(loggers.BACKENDS),
                        help="also write each chunk's evaluations and losses to TensorBoard (RUN_DIR/tensorboard) or "
                             "Weights & Biases (RUN_DIR/wandb; WANDB_PROJECT, WANDB_MODE=offline, ...); repeatable")
    parser.add_argument("--no-compile-cache", action="store_true",
                        help="do not keep compiled programs in ~/.cache/ddpg_jax/xla (JAX_COMPILATION_CACHE_DIR overrides the place)")
    return parser


# --------------------------------------------------------------------------- main
@dataclasses.dataclass
class _Plan:
    """A validated run, ready to execute: nothing has been written yet."""

    spec: RunSpec
    population: Population
    trainer: Any
    run_dir: Path | None  # None until claimed, for a default directory
    resuming: bool
    record: dict
    notes: list = dataclasses.field(default_factory=list)  # lines for the start of the run (the memory plan)


def prepare(args: argparse.Namespace, argv: Sequence[str]) -> _Plan:
    """Validate everything the user gave; raise :class:`UsageError` before any write."""
    if args.checkpoint_every < 1:
        raise UsageError(f"--checkpoint-every must be >= 1, got {args.checkpoint_every}")
    if args.time_limit is not None and not args.time_limit > 0:
        raise UsageError(f"--time-limit must be > 0 seconds, got {args.time_limit}")
    for name in args.log:
        if (why := loggers.missing_backend(name)) is not None:
            raise UsageError(why)
    if args.resume is not None:
        conflicting = {
            "a config file": args.config_file is not None,
            "--set": bool(args.assignments),
            "--seeds": args.seeds is not None,
            "--out": args.out is not None,
            "--force": args.force,
            "--memory-limit": args.memory_limit is not None,
        }
        given = [flag for flag, on in conflicting.items() if on]
        if given:
            raise UsageError(f"--resume takes the run's own config.json; drop {', '.join(given)}")
        spec, record = read_run_dir(args.resume)
        complete = (args.resume / outputs.SUMMARY_FILE).exists() and not checkpoint.checkpoint_path(args.resume).exists()
        if complete:
            raise UsageError(f"run {str(args.resume)!r} is already complete; nothing to resume")
        try:
            checkpoint.load_checkpoint_meta(args.resume)  # readable? (the driver checks it belongs to this run)
        except checkpoint.CheckpointError as e:
            raise UsageError(str(e)) from None
        population = _population(spec)
        trainer = _trainer(spec.config)
        return _Plan(spec, population, trainer, args.resume, True, record, notes=_resume_memory_notes(spec, population, trainer))

    if args.config_file is None:
        raise UsageError("give a config file, or --resume RUN_DIR (see --help)")
    spec = apply_overrides(load_config_file(args.config_file), parse_assignments(args.assignments), args.seeds)
    population = _population(spec)
    run_dir = args.out  # None: a new default directory, named when it is claimed
    if run_dir is not None:
        check_out_dir(run_dir, args.force)
    trainer = _trainer(spec.config)
    memory_plan = plan_memory(spec.config, population, trainer, args.memory_limit)
    if memory_plan.members_per_chunk != spec.config.members_per_chunk:  # the slices that fit: the run's own from now on
        spec = dataclasses.replace(spec, config=spec.config.replace(members_per_chunk=memory_plan.members_per_chunk))
        trainer = trainer._replace(config=spec.config)
    record = {
        **spec.to_json(),
        "config_file": str(Path(args.config_file).absolute()),
        "members": member_record(spec, population),
        "memory_plan": memory_plan.to_json(),
        "command": [sys.executable, "-m", "ddpg_jax.run", *argv],
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "environment": outputs.environment_info(),
    }
    notes = [memory_plan.describe()]
    if 0 < memory_plan.requested != memory_plan.members_per_chunk:
        notes.append(f"note: members_per_chunk={memory_plan.requested} does not fit the device; "
                     f"using members_per_chunk={memory_plan.members_per_chunk}")
    return _Plan(spec, population, trainer, run_dir, False, record, notes=notes)


MEMBER_TABLE_LIMIT = 10_000
"""Up to this many members, config.json lists each one; beyond, it gives the rule that numbers them."""


def member_record(spec: RunSpec, population: Population):
    """config.json's ``members``: one entry per member, or for a huge population the rule (every table has the columns)."""
    if population.size <= MEMBER_TABLE_LIMIT:
        return population.member_table()
    return {
        "count": population.size,
        "combinations": len(population.combinations),
        "seeds_per_combination": spec.seeds,
        "rule": "member k is combination k // seeds_per_combination of the sweep (see sweep, sweep_mode, tied) "
                "with seed base_seed + k % seeds_per_combination; every table has member, combination, seed and the swept values",
    }


def plan_memory(config: Config, population: Population, trainer, limit: int | None) -> memory.MemoryPlan:
    """The slices that fit the device (see :mod:`ddpg_jax.memory`); one line and exit 2 if not one member fits."""
    import jax

    devices = jax.devices()
    try:
        chosen = memory.plan(population.size, memory.member_estimate(trainer), memory.device_budget(devices, limit),
                             len(devices), config.members_per_chunk)
    except memory.DoesNotFit as e:
        raise UsageError(str(e)) from None
    if jax.process_count() > 1:  # every host must run the same slices: process 0's plan
        from jax.experimental import multihost_utils

        agreed = int(multihost_utils.broadcast_one_to_all(np.int64(chosen.members_per_chunk)))
        chosen = dataclasses.replace(chosen, members_per_chunk=agreed)
    return chosen


def _resume_memory_notes(spec: RunSpec, population: Population, trainer) -> list[str]:
    """A resumed run keeps its slices (its checkpoint needs them); say so if they may not fit this device."""
    import jax

    devices = jax.devices()
    budget = memory.device_budget(devices)
    need = memory.member_estimate(trainer)
    size = driver.slice_size(population.size, spec.config.members_per_chunk)
    per_device = -(-size // len(devices)) * need.total
    if budget is None or per_device <= budget.per_device:
        return []
    return [f"warning: this run's slices of {size:,} members need ~{memory.format_bytes(per_device)} per device, more than the "
            f"{memory.format_bytes(budget.per_device)} there is ({budget.source}); the run may run out of memory here"]


def execute(plan: _Plan, args: argparse.Namespace, argv: Sequence[str]) -> int:
    """Create the run directory, train, and write the results."""
    run_dir = plan.run_dir
    if plan.resuming:
        here = outputs.environment_info()
        if any(here[k] != plan.record.get("environment", {}).get(k) for k in ("packages", "devices")):
            print("warning: resuming with other package versions or devices than the run started with; "
                  "the results may differ from an uninterrupted run's", file=sys.stderr)
        plan.record.setdefault("resumed", []).append(
            {"at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "command": [sys.executable, "-m", "ddpg_jax.run", *argv], "environment": here}
        )

    def write_config() -> None:  # a resume writes it only once its checkpoint is restored: a refused one writes nothing
        if sharding.is_writer():  # in a multi-host run, process 0 writes; the others only compute
            checkpoint.write_json_atomic(run_dir / outputs.CONFIG_FILE, plan.record)

    if not plan.resuming:
        write_config()

    config, population = plan.spec.config, plan.population
    progress = None if args.quiet or not sharding.is_writer() else ProgressBar()
    for line in plan.notes:
        if progress or line.startswith(("note:", "warning:")):
            print(line, file=sys.stderr)
    if progress:
        resumed_from = driver.describe_checkpoint(run_dir) if plan.resuming else None
        progress.note(
            f"{'resuming' if plan.resuming else 'training'} {population.size} members x {config.total_steps:,} env steps"
            f"{f' ({resumed_from})' if resumed_from else ''} -> {run_dir}; the first chunk includes compilation"
        )
    deadline = None if args.time_limit is None else time.monotonic() + args.time_limit
    terminated = _StopOnSigterm(enabled=not args.distributed)  # a scheduler's SIGTERM: stop at the next chunk boundary
    past_deadline = lambda: deadline is not None and time.monotonic() > deadline  # noqa: E731
    live = loggers.ChunkLogger([], population, then=progress) if args.log and sharding.is_writer() else None

    def started() -> None:  # the checkpoint, if any, is restored and checked: a refused resume writes nothing
        if plan.resuming:
            write_config()
        if live is not None:
            live.loggers = loggers.make_loggers(args.log, run_dir, plan.spec.to_json())

    try:
        with terminated:  # a SIGTERM while the results are written lets them finish
            result = driver.run_population(
                config, population, progress_fn=live or progress, checkpoint_dir=run_dir,
                checkpoint_every=args.checkpoint_every, trainer=plan.trainer,
                stop_fn=lambda: terminated.asked or past_deadline(),
                started_fn=started,
            )
            if progress:
                progress.close()
            if not sharding.is_writer():
                return 0
            markdown = write_run_results(run_dir, plan.spec, population, result)
    except KeyboardInterrupt:  # the checkpoint stays until every result is written, so --resume always works
        if progress:
            progress.close()  # end the bar's line before the message
        saved = driver.describe_checkpoint(run_dir) or "no chunk finished yet"
        why = "stopped by SIGTERM" if terminated.asked else "stopped at --time-limit" if past_deadline() else "interrupted"
        print(f"{why} ({saved}); continue with: python -m ddpg_jax.run --resume {run_dir}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except checkpoint.CheckpointError as e:  # e.g. a checkpoint of another run in this directory
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    finally:
        if live is not None:
            live.close()
    t = result.timings
    print(markdown)
    if not args.quiet and t["chunks"]:
        trained = t["agent_steps_trained"]
        print(f"{trained:,} agent-steps in {t['total']:.1f} s ({_si(trained / t['chunks'])} agent-steps/s; "
              f"first chunk {t['first_chunk']:.1f} s, compilation included)")
        if t["run"]["calls"] > 1:
            print(f"the whole run, over {t['run']['calls']} calls: {t['run']['agent_steps_trained']:,} agent-steps "
                  f"in {t['run']['total']:.1f} s")
    print(f"results in {run_dir}")
    warning = divergence_warning(result.divergence, population)
    if warning:
        sys.stdout.flush()  # the warning is the last line, after the summary
        print(warning, file=sys.stderr)
        return EXIT_DIVERGED
    return 0


class _StopOnSigterm:
    """While active, SIGTERM (what SLURM and other schedulers send before they kill a job) asks the run to stop
    at the next chunk boundary, with a checkpoint, as --time-limit does; a second SIGTERM stops it at once, as Ctrl-C."""

    def __init__(self, enabled: bool = True):
        self.enabled, self.asked, self._previous = enabled, False, None

    def _handle(self, signum, frame):
        if self.asked:
            raise KeyboardInterrupt("second SIGTERM")
        self.asked = True
        print("\nSIGTERM: stopping after this chunk, with a checkpoint (a second SIGTERM stops at once)", file=sys.stderr)

    def __enter__(self):
        if self.enabled:
            try:
                self._previous = signal.signal(signal.SIGTERM, self._handle)
            except ValueError:  # not the main thread: signals cannot be handled here
                self.enabled = False
        return self

    def __exit__(self, *exc):
        if self.enabled:  # None: the previous handler was not set from Python; the default is the best guess
            signal.signal(signal.SIGTERM, signal.SIG_DFL if self._previous is None else self._previous)


def divergence_warning(divergence: Mapping[str, Any], population: Population, most: int = 4) -> str | None:
    """One line naming the combinations with diverged members, how many and from which step; None if none."""
    first = outputs.first_divergence(divergence)
    if first.empty:
        return None
    per_combination = first.groupby(population.combination[first.index.to_numpy()])
    parts = []
    for c, steps in per_combination:
        seeds = int(np.sum(population.combination == c))
        where = f"{outputs.combination_label(population.combinations[c])}: " if population.swept else ""
        parts.append(f"{where}{len(steps)} of {seeds} seeds from step {int(steps.min()):,}")
    more = f"; and {len(parts) - most} more combinations" if len(parts) > most else ""
    return (f"warning: {len(first):,} of {population.size:,} members diverged (their losses or parameters became NaN or inf): "
            f"{'; '.join(parts[:most])}{more}; they are left out of the means (see divergence.csv); exit status {EXIT_DIVERGED}")


def write_run_results(run_dir: Path, spec: RunSpec, population: Population, result: driver.RunResult) -> str:
    """Tables, summary, plots, params and timings; then drop the checkpoint. Returns the summary's Markdown."""
    config = spec.config
    _, markdown = outputs.write_results(run_dir, result, population, f"{spec.name}: {config.env}", config.total_steps, spec.threshold)
    checkpoint.save_params(run_dir, result.params)
    checkpoint.write_json_atomic(run_dir / outputs.TIMINGS_FILE, result.timings)
    checkpoint.remove_checkpoint(run_dir)  # every result is written: the resume point is no longer needed
    return markdown


def _enable_compile_cache(args: argparse.Namespace) -> None:
    """Keep compiled programs on disk, so that a rerun or a --resume skips the compile.

    Respects a cache the user configured (JAX_COMPILATION_CACHE_DIR, or jax.config).
    """
    import jax

    if args.no_compile_cache or jax.config.jax_compilation_cache_dir is not None:
        return
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    jax.config.update("jax_compilation_cache_dir", str(base / "ddpg_jax" / "xla"))


def main(argv: Sequence[str] | None = None) -> int:
    """The entry point; returns the exit status (0 done, 2 bad input, 130 interrupted)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
        if args.distributed:
            if args.time_limit is not None:  # each host's clock would pick its own chunk to stop at
                raise UsageError("--time-limit cannot be used with --distributed")
            sharding.initialize_distributed()
        plan = prepare(args, argv)
        held = claim_run_dir(plan, args.force)  # the first write: everything before it only reads
    except SystemExit as e:  # --help
        return int(e.code or 0)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    try:
        _enable_compile_cache(args)
        warnings.showwarning = _one_line_for_ours
        return execute(plan, args, argv)
    finally:
        if held is not None:
            held.release()


def _one_line_for_ours(message, category, filename, lineno, file=None, line=None, _default=warnings.showwarning):
    """The driver's own warnings (e.g. a resume from an older checkpoint) as one ``warning:`` line."""
    if issubclass(category, driver.ResumeWarning):
        print(f"warning: {message}", file=sys.stderr)
    else:
        _default(message, category, filename, lineno, file, line)


if __name__ == "__main__":
    sys.exit(main())
