"""Fig. 11: Swimmer for 1000 episodes with theta 0.15 and sigma 0.9 (the report's final run).

    python -m ddpg_jax.run experiments/fig11_swimmer.py

1000 episodes of 1000 steps is 1M steps per agent; on a GPU use --resume to span
several commands if a command's time is limited.
"""

from ddpg_jax import Config

config = Config(env="Swimmer-v5", total_steps=1_000_000, eval_every=50_000, eval_episodes=3,
                ou_theta=0.15, ou_max_sigma=0.9, ou_min_sigma=0.9)
seeds = 16
name = "fig11_swimmer"
