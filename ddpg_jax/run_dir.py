"""Run directories: claimed, locked and replaced safely. (What ``config.json`` holds is :mod:`ddpg_jax.run_spec`'s.)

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

Every refusal is a :class:`RunDirError`, a :class:`~ddpg_jax.run_spec.UsageError`: one line for the user.
"""
from __future__ import annotations

import contextlib
import os
import re
import secrets
import shutil
import socket
import time
from pathlib import Path

from ddpg_jax import checkpoint, evaluate, loggers, outputs, paths, render, run_spec
from ddpg_jax.run_spec import CONFIG_FILE, UsageError

try:
    import fcntl
except ImportError:  # Windows: no flock; run directories are still claimed atomically, just not locked
    fcntl = None

LOCK_FILE = ".lock"
RUN_DIR_PATTERNS = (re.escape(LOCK_FILE),)

# What ``python -m ddpg_jax.run`` and the tools that read a run (evaluate, render) write into it, as each writer
# names it: paths relative to the run directory, matched whole, at every depth. A directory holding anything
# else is not deleted by --force. Symbolic links are a writer's only where it names them as links (W&B's).
RUN_PATHS = tuple(re.compile(pattern) for pattern in (
    *RUN_DIR_PATTERNS, *run_spec.RUN_DIR_PATTERNS, *outputs.RUN_DIR_PATTERNS, *checkpoint.RUN_DIR_PATTERNS, *loggers.RUN_DIR_PATTERNS,
    *evaluate.RUN_DIR_PATTERNS, *render.RUN_DIR_PATTERNS,
))
RUN_LINKS = tuple(re.compile(pattern) for pattern in loggers.RUN_DIR_LINKS)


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
