"""ddpg-jax: a pure-JAX, end-to-end compiled DDPG trainer for populations of agents."""

from ddpg_jax.config import Config, ConfigError, HParams
from ddpg_jax.population import Population, make_population
from ddpg_jax.train import Trainer, make_train, member_keys

__version__ = "0.1.0"

__all__ = ["Config", "ConfigError", "HParams", "Population", "Trainer", "make_population", "make_train", "member_keys"]
