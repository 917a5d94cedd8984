"""Environments that speak the project's protocol (gymnax's ``Environment`` API).

Every environment known by name is one :class:`EnvSpec` in :data:`REGISTRY`: how to
build it, when it counts as solved, the Gymnasium environment it matches (for
``python -m ddpg_jax.evaluate``), and how to draw it (for ``python -m ddpg_jax.render``).
Adding an environment is adding one entry there, or ``envs.register(EnvSpec(...))`` from
your own code (a module, or a config file): a run records where its environment came from,
so that ``--resume``, evaluate and render in a new process register it again (:data:`SOURCES`).

An environment with several physics programs (the Swimmer: its closed form compiled by
XLA, the same as one GPU kernel, MuJoCo MJX, or MJX on MuJoCo Warp) lists them in ``EnvSpec.physics``;
``make(name, physics=...)`` picks one, and ``"auto"`` (the default) lets the environment
pick the fastest correct one for the device it runs on.

``make(name)`` returns ``(env, params)`` for a registered name, and also for

* ``gymnax:<id>``: any environment registered with gymnax;
* ``brax:<name>``: any Brax environment through :class:`envs.brax_adapter.BraxToGymnax`.
"""

from __future__ import annotations

import importlib
import runpy
import sys
from pathlib import Path
from typing import Any, Callable, NamedTuple

from envs import render
from envs.base import EnvWarning
from envs.mountain_car import MountainCarContinuous


class EnvSpec(NamedTuple):
    """One environment known by name, and everything the project needs to know of it."""

    id: str  # the name a Config's ``env`` gives
    make: Callable[..., Any]  # (**kwargs) -> a gymnax Environment; its default_params are used
    solve_threshold: float | None = None  # mean evaluation return that counts as solved (Gymnasium's reward_threshold)
    gymnasium_id: str | None = None  # the Gymnasium environment it matches step for step, for python -m ddpg_jax.evaluate
    render: Callable | None = None  # (env, states) -> RGB frames, for python -m ddpg_jax.render (see envs.render)
    fps: int = 30  # frames per second of a rendered episode (Gymnasium's render_fps)
    physics: tuple[str, ...] = ()  # the programs make(..., physics=) may pick besides "auto" (passed to make as physics=)


def _swimmer(**kwargs):
    from envs.swimmer import Swimmer  # MuJoCo model building is deferred until asked for

    return Swimmer(**kwargs)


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
        # physics: the closed form compiled by XLA, the same as one Pallas kernel per env step (GPUs), MJX, or MJX on MuJoCo Warp
        # (envs/swimmer.py says which to use; "auto" picks by device).
        EnvSpec("Swimmer-v5", _swimmer, solve_threshold=360.0, gymnasium_id="Swimmer-v5", render=render.swimmer, fps=25,
                physics=("closed_form", "kernel", "mjx", "mjx_warp")),
        EnvSpec("Pendulum-v1", _gymnax("Pendulum-v1"), gymnasium_id="Pendulum-v1"),
    )
}
"""The environments known by name: ``Config(env=...)`` takes these ids."""

RENAMED = {"mjx:Swimmer-v5": ("Swimmer-v5", "mjx"), "kernel:Swimmer-v5": ("Swimmer-v5", "kernel")}
"""Ids of earlier versions, now an id and a physics: ``old id -> (id, physics)`` (old run directories are read through it)."""


def renamed_message(name: str) -> str | None:
    """The one line that tells a user of an old id what to write now, or None."""
    if name not in RENAMED:
        return None
    new, physics = RENAMED[name]
    return f"env {name!r} is now env={new!r} with physics={physics!r}"


SOURCES: dict[str, dict] = {}
"""Where each environment registered with :func:`register` came from: ``{"module": name}`` or ``{"file": path}``.

A run's ``config.json`` keeps its environment's entry, so that a new process (``--resume``,
evaluate, render) can register it again with :func:`load_source` before it reads the config."""


