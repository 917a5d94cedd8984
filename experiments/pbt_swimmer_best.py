"""PBT from the project's tuned Swimmer recipe: does it raise swimmer_best's final actors?

``swimmer_best.py``'s 16 seeds swim (their final actors on Gymnasium Swimmer-v5 are in
experiments/README.md). Here the same 16 members, the same 1M
steps each, start from those settings and PBT explores the Gaussian noise's sigma, both
learning rates and tau every 100,000 steps (every second evaluation, with the mean of the
last two as fitness, since one 3-episode evaluation is noisy): the bottom quarter copies
the top quarter, replay buffer included, and perturbs each value by x0.8 or x1.2.

gamma stays at 0.999: experiments/README.md shows 0.9999 makes the single critic
overestimate about twentyfold, and PBT's short-horizon fitness would not see that coming.

    python -m ddpg_jax.run experiments/pbt_swimmer_best.py
    python -m ddpg_jax.evaluate runs/pbt_swimmer_best --episodes 10     # against swimmer_best's (experiments/README.md)
"""

import runpy
from pathlib import Path

from ddpg_jax import PBT, Perturb

config = runpy.run_path(str(Path(__file__).with_name("swimmer_best.py")))["config"]
seeds = 16
name = "pbt_swimmer_best"
pbt = PBT(interval=100_000, fraction=0.25, fitness_window=2, copy_buffer=True, seed=0, explore={
    "gaussian_sigma": Perturb(0.02, 0.5),
    "actor_lr": Perturb(1e-5, 1e-2),
    "critic_lr": Perturb(1e-5, 1e-2),
    "tau": Perturb(1e-3, 5e-2),
})
