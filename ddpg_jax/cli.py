"""The command line: ``python -m ddpg_jax.run config.py [options]`` trains a population into a run directory.

(:mod:`ddpg_jax.run` is its entry point: it joins a cluster for ``--distributed`` first, then calls :func:`main`.)

Everything the user gives is checked before anything is written: a bad config file,
an unknown or mistyped field, a value out of range (or not a finite float32), a sweep
over a static field, a population that cannot fit the device even one member at a
time, a population whose own arrays would not fit in host memory (both from its
counts, before anything population-sized is built), an existing run directory, an
``--out`` that is not a place for a new one (:mod:`ddpg_jax.paths` checks every path
given) or a bad ``--resume`` prints one ``error: ...`` line on stderr and exits with
status 2, leaving no directory behind. The run directory is then claimed atomically and locked
while this process writes it (:mod:`ddpg_jax.run_dir`); the population is sliced to fit
the device (:mod:`ddpg_jax.memory`). Ctrl-C stops a run at its last checkpoint, SIGTERM
and ``--time-limit`` at the next chunk boundary with a checkpoint; both exit with
status 130, and ``--resume RUN_DIR`` continues the run with the same results as an
uninterrupted one, logging (``--log``, kept in ``config.json``) as the run did. A run that finishes with diverged members (non-finite losses or
parameters) says so in a last warning line and exits with status 3.

This module parses and validates what the user gives, and wires the pieces, each in its
own module: the config file and ``--set`` in :mod:`ddpg_jax.config_file`; the host loop in
:mod:`ddpg_jax.driver`; the run's spec and ``config.json`` in :mod:`ddpg_jax.run_spec`, the
run directory (claims, locks, ``--force``) in :mod:`ddpg_jax.run_dir`; the memory plan in :mod:`ddpg_jax.memory`;
the progress bar in :mod:`ddpg_jax.progress`; SIGTERM and the time limit in
:mod:`ddpg_jax.stopping`; checkpoints in :mod:`ddpg_jax.checkpoint`; the results (tables,
summary, plots, the divergence warning) in :mod:`ddpg_jax.outputs`; live logs in
:mod:`ddpg_jax.loggers`; renamed config fields in :mod:`ddpg_jax.renamed`.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence

import envs
from ddpg_jax import checkpoint, cluster, driver, loggers, memory, outputs, paths, resume
from ddpg_jax import pbt as pbt_lib
from ddpg_jax.algorithms import ALGORITHMS
from ddpg_jax.config import FIELDS, STATIC_FIELDS, SWEEPABLE_FIELDS, Config, ConfigError, field_doc
from ddpg_jax.population import HOST_BYTES_PER_MEMBER, Population
from ddpg_jax.progress import ProgressBar, timing_lines
from ddpg_jax.config_file import apply_overrides, load_config_file, parse_assignments
from ddpg_jax.run_dir import RunLock, check_out_dir, claim, default_run_dir, lock
from ddpg_jax.run_files import run_status
from ddpg_jax.run_spec import RunSpec, UsageError, read_run_dir, record_resume, resumed_elsewhere, run_record, write_record
from ddpg_jax.stopping import StopAtChunkBoundary

EXIT_FAILED = 1  # a write failed (a full disk) or, with --distributed, a process was lost: the last checkpoint stands
EXIT_USAGE = 2
EXIT_DIVERGED = 3  # finished, every result written, but some members' losses or parameters became non-finite
EXIT_INTERRUPTED = 130
NO_LOG = "none"  # --log none: no live logging (to stop it on --resume)


# --------------------------------------------------------------------------- run directories
def claim_run_dir(plan: "_Plan", force: bool) -> RunLock | None:
    """Create (a new run) or take (a resume) the run directory and lock it: the first write of a run.

    A directory that cannot be used as asked raises :class:`~ddpg_jax.run_dir.RunDirError`, a usage error."""
    if not cluster.is_writer():  # in a multi-host run, process 0 writes; the others only compute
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
    except MemoryError:  # the host had less memory than it said (or a limit it did not say)
        raise UsageError(f"the population's {spec.population_size():,} members do not fit in host memory") from None


def _population_size(spec: RunSpec) -> int:
    """The population's size, checked, from the counts alone: nothing of that size is built before the plans."""
    try:
        return spec.population_size()
    except ConfigError as e:
        raise UsageError(str(e)) from None


