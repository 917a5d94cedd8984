"""Run directories: a run's spec and ``config.json``, and the directory itself, claimed, locked and replaced safely.

* **The spec and its record.** ``python -m ddpg_jax.run`` writes a run's :class:`RunSpec`
  into ``RUN_DIR/config.json``, with what else defines the run (:func:`run_record`: the
  member table, the memory plan, the command, versions and devices; a resume adds an
  entry, :func:`record_resume`); ``--resume``, :mod:`ddpg_jax.evaluate` and
  :mod:`ddpg_jax.render` read it back from there with :func:`read_run_dir`, under the
  current field names if an older version wrote it (:mod:`ddpg_jax.renamed`), after
  registering again the environment a user registered (``env_source``, see ``envs.SOURCES``).
* **Claims.** A new run directory is created by one exclusive ``mkdir`` (:func:`claim`):
  of several processes that want the same directory, exactly one gets it. Default names
  (``runs/<name>-<YYYYmmdd-HHMMSS>-<4 hex digits>``) draw another suffix when a name is
  taken, so runs launched together never share a directory.
* **Locks.** While a process writes a run directory it holds an exclusive ``flock`` on the
  directory's ``.lock`` file (:func:`lock`), which names the holder (pid, host, start). A
  second writer, e.g. a second ``--resume`` of the same run or ``--force`` on a running
  one, is refused. The kernel drops the lock with the process however it ends (SIGKILL
  included), so a lock is never stale, and the file is never deleted (deleting a lock
  file races with the next process that opens it).
* **What --force may delete.** Only a run directory of this program: a directory with a
  ``config.json`` whose every path, at every depth (inside ``params/``, ``tensorboard/`` and
  ``wandb/`` too), is one that a run writes (:data:`RUN_PATHS`, composed of the paths that each
  writer exports as ``RUN_DIR_PATTERNS``, matched whole; :func:`foreign_paths`), and whose
  folders this process may change. It never deletes anything else, and ``--out`` is never ``.``,
  the current directory or one of its parents, or a symbolic link.

Every refusal is a :class:`RunDirError`, a :class:`UsageError`: one line for the user.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import secrets
import shutil
import socket
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import envs
from ddpg_jax import checkpoint, evaluate, loggers, outputs, paths, pbt, render, renamed, sharding
from ddpg_jax.config import Config, ConfigError
from ddpg_jax.population import Population, make_population, population_size

try:
    import fcntl
except ImportError:  # Windows: no flock; run directories are still claimed atomically, just not locked
    fcntl = None

LOCK_FILE = ".lock"
CONFIG_FILE = "config.json"
RUN_DIR_PATTERNS = (re.escape(CONFIG_FILE), re.escape(LOCK_FILE))

# What ``python -m ddpg_jax.run`` and the tools that read a run (evaluate, render) write into it, as each writer
# names it: paths relative to the run directory, matched whole, at every depth. A directory holding anything
# else is not deleted by --force. Symbolic links are a writer's only where it names them as links (W&B's).
RUN_PATHS = tuple(re.compile(pattern) for pattern in (
    *RUN_DIR_PATTERNS, *outputs.RUN_DIR_PATTERNS, *checkpoint.RUN_DIR_PATTERNS, *loggers.RUN_DIR_PATTERNS,
    *evaluate.RUN_DIR_PATTERNS, *render.RUN_DIR_PATTERNS,
))
RUN_LINKS = tuple(re.compile(pattern) for pattern in loggers.RUN_DIR_LINKS)


# --------------------------------------------------------------------------- the spec
class UsageError(Exception):
    """Bad input from the user: reported as one ``error:`` line, exit status 2."""


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """Everything that defines a run, as read from a config file or a run's config.json."""

    config: Config
    sweep: dict = dataclasses.field(default_factory=dict)
    sweep_mode: str = "grid"
    tied: dict = dataclasses.field(default_factory=dict)
    seeds: int = 1
    base_seed: int = 0
    name: str = "run"
    solve_threshold: float | None = None  # None: the environment's default, if known
    pbt: pbt.PBT | None = None  # population-based training within each slice (ddpg_jax.pbt)
    schedule: pbt.Schedule | None = None  # hyperparameters every member takes at given steps (e.g. a PBT run's pbt_schedule.json)

    def population(self) -> Population:
        """The members; raises :class:`ConfigError` for a sweep, ``pbt`` block or ``schedule`` that cannot run."""
        population = make_population(self.config, self.sweep, self.seeds, self.base_seed, self.sweep_mode, self.tied)
        swept = (*population.swept, *self.tied)
        if self.pbt is not None:
            pbt.validate(self.pbt, self.config, swept)
        if self.schedule is not None:
            pbt.validate_schedule(self.schedule, self.config, swept)
        if self.pbt is not None and self.schedule is not None and set(self.pbt.explore) & set(self.schedule.values):
            raise ConfigError(f"{sorted(set(self.pbt.explore) & set(self.schedule.values))[0]!r} is both explored by pbt and set by the schedule")
        return population

    def population_size(self) -> int:
        """The population's size from the counts alone (every check of :meth:`population`, no array built)."""
        return population_size(self.config, self.sweep, self.seeds, self.base_seed, self.sweep_mode, self.tied)

    @property
    def threshold(self) -> float | None:
        return self.solve_threshold if self.solve_threshold is not None else outputs.solve_threshold(self.config.env)

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "config": self.config.to_dict(),
            "sweep": self.sweep,
            "sweep_mode": self.sweep_mode,
            "tied": self.tied,
            "seeds": self.seeds,
            "base_seed": self.base_seed,
            "solve_threshold": self.threshold,
            "pbt": None if self.pbt is None else self.pbt.to_json(),
            "schedule": None if self.schedule is None else self.schedule.to_json(),
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "RunSpec":
        return cls(
            config=Config(**renamed.migrate_config(d["config"])),
            sweep=dict(d["sweep"]),
            sweep_mode=d["sweep_mode"],
            tied=dict(d.get("tied", {})),
            seeds=d["seeds"],
            base_seed=d["base_seed"],
            name=d["name"],
            solve_threshold=d["solve_threshold"],
            pbt=None if d.get("pbt") is None else pbt.PBT.from_json(d["pbt"]),  # absent from runs written before PBT
            schedule=None if d.get("schedule") is None else pbt.Schedule.from_json(d["schedule"]),
        )


