"""A finished run's files (tables, summary, plots, params, timings), built from a :class:`~ddpg_jax.driver.RunResult`.

Layout of a run directory (``python -m ddpg_jax.run`` writes all of it; config.json and the
lock are :mod:`ddpg_jax.run_dir`'s, params/ and checkpoint.npz :mod:`ddpg_jax.checkpoint`'s)::

    config.json         the resolved config, sweep, seeds, member table, versions, device, command
    episodes.csv        one row per finished training episode
    eval.csv            one row per deterministic evaluation episode
    losses.csv          one row per member and chunk: the chunk's mean of each of the algorithm's metrics
    divergence.csv      one row per divergence (non-finite losses or parameters): member, step, and the step PBT
                        replaced it with a finite copy (replaced_at; empty: never)
    summary.csv/.md     one row per combination (the .md is what the terminal shows)
    learning_curves.png eval return and training return vs environment steps
    heatmap.png         only for two-dimensional sweeps
    hyperparameters.csv where hyperparameters change (a schedule, PBT): each member's values from each step they changed at
    pbt.csv             with PBT: every copy (step, member, parent, both fitnesses, each explored value before and after)
    pbt.png             with PBT: each explored field over training, one line per member
    pbt_schedule.json   with PBT: the best member's values along its lineage, for `schedule` in a plain run
    params/             final networks and best-evaluation actor of every member (orbax; see checkpoint.load_params)
    timings.json        wall-clock seconds of training, compile, checkpoints, progress (of the
                        last call; "run": summed over every call of a resumed run)
    checkpoint.npz      only while a run is unfinished: its resume point

:func:`write_finished_run` writes them and then drops the checkpoint; :func:`divergence_warning`
is the line that ends a run with diverged members.

Every table is *tidy*: one row per observation, with the member's ``member``,
``combination``, ``seed`` and swept values as columns, so that ``pandas.read_csv``
and a ``groupby`` answer most questions. ``*.parquet`` copies are written too when
``pyarrow`` is importable (it is not a dependency).

Statistics are over seeds: a member's *final eval* is the mean over its evaluation
episodes at the last evaluation; a combination's final eval is the mean over its
seeds with a 95% percentile-bootstrap CI (numpy, seeded, 10,000 resamples; one seed
gives the point). A member is *solved at the end* if the mean of its last evaluation
reaches the environment's solve threshold (its entry in :data:`envs.REGISTRY`), and *ever
solved* if one evaluation did; ``steps_to_solve`` is the first such evaluation's step, and
the summary gives its median over the seeds that ever solved. A member *diverged* once a
loss or a parameter became non-finite: its evaluations from then on are left out, and
the summary says over how many seeds each mean is.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import math
import platform
import re
import sys
import warnings
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import pandas as pd

import envs
from ddpg_jax import checkpoint
from ddpg_jax.population import Population

# The files this module writes, one name each. run_dir.RUN_PATHS gathers every writer's RUN_DIR_PATTERNS (what --force may delete).
TABLE_FILES = {"episodes": "episodes", "evaluations": "eval", "losses": "losses", "divergence": "divergence", "summary": "summary",
               "hyperparameters": "hyperparameters", "pbt": "pbt"}  # the last two where hyperparameters change (ddpg_jax.pbt)
TABLE_SUFFIXES = (".csv", ".parquet")  # every table as CSV, and as Parquet where pyarrow is importable
SUMMARY_MARKDOWN = "summary.md"
LEARNING_CURVES_FILE = "learning_curves.png"
HEATMAP_FILE = "heatmap.png"
TIMINGS_FILE = "timings.json"
PBT_FIGURE = "pbt.png"  # each explored field over training, one line per member
PBT_SCHEDULE = "pbt_schedule.json"  # the best member's hyperparameters over training: a plain run replays it
RUN_DIR_PATTERNS = (
    rf"({'|'.join(map(re.escape, TABLE_FILES.values()))})({'|'.join(map(re.escape, TABLE_SUFFIXES))})",
    *(re.escape(name) for name in (SUMMARY_MARKDOWN, LEARNING_CURVES_FILE, HEATMAP_FILE, TIMINGS_FILE, PBT_FIGURE, PBT_SCHEDULE)),
)

PACKAGES = ("jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "mujoco", "mujoco-mjx", "gymnax", "brax", "numpy", "ddpg-jax")
BOOTSTRAP_RESAMPLES = 10_000


def solve_threshold(env: str) -> float | None:
    """Mean evaluation return at which ``env`` counts as solved; None: unknown."""
    spec = envs.REGISTRY.get(env)
    return None if spec is None else spec.solve_threshold


# --------------------------------------------------------------------------- provenance
def environment_info() -> dict:
    """Versions, Python and devices: what a result depends on besides its config."""
    import jax

    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "packages": versions,
        "python": sys.version,
        "platform": platform.platform(),
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "processes": jax.process_count(),
    }


# --------------------------------------------------------------------------- tidy tables
def member_frame(population: Population) -> pd.DataFrame:
    """member, combination, seed and the swept values, one row per member (``Population.member_table``, as columns)."""
    combination = np.asarray(population.combination, np.int64)
    columns = {"member": np.arange(population.size, dtype=np.int64), "combination": combination,
               "seed": np.asarray(population.seeds, np.int64)}
    for name in population.swept:
        columns[name] = np.array([c[name] for c in population.combinations], np.float64)[combination]
    return pd.DataFrame(columns)


def _with_members(columns: Mapping[str, np.ndarray], population: Population, order: Sequence[str]) -> pd.DataFrame:
    df = pd.DataFrame(dict(columns))
    df = member_frame(population).merge(df, on="member", how="right", validate="one_to_many")
    return df.sort_values(list(order), kind="stable", ignore_index=True)


def episode_table(episodes: Mapping[str, np.ndarray], population: Population) -> pd.DataFrame:
    """One row per finished training episode; ``episode`` counts each member's episodes from 0."""
    df = _with_members(episodes, population, ["member", "step", "env"])
    df.insert(len(population.swept) + 3, "episode", df.groupby("member").cumcount())
    return df


