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

The actor's phase comes from the trainer's ``step``, the population's shared update count
(unbatched): update ``step`` trains the actor when ``step + 1`` is a multiple of
``policy_delay``. Under the population vmap the actor branch is then a real
``lax.cond`` that runs on every ``policy_delay``-th update only, not a select that
computes it on every update. Each member's own count, ``AgentState.updates``, equals
``step + 1`` after each update under the trainer; it is each member's record (checkpoints
carry it), not the actor's clock: batched under the vmap, a phase read from it makes the
branch a select (``benchmarks/RESULTS.md`` times the two). Both make the same updates
(``tests/test_td3.py`` compares them); a branch compiled on its own may round the actor's
step differently in its last bits.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from ddpg_jax import fields
from ddpg_jax.algorithms.base import Algorithm, Hyperparameters, Spaces
from ddpg_jax.algorithms.common import adam_step, init_actor_critic, polyak, report_networks
from ddpg_jax.buffer import Transition


FIELDS = {  # TD3's own config fields (the paper's values); DDPG ignores them
    "policy_delay": fields.static(2, "td3: one actor and target update per this many critic updates (DDPG ignores it)", fields.positive),
    "policy_noise": fields.sweepable(0.2, "td3: std of the target action's Gaussian noise, in half action ranges", fields.non_negative),
    "noise_clip": fields.sweepable(0.5, "td3: the target action's noise is clipped to +-this, in half action ranges", fields.non_negative),
}


class AgentState(NamedTuple):
    actor: Any
    critics: Any  # both critics' params, stacked on a leading axis of 2
    target_actor: Any
    target_critics: Any
    actor_opt: Any
    critics_opt: Any
    updates: jax.Array  # () int32 critic updates done: the trainer's step + 1 after each (the actor's phase reads the step)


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


def init_twin_critics(critic_net) -> Callable:
    """``init(key, obs, action)``: both critics' params from two keys of ``key``, stacked on a leading axis of 2."""
    def init(key, obs, action):
        return jax.vmap(critic_net.init, in_axes=(0, None, None))(jax.random.split(key, 2), obs, action)

    return init


def trains_actor(step: jax.Array, policy_delay: int) -> jax.Array:
    """Whether update ``step`` (updates before it, from the first) is a ``policy_delay``-th: the actor's and targets' turn."""
    return (step + 1) % policy_delay == 0


def smoothing_noise(key: jax.Array, shape, hp: Hyperparameters, half_range: jax.Array) -> jax.Array:
    """``clip(N(0, policy_noise^2), -noise_clip, noise_clip)``, in units of ``half_range`` per action dimension."""
    eps = hp.policy_noise * jax.random.normal(key, shape)
    return half_range * jnp.clip(eps, -hp.noise_clip, hp.noise_clip)


def td_target(agent: AgentState, batch: Transition, noise: jax.Array, hp: Hyperparameters, actor_net, critic_net,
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


def update(agent: AgentState, batch: Transition, key: jax.Array, hp: Hyperparameters, step: jax.Array, actor_net, critic_net,
           low: jax.Array, high: jax.Array, policy_delay: int) -> tuple[AgentState, UpdateMetrics]:
    """One TD3 step on one minibatch: both critics, and on every ``policy_delay``-th ``step`` the actor and targets.

    ``step`` is the updates taken before this one; unbatched under a vmap, the actor's branch is a real one.
    """
    noise = smoothing_noise(key, batch.action.shape, hp, (high - low) / 2.0)
    target = jax.lax.stop_gradient(td_target(agent, batch, noise, hp, actor_net, critic_net, low, high))

    (c_loss, q), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(agent.critics, batch, target, critic_net)
    critics, critics_opt = adam_step(agent.critics, c_grads, agent.critics_opt, hp.critic_lr)
    updates = agent.updates + 1

    def actor_and_targets(_):
        a_loss, a_grads = jax.value_and_grad(actor_loss)(agent.actor, critics, batch, actor_net, critic_net)
        actor, actor_opt = adam_step(agent.actor, a_grads, agent.actor_opt, hp.actor_lr)
        return actor, actor_opt, polyak(actor, agent.target_actor, hp.tau), polyak(critics, agent.target_critics, hp.tau), a_loss

    def hold(_):
        return agent.actor, agent.actor_opt, agent.target_actor, agent.target_critics, jnp.float32(jnp.nan)

    actor, actor_opt, target_actor, target_critics, a_loss = jax.lax.cond(trains_actor(step, policy_delay), actor_and_targets, hold, None)
    agent = AgentState(actor, critics, target_actor, target_critics, actor_opt, critics_opt, updates)
    return agent, UpdateMetrics(critic_loss=c_loss / 2.0, actor_loss=a_loss, q_mean=jnp.mean(q))


def finite(agent: AgentState, metrics: UpdateMetrics, step: jax.Array, policy_delay: int) -> jax.Array:
    """Whether update ``step`` stayed finite: its actor loss counts only if it trained the actor.

    Between two actor updates the actor loss is a NaN placeholder, not divergence.
    """
    del agent
    return jnp.isfinite(metrics.critic_loss) & jnp.isfinite(metrics.q_mean) & (jnp.isfinite(metrics.actor_loss) | ~trains_actor(step, policy_delay))


def make(config, spaces: Spaces) -> Algorithm:
    """TD3 with the report's network shapes (:func:`~ddpg_jax.algorithms.common.report_networks`) for its actor and both critics."""
    actor_net, critic_net = report_networks(config, spaces)
    init_critics = init_twin_critics(critic_net)
    low, high = jnp.asarray(spaces.low, jnp.float32), jnp.asarray(spaces.high, jnp.float32)

    def init(key: jax.Array, hp: Hyperparameters) -> AgentState:
        del hp  # no hyperparameter sets TD3's initial state
        actor, critics, actor_opt, critics_opt = init_actor_critic(key, actor_net, init_critics, spaces)
        return AgentState(actor, critics, actor, critics, actor_opt, critics_opt, jnp.zeros((), jnp.int32))

    def update_bound(agent: AgentState, batch: Transition, key: jax.Array, hp: Hyperparameters, step: jax.Array):
        return update(agent, batch, key, hp, step, actor_net, critic_net, low, high, config.policy_delay)

    return Algorithm(
        init=init,
        update=update_bound,
        act=actor_net.apply,
        metrics=UpdateMetrics,
        trained=("actor", "critics"),
        optimizer_states={"actor": "actor_opt", "critics": "critics_opt"},
        targets={"target_actor": "actor", "target_critics": "critics"},
        finite=lambda agent, metrics, step: finite(agent, metrics, step, config.policy_delay),
    )
