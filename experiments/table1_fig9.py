"""Table I / Fig. 9: MountainCarContinuous with the report's best hyperparameters.

The report's Table I: actor lr 1e-4, critic lr 1e-3, two hidden layers of 256, Adam,
gamma 0.99, tau 1e-2, batch 128, replay 50000, OU mu 0.1, theta 0.25, sigma 0.3 (no
decay), decay period 100000. Fig. 9 trained it for 100 to 1000 episodes of up to 999
steps; here 300k environment steps (at least 300 episodes) over 64 seeds.

    python -m ddpg_jax.run experiments/table1_fig9.py
"""

from ddpg_jax import Config

config = Config(env="MountainCarContinuous-v0", total_steps=300_000, eval_every=10_000, eval_episodes=5)
seeds = 64
name = "table1_fig9"
