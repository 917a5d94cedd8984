"""MountainCar from the same bad start, with PBT ranking members by their training episodes instead of evaluations.

``pbt_mountain_car.py`` ranks members by a 3-episode in-JAX evaluation, which is noise around
zero until a member's deterministic actor reaches the goal: in 2 of its 5 runs a member
reached the goal while exploring, yet no evaluation saw it, and the copies followed the
noise (experiments/LOG.md). Here the fitness is the mean return of each member's training
episodes that ended since the last exploit step (``PBT(fitness="train")``): an episode that
reached the flag scores about +90 there, whatever the actor does without noise. Everything
else is ``pbt_mountain_car.py``'s.

    python -m ddpg_jax.run experiments/pbt_mountain_car_train_fitness.py --base-seed B
    python -m ddpg_jax.evaluate RUN_DIR --episodes 10
"""

import dataclasses
import runpy
from pathlib import Path

_base = runpy.run_path(str(Path(__file__).with_name("pbt_mountain_car.py")))
config, seeds = _base["config"], _base["seeds"]
name = "pbt_mountain_car_train_fitness"
pbt = dataclasses.replace(_base["pbt"], fitness="train")
