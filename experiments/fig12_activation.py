"""Fig. 12: LeakyReLU against ReLU on the Swimmer, 200 episodes, theta 0.15, sigma 0.9.

The activation is static (it changes the network), so the two arms are two runs:

    python -m ddpg_jax.run experiments/fig12_activation.py --out runs/fig12_relu
    python -m ddpg_jax.run experiments/fig12_activation.py --set activation=leaky_relu --out runs/fig12_leaky
    python experiments/compare.py runs/fig12_relu runs/fig12_leaky --labels ReLU,LeakyReLU --out experiments/figures/fig12.png
"""

from ddpg_jax import Config

config = Config(env="Swimmer-v5", total_steps=200_000, eval_every=20_000, eval_episodes=3,
                ou_theta=0.15, ou_max_sigma=0.9, ou_min_sigma=0.9, activation="relu")
seeds = 16
name = "fig12_activation"
