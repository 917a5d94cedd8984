"""The algorithms the trainer knows, by the name a Config's ``algorithm`` gives.

Each is one module with ``make(config, spaces) -> Algorithm`` and, if it has fields of its
own, ``FIELDS`` (name -> :func:`ddpg_jax.fields.static` or :func:`~ddpg_jax.fields.sweepable`):
adding an algorithm is adding its module and one line to :data:`ALGORITHMS`. The config
takes every registered algorithm's ``FIELDS`` in (:func:`algorithm_fields`: ``Config``,
``HParams``, ``--help``), so TD3's ``policy_delay`` is declared in ``td3.py``, beside the
code that reads it. ``Config(algorithm=...)`` checks names against :data:`ALGORITHMS`, so a
name registered from your own code is accepted too (its fields, if any, must be ones the
config already has). The package imports no ``ddpg_jax.config`` (see
:mod:`ddpg_jax.algorithms.base`), so it sits below the config as ``envs`` does.

What a new algorithm provides (the contract, :class:`~ddpg_jax.algorithms.base.Algorithm`):

* ``init(key, hp)``: one agent's state, a NamedTuple (``AgentState``) of its networks'
  params, their optimiser states and anything else it carries;
* ``update(agent, batch, key, hp, step)``: one gradient step on one minibatch, returning the
  new state and an ``UpdateMetrics`` NamedTuple of scalars (the columns of ``losses.csv``,
  the summary and the logs); ``step``, the population's shared update count, is unbatched,
  so a schedule on it is a real branch; every hyperparameter, learning rates included, is
  read from ``hp``;
* ``act(actor_params, obs)``: the deterministic action, used to evaluate and to render;
* which state fields are what: ``trained`` (networks stepped by gradient),
  ``optimizer_states`` (each one's optimiser state), ``targets`` (target field -> the trained
  field it follows) and ``actor`` (the trained field ``act`` takes); the trainer, the memory
  plan, the divergence check, PBT and ``params/`` read these names and nothing else of the state;
* optionally ``explore`` (its own exploration in training; by default ``act`` plus the
  trainer's noise process) and ``finite`` (when an update counts as diverged; by default
  when any metric is not finite).

The networks, Adam at sweepable learning rates, their initialisation and Polyak averaging
are in :mod:`ddpg_jax.algorithms.common`; the networks themselves in :mod:`ddpg_jax.networks`.
:mod:`ddpg_jax.algorithms.sac` is an algorithm with a network, fields and exploration of its own,
all in its one file.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Callable

from ddpg_jax.algorithms import ddpg, sac, td3
from ddpg_jax.algorithms.base import Algorithm, Spaces

ALGORITHMS: dict[str, Callable[..., Algorithm]] = {
    "ddpg": ddpg.make,  # Lillicrap et al. (2016), as in the report
    "td3": td3.make,  # Fujimoto et al. (2018): twin critics, target smoothing, delayed actor
    "sac": sac.make,  # Haarnoja et al. (2018): twin critics, a tanh-Gaussian actor, a learned temperature
}


def algorithm_fields() -> list[tuple[str, type, dataclasses.Field]]:
    """Every registered algorithm's own config fields, ``(name, type, field)`` in registry order (what ``Config`` adds).

    An algorithm's fields are its module's ``FIELDS``; two algorithms may share a field only
    if they declare it alike."""
    fields: dict[str, tuple[str, dataclasses.Field]] = {}
    for name, make_algorithm in ALGORITHMS.items():
        for field_name, field in getattr(inspect.getmodule(make_algorithm), "FIELDS", {}).items():
            if field_name in fields and (fields[field_name][1].default, fields[field_name][1].metadata["sweepable"]) != (
                    field.default, field.metadata["sweepable"]):
                raise TypeError(f"algorithms {fields[field_name][0]!r} and {name!r} declare the field {field_name!r} differently")
            fields.setdefault(field_name, (name, field))
    return [(field_name, type(field.default), field) for field_name, (_, field) in fields.items()]


def make(config, spaces: Spaces) -> Algorithm:
    """The algorithm ``config.algorithm``, built for ``config`` (a :class:`ddpg_jax.config.Config`) and an environment's ``spaces``."""
    return ALGORITHMS[config.algorithm](config, spaces)


__all__ = ["ALGORITHMS", "Algorithm", "Spaces", "algorithm_fields", "make"]
