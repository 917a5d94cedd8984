"""MountainCar from a bad start, fixed and with population-based training, at the same steps.

The start: mountain_car_best.py's settings (64x64 networks, 50k steps, 16 seeds) with OU
noise too weak to find the goal, sigma 0.05 (max and min), where the report used 0.3.
``pbt_mountain_car_fixed.py`` holds that setting fixed: the baseline. This file is the
same population with PBT exploring the OU theta and both sigmas every 5,000 steps: the
bottom quarter copies the top quarter and perturbs theta (x0.8 or x1.2), or with
probability 0.3 redraws each sigma in [0.05, 1.5].

    python -m ddpg_jax.run experiments/pbt_mountain_car_fixed.py    # the fixed bad start
    python -m ddpg_jax.run experiments/pbt_mountain_car.py          # the same start, with PBT
    python -m ddpg_jax.evaluate RUN_DIR --episodes 10               # each on Gymnasium
"""

from ddpg_jax import PBT, Config, Perturb, Resample

config = Config(env="MountainCarContinuous-v0", total_steps=50_000, eval_every=5_000, eval_episodes=3,
                hidden_sizes=(64, 64), ou_max_sigma=0.05, ou_min_sigma=0.05)
seeds = 16
name = "pbt_mountain_car"
pbt = PBT(interval=5_000, fraction=0.25, fitness_window=1, copy_buffer=True, seed=0, explore={
    "ou_theta": Perturb(0.02, 1.0),
    "ou_max_sigma": Resample(0.05, 1.5, probability=0.3),
    "ou_min_sigma": Resample(0.05, 1.5, probability=0.3),
})
