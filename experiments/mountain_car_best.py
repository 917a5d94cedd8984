"""MountainCarContinuous solved by nearly every seed within 50k steps.

    python -m ddpg_jax.run experiments/mountain_car_best.py
    python -m ddpg_jax.evaluate runs/mountain_car_best     # the published numbers: Gymnasium
"""

from ddpg_jax import Config

config = Config(env="MountainCarContinuous-v0", total_steps=50_000, eval_every=5_000, eval_episodes=3,
                hidden_sizes=(64, 64), ou_theta=0.15, ou_max_sigma=0.5, ou_min_sigma=0.5)
seeds = 64
name = "mountain_car_best"
