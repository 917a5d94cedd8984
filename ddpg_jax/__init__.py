"""ddpg-jax: a pure-JAX, end-to-end compiled DDPG trainer for populations of agents.

The public names load on first use (PEP 562), so ``python -m ddpg_jax.run --distributed``
can join a cluster before any module that touches a JAX backend is imported.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "Config": "ddpg_jax.config", "ConfigError": "ddpg_jax.config", "HParams": "ddpg_jax.config",
    "PBT": "ddpg_jax.pbt", "Perturb": "ddpg_jax.pbt", "Resample": "ddpg_jax.pbt", "Schedule": "ddpg_jax.pbt",
    "Population": "ddpg_jax.population", "make_population": "ddpg_jax.population",
    "Trainer": "ddpg_jax.train", "make_train": "ddpg_jax.train", "member_keys": "ddpg_jax.train",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value  # once loaded, an ordinary attribute
        return value
    raise AttributeError(f"module 'ddpg_jax' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_EXPORTS])
