"""The DDPG update: critic regression, actor ascent, Polyak targets. Pure functions.

Per minibatch (Lillicrap et al., 2016; the report's Fig. 3):

    y        = reward_scale * r + gamma * (1 - terminated) * Q'(s', mu'(s'))
    L_critic = mean (Q(s, a) - y)^2
    L_actor  = -mean Q(s, mu(s))                 # with the freshly updated critic
    target   <- tau * online + (1 - tau) * target

Only termination stops the bootstrap: a truncated episode (time limit) still has a
future, so its transition bootstraps from the true final observation.

The networks, their optimisers (Adam at sweepable rates) and Polyak averaging are
:mod:`ddpg_jax.algorithms.common`'s. The functions below take the networks explicitly;
:func:`make` binds them into the trainer's :class:`~ddpg_jax.algorithms.base.Algorithm`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ddpg_jax.algorithms.base import Algorithm, Hyperparameters, Spaces
from ddpg_jax.algorithms.common import adam_step, init_actor_critic, polyak, report_networks
from ddpg_jax.buffer import Transition


class AgentState(NamedTuple):
    actor: Any
    critic: Any
    target_actor: Any
    target_critic: Any
    actor_opt: Any
    critic_opt: Any


class UpdateMetrics(NamedTuple):
    """One update's scalars: the columns of losses.csv (means over a chunk's updates)."""

    critic_loss: jax.Array  # mean (Q(s, a) - y)^2 on the minibatch
    actor_loss: jax.Array  # -mean Q(s, mu(s)) under the updated critic
    q_mean: jax.Array  # mean Q(s, a) on the minibatch: where overestimation shows


def td_target(agent: AgentState, batch: Transition, hp: Hyperparameters, actor_net, critic_net) -> jax.Array:
    next_action = actor_net.apply(agent.target_actor, batch.next_obs)
    next_q = critic_net.apply(agent.target_critic, batch.next_obs, next_action)
    return hp.reward_scale * batch.reward + hp.gamma * (1.0 - batch.terminated) * next_q


def critic_loss(critic_params, batch: Transition, target: jax.Array, critic_net):
    q = critic_net.apply(critic_params, batch.obs, batch.action)
    return jnp.mean((q - target) ** 2), q


def actor_loss(actor_params, critic_params, batch: Transition, actor_net, critic_net):
    return -jnp.mean(critic_net.apply(critic_params, batch.obs, actor_net.apply(actor_params, batch.obs)))


def update(agent: AgentState, batch: Transition, hp: Hyperparameters, actor_net, critic_net) -> tuple[AgentState, UpdateMetrics]:
    """One DDPG step on one minibatch."""
    target = jax.lax.stop_gradient(td_target(agent, batch, hp, actor_net, critic_net))

    (c_loss, q), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(agent.critic, batch, target, critic_net)
    critic, critic_opt = adam_step(agent.critic, c_grads, agent.critic_opt, hp.critic_lr)

    a_loss, a_grads = jax.value_and_grad(actor_loss)(agent.actor, critic, batch, actor_net, critic_net)
    actor, actor_opt = adam_step(agent.actor, a_grads, agent.actor_opt, hp.actor_lr)

    agent = AgentState(
        actor=actor,
        critic=critic,
        target_actor=polyak(actor, agent.target_actor, hp.tau),
        target_critic=polyak(critic, agent.target_critic, hp.tau),
        actor_opt=actor_opt,
        critic_opt=critic_opt,
    )
    return agent, UpdateMetrics(critic_loss=c_loss, actor_loss=a_loss, q_mean=jnp.mean(q))


def make(config, spaces: Spaces) -> Algorithm:
    """DDPG with the report's actor and critic (:func:`~ddpg_jax.algorithms.common.report_networks`)."""
    actor_net, critic_net = report_networks(config, spaces)

    def init(key: jax.Array, hp: Hyperparameters) -> AgentState:
        del hp  # no hyperparameter sets DDPG's initial state
        actor, critic, actor_opt, critic_opt = init_actor_critic(key, actor_net, critic_net.init, spaces)
        return AgentState(actor, critic, actor, critic, actor_opt, critic_opt)

    def update_bound(agent: AgentState, batch: Transition, key: jax.Array, hp: Hyperparameters, step: jax.Array):
        del key, step  # DDPG's update is deterministic given the minibatch, and the same on every step
        return update(agent, batch, hp, actor_net, critic_net)

    return Algorithm(
        init=init,
        update=update_bound,
        act=actor_net.apply,
        metrics=UpdateMetrics,
        trained=("actor", "critic"),
        optimizer_states={"actor": "actor_opt", "critic": "critic_opt"},
        targets={"target_actor": "actor", "target_critic": "critic"},
    )
