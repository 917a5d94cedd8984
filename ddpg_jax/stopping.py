"""Stopping a run early without losing a finished chunk: a scheduler's SIGTERM, or ``--time-limit``.

Schedulers (SLURM's preemption, a job's time limit) send SIGTERM some time before they
kill a job. While a :class:`StopAtChunkBoundary` is active, the first SIGTERM asks the run
to stop at the next chunk boundary, with a checkpoint, as a time limit does; a second
SIGTERM stops it at once, as Ctrl-C does (at the last checkpoint). The object is the
driver's ``stop_fn`` (:func:`ddpg_jax.driver.run_population`), asked after every chunk.
In a run over several processes each asks ``agree`` (:func:`ddpg_jax.cluster.any_process`),
so that a SIGTERM or a time limit seen by any process stops every one after the same chunk.
"""

from __future__ import annotations

import signal
import sys
import time
from typing import Callable


class StopAtChunkBoundary:
    """``stop_fn`` for the driver: True once SIGTERM arrived (while active) or ``time_limit`` seconds have passed."""

    def __init__(self, time_limit: float | None = None, catch_sigterm: bool = True, agree: Callable[[bool], bool] = bool):
        self.deadline = None if time_limit is None else time.monotonic() + time_limit
        self.catch_sigterm, self.sigterm, self._previous = catch_sigterm, False, None
        self.agree, self.by_another_process = agree, False

    def __call__(self) -> bool:
        here = self.sigterm or self.past_deadline()
        stop = self.agree(here)
        self.by_another_process = stop and not here
        return stop

    def past_deadline(self) -> bool:
        return self.deadline is not None and time.monotonic() > self.deadline

    def reason(self) -> str:
        """Why a run that ended with ``KeyboardInterrupt`` stopped, for its last line."""
        if self.sigterm:
            return "stopped by SIGTERM"
        if self.past_deadline():
            return "stopped at --time-limit"
        return "stopped with another process of the run" if self.by_another_process else "interrupted"

    def _handle(self, signum, frame):
        if self.sigterm:
            raise KeyboardInterrupt("second SIGTERM")
        self.sigterm = True
        print("\nSIGTERM: stopping after this chunk, with a checkpoint (a second SIGTERM stops at once)", file=sys.stderr)

    def __enter__(self):
        if self.catch_sigterm:
            try:
                self._previous = signal.signal(signal.SIGTERM, self._handle)
            except ValueError:  # not the main thread: signals cannot be handled here
                self.catch_sigterm = False
        return self

    def __exit__(self, *exc):
        if self.catch_sigterm:  # None: the previous handler was not set from Python; the default is the best guess
            signal.signal(signal.SIGTERM, signal.SIG_DFL if self._previous is None else self._previous)
