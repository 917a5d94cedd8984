"""Fig. 10: Swimmer, OU theta x sigma over 100 episodes (the report: sigma 0.3 -> 0.9 and
theta 0.25 -> 0.15 improved the trend).

    python -m ddpg_jax.run experiments/fig10_swimmer_theta_sigma.py

Sigma is constant (min sigma tied to max sigma, as in Table I). 100 episodes of 1000 steps.
"""

from ddpg_jax import Config

config = Config(env="Swimmer-v5", total_steps=100_000, eval_every=10_000, eval_episodes=3)
sweep = {"ou_theta": [0.15, 0.25], "ou_max_sigma": [0.3, 0.6, 0.9]}
tied = {"ou_min_sigma": "ou_max_sigma"}
seeds = 16
name = "fig10_swimmer_theta_sigma"
