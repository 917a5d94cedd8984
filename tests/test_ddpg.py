"""The DDPG update against a tiny case computed by hand (linear actor and critic)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.algorithms import common, ddpg
from ddpg_jax.buffer import Transition
from ddpg_jax.config import Config


class LinearActor:
    """mu(s) = w * s (obs and action are 1-D)."""

    @staticmethod
    def apply(params, obs):
        return params["w"] * obs


class LinearCritic:
    """Q(s, a) = u * s + v * a."""

    @staticmethod
    def apply(params, obs, action):
        return (params["u"] * obs + params["v"] * action)[..., 0]


def _agent():
    actor = {"w": jnp.array([0.5])}
    critic = {"u": jnp.array([1.0]), "v": jnp.array([2.0])}
    target_actor = {"w": jnp.array([-1.0])}
    target_critic = {"u": jnp.array([0.5]), "v": jnp.array([1.0])}
    a_opt, c_opt = common.init_optimizer(actor), common.init_optimizer(critic)
    return ddpg.AgentState(actor, critic, target_actor, target_critic, a_opt, c_opt)


BATCH = Transition(
    obs=jnp.array([[1.0], [2.0]]),
    action=jnp.array([[0.5], [-1.0]]),
    reward=jnp.array([1.0, -2.0]),
    next_obs=jnp.array([[3.0], [4.0]]),
    terminated=jnp.array([0.0, 1.0]),
)
HP = Config(gamma=0.9, tau=0.1, reward_scale=2.0, actor_lr=0.01, critic_lr=0.1).hparams()


def test_td_target_by_hand():
    # Target actor: mu'(s') = -s' -> [-3, -4]. Target critic: Q' = 0.5 s' + 1.0 a' -> [-1.5, -2].
    # y = 2 * r + 0.9 * (1 - d) * Q' = [2 - 1.35, -4 + 0] = [0.65, -4].
    y = ddpg.td_target(_agent(), BATCH, HP, LinearActor, LinearCritic)
    np.testing.assert_allclose(y, [0.65, -4.0], rtol=1e-6)


def test_truncation_bootstraps_termination_does_not():
    truncated_only = BATCH._replace(terminated=jnp.array([0.0, 0.0]))
    y = ddpg.td_target(_agent(), truncated_only, HP, LinearActor, LinearCritic)
    # Second transition now bootstraps: -4 + 0.9 * (0.5 * 4 + 1.0 * -4) = -5.8.
    np.testing.assert_allclose(y, [0.65, -5.8], rtol=1e-6)


def test_losses_by_hand():
    agent = _agent()
    y = jnp.array([0.65, -4.0])
    # Q(s, a) = s + 2 a -> [2, 0]; loss = mean((2 - 0.65)^2, (0 + 4)^2) = (1.8225 + 16) / 2.
    loss, q = ddpg.critic_loss(agent.critic, BATCH, y, LinearCritic)
    assert float(loss) == pytest.approx((1.35**2 + 16.0) / 2, rel=1e-6)
    np.testing.assert_allclose(q, [2.0, 0.0])
    # Actor: mu(s) = 0.5 s -> [0.5, 1]; Q(s, mu(s)) = s + 2 mu = [2, 4]; loss = -3.
    assert float(ddpg.actor_loss(agent.actor, agent.critic, BATCH, LinearActor, LinearCritic)) == pytest.approx(-3.0)


def test_update_by_hand():
    agent = _agent()
    new, metrics = ddpg.update(agent, BATCH, HP, LinearActor, LinearCritic)
    # Critic gradient: dL/du = mean(2 (q - y) s) = (2*1.35*1 + 2*4*2)/2 = 9.35 > 0,
    #                  dL/dv = mean(2 (q - y) a) = (2*1.35*0.5 + 2*4*-1)/2 = -3.325 < 0.
    # Adam's first step moves each parameter by lr * sign(grad): u -> 0.9, v -> 2.1.
    np.testing.assert_allclose(new.critic["u"], [0.9], rtol=1e-5)
    np.testing.assert_allclose(new.critic["v"], [2.1], rtol=1e-5)
    # Actor gradient with the *updated* critic: dL/dw = -mean(v * s) = -2.1 * 1.5 < 0: w -> 0.51.
    np.testing.assert_allclose(new.actor["w"], [0.51], rtol=1e-5)
    # Polyak: target <- 0.1 * online + 0.9 * target.
    np.testing.assert_allclose(new.target_critic["u"], [0.1 * 0.9 + 0.9 * 0.5], rtol=1e-5)
    np.testing.assert_allclose(new.target_actor["w"], [0.1 * 0.51 + 0.9 * -1.0], rtol=1e-5)
    assert float(metrics.critic_loss) == pytest.approx((1.35**2 + 16.0) / 2, rel=1e-6)
    assert float(metrics.q_mean) == pytest.approx(1.0)
    # The actor's loss is taken under the updated critic (u 0.9, v 2.1): Q(s, 0.5 s) = 0.9 s + 2.1 * 0.5 s
    # = [1.95, 3.9], loss -2.925 (under the old critic it would be -3.0; the sign of the step is the same).
    assert float(metrics.actor_loss) == pytest.approx(-2.925, rel=1e-6)


def test_learning_rates_are_per_agent_under_vmap():
    agents = jax.vmap(lambda lr: _agent()._replace())(jnp.arange(2))
    hps = jax.tree.map(lambda x: jnp.stack([x, x]), HP)._replace(critic_lr=jnp.array([0.1, 0.2]))
    batch = jax.tree.map(lambda x: jnp.stack([x, x]), BATCH)
    new, _ = jax.vmap(lambda a, b, hp: ddpg.update(a, b, hp, LinearActor, LinearCritic))(agents, batch, hps)
    np.testing.assert_allclose(new.critic["u"][:, 0], [0.9, 0.8], rtol=1e-5)
