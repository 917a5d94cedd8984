"""MountainCarContinuous solved by nearly every seed within 50k steps.

The report's Table I with two changes: 64x64 networks instead of 256x256, and OU sigma
0.5 instead of 0.3 (theta 0.25 and mu 0.1 kept). A sweep of theta (0.15, 0.25) x sigma
(0.3, 0.5, 0.8) over 8 seeds at these settings found 5 of 6 cells solving every seed; this
is one of the two best, run over 64 seeds.

    python -m ddpg_jax.run experiments/mountain_car_best.py
    python -m ddpg_jax.evaluate runs/mountain_car_best     # the published numbers: Gymnasium
"""

from ddpg_jax import Config

config = Config(env="MountainCarContinuous-v0", total_steps=50_000, eval_every=5_000, eval_episodes=3,
                hidden_sizes=(64, 64), ou_theta=0.25, ou_max_sigma=0.5, ou_min_sigma=0.5)
seeds = 64
name = "mountain_car_best"
