"""Noise processes: the report's OUNoise statistics, coloured-noise spectra, clipping."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.config import Config
from ddpg_jax.noise import coloured_noise, make_noise, ou_sigma

LOW, HIGH = jnp.float32(-1e6), jnp.float32(1e6)  # effectively unclipped, to see the raw process


def _ou_path(theta, sigma, mu, steps, n_paths, seed=0):
    hp = Config(ou_theta=theta, ou_max_sigma=sigma, ou_min_sigma=sigma, ou_mu=mu).hparams()
    noise = make_noise("ou", action_dim=1, episode_length=1000)

    def one_path(key):
        k_init, k_steps = jax.random.split(key)
        state = noise.init(k_init, hp)

        def body(state, k):
            out, state = noise.sample(state, k, hp, jnp.zeros(1), LOW, HIGH)
            return state, out[0]

        return jax.lax.scan(body, state, jax.random.split(k_steps, steps))[1]

    return np.asarray(jax.jit(jax.vmap(one_path))(jax.random.split(jax.random.key(seed), n_paths)))


@pytest.mark.parametrize("theta, sigma", [(0.25, 0.3), (0.15, 0.9), (0.1, 0.3)])
def test_ou_stationary_statistics(theta, sigma):
    mu = 0.1
    paths = _ou_path(theta, sigma, mu, steps=400, n_paths=2000)
    stationary = paths[:, 200:]  # (1 - theta)^200 is negligible: the start is forgotten
    std = sigma / np.sqrt(2 * theta - theta**2)  # Var = sigma^2 / (1 - (1 - theta)^2)
    assert stationary.mean() == pytest.approx(mu, abs=0.03 * std)
    assert stationary.std() == pytest.approx(std, rel=0.02)
    x = stationary - stationary.mean()
    for k in (1, 2, 5):
        acf = np.mean(x[:, :-k] * x[:, k:]) / np.mean(x * x)
        assert acf == pytest.approx((1 - theta) ** k, abs=0.02)


def test_ou_starts_at_mu_and_resets_to_mu():
    hp = Config(ou_mu=0.1).hparams()
    noise = make_noise("ou", 2, 1000)
    state = noise.init(jax.random.key(0), hp)
    np.testing.assert_allclose(state.ou, [0.1, 0.1])
    _, state = noise.sample(state, jax.random.key(1), hp, jnp.zeros(2), LOW, HIGH)
    assert not np.allclose(state.ou, 0.1)
    state = noise.reset(state, jax.random.key(2), hp)
    np.testing.assert_allclose(state.ou, [0.1, 0.1])
    assert int(state.steps) == 1  # the sigma schedule keeps counting across episodes


def test_ou_sigma_schedule_counts_the_agents_env_steps_over_all_its_envs():
    """With 4 envs per agent, each vectorised step is 4 env steps of the decay, as in total_steps."""
    hp = Config(ou_max_sigma=0.9, ou_min_sigma=0.3, ou_decay_period=1000.0).hparams()
    noise = make_noise("ou", 1, 1000, num_envs=4)
    state = jax.vmap(noise.init, in_axes=(0, None))(jax.random.split(jax.random.key(0), 4), hp)
    sample = jax.vmap(noise.sample, in_axes=(0, 0, None, 0, None, None))
    for i in range(125):
        _, state = sample(state, jax.random.split(jax.random.key(i + 1), 4), hp, jnp.zeros((4, 1)), LOW, HIGH)
    np.testing.assert_allclose(state.steps, [500.0] * 4)
    np.testing.assert_allclose(ou_sigma(hp, state.steps), [0.6] * 4, rtol=1e-6)  # halfway after 500 of 1000


def test_ou_sigma_decays_linearly_then_stays():
    hp = Config(ou_max_sigma=0.9, ou_min_sigma=0.3, ou_decay_period=1000.0).hparams()
    steps = jnp.array([0.0, 250.0, 500.0, 1000.0, 5000.0])
    np.testing.assert_allclose(ou_sigma(hp, steps), [0.9, 0.75, 0.6, 0.3, 0.3], rtol=1e-6)


@pytest.mark.parametrize("beta", [0.0, 1.0, 2.0])
def test_coloured_noise_spectrum_slope(beta):
    length = 1024
    keys = jax.random.split(jax.random.key(0), 400)
    x = np.asarray(jax.vmap(lambda k: coloured_noise(k, jnp.float32(beta), length, 1)[:, 0])(keys))
    assert x.std() == pytest.approx(1.0, rel=0.1 if beta < 2 else 0.3)
    psd = np.mean(np.abs(np.fft.rfft(x, axis=1)) ** 2, axis=0)
    f = np.fft.rfftfreq(length)
    band = (f > 0.005) & (f < 0.4)
    slope = np.polyfit(np.log(f[band]), np.log(psd[band]), 1)[0]
    assert slope == pytest.approx(-beta, abs=0.15)


def test_coloured_noise_regenerates_each_episode():
    hp = Config(colour_beta=1.0, gaussian_sigma=1.0).hparams()
    noise = make_noise("coloured", 1, 100)
    s0 = noise.init(jax.random.key(0), hp)
    s1 = noise.reset(s0, jax.random.key(1), hp)
    assert s0.episode_noise.shape == (100, 1)
    assert not np.allclose(s0.episode_noise, s1.episode_noise)
    a0, s = noise.sample(s1, jax.random.key(2), hp, jnp.zeros(1), LOW, HIGH)
    a1, s = noise.sample(s, jax.random.key(3), hp, jnp.zeros(1), LOW, HIGH)
    np.testing.assert_allclose([a0[0], a1[0]], s1.episode_noise[:2, 0], rtol=1e-6)


def test_epsilon_random_acts_randomly_with_probability_epsilon():
    hp = Config(epsilon=0.3).hparams()
    noise = make_noise("epsilon", 1, 1000)
    state = noise.init(jax.random.key(0), hp)
    action = jnp.array([0.5])
    out = jax.vmap(lambda k: noise.sample(state, k, hp, action, -1.0, 1.0)[0])(jax.random.split(jax.random.key(1), 20_000))
    changed = np.asarray(out[:, 0] != 0.5)
    assert changed.mean() == pytest.approx(0.3, abs=0.015)
    assert np.all(np.abs(np.asarray(out)) <= 1.0)


@pytest.mark.parametrize("kind", ["ou", "gaussian", "epsilon", "coloured", "none"])
def test_actions_are_clipped_to_bounds(kind):
    hp = Config(ou_max_sigma=5.0, ou_min_sigma=5.0, gaussian_sigma=5.0, epsilon=0.5).hparams()
    noise = make_noise(kind, 2, 50)
    state = noise.init(jax.random.key(0), hp)
    low, high = jnp.array([-1.0, -0.5]), jnp.array([1.0, 0.5])
    policy_action = jnp.array([1.3, -0.4])  # the first dimension outside its bounds, as a bad actor might give
    outs = jax.vmap(lambda k: noise.sample(state, k, hp, policy_action, low, high)[0])(
        jax.random.split(jax.random.key(1), 1000)
    )
    assert np.all(np.asarray(outs) >= np.asarray(low)) and np.all(np.asarray(outs) <= np.asarray(high))
    if kind == "none":
        np.testing.assert_allclose(outs, np.broadcast_to([1.0, -0.4], outs.shape))
