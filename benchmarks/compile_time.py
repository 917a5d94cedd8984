"""How long a small trainer takes to compile, under XLA flags side by side, and whether a flag changes the results.

Each flag setting runs in its own process (XLA reads ``XLA_FLAGS`` once, at start-up), with no compile
cache, on the test suite's small MountainCar configuration: ``init`` and one ``chunk`` are lowered,
compiled and run, and the digest of their outputs says whether the flag changed any bit.

    python benchmarks/compile_time.py [--repeats 2] [--flag= --flag=--xla_backend_optimization_level=1 ...] [--suite-threefry]

(``--flag=`` is XLA's defaults; the ``=`` form lets a value start with ``--``. ``--suite-threefry`` lowers the CPU's
threefry unrolled in every process, as the test suite's processes do: ``tests/startup/sitecustomize.py``.)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import header, print_table  # noqa: E402

FLAGS = [
    "",
    "--xla_backend_optimization_level=1",
    "--xla_backend_optimization_level=0",
    "--xla_llvm_disable_expensive_passes=true",
    "--xla_cpu_enable_fast_min_max=false",
    "--xla_cpu_use_fusion_emitters=false",  # the test suite's (tests/conftest.py)
]


def measure() -> dict:
    """One process: the compile and run times of ``init`` and one ``chunk``, and a digest of their outputs."""
    import jax
    import numpy as np

    from ddpg_jax import Config, make_population, make_train, member_keys

    config = Config(total_steps=1_000, eval_every=500, hidden_sizes=(16, 16), batch_size=32, buffer_size=1_000,
                    learning_starts=64, max_episode_steps=100, eval_episodes=2)
    trainer, population = make_train(config), make_population(config, seeds=2)
    keys = member_keys(population.seeds)
    row = {}
    t = time.perf_counter()
    init = trainer.init.lower(keys, population.hparams).compile()
    row["init compile s"] = time.perf_counter() - t
    state = init(keys, population.hparams)
    t = time.perf_counter()
    chunk = trainer.chunk.lower(state, population.hparams).compile()
    row["chunk compile s"] = time.perf_counter() - t
    t = time.perf_counter()
    out = jax.block_until_ready(chunk(state, population.hparams))
    row["chunk run s"] = time.perf_counter() - t
    row["digest"] = hashlib.sha1(b"".join(np.asarray(x).tobytes() for x in jax.tree.leaves(out))).hexdigest()[:12]
    return row


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flag", action="append", dest="flags", help="an XLA_FLAGS setting to compare, once per row group (default: FLAGS)")
    parser.add_argument("--repeats", type=int, default=2, help="processes per setting")
    parser.add_argument("--suite-threefry", action="store_true", help="the CPU's threefry unrolled, as in the test suite")
    args = parser.parse_args(argv)
    args.flags = FLAGS if args.flags is None else args.flags
    if os.environ.get("COMPILE_TIME_CHILD"):
        print(json.dumps(measure()))
        return
    header("compile time of a small trainer (no compile cache; one process per row"
           + ("; threefry unrolled, as in the test suite)" if args.suite_threefry else ")"))
    rows = []
    for flags in args.flags:
        for _ in range(args.repeats):
            env = dict(os.environ, XLA_FLAGS=flags, JAX_ENABLE_COMPILATION_CACHE="0", COMPILE_TIME_CHILD="1")
            if args.suite_threefry:
                startup = Path(__file__).resolve().parents[1] / "tests" / "startup"
                env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(startup), os.environ.get("PYTHONPATH")]))
            done = subprocess.run([sys.executable, __file__], env=env, capture_output=True, text=True, check=True)
            rows.append({"XLA_FLAGS": flags or "(defaults)", **json.loads(done.stdout.strip().splitlines()[-1])})
    print_table(rows)


if __name__ == "__main__":
    main()
