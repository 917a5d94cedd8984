"""MountainCarContinuous against Gymnasium's own MountainCarContinuous-v0, step for step."""

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from gymnax.environments.classic_control.continuous_mountain_car import ContinuousMountainCar

from envs.mountain_car import EnvState, MountainCarContinuous

ENV = MountainCarContinuous()
PARAMS = ENV.default_params
STEP = jax.jit(ENV.step)
STEP_ENV = jax.jit(lambda s, a: ENV.step_env(jax.random.key(0), s, a, PARAMS))

# Gymnasium keeps its state in float32 (after the first step) but does part of each step in
# float64 (math.cos); the JAX env is float32 throughout. One step therefore agrees to a few
# float32 ulps; over a 999-step episode the difference stays below 1e-4 in position.
STEP_ATOL = 1e-6
EPISODE_ATOL = 1e-4


def _gym_env():
    return gym.make("MountainCarContinuous-v0")


def _rollout_pair(policy, seed, jax_env=ENV, max_steps=2000):
    """Run Gymnasium and a JAX env from the same start state with the same actions.

    ``policy(obs, t, rng)`` picks the action from Gymnasium's observation; both envs
    receive exactly that action. Returns per-step records of both.
    """
    rng = np.random.default_rng(seed)
    genv = _gym_env()
    g_obs, _ = genv.reset(seed=seed)
    params = jax_env.default_params
    state = EnvState(position=jnp.float32(g_obs[0]), velocity=jnp.float32(g_obs[1]), time=jnp.int32(0))
    step = jax.jit(jax_env.step)
    key = jax.random.key(seed)
    records = []
    for t in range(max_steps):
        action = np.asarray(policy(g_obs, t, rng), np.float32).reshape(1)
        g_next, g_rew, g_term, g_trunc, _ = genv.step(action)
        key, k = jax.random.split(key)
        j_obs, state, j_rew, j_term, j_trunc, info = step(k, state, jnp.asarray(action), params)
        records.append(
            dict(
                g_obs=np.asarray(g_next), j_obs=np.asarray(info["final_observation"]),
                g_rew=float(g_rew), j_rew=float(j_rew),
                g_term=bool(g_term), j_term=bool(j_term), g_trunc=bool(g_trunc), j_trunc=bool(j_trunc),
                hit_wall=bool(info.get("hit_wall", False)), g_pos=float(g_next[0]),
            )
        )
        g_obs = g_next
        if g_term or g_trunc or j_term or j_trunc:
            break
    return records


def _random_policy(low, high):
    return lambda obs, t, rng: rng.uniform(low, high)


def _pump_policy(obs, t, rng):
    """Push along the velocity: pumps energy, reaches the left wall, then the goal."""
    return 1.0 if obs[1] >= 0 else -1.0


def _wall_policy(obs, t, rng):
    """Pump for 60 steps, then drive left at full power: the car is pinned against the wall."""
    return _pump_policy(obs, t, rng) if t < 60 else -1.0


def _assert_same_episode(records):
    g_obs = np.stack([r["g_obs"] for r in records])
    j_obs = np.stack([r["j_obs"] for r in records])
    np.testing.assert_allclose(j_obs, g_obs, atol=EPISODE_ATOL, rtol=0)
    np.testing.assert_allclose([r["j_rew"] for r in records], [r["g_rew"] for r in records], atol=1e-4, rtol=1e-6)
    assert [r["j_term"] for r in records] == [r["g_term"] for r in records]
    assert [r["j_trunc"] for r in records] == [r["g_trunc"] for r in records]


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("bounds", [(-1.0, 1.0), (-3.0, 3.0)], ids=["in-range", "out-of-range"])
def test_random_episodes_match_gymnasium(seed, bounds):
    records = _rollout_pair(_random_policy(*bounds), seed)
    # Random actions never reach the goal: a whole 999-step episode, truncated.
    assert len(records) == 999 and records[-1]["g_trunc"] and records[-1]["j_trunc"]
    _assert_same_episode(records)


@pytest.mark.parametrize("policy, wall_hits, reaches_goal", [(_pump_policy, 1, True), (_wall_policy, 5, False)], ids=["pump", "pinned-to-wall"])
def test_wall_hitting_episodes_match_gymnasium(policy, wall_hits, reaches_goal):
    records = _rollout_pair(policy, seed=7)
    assert sum(r["hit_wall"] for r in records) >= wall_hits, "the policy must hit the left wall"
    assert sum(r["g_pos"] == pytest.approx(-1.2, abs=1e-6) for r in records) >= wall_hits
    assert records[-1]["g_term"] == reaches_goal
    assert records[-1]["g_trunc"] == (not reaches_goal)
    _assert_same_episode(records)


