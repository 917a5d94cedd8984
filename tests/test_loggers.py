"""Live logging: a CLI run's TensorBoard event files and offline W&B run files, read back."""

from __future__ import annotations

import glob
import json
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

import wandb_files
from ddpg_jax import Config, loggers, make_population, cli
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
    chunk_logger = loggers.ChunkLogger([type("L", (), {"log": lambda self, point, s: logged.append(s)})()], population)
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
        assert cli.main([str(root / "cfg.py"), "--out", str(out), "--quiet", "--log", "tensorboard", "--log", "wandb"]) == 0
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


@pytest.mark.slow  # a whole logged CLI run (the module fixture)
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


@pytest.mark.slow  # a whole logged CLI run (the module fixture)
def test_offline_wandb_run_files_hold_the_records_and_the_config(logged_run):
    (path,) = glob.glob(str(logged_run / "wandb" / "offline-run-*" / "run-*.wandb"))
    (run_record,) = wandb_files.run_records(path)
    config = {item.key: json.loads(item.value_json) for item in run_record.config.update}
    assert run_record.project == "tests"
    assert run_record.run_id == json.loads((logged_run / "config.json").read_text())["log"]["wandb_run_id"]  # the id a resume continues
    assert config["name"] == "logged" and config["config"]["tau"] == 0.01 and config["seeds"] == 2
    history = [row for row in wandb_files.history(path) if "env_steps" in row]  # W&B adds rows of its own (system metrics, the end)
    assert [(row["_step"], row["env_steps"]) for row in history] == [(1, 200), (2, 400)]  # W&B step: the chunk of the run
    got = {(tag, row["env_steps"]): value for row in history for tag, value in row.items() if "/" in tag}
    want = _expected_scalars(logged_run)
    assert want.keys() <= got.keys()
    np.testing.assert_allclose([got[k] for k in want], list(want.values()), rtol=1e-5)


@pytest.mark.slow  # a whole logged CLI run (the module fixture)
def test_force_replaces_a_run_that_logged(logged_run, tmp_path, capsys):
    """What --log writes (tensorboard/, wandb/) is part of a run directory: --force replaces such a run."""
    assert {"tensorboard", "wandb"} <= {p.name for p in logged_run.iterdir()}
    assert foreign_paths(logged_run) == []
    copy = tmp_path / "run"
    shutil.copytree(logged_run, copy, symlinks=True)  # the module's run stays as the other tests read it
    (tmp_path / "cfg.py").write_text(CONFIG)
    assert cli.main([str(tmp_path / "cfg.py"), "--out", str(copy), "--force", "--quiet", "--log", "tensorboard"]) == 0
    assert "error" not in capsys.readouterr().err
    assert "wandb" not in {p.name for p in copy.iterdir()}  # replaced: this run logged to TensorBoard only
    assert glob.glob(str(copy / "tensorboard" / "events.out.tfevents.*"))
    assert foreign_paths(copy) == []


def test_a_missing_backend_is_one_error_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(loggers.BACKENDS, "wandb", "no_such_module_for_this_test")
    (tmp_path / "cfg.py").write_text(CONFIG)
    assert cli.main([str(tmp_path / "cfg.py"), "--out", str(tmp_path / "run"), "--log", "wandb"]) == 2
    err = capsys.readouterr().err
    assert err == "error: --log wandb needs no_such_module_for_this_test: pip install \"ddpg-jax[wandb]\"\n"
    assert not (tmp_path / "run").exists()


def test_the_log_choice_is_the_runs_and_a_resume_keeps_it_unless_told():
    assert cli.log_choice(["tensorboard"], None) == {"backends": ["tensorboard"]}
    first = cli.log_choice(["wandb", "tensorboard", "wandb"], None)
    assert first["backends"] == ["wandb", "tensorboard"] and len(first["wandb_run_id"]) == 8
    assert cli.log_choice([], first) == first  # --resume without --log: as the run did, the same W&B run
    assert cli.log_choice(["none"], first) == {"backends": [], "wandb_run_id": first["wandb_run_id"]}  # stopped; the id stays
    assert cli.log_choice(["wandb"], {"backends": [], "wandb_run_id": first["wandb_run_id"]}) == {**first, "backends": ["wandb"]}
    assert cli.log_choice([], None) == {"backends": []}
    with pytest.raises(cli.UsageError, match="--log none cannot be combined with --log tensorboard"):
        cli.log_choice(["none", "tensorboard"], None)


FOUR_CHUNKS = CONFIG.replace("total_steps=400", "total_steps=800")  # 4 members, 4 chunks: steps 200, 400, 600, 800
STEPS = [200, 400, 600, 800]


