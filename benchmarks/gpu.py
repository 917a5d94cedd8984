"""GPU throughput: our trainer, its ceilings, and rejax's TD3, on one card, in one table.

* ours: agent-steps/s of the whole trainer (one env step + one DDPG update of the
  report's Table I networks, 256x256, batch 128, per agent) and its compile time;
* update ceiling: the same vmapped DDPG update alone on random minibatches;
* physics ceiling (Swimmer): the vmapped MJX Swimmer step alone (``--part physics``: only
  that, with the time per vectorised step, to see where launches stop dominating);
* rejax: TD3 configured as DDPG (see ``benchmarks/rejax_td3.py``), in its own interpreter;
* swimmer_vs_mountaincar: the trainer on Swimmer-v5 and on MountainCar, population by
  population in one run (a Swimmer agent should cost what a MountainCar agent costs),
  with the Swimmer's update ceiling;
* td3: the same algorithm on both sides, our ``Config(algorithm="td3")`` against rejax's TD3
  as published (2 critics, policy delay 2, target noise 0.2 clipped at 0.5), at each of
  ``--rejax-hidden``'s widths, with rejax's settings (batch 128, buffer 50000, Adam 1e-3,
  Gaussian exploration 0.3) on our side.

    python benchmarks/gpu.py --part mountaincar --populations 1,16,128,1024,4096
    python benchmarks/gpu.py --part swimmer_vs_mountaincar --populations 1,1024,4096
    python benchmarks/gpu.py --part swimmer --populations 1,16,128,256
    python benchmarks/gpu.py --part physics --populations 1,16,256,1024 --chunk-steps 100
    python benchmarks/gpu.py --part rejax --populations 1,16,128,1024,4096 --rejax-site /tmp/rejax_site
    python benchmarks/gpu.py --part scaling --populations 4096     # devices x agent-steps/s
    python benchmarks/gpu.py --part td3 --populations 1,16,128,1024,4096 --rejax-site /tmp/rejax_site
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

# The rejax parts run rejax in a subprocess of its own. Importing gymnax (through envs) starts this process's
# GPU client, which by default reserves 75% of the card's memory and leaves rejax too little: out of memory at
# 256 agents on an 80 GB card. In those parts this process takes memory as it needs it instead.
REJAX_PARTS = ("rejax", "td3")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", choices=["mountaincar", "swimmer", "swimmer_vs_mountaincar", "physics", "rejax", "scaling", "td3"],
                        required=True)
    parser.add_argument("--populations", default="1,16,128,1024,4096")
    parser.add_argument("--chunk-steps", type=int, default=1000)
    parser.add_argument("--swimmer-physics", default="auto", help="swimmer_vs_mountaincar: the Swimmer's physics (auto, closed_form, kernel, mjx, mjx_warp)")
    parser.add_argument("--rejax-site", default="/tmp/rejax_site")
    parser.add_argument("--rejax-hidden", default="64,256")
    parser.add_argument("--buffer-size", type=int,
                        help="swimmer_vs_mountaincar: each agent's replay capacity, Config's by default (a smaller one fits more "
                        "agents on a card; a step costs the same)")
    parser.add_argument("--json", help="also write the rows to this file")
    return parser


if __name__ == "__main__" and build_parser().parse_args().part in REJAX_PARTS:  # read before jax starts
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import jax  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _common import header, print_table  # noqa: E402
from env_throughput import jax_env_rate  # noqa: E402
from train_throughput import chunk_timer, trainer_rate, update_ceiling, update_ceiling_program  # noqa: E402

import envs  # noqa: E402
from ddpg_jax import Config  # noqa: E402


def ours_rows(env_name: str, populations, chunk_steps: int, physics: bool, **fields):
    config = Config(env=env_name, total_steps=chunk_steps * 4, eval_every=chunk_steps, eval_episodes=0, learning_starts=0, **fields)
    env, params = envs.make(env_name)
    obs_dim = env.observation_space(params).shape[0]
    action_dim = env.action_space(params).shape[0]
    rows = []
    for p in populations:
        rate, compile_s = trainer_rate(config, p)
        ceiling = update_ceiling(config, p, obs_dim, action_dim, steps=min(chunk_steps, 500))
        row = {"env": env_name.split("-")[0], "population": p, "ours agent-steps/s": rate, "update ceiling": ceiling}
        if physics:
            row["physics ceiling"] = jax_env_rate(env, params, p, 200)
            row["ours / lower ceiling"] = rate / min(ceiling, row["physics ceiling"])
        else:
            row["ours / ceiling"] = rate / ceiling
        row["compile s"] = compile_s
        rows.append(row)
        print(f"# {env_name} population {p}: {row}", flush=True)
    return rows


def swimmer_vs_mountaincar_rows(populations, chunk_steps: int, rounds: int = 3, physics: str = "auto", buffer_size: int | None = None):
    """Per population: the trainer's agent-steps/s on both envs, and the Swimmer's update ceiling.

    The three programs are built and warmed up first, then timed in turns (``rounds``
    times each, medians kept), so that a machine whose load drifts shifts all three alike.
    """
    sized = {} if buffer_size is None else {"buffer_size": buffer_size}
    rows = []
    for p in populations:
        timers, compile_s = {}, {}
        swimmer = "Swimmer-v5"
        for env_name in ("MountainCarContinuous-v0", swimmer):
            config = Config(env=env_name, total_steps=chunk_steps * 4, eval_every=chunk_steps, eval_episodes=0, learning_starts=0,
                            physics=physics if env_name == swimmer else "auto", **sized)
            timers[env_name], compile_s[env_name] = chunk_timer(config, p)
        env, params = envs.make(swimmer, physics=physics)
        run = update_ceiling_program(config, p, env.observation_space(params).shape[0], env.action_space(params).shape[0],
                                     steps=min(chunk_steps, 500))
        keys = iter(jax.random.split(jax.random.key(1), 2 * rounds + 1))
        jax.block_until_ready(run(next(keys)))

        times = {name: [] for name in (*timers, "ceiling")}
        for _ in range(rounds):
            for name, timer in timers.items():
                times[name].append(timer())
            t = time.perf_counter()
            jax.block_until_ready(run(next(keys)))
            times["ceiling"].append(time.perf_counter() - t)
        median = {name: sorted(ts)[len(ts) // 2] for name, ts in times.items()}
        mc, sw = (p * chunk_steps / median[n] for n in timers)
        ceiling = p * min(chunk_steps, 500) / median["ceiling"]
        row = {"population": p, "MountainCar agent-steps/s": mc, "Swimmer agent-steps/s": sw, "Swimmer / MountainCar": sw / mc,
               "Swimmer update ceiling": ceiling, "Swimmer / ceiling": sw / ceiling,
               "compile s (MountainCar, Swimmer)": f"{compile_s['MountainCarContinuous-v0']:.1f}, {compile_s[swimmer]:.1f}"}
        rows.append(row)
        print(f"# population {p}: {row}", flush=True)
    return rows


def physics_rows(populations, steps: int):
    """The Swimmer alone (MJX, as in the earlier rows; benchmarks/swimmer_physics.py compares
    the engines): a scan of ``steps`` vectorised steps of random actions per batch size."""
    env, params = envs.make("Swimmer-v5", physics="mjx")
    rows = []
    for p in populations:
        rate = jax_env_rate(env, params, p, steps)  # median of 3 runs after a compiling warm-up
        rows.append({"env": "Swimmer", "batch": p, "env-steps/s": rate, "ms per vectorised step": 1e3 * p / rate,
                     "XLA_FLAGS": os.environ.get("XLA_FLAGS", "")})
        print(f"# {rows[-1]}", flush=True)
    return rows


def scaling_rows(populations, chunk_steps: int):
    """Agent-steps/s of the sharded trainer on 1, 2, 4, ... of the visible devices, same population."""
    import time

    from ddpg_jax import make_population, make_train, member_keys
    from ddpg_jax.sharding import make_mesh, pad_members, shard_trainer

    config = Config(total_steps=chunk_steps * 4, eval_every=chunk_steps, eval_episodes=0, learning_starts=0)
    trainer = make_train(config)
    counts = sorted({1, *[2**k for k in range(1, 8) if 2**k <= jax.device_count()], jax.device_count()})
    rows = []
    for p in populations:
        pop = make_population(config, seeds=p)
        base = None
        for n in counts:
            mesh = make_mesh(jax.devices()[:n])
            sharded = shard_trainer(trainer, mesh) if n > 1 else trainer
            size = -(-p // n) * n
            keys, hp = pad_members(member_keys(pop.seeds), size), pad_members(pop.hparams, size)
            state = sharded.init(keys, hp)
            state, m = sharded.chunk(state, hp)  # compile and warm up
            jax.block_until_ready(m)
            t = time.perf_counter()
            for _ in range(2):
                state, m = sharded.chunk(state, hp)
            jax.block_until_ready(m)
            rate = p * chunk_steps * 2 / (time.perf_counter() - t)
            base = base or rate
            rows.append({"population": p, "devices": n, "agent-steps/s": rate, "speed-up": rate / base,
                         "efficiency": rate / base / n})
            print(f"# {rows[-1]}", flush=True)
    return rows


def rejax_rows(populations, steps: int, site: str, hidden: str, td3: bool = False):
    env = dict(os.environ, PYTHONPATH=f"{site}:{os.environ.get('PYTHONPATH', '')}")
    cmd = [sys.executable, str(Path(__file__).parent / "rejax_td3.py"), "--populations", ",".join(map(str, populations)),
           "--steps", str(steps), "--hidden", hidden, *(["--td3"] if td3 else [])]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    rows = []
    for line in out.stdout.splitlines():
        if line.startswith("{"):
            rec = json.loads(line)
            if "population" in rec:
                rows.append({"rejax TD3 hidden": rec["hidden"], "population": rec["population"],
                             "critics": rec["num_critics"], "agent-steps/s": rec["agent_steps_per_s"], "compile s": rec["compile_s"]})
    if out.returncode:
        print(out.stderr[-3000:], file=sys.stderr)
    return rows


def td3_rows(populations, chunk_steps: int, site: str, hidden: str):
    """TD3 against TD3: rejax's (in its own interpreter, first, before this process touches the GPU), then ours."""
    theirs = {(r["rejax TD3 hidden"], r["population"]): r for r in rejax_rows(populations, chunk_steps * 2, site, hidden, td3=True)}
    rows = []
    for width in [int(h) for h in hidden.split(",")]:
        fields = dict(algorithm="td3", hidden_sizes=(width, width), noise="gaussian", gaussian_sigma=0.3, actor_lr=1e-3, critic_lr=1e-3)
        for ours in ours_rows("MountainCarContinuous-v0", populations, chunk_steps, physics=False, **fields):
            rejax = theirs.get((f"{width}x{width}", ours["population"]), {})
            rows.append({"TD3 hidden": f"{width}x{width}", "population": ours["population"],
                         "ours agent-steps/s": ours["ours agent-steps/s"], "rejax agent-steps/s": rejax.get("agent-steps/s", math.nan),
                         "ours / rejax": ours["ours agent-steps/s"] / rejax.get("agent-steps/s", math.nan),
                         "ours update ceiling": ours["update ceiling"], "ours compile s": ours["compile s"],
                         "rejax compile s": rejax.get("compile s", math.nan)})
    return rows