def check_host_memory(members: int) -> None:
    """Refuse a population whose own arrays (seeds, hyperparameters and their copies) would not fit in the host's memory.

    They get half of what is available: on a CPU the other half is the members' training (see :mod:`ddpg_jax.memory`)."""
    available = memory.host_available_memory()
    needed = members * HOST_BYTES_PER_MEMBER
    if available is not None and needed > available // 2:
        raise UsageError(f"{members:,} members need ~{memory.format_bytes(needed)} of host memory for their seeds and "
                         f"hyperparameters alone, more than half the {memory.format_bytes(available)} available; use fewer seeds or combinations")


def _trainer(config: Config):
    """Build the trainer now (cheap: nothing compiles yet) so that a bad environment fails before any write."""
    from ddpg_jax.train import make_train

    try:
        return make_train(config)
    except (ValueError, KeyError) as e:
        raise UsageError(f"cannot build environment {config.env!r}: {e}") from None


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
  pbt = ddpg_jax.PBT(...)              optional: population-based training (below)
  schedule = "RUN/pbt_schedule.json"   optional: hyperparameters every member takes at given steps (a JSON file,
                                       or {"steps": [0, 20000], "values": {"ou_theta": [0.25, 0.2]}})

population-based training: every `interval` env steps the bottom `fraction` of the members (by their
mean in-JAX evaluation return over the last `fitness_window` evaluations; diverged members first) take a copy
of a member of the top `fraction` (networks, targets, optimisers, noise, env state and, with copy_buffer=True,
its replay buffer), then explore each field of `explore`: Perturb(low, high, factors=(0.8, 1.2)) multiplies
the parent's value by one of the factors, Resample(low, high, probability=0.25, log=False) draws it afresh
with that probability; both clip to [low, high]. PBT ranks the whole population at once, so it never runs in
slices: members_per_slice below the population, or too little memory for all of it, is an error. For example
  pbt = ddpg_jax.PBT(interval=10_000, fraction=0.25, fitness_window=2, copy_buffer=True, seed=0,
                     explore={"ou_theta": ddpg_jax.Perturb(0.05, 1.0), "actor_lr": ddpg_jax.Resample(1e-5, 1e-3, log=True)})
