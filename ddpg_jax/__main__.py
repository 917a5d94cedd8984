"""``python -m ddpg_jax`` is ``python -m ddpg_jax.run``."""

import sys

from ddpg_jax.run import main

sys.exit(main())
