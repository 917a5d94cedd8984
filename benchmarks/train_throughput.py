"""Agent-steps/s of the whole trainer, and of the algorithm's update alone (the ceiling).

One agent-step is one environment step plus one update (DDPG's, or ``--algorithm td3``'s)
of the report's Table I networks (256x256, batch 128) for one agent. The ceiling runs the same vmapped update on
random minibatches drawn from a filled buffer, with no environment and no noise: no
trainer built on this update can beat it.

    python benchmarks/train_throughput.py [--env MountainCarContinuous-v0] [--populations 1,16,128,1024,4096]

``--compare-td3-phase`` times TD3's trainer two ways in one process, chunk by chunk
interleaved, medians: its delayed actor step on the shared update count (a real branch under
the population vmap, as ``ddpg_jax.algorithms.td3`` has it) and on each member's own count
(a select that computes the actor's step on every update, as it was), and checks that the
two end with the same numbers.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).parent))
from _common import header, print_table  # noqa: E402

from ddpg_jax import Config, algorithms, make_population, make_train, member_keys  # noqa: E402
from ddpg_jax import buffer as replay  # noqa: E402


def chunk_timer(config: Config, population: int):
    """``(time_one_chunk, compile_s)``: a warmed-up trainer and a function timing one more chunk of it."""
    time_one_chunk, _, compile_s = chunk_runner(config, population)
    return time_one_chunk, compile_s


def chunk_runner(config: Config, population: int):
    """``(time_one_chunk, current_state, compile_s)``: :func:`chunk_timer`'s, and the state its chunks have reached."""
    trainer = make_train(config)
    pop = make_population(config, seeds=population)
    box = [trainer.init(member_keys(pop.seeds), pop.hparams)]
    t = time.perf_counter()
    box[0], m = trainer.chunk(box[0], pop.hparams)  # compiles, then runs one chunk
    jax.block_until_ready(m)
    first = time.perf_counter() - t

    def time_one_chunk() -> float:
        t = time.perf_counter()
        box[0], m = trainer.chunk(box[0], pop.hparams)  # the chunk donates its state: carry the new one
        jax.block_until_ready(m)
        return time.perf_counter() - t

    per_chunk = time_one_chunk()
    return time_one_chunk, lambda: box[0], max(first - per_chunk, 0.0)


def trainer_rate(config: Config, population: int, chunks: int = 2) -> tuple[float, float]:
    """(agent-steps/s, compile seconds) of ``trainer.chunk`` for a population."""
    trainer = make_train(config)
    pop = make_population(config, seeds=population)
    state = trainer.init(member_keys(pop.seeds), pop.hparams)
    t = time.perf_counter()
    state, m = trainer.chunk(state, pop.hparams)  # compiles, then runs one chunk
    jax.block_until_ready(m)
    first = time.perf_counter() - t
    t = time.perf_counter()
    for _ in range(chunks):
        state, m = trainer.chunk(state, pop.hparams)
    jax.block_until_ready(m)
    per_chunk = (time.perf_counter() - t) / chunks
    return population * config.eval_every / per_chunk, max(first - per_chunk, 0.0)


def update_ceiling_program(config: Config, population: int, obs_dim: int, action_dim: int, steps: int):
    """``run(key)``: ``steps`` vmapped updates of ``config.algorithm`` on minibatches from a random full buffer."""
    trainer = make_train(config)
    pop = make_population(config, seeds=population)
    state = trainer.init(member_keys(pop.seeds), pop.hparams)
    agent = state.members.agent
    update = trainer.algorithm.update

    def fill(key):
        k = jax.random.split(key, 4)
        data = replay.Transition(
            obs=jax.random.normal(k[0], (config.buffer_size, obs_dim)),
            action=jax.random.uniform(k[1], (config.buffer_size, action_dim), minval=-1, maxval=1),
            reward=jax.random.normal(k[2], (config.buffer_size,)),
            next_obs=jax.random.normal(k[3], (config.buffer_size, obs_dim)),
            terminated=jnp.zeros((config.buffer_size,)),
        )
        return replay.BufferState(data, jnp.int32(0), jnp.int32(config.buffer_size))

    buffers = jax.jit(jax.vmap(fill))(jax.random.split(jax.random.key(0), population))

    @jax.jit
    def run_from(agent, buffers, key):
        def body(agent, xs):
            k, step = xs  # step: the shared update count, unbatched as the trainer gives it

            def one(agent, buf, hp, k):
                k_sample, k_update = jax.random.split(k)
                return update(agent, replay.sample(buf, k_sample, config.batch_size), k_update, hp, step)

            agent, metrics = jax.vmap(one)(agent, buffers, pop.hparams, jax.random.split(k, population))
            return agent, metrics.critic_loss.mean()

        return jax.lax.scan(body, agent, (jax.random.split(key, steps), jnp.arange(steps, dtype=jnp.int32)))

    return lambda key: run_from(agent, buffers, key)


