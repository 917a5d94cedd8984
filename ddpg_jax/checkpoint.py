"""Checkpoint IO: the resumable training checkpoint, and the final parameters.

Two formats for two readers:

* ``checkpoint.npz`` is the driver's own resume point: every leaf of the
  ``TrainState`` and the host-side records, flattened into arrays of one ``.npz`` file,
  each named by its path in the tree, plus a JSON ``meta`` entry. Restoring needs no pickle and no
  orbax: the leaves go back into the tree structure of a template that
  ``jax.eval_shape(trainer.init, ...)`` builds, and every shape and dtype is
  checked on the way. The file is written **atomically** (a temporary file in the
  same directory, fsync, ``os.replace``, fsync of the directory): a crash or a
  Ctrl-C in the middle of a write leaves the previous checkpoint untouched and at
  worst a stale ``.tmp`` file, which is ignored and later removed.
* ``params/`` holds the final networks that the algorithm names (DDPG's ``actor``,
  ``critic``, ``target_actor``, ``target_critic``; TD3's twin ``critics``) and the
  best-evaluation actor (``best_actor``) of every member, with a leading member axis, written with orbax so that any JAX code can read it;
  :func:`load_params` reads it back as numpy.

JAX PRNG keys in this project are raw ``uint32`` arrays, so they are plain arrays here.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import sys
import tempfile
import traceback
from pathlib import Path
from typing import Any, Callable, Mapping

import jax
import numpy as np

from ddpg_jax.run_files import CHECKPOINT_FILE

PARAMS_DIR = "params"
FORMAT_VERSION = 2  # 2: leaves named by tree path; 1: by position (read, and migrated by ddpg_jax.resume)
READABLE_FORMATS = (1, 2)
_META_KEY = "__meta__"
_TMP_SUFFIX = ".tmp"
_PARAMS_DIRS = rf"{re.escape(PARAMS_DIR)}(\.orbax-checkpoint-tmp-\d+)?"  # params/, or orbax's folder while it writes params/
_ORBAX_FILES = ("_CHECKPOINT_METADATA", "_METADATA", "_sharding", "commit_success.txt", "manifest.ocdbt", "descriptor")
RUN_DIR_PATTERNS = (  # what this module writes into a run directory, as paths relative to it (see run_dir.RUN_PATHS)
    re.escape(CHECKPOINT_FILE),
    rf"\.[^/]+{re.escape(_TMP_SUFFIX)}",  # write_atomic's temporaries, left by interrupted writes
    # params/ as orbax (OCDBT) lays it out: its metadata files, and its data files named by hashes.
    _PARAMS_DIRS,
    rf"{_PARAMS_DIRS}/({'|'.join(map(re.escape, _ORBAX_FILES))})",
    rf"{_PARAMS_DIRS}/(ocdbt\.process_\d+|array_metadatas)",
    rf"{_PARAMS_DIRS}/(ocdbt\.process_\d+/)?(d|d/[0-9a-f]+|manifest\.ocdbt)",
    rf"{_PARAMS_DIRS}/array_metadatas/process_\d+",
)


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used: unreadable, or from another run or version."""


# --------------------------------------------------------------------------- atomic files
def write_atomic(path: str | os.PathLike, write: Callable[[Any], None], mode: str = "wb") -> Path:
    """Write ``path`` through ``write(file)`` so that readers see the old or the new file, never half.

    The data goes to a temporary file in the same directory (``os.replace`` is atomic
    only within one filesystem), is fsynced, and then replaces ``path``; the directory
    is fsynced too so that the rename itself survives a power cut.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=_TMP_SUFFIX)
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the mode every other file of the run gets
        with os.fdopen(fd, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:  # KeyboardInterrupt included: never leave a half file behind a good name
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_directory(path.parent)
    return path


def write_json_atomic(path: str | os.PathLike, obj: Any) -> Path:
    """Standard JSON: a NaN or infinite float (e.g. a timing that was never measured) is written as null."""
    text = json.dumps(_finite_json(obj), indent=2, sort_keys=False, default=str, allow_nan=False) + "\n"
    return write_atomic(path, lambda f: f.write(text), mode="w")


def _finite_json(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    return obj


def _read_umask() -> int:
    mask = os.umask(0)  # reading the umask means setting it: done once, at import, before any thread writes
    os.umask(mask)
    return mask


_UMASK = _read_umask()


def _fsync_directory(directory: Path) -> None:
    if os.name != "posix":
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def remove_stale_temporaries(directory: str | os.PathLike, name: str = CHECKPOINT_FILE) -> list[Path]:
    """Delete the temporaries that interrupted :func:`write_atomic` calls for ``directory/name`` left."""
    stale = [p for p in Path(directory).glob(f".{name}.*{_TMP_SUFFIX}") if p.is_file()]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


# --------------------------------------------------------------------------- pytrees <-> arrays
def leaf_name(prefix: str, path) -> str:
    """The array name of the leaf at tree ``path``: ``prefix/`` then its keys joined by ``/`` (``state/members/agent/actor/params/Dense_0/kernel``)."""
    return f"{prefix}/{jax.tree_util.keystr(path, simple=True, separator='/')}"


def flatten_tree(prefix: str, tree: Any) -> dict[str, np.ndarray]:
    """The leaves of ``tree`` as host arrays, each named by its path in the tree (:func:`leaf_name`).

    Names by path, not by position: adding a field to a state changes no other leaf's name."""
    paths_and_leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {leaf_name(prefix, path): np.asarray(jax.device_get(leaf)) for path, leaf in paths_and_leaves}


