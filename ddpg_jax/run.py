"""``python -m ddpg_jax.run config.py [options]``: the command line's entry point.

With ``--distributed`` the process joins the cluster (:mod:`ddpg_jax.cluster`) before the
command line itself is imported: ``jax.distributed`` must start before anything touches a
JAX backend, and importing the environments already does (gymnax makes arrays as it is
imported). Everything else is :mod:`ddpg_jax.cli`.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
from typing import NoReturn, Sequence


def _cluster_arguments(argv: Sequence[str]) -> argparse.Namespace:
    """``--distributed`` and ``--connect-timeout``, read before anything else (the full parser checks them again)."""
    early = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    early.add_argument("--distributed", action="store_true")
    early.add_argument("--connect-timeout", type=float, default=None)
    try:
        return early.parse_known_args(list(argv))[0]
    except SystemExit:  # a malformed --connect-timeout: the full parser says so in its own words
        return argparse.Namespace(distributed=False, connect_timeout=None)


def main(argv: Sequence[str] | None = None) -> int:
    """The entry point; returns the exit status (0 done, 1 a write failed or a process of a --distributed run was lost, 2 bad input,
    3 done with diverged members, 130 interrupted)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    early = _cluster_arguments(argv)
    if early.distributed and "-h" not in argv and "--help" not in argv:
        from ddpg_jax import cluster

        try:
            cluster.initialize_distributed(timeout_s=early.connect_timeout or cluster.CONNECT_TIMEOUT_S)
        except cluster.JoinError as e:
            print(f"error: {e}", file=sys.stderr)
            return cluster.EXIT_CANNOT_JOIN
    from ddpg_jax import cli

    if not early.distributed:
        return cli.main(argv)
    import jax

    try:
        return cli.main(argv)
    except jax.errors.JaxRuntimeError as e:  # a collective failed: another process of the run is gone
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        print(f"error: process {jax.process_index()} lost the other processes of the run ({first}); the last checkpoint "
              "stands: continue with --resume RUN_DIR --distributed in every process", file=sys.stderr)
        sys.stderr.flush()
        sys.stdout.flush()
        # not sys.exit: jax.distributed's shutdown would wait for the lost processes, then abort
        getattr(os._exit, "real", os._exit)(cli.EXIT_FAILED)


class _ExitStatus:
    """The process's exit status is the run's: ``os._exit`` from other code (a config file's thread or ``atexit``
    handler) cannot end the run early or replace its status.

    A config file runs in the training process (it may register environments there), so its
    threads and exit handlers live on after it is read. From here on ``os._exit`` called
    during the run from a thread other than the main one ends only that thread, with one
    warning line; called from the main thread, it stops the run as an error would; called
    once the run has its status (at interpreter shutdown), it exits with that status. A forked
    child's own ``os._exit`` is untouched.
    """

    def __init__(self):
        self.pid, self.status, self.real = os.getpid(), None, os._exit
        guarded = lambda code=0: self._exit(code)  # noqa: E731
        guarded.real = self.real
        os._exit = guarded

    def _exit(self, code) -> NoReturn:
        if os.getpid() != self.pid:  # a forked child's own exit
            self.real(code)
        if self.status is not None:  # at shutdown: the run's status stands
            self.real(self.status)
        if threading.current_thread() is not threading.main_thread():
            print(f"warning: a thread called os._exit({code}) during the run; ignored (the run's exit status is its own)",
                  file=sys.stderr, flush=True)
            raise SystemExit  # ends that thread alone, quietly
        raise RuntimeError(f"os._exit({code}) was called during the run")


def entry() -> NoReturn:
    """``python -m ddpg_jax.run`` and the ``ddpg-jax`` script: :func:`main` in a process whose exit status it keeps."""
    guard = _ExitStatus()
    guard.status = main()
    sys.stdout.flush()
    sys.exit(guard.status)


if __name__ == "__main__":
    entry()
