"""experiments/claims.py: verdicts from synthetic runs whose answers are known, and the figures."""

import importlib.util
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("claims", ROOT / "experiments" / "claims.py")
claims = importlib.util.module_from_spec(spec)
spec.loader.exec_module(claims)


def fake_run(path: Path, finals: dict, curves: dict | None = None, swept: str | None = None):
    """A run directory with Gymnasium finals per seed, in-JAX evaluation curves and episodes.

    ``finals``/``curves`` map a swept value (or None) to per-seed arrays."""
    path.mkdir(parents=True)
    gym, ev, ep = [], [], []
    for value, per_seed in finals.items():
        extra = {swept: value} if swept else {}
        for seed, r in enumerate(per_seed):
            gym += [{"seed": seed, **extra, "episode": k, "return": r + (k - 4.5) * 0.01} for k in range(10)]
            curve = (curves or {}).get(value, np.full((len(per_seed), 5), r))[seed]
            ev += [{"seed": seed, **extra, "step": 1000 * (i + 1), "return": c} for i, c in enumerate(curve)]
            ep += [{"seed": seed, **extra, "episode": i, "env": 0, "return": r * i / 30} for i in range(30)]
    pd.DataFrame(gym).to_csv(path / "gymnasium_eval.csv", index=False)
    pd.DataFrame(ev).to_csv(path / "eval.csv", index=False)
    pd.DataFrame(ep).to_csv(path / "episodes.csv", index=False)


def test_verdicts(tmp_path):
    rng = np.random.default_rng(0)
    fake_run(tmp_path / "fig7_ou", {None: 90 + rng.normal(0, 1, 8)})
    fake_run(tmp_path / "fig7_epsilon", {None: 40 + rng.normal(0, 1, 8)})  # OU far better: confirmed
    fake_run(tmp_path / "fig8_theta", {0.10: 92 + rng.normal(0, 1, 8), 0.25: 50 + rng.normal(0, 1, 8)}, swept="ou_theta")  # worse: refuted
    down = np.array([[0, 95, 95, 40, 95]] * 6 + [[0, 95, 95, 95, 95]] * 2, float)  # 6 of 8 fall back below 90
    fake_run(tmp_path / "table1_fig9", {None: np.full(8, 94.0)}, curves={None: down})
    fake_run(tmp_path / "fig12_relu", {None: 100 + rng.normal(0, 1, 8)})
    fake_run(tmp_path / "fig12_leaky", {None: 100 + rng.normal(0, 1, 8)})  # alike within 10%: confirmed
    rows = {r["figure"]: r for r in claims.claim_rows([tmp_path])}
    assert rows["Fig. 7"]["verdict"] == "confirmed" and rows["Fig. 7"]["solved"].endswith("/ 0/8")
    assert rows["Fig. 8"]["verdict"] == "refuted"
    assert rows["Table I / Fig. 9"]["verdict"] == "confirmed" and "6 of the 8 seeds" in rows["Table I / Fig. 9"]["result"]
    assert rows["Fig. 12"]["verdict"] == "confirmed"
    assert rows["Fig. 10"]["verdict"] == rows["Fig. 11"]["verdict"] == "-"  # not run

    # Two arms whose difference the noise hides: inconclusive, not confirmed.
    noisy = tmp_path / "noisy"
    fake_run(noisy / "fig7_ou", {None: 60 + rng.normal(0, 30, 4)})
    fake_run(noisy / "fig7_epsilon", {None: 55 + rng.normal(0, 30, 4)})
    assert {r["figure"]: r for r in claims.claim_rows([noisy])}["Fig. 7"]["verdict"] == "inconclusive"


def test_welch_interval_covers_at_its_level():
    """Welch's interval for a difference of means holds its 95% with 4 seeds per arm (a bootstrap would not)."""
    rng = np.random.default_rng(1)
    hits = 0
    for _ in range(2000):
        a, b = rng.normal(1.0, 1.0, 4), rng.normal(0.0, 2.0, 4)
        _, low, high = claims.difference_ci(a, b)
        hits += low <= 1.0 <= high
    assert 0.93 <= hits / 2000 <= 0.97


def test_figures_have_the_reports_axes(tmp_path):
    fake_run(tmp_path / "fig12_relu", {None: np.full(3, 50.0)})
    fake_run(tmp_path / "fig12_leaky", {None: np.full(3, 55.0)})
    path = claims.draw([tmp_path], "fig12", tmp_path / "fig12.png", "test")
    assert path.stat().st_size > 10_000
    assert claims.draw([tmp_path], "fig7", tmp_path / "fig7.png", "test") is None  # its runs are missing
    # a Fig. 10 run that swept two of the figure's six arms: those two are drawn, the rest left out
    fake_run(tmp_path / "fig10_swimmer_theta_sigma", {0.25: np.full(3, 20.0), 0.15: np.full(3, 40.0)}, swept="ou_theta")
    frame = pd.read_csv(tmp_path / "fig10_swimmer_theta_sigma" / "episodes.csv")
    frame["ou_max_sigma"] = np.where(frame["ou_theta"] == 0.25, 0.3, 0.9)
    frame.to_csv(tmp_path / "fig10_swimmer_theta_sigma" / "episodes.csv", index=False)
    drawn = []
    real_plot = plt.Axes.plot
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(plt.Axes, "plot", lambda self, *a, **k: drawn.append(k["label"]) or real_plot(self, *a, **k))
        assert claims.draw([tmp_path], "fig10", tmp_path / "fig10.png", "test").stat().st_size > 10_000
    assert drawn == ["theta 0.15 sigma 0.9 (3 seeds)", "theta 0.25 sigma 0.3 (3 seeds)"]
    smoothed = claims.moving_average(np.arange(6.0)[None], 3)
    np.testing.assert_allclose(smoothed[0], [0, 0.5, 1, 2, 3, 4])


def test_cli_refuses_missing_directory(tmp_path, capsys):
    assert claims.main([str(tmp_path / "nope"), "--label", "x"]) == 2
    assert "no such directory" in capsys.readouterr().err


@pytest.mark.parametrize("low, high, verdict", [(1, 2, "confirmed"), (-2, -1, "refuted"), (-1, 1, "inconclusive")])
def test_better_verdict(low, high, verdict):
    assert claims.better_verdict(low, high) == verdict


@pytest.mark.parametrize("low, high, verdict", [
    (-9, 9, "confirmed"),      # within +-10% of the reference's 100
    (-10, 10, "confirmed"),    # the margin's edges belong to it
    (-11, 9, "inconclusive"),  # past the margin, but 0 inside the interval
    (-15, -5, "refuted"),      # excludes 0: the arms differ (a 50% margin would call this alike)
    (2, 12, "refuted"),
])
def test_alike_verdict_at_its_boundaries(low, high, verdict):
    assert claims.alike_verdict(low, high, 100.0) == verdict
    assert claims.alike_verdict(low, high, -100.0) == verdict  # the margin is 10% of the reference's size


def test_thresholds_are_the_registrys():
    import envs

    assert claims.MOUNTAIN_CAR_SOLVED == envs.REGISTRY["MountainCarContinuous-v0"].solve_threshold == 90.0
    assert claims.SWIMMER_SOLVED == envs.REGISTRY["Swimmer-v5"].solve_threshold == 360.0