The run then writes pbt.csv (every copy), hyperparameters.csv (each member's values over training), pbt.png,
and pbt_schedule.json (the best member's values over training, for `schedule` in a plain run).

the run directory holds config.json, episodes.csv, eval.csv, losses.csv, divergence.csv, summary.csv/.md,
learning_curves.png, heatmap.png (two-field sweeps), params/ (orbax, see
ddpg_jax.checkpoint.load_params) and, while unfinished, checkpoint.npz.

memory: members_per_slice = 0 trains as many members at once as fit the device (the plan is printed and kept in
config.json); --memory-limit SIZE plans for devices of SIZE.

exit status: 0 done; 1 a write failed (a full disk) or, with --distributed, another process was lost: the last
checkpoint stands (continue with --resume); 2 bad input (nothing written); 3 done, but some members diverged (NaN or inf losses or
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


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r}: give a positive number of seconds")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        allow_abbrev=False,  # --distributed is read before this parser exists (ddpg_jax.run), and only in full
        prog="python -m ddpg_jax.run",
        description=f"Train a population of {'/'.join(name.upper() for name in ALGORITHMS)} agents (seeds x swept hyperparameters) "
                    "in one compiled program.",
        epilog=CONFIG_FILE_HELP + "\n\n" + fields_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("config_file", nargs="?", help="Python config file (see below); omit with --resume")
    parser.add_argument("--set", dest="assignments", action="append", default=[], metavar="FIELD=VALUE",
                        help="override a config field, typed by the field: --set batch_size=64 --set hidden_sizes=64,64 (repeatable)")
    parser.add_argument("--seeds", type=int, metavar="N", help="seeds per combination (overrides the file's `seeds`)")
    parser.add_argument("--base-seed", type=int, metavar="N", help="the first seed (overrides the file's `base_seed`): another N is an independent run")
    parser.add_argument("--out", type=_out_dir, metavar="DIR", help="run directory (default: runs/<name>-<timestamp>-<suffix>)")
    parser.add_argument("--force", action="store_true", help="replace an existing run directory (only one of run files, never the current directory or a parent)")
    parser.add_argument("--resume", type=Path, metavar="RUN_DIR", help="continue an interrupted run from its last checkpoint")
    parser.add_argument("--checkpoint-every", type=int, metavar="K",
                        help="checkpoint every K chunks (default 1, unless --checkpoint-seconds is given)")
    parser.add_argument("--checkpoint-seconds", type=float, metavar="SECONDS",
                        help="checkpoint after the first chunk that ends SECONDS after the last checkpoint (with "
                             "--checkpoint-every K: whichever comes first); always at the end of a slice and on a stop")
    parser.add_argument("--time-limit", type=float, metavar="SECONDS",
                        help="stop at the first chunk boundary after SECONDS, with a checkpoint (exit 130; --resume continues)")
    parser.add_argument("--memory-limit", type=_memory_size, metavar="SIZE",
                        help="plan the population's slices for devices of SIZE memory each, e.g. 16GiB (default: the free "
                             "memory the device reports, or half the available host memory on the CPU)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar (the summary is still printed at the end)")
    parser.add_argument("--distributed", action="store_true",
                        help="several processes (hosts): each joins the cluster through jax.distributed first (SLURM/MPI detected, "
                             "or DDPG_JAX_COORDINATOR, DDPG_JAX_NUM_PROCESSES, DDPG_JAX_PROCESS_ID); every process runs the same "
                             "command, process 0 writes")
    parser.add_argument("--connect-timeout", type=_positive_seconds, default=cluster.CONNECT_TIMEOUT_S, metavar="SECONDS",
                        help=f"with --distributed: give up joining the cluster after SECONDS (default {cluster.CONNECT_TIMEOUT_S})")
    parser.add_argument("--log", action="append", default=[], choices=[*sorted(loggers.BACKENDS), NO_LOG],
                        help="also write each chunk's evaluations and losses to TensorBoard (RUN_DIR/tensorboard) or "
                             "Weights & Biases (RUN_DIR/wandb; WANDB_PROJECT, WANDB_MODE=offline, ...); repeatable. "
                             "Kept in config.json: --resume logs as the run did, unless given --log (--log none: no more)")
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
    record: dict  # config.json's contents
    notes: list = dataclasses.field(default_factory=list)  # lines for the start of the run (the memory plan)


def prepare(args: argparse.Namespace, argv: Sequence[str]) -> _Plan:
    """Validate everything the user gave; raise :class:`UsageError` before any write."""
    if args.checkpoint_every is not None and args.checkpoint_every < 1:
        raise UsageError(f"--checkpoint-every must be >= 1, got {args.checkpoint_every}")
    if args.checkpoint_seconds is not None and not args.checkpoint_seconds > 0:
        raise UsageError(f"--checkpoint-seconds must be > 0, got {args.checkpoint_seconds}")
    if args.time_limit is not None and not args.time_limit > 0:
        raise UsageError(f"--time-limit must be > 0 seconds, got {args.time_limit}")
    plan = _prepare_resume(args) if args.resume is not None else _prepare_new(args, argv)
    plan.record["log"] = log_choice(args.log, plan.record.get("log") if plan.resuming else None)
    for name in plan.record["log"]["backends"]:
        if (why := loggers.missing_backend(name)) is not None:
            raise UsageError(why)
    return plan


def log_choice(given: Sequence[str], recorded: Mapping | None) -> dict:
    """config.json's ``log``: the backends this run logs to (``--log``, else on a resume the run's own), and its W&B run's id.

    ``--log none`` stops logging; the W&B id, once drawn, stays with the run (a later ``--log wandb`` continues that run)."""
    if NO_LOG in given and len(set(given)) > 1:
        raise UsageError(f"--log {NO_LOG} cannot be combined with --log {', '.join(sorted(set(given) - {NO_LOG}))}")
    recorded = dict(recorded or {"backends": []})
    backends = [name for name in dict.fromkeys(given) if name != NO_LOG] if given else list(recorded["backends"])
    choice = {"backends": backends}
    if "wandb" in backends or recorded.get("wandb_run_id"):
        choice["wandb_run_id"] = recorded.get("wandb_run_id") or loggers.new_wandb_run_id()
    return choice


def _prepare_resume(args: argparse.Namespace) -> _Plan:
    """``--resume RUN_DIR``: the run's own config.json, and a checkpoint that can be read (the driver checks it is this run's)."""
    conflicting = {
        "a config file": args.config_file is not None,
        "--set": bool(args.assignments),
        "--seeds": args.seeds is not None,
        "--base-seed": args.base_seed is not None,
        "--out": args.out is not None,
        "--force": args.force,
        "--memory-limit": args.memory_limit is not None,
    }
    given = [flag for flag, on in conflicting.items() if on]
    if given:
        raise UsageError(f"--resume takes the run's own config.json; drop {', '.join(given)}")
    paths.check_path(args.resume, "--resume", directory=True, access=paths.READ | paths.WRITE)
    spec, record = read_run_dir(args.resume)
    _check_writable(args.resume)
    if run_status(args.resume) == "done":
        raise UsageError(f"run {str(args.resume)!r} is already complete; nothing to resume")
    try:
        checkpoint.load_checkpoint_meta(args.resume)  # readable? (the driver checks it belongs to this run)
    except checkpoint.CheckpointError as e:
        raise UsageError(str(e)) from None
    population = _population(spec)
    trainer = _trainer(spec.config)
    warning = memory.resume_warning(population.size, spec.config.members_per_slice, trainer)  # its slices are kept: the checkpoint needs them
    return _Plan(spec, population, trainer, args.resume, True, record, notes=[warning] if warning else [])


def _check_writable(run_dir: Path) -> None:
    """Before a resume trains: the run directory takes a new file (a read-only mount refuses even root), and every
    folder below it that the end of the run replaces (``params/``) can be changed."""
    import tempfile

    try:
        with tempfile.TemporaryFile(dir=run_dir):
            pass
    except OSError as e:
        raise UsageError(f"--resume {str(run_dir)!r}: cannot write in it ({e.strerror or e})") from None
    params = Path(run_dir) / checkpoint.PARAMS_DIR
    for folder in [params, *(p for p in params.rglob("*") if p.is_dir())] if params.is_dir() else []:
        if not os.access(folder, paths.WRITE):
            raise UsageError(f"--resume {str(run_dir)!r}: {str(folder)!r} cannot be changed, and the run's end replaces it")


def _prepare_new(args: argparse.Namespace, argv: Sequence[str]) -> _Plan:
    """A config file, its overrides, and the slices that fit the device."""
    if args.config_file is None:
        raise UsageError("give a config file, or --resume RUN_DIR (see --help)")
    spec = apply_overrides(load_config_file(args.config_file), parse_assignments(args.assignments), args.seeds, args.base_seed)
    size = _population_size(spec)
    if args.out is not None:  # None: a new default directory, named when it is claimed
        check_out_dir(args.out, args.force)
    else:  # what its name will be like, in a folder that can be written
        paths.check_path(default_run_dir(spec.name), "the run directory", access=paths.WRITE)
    trainer = _trainer(spec.config)
    try:  # planned from the counts: the population's arrays are built only once it fits
        memory_plan = memory.plan_for_devices(size, trainer, args.memory_limit, spec.config.members_per_slice)
    except memory.DoesNotFit as e:
        raise UsageError(str(e)) from None
    if spec.pbt is not None and memory_plan.members_per_slice != spec.config.members_per_slice:  # lowered to fit the device
        budget = memory_plan.budget
        why = pbt_lib.whole_population_error(size, memory_plan.members_per_slice,
                                             f": as many members as fit {memory.format_bytes(budget.per_device)} per device ({budget.source})",
                                             "shrink the population, or its members (buffer_size, hidden_sizes, batch_size), to fit")
        if why is not None:
            raise UsageError(why)
    check_host_memory(size)
    population = _population(spec)
    if memory_plan.members_per_slice != spec.config.members_per_slice:  # the slices that fit: the run's own from now on
        spec = dataclasses.replace(spec, config=spec.config.replace(members_per_slice=memory_plan.members_per_slice))
        trainer = trainer._replace(config=spec.config)
    record = run_record(spec, population, args.config_file, memory_plan.to_json(), _command(argv))
    notes = [memory_plan.describe()]
    if (physics := envs.describe_physics(trainer.env)) is not None:  # which program steps the env (the Swimmer's auto picks one)
        record["physics"] = physics
        notes.append(f"{spec.config.env}: {physics}")
    if 0 < memory_plan.requested != memory_plan.members_per_slice:
        notes.append(f"note: members_per_slice={memory_plan.requested} does not fit the device; "
                     f"using members_per_slice={memory_plan.members_per_slice}")
    return _Plan(spec, population, trainer, args.out, False, record, notes=notes)


def _command(argv: Sequence[str]) -> list[str]:
    return [sys.executable, "-m", "ddpg_jax.run", *argv]


def execute(plan: _Plan, args: argparse.Namespace, argv: Sequence[str]) -> int:
    """Train into the claimed run directory and write the results; returns the exit status."""
    if plan.resuming:
        record_resume(plan.record, _command(argv))
        if resumed_elsewhere(plan.record):
            print("warning: resuming with other package versions or devices than the run started with; "
                  "the results may differ from an uninterrupted run's", file=sys.stderr)
    else:  # a resume writes config.json only once its checkpoint is restored: a refused one writes nothing
        write_record(plan.run_dir, plan.record)
    progress = None if args.quiet or not cluster.is_writer() else ProgressBar()
    _announce(plan, progress)
    stop = StopAtChunkBoundary(args.time_limit, agree=cluster.any_process)  # every process stops at the same chunk
    log = plan.record["log"]
    live = loggers.ChunkLogger([], plan.population, then=progress) if log["backends"] and cluster.is_writer() else None

    def started() -> None:  # the checkpoint, if any, is restored and checked: a refused resume writes nothing
        if plan.resuming:
            write_record(plan.run_dir, plan.record)
        if live is not None:
            live.loggers = loggers.make_loggers(log["backends"], plan.run_dir, plan.spec.to_json(), log.get("wandb_run_id"))

    try:
        with stop:  # a SIGTERM while the results are written lets them finish
            result = driver.run_population(
                plan.spec.config, plan.population, progress_fn=live or progress, checkpoint_dir=plan.run_dir,
                checkpoint_every=args.checkpoint_every or (None if args.checkpoint_seconds else 1),
                checkpoint_seconds=args.checkpoint_seconds, trainer=plan.trainer, stop_fn=stop, started_fn=started,
                pbt=plan.spec.pbt, schedule=plan.spec.schedule,
            )
            if progress:
                progress.close()
            if not cluster.is_writer():
                return 0
            markdown = outputs.write_finished_run(plan.run_dir, plan.spec, plan.population, result)
    except KeyboardInterrupt:  # the checkpoint stays until every result is written, so --resume always works
        if progress:
            progress.close()  # end the bar's line before the message
        saved = resume.describe_checkpoint(plan.run_dir) or "no chunk finished yet"
        print(f"{stop.reason()} ({saved}); continue with: python -m ddpg_jax.run --resume {plan.run_dir}{resume_log_note(log)}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except checkpoint.CheckpointError as e:  # e.g. a checkpoint of another run in this directory
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:  # a full disk or a quota while a checkpoint or a result is written: each file is whole or absent
        if progress:
            progress.close()
        what = f"{e.filename}" if e.filename else "the run directory"
        saved = resume.describe_checkpoint(plan.run_dir) or "no chunk finished yet"
        print(f"error: could not write {what} ({e.strerror or e}); the last checkpoint stands ({saved}): continue with "
              f"python -m ddpg_jax.run --resume {plan.run_dir} once it can be written", file=sys.stderr)
        return EXIT_FAILED
    finally:
        if live is not None:
            live.close()
    return _report(plan, result, markdown, args.quiet)


def resume_log_note(log: Mapping) -> str:
    """What the resume hint adds when the run logs: that the resume logs as it did, and how to stop that."""
    if not log["backends"]:
        return ""
    return f" (it logs to {' and '.join(log['backends'])} again, each step once; add --log {NO_LOG} to stop)"


def _announce(plan: _Plan, progress: ProgressBar | None) -> None:
    """The plan's notes (its notes and warnings even with --quiet), and with a progress bar the line that starts the run."""
    for line in plan.notes:
        if progress or line.startswith(("note:", "warning:")):
            print(line, file=sys.stderr)
    if progress:
        resumed_from = resume.describe_checkpoint(plan.run_dir) if plan.resuming else None
        progress.note(
            f"{'resuming' if plan.resuming else 'training'} {plan.population.size} members x {plan.spec.config.total_steps:,} env steps"
            f"{f' ({resumed_from})' if resumed_from else ''} -> {plan.run_dir}; the first chunk includes compilation"
        )


def _report(plan: _Plan, result: driver.RunResult, markdown: str, quiet: bool) -> int:
    """The summary, the throughput and where the results are; then, if members diverged, a last warning line and exit status 3."""
    print(markdown)
    if not quiet:
        for line in timing_lines(result.timings):
            print(line)
    print(f"results in {plan.run_dir}")
    warning = outputs.divergence_warning(outputs.divergence_table(result.divergence, plan.population, result.pbt), plan.population)
    if warning is None:
        return 0
    sys.stdout.flush()  # the warning is the last line, after the summary
    print(f"{warning}; exit status {EXIT_DIVERGED}", file=sys.stderr)
    return EXIT_DIVERGED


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
    """The entry point; returns the exit status (0 done, 1 a write failed, 2 bad input, 3 done with diverged members, 130 interrupted)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    warnings.showwarning = _one_line_for_ours  # from the start: building the env may warn (the Swimmer's physics fallback)
    try:
        args = build_parser().parse_args(argv)
        if args.distributed and not cluster.joined():
            raise UsageError("--distributed joins the cluster in `python -m ddpg_jax.run` (ddpg_jax.run.main), before "
                             "anything touches a JAX backend; ddpg_jax.cli.main is called after that")
        plan = prepare(args, argv)
        held = claim_run_dir(plan, args.force)  # the first write: everything before it only reads
    except SystemExit as e:  # --help
        return int(e.code or 0)
    except (UsageError, paths.PathError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    try:
        _enable_compile_cache(args)
        return execute(plan, args, argv)
    finally:
        if held is not None:
            held.release()


def _one_line_for_ours(message, category, filename, lineno, file=None, line=None, _default=warnings.showwarning):
    """Our own warnings (a resume from an older checkpoint, the Swimmer's physics fallback) as one ``warning:`` line."""
    if issubclass(category, (resume.ResumeWarning, envs.EnvWarning)):
        print(f"warning: {message}", file=sys.stderr)
    else:
        _default(message, category, filename, lineno, file, line)


if __name__ == "__main__":
    sys.exit(main())
