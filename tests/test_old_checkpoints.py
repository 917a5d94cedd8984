"""Run directories checkpointed by an earlier version resume, and finish as an uninterrupted run of that version did.

``tests/data/checkpoints_960dcd5`` holds three runs interrupted by ``--time-limit`` (written by
commit 960dcd5, the last before the checkpoint layout changed): DDPG with PBT on MountainCar
after 3 of 6 chunks (a PBT copy done, the live hyperparameters kept), DDPG on Pendulum in two
slices, stopped in the second (the first slice's final params kept), and TD3 on Pendulum after
1 of 3 chunks. ``expected/`` holds the tables of the same runs left uninterrupted, written by
that version. The config files beside them made them.
"""

from __future__ import annotations

import importlib.metadata
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ddpg_jax.config import SWEEPABLE_FIELDS, Config

DATA = Path(__file__).parent / "data" / "checkpoints_960dcd5"
RUNS = [pytest.param("ddpg_pbt", marks=pytest.mark.slow), "ddpg", pytest.param("td3", marks=pytest.mark.slow)]  # the quick tier resumes one


def _written_with(run: Path) -> dict:
    return json.loads((run / "config.json").read_text())["environment"]["packages"]


@pytest.mark.parametrize("name", RUNS)
def test_a_checkpoint_of_the_earlier_layout_resumes_to_that_version_s_uninterrupted_results(name, tmp_path):
    run = tmp_path / name
    shutil.copytree(DATA / name, run, ignore=shutil.ignore_patterns("expected"))
    done = subprocess.run([sys.executable, "-m", "ddpg_jax.run", "--resume", str(run), "--quiet", "--no-compile-cache"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    expected_dir = DATA / name / "expected"
    same_jax = _written_with(DATA / name)["jax"] == importlib.metadata.version("jax")
    for table in sorted(p.name for p in expected_dir.iterdir()):
        got, expected = pd.read_csv(run / table, dtype=str), pd.read_csv(expected_dir / table, dtype=str)
        added = [c for c in got.columns if c not in expected.columns]  # sweepable fields added since: every member at its default
        assert set(added) <= set(SWEEPABLE_FIELDS) and set(expected.columns) <= set(got.columns), table
        for name in added:
            assert (got[name].astype(np.float32) == np.float32(getattr(Config(), name))).all(), (table, name)
        got = got[list(expected.columns)]
        assert len(got) == len(expected) or table == "episodes.csv", table  # another jax may end episodes elsewhere
        if same_jax:  # the same program of the same jax: the same numbers to the last digit written
            pd.testing.assert_frame_equal(got, expected, obj=table)
        else:
            numbers = got[[c for c in got.columns if c not in ("terminated",)]].astype(np.float64)
            assert np.isfinite(numbers.to_numpy()).all(), table
    assert not (run / "checkpoint.npz").exists()  # finished: params/ written, the checkpoint gone
    assert (run / "params").is_dir()
