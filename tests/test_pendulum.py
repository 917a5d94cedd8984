"""``Pendulum-v1`` (gymnax's, registered in ``envs.REGISTRY``) against Gymnasium's ``Pendulum-v1``.

The registry entry claims step-for-step parity with Gymnasium (``gymnasium_id``, used by
``python -m ddpg_jax.evaluate``). Both are float64 here: every env step started from
Gymnasium's state lands on Gymnasium's next observation and reward (teacher-forced; the
reward to 1e-9, since Gymnasium computes the torque terms in the action's float32), the
same episodes run free stay within 1e-3, and both truncate at the same step, with torques
beyond the limits (clipped by both) among the actions.
"""

from __future__ import annotations

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs


@pytest.fixture(scope="module", autouse=True)
def _float64():
    jax.clear_caches()
    with jax.enable_x64(True):
        yield
    jax.clear_caches()


def test_pendulum_is_registered_against_gymnasium():
    assert envs.REGISTRY["Pendulum-v1"].gymnasium_id == "Pendulum-v1"


def _state(env, params, theta, theta_dot, time):
    _, state = env.reset(jax.random.key(0), params)
    return state.replace(theta=jnp.float64(theta), theta_dot=jnp.float64(theta_dot), time=jnp.asarray(time))  # the int dtype of reset's time


def test_pendulum_steps_as_gymnasiums():
    env, params = envs.make("Pendulum-v1")
    step = jax.jit(env.step)
    key = jax.random.key(1)
    rng = np.random.default_rng(0)
    ref = gymnasium.make("Pendulum-v1")
    assert ref.spec.max_episode_steps == params.max_steps_in_episode == 200
    checked = 0
    for episode in range(3):
        ref.reset(seed=episode)
        theta, theta_dot = ref.unwrapped.state
        free = _state(env, params, theta, theta_dot, 0)
        for t in range(200):
            action = rng.uniform(-3.0, 3.0, 1).astype(np.float32)  # beyond max_torque = 2 a third of the time
            before = tuple(ref.unwrapped.state)
            obs, reward, terminated, truncated, _ = ref.step(action)
            forced = _state(env, params, *before, t)  # teacher-forced: from Gymnasium's own state
            _, _, got_reward, got_term, got_trunc, info = step(key, forced, jnp.asarray(action, jnp.float64), params)
            got_obs = info["final_observation"]  # gymnax auto-resets: the step's own observation is kept here
            np.testing.assert_allclose(np.asarray(got_obs, np.float32), obs, rtol=0, atol=1e-6)
            # Gymnasium squares the float32 torque in float32 for the control cost: 1e-9, not 1e-12
            np.testing.assert_allclose(float(got_reward), reward, rtol=1e-9, atol=1e-9)
            assert (bool(got_term), bool(got_trunc)) == (terminated, truncated)
            _, free, _, _, _, free_info = step(key, free, jnp.asarray(action, jnp.float64), params)
            free_obs = free_info["final_observation"]
            # free-running, Gymnasium's float32 torque term (above) is the only difference, and it grows slowly
            np.testing.assert_allclose(np.asarray(free_obs, np.float32), obs, rtol=0, atol=1e-3)
            checked += 1
            if terminated or truncated:
                break
        assert truncated and t == 199  # the time limit, on the same step
    assert checked == 600
