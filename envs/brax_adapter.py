"""Run any Brax environment (brax.envs, MuJoCo Playground) through the gymnax protocol.

The trainer speaks one environment protocol, gymnax's: ``reset(key, params)`` and
``step(key, state, action, params)`` with auto-reset, separate ``terminated`` and
``truncated`` flags, and ``info["final_observation"]``. A Brax ``Env`` has
``reset(rng) -> State`` and ``step(state, action) -> State``, where ``State.done`` is the
environment's own termination; the time limit is added here, as Brax's EpisodeWrapper does.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from envs.base import gymnax_base

environment, spaces = gymnax_base()  # gymnax's base class and spaces, without gymnax's package import


@struct.dataclass
class BraxEnvState(environment.EnvState):
    brax_state: Any
    time: jax.Array


@struct.dataclass
class BraxEnvParams(environment.EnvParams):
    max_steps_in_episode: int = 1000


class BraxToGymnax(environment.Environment[BraxEnvState, BraxEnvParams]):
    """A gymnax view of a Brax ``Env`` with flat array observations and actions in [-1, 1]."""

    def __init__(self, brax_env, max_steps_in_episode: int = 1000, name: str | None = None):
        self._env = brax_env
        self._max_steps = max_steps_in_episode
        self._name = name or type(brax_env).__name__

    @property
    def default_params(self) -> BraxEnvParams:
        return BraxEnvParams(max_steps_in_episode=self._max_steps)

    def step_env(self, key, state: BraxEnvState, action, params):
        del key  # Brax environments are deterministic given the state
        brax_state = self._env.step(state.brax_state, jnp.asarray(action, jnp.float32))
        obs = brax_state.obs.astype(jnp.float32)
        new_state = BraxEnvState(brax_state=brax_state, time=state.time + 1)
        terminated = brax_state.done.astype(bool)
        return obs, new_state, brax_state.reward.astype(jnp.float32), terminated, {}

    def reset_env(self, key, params):
        brax_state = self._env.reset(key)
        return brax_state.obs.astype(jnp.float32), BraxEnvState(brax_state=brax_state, time=jnp.int32(0))

    def get_obs(self, state: BraxEnvState, params=None, key=None):
        return state.brax_state.obs.astype(jnp.float32)

    def is_terminated(self, state: BraxEnvState, params) -> jax.Array:
        return state.brax_state.done.astype(bool)

    @property
    def name(self) -> str:
        return self._name

    @property
    def num_actions(self) -> int:
        return self._env.action_size

    def action_space(self, params=None) -> spaces.Box:
        return spaces.Box(low=-1.0, high=1.0, shape=(self._env.action_size,), dtype=jnp.float32)

    def observation_space(self, params=None) -> spaces.Box:
        size = self._env.observation_size
        if not isinstance(size, int):
            raise ValueError(f"{self._name}: only flat array observations are supported, got {size}")
        return spaces.Box(-jnp.inf, jnp.inf, shape=(size,), dtype=jnp.float32)
