"""Environments that speak the project's protocol (gymnax's ``Environment`` API).

``make(name)`` returns ``(env, params)``:

* ``MountainCarContinuous-v0``: :class:`envs.mountain_car.MountainCarContinuous`,
  Gymnasium's dynamics exactly (gymnax's copy has a wrong left wall);
* ``Swimmer-v5``: :class:`envs.swimmer.Swimmer`, Gymnasium's Swimmer-v5 on MuJoCo MJX;
* ``Pendulum-v1`` or ``gymnax:<id>``: any environment registered with gymnax;
* ``brax:<name>``: any Brax environment through :class:`envs.brax_adapter.BraxToGymnax`.
"""

from __future__ import annotations

from envs.mountain_car import MountainCarContinuous


def make(name: str, max_episode_steps: int = 0, **kwargs):
    """The environment called ``name`` and its default params, optionally with a new time limit."""
    if name == "MountainCarContinuous-v0":
        env = MountainCarContinuous(**kwargs)
    elif name == "Swimmer-v5":
        from envs.swimmer import Swimmer  # MJX model building is deferred until asked for

        env = Swimmer(**kwargs)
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
        env, params = gymnax.make(env_id, **kwargs)
        if max_episode_steps:
            params = params.replace(max_steps_in_episode=max_episode_steps)
        return env, params
    params = env.default_params
    if max_episode_steps:
        params = params.replace(max_steps_in_episode=max_episode_steps)
    return env, params


__all__ = ["MountainCarContinuous", "make"]