def eval_table(evaluations: Mapping[str, np.ndarray], population: Population) -> pd.DataFrame:
    return _with_members(evaluations, population, ["member", "step", "eval_episode"])


def loss_table(losses: Mapping[str, np.ndarray], population: Population) -> pd.DataFrame:
    return _with_members(losses, population, ["member", "step"])


def divergence_table(divergence: Mapping[str, np.ndarray] | None, population: Population,
                     pbt_rows: Mapping[str, np.ndarray] | None = None) -> pd.DataFrame:
    """One row per divergence (none: no rows): the member, its first step with a non-finite loss or parameters, and
    ``replaced_at``, the step at which PBT replaced it with a copy of a finite member (empty: never). A member
    replaced may diverge again: another row."""
    from ddpg_jax import pbt as pbt_lib

    columns = dict(divergence) if divergence else {"member": np.zeros(0, np.int32), "step": np.zeros(0, np.int64)}
    columns["replaced_at"] = pbt_lib.replaced_at(columns, pbt_rows)
    return _with_members(columns, population, ["member", "step"])


def _divergences(divergence) -> pd.DataFrame:
    """A divergence table or its columns as member, step, replaced_at (NaN where never, or not recorded)."""
    if divergence is None or len(divergence["member"]) == 0:
        return pd.DataFrame({"member": np.zeros(0, np.int64), "step": np.zeros(0), "replaced_at": np.zeros(0)})
    replaced = divergence["replaced_at"] if "replaced_at" in divergence else np.full(len(divergence["member"]), np.nan)
    return pd.DataFrame({"member": np.asarray(divergence["member"], np.int64), "step": np.asarray(divergence["step"], np.float64),
                         "replaced_at": np.asarray(replaced, np.float64)})


def diverged_at_end(divergence) -> pd.Series:
    """Member -> the step of the divergence it ended training in (one PBT never replaced), from a divergence table or
    its columns (empty: none did)."""
    rows = _divergences(divergence)
    return rows[rows["replaced_at"].isna()].groupby("member")["step"].min()


