"""Device memory per agent: the training state's bytes, by part, from its shapes.

    python benchmarks/memory.py [--envs MountainCarContinuous-v0] [--algorithm td3] [--device-gib 80]

Counts the arrays a member carries from chunk to chunk (replay buffer, the algorithm's
networks, its Adam states, noise and environment state) with ``jax.eval_shape``: no device
needed. The population that fits from the state alone is an upper bound; the scan's
temporaries (one minibatch's activations and gradients per member) and the per-chunk
episode log come on top. ``ddpg_jax.memory`` estimates those too (the last two
columns), as the command line does when it slices a population to fit its device
(``python -m ddpg_jax.run``, see ``--memory-limit``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).parent))
from _common import print_table  # noqa: E402

from ddpg_jax import Config, make_population, make_train, member_keys, memory  # noqa: E402
from ddpg_jax.memory import nbytes  # noqa: E402


def _size(n: int) -> str:
    return f"{n / 2**20:.2f} MiB" if n >= 2**20 else f"{n / 2**10:.1f} KiB"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="MountainCarContinuous-v0,Swimmer-v5")
    parser.add_argument("--algorithm", default="ddpg", help="ddpg or td3")
    parser.add_argument("--device-gib", type=float, default=80.0)
    args = parser.parse_args(argv)
    rows = []
    for env in args.envs.split(","):
        config = Config(env=env, algorithm=args.algorithm)
        trainer = make_train(config)
        pop = make_population(config, seeds=1)
        state = jax.eval_shape(trainer.init, member_keys(pop.seeds), pop.hparams).members
        networks = trainer.algorithm.networks
        params = nbytes([getattr(state.agent, name) for name in networks])
        parts = {
            "buffer": nbytes(state.buffer),
            f"params ({len(networks)} nets)": params,
            "Adam states": nbytes(state.agent) - params,
            "env + noise": nbytes((state.env_state, state.noise, state.obs)),
        }
        total = nbytes(state)
        log = config.chunk_iterations * config.num_envs * (4 + 4 + 1 + 1)  # the chunk's episode log
        estimate = memory.member_estimate(trainer)
        rows.append({"env": env, **{k: _size(v) for k, v in parts.items()},
                     "per member": f"{total / 2**20:.2f} MiB", "chunk log": f"{log / 2**10:.0f} KiB",
                     f"members in {args.device_gib:g} GiB (state only)": int(args.device_gib * 2**30 // (total + log)),
                     "with temporaries": _size(estimate.total),
                     f"members in {args.device_gib:g} GiB (with temporaries)": int(args.device_gib * 2**30 // estimate.total)})
    print(f"# {args.algorithm}, Table I config (buffer {Config().buffer_size}, hidden {Config().hidden_sizes}), float32")
    print_table(rows)


if __name__ == "__main__":
    main()
