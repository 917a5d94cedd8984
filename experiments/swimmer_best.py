"""Swimmer-v5 that swims: DDPG with the discount the literature says Swimmer needs.

Swimmer rewards forward velocity over 1000 steps; with gamma 0.99 a policy sees about
100 steps ahead and settles on slow wriggling (returns of 30-140, the report's Fig. 11;
Spinning Up and Tianshou report about 140). rl-baselines3-zoo's TD3 reaches about 359
with gamma 0.9999, a 1M replay buffer, batch 256, Adam 1e-3 and Gaussian noise of 0.1.
This is DDPG (one critic, no target smoothing, no policy delay) with those settings,
sweeping the discount (0.99, 0.999, 0.9999) and the actor's learning rate over 8 seeds each.

On the CPU, with 64x64 networks and gamma 0.999, one lone seed reached 305 on Gymnasium
Swimmer-v5; over 8 seeds, two swam for a while (up to 341) and all ended near 0 as their
critics overestimated Q (best-evaluation actors: median 109, one seed 334). One seed with
gamma 0.9999 reached 30, its critic overestimating about twentyfold (experiments/README.md).
This config is the starting point of the sweep, not a solved Swimmer.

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
    gamma=0.999,  # the sweep below sets it; 0.999 swam on the CPU (experiments/README.md)
    eval_every=50_000,
    eval_episodes=3,
)
sweep = {"gamma": [0.99, 0.999, 0.9999], "actor_lr": [3e-4, 1e-3]}
seeds = 8
name = "swimmer_best"
