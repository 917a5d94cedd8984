"""SAC: its squashed Gaussian, its exploration, and that it learns, resumes and takes PBT as the others do."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from ddpg_jax import PBT, Config, Perturb, algorithms, make_population, make_train
from ddpg_jax.algorithms import sac
from ddpg_jax.driver import run_population

SPACES = algorithms.Spaces(obs_dim=3, action_dim=1, low=(-2.0,), high=(2.0,))  # Pendulum's torque bounds


def test_the_sample_and_its_log_probability_are_the_squashed_gaussians():
    """log pi(a) is the Gaussian's density at atanh of the scaled action, less the squashing's log-Jacobian (scipy's
    normal), to float32 round-off; every action lies within the bounds; ``act`` is the squashed mean."""
    alg = algorithms.make(Config(algorithm="sac", hidden_sizes=(8,)), SPACES)
    agent = alg.init(jax.random.key(0), Config(init_alpha=0.5).hparams())
    net = sac.GaussianActor((8,), "relu", 1)
    obs = jax.random.normal(jax.random.key(1), (256, 3))
    low, high = jnp.array([-2.0]), jnp.array([2.0])
    action, log_prob = sac.sample(net, agent.actor, obs, jax.random.key(2), low, high)
    assert action.shape == (256, 1) and np.all(np.abs(np.asarray(action)) < 2.0)
    mean, log_std = (np.asarray(x, np.float64) for x in net.apply(agent.actor, obs))
    y = np.asarray(action, np.float64) / 2.0
    want = stats.norm.logpdf(np.arctanh(y), mean, np.exp(log_std)) - np.log(2.0 * (1.0 - y**2) + 1e-6)
    np.testing.assert_allclose(np.asarray(log_prob), want[:, 0], rtol=2e-3, atol=2e-3)
    np.testing.assert_allclose(np.asarray(alg.act(agent.actor, obs)), 2.0 * np.tanh(mean), rtol=1e-5, atol=1e-6)
    assert float(jnp.exp(agent.log_alpha)) == pytest.approx(0.5)


def test_it_explores_by_sampling_itself_and_leaves_the_trainers_noise_alone():
    alg = algorithms.make(Config(algorithm="sac", hidden_sizes=(8,)), SPACES)
    agent = alg.init(jax.random.key(0), Config().hparams())
    noise_state = {"untouched": jnp.arange(3.0)}
    obs = jnp.ones(3)
    draws = [alg.explore_action(agent, obs, noise_state, jax.random.key(k), None, None, None, None) for k in range(2)]
    assert draws[0][1] is noise_state
    assert float(draws[0][0][0]) != float(draws[1][0][0])  # a draw per key


def test_with_coloured_noise_it_samples_its_gaussian_with_the_processes_unit_noise():
    """``noise="coloured"``: the action is the squashed ``mean + std * eps`` with ``eps`` the coloured process's next
    unit-variance sample (``gaussian_sigma`` divided out), the same whatever the key; the process advances."""
    from ddpg_jax.noise import make_noise

    config = Config(algorithm="sac", hidden_sizes=(8,), noise="coloured", gaussian_sigma=0.3)
    alg = algorithms.make(config, SPACES)
    hp = config.hparams()
    agent = alg.init(jax.random.key(0), hp)
    noise = make_noise("coloured", 1, episode_length=16)
    state = noise.init(jax.random.key(3), hp)
    obs = jnp.ones(3)
    actions = [alg.explore_action(agent, obs, state, jax.random.key(k), hp, noise, None, None) for k in range(2)]
    assert float(actions[0][0][0]) == float(actions[1][0][0])
    assert int(actions[0][1].episode_step) == int(state.episode_step) + 1
    mean, log_std = sac.GaussianActor((8,), "relu", 1).apply(agent.actor, obs)
    eps = np.asarray(state.episode_noise[0])
    want = 2.0 * np.tanh(np.asarray(mean) + np.exp(np.asarray(log_std)) * eps)
    np.testing.assert_allclose(np.asarray(actions[0][0]), want, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_sac_learns_pendulum():
    """20k steps, 4 seeds, SB3-like rates (1e-3) on small networks: the mean final evaluation is above -400
    (a random policy scores about -1,200 to -1,500)."""
    config = Config(env="Pendulum-v1", algorithm="sac", total_steps=20_000, eval_every=2_000, hidden_sizes=(64, 64),
                    batch_size=128, buffer_size=20_000, eval_episodes=5, learning_starts=1_000, random_steps=1_000,
                    actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3, tau=0.005)
    result = run_population(config, make_population(config, seeds=4))
    final = result.evaluations["step"] == config.total_steps
    per_seed = [np.mean(result.evaluations["return"][final & (result.evaluations["member"] == m)]) for m in range(4)]
    assert np.mean(per_seed) > -400, per_seed
    assert not result.divergence["member"].size


@pytest.mark.slow
def test_sac_with_pink_noise_learns_mountain_car():
    """MountainCarContinuous, 2 seeds, 15k steps: with its Gaussian's unit noise pink (``noise="coloured"``, Eberhard
    et al., 2023) and SB3's starting temperature 1.0, both seeds end solved (in-JAX evaluation at least 90). White-noise
    SAC, the default, solves none of 4 seeds in 30k steps (experiments/LOG.md): its exploration does not build momentum."""
    config = Config(env="MountainCarContinuous-v0", algorithm="sac", noise="coloured", total_steps=15_000, eval_every=5_000,
                    hidden_sizes=(64, 64), batch_size=128, buffer_size=40_000, eval_episodes=2, learning_starts=1_000,
                    actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3, tau=0.01, init_alpha=1.0)
    result = run_population(config, make_population(config, seeds=2))
    final = result.evaluations["step"] == config.total_steps
    per_seed = [np.mean(result.evaluations["return"][final & (result.evaluations["member"] == m)]) for m in range(2)]
    assert min(per_seed) >= 90, per_seed


SMALL = Config(env="Pendulum-v1", algorithm="sac", total_steps=600, eval_every=100, hidden_sizes=(16, 16), batch_size=32,
               buffer_size=600, eval_episodes=1, learning_starts=64, max_episode_steps=100)


@pytest.mark.slow
def test_a_sac_population_with_pbt_resumes_to_the_uninterrupted_run(tmp_path):
    """Four members (two alpha_lr values x two seeds) under one vmap, PBT exploring alpha_lr every
    200 steps: stopped after chunk 3 and resumed, the run is the uninterrupted one bit for bit."""
    population = make_population(SMALL, {"alpha_lr": [1e-4, 1e-2]}, seeds=2)
    pbt = PBT(interval=200, fraction=0.5, explore={"alpha_lr": Perturb(1e-5, 1e-1)})
    trainer = make_train(SMALL)
    whole = run_population(SMALL, population, trainer=trainer, pbt=pbt)
    assert whole.pbt["member"].size > 0 and len(set(whole.hyperparameters["alpha_lr"].tolist())) > 2

    def stop_after_three(step, metrics):
        if metrics["chunks_done"] == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_population(SMALL, population, trainer=trainer, pbt=pbt, checkpoint_dir=tmp_path, progress_fn=stop_after_three)
    resumed = run_population(SMALL, population, trainer=trainer, pbt=pbt, checkpoint_dir=tmp_path)
    for table in ("episodes", "evaluations", "losses", "hyperparameters", "pbt"):
        for column, values in getattr(whole, table).items():
            np.testing.assert_array_equal(getattr(resumed, table)[column], values, err_msg=f"{table}.{column}")
    jax.tree.map(np.testing.assert_array_equal, whole.params, resumed.params)
    assert set(whole.losses) >= {"alpha", "entropy"}
