"""Environments that speak the project's protocol (gymnax's ``Environment`` API).

Every environment known by name is one :class:`EnvSpec` in :data:`REGISTRY`: how to
build it, when it counts as solved, the Gymnasium environment it matches (for
``python -m ddpg_jax.evaluate``), and how to draw it (for ``python -m ddpg_jax.render``).
Adding an environment is adding one entry there, or ``envs.register(EnvSpec(...))`` from
your own code.

``make(name)`` returns ``(env, params)`` for a registered name, and also for

* ``gymnax:<id>``: any environment registered with gymnax;
* ``brax:<name>``: any Brax environment through :class:`envs.brax_adapter.BraxToGymnax`.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

from envs import render
from envs.mountain_car import MountainCarContinuous


class EnvSpec(NamedTuple):
    """One environment known by name, and everything the project needs to know of it."""

    id: str  # the name a Config's ``env`` gives
    make: Callable[..., Any]  # (**kwargs) -> a gymnax Environment; its default_params are used
    solve_threshold: float | None = None  # mean evaluation return that counts as solved (Gymnasium's reward_threshold)
    gymnasium_id: str | None = None  # the Gymnasium environment it matches step for step, for python -m ddpg_jax.evaluate
    render: Callable | None = None  # (env, states) -> RGB frames, for python -m ddpg_jax.render (see envs.render)
    fps: int = 30  # frames per second of a rendered episode (Gymnasium's render_fps)


def _swimmer(**kwargs):
    from envs.swimmer import Swimmer  # MuJoCo model building is deferred until asked for

    return Swimmer(**kwargs)


def _swimmer_mjx(**kwargs):
    return _swimmer(physics="mjx", **kwargs)


def _swimmer_kernel(**kwargs):
    return _swimmer(kernel=True, **kwargs)


def _gymnax(env_id: str) -> Callable[..., Any]:
    def make_gymnax(**kwargs):
        import gymnax

        return gymnax.make(env_id, **kwargs)[0]

    return make_gymnax


REGISTRY: dict[str, EnvSpec] = {
    spec.id: spec
    for spec in (
        EnvSpec("MountainCarContinuous-v0", MountainCarContinuous, solve_threshold=90.0,
                gymnasium_id="MountainCarContinuous-v0", render=render.mountain_car, fps=30),
        EnvSpec("Swimmer-v5", _swimmer, solve_threshold=360.0, gymnasium_id="Swimmer-v5", render=render.swimmer, fps=25),
        # The same Swimmer on MuJoCo MJX instead of the closed form (envs/swimmer.py says which to use).
        EnvSpec("mjx:Swimmer-v5", _swimmer_mjx, solve_threshold=360.0, gymnasium_id="Swimmer-v5", render=render.swimmer, fps=25),
        # The closed form as one Pallas kernel per env step, for GPUs (envs.planar_chain.step_kernel).
        EnvSpec("kernel:Swimmer-v5", _swimmer_kernel, solve_threshold=360.0, gymnasium_id="Swimmer-v5", render=render.swimmer, fps=25),
        EnvSpec("Pendulum-v1", _gymnax("Pendulum-v1"), gymnasium_id="Pendulum-v1"),
    )
}
"""The environments known by name: ``Config(env=...)`` takes these ids."""


def register(spec: EnvSpec) -> EnvSpec:
    """Make ``spec.id`` a name that ``make``, ``Config(env=...)``, evaluate and render know."""
    if spec.id in REGISTRY or spec.id.startswith(("gymnax:", "brax:")):
        raise ValueError(f"environment {spec.id!r} is already registered or names a gymnax/brax environment")
    REGISTRY[spec.id] = spec
    return spec


def make(name: str, max_episode_steps: int = 0, **kwargs):
    """The environment called ``name`` and its default params, optionally with a new time limit."""
    if name in REGISTRY:
        env = REGISTRY[name].make(**kwargs)
    elif name.startswith("brax:"):
        import brax.envs

        from envs.brax_adapter import BraxToGymnax

        brax_name = name.split(":", 1)[1]
        env = BraxToGymnax(brax.envs.get_environment(brax_name, **kwargs), name=brax_name)
    else:
        import gymnax

        env_id = name.split(":", 1)[1] if name.startswith("gymnax:") else name
        if env_id not in gymnax.registered_envs:
            raise ValueError(f"unknown environment {name!r}")
        env = gymnax.make(env_id, **kwargs)[0]
    params = env.default_params
    if max_episode_steps:
        params = params.replace(max_steps_in_episode=max_episode_steps)
    return env, params


__all__ = ["REGISTRY", "EnvSpec", "MountainCarContinuous", "make", "register"]
