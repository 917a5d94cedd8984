"""MountainCarContinuous solved by nearly every seed within 50k steps.

The report's Table I (OU mu 0.1, theta 0.25, sigma 0.3; gamma 0.99; tau 1e-2; batch 128;
replay 50000; Adam 1e-4 / 1e-3) with one change: 64x64 networks instead of 256x256, for
50k steps. Found with ``mountain_car_noise_sweep.py`` (8 seeds per cell: 5 of 6 cells
solved every seed); this cell and sigma 0.5 were then each run over 64 seeds.

    python -m ddpg_jax.run experiments/mountain_car_best.py
    python -m ddpg_jax.evaluate runs/mountain_car_best     # the published numbers: Gymnasium
"""

from ddpg_jax import Config

config = Config(env="MountainCarContinuous-v0", total_steps=50_000, eval_every=5_000, eval_episodes=3,
                hidden_sizes=(64, 64))
seeds = 64
name = "mountain_car_best"
