"""Fig. 8: OU theta 0.10 against 0.25 on MountainCar (the report: 0.25 learns more stably).

    python -m ddpg_jax.run experiments/fig8_theta.py

The report ran 1000 episodes; 300k steps (at least 300 episodes) already separates the
two, with a CI over 16 seeds per arm, in one compile.
"""

from ddpg_jax import Config

config = Config(env="MountainCarContinuous-v0", total_steps=300_000, eval_every=10_000)
sweep = {"ou_theta": [0.10, 0.25]}
seeds = 16
name = "fig8_theta"
