"""MountainCarContinuous-v0 in pure JAX, step for step as Gymnasium's.

Gymnasium's reference is ``gymnasium/envs/classic_control/continuous_mountain_car.py``
wrapped in ``TimeLimit(max_episode_steps=999)``. The dynamics, per step:

    force    = clip(action, -1, 1)
    velocity = clip(velocity + force * power - 0.0025 * cos(3 * position), -max_speed, max_speed)
    position = clip(position + velocity, min_position, max_position)
    velocity = 0 if position == min_position and velocity < 0      # inelastic left wall
    terminated = position >= goal_position and velocity >= goal_velocity
    reward   = 100 * terminated - 0.1 * action**2                   # the *unclipped* action

gymnax's ``ContinuousMountainCar`` differs at the wall: it zeroes the velocity when
``position >= goal_position`` instead, so a car that hits the left wall keeps
its negative velocity and its trajectory leaves Gymnasium's. ``tests/test_mountain_car.py``
shows the divergence.

The class is a gymnax ``Environment`` (gymnax >= 1.0 API), so it works with gymnax
wrappers, ``jax.vmap`` and any library that consumes gymnax environments.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from envs.base import gymnax_base

environment, spaces = gymnax_base()  # gymnax's base class and spaces, without gymnax's package import


@struct.dataclass
class EnvState(environment.EnvState):
    """The car: position on the hill, velocity, and steps taken in the episode."""

    position: jax.Array
    velocity: jax.Array
    time: jax.Array


@struct.dataclass
class EnvParams(environment.EnvParams):
    """Gymnasium's constants for MountainCarContinuous-v0."""

    min_action: float = -1.0
    max_action: float = 1.0
    min_position: float = -1.2
    max_position: float = 0.6
    max_speed: float = 0.07
    goal_position: float = 0.45
    goal_velocity: float = 0.0
    power: float = 0.0015
    gravity: float = 0.0025
    reset_low: float = -0.6
    reset_high: float = -0.4
    max_steps_in_episode: int = 999


class MountainCarContinuous(environment.Environment[EnvState, EnvParams]):
    """Gymnasium's ``MountainCarContinuous-v0`` as a pure-functional gymnax environment."""

    @property
    def default_params(self) -> EnvParams:
        return EnvParams()

    def step_env(
        self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, dict[str, Any]]:
        del key  # the dynamics are deterministic
        action = jnp.asarray(action, jnp.float32).reshape(-1)[0]
        force = jnp.clip(action, params.min_action, params.max_action)
        velocity = state.velocity + force * params.power - params.gravity * jnp.cos(3.0 * state.position)
        velocity = jnp.clip(velocity, -params.max_speed, params.max_speed)
        position = jnp.clip(state.position + velocity, params.min_position, params.max_position)
        # Inelastic left wall: the car stops dead when it hits it.
        hit_wall = (position == jnp.float32(params.min_position)) & (velocity < 0)
        velocity = jnp.where(hit_wall, jnp.float32(0.0), velocity)

        terminated = (position >= params.goal_position) & (velocity >= params.goal_velocity)
        reward = 100.0 * terminated.astype(jnp.float32) - 0.1 * action**2
        state = EnvState(position=position, velocity=velocity, time=state.time + 1)
        return self.get_obs(state), state, reward, terminated, {"hit_wall": hit_wall}

    def reset_env(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        position = jax.random.uniform(
            key, (), jnp.float32, minval=params.reset_low, maxval=params.reset_high
        )
        state = EnvState(position=position, velocity=jnp.float32(0.0), time=jnp.int32(0))
        return self.get_obs(state), state

    def get_obs(self, state: EnvState, params: EnvParams | None = None, key=None) -> jax.Array:
        return jnp.stack([state.position, state.velocity]).astype(jnp.float32)

    def is_terminated(self, state: EnvState, params: EnvParams) -> jax.Array:
        return (state.position >= params.goal_position) & (state.velocity >= params.goal_velocity)

    @property
    def name(self) -> str:
        return "MountainCarContinuous-v0"

    @property
    def num_actions(self) -> int:
        return 1

    def action_space(self, params: EnvParams | None = None) -> spaces.Box:
        params = self.default_params if params is None else params
        return spaces.Box(low=params.min_action, high=params.max_action, shape=(1,), dtype=jnp.float32)

    def observation_space(self, params: EnvParams | None = None) -> spaces.Box:
        params = self.default_params if params is None else params
        low = jnp.array([params.min_position, -params.max_speed], jnp.float32)
        high = jnp.array([params.max_position, params.max_speed], jnp.float32)
        return spaces.Box(low, high, shape=(2,), dtype=jnp.float32)

    def state_space(self, params: EnvParams | None = None) -> spaces.Dict:
        params = self.default_params if params is None else params
        return spaces.Dict(
            {
                "position": spaces.Box(params.min_position, params.max_position, (), jnp.float32),
                "velocity": spaces.Box(-params.max_speed, params.max_speed, (), jnp.float32),
                "time": spaces.Discrete(params.max_steps_in_episode),
            }
        )
