"""Shard a population over every device (and host) with ``jax.sharding`` and ``shard_map``.

Members are independent, so the population axis is embarrassingly parallel: each
device trains its share of members with no cross-device traffic inside the scan.
``shard_trainer`` wraps a :class:`~ddpg_jax.train.Trainer`'s functions in ``shard_map``
over a one-axis mesh called ``"members"``; the shared iteration counter is replicated.
A population whose size does not divide the device count is padded (``pad_members``)
with copies of its last member, and the padding is dropped from results by the caller
(``Population.size`` is the real size).

Multi-process: once every process has joined the cluster (:mod:`ddpg_jax.cluster`,
``python -m ddpg_jax.run --distributed``), ``jax.devices()`` spans every process and the
same code runs.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, PartitionSpec as P

from ddpg_jax.train import Trainer, TrainState

AXIS = "members"


def _shard_map(f, mesh, in_specs, out_specs):
    # The per-device body is the unsharded population code, which knows nothing of
    # device-varying values (its constants, e.g. the NaN losses before learning starts,
    # are "unvarying"), so the replication check is off: no value crosses devices anyway.
    if hasattr(jax, "shard_map"):  # jax >= 0.7
        return jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
    from jax.experimental.shard_map import shard_map  # older jax (e.g. some Colab images)

    return shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_rep=False)


def make_mesh(devices=None) -> Mesh:
    """A one-dimensional mesh over ``devices`` (default: all devices of all hosts)."""
    devices = np.asarray(jax.devices() if devices is None else devices)
    return Mesh(devices.reshape(-1), (AXIS,))


def padded_size(size: int, mesh: Mesh) -> int:
    n = mesh.devices.size
    return -(-size // n) * n


def pad_members(tree, size: int):
    """Pad every leaf's leading (member) axis to ``size`` by repeating the last member."""

    def pad(x):
        x = np.asarray(x) if not isinstance(x, jax.Array) else x
        extra = size - x.shape[0]
        if extra <= 0:
            return x
        return jax.numpy.concatenate([x, jax.numpy.repeat(x[-1:], extra, axis=0)], axis=0)

    return jax.tree.map(pad, tree)


def shard_trainer(trainer: Trainer, mesh: Mesh) -> Trainer:
    """The same trainer, with each function's population axis split over ``mesh``.

    Inputs must have a member axis divisible by the mesh size (see :func:`pad_members`).
    """
    members = P(AXIS)
    state_spec = TrainState(members=members, iteration=P())
    raw = trainer.unjitted

    init = _shard_map(raw.init, mesh, in_specs=(members, members), out_specs=state_spec)
    chunk = _shard_map(raw.chunk, mesh, in_specs=(state_spec, members), out_specs=(state_spec, members))
    train = _shard_map(raw.train, mesh, in_specs=(members, members), out_specs=(state_spec, P(None, AXIS)))
    return trainer._replace(
        init=jax.jit(init),
        chunk=jax.jit(chunk, donate_argnums=0),
        train=jax.jit(train),
    )
