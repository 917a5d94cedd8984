"""Where the time goes on the device: a ``jax.profiler`` trace of one program, summarised by op.

Traces a few executions of one of the programs the other benchmarks time, then reads the
trace's device events back and prints:

* the wall time per execution and the device's busy time within it (the union of kernel
  intervals): a busy fraction well below 1 means the device waits on launches, loop
  conditions or the host, not on arithmetic;
* kernels launched per execution and per scan iteration;
* time by kind (matmul, fusion, copy/memset, other) and the top kernels by total time.

Programs (``--program``):

* ``update``: the update ceiling (the vmapped update of ``config.algorithm`` on random minibatches, Table I networks);
* ``trainer``: one training chunk of the whole trainer (env, noise, buffer, update);
* ``physics``: the vmapped Swimmer step with random actions (``--env`` is ignored;
  ``--physics`` and ``--unroll`` pick the engine and its program).

    python benchmarks/op_profile.py --program update --population 1024 --steps 200
    python benchmarks/op_profile.py --program physics --population 256 --steps 50 --trace-dir /tmp/trace
    python benchmarks/op_profile.py --program physics --physics mjx --population 1 --steps 20

On a CPU the "kernels" are XLA's thunks on its worker threads; the numbers are for
checking the script, the reading is meant for a GPU.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import sys
import tempfile
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).parent))
from _common import header, print_table  # noqa: E402
from env_throughput import env_rollout_program  # noqa: E402
from train_throughput import update_ceiling_program  # noqa: E402

import envs  # noqa: E402
from ddpg_jax import Config, make_population, make_train, member_keys  # noqa: E402


def build_program(name: str, config: Config, population: int, steps: int, **env_kwargs):
    """A zero-argument function that runs the program once and blocks on its result."""
    if name == "update":
        env, params = envs.make(config.env)
        obs_dim = env.observation_space(params).shape[0]
        action_dim = env.action_space(params).shape[0]
        run = update_ceiling_program(config, population, obs_dim, action_dim, steps)
        keys = iter(jax.random.split(jax.random.key(0), 1000))
        return lambda: jax.block_until_ready(run(next(keys)))
    if name == "trainer":
        trainer = make_train(config)
        pop = make_population(config, seeds=population)
        box = [trainer.init(member_keys(pop.seeds), pop.hparams)]

        def run():  # the chunk donates its state, so each call carries the new one on
            box[0], metrics = trainer.chunk(box[0], pop.hparams)
            jax.block_until_ready(metrics)

        return run
    if name == "physics":
        env, params = envs.make("Swimmer-v5", **env_kwargs)
        rollout = env_rollout_program(env, params, population, steps)
        keys = iter(jax.random.split(jax.random.key(0), 1000))
        return lambda: jax.block_until_ready(rollout(next(keys)))
    raise ValueError(f"unknown program {name!r}")


def _kind(name: str) -> str:
    n = name.lower()
    if any(k in n for k in ("gemm", "cublas", "cutlass", "xmma", "matmul", "dot", "triton")):
        return "matmul"
    if any(k in n for k in ("memcpy", "memset", "copy")):
        return "copy/memset"
    if "fusion" in n:
        return "fusion"
    return "other"


def read_device_events(trace_dir: Path) -> list[dict]:
    """Complete ('X') events of the device's kernels from the newest perfetto trace under ``trace_dir``."""
    traces = sorted(trace_dir.rglob("perfetto_trace.json.gz"), key=lambda p: p.stat().st_mtime)
    if not traces:
        raise FileNotFoundError(f"no perfetto_trace.json.gz under {trace_dir}")
    data = json.load(gzip.open(traces[-1]))
    events = data["traceEvents"] if isinstance(data, dict) else data
    procs = {e["pid"]: e["args"]["name"] for e in events if e.get("ph") == "M" and e.get("name") == "process_name"}
    threads = {(e["pid"], e["tid"]): e["args"]["name"] for e in events if e.get("ph") == "M" and e.get("name") == "thread_name"}
    gpu = {pid for pid, n in procs.items() if "/device:GPU" in n}
    if gpu:  # kernels sit on the "Stream #..." lines; other lines of the device are annotations over them
        keep = {k for k, n in threads.items() if k[0] in gpu and n.startswith("Stream")}
    else:  # CPU: XLA's thunks on its worker threads
        keep = {k for k, n in threads.items() if n.startswith("tf_XLA")}
    return [e for e in events if e.get("ph") == "X" and (e["pid"], e["tid"]) in keep]