def update_ceiling(config: Config, population: int, obs_dim: int, action_dim: int, steps: int) -> float:
    """Agent-updates/s of the vmapped update on minibatches from a random full buffer."""
    run = update_ceiling_program(config, population, obs_dim, action_dim, steps)
    jax.block_until_ready(run(jax.random.key(1)))
    t = time.perf_counter()
    jax.block_until_ready(run(jax.random.key(2)))
    return population * steps / (time.perf_counter() - t)


PER_MEMBER_PHASE = "td3-per-member-phase"


def td3_with_a_per_member_phase(config: Config, spaces: algorithms.Spaces) -> algorithms.Algorithm:
    """TD3 whose actor phase is each member's own update count: batched under the population vmap, its branch is a select."""
    td3 = algorithms.td3.make(config, spaces)

    def update(agent, batch, key, hp, step):
        del step
        return td3.update(agent, batch, key, hp, agent.updates)

    def finite(agent, metrics, step):
        del step
        return td3.finite(agent, metrics, agent.updates - 1)  # the agent after the update: its count includes it

    return td3._replace(update=update, finite=finite)


def compare_td3_phase(config: Config, populations: list[int], repeats: int) -> list[dict]:
    """Agent-steps/s of TD3's trainer with the actor phase per member (select) and shared (cond), interleaved chunk by chunk."""
    algorithms.ALGORITHMS[PER_MEMBER_PHASE] = td3_with_a_per_member_phase
    programs = {"per-member phase (select)": config.replace(algorithm=PER_MEMBER_PHASE), "shared step (cond)": config.replace(algorithm="td3")}
    rows = []
    for p in populations:
        runners = {name: chunk_runner(cfg, p) for name, cfg in programs.items()}
        times = {name: [] for name in programs}
        for _ in range(repeats):
            for name, (time_one_chunk, _, _) in runners.items():
                times[name].append(time_one_chunk())
        states = [jax.device_get(state().members) for _, state, _ in runners.values()]
        same = all(bool((a == b).all()) for a, b in zip(jax.tree.leaves(states[0]), jax.tree.leaves(states[1])))
        rates = {name: p * config.eval_every / statistics.median(t) for name, t in times.items()}
        rows.append({"population": p, **{f"{name} agent-steps/s": r for name, r in rates.items()},
                     "cond / select": rates["shared step (cond)"] / rates["per-member phase (select)"],
                     "chunks each": repeats, "same final state": same})
        print(f"# done population {p}", flush=True)
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="MountainCarContinuous-v0")
    parser.add_argument("--algorithm", default="ddpg", help="ddpg or td3")
    parser.add_argument("--populations", default="1,16,128")
    parser.add_argument("--chunk-steps", type=int, default=1000, help="env steps per timed chunk")
    parser.add_argument("--eval-episodes", type=int, default=1)
    parser.add_argument("--compare-td3-phase", action="store_true", help="time TD3's actor phase per member (select) against shared (cond)")
    parser.add_argument("--repeats", type=int, default=5, help="--compare-td3-phase: timed chunks of each program, interleaved")
    args = parser.parse_args(argv)
    config = Config(
        env=args.env, algorithm=args.algorithm, total_steps=args.chunk_steps * 4, eval_every=args.chunk_steps,
        eval_episodes=args.eval_episodes, learning_starts=0,
    )
    if args.compare_td3_phase:
        header(f"TD3 trainer agent-steps/s, actor phase per member vs shared, {args.env}, Table I networks {config.hidden_sizes}, batch {config.batch_size}")
        print_table(compare_td3_phase(config, [int(x) for x in args.populations.split(",")], args.repeats))
        print(f"# each chunk: {args.chunk_steps} env steps + 1 update per step + {args.eval_episodes} eval episode(s) per member; "
              f"medians of {args.repeats} chunks each, after one warm-up chunk")
        return
    header(f"trainer agent-steps/s, {args.algorithm}, {args.env}, Table I networks {config.hidden_sizes}, batch {config.batch_size}")
    trainer = make_train(config)
    obs_dim = trainer.env.observation_space(trainer.env_params).shape[0]
    action_dim = trainer.env.action_space(trainer.env_params).shape[0]
    rows = []
    for p in [int(x) for x in args.populations.split(",")]:
        rate, compile_s = trainer_rate(config, p)
        ceiling = update_ceiling(config, p, obs_dim, action_dim, steps=args.chunk_steps)
        rows.append({"population": p, "agent-steps/s": rate, "update ceiling /s": ceiling,
                     "ours/ceiling": rate / ceiling, "compile s": compile_s})
        print(f"# done population {p}", flush=True)
    print_table(rows)
    print(f"# each chunk: {args.chunk_steps} env steps + 1 update per step + {args.eval_episodes} eval episode(s) per member")


if __name__ == "__main__":
    main()
