"""Importing this module registers the toy Point environment: the source a run records is this module."""

import envs
from point_env import POINT, register_gymnasium

envs.register(POINT)
register_gymnasium()
