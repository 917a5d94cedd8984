"""The algorithms the trainer knows, by the name a Config's ``algorithm`` gives.

Each is one module with ``make(config, spaces) -> Algorithm``; adding an algorithm is adding
its module and one line to :data:`ALGORITHMS` (``Config(algorithm=...)`` checks names
against it, so a name registered from your own code is accepted too). The package
imports no ``ddpg_jax.config`` (see :mod:`ddpg_jax.algorithms.base`), so it sits below the
config as ``envs`` does.

What a new algorithm provides (the contract, :class:`~ddpg_jax.algorithms.base.Algorithm`):

* ``init(key, hp)``: one agent's state, a NamedTuple (``AgentState``) of its networks'
  params, their optimiser states and anything else it carries;
* ``update(agent, batch, key, hp, step)``: one gradient step on one minibatch, returning the
  new state and an ``UpdateMetrics`` NamedTuple of scalars (the columns of ``losses.csv``,
  the summary and the logs); ``step``, the population's shared update count, is unbatched,
  so a schedule on it is a real branch;
* ``act(actor_params, obs)``: the deterministic action, used to evaluate and to render;
* which state fields are what: ``trained`` (networks stepped by gradient),
  ``optimizer_states`` (each one's optimiser state), ``targets`` (target field -> the trained
  field it follows), ``learning_rates`` (trained field -> the sweepable field of its rate,
  which ``with_hparams`` rewrites in its optimiser state when a schedule or PBT changes it)
  and ``actor`` (the trained field ``act`` takes); the trainer, the memory plan, the
  divergence check, PBT and ``params/`` read these names and nothing else of the state;
* optionally ``explore`` (its own exploration in training; by default ``act`` plus the
  trainer's noise process) and ``finite`` (when an update counts as diverged; by default
  when any metric is not finite).

The networks, Adam at sweepable learning rates, their initialisation and Polyak averaging
are in :mod:`ddpg_jax.algorithms.common`; the networks themselves in :mod:`ddpg_jax.networks`.

How SAC (Haarnoja et al., 2018) would plug in, as a sketch:

* ``ddpg_jax/networks.py`` gains its network: a Gaussian tanh actor, the MLP to a mean and a
  log standard deviation per action dimension, whose sample ``tanh(mean + std * eps)`` and
  deterministic action ``tanh(mean)`` are scaled to the action bounds, with the sample's
  log-probability (the tanh's change of variables included);
* ``ddpg_jax/algorithms/sac.py``: ``AgentState(actor, critics, target_critics, log_alpha,
  actor_opt, critics_opt, alpha_opt)``, twin critics as TD3's, ``init`` from
  ``common.init_actor_critic``; ``update`` regresses both critics on
  ``r + gamma (1 - d) (min Q'(s', a') - alpha log pi(a'|s'))`` with ``a'`` sampled from the
  actor, steps the actor on ``alpha log pi - min Q`` and the temperature towards a target
  entropy of ``-action_dim``, and moves ``target_critics`` by Polyak on every step (so it
  ignores ``step``); ``act`` is the deterministic ``tanh(mean)``; ``explore`` samples the
  actor's own Gaussian with ``key`` and returns the trainer's ``noise_state`` unchanged
  (``config.noise`` has no effect); ``trained=("actor", "critics", "log_alpha")``,
  ``optimizer_states={"actor": "actor_opt", "critics": "critics_opt", "log_alpha": "alpha_opt"}``,
  ``targets={"target_critics": "critics"}``,
  ``learning_rates={"actor": "actor_lr", "critics": "critic_lr", "log_alpha": "alpha_lr"}``; ``UpdateMetrics`` adds ``alpha`` and the
  policy's entropy to the critic and actor losses;
* ``ALGORITHMS`` gains ``"sac": sac.make``;
* ``Config`` gains its entropy temperature as a sweepable field, one line
  (``sac_alpha: float = _sweepable(0.2, "sac: initial entropy temperature alpha", _positive)``),
  read as ``hp.sac_alpha`` by ``init`` (``log_alpha``'s start) like the learning rates;
  ``tests/test_sweepable.py`` then asks for its test.

The trainer, memory plan, checkpoints, evaluation and rendering need no change.
"""

from __future__ import annotations

from typing import Callable

from ddpg_jax.algorithms import ddpg, td3
from ddpg_jax.algorithms.base import Algorithm, Spaces

ALGORITHMS: dict[str, Callable[..., Algorithm]] = {
    "ddpg": ddpg.make,  # Lillicrap et al. (2016), as in the report
    "td3": td3.make,  # Fujimoto et al. (2018): twin critics, target smoothing, delayed actor
}


def make(config, spaces: Spaces) -> Algorithm:
    """The algorithm ``config.algorithm``, built for ``config`` (a :class:`ddpg_jax.config.Config`) and an environment's ``spaces``."""
    return ALGORITHMS[config.algorithm](config, spaces)


__all__ = ["ALGORITHMS", "Algorithm", "Spaces", "make"]
