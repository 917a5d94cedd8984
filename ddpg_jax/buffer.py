"""A pure-functional circular replay buffer.

``init`` allocates fixed-size arrays; ``add`` writes a block of transitions (one per
environment of the agent) at the write position, wrapping around; ``sample`` draws a
uniform minibatch among the slots written so far. Everything is a pure function of a
:class:`BufferState`, so a population of buffers is just a vmapped one, and the state
can be donated to the compiled step.

Why not flashbax: ``benchmarks/buffer_compare.py`` measures flashbax's flat buffer
against this one in the trainer's setting (see ``benchmarks/RESULTS.md``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Transition(NamedTuple):
    """One transition, or a batch of them with a leading axis.

    ``next_obs`` is the true successor observation: at a truncation it is the final
    observation of the episode, never the reset one, so the critic can bootstrap from it.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array


class BufferState(NamedTuple):
    data: Transition  # each field [capacity, ...]
    position: jax.Array  # () next slot to write
    size: jax.Array  # () slots filled so far (<= capacity)


def init(capacity: int, obs_dim: int, action_dim: int) -> BufferState:
    data = Transition(
        obs=jnp.zeros((capacity, obs_dim), jnp.float32),
        action=jnp.zeros((capacity, action_dim), jnp.float32),
        reward=jnp.zeros((capacity,), jnp.float32),
        next_obs=jnp.zeros((capacity, obs_dim), jnp.float32),
        terminated=jnp.zeros((capacity,), jnp.float32),
    )
    return BufferState(data=data, position=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def capacity(state: BufferState) -> int:
    return state.data.reward.shape[0]


def add(state: BufferState, batch: Transition) -> BufferState:
    """Write ``n`` transitions (leading axis) at the write position.

    The capacity must be a multiple of ``n`` (the config checks it), so a block never
    straddles the end and one ``dynamic_update_slice`` per field suffices.
    """
    n = batch.reward.shape[0]
    cap = capacity(state)
    data = jax.tree.map(
        lambda buf, x: jax.lax.dynamic_update_slice_in_dim(buf, x.astype(buf.dtype), state.position, axis=0),
        state.data,
        batch,
    )
    return BufferState(
        data=data,
        position=(state.position + n) % cap,
        size=jnp.minimum(state.size + n, cap),
    )


def sample(state: BufferState, key: jax.Array, batch_size: int) -> Transition:
    """A uniform minibatch, with replacement, among the filled slots only."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))
    return jax.tree.map(lambda buf: buf[idx], state.data)
