"""Paths a user types, checked before anything is created: ``--out`` and ``--resume`` of the command line, and the run
directories and ``--out`` files of :mod:`ddpg_jax.evaluate` and :mod:`ddpg_jax.render`.

The filesystem would refuse some paths half-way, after a parent directory was made (an empty
``runs/`` left behind) or with a traceback. :func:`check_path` refuses them first, each with a
:class:`~ddpg_jax.run_spec.UsageError` (one ``error:`` line):

* **length**: each component against the filesystem's ``NAME_MAX`` and the whole path against
  its ``PATH_MAX``, both asked of the nearest folder that exists (``os.pathconf``), in bytes;
* **characters**: NUL and control characters (a newline would also break the one-line messages
  that name the path), and text that the filesystem's encoding cannot write;
* **permissions**: what the use needs, of the path itself when it exists, else of the nearest
  folder that exists (where it would be created).
"""

from __future__ import annotations

import os
from pathlib import Path

READ, WRITE = os.R_OK | os.X_OK, os.W_OK | os.X_OK  # a folder's permissions: to list and enter it; to create and delete in it
_SHOWN = 60  # characters of a long name shown in a message


class PathError(ValueError):
    """A path that cannot be used as asked (a :class:`~ddpg_jax.run_spec.UsageError` where the command line raises it)."""


def shown(text: str) -> str:
    """``text`` for a one-line message: quoted, and cut in the middle when long."""
    if len(text) > 2 * _SHOWN:
        text = f"{text[:_SHOWN]}...{text[-_SHOWN:]}"
    return repr(text)


def nearest_existing(path: Path) -> Path:
    """``path`` itself if it exists, else its nearest ancestor that does (made absolute)."""
    path = Path(os.path.abspath(path))
    while not os.path.lexists(path) and path != path.parent:  # lexists: False for a name too long, not an error
        path = path.parent
    return path


def check_characters(text: str, what: str) -> None:
    bad = next((c for c in text if ord(c) < 32 or ord(c) == 127), None)
    if bad is not None:
        raise PathError(f"{what} {shown(text)} holds the control character {bad!r}; give a path without one")
    try:
        os.fsencode(text)
    except UnicodeEncodeError:
        raise PathError(f"{what} {shown(text)} holds characters this filesystem's encoding cannot write") from None


def check_length(path: Path, what: str) -> None:
    absolute = Path(os.path.abspath(path))
    anchor = nearest_existing(absolute)
    anchor = anchor if anchor.is_dir() else anchor.parent
    name_max, path_max = os.pathconf(anchor, "PC_NAME_MAX"), os.pathconf(anchor, "PC_PATH_MAX")
    for part in absolute.parts[1:]:
        if len(os.fsencode(part)) > name_max:
            raise PathError(f"{what} {shown(str(path))}: the name {shown(part)} is {len(os.fsencode(part))} bytes long; "
                            f"this filesystem allows {name_max}")
    if len(os.fsencode(str(absolute))) >= path_max:  # PATH_MAX counts the terminating NUL
        raise PathError(f"{what} {shown(str(path))} is {len(os.fsencode(str(absolute)))} bytes long as an absolute path; "
                        f"this system allows {path_max - 1}")


def check_name(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a :class:`~pathlib.Path` if its characters and length are ones the filesystem takes; else :class:`PathError`."""
    text = os.fspath(path)
    if not text.strip():
        raise PathError(f"{what} is empty; give a path")
    check_characters(text, what)
    check_length(Path(text), what)
    return Path(text)


def check_path(path: str | os.PathLike, what: str, *, directory: bool | None = None, must_exist: bool = False,
               access: int = READ) -> Path:
    """``path`` as a :class:`~pathlib.Path`, once it is known to be usable; else :class:`PathError`.

    ``what`` names it in the message (``"--out"``); ``directory`` says what it must be when
    it exists (None: either); ``must_exist`` refuses one that does not; ``access`` is the
    permission it needs (:data:`READ`, :data:`WRITE` or both): of the folder itself, or for
    a file or a path still to be created, of the folder it is (or will be) in.
    """
    path = check_name(path, what)
    text = str(path)
    exists = os.path.lexists(path)
    if must_exist and not exists:
        raise PathError(f"{what} {shown(text)} does not exist")
    if exists and directory is not None and path.is_dir() != directory:
        raise PathError(f"{what} {shown(text)} is {'not ' if directory else ''}a directory")
    folder = path if exists and path.is_dir() else nearest_existing(path if not exists else path.parent)
    if not folder.is_dir():
        raise PathError(f"{what} {shown(text)} cannot be created: {shown(str(folder))} is not a directory")
    if not os.access(folder, access):
        need = {READ: "read", WRITE: "write in", READ | WRITE: "read and write in"}[access]
        raise PathError(f"{what} {shown(text)}: no permission to {need} {shown(str(folder))}")
    return path
