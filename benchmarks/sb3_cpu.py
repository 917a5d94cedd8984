"""Stable-Baselines3 DDPG on MountainCarContinuous-v0 with the report's settings: steps/s on the CPU.

The usual PyTorch choice, for comparison with our trainer's CPU and GPU numbers. Needs
``pip install stable-baselines3 torch`` (not a dependency of this package).

    python benchmarks/sb3_cpu.py [--steps 5000] [--threads 2]
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time

import gymnasium as gym
import numpy as np


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3 import DDPG
    from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise

    torch.set_num_threads(args.threads)
    env = gym.make("MountainCarContinuous-v0")
    # Table I: OU mu 0.1, theta 0.25, sigma 0.3 (SB3's OU has dt; dt=1 gives the report's update).
    noise = OrnsteinUhlenbeckActionNoise(mean=np.array([0.1]), sigma=np.array([0.3]), theta=0.25, dt=1.0)
    model = DDPG(
        "MlpPolicy", env, learning_rate=1e-3, buffer_size=50_000, learning_starts=128, batch_size=128,
        tau=0.01, gamma=0.99, train_freq=1, gradient_steps=1, action_noise=noise,
        policy_kwargs=dict(net_arch=dict(pi=[256, 256], qf=[256, 256])), device="cpu", seed=0, verbose=0,
    )
    model.learn(total_timesteps=500)  # warm-up: allocations, the first updates
    t = time.perf_counter()
    model.learn(total_timesteps=args.steps, reset_num_timesteps=False)
    rate = args.steps / (time.perf_counter() - t)
    print(f"# {datetime.date.today()}  {platform.processor() or platform.machine()}  torch {torch.__version__} "
          f"({args.threads} threads)  stable-baselines3 {sb3.__version__}  python {platform.python_version()}")
    print("| library | env | networks | batch | steps/s (1 agent, CPU) |")
    print("| --- | --- | --- | --- | --- |")
    print(f"| Stable-Baselines3 DDPG | MountainCarContinuous-v0 | 256x256 | 128 | {rate:,.0f} |")


if __name__ == "__main__":
    main()
