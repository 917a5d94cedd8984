"""One config's seeds pooled over several runs: per-seed Gymnasium returns, then the pooled median and mean.

A result over 32 seeds is often trained as several runs of the same config at different
``--base-seed`` (on one machine, one after the other). Each run directory holds its Gymnasium
evaluation (``python -m ddpg_jax.evaluate RUN --episodes 10 [--actor best]``); this reads them,
maps each member to its seed through ``config.json``, refuses a seed that appears twice or runs
of different configs, and prints one table: per run and pooled, the median, the mean with its
95% percentile-bootstrap CI over seeds, and how many seeds reach each threshold.

    python experiments/pool_seeds.py runs/swimmer_best_seeds16_23 runs/swimmer_best_seeds24_31 --actor final \\
        --earlier "seeds 0-15" 356.6,359.5,351.7,359.2,359.1,187.8,361.0,361.6,357.6,356.4,357.4,355.4,356.7,360.2,356.5,355.8 \\
        --thresholds 360,300

``--earlier LABEL VALUES`` adds per-seed values of runs whose directories are gone (from the
experiments log), in seed order.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ddpg_jax.outputs import bootstrap_mean_ci  # noqa: E402
from ddpg_jax.run_files import GYMNASIUM_EVAL_FILE, actor_suffix  # noqa: E402


def seed_returns(run_dir: Path, actor: str) -> tuple[pd.Series, dict]:
    """Each seed's mean Gymnasium return (index: seed) and the run's config."""
    spec = json.loads((run_dir / "config.json").read_text())
    path = run_dir / GYMNASIUM_EVAL_FILE.format(suffix=actor_suffix(actor))
    if not path.is_file():
        raise SystemExit(f"error: {path} is missing: run python -m ddpg_jax.evaluate {run_dir} --episodes 10 --actor {actor}")
    per_member = pd.read_csv(path).groupby("member")["return"].mean()
    seed_of = {m["member"]: m["seed"] for m in spec["members"]}
    return pd.Series({seed_of[m]: r for m, r in per_member.items()}).sort_index(), spec["config"]


def row(label: str, values: np.ndarray, thresholds: list[float]) -> dict:
    mean, low, high = bootstrap_mean_ci(values)
    out = {"runs": label, "seeds": len(values), "median": f"{np.median(values):.1f}", "mean [95% CI]": f"{mean:.1f} [{low:.1f}, {high:.1f}]"}
    for t in thresholds:
        out[f">= {t:g}"] = f"{int((values >= t).sum())} / {len(values)}"
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="run directories of one config, each evaluated on Gymnasium")
    parser.add_argument("--actor", choices=["final", "best"], default="final")
    parser.add_argument("--earlier", nargs=2, action="append", default=[], metavar=("LABEL", "VALUES"),
                        help="per-seed returns of an earlier run, comma-separated (repeatable)")
    parser.add_argument("--thresholds", default="360,300", help="count the seeds at or above each (comma-separated)")
    args = parser.parse_args(argv)
    thresholds = [float(t) for t in args.thresholds.split(",") if t]
    rows, pooled, configs, seen = [], [], [], {}
    for run in args.runs:
        returns, config = seed_returns(run, args.actor)
        configs.append(config)
        for seed in returns.index:
            if seed in seen:
                raise SystemExit(f"error: seed {seed} is in both {seen[seed]} and {run}")
            seen[seed] = run
        rows.append(row(f"{run.name} (seeds {returns.index.min()}-{returns.index.max()})", returns.to_numpy(), thresholds))
        pooled.append(returns.to_numpy())
    if any(c != configs[0] for c in configs[1:]):
        raise SystemExit("error: the runs differ in their config; pool runs of one config only")
    for label, values in args.earlier:
        earlier = np.array([float(v) for v in values.split(",")])
        rows.append(row(label, earlier, thresholds))
        pooled.append(earlier)
    if len(pooled) > 1:
        rows.append(row("pooled", np.concatenate(pooled), thresholds))
    table = pd.DataFrame(rows)
    print(f"{args.actor} actors, Gymnasium, mean of each seed's episodes\n")
    print("| " + " | ".join(table.columns) + " |\n|" + " --- |" * len(table.columns))
    for _, r in table.iterrows():
        print("| " + " | ".join(str(v) for v in r) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
