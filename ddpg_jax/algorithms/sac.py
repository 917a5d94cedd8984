"""SAC (Haarnoja et al., 2018): twin critics, a tanh-Gaussian actor and a learned entropy temperature.

Per minibatch, with ``alpha = exp(log_alpha)`` and ``a ~ pi(.|s)`` drawn with the update's key:

    y        = reward_scale * r + gamma * (1 - terminated) * (min(Q1'(s', a'), Q2'(s', a')) - alpha log pi(a'|s'))
    L_critic = mean (Q1(s, a) - y)^2 + mean (Q2(s, a) - y)^2
    L_actor  = mean (alpha log pi(a|s) - min(Q1(s, a), Q2(s, a)))        # with the freshly updated critics
    L_alpha  = -mean log_alpha (log pi(a|s) + target_entropy)             # log pi held fixed; target -action_dim
    targets <- tau * critics + (1 - tau) * targets                        # every update

as Stable-Baselines3's SAC (its defaults: one update per step, the temperature learned from 1.0
towards an entropy of ``-action_dim``, Adam for all three at its own rate) and CleanRL's
``sac_continuous_action.py`` (the actor's log-std squashed into [-5, 2]). The actor's sample is
``tanh(mean + std * eps)`` scaled to the action bounds, its log-probability the Gaussian's minus
the squashing's log-Jacobian; it acts with ``tanh(mean)`` and explores by sampling itself: ``eps``
white, or with ``noise="coloured"`` the trainer's coloured process as the unit noise (pink at
``colour_beta`` 1, ``gaussian_sigma`` divided out), as in Eberhard et al. (2023), "Pink Noise Is
All You Need", whose SAC explores MountainCar that way; every other ``noise`` has no effect. The critics are TD3's (:mod:`ddpg_jax.algorithms.td3`): one params tree
with a leading axis of 2. Its learning rates are ``actor_lr``, ``critic_lr`` and ``alpha_lr``;
Table I's defaults for the first two are DDPG's, so set them for SAC (SB3: 3e-4 each).
"""

from __future__ import annotations

from typing import Any, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from ddpg_jax import fields
from ddpg_jax.algorithms.base import Algorithm, Hyperparameters, Spaces
from ddpg_jax.algorithms.common import adam_step, init_optimizer, polyak, report_networks
from ddpg_jax.algorithms.td3 import init_twin_critics, twin
from ddpg_jax.buffer import Transition
from ddpg_jax.networks import MLP

FIELDS = {  # SAC's own config fields; DDPG and TD3 ignore them
    "alpha_lr": fields.sweepable(3e-4, "sac: Adam learning rate of the entropy temperature's log", fields.positive),
    "init_alpha": fields.sweepable(1.0, "sac: the entropy temperature at the start (read once, at init)", fields.positive),
}
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class GaussianActor(nn.Module):
    """``(mean, log_std)`` per action dimension of the Gaussian before the tanh; log_std squashed into its range."""

    hidden_sizes: Sequence[int]
    activation: str
    action_dim: int
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs):
        out = MLP(self.hidden_sizes, self.activation, 2 * self.action_dim, self.layer_norm)(obs)
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (jnp.tanh(log_std) + 1.0)


class AgentState(NamedTuple):
    actor: Any
    critics: Any  # both critics' params, stacked on a leading axis of 2
    target_critics: Any
    log_alpha: jax.Array  # () the entropy temperature's log, trained by gradient
    actor_opt: Any
    critics_opt: Any
    alpha_opt: Any


class UpdateMetrics(NamedTuple):
    """One update's scalars: the columns of losses.csv (means over a chunk's updates)."""

    critic_loss: jax.Array  # mean over the two critics of mean (Q_i(s, a) - y)^2
    actor_loss: jax.Array  # mean (alpha log pi - min Q) under the updated critics
    q_mean: jax.Array  # mean over both critics of Q_i(s, a) on the minibatch
    alpha: jax.Array  # the temperature after the update
    entropy: jax.Array  # -mean log pi(a|s) of the actor's samples: the policy's entropy estimate


def to_bounds(y: jax.Array, low: jax.Array, high: jax.Array) -> jax.Array:
    """A squashed value in [-1, 1] as an action in ``[low, high]``."""
    return low + (y + 1.0) * (high - low) / 2.0


def sample(actor_net, params, obs: jax.Array, key: jax.Array, low: jax.Array, high: jax.Array):
    """``(action, log pi(action|obs))``: a reparameterised draw of the squashed Gaussian, within ``[low, high]``."""
    mean, log_std = actor_net.apply(params, obs)
    std = jnp.exp(log_std)
    eps = jax.random.normal(key, mean.shape)
    x = mean + std * eps
    y = jnp.tanh(x)
    half = (high - low) / 2.0
    gaussian = -0.5 * eps**2 - log_std - 0.5 * jnp.log(2.0 * jnp.pi)
    log_prob = jnp.sum(gaussian - jnp.log(half * (1.0 - y**2) + 1e-6), axis=-1)
    return to_bounds(y, low, high), log_prob


