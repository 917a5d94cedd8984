"""experiments/pool_seeds.py: one config's seeds over several runs, each member mapped to its seed."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import pool_seeds  # noqa: E402


def _run(path: Path, seeds: list[int], returns: list[list[float]], config=None) -> Path:
    path.mkdir()
    members = [{"member": m, "combination": 0, "seed": s} for m, s in enumerate(seeds)]
    (path / "config.json").write_text(json.dumps({"config": config or {"env": "Swimmer-v5"}, "members": members}))
    rows = [{"member": m, "episode": e, "return": r} for m, rs in enumerate(returns) for e, r in enumerate(rs)]
    pd.DataFrame(rows).to_csv(path / "gymnasium_eval.csv", index=False)
    return path


def test_runs_pool_by_seed_with_earlier_values(tmp_path, capsys):
    a = _run(tmp_path / "a", [16, 17], [[350, 352], [362, 360]])
    b = _run(tmp_path / "b", [18], [[300, 310]])
    assert pool_seeds.main([str(a), str(b), "--earlier", "seeds 0-1", "358,100", "--thresholds", "360,300"]) == 0
    out = capsys.readouterr().out
    pooled = next(line for line in out.splitlines() if line.startswith("| pooled"))
    cells = [c.strip() for c in pooled.strip("|").split("|")]
    values = np.array([351, 361, 305, 358, 100])
    assert cells[1] == "5" and cells[2] == f"{np.median(values):.1f}" and cells[3].startswith(f"{values.mean():.1f} [")
    assert cells[4:] == ["1 / 5", "4 / 5"]
    assert "a (seeds 16-17)" in out


def test_a_seed_in_two_runs_or_two_configs_are_refused(tmp_path):
    a = _run(tmp_path / "a", [16, 17], [[1.0], [2.0]])
    b = _run(tmp_path / "b", [17], [[3.0]])
    with pytest.raises(SystemExit, match="seed 17 is in both"):
        pool_seeds.main([str(a), str(b)])
    c = _run(tmp_path / "c", [18], [[3.0]], config={"env": "Swimmer-v5", "gamma": 0.99})
    with pytest.raises(SystemExit, match="differ in their config"):
        pool_seeds.main([str(a), str(c)])
