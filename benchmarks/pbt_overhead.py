"""What population-based training costs: agent-steps/s of a run with PBT against the same run without it.

Both runs go through :func:`ddpg_jax.driver.run_population` (chunks, records, evaluations),
the same population and config; the PBT run exploits and explores after every ``--interval``
steps (by default every chunk: the most often it can), copying a quarter of the members,
replay buffers included. Each is run once to compile, then ``--repeats`` times in turns (the
order alternating between rounds); the table gives the medians of wall-clock agent-steps/s
(the first call's compile left out) and the median of each round's own ratio.

    python benchmarks/pbt_overhead.py --population 16 --total-steps 20000 --eval-every 2000
    python benchmarks/pbt_overhead.py --population 1024 --hidden 256,256     # a GPU
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import header, print_table  # noqa: E402

from ddpg_jax import PBT, Config, Perturb, Resample, make_population, make_train  # noqa: E402
from ddpg_jax.driver import run_population  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="MountainCarContinuous-v0")
    parser.add_argument("--population", type=int, default=16)
    parser.add_argument("--total-steps", type=int, default=20_000)
    parser.add_argument("--eval-every", type=int, default=2_000)
    parser.add_argument("--interval", type=int, help="PBT's interval in env steps (default: every chunk)")
    parser.add_argument("--hidden", default="256,256")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    config = Config(env=args.env, total_steps=args.total_steps, eval_every=args.eval_every, eval_episodes=1,
                    hidden_sizes=tuple(int(h) for h in args.hidden.split(",")))
    pbt = PBT(interval=args.interval or args.eval_every, fraction=0.25, explore={
        "ou_theta": Perturb(0.02, 1.0), "ou_max_sigma": Perturb(0.05, 1.5), "actor_lr": Resample(1e-5, 1e-3, log=True)})
    header(f"PBT overhead: {args.env}, population {args.population}, hidden {config.hidden_sizes}, "
           f"{args.total_steps} steps, chunks of {args.eval_every}, exploit every {pbt.interval}")
    population = make_population(config, seeds=args.population)
    trainer = make_train(config)
    runs = {"without PBT": None, "with PBT": pbt}
    rates = {name: [] for name in runs}
    copies = 0
    for round_ in range(args.repeats + 1):  # round 0 compiles
        # the order alternates between rounds, so that neither run always follows the other (caches, clocks)
        for name, block in (list(runs.items()) if round_ % 2 else list(runs.items())[::-1]):
            t = time.perf_counter()
            result = run_population(config, population, trainer=trainer, pbt=block)
            seconds = time.perf_counter() - t
            if round_:
                rates[name].append(population.size * config.total_steps / seconds)
            if block is not None:
                copies = int(result.pbt["step"].size)
        print(f"# round {round_}: {({k: v[-1] for k, v in rates.items() if v})}", flush=True)
    base = statistics.median(rates["without PBT"])
    # each round's own ratio too: the two runs of a round share the machine's state of the moment
    paired = statistics.median(w / wo for w, wo in zip(rates["with PBT"], rates["without PBT"]))
    rows = [{"run": name, "agent-steps/s (median)": statistics.median(r), "x without PBT": statistics.median(r) / base,
             "x without PBT, same round (median)": paired if name == "with PBT" else 1.0, "runs": len(r)}
            for name, r in rates.items()]
    print_table(rows)
    print(f"# {copies} copies per PBT run ({config.num_chunks - 1} exploit steps at most)")


if __name__ == "__main__":
    main()