def main(argv=None):
    args = build_parser().parse_args(argv)
    pops = [int(x) for x in args.populations.split(",")]
    if args.part == "rejax":
        # Nothing here touches the GPU before rejax's subprocess has measured (REJAX_PARTS, above).
        rows = rejax_rows(pops, args.chunk_steps * 2, args.rejax_site, args.rejax_hidden)
        print_table(rows)
        if args.json:
            Path(args.json).write_text(json.dumps(rows, indent=1))
        return
    if args.part == "td3":  # rejax's subprocess first, then ours (REJAX_PARTS, above)
        rows = td3_rows(pops, args.chunk_steps, args.rejax_site, args.rejax_hidden)
    header(f"benchmarks/gpu.py --part {args.part}")
    if args.part == "td3":
        pass  # measured above
    elif args.part == "mountaincar":
        rows = ours_rows("MountainCarContinuous-v0", pops, args.chunk_steps, physics=False)
    elif args.part == "swimmer":
        rows = ours_rows("Swimmer-v5", pops, args.chunk_steps, physics=True)
    elif args.part == "swimmer_vs_mountaincar":
        rows = swimmer_vs_mountaincar_rows(pops, args.chunk_steps, physics=args.swimmer_physics, buffer_size=args.buffer_size)
        print(f"# Swimmer: {envs.describe_physics(envs.make('Swimmer-v5', physics=args.swimmer_physics)[0])}")
    elif args.part == "physics":
        rows = physics_rows(pops, args.chunk_steps)
    else:  # scaling: one row per device count; on one GPU, one row
        rows = scaling_rows(pops, args.chunk_steps)
    print_table(rows)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    print(f"# {jax.devices()[0].device_kind}")


if __name__ == "__main__":
    main()
