"""A run over several processes (hosts): joining the cluster, who writes, and decisions every process shares.

``python -m ddpg_jax.run ... --distributed`` runs the same command in every process. Each
joins the cluster through ``jax.distributed`` before anything touches a JAX backend (this
module imports nothing of the trainer's: importing the environments already makes arrays),
then ``jax.devices()`` spans every process and the population is sharded over all of them.
Process 0 writes the run directory; every other process computes and writes nothing.
Decisions taken on the host between two chunks (stop now? which members does PBT copy?)
are taken from values every process holds alike (gathered by :func:`to_host`), or agreed through
:func:`any_process`.
"""

from __future__ import annotations

import functools
import os
import sys
import threading

import jax
import numpy as np

COORDINATOR, NUM_PROCESSES, PROCESS_ID = "DDPG_JAX_COORDINATOR", "DDPG_JAX_NUM_PROCESSES", "DDPG_JAX_PROCESS_ID"
EXIT_CANNOT_JOIN = 2  # as for bad input: the run did not start, nothing was written
CONNECT_TIMEOUT_S = 120  # how long a process waits for the others and the coordinator before it gives up


class JoinError(RuntimeError):
    """This process could not join the cluster: one line for the user."""


def initialize_distributed(coordinator_address: str | None = None, num_processes: int | None = None,
                           process_id: int | None = None, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Join a multi-process run: explicit arguments, else ``DDPG_JAX_*`` variables, else detected (SLURM, Open MPI).

    Raises :class:`JoinError` (one line) when the environment is malformed or the
    coordinator cannot be reached within ``timeout_s`` seconds.
    """
    coordinator_address = coordinator_address or os.environ.get(COORDINATOR)
    try:
        if num_processes is None and NUM_PROCESSES in os.environ:
            num_processes = int(os.environ[NUM_PROCESSES])
        if process_id is None and PROCESS_ID in os.environ:
            process_id = int(os.environ[PROCESS_ID])
    except ValueError as e:
        raise JoinError(f"{NUM_PROCESSES} and {PROCESS_ID} must be integers ({e})") from None
    where = f" at {coordinator_address}" if coordinator_address else ""
    failed = f"could not join the cluster{where} within {timeout_s:g} s (process {process_id} of {num_processes})"
    # jax ends the process from C++ when the cluster does not form in time (no exception to catch): this timer says
    # so in one line first, and ends it with the status of a run that could not start.
    watchdog = threading.Timer(timeout_s, _give_up, args=(f"error: {failed}",))
    watchdog.daemon = True
    watchdog.start()
    try:
        jax.distributed.initialize(coordinator_address=coordinator_address, num_processes=num_processes,
                                   process_id=process_id, initialization_timeout=int(timeout_s) + 30)
    except (RuntimeError, ValueError) as e:  # jax's own messages run to many lines; the first says what failed
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise JoinError(f"{failed}: {first}") from None
    finally:
        watchdog.cancel()


def _give_up(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
    getattr(os._exit, "real", os._exit)(EXIT_CANNOT_JOIN)  # from the watchdog's thread: the real one (ddpg_jax.run guards it)


def joined() -> bool:
    """Whether this process has joined a cluster through ``jax.distributed``."""
    is_initialized = getattr(jax.distributed, "is_initialized", None)  # jax >= 0.5
    if is_initialized is not None:
        return bool(is_initialized())
    from jax._src import distributed  # older jax: no public query

    return distributed.global_state.client is not None


def is_writer() -> bool:
    """Only process 0 writes the run directory and checkpoints in a multi-process run."""
    return jax.process_index() == 0


def to_host(tree):
    """Device arrays as numpy on this process; in a multi-process run, gathered from every process.

    The members spread over several processes are replicated by one program for the whole tree (compiled once per
    tree of shapes), not one collective per leaf.
    """
    if jax.process_count() == 1:
        return jax.device_get(tree)
    leaves, treedef = jax.tree.flatten(tree)
    spread = [i for i, x in enumerate(leaves) if isinstance(x, jax.Array) and not x.is_fully_replicated]
    meshes = {getattr(leaves[i].sharding, "mesh", None) for i in spread}
    if len(meshes) == 1 and None not in meshes:
        for i, x in zip(spread, _replicate(meshes.pop())([leaves[i] for i in spread])):
            leaves[i] = x
    elif spread:  # not the trainer's one mesh: jax's own gather, leaf by leaf
        from jax.experimental import multihost_utils

        for i in spread:
            leaves[i] = multihost_utils.process_allgather(leaves[i], tiled=True)
    return treedef.unflatten([np.asarray(x.addressable_data(0)) if isinstance(x, jax.Array) else np.asarray(x) for x in leaves])


@functools.lru_cache(maxsize=None)
def _replicate(mesh):
    from jax.sharding import NamedSharding, PartitionSpec

    return jax.jit(lambda leaves: leaves, out_shardings=NamedSharding(mesh, PartitionSpec()))


def any_process(flag: bool) -> bool:
    """True on every process when ``flag`` is True on any of them (a SIGTERM or a time limit reached by one)."""
    return any(gather_int(int(bool(flag))))


def gather_int(value: int) -> list[int]:
    """Every process's ``value``, in process order, on every process."""
    if jax.process_count() == 1:
        return [int(value)]
    from jax.experimental import multihost_utils

    return [int(v) for v in np.asarray(multihost_utils.process_allgather(np.array([value], np.int64))).reshape(-1)]