def _event_steps(folder) -> dict[str, list[int]]:
    """Each scalar tag's steps as TensorBoard's own reader gives them (what it purged left out)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(folder))
    events.Reload()
    return {tag: [e.step for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]}


def _wandb_env(root) -> dict:
    return {"WANDB_MODE": "offline", "WANDB_SILENT": "true", "WANDB_PROJECT": "tests", "WANDB_CONFIG_DIR": str(root / "wandb-config"),
            "WANDB_CACHE_DIR": str(root / "wandb-cache"), "WANDB_DATA_DIR": str(root / "wandb-data")}


@pytest.mark.slow
def test_a_resume_continues_the_runs_logging_each_step_once(tmp_path, capsys, monkeypatch):
    """Ctrl-C after chunk 2 of 4 with --checkpoint-every 3 (no checkpoint yet): the hint keeps --log, the resume (given
    no --log) logs again, and chunks 1-2, logged twice, are each one step in the event files and in the W&B run."""
    class CtrlCAfterTwoChunks(cli.ProgressBar):
        calls = 0

        def __call__(self, step, metrics):
            type(self).calls += 1
            if self.calls == 2:
                raise KeyboardInterrupt

    for name, value in _wandb_env(tmp_path).items():
        monkeypatch.setenv(name, value)
    (tmp_path / "cfg.py").write_text(FOUR_CHUNKS)
    out = tmp_path / "run"
    with monkeypatch.context() as patch:
        patch.setattr(cli, "ProgressBar", CtrlCAfterTwoChunks)
        argv = [str(tmp_path / "cfg.py"), "--out", str(out), "--log", "tensorboard", "--log", "wandb", "--checkpoint-every", "3"]
        assert cli.main(argv) == 130
    err = capsys.readouterr().err
    assert f"continue with: python -m ddpg_jax.run --resume {out} (it logs to tensorboard and wandb again, each step once; add --log none to stop)" in err
    assert json.loads((out / "config.json").read_text())["log"]["backends"] == ["tensorboard", "wandb"]
    assert {tag: steps for tag, steps in _event_steps(out / "tensorboard").items()}["eval/return/mean"] == [200, 400]

    assert cli.main(["--resume", str(out), "--quiet"]) == 0
    steps = _event_steps(out / "tensorboard")
    assert steps and all(s == STEPS for s in steps.values()), steps
    want = _expected_scalars(out)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(out / "tensorboard"))
    events.Reload()
    got = {(tag, e.step): e.value for tag in events.Tags()["scalars"] for e in events.Scalars(tag)}
    np.testing.assert_allclose([got[k] for k in want], list(want.values()), rtol=1e-5)
    assert len(events.Tensors("config/text_summary")) == 1  # the run's header once, not once per process

    files = sorted(glob.glob(str(out / "wandb" / "offline-run-*" / "run-*.wandb")))
    assert len(files) == 2 and len({r.run_id for f in files for r in wandb_files.run_records(f)}) == 1  # one W&B run, resumed
    by_step = {}
    for f in files:
        for row in wandb_files.history(f):
            if "env_steps" in row:  # a step logged again is the same row (but for when it was sent): W&B keeps it once
                row = {k: v for k, v in row.items() if k not in ("_runtime", "_timestamp")}
                assert by_step.setdefault(row["_step"], row) == row
    assert sorted(by_step) == [1, 2, 3, 4] and [by_step[k]["env_steps"] for k in (1, 2, 3, 4)] == STEPS


# A command line that SIGKILLs itself just before or just after the checkpoint written after chunk KILL_AT of the run.
KILLED_AT_A_CHECKPOINT = """
import os, signal, sys
from ddpg_jax import checkpoint, cli
kill_at, when = int(sys.argv[1]), sys.argv[2]
save = checkpoint.save_checkpoint

def save_or_die(directory, arrays, meta):
    if meta["slice"] * meta["num_chunks"] + meta["chunks_done"] == kill_at:
        if when == "before":
            os.kill(os.getpid(), signal.SIGKILL)
        save(directory, arrays, meta)
        os.kill(os.getpid(), signal.SIGKILL)
    return save(directory, arrays, meta)

checkpoint.save_checkpoint = save_or_die
sys.exit(cli.main(sys.argv[3:]))
"""


@pytest.mark.slow
@pytest.mark.parametrize("members_per_slice, every, kill_at, when", [
    (0, 1, 2, "before"),  # chunk 2 logged, its checkpoint never written
    (0, 1, 2, "after"),  # chunk 2 logged and checkpointed, killed before chunk 3
    (0, 3, 3, "before"),  # chunks 1-3 logged, none checkpointed
    (2, 1, 6, "before"),  # two slices: chunk 2 of the second logged, not checkpointed
], ids=["k1-before-checkpoint", "k1-after-checkpoint", "k3-before-checkpoint", "slices-before-checkpoint"])
def test_killed_anywhere_and_resumed_the_event_files_hold_each_step_once(tmp_path, members_per_slice, every, kill_at, when):
    (tmp_path / "cfg.py").write_text(FOUR_CHUNKS.replace("eval_episodes=2)", f"eval_episodes=2, members_per_slice={members_per_slice})"))
    out = tmp_path / "run"
    env = dict(os.environ)  # conftest's JAX_COMPILATION_CACHE_DIR included
    killed = subprocess.run([sys.executable, "-c", KILLED_AT_A_CHECKPOINT, str(kill_at), when, str(tmp_path / "cfg.py"), "--out", str(out),
                             "--quiet", "--log", "tensorboard", "--checkpoint-every", str(every)], capture_output=True, text=True, timeout=600, env=env)
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert cli.main(["--resume", str(out), "--quiet"]) == 0
    folders = [out / "tensorboard"] if members_per_slice == 0 else [out / "tensorboard" / f"slice_{k}" for k in (0, 1)]
    for folder in folders:
        steps = _event_steps(folder)
        assert steps and all(s == STEPS for s in steps.values()), (folder, steps)
    want = {k: v for k, v in _expected_scalars(out).items() if "combination" not in k[0] and k[0] != "eval/return/mean"}  # per member
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    got = {}
    for folder in folders:
        events = EventAccumulator(str(folder))
        events.Reload()
        got.update({(tag, e.step): e.value for tag in events.Tags()["scalars"] for e in events.Scalars(tag) if "member_" in tag})
    assert want.keys() == got.keys()
    np.testing.assert_allclose([got[k] for k in want], list(want.values()), rtol=1e-5)
