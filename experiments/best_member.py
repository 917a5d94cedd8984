"""The best member of each run, picked as a user would pick it, and its Gymnasium return.

A search (a grid sweep or a PBT run) is judged by the agent it hands over. Here that is the
member with the best in-JAX evaluation at the end of training (``eval.csv``, the mean over
its last evaluation's episodes): picking by the Gymnasium return itself would choose the
luckiest of many noisy estimates. Its Gymnasium return is then read from
``gymnasium_eval.csv`` (run ``python -m ddpg_jax.evaluate RUN`` first). Each group of runs
(independent runs of one method: other ``--base-seed``s) gets the mean of its runs' best
members with a 95% bootstrap CI over runs:

    python experiments/best_member.py --group grid RUN_A RUN_B --group PBT RUN_C RUN_D
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

from ddpg_jax import outputs
from ddpg_jax.evaluate import EVAL_FILE, in_jax_eval


def best_member(run_dir: Path) -> dict:
    """The member with the best final in-JAX evaluation, its values there and on Gymnasium."""
    final = in_jax_eval(run_dir, "final")
    if final is None:
        raise FileNotFoundError(f"{run_dir} has no in-JAX evaluations (eval.csv): not a finished run directory")
    member = int(final.idxmax())
    gymnasium_path = run_dir / EVAL_FILE.format(suffix="")
    if not gymnasium_path.is_file():
        raise FileNotFoundError(f"{gymnasium_path} not found: run `python -m ddpg_jax.evaluate {run_dir}` first")
    gymnasium = pd.read_csv(gymnasium_path).groupby("member")["return"].mean()
    if member not in gymnasium.index:
        raise ValueError(f"{gymnasium_path} has no rows of member {member} (evaluated with --member?)")
    return {"run": str(run_dir), "members": len(final), "best member": member, "in-JAX final eval": float(final[member]),
            "its Gymnasium return": float(gymnasium[member]), "population's Gymnasium median": float(gymnasium.median())}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--group", nargs="+", action="append", required=True, metavar=("NAME", "RUN_DIR"),
                        help="a method's name, then its run directories (repeatable)")
    args = parser.parse_args(argv)
    rows, summary = [], []
    try:
        for name, *runs in args.group:
            if not runs:
                raise ValueError(f"--group {name} names no run directory")
            group = [{"group": name, **best_member(Path(r))} for r in runs]
            rows += group
            mean, low, high = outputs.bootstrap_mean_ci([g["its Gymnasium return"] for g in group])
            summary.append({"group": name, "runs": len(group), "best members' Gymnasium mean": mean, "ci low": low, "ci high": high})
    except (FileNotFoundError, ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(pd.DataFrame(rows).to_string(index=False, float_format="%.1f"))
    print()
    print(pd.DataFrame(summary).to_string(index=False, float_format="%.1f"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