def register(spec: EnvSpec) -> EnvSpec:
    """Make ``spec.id`` a name that ``make``, ``Config(env=...)``, evaluate and render know.

    Where the call comes from is kept in :data:`SOURCES`: the module that calls it, or the
    file that does when it is run by path (a config file, a script). Registering an id
    again from the same source replaces the entry (a module reloaded, a config file read
    twice); from anywhere else, or a built-in id, is an error."""
    source = _caller()
    if spec.id in REGISTRY and source is not None and SOURCES.get(spec.id) == source:
        REGISTRY[spec.id] = spec
        return spec
    if spec.id in REGISTRY or spec.id in RENAMED or spec.id.startswith(("gymnax:", "brax:")):
        raise ValueError(f"environment {spec.id!r} is already registered or names a gymnax/brax environment")
    REGISTRY[spec.id] = spec
    if source is not None:
        SOURCES[spec.id] = source
    return spec


def _caller() -> dict | None:
    """The source of :func:`register`'s caller: an importable module by name, else the file it runs from (None: neither)."""
    caller = sys._getframe(2).f_globals
    name, file = caller.get("__name__"), caller.get("__file__")
    if name and not name.startswith("__") and getattr(sys.modules.get(name), "__spec__", None) is not None:
        return {"module": name}
    return {"file": str(Path(file).resolve())} if file else None


def describe_source(source: dict) -> str:
    return f"module {source['module']!r}" if "module" in source else f"file {source['file']!r}"


def load_source(env_id: str, source: dict) -> None:
    """Register ``env_id`` in this process by importing the module, or running the file, that registered it; ValueError if it cannot."""
    if env_id in REGISTRY:
        return
    try:
        if "module" in source:
            importlib.import_module(source["module"])
        else:
            runpy.run_path(source["file"], run_name="__ddpg_jax_config__")
    except Exception as e:
        raise ValueError(f"environment {env_id!r} was registered by {describe_source(source)}, which cannot be loaded here "
                         f"({type(e).__name__}: {e})") from None
    if env_id not in REGISTRY:
        raise ValueError(f"environment {env_id!r} was registered by {describe_source(source)}, which no longer registers it")


def physics_error(name: str, physics: str) -> str | None:
    """Why environment ``name`` cannot run ``physics``, or None if it can (``auto`` always can)."""
    if physics == "auto":
        return None
    choices = REGISTRY[name].physics if name in REGISTRY else ()
    if physics in choices:
        return None
    if not choices:
        return f"environment {name!r} has one physics program; physics must be 'auto', got {physics!r}"
    return f"environment {name!r} takes physics 'auto' or one of {', '.join(map(repr, choices))}, got {physics!r}"


def make(name: str, max_episode_steps: int = 0, physics: str = "auto", **kwargs):
    """The environment called ``name`` and its default params, optionally with a new time limit.

    ``physics`` picks among ``EnvSpec.physics`` (``"auto"``: the environment's own choice)."""
    if (message := renamed_message(name)) is not None:
        raise ValueError(message)
    if (message := physics_error(name, physics)) is not None:
        raise ValueError(message)
    if physics != "auto":
        kwargs["physics"] = physics
    if name in REGISTRY:
        env = REGISTRY[name].make(**kwargs)
    elif name.startswith("brax:"):
        from envs.base import without_optional_backend_noise
        from envs.brax_adapter import BraxToGymnax

        with without_optional_backend_noise():
            import brax.envs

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


def describe_physics(env) -> str | None:
    """One line naming the physics program ``env`` steps with, for environments that have several."""
    describe = getattr(env, "describe_physics", None)
    return describe() if callable(describe) else None


__all__ = ["REGISTRY", "RENAMED", "SOURCES", "EnvSpec", "EnvWarning", "MountainCarContinuous", "describe_physics", "make", "register"]
