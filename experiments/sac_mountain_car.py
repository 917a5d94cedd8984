"""SAC on MountainCarContinuous: does its own Gaussian explore well enough, white or pink?

SAC explores by sampling its tanh-Gaussian policy. With white noise (the default) that is an
independent draw per step, which does not build the momentum MountainCar needs; with
``noise="coloured"`` the Gaussian's unit noise is a pink sequence per episode (Eberhard et
al., 2023, "Pink Noise Is All You Need"). Here the pink arm, SB3's starting temperature 1.0,
64x64 networks and rates of 1e-3; the white arm is ``--set noise=ou`` (any kind but coloured).

    python -m ddpg_jax.run experiments/sac_mountain_car.py
    python -m ddpg_jax.run experiments/sac_mountain_car.py --set noise=ou --out runs/sac_mountain_car_white
"""

from ddpg_jax import Config

config = Config(env="MountainCarContinuous-v0", algorithm="sac", noise="coloured", total_steps=40_000, eval_every=5_000,
                hidden_sizes=(64, 64), batch_size=128, buffer_size=40_000, eval_episodes=2, learning_starts=1_000,
                actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3, tau=0.01, init_alpha=1.0)
seeds = 4