def update(agent: AgentState, batch: Transition, key: jax.Array, hp: Hyperparameters, actor_net, critic_net,
           low: jax.Array, high: jax.Array, target_entropy: float) -> tuple[AgentState, UpdateMetrics]:
    """One SAC step on one minibatch: both critics, the actor, the temperature, the targets."""
    k_next, k_now = jax.random.split(key)
    alpha = jnp.exp(agent.log_alpha)
    next_action, next_log_prob = sample(actor_net, agent.actor, batch.next_obs, k_next, low, high)
    next_q = jnp.min(twin(critic_net)(agent.target_critics, batch.next_obs, next_action), axis=0) - alpha * next_log_prob
    target = jax.lax.stop_gradient(hp.reward_scale * batch.reward + hp.gamma * (1.0 - batch.terminated) * next_q)

    def critic_loss(critics):
        q = twin(critic_net)(critics, batch.obs, batch.action)
        return jnp.sum(jnp.mean((q - target) ** 2, axis=1)), q

    (c_loss, q), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(agent.critics)
    critics, critics_opt = adam_step(agent.critics, c_grads, agent.critics_opt, hp.critic_lr)

    def actor_loss(actor_params):
        action, log_prob = sample(actor_net, actor_params, batch.obs, k_now, low, high)
        q_new = jnp.min(twin(critic_net)(critics, batch.obs, action), axis=0)
        return jnp.mean(alpha * log_prob - q_new), log_prob

    (a_loss, log_prob), a_grads = jax.value_and_grad(actor_loss, has_aux=True)(agent.actor)
    actor, actor_opt = adam_step(agent.actor, a_grads, agent.actor_opt, hp.actor_lr)

    entropy_gap = jax.lax.stop_gradient(log_prob + target_entropy)
    alpha_grad = jax.grad(lambda log_alpha: -jnp.mean(log_alpha * entropy_gap))(agent.log_alpha)
    log_alpha, alpha_opt = adam_step(agent.log_alpha, alpha_grad, agent.alpha_opt, hp.alpha_lr)

    agent = AgentState(actor, critics, polyak(critics, agent.target_critics, hp.tau), log_alpha, actor_opt, critics_opt, alpha_opt)
    metrics = UpdateMetrics(critic_loss=c_loss / 2.0, actor_loss=a_loss, q_mean=jnp.mean(q), alpha=jnp.exp(log_alpha),
                            entropy=-jnp.mean(log_prob))
    return agent, metrics


def make(config, spaces: Spaces) -> Algorithm:
    """SAC with the report's network shapes: its actor's MLP as DDPG's (two outputs per action dimension), TD3's critics."""
    actor_net = GaussianActor(config.hidden_sizes, config.activation, spaces.action_dim, config.layer_norm)
    _, critic_net = report_networks(config, spaces)
    init_critics = init_twin_critics(critic_net)
    low, high = jnp.asarray(spaces.low, jnp.float32), jnp.asarray(spaces.high, jnp.float32)
    target_entropy = -float(spaces.action_dim)
    coloured = config.noise == "coloured"  # explore with temporally correlated unit noise (Eberhard et al., 2023)

    def init(key: jax.Array, hp: Hyperparameters) -> AgentState:
        k_actor, k_critic = jax.random.split(key)
        obs, action = jnp.zeros((spaces.obs_dim,), jnp.float32), jnp.zeros((spaces.action_dim,), jnp.float32)
        actor, critics = actor_net.init(k_actor, obs), init_critics(k_critic, obs, action)
        log_alpha = jnp.log(jnp.asarray(hp.init_alpha, jnp.float32))
        return AgentState(actor, critics, critics, log_alpha, init_optimizer(actor), init_optimizer(critics), init_optimizer(log_alpha))

    def act(actor_params, obs):
        mean, _ = actor_net.apply(actor_params, obs)
        return to_bounds(jnp.tanh(mean), low, high)

    def explore(agent, obs, noise_state, key, hp, noise, low_, high_):
        del low_, high_
        if not coloured:  # the actor's own Gaussian explores; the trainer's noise process is left alone
            return sample(actor_net, agent.actor, obs, key, low, high)[0], noise_state
        # the coloured process's sample (gaussian_sigma times a unit-variance pink sequence), unclipped, as the unit noise
        drawn, noise_state = noise.sample(noise_state, key, hp, jnp.zeros((spaces.action_dim,), jnp.float32), -jnp.inf, jnp.inf)
        mean, log_std = actor_net.apply(agent.actor, obs)
        unit = drawn / jnp.maximum(hp.gaussian_sigma, jnp.finfo(jnp.float32).tiny)
        return to_bounds(jnp.tanh(mean + jnp.exp(log_std) * unit), low, high), noise_state

    def update_bound(agent: AgentState, batch: Transition, key: jax.Array, hp: Hyperparameters, step: jax.Array):
        del step  # every update is alike
        return update(agent, batch, key, hp, actor_net, critic_net, low, high, target_entropy)

    return Algorithm(
        init=init,
        update=update_bound,
        act=act,
        metrics=UpdateMetrics,
        trained=("actor", "critics", "log_alpha"),
        optimizer_states={"actor": "actor_opt", "critics": "critics_opt", "log_alpha": "alpha_opt"},
        targets={"target_critics": "critics"},
        explore=explore,
    )
