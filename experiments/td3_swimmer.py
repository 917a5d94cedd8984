"""Swimmer-v5 with TD3 (Fujimoto et al., 2018), as rl-baselines3-zoo trains it, at Table I's network size.

rl-zoo's TD3 reaches about 359 on Swimmer with gamma 0.9999, one update per environment
step, a 1M buffer, batch 256, Adam 1e-3, tau 0.005, Gaussian exploration of 0.1 and 10k
random steps first; TD3's twin critics are what let it use gamma 0.9999, at which DDPG's
single critic overestimates about twentyfold (experiments/swimmer_best.py, which settles
for gamma 0.999 and LayerNorm). The networks are Table I's 256x256 (rl-zoo: SB3's 400x300),
without LayerNorm. The target smoothing and the policy delay are TD3's own defaults
(noise 0.2 clipped at 0.5, one actor update per two critic updates).

Each agent collects its 1M environment steps from 16 Swimmers at once and takes 16 updates
per vectorised step: rl-zoo's one update per environment step, in a scan 62.5k steps long.

    python -m ddpg_jax.run experiments/td3_swimmer.py
    python -m ddpg_jax.evaluate runs/td3_swimmer          # Gymnasium Swimmer-v5, the number to publish
"""

from ddpg_jax import Config

config = Config(
    env="Swimmer-v5",
    algorithm="td3",
    total_steps=1_000_000,
    num_envs=16,
    updates_per_step=16,
    buffer_size=1_000_000,
    batch_size=256,
    learning_starts=10_000,
    random_steps=10_000,
    noise="gaussian",
    gaussian_sigma=0.1,
    actor_lr=1e-3,
    critic_lr=1e-3,
    tau=5e-3,
    gamma=0.9999,
    hidden_sizes=(256, 256),
    eval_every=50_000,
    eval_episodes=3,
)
seeds = 8
name = "td3_swimmer"
