"""The report's claims, one by one, against runs of its experiments: a table and one figure per report figure.

    python experiments/claims.py runs/report [more report dirs] --label "H200, full size" \
        --table experiments/claims.md --figures experiments/figures --suffix _h200

Each report dir holds run directories named as in ``experiments/run_all.py`` (they may be
spread over several dirs, e.g. one per machine call), each evaluated on Gymnasium
(``gymnasium_eval.csv``, from ``python -m ddpg_jax.evaluate``). For every claim the table
gives the effect size (a difference of the arms' means over seeds) with Welch's 95% t
interval (a percentile bootstrap undercovers at 4 seeds an arm; one-arm claims use the
summary's bootstrap CI), each arm's seed count and fraction of seeds solved on
Gymnasium, and a verdict:

* a claim that one arm does better: **confirmed** if the CI of the difference lies above 0,
  **refuted** if below, **inconclusive** if it contains 0;
* a claim that two arms behave alike (Fig. 12): **confirmed** if the CI lies within
  +-10% (``ALIKE_MARGIN``) of the reference arm's mean, **refuted** if it excludes 0, else inconclusive;
* Fig. 9 ("solves it, with rapid downs") and Fig. 11 ("not stable, not successful"): see
  :data:`CLAIMS`.

The figures have the report's axes: training episodes on x, the episode's return on y
(each seed's returns averaged over a window of 10 episodes, as the report's Fig. 10), a
mean and a 95% CI band over seeds per arm, the seed count in the legend.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import envs  # noqa: E402
from ddpg_jax import outputs  # noqa: E402

# The solve thresholds of the registry (Gymnasium's reward_threshold), never typed twice.
MOUNTAIN_CAR_SOLVED = envs.REGISTRY["MountainCarContinuous-v0"].solve_threshold
SWIMMER_SOLVED = envs.REGISTRY["Swimmer-v5"].solve_threshold
ALIKE_MARGIN = 0.1  # two arms are "alike" when the CI of their difference lies within +-10% of the reference's mean


def find_run(dirs: list[Path], name: str) -> Path | None:
    for d in dirs:
        if (d / name / "gymnasium_eval.csv").is_file():
            return d / name
    return None


def rows_of_arm(path: Path, **swept) -> pd.DataFrame:
    """The rows of a run's table (a CSV) in the combination with these swept values."""
    df = pd.read_csv(path)
    for field, value in swept.items():
        df = df[np.isclose(df[field], value)]
    return df


def arm_returns(run: Path, **swept) -> np.ndarray:
    """Each seed's mean Gymnasium return (final actor) in the combination with these swept values."""
    return rows_of_arm(run / "gymnasium_eval.csv", **swept).groupby("seed")["return"].mean().to_numpy()


def eval_curves(run: Path, **swept) -> np.ndarray:
    """``[seeds, evaluations]``: each seed's in-JAX evaluation return over training."""
    return rows_of_arm(run / "eval.csv", **swept).groupby(["seed", "step"])["return"].mean().unstack("step").to_numpy()


def difference_ci(a: np.ndarray, b: np.ndarray, level: float = 0.95):
    """``mean(a) - mean(b)`` and Welch's t interval for it (unequal variances, Welch-Satterthwaite df)."""
    from scipy import stats

    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    se = np.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1)) if se > 0 else 1.0
    half = stats.t.ppf(0.5 + level / 2, df) * se
    diff = a.mean() - b.mean()
    return diff, diff - half, diff + half


def better_verdict(low: float, high: float) -> str:
    return "confirmed" if low > 0 else "refuted" if high < 0 else "inconclusive"


def alike_verdict(low: float, high: float, reference: float) -> str:
    margin = ALIKE_MARGIN * abs(reference)
    if -margin <= low and high <= margin:
        return "confirmed"
    return "refuted" if low > 0 or high < 0 else "inconclusive"


def solved(returns: np.ndarray, threshold: float) -> str:
    return f"{int(np.sum(returns >= threshold))}/{len(returns)}"


def downs(curves: np.ndarray, threshold: float) -> tuple[int, int]:
    """(seeds that fell below the threshold after first reaching it, seeds that reached it)."""
    reached = fell = 0
    for c in curves:
        hit = np.flatnonzero(c >= threshold)
        if hit.size:
            reached += 1
            fell += bool(np.any(c[hit[0]:] < threshold))
    return fell, reached


def comparison_row(figure, claim, a, b, labels, threshold, alike=False):
    diff, low, high = difference_ci(a, b)
    verdict = alike_verdict(low, high, b.mean()) if alike else better_verdict(low, high)
    return {
        "figure": figure, "claim": claim,
        "result": f"{labels[0]} - {labels[1]}: {diff:+.1f} [{low:+.1f}, {high:+.1f}] (means {a.mean():.1f} and {b.mean():.1f})",
        "seeds": f"{len(a)} / {len(b)}", "solved": f"{solved(a, threshold)} / {solved(b, threshold)}", "verdict": verdict,
    }


