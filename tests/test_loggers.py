"""Live logging: a CLI run's TensorBoard event files and offline W&B run files, read back."""

from __future__ import annotations

import glob
import json
import shutil

import numpy as np
import pandas as pd
import pytest

from ddpg_jax import Config, loggers, make_population, run
from ddpg_jax.run_dir import foreign_paths
from ddpg_jax.outputs import bootstrap_mean_ci

CONFIG = """
from ddpg_jax import Config
config = Config(total_steps=400, eval_every=200, hidden_sizes=(8, 8), batch_size=16, buffer_size=400,
                learning_starts=32, max_episode_steps=100, eval_episodes=2)
sweep = {"tau": [0.01, 0.1]}
seeds = 2
name = "logged"
"""


def test_chunk_scalars_per_member_and_per_combination():
    population = make_population(Config(), {"tau": [0.01, 0.1]}, seeds=3)  # members 0-2: combination 0, 3-5: 1
    records = {
        "evaluations": {"member": np.repeat(np.arange(6), 2), "return": np.arange(12, dtype=np.float32)},
        "losses": {"member": np.arange(6), "step": np.full(6, 200), "critic_loss": np.array([1, 2, 3, 4, 5, np.nan]),
                   "q_mean": np.full(6, np.nan)},
    }
    scalars = loggers.chunk_scalars(records, population)
    assert scalars["eval/return/member_4"] == 8.5  # the mean of member 4's two episodes, 8 and 9
    mean, low, high = bootstrap_mean_ci(np.array([6.5, 8.5, 10.5]))
    assert (scalars["eval/return/combination_1/mean"], scalars["eval/return/combination_1/ci95_low"],
            scalars["eval/return/combination_1/ci95_high"]) == (mean, low, high)
    assert scalars["losses/critic_loss/combination_1/mean"] == 4.5  # NaN members are left out
    assert "losses/q_mean/combination_0/mean" not in scalars and np.isnan(scalars["losses/q_mean/member_0"])


def test_chunk_scalars_leave_diverged_members_out_of_the_combination_means():
    """As the summary does: a diverged seed keeps its own scalars but leaves its combination's mean and CI."""
    population = make_population(Config(), {"tau": [0.01, 0.1]}, seeds=3)  # members 0-2: combination 0, 3-5: 1
    records = {
        "evaluations": {"member": np.arange(6), "return": np.array([1.0, 2.0, -1e6, 4.0, 5.0, 6.0], np.float32)},
        "losses": {"member": np.arange(6), "step": np.full(6, 200), "critic_loss": np.array([1, 2, np.inf, 4, 5, 6.0])},
        "divergence": {"member": np.array([2]), "step": np.array([150])},  # member 2 diverged in this chunk
    }
    scalars = loggers.chunk_scalars(records, population, diverged=frozenset({5}))  # member 5 in an earlier chunk
    assert scalars["eval/return/member_2"] == -1e6 and scalars["eval/return/member_5"] == 6.0
    assert scalars["eval/return/combination_0/mean"] == 1.5 and scalars["eval/return/combination_0/seeds"] == 2
    assert scalars["eval/return/combination_1/mean"] == 4.5 and scalars["eval/return/combination_1/seeds"] == 2
    assert scalars["losses/critic_loss/combination_0/mean"] == 1.5
    assert scalars["eval/return/mean"] == 3.0  # the population's: members 0, 1, 3 and 4
    logged = []
    chunk_logger = loggers.ChunkLogger([type("L", (), {"log": lambda self, step, s: logged.append(s)})()], population)
    chunk_logger(600, {"env_steps": 200, "records": records, "diverged_members": [2, 5]})
    assert logged[0]["eval/return/combination_1/mean"] == 4.5


@pytest.fixture(scope="module")
def logged_run(tmp_path_factory):
    """One CLI run logged to TensorBoard and to an offline W&B run."""
    root = tmp_path_factory.mktemp("logged")
    (root / "cfg.py").write_text(CONFIG)
    out = root / "run"
    with pytest.MonkeyPatch.context() as patch:
        for name, value in {"WANDB_MODE": "offline", "WANDB_SILENT": "true", "WANDB_PROJECT": "tests",
                            "WANDB_CONFIG_DIR": str(root / "wandb-config"), "WANDB_CACHE_DIR": str(root / "wandb-cache"),
                            "WANDB_DATA_DIR": str(root / "wandb-data")}.items():
            patch.setenv(name, value)
        assert run.main([str(root / "cfg.py"), "--out", str(out), "--quiet", "--log", "tensorboard", "--log", "wandb"]) == 0
    return out