def summarise(events: list[dict], executions: int, steps: int, wall_s: float, top: int = 15):
    """(overview row, rows by kind, rows of the top kernels) from the device events."""
    intervals = sorted((e["ts"], e["ts"] + e["dur"]) for e in events)
    busy, end = 0.0, -1.0
    for a, b in intervals:  # union of the intervals, so overlapping streams are not counted twice
        if b > end:
            busy += b - max(a, end)
            end = b
    wall_us = wall_s * 1e6
    overview = {
        "executions": executions, "wall ms per execution": wall_us / 1e3 / executions,
        "device busy ms per execution": busy / 1e3 / executions, "busy fraction": busy / wall_us,
        "kernels per execution": len(events) / executions, "kernels per scan step": len(events) / executions / steps,
    }
    total = sum(e["dur"] for e in events) or 1.0
    by_kind, by_name = collections.defaultdict(lambda: [0, 0.0]), collections.defaultdict(lambda: [0, 0.0])
    for e in events:
        for table, key in ((by_kind, _kind(e["name"])), (by_name, e["name"])):
            table[key][0] += 1
            table[key][1] += e["dur"]
    kinds = [{"kind": k, "kernels per execution": c / executions, "ms per execution": t / 1e3 / executions, "share": t / total}
             for k, (c, t) in sorted(by_kind.items(), key=lambda kv: -kv[1][1])]
    tops = [{"kernel": (n[:60] + "...") if len(n) > 63 else n, "kind": _kind(n), "calls per execution": c / executions,
             "mean us": t / c, "share": t / total}
            for n, (c, t) in sorted(by_name.items(), key=lambda kv: -kv[1][1])[:top]]
    return overview, kinds, tops


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--program", choices=["update", "trainer", "physics"], required=True)
    parser.add_argument("--env", default="MountainCarContinuous-v0")
    parser.add_argument("--population", type=int, default=1024)
    parser.add_argument("--steps", type=int, default=200, help="scan iterations per execution")
    parser.add_argument("--executions", type=int, default=3, help="traced executions, after an untraced warm-up")
    parser.add_argument("--physics", choices=["auto", "closed_form", "kernel", "mjx"], default="closed_form",
                        help="physics program only (kernel: the closed form as one Pallas kernel per env step)")
    parser.add_argument("--unroll", choices=["auto", "true", "false"], default="auto", help="physics program, closed_form only")
    parser.add_argument("--trace-dir", help="keep the trace here (default: a temporary directory)")
    parser.add_argument("--top", type=int, default=15, help="rows of the top-kernels table")
    parser.add_argument("--json", help="also write the tables to this file")
    args = parser.parse_args(argv)
    env = "Swimmer-v5" if args.program == "physics" else args.env
    config = Config(env=env, total_steps=args.steps * 4, eval_every=args.steps, eval_episodes=0, learning_starts=0)
    what = f"{env} ({args.physics}, unroll {args.unroll})" if args.program == "physics" else env
    header(f"op profile: {args.program}, {what}, population {args.population}, {args.steps} scan steps per execution")
    env_kwargs = {}
    if args.program == "physics":
        env_kwargs["physics"] = args.physics
        if args.physics == "closed_form" and args.unroll != "auto":
            env_kwargs["unroll"] = args.unroll == "true"
    run = build_program(args.program, config, args.population, args.steps, **env_kwargs)
    run()  # compile and warm up outside the trace
    trace_dir = Path(args.trace_dir or tempfile.mkdtemp(prefix="ddpg_jax_trace_"))
    with jax.profiler.trace(str(trace_dir), create_perfetto_trace=True):
        t = time.perf_counter()
        for _ in range(args.executions):
            run()
        wall = time.perf_counter() - t
    overview, kinds, tops = summarise(read_device_events(trace_dir), args.executions, args.steps, wall, args.top)
    print_table([overview])
    print_table(kinds)
    print_table(tops)
    print(f"# trace: {trace_dir} (open perfetto_trace.json.gz in ui.perfetto.dev); wall time includes the profiler's own cost")
    if args.json:
        Path(args.json).write_text(json.dumps({"overview": overview, "kinds": kinds, "top": tops}, indent=1))


if __name__ == "__main__":
    main()
