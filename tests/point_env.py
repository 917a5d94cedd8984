"""The toy Point environment of test_env_registry.py as a module of its own, for new processes (``--resume``, evaluate, render).

``register_point()`` registers it with ``envs`` (from the caller's module or file: see ``envs.register``) and with Gymnasium."""

from __future__ import annotations

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

import envs
from envs.base import gymnax_base

environment, spaces = gymnax_base()  # as the project's own environments: gymnax's base without its package import

GOAL = 0.5  # the point moves by 0.1 * action per step; the reward is minus its distance to the goal


@struct.dataclass
class PointState(environment.EnvState):
    x: jax.Array
    time: jax.Array


@struct.dataclass
class PointParams(environment.EnvParams):
    max_steps_in_episode: int = 20


class Point(environment.Environment[PointState, PointParams]):
    """A point on a line, starting at 0, pushed towards GOAL: the smallest continuous-control task."""

    @property
    def default_params(self) -> PointParams:
        return PointParams()

    def step_env(self, key, state, action, params):
        x = state.x + 0.1 * jnp.clip(action[0], -1.0, 1.0)
        state = PointState(x=x, time=state.time + 1)
        reward = -jnp.abs(x - GOAL)
        return self.get_obs(state), state, reward, jnp.bool_(False), {}

    def reset_env(self, key, params):
        state = PointState(x=jnp.float32(0.0), time=jnp.int32(0))
        return self.get_obs(state), state

    def get_obs(self, state, params=None, key=None):
        return jnp.array([state.x], jnp.float32)

    def is_terminated(self, state, params):
        return jnp.bool_(False)  # only gymnax's time limit ends an episode

    def action_space(self, params=None):
        return spaces.Box(-1.0, 1.0, (1,), jnp.float32)

    def observation_space(self, params=None):
        return spaces.Box(-jnp.inf, jnp.inf, (1,), jnp.float32)


class PointGym(gymnasium.Env):
    """The same point in Gymnasium, the reference ``python -m ddpg_jax.evaluate`` runs."""

    observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x = np.float32(0.0)
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.x = np.float32(self.x + np.float32(0.1) * np.clip(np.float32(action[0]), -1.0, 1.0))
        return np.array([self.x], np.float32), float(-abs(self.x - GOAL)), False, False, {}


def draw_point(env, states, width: int = 40, height: int = 10):
    """One frame per state: black, a white column where the point is, a red bar on top as long as the time."""
    frames = []
    for s in states:
        frame = np.zeros((height, width, 3), np.uint8)
        column = int(np.clip((float(s.x) + 1.0) / 2.0 * (width - 1), 0, width - 1))
        frame[:, column] = 255
        frame[0, : int(s.time), 0] = 255
        frames.append(frame)
    return frames


POINT = envs.EnvSpec("Point-v0", Point, solve_threshold=-1.0, gymnasium_id="PointGym-v0", render=draw_point, fps=10)


def register_gymnasium() -> None:
    if "PointGym-v0" not in gymnasium.envs.registry:
        gymnasium.register("PointGym-v0", entry_point=PointGym, max_episode_steps=20)
