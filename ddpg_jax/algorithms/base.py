"""The seam between the trainer and an algorithm: everything the rest of the package relies on.

An algorithm is a module with a ``make(config, spaces) -> Algorithm`` function that builds
its networks from the config's static fields and the environment's :class:`Spaces`, and
returns the bundle below. ``config`` is the run's :class:`ddpg_jax.config.Config` and ``hp``
one member's :class:`ddpg_jax.config.HParams` (float32 scalars), both read by field name
(``config.hidden_sizes``, ``hp.tau``); this package imports neither class, because
``ddpg_jax.config`` imports it to check ``Config.algorithm`` against its registry, as it
imports ``envs`` for ``envs.REGISTRY``.

The functions are pure functions of explicit state, so the trainer can vmap them over a
population and scan them over steps:

* ``init(key, hp)`` builds one agent's state, a NamedTuple of params and optimiser states
  (and whatever else the algorithm carries, such as TD3's update count);
* ``update(agent, batch, key, hp, step)`` takes one gradient step on one minibatch
  (:class:`~ddpg_jax.buffer.Transition`) and returns the new state and the step's metrics.
  ``step`` is the population's shared update count, an unbatched ``()`` int32: the updates
  every member has taken before this one, counted from the first. A schedule on it (TD3's
  delayed actor) is a real branch under the trainer's population vmap, where one on a
  counter in the agent's state would be a select that computes both sides;
* ``act(actor_params, obs)`` is the deterministic action, within the action bounds;
* ``explore(agent, obs, noise_state, key, hp, noise, low, high) -> (action, noise_state)``,
  optional, is one environment's action in training: by default (``None``) the deterministic
  action through the trainer's noise process ``noise`` (a :class:`ddpg_jax.noise.NoiseProcess`),
  ``noise.sample(noise_state, key, hp, act(actor, obs), low, high)``. An algorithm that
  explores by sampling its own policy (SAC) returns its sample and ``noise_state`` unchanged;
* ``finite(agent, metrics, step)`` tells the trainer's divergence check whether one update
  stayed finite, from the agent after it, its metrics and its ``step``. The default asks
  every metric to be finite; an algorithm whose update leaves a metric as a NaN placeholder
  on some updates (TD3's actor loss between delayed actor updates) says when that NaN is
  not divergence.

The data says which parts of the agent's state are what, for the trainer, the memory plan,
the divergence check and ``params/``:

* ``metrics`` (the NamedTuple type ``update`` returns) names the columns of ``losses.csv``,
  the summary's ``final_*`` columns and the logged losses;
* ``trained`` names the agent's fields of the networks that ``update`` steps by gradient,
  and ``optimizer_states`` the field of each one's optimiser state. Every hyperparameter,
  learning rates included, is read from ``hp`` at each update, so a member whose values
  change during training (a schedule, population-based training) needs nothing rewritten
  in its state;
* ``targets`` maps each target network's field to the trained field it follows;
* ``networks`` (``trained`` then the targets) are the fields saved to ``params/`` and whose
  parameters the divergence check reads;
* ``actor`` is the trained field that ``act`` takes; the trainer keeps its best
  evaluation's copy as ``best_actor``.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp

from ddpg_jax.buffer import Transition

Hyperparameters = Any  # one member's ddpg_jax.config.HParams (see the module docstring for why it is not imported)


class Spaces(NamedTuple):
    """What an algorithm needs to know of the environment to build its networks."""

    obs_dim: int
    action_dim: int
    low: tuple[float, ...]  # per-dimension action bounds, as floats so that flax modules stay hashable
    high: tuple[float, ...]


def all_finite(agent, metrics, step) -> jax.Array:
    """The default ``Algorithm.finite``: every metric of the update is finite."""
    del agent, step
    return jnp.all(jnp.stack([jnp.isfinite(x) for x in metrics]))


class Algorithm(NamedTuple):
    """One off-policy algorithm, bound to its networks (see the module docstring)."""

    init: Callable[[jax.Array, Hyperparameters], Any]  # (key, hp) -> agent state
    update: Callable[[Any, Transition, jax.Array, Hyperparameters, jax.Array], tuple[Any, Any]]  # (agent, batch, key, hp, step) -> (agent, metrics)
    act: Callable[[Any, jax.Array], jax.Array]  # (actor params, obs) -> deterministic action
    metrics: type  # the NamedTuple of scalars that update returns: one losses.csv column each
    trained: tuple[str, ...]  # the agent's fields of the networks update trains by gradient
    optimizer_states: Mapping[str, str]  # trained field -> the agent's field of its optimiser state
    targets: Mapping[str, str]  # target network's field -> the trained field it follows
    actor: str = "actor"  # the trained field that act takes (best_actor is its best evaluation's copy)
    explore: Callable | None = None  # (agent, obs, noise_state, key, hp, noise, low, high) -> (action, noise_state); None: act + noise
    finite: Callable[[Any, Any, jax.Array], jax.Array] = all_finite  # (agent after an update, its metrics, step) -> () bool

    @property
    def networks(self) -> tuple[str, ...]:
        """The agent's fields saved to ``params/`` and checked for divergence: the trained networks, then the targets."""
        return tuple(self.trained) + tuple(self.targets)

    def explore_action(self, agent, obs, noise_state, key, hp, noise, low, high):
        """One environment's action in training: ``explore``, or ``act`` of the actor through the trainer's noise."""
        if self.explore is not None:
            return self.explore(agent, obs, noise_state, key, hp, noise, low, high)
        return noise.sample(noise_state, key, hp, self.act(getattr(agent, self.actor), obs), low, high)
