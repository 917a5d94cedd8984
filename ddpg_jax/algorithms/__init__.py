"""The algorithms the trainer knows, by the name a Config's ``algorithm`` gives.

Each is one module with ``make(config, spaces) -> Algorithm`` (see
:mod:`ddpg_jax.algorithms.base`); adding an algorithm is adding its module and one
line to :data:`ALGORITHMS`.
"""

from __future__ import annotations

from typing import Callable

from ddpg_jax.algorithms import ddpg, td3
from ddpg_jax.algorithms.base import Algorithm, Spaces

ALGORITHMS: dict[str, Callable[..., Algorithm]] = {
    "ddpg": ddpg.make,  # Lillicrap et al. (2016), as in the report
    "td3": td3.make,  # Fujimoto et al. (2018): twin critics, target smoothing, delayed actor
}


def make(config, spaces: Spaces) -> Algorithm:
    """The algorithm ``config.algorithm``, built for ``config`` and an environment's ``spaces``."""
    return ALGORITHMS[config.algorithm](config, spaces)


__all__ = ["ALGORITHMS", "Algorithm", "Spaces", "make"]
