"""The bad start of pbt_mountain_car.py held fixed: OU sigma 0.05 for 50k steps, 16 seeds (the baseline PBT is measured against)."""

from ddpg_jax import Config

config = Config(env="MountainCarContinuous-v0", total_steps=50_000, eval_every=5_000, eval_episodes=3,
                hidden_sizes=(64, 64), ou_max_sigma=0.05, ou_min_sigma=0.05)
seeds = 16
name = "pbt_mountain_car_fixed"
