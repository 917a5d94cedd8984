"""ddpg-jax: a pure-JAX, end-to-end compiled DDPG trainer for populations of agents."""

from ddpg_jax.config import Config, ConfigError, HParams
from ddpg_jax.pbt import PBT, Perturb, Resample, Schedule
from ddpg_jax.population import Population, make_population
from ddpg_jax.train import Trainer, make_train, member_keys

__version__ = "0.1.0"

__all__ = ["PBT", "Config", "ConfigError", "HParams", "Perturb", "Population", "Resample", "Schedule", "Trainer", "make_population",
           "make_train", "member_keys"]
