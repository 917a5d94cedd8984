"""Swimmer-v5 physics throughput: the closed form, MJX, MuJoCo Warp and Gymnasium, side by side in one run.

Each JAX row is a jitted ``lax.scan`` of vectorised env steps (4 RK4 mj_steps each, with
gymnax's auto-reset) on random actions, at a batch of envs; the time per vectorised step
is what a trainer with one env per agent pays per step, whatever its population.
Gymnasium's ``Swimmer-v5`` (C MuJoCo, one env, a Python loop) is the reference: the
ratios say how many Gymnasium envs one call of ours is worth.

    python benchmarks/swimmer_physics.py --batches 1,16,256,4096 --steps 1000 --mjx-steps 50
    python benchmarks/swimmer_physics.py --batches 1,4096 --unroll true,false --mjx-batches 1,256
    python benchmarks/swimmer_physics.py --batches 1,4096 --unroll kernel,true --mjx-batches ''   # a GPU (kernel: physics="kernel")
    python benchmarks/swimmer_physics.py --batches 1,256,4096,16384 --unroll kernel --mjx-batches '' --warp-batches 1,256,4096,16384
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import header, print_table  # noqa: E402
from env_throughput import jax_env_rate  # noqa: E402

import envs  # noqa: E402


def gymnasium_swimmer_rate(steps: int) -> float:
    """Env steps/s of one ``gymnasium.make("Swimmer-v5")`` in a Python loop, random actions."""
    import gymnasium as gym

    env = gym.make("Swimmer-v5")
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, 2))
    for a in actions[:100]:  # warm up
        env.step(a)
    t = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - t)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batches", default="1,16,256,4096")
    parser.add_argument("--steps", type=int, default=1000, help="vectorised steps per timed scan (closed form)")
    parser.add_argument("--unroll", default="auto",
                        help="closed form: auto, true, false, kernel (one Pallas kernel; GPU), or a comma list of them")
    parser.add_argument("--mjx-batches", default="1,16,256", help="MJX rows (slow: keep them few); '' for none")
    parser.add_argument("--mjx-steps", type=int, default=50)
    parser.add_argument("--warp-batches", default="", help="MuJoCo Warp rows (physics='mjx_warp'; needs warp-lang); '' for none")
    parser.add_argument("--warp-steps", type=int, default=200)
    parser.add_argument("--gymnasium-steps", type=int, default=20_000)
    args = parser.parse_args(argv)
    header("Swimmer-v5 physics: env steps/s")
    gym_rate = gymnasium_swimmer_rate(args.gymnasium_steps)
    print(f"# Gymnasium Swimmer-v5, one env: {gym_rate:,.0f} env-steps/s", flush=True)
    rows = []

    def add(physics: str, unroll, batch: int, steps: int):
        if unroll == "kernel":  # the closed form as one Pallas kernel per env step
            physics, program = "kernel", {}
        else:
            program = {} if unroll is None else {"unroll": unroll}
        env, params = envs.make("Swimmer-v5", physics=physics, **program)
        t = time.perf_counter()
        rate = jax_env_rate(env, params, batch, steps)  # median of 3 after a compiling warm-up
        rows.append({
            "physics": physics, "unroll": "auto" if unroll is None else str(unroll), "batch": batch,
            "env-steps/s": rate, "us per vectorised step": 1e6 * batch / rate, "x Gymnasium (1 env)": rate / gym_rate,
            "total s (compile + 4 runs)": time.perf_counter() - t,
        })
        print(f"# {rows[-1]}", flush=True)

    unrolls = [{"auto": None, "true": True, "false": False, "kernel": "kernel"}[u] for u in args.unroll.split(",")]
    for batch in (int(b) for b in args.batches.split(",")):
        for unroll in unrolls:
            add("closed_form", unroll, batch, args.steps)
    for batch in (int(b) for b in args.mjx_batches.split(",") if b):
        add("mjx", None, batch, args.mjx_steps)
    for batch in (int(b) for b in args.warp_batches.split(",") if b):
        add("mjx_warp", None, batch, args.warp_steps)
    rows.append({"physics": "Gymnasium (C MuJoCo, Python loop)", "unroll": "-", "batch": 1, "env-steps/s": gym_rate,
                 "us per vectorised step": 1e6 / gym_rate, "x Gymnasium (1 env)": 1.0, "total s (compile + 4 runs)": 0.0})
    print_table(rows)


if __name__ == "__main__":
    main()
