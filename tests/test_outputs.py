"""Tables, statistics and plots of a run directory, on synthetic records (no training)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from ddpg_jax import outputs
from ddpg_jax.config import Config
from ddpg_jax.driver import RunResult
from ddpg_jax.population import make_population

CONFIG = Config(total_steps=3000, eval_every=1000, hidden_sizes=(16, 16), batch_size=32, buffer_size=2000)
SWEEP = {"ou_theta": [0.15, 0.25], "ou_max_sigma": [0.3, 0.6]}
SEEDS = 3


@pytest.fixture(scope="module")
def population():
    return make_population(CONFIG, SWEEP, seeds=SEEDS)  # 4 combinations x 3 seeds, combination-major


def synthetic_result(population, eval_returns) -> RunResult:
    """Records of a fake run: ``eval_returns[member, eval]`` at steps 1000, 2000, 3000, two episodes each."""
    members, evals = eval_returns.shape
    steps = 1000 * (1 + np.arange(evals))
    m, e, k = np.meshgrid(np.arange(members), np.arange(evals), np.arange(2), indexing="ij")
    evaluations = {
        "member": m.ravel(), "step": steps[e.ravel()], "eval_episode": k.ravel(),
        "return": (eval_returns[m, e] + np.where(k == 0, -1.0, 1.0)).ravel(),  # mean over the 2 episodes is exact
        "length": np.full(m.size, 200), "terminated": np.zeros(m.size, bool),
    }
    # Two training episodes per member per 1000 steps, ending at steps 500, 1000, ...; given out of order.
    ep_m, ep_i = np.meshgrid(np.arange(members), np.arange(2 * evals)[::-1], indexing="ij")
    episodes = {
        "member": ep_m.ravel(), "env": np.zeros(ep_m.size, int), "step": 500 * (1 + ep_i.ravel()),
        "return": ep_i.ravel().astype(float), "length": np.full(ep_m.size, 500), "terminated": ep_i.ravel() % 2 == 0,
    }
    lm, le = np.meshgrid(np.arange(members), np.arange(evals), indexing="ij")
    losses = {
        "member": lm.ravel(), "step": steps[le.ravel()], "critic_loss": np.full(lm.size, 2.0),
        "actor_loss": np.full(lm.size, -1.0), "q_mean": np.full(lm.size, 0.5),
    }
    return RunResult(episodes=episodes, evaluations=evaluations, losses=losses, params={}, timings={})


# --------------------------------------------------------------------------- bootstrap
def test_bootstrap_one_seed_is_the_point():
    assert outputs.bootstrap_mean_ci(np.array([3.5])) == (3.5, 3.5, 3.5)


def test_bootstrap_is_seeded_and_brackets_the_mean():
    values = np.random.default_rng(1).normal(10, 2, size=20)
    first = outputs.bootstrap_mean_ci(values)
    assert first == outputs.bootstrap_mean_ci(values)
    mean, low, high = first
    assert mean == pytest.approx(values.mean())
    assert low < mean < high


def test_bootstrap_ci_has_the_normal_theory_width_at_95_percent():
    """For 400 normal draws the percentile bootstrap's 95% CI is mean +- 1.96 standard errors.

    Measured within 1% over five samples; at 80% or 99% it would be 35% narrower or 31% wider.
    """
    values = np.random.default_rng(3).normal(10, 2, size=400)
    mean, low, high = outputs.bootstrap_mean_ci(values)
    half_width = 1.959964 * values.std() / np.sqrt(values.size)
    assert high - mean == pytest.approx(half_width, rel=0.06)
    assert mean - low == pytest.approx(half_width, rel=0.06)


def test_bootstrap_curves_ignore_missing_points():
    curves = np.array([[1.0, np.nan, 5.0], [3.0, 4.0, np.nan]])
    mean, low, high = outputs.bootstrap_mean_ci(curves)
    np.testing.assert_allclose(mean, [2.0, 4.0, 5.0])
    np.testing.assert_allclose(low[1:], [4.0, 5.0])  # one seed with data: the CI is the point
    np.testing.assert_allclose(high[1:], [4.0, 5.0])
    assert 1.0 <= low[0] < high[0] <= 3.0


# --------------------------------------------------------------------------- tables
def test_episode_table_is_tidy_and_counts_episodes_per_member(population):
    result = synthetic_result(population, np.zeros((population.size, 3)))
    df = outputs.episode_table(result.episodes, population)
    assert list(df.columns) == ["member", "combination", "seed", "ou_theta", "ou_max_sigma", "episode", "env", "step", "return", "length", "terminated"]
    for _, group in df.groupby("member"):
        assert list(group["episode"]) == list(range(6))
        assert group["step"].is_monotonic_increasing
    row = df[df["member"] == 4].iloc[0]  # member 4: combination 1, seed 1
    assert (row["combination"], row["seed"], row["ou_theta"], row["ou_max_sigma"]) == (1, 1, 0.15, 0.6)


def test_write_table_writes_parquet_only_with_pyarrow(tmp_path, monkeypatch):
    monkeypatch.setattr(outputs.importlib.util, "find_spec", lambda name: None)
    paths = outputs.write_table(pd.DataFrame({"a": [1, 2]}), tmp_path / "t")
    assert paths == [tmp_path / "t.csv"] and not (tmp_path / "t.parquet").exists()
    assert pd.read_csv(paths[0])["a"].tolist() == [1, 2]


# --------------------------------------------------------------------------- summary
def test_steps_to_solve_is_the_first_eval_at_threshold():
    curves = pd.DataFrame([[10, 95, 80], [0, 10, 20], [90, 100, 100]], columns=[1000, 2000, 3000])
    np.testing.assert_array_equal(outputs.steps_to_solve(curves, 90.0).to_numpy(), [2000, np.nan, 1000])
    assert outputs.steps_to_solve(curves, None).isna().all()


def test_summary_per_combination(population):
    # Combination c, seed s: eval returns c*10 + s at every eval; seed 2 of combination 3 reaches 100 at step 2000.
    returns = np.array([[10.0 * c + s] * 3 for c in range(4) for s in range(SEEDS)])
    returns[11, 1:] = 100.0
    result = synthetic_result(population, returns)
    evals = outputs.eval_table(result.evaluations, population)
    losses = outputs.loss_table(result.losses, population)
    summary = outputs.summarise(evals, losses, population, threshold=90.0)
    assert len(summary) == 4
    assert summary.loc[0, "final_eval_return"] == pytest.approx(1.0)  # seeds 0, 1, 2
    assert summary.loc[0, "ci95_low"] >= 0.0 and summary.loc[0, "ci95_high"] <= 2.0
    assert summary.loc[3, "final_eval_return"] == pytest.approx((30 + 31 + 100) / 3)
    assert summary.loc[3, "ever_solved_fraction"] == pytest.approx(1 / 3)
    assert summary.loc[3, "median_steps_to_solve"] == 2000
    assert summary.loc[0, "ever_solved_fraction"] == 0.0 and math.isnan(summary.loc[0, "median_steps_to_solve"])
    assert summary.loc[2, "final_critic_loss"] == pytest.approx(2.0)
    assert (summary["ou_theta"].tolist(), summary["ou_max_sigma"].tolist()) == ([0.15, 0.15, 0.25, 0.25], [0.3, 0.6, 0.3, 0.6])

    markdown = outputs.summary_markdown(summary, population.swept, "test", 90.0)
    assert "| ou_theta | ou_max_sigma |" in markdown and "33%" in markdown and "reached 90" in markdown
    unknown = outputs.summarise(evals, losses, population, threshold=None)
    assert unknown["ever_solved_fraction"].isna().all()
    assert "solved" not in outputs.summary_markdown(unknown, population.swept, "test", None).splitlines()[2]


def test_solved_at_end_and_ever_solved_are_two_columns_and_diverged_seeds_leave_the_means(population):
    returns = np.array([[10.0 * c + s] * 3 for c in range(4) for s in range(SEEDS)])
    returns[0] = [10.0, 100.0, 50.0]  # combination 0: solved at step 2000, not at the end
    returns[1] = [10.0, 20.0, 95.0]  # ... solved at the end
    returns[4] = [4.0, 1e6, 1e6]  # combination 1: diverged at step 1500; what it evaluated after is no policy's return
    returns[5] = [5.0, 100.0, 100.0]  # diverged at step 2500, after an evaluation that solved it
    result = synthetic_result(population, returns)
    divergence = {"member": np.array([5, 4, 4]), "step": np.array([2500, 1500, 2000])}  # the first step per member counts
    evals = outputs.eval_table(result.evaluations, population)
    losses = outputs.loss_table(result.losses, population)
    summary = outputs.summarise(evals, losses, population, 90.0, divergence)
    assert summary.loc[0, ["ever_solved_fraction", "solved_at_end_fraction"]].tolist() == pytest.approx([2 / 3, 1 / 3])
    c1 = summary.loc[1]
    assert (c1["seeds"], c1["seeds_in_mean"], c1["diverged"], c1["diverged_from_step"]) == (3, 1, 2, 1500)
    assert c1["final_eval_return"] == c1["ci95_low"] == c1["ci95_high"] == pytest.approx(10.0)  # member 3 alone: n = 1
    assert (c1["ever_solved_fraction"], c1["solved_at_end_fraction"]) == pytest.approx((1 / 3, 0.0))  # member 5 solved before it diverged
    assert summary.loc[2, ["seeds_in_mean", "diverged"]].tolist() == [3, 0] and np.isnan(summary.loc[2, "diverged_from_step"])
    markdown = outputs.summary_markdown(summary, population.swept, "test", 90.0)
    header = markdown.splitlines()[2]
    assert "| seeds | diverged | final eval return | 95% CI | solved at end | ever solved |" in header
    row = markdown.splitlines()[5]
    assert row.startswith("| 1 | 0.15 | 0.6 | 1 of 3 | 2 from step 1,500 | 10.00 | [10.00, 10.00] | 0% | 33% |"), row
    assert "leaves out 3 seeds that diverged" in markdown and "non-finite" in markdown
    clean = outputs.summary_markdown(outputs.summarise(evals, losses, population, 90.0), population.swept, "test", 90.0)
    assert "| diverged |" not in clean and "No seed diverged" in clean
    curves = outputs.member_eval_curves(evals, divergence)
    assert np.isnan(curves.loc[4, [2000, 3000]]).all() and curves.loc[4, 1000] == 4.0 and curves.loc[5, 2000] == 100.0


def test_solve_thresholds_are_known_for_the_report_environments():
    assert outputs.solve_threshold("MountainCarContinuous-v0") == 90.0
    assert outputs.solve_threshold("Swimmer-v5") == 360.0
    assert outputs.solve_threshold("gymnax:Pendulum-v1") is None


# --------------------------------------------------------------------------- everything, plots included
def test_write_results_writes_the_layout(tmp_path, population):
    result = synthetic_result(population, np.arange(population.size * 3, dtype=float).reshape(-1, 3))
    summary, markdown = outputs.write_results(tmp_path, result, population, "synthetic", 3000, 90.0)
    for name in ("episodes.csv", "eval.csv", "losses.csv", "summary.csv", "summary.md", "learning_curves.png", "heatmap.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert (tmp_path / "learning_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "summary.md").read_text() == markdown
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "summary.csv"), summary, check_dtype=False)


def test_no_heatmap_without_a_two_field_sweep(tmp_path):
    population = make_population(CONFIG, {"tau": [0.01, 0.1]}, seeds=2)
    result = synthetic_result(population, np.zeros((population.size, 3)))
    outputs.write_results(tmp_path, result, population, "one field", 3000, None)
    assert (tmp_path / "learning_curves.png").exists() and not (tmp_path / "heatmap.png").exists()


def test_smoothed_training_returns_is_a_moving_average_held_between_episodes():
    episodes = pd.DataFrame({"member": [0, 0, 0], "step": [100, 200, 900], "return": [1.0, 3.0, 10.0]})
    grid, values = outputs.smoothed_training_returns(episodes, [0, 1], total_steps=1000, points=10, window=0.2)
    np.testing.assert_array_equal(grid, np.arange(100, 1001, 100))
    np.testing.assert_array_equal(values[0], [1, 2, 3, 3, 3, 3, 3, 3, 10, 10])
    assert np.isnan(values[1]).all()  # no episodes yet


@pytest.mark.parametrize("successes,n", [(0, 16), (3, 16), (16, 16), (1, 1), (7, 64)])
def test_wilson_interval_is_scipys(successes, n):
    from scipy.stats import binomtest

    reference = binomtest(successes, n).proportion_ci(confidence_level=0.95, method="wilson")
    np.testing.assert_allclose(outputs.wilson_ci(successes, n), (reference.low, reference.high), atol=1e-12)
    assert all(np.isnan(outputs.wilson_ci(0, 0)))
    assert outputs.wilson_ci(0, 3)[0] == 0.0 and outputs.wilson_ci(3, 3)[1] == 1.0  # the ends exactly, not round-off beside them
