"""``--distributed`` with real processes: two ``python -m ddpg_jax.run`` on localhost, joined through jax.distributed
(the CPU's collectives), against one process with the same number of devices."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import xla_flags

CONFIG = """\
from ddpg_jax import PBT, Config, Perturb
config = Config(env="MountainCarContinuous-v0", total_steps=4_000, eval_every=500, eval_episodes=1, hidden_sizes=(16, 16),
                buffer_size=3_000, batch_size=32, learning_starts=200, random_steps=200, max_episode_steps=200)
sweep = {"ou_theta": [0.15, 0.3]}
seeds = 4
pbt = PBT(interval=1_000, fraction=0.25, fitness_window=1, seed=3, explore={"ou_theta": Perturb(0.05, 1.0), "actor_lr": Perturb(1e-5, 1e-2)})
"""
RESULT_FILES = ("eval.csv", "episodes.csv", "losses.csv", "summary.csv", "pbt.csv", "hyperparameters.csv", "divergence.csv")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(devices: int, **extra) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=xla_flags(f"--xla_force_host_platform_device_count={devices}"), **extra)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH", "")])
    return env


def _start(cwd: Path, argv: list, processes: int, devices: int = 1, port: int | None = None) -> list:
    """``processes`` copies of the command, process i in its own working directory ``cwd/pI`` (so a stray relative
    write would show), all pointed at one coordinator on localhost."""
    port = port or _free_port()
    started = []
    for i in range(processes):
        (cwd / f"p{i}").mkdir(exist_ok=True)
        env = _env(devices, DDPG_JAX_COORDINATOR=f"127.0.0.1:{port}", DDPG_JAX_NUM_PROCESSES=str(processes), DDPG_JAX_PROCESS_ID=str(i))
        started.append(subprocess.Popen([sys.executable, "-m", "ddpg_jax.run", *map(str, argv), "--distributed"], cwd=cwd / f"p{i}",
                                        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    return started


def _finish(started: list, timeout: float = 240) -> list:
    results = []
    for p in started:
        out, err = p.communicate(timeout=timeout)
        results.append((p.returncode, out, err))
    return results


def _same_results(a: Path, b: Path) -> None:
    for name in RESULT_FILES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    from ddpg_jax.checkpoint import load_params
    import jax

    pa, pb = load_params(a), load_params(b)
    assert jax.tree.structure(pa) == jax.tree.structure(pb)
    assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(pa), jax.tree.leaves(pb)))


@pytest.fixture(scope="module")
def one_process(tmp_path_factory) -> Path:
    """The population in one process with two devices: what every multi-process run below must equal."""
    root = tmp_path_factory.mktemp("one")
    (root / "cfg.py").write_text(CONFIG)
    done = subprocess.run([sys.executable, "-m", "ddpg_jax.run", "cfg.py", "--out", "run", "--quiet"], cwd=root, env=_env(2),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return root / "run"


@pytest.fixture(scope="module")
def stopped_after_one_chunk(tmp_path_factory) -> Path:
    """The same run in two processes, both stopped by ``--time-limit`` after the first chunk (a copy for each test)."""
    root = tmp_path_factory.mktemp("stopped")
    (root / "cfg.py").write_text(CONFIG)
    out = root / "two"
    stopped = _finish(_start(root, [root / "cfg.py", "--out", out, "--quiet", "--time-limit", "1e-6"], processes=2))
    assert [rc for rc, _, _ in stopped] == [130, 130], [err[-2000:] for _, _, err in stopped]
    assert "--resume" in stopped[0][2]
    return out


def _copy_of(run_dir: Path, tmp_path: Path) -> Path:
    out = tmp_path / "two"
    shutil.copytree(run_dir, out)
    return out


@pytest.mark.slow
def test_time_limit_stops_every_process_at_one_chunk_then_kill_9_and_resume_equal_one_process_and_only_process_0_writes(
        tmp_path, one_process, stopped_after_one_chunk):
    """Two processes stopped after their first chunk, resumed, one of them killed with SIGKILL, resumed again: the
    run equals one process's with two devices, PBT's copies across the processes included. Each of the three
    launches trains several chunks (an exploit step every other one) and only process 0 writes or reports."""
    out = _copy_of(stopped_after_one_chunk, tmp_path)
    meta = _checkpoint_meta(out)
    assert meta["chunks_done"] == 1  # both stopped after the first chunk: process 0's checkpoint is of that chunk

    # Resumed by two processes; process 1 killed with SIGKILL once a later chunk is checkpointed.
    resumed = _start(tmp_path, ["--resume", out, "--quiet"], processes=2)
    deadline = time.monotonic() + 200
    while _checkpoint_meta(out).get("chunks_done", 0) < 3 and resumed[0].poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert resumed[0].poll() is None, "the run finished before process 1 could be killed"
    os.kill(resumed[1].pid, signal.SIGKILL)
    rc0, _, err0 = _finish(resumed, timeout=200)[0]
    assert rc0 == 1 and len([line for line in err0.splitlines() if line.startswith("error:")]) == 1, err0[-2000:]
    assert "Traceback" not in err0
    assert 3 <= _checkpoint_meta(out)["chunks_done"] < 8  # the last checkpoint stands

    finished = _finish(_start(tmp_path, ["--resume", out, "--quiet"], processes=2))
    assert [rc for rc, _, _ in finished] == [0, 0], [err[-2000:] for _, _, err in finished]
    _same_results(out, one_process)
    assert len(pd.read_csv(out / "pbt.csv")) > 0  # PBT acted, the same on both processes, its copies across them
    record = json.loads((out / "config.json").read_text())
    assert len(record["environment"]["devices"]) == 2 and record["environment"]["processes"] == 2
    assert "results in" not in finished[1][1] and "## " not in finished[1][1]  # process 1 reports nothing: process 0 does
    assert "error" not in finished[1][2] and "warning" not in finished[1][2]
    assert "results in" in finished[0][1]
    assert not any((tmp_path / "p1").iterdir()) and not any((tmp_path / "p0").iterdir())  # nothing outside the run directory


@pytest.mark.slow
def test_a_run_of_two_processes_resumes_in_one_process(tmp_path, one_process, stopped_after_one_chunk):
    """Checkpoints hold only real members, so two processes' run can go on in one process with the same devices."""
    out = _copy_of(stopped_after_one_chunk, tmp_path)
    done = subprocess.run([sys.executable, "-m", "ddpg_jax.run", "--resume", str(out), "--quiet"], env=_env(2),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    _same_results(out, one_process)


def test_a_process_that_cannot_reach_the_coordinator_fails_in_one_line_within_its_timeout(tmp_path):
    (tmp_path / "cfg.py").write_text(CONFIG)
    env = _env(1, DDPG_JAX_COORDINATOR=f"127.0.0.1:{_free_port()}", DDPG_JAX_NUM_PROCESSES="2", DDPG_JAX_PROCESS_ID="1")
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "ddpg_jax.run", "cfg.py", "--out", "run", "--distributed", "--connect-timeout", "3"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert time.monotonic() - started < 60
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert lines[-1].startswith("error: could not join the cluster at 127.0.0.1:") and "within 3 s" in lines[-1]
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "run").exists()


def _checkpoint_meta(run_dir: Path) -> dict:
    try:
        from ddpg_jax.checkpoint import load_checkpoint_meta

        return load_checkpoint_meta(run_dir) or {}
    except Exception:  # being replaced right now: read it again next time
        return {}