def read_run_dir(run_dir: str | Path) -> tuple[RunSpec, dict]:
    """The spec of an existing run and its whole config.json (fields under their current names), for ``--resume``."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise UsageError(f"{str(run_dir)!r} is not a run directory (it has no {CONFIG_FILE})")
    try:
        record = renamed.migrate_record(json.loads(path.read_text()))
    except (ValueError, KeyError, TypeError) as e:
        raise UsageError(f"{path} is not a readable run config ({type(e).__name__}: {e})") from None
    if isinstance(record.get("env_source"), Mapping):  # an environment the user registered: register it here too
        try:
            envs.load_source(record["config"]["env"], record["env_source"])
        except ValueError as e:
            raise UsageError(f"cannot read {path}: {e}") from None
    try:
        return RunSpec.from_json(record), record
    except (ValueError, KeyError, TypeError) as e:
        raise UsageError(f"{path} is not a readable run config ({type(e).__name__}: {e})") from None


# --------------------------------------------------------------------------- config.json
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


def run_record(spec: RunSpec, population: Population, config_file: str | Path, memory_plan: Mapping, command: Sequence[str]) -> dict:
    """A new run's config.json: its spec, and what else a reader needs to know how it came about."""
    return {
        **spec.to_json(),
        "config_file": str(Path(config_file).absolute()),
        "members": member_record(spec, population),
        "memory_plan": dict(memory_plan),
        **({"env_source": envs.SOURCES[spec.config.env]} if spec.config.env in envs.SOURCES else {}),  # see read_run_dir
        "command": list(command),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "environment": outputs.environment_info(),
    }


