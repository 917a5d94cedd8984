"""What the actor-critic algorithms share: the report's networks, their optimiser, their initialisation, Polyak targets.

Learning rates are sweepable, so each is read from the member's ``HParams`` at every
update (:func:`adam_step`), and the optimiser state holds only Adam's moments, which do not
depend on the rate: a schedule or PBT that changes a rate changes ``HParams`` and nothing else.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax

from ddpg_jax.algorithms.base import Spaces
from ddpg_jax.networks import Actor, Critic


def report_networks(config, spaces: Spaces) -> tuple[Actor, Critic]:
    """The report's deterministic actor and Q critic (``config.hidden_sizes``, ``activation``, ``layer_norm``)."""
    actor = Actor(config.hidden_sizes, config.activation, spaces.action_dim, spaces.low, spaces.high, config.layer_norm)
    return actor, Critic(config.hidden_sizes, config.activation, config.layer_norm)


def make_optimizer() -> optax.GradientTransformation:
    """Adam without its step size (``optax.adam`` is this, then the learning rate): :func:`adam_step` applies the rate.

    Its constants are float32 scalars, so that ``1 - b2`` and the bias corrections round in
    float32: the arithmetic of ``optax.inject_hyperparams(optax.adam)``, which held them as
    float32 state and which earlier versions used, so results and checkpoints carry over."""
    f32 = jnp.float32
    return optax.scale_by_adam(b1=f32(0.9), b2=f32(0.999), eps=f32(1e-8), eps_root=f32(0.0))


def init_optimizer(params):
    """:func:`make_optimizer`'s state for ``params``: Adam's step count and moments."""
    return make_optimizer().init(params)


def adam_step(params, grads, opt_state, learning_rate: jax.Array):
    """One Adam step at ``learning_rate`` (a member's traced ``HParams`` value): ``(params, opt_state)`` after it.

    The same arithmetic as ``optax.adam(learning_rate)``: Adam's scaled update, then its
    learning-rate transform."""
    updates, opt_state = make_optimizer().update(grads, opt_state, params)
    updates, _ = optax.scale_by_learning_rate(learning_rate).update(updates, optax.EmptyState())
    return optax.apply_updates(params, updates), opt_state


def init_actor_critic(key: jax.Array, actor_net, init_critic: Callable, spaces: Spaces) -> tuple[Any, Any, Any, Any]:
    """``(actor, critic, actor_opt, critic_opt)``: fresh params and their optimisers' states.

    ``init_critic(key, obs, action)`` builds the critic's params: ``critic_net.init`` for
    one critic, or a vmap of it for stacked copies (TD3's twins).
    """
    k_actor, k_critic = jax.random.split(key)
    obs = jnp.zeros((spaces.obs_dim,), jnp.float32)
    action = jnp.zeros((spaces.action_dim,), jnp.float32)
    actor = actor_net.init(k_actor, obs)
    critic = init_critic(k_critic, obs, action)
    return actor, critic, init_optimizer(actor), init_optimizer(critic)


def polyak(online, target, tau):
    """``tau * online + (1 - tau) * target``, leaf by leaf."""
    return jax.tree.map(lambda o, t: tau * o + (1.0 - tau) * t, online, target)
