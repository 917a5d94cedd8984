"""How a configuration field is declared: static or sweepable, its default, its one-line doc, its range check.

:class:`ddpg_jax.config.Config` declares the fields every run has; an algorithm declares its
own in its module (``FIELDS``, :mod:`ddpg_jax.algorithms`), and the config takes them in.
This module imports nothing of the package, so both can use it.

* **static** fields set shapes, sizes, counts and code paths: changing one means a new compile;
* **sweepable** fields are float32 scalars passed into the program as data: each member of
  a population may have its own.

A check returns an error message, or None when the value is fine.
"""

from __future__ import annotations

import dataclasses
import difflib
from typing import Any, Callable

Check = Callable[[Any], "str | None"]


def static(default: Any, doc: str, check: Check | None = None) -> dataclasses.Field:
    return dataclasses.field(default=default, metadata={"doc": doc, "sweepable": False, "check": check})


def sweepable(default: float, doc: str, check: Check | None = None) -> dataclasses.Field:
    return dataclasses.field(default=default, metadata={"doc": doc, "sweepable": True, "check": check})


def positive(v):
    return None if v > 0 else "must be > 0"


def non_negative(v):
    return None if v >= 0 else "must be >= 0"


def unit_open_closed(v):
    return None if 0 < v <= 1 else "must be in (0, 1]"


def unit_closed(v):
    return None if 0 <= v <= 1 else "must be in [0, 1]"


def one_of(choices) -> Check:
    def check(v):
        if v in choices:
            return None
        close = difflib.get_close_matches(str(v), [str(c) for c in choices], n=1, cutoff=0.5)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        return f"must be one of {', '.join(map(repr, choices))}{hint}"

    return check