def record_resume(record: dict, command: Sequence[str]) -> None:
    """Add this resume, and where it runs, to ``record``'s ``resumed`` entries."""
    entry = {"at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "command": list(command), "environment": outputs.environment_info()}
    record.setdefault("resumed", []).append(entry)


def resumed_elsewhere(record: Mapping) -> bool:
    """Whether the last resume runs on other package versions or devices than the run started on (its results may differ)."""
    here = record["resumed"][-1]["environment"]
    return any(here[k] != record.get("environment", {}).get(k) for k in ("packages", "devices"))


def write_record(run_dir: str | Path, record: Mapping) -> None:
    """Write config.json atomically; in a multi-host run only process 0 writes, the others only compute."""
    if sharding.is_writer():
        checkpoint.write_json_atomic(Path(run_dir) / CONFIG_FILE, record)


class RunDirError(UsageError):
    """A run directory that cannot be used as asked: bad input like any other (one ``error:`` line, exit status 2)."""


# --------------------------------------------------------------------------- the lock
class RunLock:
    """An exclusive lock on a run directory, held until :meth:`release` or the process's end."""

    def __init__(self, directory: Path, fd: int | None):
        self.directory = directory
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            if fcntl is not None:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "RunLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def lock(directory: str | os.PathLike) -> RunLock:
    """Take the run directory's lock, or raise :class:`RunDirError` naming the process that holds it."""
    directory = Path(directory)
    path = directory / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as e:
        raise RunDirError(f"cannot lock run directory {str(directory)!r}: {e.strerror or e}") from None
    if fcntl is not None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # BlockingIOError: someone holds it
            os.lseek(fd, 0, os.SEEK_SET)
            holder = os.read(fd, 200).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise RunDirError(
                f"run directory {str(directory)!r} is in use by {holder}; wait for it to end or stop it"
            ) from None
    os.ftruncate(fd, 0)
    os.lseek(fd, 0, os.SEEK_SET)
    os.write(fd, f"process {os.getpid()} on {socket.gethostname()} (since {time.strftime('%Y-%m-%d %H:%M:%S')})\n".encode())
    return RunLock(directory, fd)


# --------------------------------------------------------------------------- checks (no writes)
def foreign_paths(directory: Path) -> list[str]:
    """Paths under ``directory`` that no run writes (relative, '/'-separated, sorted), at every depth.

    A foreign folder is one path (nothing below it is looked at); a folder of a run's is
    looked into. A folder that cannot be read or changed raises :class:`RunDirError`:
    --force could not delete what is in it.
    """
    foreign = []

    def walk(folder: Path, prefix: str) -> None:
        _check_access(directory, folder)
        for entry in sorted(os.scandir(folder), key=lambda e: e.name):
            path = prefix + entry.name
            link = entry.is_symlink()
            if not any(pattern.fullmatch(path) for pattern in (RUN_LINKS if link else RUN_PATHS)):
                foreign.append(path)
            elif not link and entry.is_dir():
                walk(Path(entry.path), path + "/")

    walk(directory, "")
    return foreign


def _check_access(run_dir: Path, folder: Path) -> None:
    if not os.access(folder, os.R_OK | os.W_OK | os.X_OK):
        where = "it" if folder == run_dir else repr(folder.relative_to(run_dir).as_posix())
        raise RunDirError(f"cannot replace run directory {str(run_dir)!r}: no permission to delete what is in {where}")


def is_empty(directory: Path) -> bool:
    """Nothing in it but (perhaps) a lock file."""
    return all(p.name == LOCK_FILE for p in directory.iterdir())


def check_out_dir(run_dir: Path, force: bool) -> None:
    """Raise :class:`RunDirError` unless ``run_dir`` can become a new run directory (it writes nothing).

    A new directory must be creatable; an existing one may be used if it is empty, or
    replaced with ``force`` if it is a run directory (see the module docstring).
    """
    text = str(run_dir)
    paths.check_name(run_dir, "--out")  # a name too long or with a control character would fail half-way
    if run_dir.is_symlink():
        raise RunDirError(f"--out {text!r} is a symbolic link (to {os.readlink(run_dir)!r}); give a real directory")
    resolved, cwd = run_dir.resolve(), Path.cwd().resolve()
    if resolved == cwd or resolved in cwd.parents:
        raise RunDirError(f"--out {text!r} is the current directory or one of its parents; give a directory for the run, e.g. runs/NAME")
    if not run_dir.exists():
        ancestor = run_dir.absolute().parent
        while not ancestor.exists():
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise RunDirError(f"cannot create run directory {text!r}: {str(ancestor)!r} is not a directory")
        if not os.access(ancestor, os.W_OK | os.X_OK):
            raise RunDirError(f"cannot create run directory {text!r}: no permission to write in {str(ancestor)!r}")
        return
    if not run_dir.is_dir():
        raise RunDirError(f"{text!r} exists and is not a directory")
    if is_empty(run_dir):
        return
    if not force:
        raise RunDirError(f"run directory {text!r} already exists; pass --force to replace it, or --resume to continue it")
    if not (run_dir / CONFIG_FILE).is_file():
        raise RunDirError(f"{text!r} is not a run directory; refusing to delete it, even with --force (it has no {CONFIG_FILE})")
    foreign = foreign_paths(run_dir)  # and every folder it would delete from can be changed
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise RunDirError(f"{text!r} is not a run directory; refusing to delete it, even with --force "
                          f"(it holds {foreign[0]!r}{more}, which no run writes)")


# --------------------------------------------------------------------------- claims (writes)
def default_run_dir(name: str, root: Path = Path("runs")) -> Path:
    """A fresh default name: the time to the second and a random suffix (a taken name draws another)."""
    return root / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(2)}"