def table_csv(run_dir: str | Path, table: str) -> Path:
    """Where a run directory keeps ``table`` (a key of :data:`TABLE_FILES`) as CSV."""
    return Path(run_dir) / (TABLE_FILES[table] + TABLE_SUFFIXES[0])


def write_text(path: str | Path, text: str) -> Path:
    """``path`` whole or not at all (a full disk leaves the old file, or none, never a part)."""
    return checkpoint.write_atomic(path, lambda f: f.write(text), mode="w")


def save_figure(fig, path: str | Path) -> Path:
    """A figure as PNG, whole or not at all."""
    return checkpoint.write_atomic(path, lambda f: fig.savefig(f, dpi=120, format="png"))


def write_table(df: pd.DataFrame, path_without_suffix: str | Path) -> list[Path]:
    """``.csv``, and ``.parquet`` when pyarrow is there."""
    base = Path(path_without_suffix)
    csv, parquet = TABLE_SUFFIXES
    paths = [base.with_suffix(csv)]
    checkpoint.write_atomic(paths[0], lambda f: df.to_csv(f, index=False), mode="w")
    if importlib.util.find_spec("pyarrow") is not None:
        paths.append(base.with_suffix(parquet))
        checkpoint.write_atomic(paths[1], lambda f: df.to_parquet(f, index=False))
    return paths


