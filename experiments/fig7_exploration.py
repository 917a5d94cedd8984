"""Fig. 7: OU noise against epsilon-random exploration on MountainCar, 150 episodes.

The noise process is static (it picks code), so the two arms are two runs of this file:

    python -m ddpg_jax.run experiments/fig7_exploration.py --out runs/fig7_ou
    python -m ddpg_jax.run experiments/fig7_exploration.py --set noise=epsilon --out runs/fig7_epsilon
    python experiments/compare.py runs/fig7_ou runs/fig7_epsilon --labels OU,epsilon --out experiments/figures/fig7.png

150 episodes of up to 999 steps is at most 150k steps; everything else is Table I.
"""

from ddpg_jax import Config

config = Config(env="MountainCarContinuous-v0", total_steps=150_000, eval_every=10_000, noise="ou", epsilon=0.1)
seeds = 16
name = "fig7_exploration"