def claim(run_dir: Path | None, force: bool = False, name: str = "run", root: Path = Path("runs")) -> tuple[Path, RunLock]:
    """Create (or take over) a run directory and lock it; returns ``(directory, lock)``.

    ``run_dir=None`` claims a new default directory under ``root`` for ``name``. An
    existing directory is checked again under its lock, since another process may have
    written it since :func:`check_out_dir`; with ``force`` its entries are then deleted.
    """
    if run_dir is None:
        created = _makedirs(root, root)
        with _removed_on_failure(created):
            for _ in range(1000):
                candidate = default_run_dir(name, root)
                if _mkdir_exclusive(candidate, candidate):
                    return candidate, lock(candidate)
            raise RunDirError(f"could not find a free run directory name under {str(root)!r}")
    check_out_dir(run_dir, force)
    created = _makedirs(run_dir.parent, run_dir)
    with _removed_on_failure(created):
        if _mkdir_exclusive(run_dir, run_dir):
            return run_dir, lock(run_dir)
    held = lock(run_dir)  # it exists: take it over first, then look at it
    try:
        check_out_dir(run_dir, force)
        if not is_empty(run_dir):
            clear(run_dir)  # check_out_dir allowed it: --force on a run directory
    except BaseException:
        held.release()
        raise
    return run_dir, held


def clear(run_dir: Path) -> None:
    """Delete a run directory's entries, except its lock (which the caller holds)."""
    for entry in run_dir.iterdir():
        if entry.name == LOCK_FILE:
            continue
        try:
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
        except OSError as e:  # checked before (check_out_dir), so only what changed since, e.g. a read-only filesystem
            raise RunDirError(f"cannot replace run directory {str(run_dir)!r}: {e.strerror or e} ({e.filename})") from None


def _mkdir_exclusive(path: Path, shown: Path) -> bool:
    """Create ``path``; False if it exists already. Other failures are one-line errors."""
    try:
        os.mkdir(path)
        return True
    except FileExistsError:
        return False
    except OSError as e:
        raise RunDirError(f"cannot create run directory {str(shown)!r}: {e.strerror or e}") from None


def _makedirs(path: Path, shown: Path) -> list[Path]:
    """Create ``path`` and its missing parents; returns those it created, outermost first."""
    missing = [p for p in (path, *path.parents) if not p.exists()][::-1]
    created = []
    try:
        for folder in missing:
            folder.mkdir(exist_ok=True)
            created.append(folder)
    except OSError as e:
        _remove_empty(created)
        raise RunDirError(f"cannot create run directory {str(shown)!r}: {e.strerror or e}") from None
    return created


@contextlib.contextmanager
def _removed_on_failure(created: list[Path]):
    """Remove the (still empty) folders ``created`` for a claim that fails: a refused run leaves no ``runs/`` behind."""
    try:
        yield
    except BaseException:
        _remove_empty(created)
        raise


def _remove_empty(folders: list[Path]) -> None:
    for folder in reversed(folders):
        try:
            folder.rmdir()
        except OSError:  # not empty: another process put something there since
            pass