# --------------------------------------------------------------------------- statistics
def wilson_ci(successes: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a fraction ``successes / n`` (seeds that solved, say).

    Unlike the normal approximation it stays inside [0, 1] and is not empty at 0 or n
    successes: 0 of 16 gives [0, 0.19]. ``n == 0`` gives NaNs."""
    from scipy.stats import norm

    if n == 0:
        return float("nan"), float("nan")
    z = float(norm.ppf(0.5 + level / 2))
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    low = 0.0 if successes == 0 else max(0.0, centre - half)  # exactly 0 (and 1), not round-off beside it
    high = 1.0 if successes == n else min(1.0, centre + half)
    return float(low), float(high)


def bootstrap_mean_ci(values, n_resamples: int = BOOTSTRAP_RESAMPLES, level: float = 0.95, seed: int = 0):
    """Mean over axis 0 (seeds) and its percentile-bootstrap CI, resampling seeds with replacement.

    ``values`` is ``[seeds]`` or ``[seeds, T]`` (a curve per seed); NaNs are left out of
    every mean, so a seed without data at some point does not count there. Returns
    ``(mean, low, high)``, each a float or a ``[T]`` array. One seed (or one non-NaN
    value) gives ``low == high == mean``. Resamples are multinomial counts per seed, so
    each one costs a matrix product rather than a copy of the data.
    """
    v = np.asarray(values, np.float64)
    scalar = v.ndim == 1
    v = v.reshape(v.shape[0], -1)
    ok = ~np.isnan(v)
    filled = np.where(ok, v, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = filled.sum(0) / ok.sum(0)
        n = v.shape[0]
        if n <= 1:
            low, high = mean.copy(), mean.copy()
        else:
            counts = np.random.default_rng(seed).multinomial(n, np.full(n, 1.0 / n), size=n_resamples).astype(np.float64)
            means = (counts @ filled) / (counts @ ok)
            tail = 100 * (1 - level) / 2
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns stay NaN
                low, high = np.nanpercentile(means, [tail, 100 - tail], axis=0)
    if scalar:
        return float(mean[0]), float(low[0]), float(high[0])
    return mean, low, high


def member_eval_curves(eval_df: pd.DataFrame, divergence=None) -> pd.DataFrame:
    """Mean eval return per member (rows) and evaluation step (columns).

    With a ``divergence`` table, a diverged member's evaluations from its divergence
    step on are NaN, until PBT replaced it with a finite copy (``replaced_at``, whose own
    evaluation is still the diverged member's): whatever they measured is not a trained
    policy's return."""
    curves = eval_df.groupby(["member", "step"])["return"].mean().unstack("step").sort_index()
    steps = curves.columns.to_numpy(np.float64)
    for member, start, end in _divergences(divergence).itertuples(index=False):
        if member in curves.index:
            curves.loc[member, (steps >= start) & ~(steps > end)] = np.nan  # NaN end: to the last evaluation
    return curves


def steps_to_solve(curves: pd.DataFrame, threshold: float | None) -> pd.Series:
    """Per member: the step of its first evaluation whose mean return reaches ``threshold`` (NaN: never)."""
    if threshold is None:
        return pd.Series(np.nan, index=curves.index)
    reached = curves.to_numpy() >= threshold
    steps = curves.columns.to_numpy(np.float64)
    first = np.where(reached.any(1), steps[reached.argmax(1)], np.nan)
    return pd.Series(first, index=curves.index)


def metric_names(loss_df: pd.DataFrame, population: Population) -> list[str]:
    """The algorithm's metrics in a loss table: its columns after the member's and the step."""
    keys = {*member_frame(population).columns, "step"}
    return [c for c in loss_df.columns if c not in keys]


def summarise(eval_df: pd.DataFrame, loss_df: pd.DataFrame, population: Population, threshold: float | None,
              divergence=None) -> pd.DataFrame:
    """One row per combination: final eval mean and 95% CI over seeds, divergence, solve statistics, every metric's final mean.

    ``seeds`` counts the combination's seeds and ``seeds_in_mean`` those the mean and CI
    are over: seeds that diverged (see ``divergence``, a table of member and step) or
    have no finite last evaluation are left out, and counted in ``diverged`` (with the
    earliest step, ``diverged_from_step``). ``solved_at_end_fraction`` is the fraction
    of all seeds whose last evaluation reaches ``threshold``, ``ever_solved_fraction``
    of those that reached it at some evaluation before any divergence. Each of the
    algorithm's metrics (:func:`metric_names`) gives a ``final_<metric>`` column: its mean
    over the seeds that did not diverge, at the last chunk.
    """
    curves = member_eval_curves(eval_df, divergence)
    final = curves.iloc[:, -1]
    solve_steps = steps_to_solve(curves, threshold)
    diverged_at = diverged_at_end(divergence)
    last_losses = loss_df[loss_df["step"] == loss_df["step"].max()].set_index("member")
    members = member_frame(population).set_index("member")
    rows = []
    for c, combo in enumerate(population.combinations):
        ids = members.index[members["combination"] == c]
        finals = final.reindex(ids).to_numpy(np.float64)
        used = np.isfinite(finals)
        mean, low, high = bootstrap_mean_ci(finals[used]) if used.any() else (np.nan, np.nan, np.nan)
        diverged = diverged_at.reindex(ids).dropna()
        solved = solve_steps.loc[ids]
        row = {"combination": c, **combo, "seeds": len(ids), "seeds_in_mean": int(used.sum()), "diverged": len(diverged),
               "diverged_from_step": float(diverged.min()) if len(diverged) else np.nan,
               "final_eval_return": mean, "ci95_low": low, "ci95_high": high}
        row["solve_threshold"] = np.nan if threshold is None else threshold
        with np.errstate(invalid="ignore"):
            row["solved_at_end_fraction"] = np.nan if threshold is None else float(np.mean(finals >= threshold))
        row["ever_solved_fraction"] = np.nan if threshold is None else float(solved.notna().mean())
        row["median_steps_to_solve"] = float(solved.median()) if solved.notna().any() else np.nan
        for name in metric_names(loss_df, population):
            values = last_losses.reindex(ids.difference(diverged.index))[name].to_numpy(np.float64)
            row[f"final_{name}"] = float(np.mean(values[np.isfinite(values)])) if np.isfinite(values).any() else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


def summary_markdown(summary: pd.DataFrame, swept: Sequence[str], title: str, threshold: float | None) -> str:
    """The summary as a Markdown table, with lines that say what the numbers are."""
    any_diverged = bool(summary["diverged"].sum())
    any_left_out = bool((summary["seeds_in_mean"] < summary["seeds"]).any())
    headers = ["#", *swept, "seeds", *(["diverged"] if any_diverged else []), "final eval return", "95% CI"]
    if threshold is not None:
        headers += ["solved at end", "ever solved", "median steps to solve"]
    metrics = [c.removeprefix("final_") for c in summary.columns if c.startswith("final_") and c != "final_eval_return"]
    headers += [name.replace("_", " ") for name in metrics]
    lines = [f"## {title}", "", "| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for _, r in summary.iterrows():
        seeds, used = int(r["seeds"]), int(r["seeds_in_mean"])
        cells = [str(int(r["combination"])), *(f"{r[name]:g}" for name in swept), str(seeds) if used == seeds else f"{used} of {seeds}"]
        if any_diverged:
            cells.append(f"{int(r['diverged'])} from step {r['diverged_from_step']:,.0f}" if r["diverged"] else "0")
        cells += [_num(r["final_eval_return"]), f"[{_num(r['ci95_low'])}, {_num(r['ci95_high'])}]"]
        if threshold is not None:
            cells += [f"{r['solved_at_end_fraction']:.0%}", f"{r['ever_solved_fraction']:.0%}", _num(r["median_steps_to_solve"], ",.0f")]
        cells += [_num(r[f"final_{name}"], ".3g") for name in metrics]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Final eval: mean over seeds of each seed's mean return at the last evaluation; 95% percentile-bootstrap CI over seeds."]
    if any_left_out:
        lines.append("Seeds: those the mean and CI are over; '1 of 4' leaves out 3 seeds that diverged or have no finite last evaluation.")
    if any_diverged:
        lines.append("Diverged: seeds whose losses or parameters became non-finite (NaN or inf), from the first step where one did; "
                     "their evaluations from that step on are left out.")
    else:
        lines.append("No seed diverged: every loss and parameter stayed finite.")
    if threshold is not None:
        lines.append(f"Solved at end: a seed's mean eval return at the last evaluation reached {threshold:g}; ever solved: it reached "
                     f"{threshold:g} at some evaluation; median steps to solve: the first such evaluation's step, over those seeds.")
    else:
        lines.append("No solve threshold is known for this environment.")
    return "\n".join(lines) + "\n"


def _num(x, fmt: str = ".2f") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


# --------------------------------------------------------------------------- plots
def combination_label(combo: Mapping[str, float]) -> str:
    return ", ".join(f"{k}={v:g}" for k, v in combo.items()) or "all seeds"


def _figure(panels: int, width: float, height: float):
    """A figure that draws with Agg whatever pyplot's backend is: no global state is touched."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width * panels, height), layout="constrained")
    return fig, fig.subplots(1, panels, squeeze=False)[0]


def _colours(n: int):
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if n <= 10 else "viridis"]
    return [cmap(i if n <= 10 else i / max(n - 1, 1)) for i in range(n)]


def smoothed_training_returns(episodes_df: pd.DataFrame, member_ids, total_steps: int, points: int = 100, window: float = 0.05):
    """Each member's training return as a moving average over a window of steps.

    At each of ``points`` grid steps ``x``, a member's value is the mean return of its
    episodes that ended in ``(x - window * total_steps, x]``, or of its last episode
    before ``x`` if none did (NaN before its first). Every member then contributes to
    every point, so the mean over seeds does not jump as members drop in and out of
    sparse bins. Returns ``(grid steps, [members, points] array)``.
    """
    grid = np.linspace(total_steps / points, total_steps, points)
    width = window * total_steps
    by_member = dict(list(episodes_df.sort_values("step", kind="stable").groupby("member")))
    out = np.full((len(member_ids), points), np.nan)
    for row, member in enumerate(member_ids):
        if member not in by_member:
            continue
        steps = by_member[member]["step"].to_numpy(np.float64)
        returns = by_member[member]["return"].to_numpy(np.float64)
        cumulative = np.concatenate([[0.0], np.cumsum(returns)])
        hi = np.searchsorted(steps, grid, side="right")  # episodes ended by x
        lo = np.searchsorted(steps, grid - width, side="right")  # ... and before the window
        with np.errstate(invalid="ignore", divide="ignore"):
            windowed = (cumulative[hi] - cumulative[lo]) / (hi - lo)
        last = np.where(hi > 0, returns[np.maximum(hi - 1, 0)], np.nan)
        out[row] = np.where(hi > lo, windowed, last)
    return grid, out


def _band(ax, x, rows: np.ndarray, colour, label):
    mean, low, high = bootstrap_mean_ci(rows)
    finite = np.isfinite(mean)
    ax.plot(x[finite], mean[finite], color=colour, label=label, lw=1.8)
    ax.fill_between(x[finite], low[finite], high[finite], color=colour, alpha=0.2, lw=0)


def plot_learning_curves(
    eval_df: pd.DataFrame,
    episodes_df: pd.DataFrame,
    population: Population,
    path: str | Path,
    title: str,
    total_steps: int,
    threshold: float | None = None,
    window: float = 0.05,
    divergence=None,
) -> Path:
    """Eval return and smoothed training-episode return vs environment steps, per combination.

    Lines are means over seeds and bands their 95% bootstrap CI. Training returns are
    smoothed per member (:func:`smoothed_training_returns`) before the seeds are
    combined, so that the smoothing never mixes members. A diverged member's
    evaluations stop at its divergence (see :func:`member_eval_curves`).
    """
    curves = member_eval_curves(eval_df, divergence)
    members = member_frame(population).set_index("member")
    fig, (ax_eval, ax_train) = _figure(2, 6.5, 4.8)
    for c, (combo, colour) in enumerate(zip(population.combinations, _colours(len(population.combinations)))):
        ids = members.index[members["combination"] == c]
        label = combination_label(combo)
        _band(ax_eval, curves.columns.to_numpy(), curves.reindex(ids).to_numpy(), colour, label)
        _band(ax_train, *smoothed_training_returns(episodes_df, ids, total_steps, window=window), colour, label)
    titles = ("evaluation return (deterministic policy)", f"training episode return (moving average over {window:.0%} of the steps)")
    for ax, what in zip((ax_eval, ax_train), titles):
        if threshold is not None:
            ax.axhline(threshold, color="grey", ls="--", lw=1, label=f"solve threshold {threshold:g}")
        ax.set_xlabel("environment steps per member")
        ax.set_ylabel("return")
        ax.set_title(what)
        ax.grid(alpha=0.3)
    ax_eval.legend(fontsize="small", ncol=1 if len(population.combinations) <= 8 else 2)
    fig.suptitle(f"{title}: mean over seeds, 95% bootstrap CI")
    save_figure(fig, path)
    return Path(path)


def plot_heatmap(summary: pd.DataFrame, swept: Sequence[str], path: str | Path, title: str, threshold: float | None = None) -> Path:
    """For a sweep of two fields: final eval mean (and solve rate) on the grid of their values."""
    rows_field, cols_field = swept
    panels = [("final_eval_return", "final eval return (mean over seeds)", "viridis", None)]
    if threshold is not None:
        panels.append(("solved_at_end_fraction", f"fraction of seeds solved at the end (>= {threshold:g})", "Greens", (0.0, 1.0)))
    fig, axes = _figure(len(panels), 6.2, 5)
    for ax, (column, what, cmap, limits) in zip(axes, panels):
        grid = summary.pivot_table(index=rows_field, columns=cols_field, values=column, aggfunc="mean", dropna=False)
        data = grid.to_numpy(np.float64)
        vmin, vmax = limits or (np.nanmin(data), np.nanmax(data))
        image = ax.imshow(data, cmap=cmap, vmin=vmin, vmax=vmax, origin="lower", aspect="auto")
        fig.colorbar(image, ax=ax, shrink=0.85)
        for i, j in np.ndindex(data.shape):
            if np.isfinite(data[i, j]):
                dark = (data[i, j] - vmin) / ((vmax - vmin) or 1.0) < 0.5 if cmap == "viridis" else data[i, j] > 0.5
                text = f"{data[i, j]:.0%}" if column == "solved_at_end_fraction" else f"{data[i, j]:.3g}"
                ax.text(j, i, text, ha="center", va="center", color="white" if dark else "black", fontsize=9)
        ax.set_xticks(range(len(grid.columns)), [f"{v:g}" for v in grid.columns])
        ax.set_yticks(range(len(grid.index)), [f"{v:g}" for v in grid.index])
        ax.set_xlabel(cols_field)
        ax.set_ylabel(rows_field)
        ax.set_title(what)
    seeds = sorted(set(summary["seeds"].astype(int)))
    fig.suptitle(f"{title}: {seeds[0]} seeds per cell" if len(seeds) == 1 else title)
    save_figure(fig, path)
    return Path(path)


# --------------------------------------------------------------------------- all of it
def write_results(run_dir: str | Path, result, population: Population, title: str, total_steps: int, threshold: float | None):
    """Write the tables, summary and plots of ``result`` into ``run_dir``; return ``(summary, markdown)``."""
    run_dir = Path(run_dir)
    episodes = episode_table(result.episodes, population)
    evaluations = eval_table(result.evaluations, population)
    losses = loss_table(result.losses, population)
    divergence = divergence_table(getattr(result, "divergence", None), population, getattr(result, "pbt", None))
    summary = summarise(evaluations, losses, population, threshold, divergence)
    tables = {"episodes": episodes, "evaluations": evaluations, "losses": losses, "divergence": divergence, "summary": summary}
    for table, df in tables.items():
        write_table(df, run_dir / TABLE_FILES[table])
    markdown = summary_markdown(summary, population.swept, title, threshold)
    write_text(run_dir / SUMMARY_MARKDOWN, markdown)
    plot_learning_curves(evaluations, episodes, population, run_dir / LEARNING_CURVES_FILE, title, total_steps, threshold,
                         divergence=divergence)
    if len(population.swept) == 2:
        plot_heatmap(summary, population.swept, run_dir / HEATMAP_FILE, title, threshold)
    return summary, markdown


# --------------------------------------------------------------------------- population-based training
def hparam_table(hyperparameters: Mapping[str, np.ndarray], population: Population) -> pd.DataFrame:
    """``hyperparameters.csv``: each member's values from each step at which they changed (step 0 included)."""
    df = pd.DataFrame({k: np.asarray(v) for k, v in hyperparameters.items()})
    df.insert(1, "combination", population.combination[df["member"].to_numpy()].astype("int64"))
    df.insert(2, "seed", population.seeds[df["member"].to_numpy()].astype("int64"))
    return df.sort_values(["step", "member"], kind="stable", ignore_index=True)


def pbt_table(pbt_rows: Mapping[str, np.ndarray], population: Population) -> pd.DataFrame:
    """``pbt.csv``: one row per copy: step, member, parent, their fitness, each explored value before and after."""
    df = pd.DataFrame({k: np.asarray(v) for k, v in pbt_rows.items()})
    df.insert(2, "seed", population.seeds[df["member"].to_numpy()].astype("int64"))
    return df


def best_member(summary_by_member: pd.Series) -> int:
    """The member with the highest final evaluation (``summary_by_member``: member -> final return, diverged ones NaN)."""
    return int(summary_by_member.idxmax())


def final_member_returns(eval_df: pd.DataFrame, divergence=None) -> pd.Series:
    """Each member's mean return at its last evaluation; NaN for a diverged member."""
    curves = member_eval_curves(eval_df, divergence)
    return curves.iloc[:, -1] if curves.shape[1] else pd.Series(dtype=float)


def write_pbt_results(run_dir: str | Path, result, population: Population, pbt, title: str) -> str:
    """``pbt.csv``, ``hyperparameters.csv``, ``pbt.png`` and ``pbt_schedule.json``; returns the summary's line about them."""
    from ddpg_jax import pbt as pbt_lib

    run_dir = Path(run_dir)
    hp = hparam_table(result.hyperparameters, population)
    write_table(hp, run_dir / TABLE_FILES["hyperparameters"])
    if pbt is None:
        return ""
    write_table(pbt_table(result.pbt, population), run_dir / TABLE_FILES["pbt"])
    finals = final_member_returns(eval_table(result.evaluations, population),
                                  divergence_table(result.divergence, population, result.pbt))
    if finals.dropna().empty:
        return "PBT: every member diverged; no schedule written"
    best = best_member(finals)
    fields = tuple(pbt.explore)
    schedule = pbt_lib.member_schedule(result.hyperparameters, result.pbt, best, fields)
    checkpoint.write_json_atomic(run_dir / PBT_SCHEDULE, {**schedule, "final_return": float(finals[best]),
                                                          "lineage": pbt_lib.lineage(result.pbt, best)})
    plot_pbt(hp, finals, fields, run_dir / PBT_FIGURE, title, pbt.interval)
    changes = "; ".join(f"{f} " + " -> ".join(f"{v:.3g}" for v in schedule["values"][f]) for f in fields)
    copies = len(result.pbt["step"])
    return (f"PBT: {copies} copies over {len(set(np.asarray(result.pbt['step']).tolist()))} exploit steps; the best member, "
            f"{best} (final evaluation {finals[best]:.2f}), had from steps {', '.join(f'{s:,}' for s in schedule['steps'])}: {changes}; "
            f"a plain run replays it with schedule = \"<this run's directory>/{PBT_SCHEDULE}\" in its config file")


def plot_pbt(hp: pd.DataFrame, finals: pd.Series, fields: Sequence[str], path: str | Path, title: str, interval: int) -> Path:
    """Each explored field over training, one step line per member, coloured by its final rank (best: brightest)."""
    import matplotlib

    fig, axes = _figure(len(fields), 5.0, 4.0)
    rank = finals.rank(ascending=True, na_option="bottom")
    cmap = matplotlib.colormaps["viridis"]
    last_step = int(hp["step"].max()) + interval
    for ax, field in zip(axes, fields):
        for member, rows in hp.groupby("member"):
            steps = np.append(rows["step"].to_numpy(), last_step)
            values = np.append(rows[field].to_numpy(), rows[field].to_numpy()[-1])
            ax.step(steps, values, where="post", lw=1, color=cmap((rank.get(member, 1) - 1) / max(len(rank) - 1, 1)))
        ax.set_xlabel("environment steps per member")
        ax.set_ylabel(field)
        if field.endswith("_lr"):
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    colourbar = fig.colorbar(matplotlib.cm.ScalarMappable(cmap=cmap), ax=axes[-1])
    colourbar.set_label("final rank (1: best)")
    colourbar.set_ticks([0, 1], labels=[str(len(rank)), "1"])
    fig.suptitle(f"{title}: explored hyperparameters, one line per member")
    save_figure(fig, path)
    return Path(path)


def write_finished_run(run_dir: str | Path, spec, population: Population, result) -> str:
    """Every file a finished run leaves (:func:`write_results`, params, timings), then drop its checkpoint; returns the summary's Markdown.

    ``spec`` is the run's :class:`~ddpg_jax.run_spec.RunSpec`. The checkpoint goes last, once
    every result is written, so that an interrupted write can still be resumed."""
    config = spec.config
    title = f"{spec.name}: {config.env}"
    _, markdown = write_results(run_dir, result, population, title, config.total_steps, spec.threshold)
    if result.hyperparameters:  # they changed during training: a schedule, or PBT
        line = write_pbt_results(run_dir, result, population, getattr(spec, "pbt", None), title)
        if line:
            markdown = f"{markdown.rstrip()}\n\n{line}\n"
            write_text(Path(run_dir) / SUMMARY_MARKDOWN, markdown)
    checkpoint.save_params(run_dir, result.params)
    checkpoint.write_json_atomic(Path(run_dir) / TIMINGS_FILE, result.timings)
    checkpoint.remove_checkpoint(run_dir)
    return markdown


def divergence_warning(divergence, population: Population, most: int = 4) -> str | None:
    """One line naming the combinations with diverged members, how many and from which step; None if none diverged."""
    first = diverged_at_end(divergence)
    if first.empty:
        return None
    per_combination = first.groupby(population.combination[first.index.to_numpy()])
    parts = []
    for c, steps in per_combination:
        seeds = int(np.sum(population.combination == c))
        where = f"{combination_label(population.combinations[c])}: " if population.swept else ""
        parts.append(f"{where}{len(steps)} of {seeds} seeds from step {int(steps.min()):,}")
    more = f"; and {len(parts) - most} more combinations" if len(parts) > most else ""
    return (f"warning: {len(first):,} of {population.size:,} members diverged (their losses or parameters became NaN or inf): "
            f"{'; '.join(parts[:most])}{more}; they are left out of the means (see {TABLE_FILES['divergence']}{TABLE_SUFFIXES[0]})")
