"""Learning curves of several run directories on one plot (mean and 95% bootstrap CI over seeds).

For experiments whose arms differ in a static field (noise process, activation) and so
are separate runs:

    python experiments/compare.py RUN_A RUN_B [--labels A,B] --out figure.png [--title T] [--q]

Every combination of every run is one curve; the label is the run's label plus the
combination's swept values. ``--q`` adds a panel of the critic's mean Q on the sampled
minibatches (``losses.csv``), the place where DDPG's overestimation shows.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from ddpg_jax import outputs  # noqa: E402


def curves(run_dir: Path, q: bool = False):
    """(combination label, steps, [seeds, steps] values) per combination of a run.

    The values are each member's mean eval return per evaluation, or with ``q`` its
    critic's mean Q per chunk."""
    record = json.loads((run_dir / "config.json").read_text())
    if q:
        per_member = pd.read_csv(run_dir / "losses.csv").pivot_table(index="member", columns="step", values="q_mean")
    else:
        per_member = outputs.member_eval_curves(pd.read_csv(run_dir / "eval.csv"))
    if isinstance(record["members"], list):
        members = pd.DataFrame(record["members"]).set_index("member")
    else:  # a huge population's config.json gives the rule, not the table
        from ddpg_jax.run_spec import read_run_dir

        members = outputs.member_frame(read_run_dir(run_dir)[0].population()).set_index("member")
    swept = [c for c in members.columns if c not in ("combination", "seed")]
    out = []
    for _, group in members.groupby("combination"):
        combo = {name: group[name].iloc[0] for name in swept}
        block = per_member.loc[per_member.index.intersection(group.index)]
        out.append((outputs.combination_label(combo) if combo else "", block.columns.to_numpy(), block.to_numpy()))
    return out, record


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--labels", help="comma-separated, one per run (default: the run names)")
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--title", default="")
    parser.add_argument("--q", action="store_true", help="add a panel of the critic's mean Q (losses.csv)")
    args = parser.parse_args(argv)
    labels = args.labels.split(",") if args.labels else [r.name for r in args.runs]
    if len(labels) != len(args.runs):
        print("error: --labels needs one label per run", file=sys.stderr)
        return 2
    for run in args.runs:
        missing = [f for f in ("eval.csv", "config.json") + (("losses.csv",) if args.q else ()) if not (run / f).is_file()]
        if missing:
            print(f"error: {run} has no {missing[0]} (is it a finished run?)", file=sys.stderr)
            return 2
    fig, axes = plt.subplots(1, 2 if args.q else 1, figsize=(12 if args.q else 7, 4.5), squeeze=False)
    ax = axes[0, 0]
    threshold = None
    for run, label in zip(args.runs, labels):
        run_curves, record = curves(run)
        threshold = record.get("solve_threshold", threshold)
        q_curves = curves(run, q=True)[0] if args.q else [None] * len(run_curves)
        for (suffix, steps, rows), q_curve in zip(run_curves, q_curves):
            mean, lo, hi = outputs.bootstrap_mean_ci(rows)
            name = f"{label} {suffix}".strip() + f" (n={rows.shape[0]})"
            (line,) = ax.plot(steps, mean, label=name)
            ax.fill_between(steps, lo, hi, color=line.get_color(), alpha=0.2)
            if q_curve is not None:
                _, q_steps, q_rows = q_curve
                q_mean, q_lo, q_hi = outputs.bootstrap_mean_ci(q_rows)
                axes[0, 1].plot(q_steps, q_mean, color=line.get_color(), label=name)
                axes[0, 1].fill_between(q_steps, q_lo, q_hi, color=line.get_color(), alpha=0.2)
    if args.q:
        axes[0, 1].set_xlabel("environment steps per agent")
        axes[0, 1].set_ylabel("critic's mean Q on sampled minibatches")
        axes[0, 1].set_title("critic's Q (mean and 95% CI over seeds)")
        axes[0, 1].grid(alpha=0.3)
    if threshold is not None:
        ax.axhline(threshold, color="grey", ls="--", lw=1, label=f"solved ({threshold:g})")
    ax.set_xlabel("environment steps per agent")
    ax.set_ylabel("deterministic eval return")
    ax.set_title(args.title or " vs ".join(labels))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
