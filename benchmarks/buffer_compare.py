"""The replay buffer in the trainer's setting: ours against flashbax's.

The trainer adds one transition per environment per step and samples one minibatch of
128 per update, for every member of a vmapped population, inside ``lax.scan``. This
measures exactly that loop (add + sample, the sampled batch reduced so nothing is
optimised away) for ours, flashbax's item buffer (whole transitions, like ours) and
flashbax's flat buffer (single timesteps, sampled as (t, t+1) pairs).

    python benchmarks/buffer_compare.py [--populations 1,16,128] [--steps 1000]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import flashbax as fbx
import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).parent))
from _common import header, print_table, timed  # noqa: E402

from ddpg_jax import buffer as replay  # noqa: E402

OBS, ACT, CAPACITY, BATCH = 8, 2, 50_000, 128


def _transition(key):
    k = jax.random.split(key, 3)
    return replay.Transition(
        obs=jax.random.normal(k[0], (OBS,)), action=jax.random.normal(k[1], (ACT,)),
        reward=jax.random.normal(k[2], ()), next_obs=jax.random.normal(k[0], (OBS,)), terminated=jnp.float32(0.0),
    )


def ours(population: int, steps: int):
    def step(state, key):
        k_add, k_sample = jax.random.split(key)
        state = replay.add(state, jax.tree.map(lambda x: x[None], _transition(k_add)))
        return state, replay.sample(state, k_sample, BATCH).reward.sum()

    def run(keys):
        def member(key):
            state = replay.init(CAPACITY, OBS, ACT)
            return jax.lax.scan(step, state, jax.random.split(key, steps))[1].sum()

        return jax.vmap(member)(keys)

    return jax.jit(run)


def flashbax_item(population: int, steps: int):
    buf = fbx.make_item_buffer(max_length=CAPACITY, min_length=1, sample_batch_size=BATCH)

    def step(state, key):
        k_add, k_sample = jax.random.split(key)
        state = buf.add(state, _transition(k_add))
        return state, buf.sample(state, k_sample).experience.reward.sum()

    def run(keys):
        def member(key):
            state = buf.init(_transition(key))
            return jax.lax.scan(step, state, jax.random.split(key, steps))[1].sum()

        return jax.vmap(member)(keys)

    return jax.jit(run)


def flashbax_flat(population: int, steps: int):
    buf = fbx.make_flat_buffer(max_length=CAPACITY, min_length=2, sample_batch_size=BATCH, add_batch_size=1)

    def timestep(key):
        t = _transition(key)
        return {"obs": t.obs, "action": t.action, "reward": t.reward, "terminated": t.terminated}

    def step(state, key):
        k_add, k_sample = jax.random.split(key)
        state = buf.add(state, jax.tree.map(lambda x: x[None], timestep(k_add)))
        return state, buf.sample(state, k_sample).experience.first["reward"].sum()

    def run(keys):
        def member(key):
            state = buf.init(timestep(key))
            return jax.lax.scan(step, state, jax.random.split(key, steps))[1].sum()

        return jax.vmap(member)(keys)

    return jax.jit(run)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--populations", default="1,16,128")
    parser.add_argument("--steps", type=int, default=1000)
    args = parser.parse_args(argv)
    header(f"replay buffer add+sample steps/s per member (capacity {CAPACITY}, batch {BATCH}, obs {OBS}, action {ACT})")
    rows = []
    for p in [int(x) for x in args.populations.split(",")]:
        keys = jax.random.split(jax.random.key(0), p)
        row = {"population": p}
        for name, make in [("ours", ours), ("flashbax item", flashbax_item), ("flashbax flat", flashbax_flat)]:
            row[name] = p * args.steps / timed(make(p, args.steps), keys)
        row["ours / best flashbax"] = row["ours"] / max(row["flashbax item"], row["flashbax flat"])
        rows.append(row)
    print_table(rows)
    print("# agent-steps/s: one add of one transition and one sample of a minibatch per member per step")


if __name__ == "__main__":
    main()