CLAIMS = [
    ("Fig. 7", "OU noise learns MountainCar better than epsilon-random actions"),
    ("Fig. 8", "theta 0.25 gives better, more stable MountainCar learning than 0.10"),
    ("Table I / Fig. 9", "Table I solves MountainCar, with rapid downs late in training"),
    ("Fig. 10", "sigma 0.3 -> 0.9 with theta 0.25 -> 0.15 improves the Swimmer's trend"),
    ("Fig. 11", "over 1000 episodes (theta 0.15, sigma 0.9) the Swimmer stays unstable and unsuccessful"),
    ("Fig. 12", "LeakyReLU learns the Swimmer like ReLU"),
]


def claim_rows(dirs: list[Path]) -> list[dict]:
    mc, sw = MOUNTAIN_CAR_SOLVED, SWIMMER_SOLVED
    rows = []
    claims = dict(CLAIMS)

    def missing(figure):
        rows.append({"figure": figure, "claim": claims[figure], "result": "not run", "seeds": "", "solved": "", "verdict": "-"})

    ou, eps = find_run(dirs, "fig7_ou"), find_run(dirs, "fig7_epsilon")
    if ou and eps:
        rows.append(comparison_row("Fig. 7", claims["Fig. 7"], arm_returns(ou), arm_returns(eps), ("OU", "epsilon"), mc))
    else:
        missing("Fig. 7")

    theta = find_run(dirs, "fig8_theta")
    if theta:
        hi, lo = arm_returns(theta, ou_theta=0.25), arm_returns(theta, ou_theta=0.10)
        row = comparison_row("Fig. 8", claims["Fig. 8"], hi, lo, ("theta 0.25", "theta 0.10"), mc)
        fell_hi, reached_hi = downs(eval_curves(theta, ou_theta=0.25), mc)
        fell_lo, reached_lo = downs(eval_curves(theta, ou_theta=0.10), mc)
        row["result"] += f"; seeds falling back below {mc:g} after reaching it: {fell_hi}/{reached_hi} and {fell_lo}/{reached_lo}"
        rows.append(row)
    else:
        missing("Fig. 8")

    table1 = find_run(dirs, "table1_fig9")
    if table1:
        r = arm_returns(table1)
        mean, low, high = outputs.bootstrap_mean_ci(r)
        fell, reached = downs(eval_curves(table1), mc)
        share = np.sum(r >= mc) / len(r)
        verdict = "confirmed" if share >= 0.5 and fell > 0 else "refuted" if share < 0.5 else "inconclusive"
        rows.append({"figure": "Table I / Fig. 9", "claim": claims["Table I / Fig. 9"],
                     "result": f"final {mean:.1f} [{low:.1f}, {high:.1f}]; {fell} of the {reached} seeds that reached {mc:g} fell back below it",
                     "seeds": f"{len(r)}", "solved": solved(r, mc), "verdict": verdict})
    else:
        missing("Table I / Fig. 9")

    grid = find_run(dirs, "fig10_swimmer_theta_sigma")
    if grid:
        new, old = arm_returns(grid, ou_theta=0.15, ou_max_sigma=0.9), arm_returns(grid, ou_theta=0.25, ou_max_sigma=0.3)
        rows.append(comparison_row("Fig. 10", claims["Fig. 10"], new, old, ("theta 0.15 sigma 0.9", "theta 0.25 sigma 0.3"), sw))
    else:
        missing("Fig. 10")

    long = find_run(dirs, "fig11_swimmer")
    if long:
        r = arm_returns(long)
        mean, low, high = outputs.bootstrap_mean_ci(r)
        c = eval_curves(long)
        half = c.shape[1] // 2
        swing = np.nanmean(np.nanmax(c[:, half:], 1) - np.nanmin(c[:, half:], 1))
        verdict = "confirmed" if high < sw else "refuted" if low >= sw else "inconclusive"
        rows.append({"figure": "Fig. 11", "claim": claims["Fig. 11"],
                     "result": f"final {mean:.1f} [{low:.1f}, {high:.1f}] against Gymnasium's {sw:g}; each seed's in-JAX evaluations "
                               f"swing by {swing:.0f} on average over the second half",
                     "seeds": f"{len(r)}", "solved": solved(r, sw), "verdict": verdict})
    else:
        missing("Fig. 11")

    relu, leaky = find_run(dirs, "fig12_relu"), find_run(dirs, "fig12_leaky")
    if relu and leaky:
        rows.append(comparison_row("Fig. 12", claims["Fig. 12"], arm_returns(leaky), arm_returns(relu), ("LeakyReLU", "ReLU"), sw,
                                   alike=True))
    else:
        missing("Fig. 12")
    return rows


