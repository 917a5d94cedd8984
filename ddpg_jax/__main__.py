"""``python -m ddpg_jax`` is ``python -m ddpg_jax.run``."""

from ddpg_jax.run import entry

entry()
