"""How much OU noise does MountainCar need? theta x sigma over 8 seeds at 50k steps.

The search behind ``mountain_car_best.py``: the report's Table I with 64x64 networks,
OU theta (0.15, 0.25) x constant sigma (0.3, 0.5, 0.8), mu 0.1.

    python -m ddpg_jax.run experiments/mountain_car_noise_sweep.py
"""

from ddpg_jax import Config

config = Config(env="MountainCarContinuous-v0", total_steps=50_000, eval_every=5_000, eval_episodes=3,
                hidden_sizes=(64, 64))
sweep = {"ou_theta": [0.15, 0.25], "ou_max_sigma": [0.3, 0.5, 0.8]}
tied = {"ou_min_sigma": "ou_max_sigma"}
seeds = 8
name = "mountain_car_noise_sweep"