def unflatten_tree(prefix: str, arrays: Mapping[str, np.ndarray], template: Any, leading: bool = True) -> Any:
    """Rebuild ``template``'s tree from the arrays :func:`flatten_tree` named ``prefix/...``.

    ``template`` is any tree of objects with ``shape`` and ``dtype`` (e.g. the output of
    ``jax.eval_shape``). Every leaf's dtype must match, and its shape too, except the
    leading axis when ``leading=False`` (used for per-member arrays of varying count). A
    leaf the checkpoint lacks, or an array under ``prefix`` the template has no place for,
    raises :class:`CheckpointError` naming it.
    """
    paths_and_leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    names = [leaf_name(prefix, path) for path, _ in paths_and_leaves]
    missing = [n for n in names if n not in arrays]
    unknown = sorted(set(k for k in arrays if k.startswith(prefix + "/")) - set(names))
    if missing or unknown:
        raise CheckpointError("the checkpoint does not fit this version's state: "
                              + "; ".join(filter(None, [_few("it lacks", missing), _few("it has no place for", unknown)])))
    leaves = []
    for name, (_, want) in zip(names, paths_and_leaves):
        got = arrays[name]
        shape_ok = got.shape == tuple(want.shape) if leading else got.shape[1:] == tuple(want.shape)[1:]
        if not shape_ok or got.dtype != np.dtype(want.dtype):
            raise CheckpointError(f"checkpoint leaf {name} is {got.dtype}{list(got.shape)}, the model needs {np.dtype(want.dtype)}{list(want.shape)}")
        leaves.append(got)
    return jax.tree.unflatten(treedef, leaves)


def unflatten_positional(prefix: str, arrays: Mapping[str, np.ndarray], template: Any) -> Any:
    """``template``'s tree from arrays named by leaf position, ``prefix/00000``, ``prefix/00001``, ... (format 1's names)."""
    leaves, treedef = jax.tree.flatten(template)
    names = sorted(k for k in arrays if k.startswith(prefix + "/"))
    if len(names) != len(leaves):
        raise CheckpointError(f"checkpoint has {len(names)} arrays under {prefix!r}, the model needs {len(leaves)}")
    return jax.tree.unflatten(treedef, [arrays[f"{prefix}/{i:05d}"] for i in range(len(leaves))])


def _few(what: str, names: list[str], limit: int = 4) -> str:
    if not names:
        return ""
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return f"{what} {', '.join(names[:limit])}{more}"


# --------------------------------------------------------------------------- the training checkpoint
def checkpoint_path(directory: str | os.PathLike) -> Path:
    return Path(directory) / CHECKPOINT_FILE


