"""Write one member's final actor of a run as ``swimmer_actor.npz``, the trained gait of the parity tests.

    python tests/data/export_actor.py runs/swimmer_best --member 3

The file holds the flax parameters flattened with ``/`` and the network's settings
(``hidden_sizes``, ``activation``, ``layer_norm``), which ``tests/test_planar_chain.py``
rebuilds with :class:`ddpg_jax.networks.Actor`. About 20 KB for 64x64 networks.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np
from flax import traverse_util

from ddpg_jax.checkpoint import load_params


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--member", type=int, required=True)
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("swimmer_actor.npz"))
    args = parser.parse_args(argv)
    config = json.loads((args.run_dir / "config.json").read_text())["config"]
    if config["env"] != "Swimmer-v5":
        parser.error(f"{args.run_dir} trained {config['env']}, not Swimmer-v5")
    actor = jax.tree.map(lambda x: np.asarray(x[args.member], np.float32), load_params(args.run_dir)["actor"])
    flat = {"/".join(k): v for k, v in traverse_util.flatten_dict(actor).items()}
    np.savez_compressed(args.out, hidden_sizes=np.asarray(config["hidden_sizes"]), activation=np.asarray(config["activation"]),
                        layer_norm=np.asarray(config["layer_norm"]), **flat)
    print(f"{args.out}: member {args.member} of {args.run_dir} ({sum(v.size for v in flat.values())} parameters)")


if __name__ == "__main__":
    main()
