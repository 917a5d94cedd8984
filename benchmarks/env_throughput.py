"""Environment steps per second as the batch of environments grows.

Ours (MountainCarContinuous, the closed-form Swimmer) next to gymnax's MountainCar and Gymnasium's
Python MountainCarContinuous-v0 (a loop over environments, one step at a time).
``benchmarks/swimmer_physics.py`` compares the Swimmer's engines with Gymnasium's Swimmer.

    python benchmarks/env_throughput.py [--batches 1,16,256,4096,16384] [--steps 1000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import envs  # noqa: E402
from _common import header, print_table, timed  # noqa: E402


def env_rollout_program(env, params, batch: int, steps: int):
    """``rollout(key)``: a scan of ``steps`` vectorised steps of ``batch`` envs with random actions."""
    space = env.action_space(params)
    low, high = jnp.asarray(space.low), jnp.asarray(space.high)
    dim = space.shape[0]

    @jax.jit
    def rollout(key):
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, batch), params)

        def body(state, k):
            k_a, k_s = jax.random.split(k)
            action = jax.random.uniform(k_a, (batch, dim), minval=low, maxval=high)
            obs, state, reward, *_ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(jax.random.split(k_s, batch), state, action, params)
            return state, reward.sum()

        return jax.lax.scan(body, state, jax.random.split(key, steps))[1].sum()

    return rollout


def jax_env_rate(env, params, batch: int, steps: int) -> float:
    return batch * steps / timed(env_rollout_program(env, params, batch, steps), jax.random.key(0))


def gymnasium_rate(batch: int, steps: int) -> float:
    import gymnasium as gym

    envs_ = [gym.make("MountainCarContinuous-v0") for _ in range(min(batch, 64))]
    for i, e in enumerate(envs_):
        e.reset(seed=i)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, 1)).astype(np.float32)
    t = time.perf_counter()
    for a in actions:
        for e in envs_:
            _, _, term, trunc, _ = e.step(a)
            if term or trunc:
                e.reset()
    return len(envs_) * steps / (time.perf_counter() - t)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batches", default="1,16,256,4096,16384")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--swimmer-steps", type=int, default=100)
    parser.add_argument("--skip-swimmer", action="store_true")
    args = parser.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]
    header("environment steps/s")
    from gymnax.environments.classic_control.continuous_mountain_car import ContinuousMountainCar

    ours, ours_params = envs.make("MountainCarContinuous-v0")
    theirs = ContinuousMountainCar()
    swimmer = None if args.skip_swimmer else envs.make("Swimmer-v5")
    gym_rate = gymnasium_rate(64, max(200, args.steps // 5))
    rows = []
    for b in batches:
        row = {
            "envs": b,
            "ours MountainCar": jax_env_rate(ours, ours_params, b, args.steps),
            "gymnax MountainCar": jax_env_rate(theirs, theirs.default_params, b, args.steps),
            "Gymnasium (Python loop)": gym_rate,
        }
        if swimmer is not None:
            row["ours Swimmer (closed form)"] = jax_env_rate(*swimmer, b, args.swimmer_steps)
        rows.append(row)
        print(f"# done {b} envs", flush=True)
    print_table(rows)


if __name__ == "__main__":
    main()
