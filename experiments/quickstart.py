"""Quickstart: a small MountainCarContinuous population on a laptop CPU (a few minutes).

The report's Table I settings (OU mu 0.1, theta 0.25, sigma 0.3; gamma 0.99; tau 1e-2;
batch 128; replay 50000; Adam 1e-4 / 1e-3) with smaller 64x64 networks, 8 seeds at once.

    python -m ddpg_jax.run experiments/quickstart.py
"""

from ddpg_jax import Config

config = Config(
    env="MountainCarContinuous-v0",
    total_steps=20_000,
    eval_every=2_500,
    eval_episodes=3,
    hidden_sizes=(64, 64),
)
seeds = 8
