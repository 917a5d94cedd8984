"""Config fields that were renamed: one line for a user who writes an old name, and old records read with the new one.

* **New input** (a config file's ``Config(...)``, ``--set``) that uses an old name is
  refused with one line that names the new one (:func:`message`, :func:`old_name_in`):
  silently mapping it would leave the old name in configs that are copied on.
* **Old records** (a run directory's ``config.json``, a checkpoint's meta) were written
  under the old name and cannot be edited by the user: they are read under the new one
  (:func:`migrate_config`, :func:`migrate_record`), so an old run still resumes and evaluates.
"""

from __future__ import annotations

import re
from typing import Any, Mapping

import envs

RENAMED_FIELDS = {"members_per_chunk": "members_per_slice"}  # old name -> new name ("chunk" is eval_every steps)


def message(old: str) -> str | None:
    """The one line for a field written under its old name, or None if ``old`` was never renamed."""
    new = RENAMED_FIELDS.get(old)
    return None if new is None else f"{old} was renamed {new}"


def old_name_in(error: BaseException) -> str | None:
    """The renamed field that ``error`` complains about (``Config(old=...)``, ``config.old``), or None."""
    if isinstance(error, TypeError):  # Config(members_per_chunk=4), config.replace(members_per_chunk=4)
        match = re.search(r"unexpected keyword argument '(\w+)'", str(error))
        name = match and match.group(1)
    elif isinstance(error, AttributeError):  # config.members_per_chunk
        name = getattr(error, "name", None)
    else:
        name = None
    return name if name in RENAMED_FIELDS else None


def migrate_config(config: Mapping[str, Any]) -> dict:
    """A config dict (``Config.to_dict()``) written by an older version, with every field under its current name.

    An environment id that became an id and a physics program (``mjx:Swimmer-v5``,
    ``envs.RENAMED``) is read as the two."""
    migrated = {RENAMED_FIELDS.get(name, name): value for name, value in config.items()}
    if migrated.get("env") in envs.RENAMED:
        migrated["env"], migrated["physics"] = envs.RENAMED[migrated["env"]]
    return migrated


def migrate_record(record: Mapping[str, Any]) -> dict:
    """A ``config.json`` written by an older version: its config's fields and its memory plan's keys under their current names."""
    migrated = dict(record)
    if isinstance(record.get("config"), Mapping):
        migrated["config"] = migrate_config(record["config"])
    if isinstance(record.get("memory_plan"), Mapping):  # e.g. requested_members_per_chunk
        migrated["memory_plan"] = {_renamed_within(key): value for key, value in record["memory_plan"].items()}
    return migrated


def _renamed_within(key: str) -> str:
    for old, new in RENAMED_FIELDS.items():
        key = re.sub(rf"(^|_){old}$", rf"\g<1>{new}", key)
    return key
