"""What plugs into the host loop between two chunks: the contract of a hook.

:func:`ddpg_jax.driver.run_population` trains a slice of members chunk by chunk. A hook
sees the run only there, between two chunks, never inside the compiled program:

* ``start_slice(view, hparams, records, saved) -> hparams``: a slice begins, fresh or
  resumed; the hook returns the slice's hyperparameters for its first chunk. ``saved``
  holds the checkpoint's arrays when the slice resumes from one (the hook finds its own
  there, those it gave :meth:`arrays`), None when it starts fresh;
* ``between_chunks(view, step, state, hparams, records, diverged) -> (state, hparams)``:
  after each chunk but a slice's last, at ``step`` environment steps per member: the hook
  may change the members' state (a jitted function of it, which may donate it) and their
  hyperparameters, and add rows to ``records`` (its own tables). ``diverged`` holds the
  members whose losses or parameters are non-finite now;
* ``revived(records) -> set``: the members whose last divergence this hook has answered by
  giving them a finite state (PBT's copies): they count as trained members again, and a
  second divergence is recorded as a new one;
* ``arrays() -> dict``: what the hook must keep to resume the slice in progress, for the
  checkpoint (numpy arrays, named under a prefix of its own);
* ``tables``: the tables it adds rows to (table -> column -> dtype), and ``fingerprint``:
  what a checkpoint must share with the run that resumes it (JSON-able; ``{}`` if nothing).

Hyperparameter schedules and population-based training are one hook
(:class:`ddpg_jax.hparam_changes.HyperparameterChanges`); another rule (say, stopping a
member early) is another hook, and needs no edit to the loop.
"""

from __future__ import annotations

from typing import Any, Mapping, NamedTuple, Protocol

import numpy as np

from ddpg_jax.config import HParams
from ddpg_jax.population import Population
from ddpg_jax.records import Records


class SliceView(NamedTuple):
    """The slice in training, as a hook sees it."""

    index: int  # which slice of the run
    members: np.ndarray  # the population ids of its members, padded to the slice size (the last repeated)
    n_real: int  # its real members, the first n_real of ``members``
    population: Population  # their seeds and starting hyperparameters, padded as ``members``


class Hook(Protocol):
    tables: Mapping[str, Mapping[str, Any]]
    fingerprint: Mapping[str, Any]

    def start_slice(self, view: SliceView, hparams: HParams, records: Records,
                    saved: Mapping[str, np.ndarray] | None) -> HParams: ...

    def between_chunks(self, view: SliceView, step: int, state, hparams: HParams, records: Records,
                       diverged: set) -> tuple[Any, HParams]: ...

    def arrays(self) -> dict[str, np.ndarray]: ...

    def revived(self, records: Records) -> set: ...
