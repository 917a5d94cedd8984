"""The best member of each run, picked as a user would pick it, and its Gymnasium return.

A search (a grid sweep or a PBT run) is judged by the agent it hands over. Here that is the
member with the best in-JAX evaluation at the end of training (``eval.csv``, the mean over
its last evaluation's episodes): picking by the Gymnasium return itself would choose the
luckiest of many noisy estimates. Its Gymnasium return is then read from
``gymnasium_eval.csv`` (run ``python -m ddpg_jax.evaluate RUN`` first). Each group of runs
(independent runs of one method: other ``--base-seed``s) gets the mean of its runs' best
members with a 95% bootstrap CI over runs; ``--plot`` draws every member's Gymnasium return,
each run's pick and each group's mean with its CI:

    python experiments/best_member.py --group grid RUN_A RUN_B --group PBT RUN_C RUN_D [--plot figure.png]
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
            "its Gymnasium return": float(gymnasium[member]), "population's Gymnasium median": float(gymnasium.median()),
            "best of any member": float(gymnasium.max()), "_returns": gymnasium.to_numpy()}


def plot(rows: list[dict], summary: list[dict], path: Path, title: str) -> Path:
    """One column per group, its runs side by side: every member's Gymnasium return (grey), each
    run's pick (the best by in-JAX evaluation, black), and the group's mean of picks with its 95% CI."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(3.4 + 1.6 * len(summary), 4.4))
    names = [g["group"] for g in summary]
    rng = np.random.default_rng(0)  # jitter only
    for x, name in enumerate(names):
        runs = [r for r in rows if r["group"] == name]
        for i, r in enumerate(runs):
            offset = (i - (len(runs) - 1) / 2) * 0.18
            returns = r["_returns"]
            ax.scatter(x + offset + rng.uniform(-0.05, 0.05, len(returns)), returns, s=9, color="0.65", zorder=1,
                       label="a member (Gymnasium mean)" if x == 0 and i == 0 else None)
            ax.scatter(x + offset, r["its Gymnasium return"], s=42, marker="D", color="black", zorder=3,
                       label="a run's pick (best in-JAX eval)" if x == 0 and i == 0 else None)
        g = summary[x]
        ax.errorbar(x + 0.42, g["best members' Gymnasium mean"], yerr=[[g["best members' Gymnasium mean"] - g["ci low"]],
                    [g["ci high"] - g["best members' Gymnasium mean"]]], fmt="o", color="tab:red", capsize=4, zorder=4,
                    label="mean of picks [95% bootstrap CI over runs]" if x == 0 else None)
    ax.set_xticks(range(len(names)), [f"{n}\n({summary[i]['runs']} run{'s' if summary[i]['runs'] > 1 else ''})" for i, n in enumerate(names)])
    ax.set_xlim(-0.6, len(names) - 0.2)
    ax.set_ylabel("Gymnasium return")
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--group", nargs="+", action="append", required=True, metavar=("NAME", "RUN_DIR"),
                        help="a method's name, then its run directories (repeatable)")
    parser.add_argument("--plot", type=Path, help="also draw the members, the picks and the groups' means to this image")
    parser.add_argument("--title", default="the best member of each run, on Gymnasium", help="the figure's title")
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
    print(pd.DataFrame(rows).drop(columns="_returns").to_string(index=False, float_format="%.1f"))
    print()
    print(pd.DataFrame(summary).to_string(index=False, float_format="%.1f"))
    if args.plot is not None:
        print(f"wrote {plot(rows, summary, args.plot, args.title)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
