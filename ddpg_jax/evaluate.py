"""Evaluate trained actors on the real Gymnasium references (CPU), next to the in-JAX eval.

The numbers this project publishes come from here: every member's deterministic actor
runs ``--episodes`` episodes in Gymnasium's own environment (its environment's
``gymnasium_id`` in :data:`envs.REGISTRY`: ``MountainCarContinuous-v0``, ``Swimmer-v5`` on CPU
MuJoCo, ...), seeded, and the mean return per combination is reported
with a 95% bootstrap CI over seeds beside the in-JAX evaluation of the same run.

    python -m ddpg_jax.evaluate RUN_DIR [--episodes 10] [--member K ...] [--seed 0] [--actor final|best]

Writes ``RUN_DIR/gymnasium_eval.csv`` (one row per member and episode) and
``RUN_DIR/gymnasium_summary.md``; with ``--actor best``, ``gymnasium_eval_best.csv`` and
``gymnasium_summary_best.md``. (``--policy`` is the old name of ``--actor``, still accepted.)
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Sequence

import jax
import numpy as np
import pandas as pd

import envs
from ddpg_jax.run_files import GYMNASIUM_EVAL_FILE, GYMNASIUM_SUMMARY_FILE, actor_suffix

# What this module writes into a run directory, per --actor (the final actor's files have no suffix); see run_dir.RUN_PATHS.
EVAL_FILE, SUMMARY_FILE = GYMNASIUM_EVAL_FILE, GYMNASIUM_SUMMARY_FILE
RUN_DIR_PATTERNS = tuple(re.escape(name).replace(re.escape("{suffix}"), r"(_\w+)?") for name in (EVAL_FILE, SUMMARY_FILE))


def gymnasium_id(env: str) -> str:
    """The Gymnasium environment that ``env`` matches (its entry in :data:`envs.REGISTRY`)."""
    spec = envs.REGISTRY.get(env)
    if spec is None or spec.gymnasium_id is None:
        known = [s.id for s in envs.REGISTRY.values() if s.gymnasium_id]
        raise ValueError(f"no Gymnasium reference for {env!r}; known: {', '.join(known)}")
    return spec.gymnasium_id


def gymnasium_returns(config, actor_params, episodes: int, seed: int = 0, trainer=None) -> dict[str, np.ndarray]:
    """Run every member's actor in Gymnasium: returns, lengths, terminated, each [members, episodes].

    ``actor_params`` has a leading member axis. All members' environments step in
    lockstep so the actors run as one vmapped call per step. ``trainer`` is
    ``make_train(config)``, built here if not given.
    """
    import gymnasium as gym

    from ddpg_jax.train import make_train

    reference = gymnasium_id(config.env)
    trainer = make_train(config) if trainer is None else trainer
    # [members] params x [members, episodes, obs] -> [members, episodes, action]
    act = jax.jit(jax.vmap(jax.vmap(trainer.act, in_axes=(None, 0))))
    members = jax.tree.leaves(actor_params)[0].shape[0]
    kwargs = {"max_episode_steps": config.max_episode_steps} if config.max_episode_steps else {}
    n = members * episodes
    env_list = [gym.make(reference, **kwargs) for _ in range(n)]
    obs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(env_list)]).astype(np.float32)
    returns = np.zeros(n)
    lengths = np.zeros(n, np.int64)
    terminated = np.zeros(n, bool)
    alive = np.ones(n, bool)
    while alive.any():
        actions = np.asarray(act(actor_params, obs.reshape(members, episodes, -1))).reshape(n, -1)
        for i in np.flatnonzero(alive):
            o, r, te, tr, _ = env_list[i].step(actions[i])
            obs[i] = o
            returns[i] += r
            lengths[i] += 1
            if te or tr:
                alive[i] = False
                terminated[i] = te
    for e in env_list:
        e.close()
    shape = (members, episodes)
    return {"return": returns.reshape(shape), "length": lengths.reshape(shape), "terminated": terminated.reshape(shape)}


ACTORS = ("final", "best")  # --actor: the acting network at the end of training, or its best_actor copy


def add_actor_argument(parser: argparse.ArgumentParser, best: str) -> None:
    """``--actor final|best`` (and ``--policy``, its old name, hidden), shared by evaluate and render; ``best`` says what best means."""
    parser.add_argument("--actor", choices=list(ACTORS), default="final", help=f"final: the actor at the end of training (default); best: {best}")
    parser.add_argument("--policy", choices=list(ACTORS), dest="actor", default=argparse.SUPPRESS, help=argparse.SUPPRESS)


def load_actor(run_dir: str | Path, actor: str, algorithm):
    """Every member's saved acting network: the final one, or the one of its best in-JAX evaluation.

    ``algorithm`` (a trainer's) names the saved network that acts."""
    from ddpg_jax.checkpoint import load_params
    from ddpg_jax.resume import BEST_ACTOR

    if actor not in ACTORS:
        raise ValueError(f"--actor must be one of {', '.join(ACTORS)}, got {actor!r}")
    name = algorithm.actor if actor == "final" else BEST_ACTOR
    params = load_params(run_dir)
    if name not in params:
        raise ValueError(f"{run_dir} has no {name!r} in its params (trained by an older version); use --actor final")
    return params[name]


def diverged_members(run_dir: str | Path) -> dict[int, int]:
    """Member -> the step of the divergence it ended training in, from the run's ``divergence.csv`` (none, or no such
    file: empty). A member that PBT replaced with a finite copy afterwards is not among them."""
    from ddpg_jax import outputs

    path = outputs.table_csv(run_dir, "divergence")
    if not path.is_file():
        return {}
    return {int(m): int(s) for m, s in outputs.diverged_at_end(pd.read_csv(path)).items()}


def evaluate_run(run_dir: str | Path, episodes: int = 10, members: Sequence[int] | None = None, seed: int = 0,
                 actor: str = "final") -> pd.DataFrame:
    """Gymnasium returns of a finished run's members, one row per member and episode (member, combination and seed as integers).

    ``members`` (default: all) that diverged in training are left out, as the run's summary
    leaves them out (their networks are not finite); ``actor`` is ``"final"`` (the actor at
    the end of training) or ``"best"`` (each member's actor at its best in-JAX evaluation;
    chosen on the JAX environment, then measured here on fresh Gymnasium episodes)."""
    from ddpg_jax import outputs
    from ddpg_jax.run_spec import read_run_dir
    from ddpg_jax.train import make_train

    spec, _ = read_run_dir(run_dir)
    population = spec.population()
    asked = np.arange(population.size) if members is None else np.asarray(members, np.int64)
    bad = asked[(asked < 0) | (asked >= population.size)]
    if bad.size:
        raise ValueError(f"member {int(bad[0])} does not exist (the run has members 0..{population.size - 1})")
    ids = asked[~np.isin(asked, list(diverged_members(run_dir)))]
    if ids.size == 0:
        raise ValueError(f"every member asked for ({asked.size}) diverged in training (see divergence.csv): nothing to evaluate")
    trainer = make_train(spec.config)
    params = jax.tree.map(lambda x: np.asarray(x)[ids], load_actor(run_dir, actor, trainer.algorithm))
    result = gymnasium_returns(spec.config, params, episodes, seed, trainer)
    table = outputs.member_frame(population).set_index("member").loc[ids].reset_index()  # integer ids, float swept values
    table = table.loc[table.index.repeat(episodes)].reset_index(drop=True)
    table["episode"] = np.tile(np.arange(episodes), ids.size)
    table["return"] = result["return"].reshape(-1)
    table["length"] = result["length"].reshape(-1).astype(np.int64)
    table["terminated"] = result["terminated"].reshape(-1)
    return table


def in_jax_eval(run_dir: str | Path, actor: str = "final") -> pd.Series | None:
    """Each member's in-JAX evaluation return (the mean over an evaluation's episodes) of ``actor``:
    at the last evaluation for ``final``; for ``best``, the best evaluation of the actor it holds (after a PBT copy,
    its parent's: :func:`ddpg_jax.pbt.best_eval_returns`); None without ``eval.csv``."""
    from ddpg_jax import outputs
    from ddpg_jax import pbt as pbt_lib

    eval_path = outputs.table_csv(run_dir, "evaluations")
    if not eval_path.is_file():
        return None
    per_eval = pd.read_csv(eval_path).groupby(["member", "step"])["return"].mean()
    if actor == "best":
        pbt_path = outputs.table_csv(run_dir, "pbt")
        copies = pd.read_csv(pbt_path) if pbt_path.is_file() else None
        best = pbt_lib.best_eval_returns(per_eval.to_dict(), copies)
        return pd.Series(best, dtype=np.float64).rename_axis("member").sort_index()
    return per_eval.xs(per_eval.index.get_level_values("step").max(), level="step")


def summarise(gym_df: pd.DataFrame, run_dir: str | Path, threshold: float | None, actor: str = "final",
              diverged_combinations: Sequence[int] = ()) -> pd.DataFrame:
    """Per combination: Gymnasium mean return (95% bootstrap CI over seeds) beside the in-JAX eval
    of the same actor (the last evaluation for ``final``, each member's best for ``best``).

    ``diverged_combinations`` has the combination of each member left out because it
    diverged: ``diverged`` counts them, and ``seeds`` the seeds the mean is over."""
    from ddpg_jax import outputs

    per_member = gym_df.groupby(["combination", "member"])["return"].mean().reset_index()
    jax_eval = in_jax_eval(run_dir, actor)
    diverged = pd.Series(list(diverged_combinations), dtype=np.int64).value_counts()
    rows = []
    for combo in sorted(set(per_member["combination"].tolist()) | set(diverged.index.tolist())):
        group = per_member[per_member["combination"] == combo]
        mean, lo, hi = outputs.bootstrap_mean_ci(group["return"].to_numpy()) if len(group) else (np.nan,) * 3
        row = {"combination": int(combo), "seeds": len(group), "diverged": int(diverged.get(combo, 0)), "gymnasium mean": mean,
               "ci low": lo, "ci high": hi, "gymnasium median": float(np.median(group["return"])) if len(group) else np.nan}
        if threshold is not None:
            solved = int(np.sum(group["return"] >= threshold))
            row["solved"] = solved / len(group) if len(group) else np.nan
            row["solved low"], row["solved high"] = outputs.wilson_ci(solved, len(group))  # 95% Wilson, over seeds
        if jax_eval is not None:
            row[f"in-JAX {actor} eval"] = float(jax_eval.loc[group["member"]].mean()) if len(group) else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ddpg_jax.evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir")
    parser.add_argument("--episodes", type=int, default=10, help="Gymnasium episodes per member (default 10)")
    parser.add_argument("--member", type=int, action="append", help="evaluate only this member (repeatable)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode's reset")
    add_actor_argument(parser, best="each member's actor at its best in-JAX evaluation")
    args = parser.parse_args(argv)
    from ddpg_jax import paths
    from ddpg_jax.checkpoint import CheckpointError
    from ddpg_jax.run_spec import UsageError, read_run_dir

    try:
        if args.episodes < 1:
            raise ValueError("--episodes must be >= 1")
        run_dir = paths.check_path(args.run_dir, "run directory", directory=True, must_exist=True, access=paths.READ | paths.WRITE)
        spec, _ = read_run_dir(run_dir)
        df = evaluate_run(run_dir, args.episodes, args.member, args.seed, args.actor)
    except (UsageError, ValueError, FileNotFoundError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    population = spec.population()
    asked = range(population.size) if args.member is None else dict.fromkeys(args.member)
    left_out = [m for m in asked if m not in set(df["member"].tolist())]
    suffix = actor_suffix(args.actor)
    df.to_csv(run_dir / EVAL_FILE.format(suffix=suffix), index=False)
    summary = summarise(df, run_dir, spec.threshold, args.actor, [int(population.combination[m]) for m in left_out])
    text = f"# Gymnasium {gymnasium_id(spec.config.env)} evaluation of {args.run_dir} ({args.actor} actor)\n\n"
    text += f"{args.episodes} episodes per member, deterministic actor, resets seeded from {args.seed}.\n\n"
    if left_out:
        text += (f"Left out: {len(left_out)} of {len(asked)} members, which diverged in training (see divergence.csv): "
                 f"{', '.join(map(str, left_out))}.\n\n")
    text += summary.to_markdown(index=False, floatfmt=".2f") if _has_tabulate() else summary.to_string(index=False)
    if spec.threshold is not None:
        text += (f"\n\nsolved: the fraction of seeds whose mean Gymnasium return reached {spec.threshold:g}; "
                 "solved low / high: its 95% Wilson interval over seeds.")
    (run_dir / SUMMARY_FILE.format(suffix=suffix)).write_text(text + "\n")
    print(text)
    return 0


def _has_tabulate() -> bool:
    try:
        import tabulate  # noqa: F401

        return True
    except ImportError:
        return False


if __name__ == "__main__":
    sys.exit(main())