def save_checkpoint(directory: str | os.PathLike, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> Path:
    """Atomically replace ``directory/checkpoint.npz`` with ``arrays`` and the JSON-able ``meta``."""
    if _META_KEY in arrays:
        raise ValueError(f"{_META_KEY!r} is reserved")
    payload = dict(arrays)
    payload[_META_KEY] = np.array(json.dumps({"format": FORMAT_VERSION, **meta}))
    Path(directory).mkdir(parents=True, exist_ok=True)
    return write_atomic(checkpoint_path(directory), lambda f: np.savez(f, **payload))


def load_checkpoint(directory: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict] | None:
    """``(arrays, meta)`` of the checkpoint in ``directory``, or None if there is none.

    Temporary files of interrupted writes are removed, never read. A checkpoint file
    that exists but cannot be read raises :class:`CheckpointError` rather than
    silently restarting the run.
    """
    if not Path(directory).is_dir():
        return None
    remove_stale_temporaries(directory)
    path = checkpoint_path(directory)
    if not path.exists():
        return None
    _check_is_npz(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        meta = json.loads(arrays.pop(_META_KEY).item())
    except Exception as e:  # zipfile.BadZipFile, ValueError, KeyError, OSError, EOFError ...
        raise CheckpointError(f"checkpoint {path} is unreadable ({type(e).__name__}: {e})") from e
    if meta.get("format") not in READABLE_FORMATS:
        raise CheckpointError(f"checkpoint {path} has format {meta.get('format')!r}, this version reads {READABLE_FORMATS}")
    return arrays, meta


def _check_is_npz(path: Path) -> None:
    """A checkpoint is a zip archive (``.npz``); numpy would call anything else pickled data, which misleads."""
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as e:
        raise CheckpointError(f"checkpoint {path} is unreadable ({e.strerror or e})") from None
    if head != b"PK\x03\x04":
        what = "empty" if not head else f"not an .npz archive (it starts with {head!r})"
        raise CheckpointError(f"checkpoint {path} is unreadable: {what}, not a checkpoint this program wrote; "
                              "move it away to start the run again from its beginning")


def load_checkpoint_meta(directory: str | os.PathLike) -> dict | None:
    """Only the ``meta`` of the checkpoint in ``directory`` (cheap: no array is read), or None."""
    path = checkpoint_path(directory)
    if not path.exists():
        return None
    _check_is_npz(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            return json.loads(npz[_META_KEY].item())
    except Exception as e:
        raise CheckpointError(f"checkpoint {path} is unreadable ({type(e).__name__}: {e})") from e


def remove_checkpoint(directory: str | os.PathLike) -> None:
    checkpoint_path(directory).unlink(missing_ok=True)
    remove_stale_temporaries(directory)


# --------------------------------------------------------------------------- final parameters
def save_params(run_dir: str | os.PathLike, params: Mapping[str, Any]) -> Path:
    """Write the final networks (a dict of param trees with a leading member axis) to ``run_dir/params``.

    orbax writes into a temporary directory and renames it when complete, so a
    reader never sees a partial ``params/``.
    """
    import orbax.checkpoint as ocp  # deferred: orbax is slow to import and only needed here

    path = (Path(run_dir) / PARAMS_DIR).absolute()
    with ocp.StandardCheckpointer(multiprocessing_options=_this_process_alone(ocp)) as checkpointer:  # closed once written
        checkpointer.save(path, jax.tree.map(np.asarray, dict(params)), force=True)
        checkpointer.wait_until_finished()
    return path


def _this_process_alone(ocp):
    """orbax's options for a checkpoint that this process reads or writes alone: in a multi-process run only process 0
    writes ``params/`` (the arrays are on its host already), and orbax must not wait for the others at its barriers."""
    me = jax.process_index()
    return ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me})


def load_params(run_dir: str | os.PathLike) -> dict:
    """The final parameters of a run as numpy arrays with a leading member axis.

    Returns the algorithm's ``networks`` and ``"best_actor"`` (for DDPG ``{"actor", "critic",
    "target_actor", "target_critic", "best_actor"}``), each a flax params tree. Member
    ``k`` is row ``k`` of ``config.json``'s member table, so e.g. ``jax.tree.map(lambda x: x[k], params["actor"])`` is member ``k``'s actor, ready
    for ``trainer.act``.
    """
    import orbax.checkpoint as ocp

    path = (Path(run_dir) / PARAMS_DIR).absolute()
    if not path.is_dir():
        raise FileNotFoundError(f"no saved parameters at {path}")
    try:
        with ocp.StandardCheckpointer(multiprocessing_options=_this_process_alone(ocp)) as checkpointer:  # closed however it ends
            return checkpointer.restore(path)
    except Exception as e:  # orbax and tensorstore raise many kinds (ValueError, OSError, JSON and Unicode errors, ...)
        _ignore_abandoned_reads(path)
        detail = (str(e).strip().splitlines() or [""])[0].split(" [tensorstore_spec=")[0]  # the spec is a page of JSON
        raise CheckpointError(f"the saved parameters in {path} are unreadable ({type(e).__name__}: {detail})") from None


def _ignore_abandoned_reads(path: Path) -> None:
    """Drop what a failed restore of ``path`` leaves behind, and nothing else: its error is reported already.

    When one read of a restore fails, orbax's ``asyncio.run`` ends and closes its event loop;
    tensorstore then finishes the other reads on its own threads. Each one's callback
    (``loop.call_soon_threadsafe``) finds the loop closed, a ``RuntimeError: Event loop is
    closed`` for ``sys.unraisablehook``, and each failed read's future is collected with its
    error unread, which asyncio logs ("Future exception was never retrieved"): a page of
    tracebacks after the one error line, as the process goes on or ends.
    """
    previous = sys.unraisablehook

    def hook(unraisable) -> None:
        error, frames = unraisable.exc_value, traceback.extract_tb(unraisable.exc_traceback)
        if not (isinstance(error, RuntimeError) and str(error) == "Event loop is closed" and any(f.name == "call_soon_threadsafe" for f in frames)):
            previous(unraisable)

    def unread_error_of_this_restore(record: logging.LogRecord) -> bool:
        error = record.exc_info[1] if record.exc_info else None
        return not (record.getMessage().startswith("Future exception was never retrieved") and str(path) in str(error))

    sys.unraisablehook = hook
    logging.getLogger("asyncio").addFilter(unread_error_of_this_restore)
