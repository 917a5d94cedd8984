"""TD3 (Fujimoto et al., 2018): DDPG with twin critics, target policy smoothing and a delayed actor.

Per minibatch, against DDPG (:mod:`ddpg_jax.algorithms.ddpg`):

    a'       = clip(mu'(s') + clip(eps, -c, c), low, high),  eps ~ N(0, sigma^2)   # target policy smoothing
    y        = reward_scale * r + gamma * (1 - terminated) * min(Q1'(s', a'), Q2'(s', a'))   # clipped double Q
    L_critic = mean (Q1(s, a) - y)^2 + mean (Q2(s, a) - y)^2
    every policy_delay-th update only:                                                 # delayed policy updates
      L_actor  = -mean Q1(s, mu(s))                          # with the freshly updated critics
      targets <- tau * online + (1 - tau) * targets          # actor and both critics

``sigma`` and ``c`` are ``policy_noise`` and ``noise_clip`` (sweepable) times half the
action range, which is the paper's scaling by ``max_action`` for symmetric bounds;
``policy_delay`` is static. The two critics are one params tree with a leading axis of
2 (``critics``), applied with ``jax.vmap``, and one Adam over both: the same updates as
two optimisers, since Adam works per parameter.

The update count that paces the actor is the agent's own (``updates``). Inside the
trainer's population vmap the actor branch is a select, so its arithmetic runs on
every update and its result is kept on every ``policy_delay``-th; the update's numbers
are TD3's either way.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from ddpg_jax.algorithms.base import Algorithm, Spaces
from ddpg_jax.algorithms.ddpg import make_optimizer, polyak
from ddpg_jax.buffer import Transition
from ddpg_jax.config import Config, HParams
from ddpg_jax.networks import Actor, Critic


class AgentState(NamedTuple):
    actor: Any
    critics: Any  # both critics' params, stacked on a leading axis of 2
    target_actor: Any
    target_critics: Any
    actor_opt: Any
    critics_opt: Any
    updates: jax.Array  # () int32 critic updates done: the actor's clock


class UpdateMetrics(NamedTuple):
    """One update's scalars: the columns of losses.csv (means over a chunk's updates, NaN ignored)."""

    critic_loss: jax.Array  # mean over the two critics of mean (Q_i(s, a) - y)^2
    actor_loss: jax.Array  # -mean Q1(s, mu(s)) under the updated critics; NaN on updates that leave the actor
    q_mean: jax.Array  # mean over both critics of Q_i(s, a) on the minibatch


def twin(critic_net):
    """``apply(critics, obs, action) -> [2, batch]``: both critics of a stacked params tree at once."""
    return jax.vmap(critic_net.apply, in_axes=(0, None, None))


def first_critic(critics):
    return jax.tree.map(lambda x: x[0], critics)


def init_agent(key: jax.Array, actor_net, critic_net, obs_dim: int, action_dim: int, hp: HParams) -> AgentState:
    k_actor, k_critics = jax.random.split(key)
    obs = jnp.zeros((obs_dim,), jnp.float32)
    act = jnp.zeros((action_dim,), jnp.float32)
    actor = actor_net.init(k_actor, obs)
    critics = jax.vmap(critic_net.init, in_axes=(0, None, None))(jax.random.split(k_critics, 2), obs, act)
    opt = make_optimizer()
    actor_opt = opt.init(actor)
    critics_opt = opt.init(critics)
    actor_opt.hyperparams["learning_rate"] = jnp.asarray(hp.actor_lr, jnp.float32)
    critics_opt.hyperparams["learning_rate"] = jnp.asarray(hp.critic_lr, jnp.float32)
    return AgentState(actor, critics, actor, critics, actor_opt, critics_opt, jnp.zeros((), jnp.int32))


def smoothing_noise(key: jax.Array, shape, hp: HParams, half_range: jax.Array) -> jax.Array:
    """``clip(N(0, policy_noise^2), -noise_clip, noise_clip)``, in units of ``half_range`` per action dimension."""
    eps = hp.policy_noise * jax.random.normal(key, shape)
    return half_range * jnp.clip(eps, -hp.noise_clip, hp.noise_clip)


def td_target(agent: AgentState, batch: Transition, noise: jax.Array, hp: HParams, actor_net, critic_net,
              low: jax.Array, high: jax.Array) -> jax.Array:
    """The clipped double-Q target from the smoothed target action ``mu'(s') + noise``."""
    next_action = jnp.clip(actor_net.apply(agent.target_actor, batch.next_obs) + noise, low, high)
    next_q = jnp.min(twin(critic_net)(agent.target_critics, batch.next_obs, next_action), axis=0)
    return hp.reward_scale * batch.reward + hp.gamma * (1.0 - batch.terminated) * next_q


def critic_loss(critics, batch: Transition, target: jax.Array, critic_net):
    """The two critics' squared errors, summed (each critic's gradient is its own); aux: both Qs [2, batch]."""
    q = twin(critic_net)(critics, batch.obs, batch.action)
    return jnp.sum(jnp.mean((q - target) ** 2, axis=1)), q


def actor_loss(actor_params, critics, batch: Transition, actor_net, critic_net):
    return -jnp.mean(critic_net.apply(first_critic(critics), batch.obs, actor_net.apply(actor_params, batch.obs)))


def update(agent: AgentState, batch: Transition, key: jax.Array, hp: HParams, actor_net, critic_net,
           low: jax.Array, high: jax.Array, policy_delay: int) -> tuple[AgentState, UpdateMetrics]:
    """One TD3 step on one minibatch: both critics, and every ``policy_delay``-th time the actor and targets."""
    opt = make_optimizer()
    noise = smoothing_noise(key, batch.action.shape, hp, (high - low) / 2.0)
    target = jax.lax.stop_gradient(td_target(agent, batch, noise, hp, actor_net, critic_net, low, high))

    (c_loss, q), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(agent.critics, batch, target, critic_net)
    c_updates, critics_opt = opt.update(c_grads, agent.critics_opt, agent.critics)
    critics = optax.apply_updates(agent.critics, c_updates)
    updates = agent.updates + 1

    def actor_and_targets(_):
        a_loss, a_grads = jax.value_and_grad(actor_loss)(agent.actor, critics, batch, actor_net, critic_net)
        a_updates, actor_opt = opt.update(a_grads, agent.actor_opt, agent.actor)
        actor = optax.apply_updates(agent.actor, a_updates)
        return actor, actor_opt, polyak(actor, agent.target_actor, hp.tau), polyak(critics, agent.target_critics, hp.tau), a_loss

    def hold(_):
        return agent.actor, agent.actor_opt, agent.target_actor, agent.target_critics, jnp.float32(jnp.nan)

    actor, actor_opt, target_actor, target_critics, a_loss = jax.lax.cond(updates % policy_delay == 0, actor_and_targets, hold, None)
    agent = AgentState(actor, critics, target_actor, target_critics, actor_opt, critics_opt, updates)
    return agent, UpdateMetrics(critic_loss=c_loss / 2.0, actor_loss=a_loss, q_mean=jnp.mean(q))


def finite(agent: AgentState, metrics: UpdateMetrics, policy_delay: int) -> jax.Array:
    """Whether an update stayed finite: its actor loss counts only on the updates that trained the actor.

    ``agent`` is the state after the update, so ``agent.updates`` counts it; between two
    actor updates the actor loss is a NaN placeholder, not divergence.
    """
    actor_step = agent.updates % policy_delay == 0
    return jnp.isfinite(metrics.critic_loss) & jnp.isfinite(metrics.q_mean) & (jnp.isfinite(metrics.actor_loss) | ~actor_step)


def make(config: Config, spaces: Spaces) -> Algorithm:
    """TD3 with the report's network shapes for its actor and both critics."""
    actor_net = Actor(config.hidden_sizes, config.activation, spaces.action_dim, spaces.low, spaces.high, config.layer_norm)
    critic_net = Critic(config.hidden_sizes, config.activation, config.layer_norm)
    low, high = jnp.asarray(spaces.low, jnp.float32), jnp.asarray(spaces.high, jnp.float32)

    def init(key: jax.Array, hp: HParams) -> AgentState:
        return init_agent(key, actor_net, critic_net, spaces.obs_dim, spaces.action_dim, hp)

    def update_bound(agent: AgentState, batch: Transition, key: jax.Array, hp: HParams):
        return update(agent, batch, key, hp, actor_net, critic_net, low, high, config.policy_delay)

    return Algorithm(
        init=init,
        update=update_bound,
        act=actor_net.apply,
        metrics=UpdateMetrics,
        networks=("actor", "critics", "target_actor", "target_critics"),
        finite=lambda agent, metrics: finite(agent, metrics, config.policy_delay),
    )
