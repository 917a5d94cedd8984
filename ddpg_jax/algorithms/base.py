"""The seam between the trainer and an algorithm: what :func:`ddpg_jax.make_train` needs of one.

An algorithm is a module with a ``make(config, spaces) -> Algorithm`` function that builds
its networks from the config's static fields and the environment's :class:`Spaces`, and
returns the bundle below. Everything in it is a pure function of explicit state, so the
trainer can vmap it over a population and scan it over steps:

* ``init(key, hp)`` builds one agent's state, a NamedTuple of params and optimiser states
  (and whatever else the algorithm carries, such as TD3's update count);
* ``update(agent, batch, key, hp)`` takes one gradient step on one minibatch
  (:class:`~ddpg_jax.buffer.Transition`) and returns the new state and the step's metrics;
* ``act(policy_params, obs)`` is the deterministic action, within the action bounds.

``metrics`` (the NamedTuple type ``update`` returns) names the columns of ``losses.csv``,
the summary's ``final_*`` columns and the logged losses; ``networks`` names the agent's
fields written to ``params/``, and ``policy`` the one that ``act`` takes.

``finite(agent, metrics)`` tells the trainer's divergence check whether one update stayed
finite, from the agent after it and its metrics. The default asks every metric to be
finite; an algorithm whose update leaves a metric as a NaN placeholder on some updates
(TD3's actor loss between delayed actor updates) says when that NaN is not divergence.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from ddpg_jax.buffer import Transition
from ddpg_jax.config import HParams


class Spaces(NamedTuple):
    """What an algorithm needs to know of the environment to build its networks."""

    obs_dim: int
    action_dim: int
    low: tuple[float, ...]  # per-dimension action bounds, as floats so that flax modules stay hashable
    high: tuple[float, ...]


def all_finite(agent, metrics) -> jax.Array:
    """The default ``Algorithm.finite``: every metric of the update is finite."""
    del agent
    return jnp.all(jnp.stack([jnp.isfinite(x) for x in metrics]))


class Algorithm(NamedTuple):
    """One off-policy algorithm, bound to its networks (see the module docstring)."""

    init: Callable[[jax.Array, HParams], Any]  # (key, hp) -> agent state
    update: Callable[[Any, Transition, jax.Array, HParams], tuple[Any, Any]]  # -> (agent, metrics)
    act: Callable[[Any, jax.Array], jax.Array]  # (policy params, obs) -> deterministic action
    metrics: type  # the NamedTuple of scalars that update returns: one losses.csv column each
    networks: tuple[str, ...]  # the agent's fields saved to params/
    policy: str = "actor"  # the agent's field that act takes (best_actor is its best evaluation's copy)
    finite: Callable[[Any, Any], jax.Array] = all_finite  # (agent after an update, its metrics) -> () bool
