"""What the actor-critic algorithms share: the report's networks, their optimiser, their initialisation, Polyak targets.

Learning rates are sweepable, so the optimisers are ``optax.inject_hyperparams(adam)``:
the rate lives in the optimiser state, one per member of a population.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax

from ddpg_jax.algorithms.base import Hyperparameters, Spaces
from ddpg_jax.networks import Actor, Critic


def report_networks(config, spaces: Spaces) -> tuple[Actor, Critic]:
    """The report's deterministic actor and Q critic (``config.hidden_sizes``, ``activation``, ``layer_norm``)."""
    actor = Actor(config.hidden_sizes, config.activation, spaces.action_dim, spaces.low, spaces.high, config.layer_norm)
    return actor, Critic(config.hidden_sizes, config.activation, config.layer_norm)


def make_optimizer():
    """Adam whose learning rate is a traced hyperparameter (set at init, see :func:`init_optimizer`)."""
    return optax.inject_hyperparams(optax.adam)(learning_rate=1e-3)


def init_optimizer(params, learning_rate: jax.Array):
    """:func:`make_optimizer`'s state for ``params``, at a member's own ``learning_rate``."""
    state = make_optimizer().init(params)
    state.hyperparams["learning_rate"] = jnp.asarray(learning_rate, jnp.float32)
    return state


def init_actor_critic(key: jax.Array, actor_net, init_critic: Callable, spaces: Spaces, hp: Hyperparameters) -> tuple[Any, Any, Any, Any]:
    """``(actor, critic, actor_opt, critic_opt)``: fresh params and their optimisers at ``hp``'s learning rates.

    ``init_critic(key, obs, action)`` builds the critic's params: ``critic_net.init`` for
    one critic, or a vmap of it for stacked copies (TD3's twins).
    """
    k_actor, k_critic = jax.random.split(key)
    obs = jnp.zeros((spaces.obs_dim,), jnp.float32)
    action = jnp.zeros((spaces.action_dim,), jnp.float32)
    actor = actor_net.init(k_actor, obs)
    critic = init_critic(k_critic, obs, action)
    return actor, critic, init_optimizer(actor, hp.actor_lr), init_optimizer(critic, hp.critic_lr)


def polyak(online, target, tau):
    """``tau * online + (1 - tau) * target``, leaf by leaf."""
    return jax.tree.map(lambda o, t: tau * o + (1.0 - tau) * t, online, target)
