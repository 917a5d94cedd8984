"""Where one trainer step's time goes: each part alone, in a scan, at one population.

The trainer's step is: act (actor forward) + exploration noise, environment step,
buffer add, then the update (buffer sample + critic and actor gradients + Adam + Polyak).
Each part runs here alone, vmapped over the population inside a ``lax.scan`` of the same
length, and the table gives microseconds per scan iteration next to the whole trainer's.
The gap between the whole and the sum of the parts is loop and launch overhead and
what the parts lose by not being fused together.

    python benchmarks/step_breakdown.py [--env MountainCarContinuous-v0] [--population 1] [--steps 2000]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).parent))
from _common import header, print_table, timed  # noqa: E402
from env_throughput import jax_env_rate  # noqa: E402
from train_throughput import trainer_rate, update_ceiling  # noqa: E402

from ddpg_jax import Config, make_population, make_train, member_keys  # noqa: E402
from ddpg_jax import buffer as replay  # noqa: E402
from ddpg_jax.noise import make_noise  # noqa: E402


def scan_seconds_per_step(body, carry, steps: int) -> float:
    """Median seconds per iteration of ``lax.scan(body)`` over ``steps`` keys."""

    @jax.jit
    def run(carry, key):
        return jax.lax.scan(body, carry, jax.random.split(key, steps))

    return timed(run, carry, jax.random.key(0)) / steps


def breakdown(config: Config, population: int, steps: int) -> list[dict]:
    trainer = make_train(config)
    pop = make_population(config, seeds=population)
    state = trainer.init(member_keys(pop.seeds), pop.hparams)
    members, hp = state.members, pop.hparams
    env, env_params = trainer.env, trainer.env_params
    space = env.action_space(env_params)
    low, high = jnp.asarray(space.low, jnp.float32), jnp.asarray(space.high, jnp.float32)
    obs_dim, action_dim = members.obs.shape[-1], space.shape[0]
    noise = make_noise(config.noise, action_dim, int(env_params.max_steps_in_episode), config.num_envs)
    n = population * config.num_envs

    def act_and_noise(carry, key):
        noise_state = carry
        action = jax.vmap(jax.vmap(trainer.act, in_axes=(None, 0)))(getattr(members.agent, trainer.algorithm.actor), members.obs)
        keys = jax.random.split(key, n).reshape(population, config.num_envs)
        sample = jax.vmap(jax.vmap(noise.sample, in_axes=(0, 0, None, 0, None, None)), in_axes=(0, 0, 0, 0, None, None))
        noisy, noise_state = sample(noise_state, keys, hp, action, low, high)
        return noise_state, noisy.sum()

    def buffer_add(carry, key):
        buffers = carry
        t = replay.Transition(
            obs=jax.random.normal(key, (population, config.num_envs, obs_dim)),
            action=jnp.zeros((population, config.num_envs, action_dim)),
            reward=jnp.ones((population, config.num_envs)),
            next_obs=jnp.zeros((population, config.num_envs, obs_dim)),
            terminated=jnp.zeros((population, config.num_envs)),
        )
        return jax.vmap(replay.add)(buffers, t), None

    rows = []
    whole_rate, _ = trainer_rate(config, population)
    parts = {
        "act + noise": scan_seconds_per_step(act_and_noise, members.noise, steps) * 1e6,
        "env step": n / jax_env_rate(env, env_params, n, steps) * 1e6,
        "buffer add": scan_seconds_per_step(buffer_add, members.buffer, steps) * 1e6,
        "update (sample + grads + Adam + Polyak), the ceiling": population
        / update_ceiling(config, population, obs_dim, action_dim, steps) * 1e6 * config.updates_per_step,
    }
    for name, t in parts.items():
        rows.append({"part": name, "us per step": t})
    rows.append({"part": "sum of the parts", "us per step": sum(parts.values())})
    whole = population * config.num_envs / whole_rate * 1e6
    rows.append({"part": "whole trainer step", "us per step": whole})
    for r in rows:
        r["share of whole"] = r["us per step"] / whole
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="MountainCarContinuous-v0")
    parser.add_argument("--population", type=int, default=1)
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args(argv)
    config = Config(env=args.env, total_steps=args.steps * 4, eval_every=args.steps, eval_episodes=0, learning_starts=0)
    header(f"step breakdown, {args.env}, population {args.population}, Table I networks {config.hidden_sizes}")
    print_table(breakdown(config, args.population, args.steps))


if __name__ == "__main__":
    main()