def episode_curves(run: Path, **swept) -> np.ndarray:
    """``[seeds, episodes]``: each seed's training-episode returns, by episode index (NaN past its last)."""
    df = rows_of_arm(run / "episodes.csv", **swept)
    df = df[df["env"] == 0] if "env" in df else df
    return df.pivot_table(index="seed", columns="episode", values="return").to_numpy()


FIGURES = {  # report figure -> (title, [(run, label, swept values)])
    "fig7": ("Fig. 7: MountainCar, OU noise against epsilon-random actions",
             [("fig7_ou", "OU", {}), ("fig7_epsilon", "epsilon-random", {})]),
    "fig8": ("Fig. 8: MountainCar, OU theta", [("fig8_theta", "theta 0.10", {"ou_theta": 0.10}),
                                              ("fig8_theta", "theta 0.25", {"ou_theta": 0.25})]),
    "fig9": ("Fig. 9: MountainCar, Table I", [("table1_fig9", "Table I", {})]),
    "fig10": ("Fig. 10: Swimmer, OU theta x sigma",
              [("fig10_swimmer_theta_sigma", f"theta {t} sigma {s}", {"ou_theta": t, "ou_max_sigma": s})
               for t in (0.15, 0.25) for s in (0.3, 0.6, 0.9)]),
    "fig11": ("Fig. 11: Swimmer, theta 0.15, sigma 0.9", [("fig11_swimmer", "theta 0.15 sigma 0.9", {})]),
    "fig12": ("Fig. 12: Swimmer, ReLU against LeakyReLU", [("fig12_relu", "ReLU", {}), ("fig12_leaky", "LeakyReLU", {})]),
}


def moving_average(curves: np.ndarray, window: int) -> np.ndarray:
    """Each row's trailing mean over ``window`` episodes (fewer at the start)."""
    cumsum = np.cumsum(curves, axis=1)
    counts = np.minimum(np.arange(1, curves.shape[1] + 1), window)
    shifted = np.concatenate([np.zeros((curves.shape[0], window)), cumsum], axis=1)[:, : curves.shape[1]]
    return (cumsum - shifted) / counts


def draw(dirs: list[Path], figure: str, path: Path, label: str, window: int = 10) -> Path | None:
    title, arms = FIGURES[figure]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    drawn = False
    for run_name, arm, swept in arms:
        run = find_run(dirs, run_name)
        if run is None:
            continue
        c = episode_curves(run, **swept)
        if c.shape[0] == 0:  # a run that swept other values (e.g. two of Fig. 10's six arms)
            continue
        keep = np.sum(~np.isnan(c), 0) == c.shape[0]  # episodes every seed reached
        c = moving_average(c[:, keep], window)
        mean, low, high = outputs.bootstrap_mean_ci(c)
        x = np.arange(c.shape[1])
        ax.plot(x, mean, label=f"{arm} ({c.shape[0]} seeds)")
        ax.fill_between(x, low, high, alpha=0.2)
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    ax.set_xlabel("episode")
    ax.set_ylabel(f"return (moving average over {window} episodes)")
    ax.set_title(f"{title}\n{label}: mean and 95% CI over seeds", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def markdown(rows: list[dict], label: str) -> str:
    lines = [f"Claims of the report against our runs ({label}):", "",
             "| figure | the report's claim | our result (95% CI over seeds; Gymnasium, final actors) | seeds | solved on Gymnasium | verdict |",
             "| --- | --- | --- | --- | --- | --- |"]
    lines += [f"| {r['figure']} | {r['claim']} | {r['result']} | {r['seeds']} | {r['solved']} | **{r['verdict']}** |" for r in rows]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dirs", nargs="+", type=Path, help="report directories holding the run directories")
    parser.add_argument("--label", required=True, help="what the runs are (device, size), written into the table and figures")
    parser.add_argument("--table", type=Path, help="write the markdown table here (default: print it)")
    parser.add_argument("--figures", type=Path, help="write one PNG per report figure here")
    parser.add_argument("--suffix", default="", help="appended to each figure's file name, e.g. _cpu_small")
    args = parser.parse_args(argv)
    missing = [d for d in args.dirs if not d.is_dir()]
    if missing:
        print(f"error: no such directory: {missing[0]}", file=sys.stderr)
        return 2
    rows = claim_rows(args.dirs)
    text = markdown(rows, args.label)
    if args.table:
        args.table.write_text(text)
    print(text)
    if args.figures:
        args.figures.mkdir(parents=True, exist_ok=True)
        for figure in FIGURES:
            path = draw(args.dirs, figure, args.figures / f"report_{figure}{args.suffix}.png", args.label)
            if path:
                print(f"wrote {path}")
    print(json.dumps({r["figure"]: r["verdict"] for r in rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