def test_gymnax_copy_diverges_at_the_wall():
    """The reason this env exists: gymnax's wall check is wrong, and these tests would catch it."""
    records = _rollout_pair(_wall_policy, seed=7, jax_env=ContinuousMountainCar())
    g_obs = np.stack([r["g_obs"] for r in records])
    j_obs = np.stack([r["j_obs"] for r in records[: len(g_obs)]])
    n = min(len(g_obs), len(j_obs))
    assert np.max(np.abs(j_obs[:n] - g_obs[:n])) > 0.1


def test_single_steps_from_random_states():
    rng = np.random.default_rng(0)
    genv = _gym_env()
    genv.reset(seed=0)
    unwrapped = genv.unwrapped
    n = 2000
    pos = rng.uniform(-1.2, 0.6, n).astype(np.float32)
    vel = rng.uniform(-0.07, 0.07, n).astype(np.float32)
    act = rng.uniform(-2.0, 2.0, n).astype(np.float32)
    # Include states at the wall moving left, and at the goal.
    pos[:50], vel[:50] = -1.2, -0.05
    pos[50:100], vel[50:100] = 0.449, 0.01
    state = EnvState(position=jnp.asarray(pos), velocity=jnp.asarray(vel), time=jnp.zeros(n, jnp.int32))
    j_obs, _, j_rew, j_term, _ = jax.vmap(lambda s, a: ENV.step_env(jax.random.key(0), s, a, PARAMS))(
        state, jnp.asarray(act)[:, None]
    )
    for i in range(n):
        unwrapped.state = np.array([pos[i], vel[i]], np.float32)
        g_obs, g_rew, g_term, _, _ = unwrapped.step(act[i : i + 1])
        np.testing.assert_allclose(np.asarray(j_obs[i]), g_obs, atol=STEP_ATOL, rtol=0)
        assert float(j_rew[i]) == pytest.approx(g_rew, abs=1e-5, rel=1e-6)
        assert bool(j_term[i]) == g_term


def test_reset_distribution():
    keys = jax.random.split(jax.random.key(0), 10_000)
    obs, state = jax.vmap(ENV.reset, in_axes=(0, None))(keys, PARAMS)
    pos = np.asarray(state.position)
    assert obs.dtype == jnp.float32 and obs.shape == (10_000, 2)
    assert pos.min() >= -0.6 and pos.max() <= -0.4
    assert abs(pos.mean() + 0.5) < 0.005
    assert abs(pos.std() - 0.2 / np.sqrt(12)) < 0.003
    assert np.all(np.asarray(state.velocity) == 0)
    # Against Gymnasium's own resets (2000 seeds): the same distribution (two-sample KS test).
    genv = _gym_env()
    gym_pos = np.array([genv.reset(seed=seed)[0][0] for seed in range(2000)])
    assert scipy.stats.ks_2samp(pos, gym_pos).pvalue > 1e-3


def test_truncation_is_reported_separately_and_auto_resets():
    _, state = ENV.reset(jax.random.key(0), PARAMS)
    state = state.replace(time=jnp.int32(998))
    obs, new_state, _, terminated, truncated, info = STEP(jax.random.key(1), state, jnp.zeros(1), PARAMS)
    assert bool(truncated) and not bool(terminated)
    assert int(new_state.time) == 0  # auto-reset
    assert not np.allclose(np.asarray(info["final_observation"]), np.asarray(obs))


def test_jit_and_vmap_over_thousands_of_envs():
    n = 4096
    keys = jax.random.split(jax.random.key(0), n)
    obs, state = jax.vmap(ENV.reset, in_axes=(0, None))(keys, PARAMS)

    @jax.jit
    def rollout(state, key):
        def body(state, k):
            actions = jax.random.uniform(k, (n, 1), minval=-1, maxval=1)
            obs, state, reward, term, trunc, _ = jax.vmap(ENV.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k, n), state, actions, PARAMS
            )
            return state, (obs, reward)

        return jax.lax.scan(body, state, jax.random.split(key, 100))

    state, (obs, reward) = rollout(state, jax.random.key(1))
    assert obs.shape == (100, n, 2) and obs.dtype == jnp.float32 and reward.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(obs)))
    assert np.all(np.asarray(state.time) == 100)
