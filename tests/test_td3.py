"""The TD3 update against a tiny case computed by hand (linear actor, twin linear critics), and learning."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax import Config, algorithms, make_population, make_train, member_keys
from ddpg_jax.algorithms import common, td3
from ddpg_jax.buffer import Transition


class LinearActor:
    """mu(s) = w * s (obs and action are 1-D)."""

    @staticmethod
    def apply(params, obs):
        return params["w"] * obs


class LinearCritic:
    """Q(s, a) = u * s + v * a; the twin critics stack u and v on a leading axis of 2."""

    @staticmethod
    def apply(params, obs, action):
        return (params["u"] * obs + params["v"] * action)[..., 0]


LOW, HIGH = jnp.array([-1.0]), jnp.array([1.0])


def _agent(updates: int = 0):
    actor = {"w": jnp.array([0.5])}
    critics = {"u": jnp.array([[1.0], [2.0]]), "v": jnp.array([[2.0], [1.0]])}  # Q1 = s + 2a, Q2 = 2s + a
    target_actor = {"w": jnp.array([-0.2])}
    target_critics = {"u": jnp.array([[0.5], [0.3]]), "v": jnp.array([[1.0], [1.0]])}  # Q1' = 0.5s' + a', Q2' = 0.3s' + a'
    a_opt, c_opt = common.init_optimizer(actor), common.init_optimizer(critics)
    return td3.AgentState(actor, critics, target_actor, target_critics, a_opt, c_opt, jnp.int32(updates))


BATCH = Transition(
    obs=jnp.array([[1.0], [2.0]]),
    action=jnp.array([[0.5], [-1.0]]),
    reward=jnp.array([1.0, -2.0]),
    next_obs=jnp.array([[3.0], [4.0]]),
    terminated=jnp.array([0.0, 1.0]),
)
HP = Config(gamma=0.9, tau=0.1, reward_scale=2.0, policy_noise=0.0, actor_lr=0.01, critic_lr=0.1).hparams()  # no smoothing noise: a hand-checkable target


def _update(agent, policy_delay=2, hp=HP, key=0):
    """One update as the trainer's ``step`` counts it: the agent's updates so far."""
    return td3.update(agent, BATCH, jax.random.key(key), hp, agent.updates, LinearActor, LinearCritic, LOW, HIGH, policy_delay)


def test_target_takes_the_smaller_critic_of_the_smoothed_clipped_target_action():
    agent = _agent()._replace(target_critics={"u": jnp.array([[0.5], [0.1]]), "v": jnp.array([[1.0], [-1.0]])})
    batch = BATCH._replace(terminated=jnp.array([0.0, 0.0]))
    # mu'(s') = -0.2 s' = [-0.6, -0.8]; + noise [-0.5, 0.1] = [-1.1, -0.7], clipped to the bounds: [-1.0, -0.7].
    # Q1' = 0.5 s' + a' = [0.5, 1.3]; Q2' = 0.1 s' - a' = [1.3, 1.1]: the minimum takes Q1' for the first
    # transition and Q2' for the second, [0.5, 1.1]. y = 2 r + 0.9 min(Q1', Q2') = [2 + 0.45, -4 + 0.99].
    noise = jnp.array([[-0.5], [0.1]])
    y = td3.td_target(agent, batch, noise, HP, LinearActor, LinearCritic, LOW, HIGH)
    np.testing.assert_allclose(y, [2.45, -3.01], rtol=1e-6)


def test_smoothing_noise_is_clipped_gaussian_in_half_action_ranges():
    hp = Config(policy_noise=0.2, noise_clip=0.5).hparams()
    noise = np.asarray(td3.smoothing_noise(jax.random.key(0), (20_000, 2), hp, jnp.array([1.0, 3.0])))
    np.testing.assert_allclose(np.abs(noise).max(axis=0), [0.5, 1.5], rtol=1e-6)  # clipped at noise_clip half ranges
    assert noise.std(axis=0) == pytest.approx([0.2, 0.6], rel=0.03)  # 1% of N(0, 0.2) lies past 0.5: barely narrower
    assert np.abs(noise.mean(axis=0)).max() < 0.01


def test_update_without_the_actor_by_hand():
    """The first of policy_delay=2 updates: both critics step, the actor and every target stay."""
    agent = _agent()
    new, metrics = _update(agent)
    # y = 2 r + 0.9 (1 - d) min(Q1', Q2') with a' = mu'(s') = [-0.6, -0.8]: min([0.9, 1.2], [0.3, 0.4]) = [0.3, 0.4];
    # y = [2.27, -4]. Q1(s, a) = [2, 0], Q2(s, a) = [2.5, 3]: errors Q1 - y = [-0.27, 4], Q2 - y = [0.23, 7].
    # dL/du1 = (2*-0.27*1 + 2*4*2)/2 > 0, dL/dv1 = (2*-0.27*0.5 + 2*4*-1)/2 < 0, and the same signs for Q2:
    # Adam's first step moves each by lr = 0.1 against its gradient's sign.
    np.testing.assert_allclose(new.critics["u"][:, 0], [0.9, 1.9], rtol=1e-5)
    np.testing.assert_allclose(new.critics["v"][:, 0], [2.1, 1.1], rtol=1e-5)
    for name in ("actor", "target_actor", "target_critics"):
        jax.tree.map(np.testing.assert_array_equal, getattr(new, name), getattr(agent, name))
    assert int(new.actor_opt.count) == 0 and int(new.critics_opt.count) == 1 and int(new.updates) == 1
    # Per critic: (0.27^2 + 4^2) / 2 and (0.23^2 + 7^2) / 2; reported as their mean.
    assert float(metrics.critic_loss) == pytest.approx(((0.27**2 + 16) / 2 + (0.23**2 + 49) / 2) / 2, rel=1e-5)
    assert float(metrics.q_mean) == pytest.approx((2 + 0 + 2.5 + 3) / 4)
    assert np.isnan(float(metrics.actor_loss))  # no actor update, no actor loss


def test_update_with_the_actor_by_hand():
    """The second of policy_delay=2 updates: the actor ascends Q1 of the updated critics, then every target moves."""
    agent, _ = _update(_agent())
    new, metrics = _update(agent)
    u1, v1 = float(new.critics["u"][0, 0]), float(new.critics["v"][0, 0])  # Q1 after this update's critic step
    assert u1 < 0.9 and v1 > 2.1  # the critics stepped again, the same way
    # Actor loss under the updated Q1 only: -mean(u1 s + v1 * 0.5 s) over s = [1, 2]. Under Q2, or the mean or the
    # minimum of both critics, it would differ.
    assert float(metrics.actor_loss) == pytest.approx(-(u1 + 0.5 * v1) * 1.5, rel=1e-5)
    # dL/dw = -mean(v1 s) < 0: Adam's first actor step, w -> 0.5 + 0.01.
    np.testing.assert_allclose(new.actor["w"], [0.51], rtol=1e-5)
    np.testing.assert_allclose(new.target_actor["w"], [0.1 * 0.51 + 0.9 * -0.2], rtol=1e-5)
    np.testing.assert_allclose(new.target_critics["u"][:, 0], 0.1 * new.critics["u"][:, 0] + 0.9 * np.array([0.5, 0.3]), rtol=1e-5)
    np.testing.assert_allclose(new.target_critics["v"][:, 0], 0.1 * new.critics["v"][:, 0] + 0.9 * np.array([1.0, 1.0]), rtol=1e-5)
    assert int(new.actor_opt.count) == 1 and int(new.critics_opt.count) == 2 and int(new.updates) == 2


def test_policy_delay_one_updates_the_actor_every_time():
    new, metrics = _update(_agent(), policy_delay=1)
    np.testing.assert_allclose(new.actor["w"], [0.51], rtol=1e-5)
    assert np.isfinite(float(metrics.actor_loss))


def test_the_smoothing_noise_reaches_the_target():
    """With noise, the critics' step depends on the update's key; without it, not."""
    noisy = Config(gamma=0.9, tau=0.1, reward_scale=2.0, policy_noise=0.5, noise_clip=0.5).hparams()
    losses = [float(_update(_agent(), hp=noisy, key=k)[1].critic_loss) for k in (0, 1)]
    assert losses[0] != losses[1]
    assert float(_update(_agent(), key=0)[1].critic_loss) == float(_update(_agent(), key=1)[1].critic_loss)


@pytest.mark.slow
def test_the_actor_phase_from_the_shared_step_is_a_real_branch_under_the_population_vmap():
    """With an unbatched ``step`` the vmapped update keeps its ``cond`` (the actor's step runs only on its turn);
    a per-member counter as the phase makes it a select that computes both sides. Both give the same numbers, to float
    rounding: they are two programs, whose arithmetic XLA may order differently (an actor step taken out of turn, or
    missed, would be far off)."""
    cfg = Config(algorithm="td3", hidden_sizes=(8, 8))
    alg = td3.make(cfg, algorithms.Spaces(obs_dim=1, action_dim=1, low=(-1.0,), high=(1.0,)))
    members = 3
    hp = jax.tree.map(lambda x: jnp.full((members,), x), cfg.hparams())
    agents = jax.vmap(alg.init)(jax.random.split(jax.random.key(0), members), hp)
    batches = jax.tree.map(lambda x: jnp.stack([x] * members), BATCH)
    keys = jax.random.split(jax.random.key(1), members)
    shared = jax.vmap(alg.update, in_axes=(0, 0, 0, 0, None))
    per_member = jax.vmap(alg.update)
    assert "cond[" in str(jax.make_jaxpr(shared)(agents, batches, keys, hp, jnp.int32(0)))
    assert "cond[" not in str(jax.make_jaxpr(per_member)(agents, batches, keys, hp, jnp.zeros(members, jnp.int32)))
    a, b = agents, agents
    for step in range(4):  # critics only, then the actor too, twice
        a, metrics_a = jax.jit(shared)(a, batches, keys, hp, jnp.int32(step))
        b, metrics_b = jax.jit(per_member)(b, batches, keys, hp, jnp.full(members, step, jnp.int32))
        jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6), (a, metrics_a), (b, metrics_b))
    assert np.all(np.asarray(a.actor_opt.count) == 2) and np.all(np.asarray(a.updates) == 4)


@pytest.mark.slow
def test_td3_learns_mountain_car():
    """TD3 learns MountainCarContinuous in DDPG's test budget (20k steps), if later than DDPG.

    Untrained or broken agents score about -0 to -100 and never reach the flag. Of 8 seeds, at least 3 must solve
    (deterministic eval return >= 90) and 4 reach the flag in every eval episode: fewer than DDPG's test asks, since
    TD3's delayed actor learns later."""
    cfg = Config(algorithm="td3", total_steps=20_000, eval_every=5_000, hidden_sizes=(64, 64), eval_episodes=3)
    pop = make_population(cfg, seeds=8)
    _, metrics = make_train(cfg).train(member_keys(pop.seeds), pop.hparams)
    final = metrics.evaluation.episode_return[-1].mean(axis=1)
    reached = metrics.evaluation.terminated[-1].all(axis=1)
    assert (final >= 90).sum() >= 3, final
    assert reached.sum() >= 4, (final, reached)


def test_the_td3_swimmer_experiment_is_rl_zoos_td3():
    from pathlib import Path

    from ddpg_jax import config_file

    spec = config_file.load_config_file(Path(__file__).resolve().parents[1] / "experiments" / "td3_swimmer.py")
    c = spec.config
    assert (c.env, c.algorithm, c.gamma, c.hidden_sizes, spec.seeds) == ("Swimmer-v5", "td3", 0.9999, (256, 256), 8)
    assert c.updates_per_step == c.num_envs  # one update per environment step
