"""Adding an environment is one registry entry: a toy one trains, evaluates and renders through the CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from flax import struct
from gymnax.environments import environment, spaces

import envs
from ddpg_jax import Config, ConfigError, evaluate, outputs, render, cli

GOAL = 0.5  # the point moves by 0.1 * action per step; the reward is minus its distance to the goal


@struct.dataclass
class PointState(environment.EnvState):
    x: jax.Array
    time: jax.Array


@struct.dataclass
class PointParams(environment.EnvParams):
    max_steps_in_episode: int = 20


class Point(environment.Environment[PointState, PointParams]):
    """A point on a line, starting at 0, pushed towards GOAL: the smallest continuous-control task."""

    @property
    def default_params(self) -> PointParams:
        return PointParams()

    def step_env(self, key, state, action, params):
        x = state.x + 0.1 * jnp.clip(action[0], -1.0, 1.0)
        state = PointState(x=x, time=state.time + 1)
        reward = -jnp.abs(x - GOAL)
        return self.get_obs(state), state, reward, jnp.bool_(False), {}

    def reset_env(self, key, params):
        state = PointState(x=jnp.float32(0.0), time=jnp.int32(0))
        return self.get_obs(state), state

    def get_obs(self, state, params=None, key=None):
        return jnp.array([state.x], jnp.float32)

    def is_terminated(self, state, params):
        return jnp.bool_(False)  # only gymnax's time limit ends an episode

    def action_space(self, params=None):
        return spaces.Box(-1.0, 1.0, (1,), jnp.float32)

    def observation_space(self, params=None):
        return spaces.Box(-jnp.inf, jnp.inf, (1,), jnp.float32)


class PointGym(gymnasium.Env):
    """The same point in Gymnasium, the reference ``python -m ddpg_jax.evaluate`` runs."""

    observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x = np.float32(0.0)
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.x = np.float32(self.x + np.float32(0.1) * np.clip(np.float32(action[0]), -1.0, 1.0))
        return np.array([self.x], np.float32), float(-abs(self.x - GOAL)), False, False, {}


def draw_point(env, states, width: int = 40, height: int = 10):
    """One frame per state: black, a white column where the point is, a red bar on top as long as the time."""
    frames = []
    for s in states:
        frame = np.zeros((height, width, 3), np.uint8)
        column = int(np.clip((float(s.x) + 1.0) / 2.0 * (width - 1), 0, width - 1))
        frame[:, column] = 255
        frame[0, : int(s.time), 0] = 255
        frames.append(frame)
    return frames


POINT = envs.EnvSpec("Point-v0", Point, solve_threshold=-1.0, gymnasium_id="PointGym-v0", render=draw_point, fps=10)

CONFIG = """
from ddpg_jax import Config
config = Config(env="Point-v0", total_steps=400, eval_every=200, hidden_sizes=(8, 8), batch_size=16, buffer_size=400,
                learning_starts=32, eval_episodes=1, noise="gaussian")
