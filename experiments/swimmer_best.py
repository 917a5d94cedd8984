"""Swimmer-v5 that swims: DDPG with gamma 0.999 and LayerNorm in actor and critic.

Swimmer rewards forward velocity over 1000 steps. With gamma 0.99 a policy sees about
100 steps ahead and settles on slow wriggling (the report's Fig. 11; DDPG reaches about
140 in Spinning Up and Tianshou). rl-baselines3-zoo's TD3 reaches about 359 with gamma
0.9999, a 1M buffer, batch 256, Adam 1e-3 and Gaussian noise of 0.1. This is DDPG (one
critic, no target smoothing, no policy delay) with those settings and two changes that
experiments/README.md shows to matter:

* gamma 0.999 (a horizon of the episode's length): at 0.9999 the single critic
  overestimates about twentyfold and the actor chases the error;
* LayerNorm between each hidden layer and its activation (as in OpenAI Baselines' DDPG),
  with 64x64 networks. Without it, 2 of 8 seeds found the gait and every seed lost it as
  the critic's Q grew; with it, the critic stays in scale and the gait holds.

Its results on Gymnasium Swimmer-v5, over how many seeds, on which device, are in
experiments/README.md.

Each agent collects its 1M environment steps from 16 Swimmers at once and takes 8
updates per vectorised step (500k updates in all), which keeps the scan 62.5k steps long.

    python -m ddpg_jax.run experiments/swimmer_best.py
    python -m ddpg_jax.evaluate runs/swimmer_best          # the published numbers: Gymnasium Swimmer-v5
"""

from ddpg_jax import Config

config = Config(
    env="Swimmer-v5",
    total_steps=1_000_000,
    num_envs=16,
    updates_per_step=8,
    buffer_size=500_000,
    batch_size=256,
    learning_starts=10_000,
    random_steps=10_000,
    noise="gaussian",
    gaussian_sigma=0.1,
    actor_lr=1e-3,
    critic_lr=1e-3,
    tau=5e-3,
    gamma=0.999,
    hidden_sizes=(64, 64),
    layer_norm=True,
    eval_every=50_000,
    eval_episodes=3,
)
seeds = 8
name = "swimmer_best"