def _expected_scalars(run_dir) -> dict[tuple[str, int], float]:
    """What eval.csv and losses.csv say the logged scalars must be, per (tag, step)."""
    evals = pd.read_csv(run_dir / "eval.csv").groupby(["member", "step"])["return"].mean()
    losses = pd.read_csv(run_dir / "losses.csv").set_index(["member", "step"])
    want = {(f"eval/return/member_{m}", s): v for (m, s), v in evals.items()}
    for metric in ("critic_loss", "actor_loss", "q_mean"):
        want.update({(f"losses/{metric}/member_{m}", s): v for (m, s), v in losses[metric].items()})
    members = json.loads((run_dir / "config.json").read_text())["members"]
    combination_1 = [m["member"] for m in members if m["combination"] == 1]
    want[("eval/return/combination_1/mean", 400)] = evals.loc[combination_1, 400].mean()
    want.update({("eval/return/mean", s): evals.xs(s, level="step").mean() for s in (200, 400)})  # the population's
    return want


def test_tensorboard_event_files_hold_the_records_and_the_config(logged_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    events = EventAccumulator(str(logged_run / "tensorboard"))
    events.Reload()
    got = {(tag, e.step): e.value for tag in events.Tags()["scalars"] for e in events.Scalars(tag)}
    want = _expected_scalars(logged_run)
    assert want.keys() <= got.keys()
    np.testing.assert_allclose([got[k] for k in want], list(want.values()), rtol=1e-5)
    assert {s for _, s in got} == {200, 400}  # at each chunk's environment step
    start = events.PluginTagToContent("hparams")["_hparams_/session_start_info"]
    hparams = plugin_data_pb2.HParamsPluginData.FromString(start).session_start_info.hparams
    assert hparams["tau"].number_value == pytest.approx(0.01) and hparams["algorithm"].string_value == "ddpg"
    assert hparams["hidden_sizes"].string_value == "8,8" and json.loads(hparams["sweep"].string_value) == {"tau": [0.01, 0.1]}
    # The HParams dashboard's metric column shows the scalars of the metric's tag in the same run: they must be logged.
    experiment = plugin_data_pb2.HParamsPluginData.FromString(events.PluginTagToContent("hparams")["_hparams_/experiment"]).experiment
    (metric,) = [info.name.tag for info in experiment.metric_infos]
    assert metric in events.Tags()["scalars"] and [e.step for e in events.Scalars(metric)] == [200, 400]
    np.testing.assert_allclose([got[(metric, s)] for s in (200, 400)], [want[("eval/return/mean", s)] for s in (200, 400)], rtol=1e-5)
    text = events.Tensors("config/text_summary")[0].tensor_proto.string_val[0].decode()
    assert '"name": "logged"' in text


def test_offline_wandb_run_files_hold_the_records_and_the_config(logged_run):
    from wandb.proto import wandb_internal_pb2
    from wandb.sdk.internal import datastore

    (path,) = glob.glob(str(logged_run / "wandb" / "offline-run-*" / "run-*.wandb"))
    store = datastore.DataStore()
    store.open_for_scan(path)
    history, config, project = [], {}, None
    while (data := store.scan_data()) is not None:
        record = wandb_internal_pb2.Record.FromString(data)
        kind = record.WhichOneof("record_type")
        if kind == "history":
            row = {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in record.history.item}
            if "env_steps" in row:  # W&B adds rows of its own (system metrics, the run's end)
                history.append(row)
        elif kind == "run":
            config = {item.key: json.loads(item.value_json) for item in record.run.config.update}
            project = record.run.project
    assert project == "tests"
    assert config["name"] == "logged" and config["config"]["tau"] == 0.01 and config["seeds"] == 2
    assert [row["env_steps"] for row in history] == [200, 400]
    got = {(tag, row["env_steps"]): value for row in history for tag, value in row.items() if "/" in tag}
    want = _expected_scalars(logged_run)
    assert want.keys() <= got.keys()
    np.testing.assert_allclose([got[k] for k in want], list(want.values()), rtol=1e-5)


def test_force_replaces_a_run_that_logged(logged_run, tmp_path, capsys):
    """What --log writes (tensorboard/, wandb/) is part of a run directory: --force replaces such a run."""
    assert {"tensorboard", "wandb"} <= {p.name for p in logged_run.iterdir()}
    assert foreign_paths(logged_run) == []
    copy = tmp_path / "run"
    shutil.copytree(logged_run, copy, symlinks=True)  # the module's run stays as the other tests read it
    (tmp_path / "cfg.py").write_text(CONFIG)
    assert run.main([str(tmp_path / "cfg.py"), "--out", str(copy), "--force", "--quiet", "--log", "tensorboard"]) == 0
    assert "error" not in capsys.readouterr().err
    assert "wandb" not in {p.name for p in copy.iterdir()}  # replaced: this run logged to TensorBoard only
    assert glob.glob(str(copy / "tensorboard" / "events.out.tfevents.*"))
    assert foreign_paths(copy) == []


def test_a_missing_backend_is_one_error_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(loggers.BACKENDS, "wandb", "no_such_module_for_this_test")
    (tmp_path / "cfg.py").write_text(CONFIG)
    assert run.main([str(tmp_path / "cfg.py"), "--out", str(tmp_path / "run"), "--log", "wandb"]) == 2
    err = capsys.readouterr().err
    assert err == "error: --log wandb needs no_such_module_for_this_test: pip install \"ddpg-jax[wandb]\"\n"
    assert not (tmp_path / "run").exists()