seeds = 2
"""


@pytest.fixture
def point_registered(monkeypatch):
    monkeypatch.setitem(envs.REGISTRY, POINT.id, POINT)
    monkeypatch.setitem(gymnasium.envs.registry, "PointGym-v0",
                        gymnasium.envs.registration.EnvSpec("PointGym-v0", entry_point=PointGym, max_episode_steps=20))


def test_unregistered_names_are_refused_with_the_known_ones():
    with pytest.raises(ConfigError, match="did you mean 'MountainCarContinuous-v0'"):
        Config(env="MountainCarContinuous")
    with pytest.raises(ValueError, match="already registered"):
        envs.register(envs.REGISTRY["Swimmer-v5"])


@pytest.mark.slow
def test_a_registered_toy_environment_trains_evaluates_and_renders(point_registered, tmp_path, capsys):
    (tmp_path / "cfg.py").write_text(CONFIG)
    out = tmp_path / "run"
    assert cli.main([str(tmp_path / "cfg.py"), "--out", str(out), "--quiet", "--no-compile-cache"]) == 0
    assert json.loads((out / "config.json").read_text())["solve_threshold"] == -1.0  # the entry's threshold
    assert "reached -1 at some evaluation" in (out / "summary.md").read_text()
    evals = pd.read_csv(out / "eval.csv")
    assert set(evals["length"]) == {20}  # the toy's own time limit

    assert evaluate.main([str(out), "--episodes", "1"]) == 0  # in the entry's Gymnasium reference
    assert "Gymnasium PointGym-v0 evaluation" in capsys.readouterr().out
    gym_returns = pd.read_csv(out / "gymnasium_eval.csv").set_index("member")["return"]
    final_jax = evals[evals["step"] == 400].set_index("member")["return"]
    # A deterministic task from a fixed start: Gymnasium and the JAX env give the final actor the same return.
    np.testing.assert_allclose(gym_returns.sort_index(), final_jax.sort_index(), rtol=1e-4)

    assert render.main([str(out), "--member", "1", "--every", "5"]) == 0  # with the entry's renderer
    from PIL import Image

    with Image.open(out / "member_1.gif") as gif:
        assert gif.n_frames == 5 and gif.size == (40, 10)  # the reset state and 20 steps, every 5th
        assert gif.info["duration"] == 1000 // 2  # the entry's 10 frames per second, every 5th frame


def test_threshold_and_gymnasium_id_come_from_the_entry(point_registered):
    assert outputs.solve_threshold("Point-v0") == -1.0
    assert evaluate.gymnasium_id("Point-v0") == "PointGym-v0"
    with pytest.raises(ValueError, match="no Gymnasium reference for 'brax:fast'"):
        evaluate.gymnasium_id("brax:fast")


def test_registering_again_from_the_same_source_is_allowed_from_another_is_not(monkeypatch):
    monkeypatch.setattr(envs, "REGISTRY", dict(envs.REGISTRY))
    monkeypatch.setattr(envs, "SOURCES", {})
    envs.register(POINT)
    assert envs.SOURCES["Point-v0"] == {"module": __name__}
    envs.register(POINT._replace(fps=20))  # this module again (a reload, a config file read twice): the new entry stands
    assert envs.REGISTRY["Point-v0"].fps == 20
    envs.SOURCES["Point-v0"] = {"file": "/elsewhere/cfg.py"}
    with pytest.raises(ValueError, match="already registered"):
        envs.register(POINT)


TESTS = Path(__file__).resolve().parent
BY_FILE = """
import envs
from point_env import POINT, register_gymnasium
from ddpg_jax import Config

envs.register(POINT)
register_gymnasium()
""" + CONFIG
BY_MODULE = "import point_env_registered  # registers Point-v0\n" + CONFIG


def _cli(*argv, cwd) -> subprocess.CompletedProcess:
    """A command in a new process, as a user runs it: nothing registered but what the run itself brings back."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(TESTS.parent), str(TESTS), os.environ.get("PYTHONPATH")]))}
    return subprocess.run([sys.executable, "-m", *argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
@pytest.mark.parametrize("config_text, source", [(BY_FILE, "file"), (BY_MODULE, "module")], ids=["registered-by-the-config-file", "by-a-module"])
def test_a_user_registered_environment_resumes_evaluates_and_renders_in_new_processes(tmp_path, config_text, source):
    (tmp_path / "cfg.py").write_text(config_text)
    out = tmp_path / "run"
    stopped = _cli("ddpg_jax.run", "cfg.py", "--out", str(out), "--quiet", "--time-limit", "1e-6", cwd=tmp_path)
    assert stopped.returncode == 130, stopped.stderr
    record = json.loads((out / "config.json").read_text())
    assert record["env_source"] == ({"file": str((tmp_path / "cfg.py").resolve())} if source == "file" else {"module": "point_env_registered"})
    for argv in (["ddpg_jax.run", "--resume", str(out), "--quiet"], ["ddpg_jax.evaluate", str(out), "--episodes", "1"],
                 ["ddpg_jax.render", str(out), "--member", "1", "--every", "5"]):
        done = _cli(*argv, cwd=tmp_path)
        assert done.returncode == 0 and "error" not in done.stderr, (argv, done.stderr)
    assert (out / "summary.csv").is_file() and (out / "gymnasium_eval.csv").is_file() and (out / "member_1.gif").is_file()

    record["env_source"] = {"module": "no_such_module_here"}
    (out / "config.json").write_text(json.dumps(record))
    done = _cli("ddpg_jax.evaluate", str(out), cwd=tmp_path)
    assert done.returncode == 2 and done.stderr == (
        f"error: cannot read {out / 'config.json'}: environment 'Point-v0' was registered by module 'no_such_module_here', "
        "which cannot be loaded here (ModuleNotFoundError: No module named 'no_such_module_here')\n"), done.stderr
