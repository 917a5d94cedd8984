"""Evaluation on the Gymnasium references and rendering, on a tiny finished run."""

import json
import os
from pathlib import Path

import gymnasium as gym
import jax
import numpy as np
import pandas as pd
import pytest

from ddpg_jax import evaluate, render
from ddpg_jax.checkpoint import load_params
from ddpg_jax.run import main as run_main
from ddpg_jax.run_spec import read_run_dir
from ddpg_jax.train import make_train

CONFIG = """
from ddpg_jax import Config
config = Config(total_steps=1000, eval_every=500, hidden_sizes=(16, 16), batch_size=32, buffer_size=1000,
                learning_starts=64, max_episode_steps=200, eval_episodes=1)
sweep = {"ou_theta": [0.1, 0.25]}
seeds = 2
"""


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("run")
    (root / "cfg.py").write_text(CONFIG)
    out = root / "run"
    assert run_main([str(root / "cfg.py"), "--out", str(out), "--quiet", "--no-compile-cache"]) == 0
    return out


def test_gymnasium_evaluation_matches_a_direct_rollout(run_dir):
    spec, _ = read_run_dir(run_dir)
    df = evaluate.evaluate_run(run_dir, episodes=2, members=[1, 3], seed=5)
    assert len(df) == 4 and set(df["member"]) == {1, 3}
    assert set(df["combination"]) == {0, 1} and np.all(df["length"] <= 200)
    # The batched lockstep evaluation equals a plain Gymnasium loop for one member and episode.
    trainer = make_train(spec.config)
    actor = jax.tree.map(lambda x: np.asarray(x)[3], load_params(run_dir)["actor"])
    env = gym.make("MountainCarContinuous-v0", max_episode_steps=200)
    obs, _ = env.reset(seed=5 + 2)  # member 3 is the second member asked for: its episodes start at seed + 2
    total, done = 0.0, False
    while not done:
        obs, r, te, tr, _ = env.step(np.asarray(trainer.act(actor, obs.astype(np.float32))))
        total, done = total + r, te or tr
    row = df[(df["member"] == 3) & (df["episode"] == 0)].iloc[0]
    assert row["return"] == pytest.approx(total, abs=1e-4)


def test_evaluate_cli_writes_tables_and_summary(run_dir, capsys):
    assert evaluate.main([str(run_dir), "--episodes", "1"]) == 0
    df = pd.read_csv(run_dir / "gymnasium_eval.csv")
    assert len(df) == 4 and {"return", "length", "terminated", "ou_theta", "seed"} <= set(df.columns)
    text = (run_dir / "gymnasium_summary.md").read_text()
    assert "gymnasium mean" in text and "in-JAX final eval" in text and "Wilson" in text
    summary = evaluate.summarise(df, run_dir, threshold=-1e9)  # every seed "solves": the interval's top is 1
    assert list(summary["solved"]) == [1.0, 1.0] and list(summary["solved high"]) == [1.0, 1.0]
    assert all(0 < summary["solved low"]) and all(summary["solved low"] < 1)  # 2 of 2 seeds: Wilson [0.34, 1]
    assert evaluate.main([str(run_dir), "--member", "9"]) == 2
    assert "member 9 does not exist" in capsys.readouterr().err


def _best_actor_is_final(params) -> list[bool]:
    """Per member: is the actor of its best in-JAX evaluation the final actor?"""
    final, best = jax.tree.leaves(params["actor"]), jax.tree.leaves(params["best_actor"])
    return [all(np.array_equal(a[m], b[m]) for a, b in zip(final, best)) for m in range(final[0].shape[0])]


def test_evaluate_best_actor(run_dir):
    """--actor best evaluates each member's best-evaluation actor, beside its in-JAX best eval."""
    assert evaluate.main([str(run_dir), "--episodes", "1", "--actor", "best"]) == 0
    best_df = pd.read_csv(run_dir / "gymnasium_eval_best.csv").set_index("member")
    final_df = evaluate.evaluate_run(run_dir, episodes=1).set_index("member")  # same seeds as the CLI's default
    assert len(best_df) == 4
    same_actor = _best_actor_is_final(load_params(run_dir))
    assert not all(same_actor)  # some member's best evaluation was not its last: the two actors differ there
    for m in range(4):  # deterministic actors on the same episodes: equal returns exactly when the actors are equal
        assert (best_df.loc[m, "return"] == final_df.loc[m, "return"]) == same_actor[m], m
    best = evaluate.summarise(best_df.reset_index(), run_dir, 90.0, "best")["in-JAX best eval"]
    final = evaluate.summarise(final_df.reset_index(), run_dir, 90.0, "final")["in-JAX final eval"]
    assert np.all(best.to_numpy() >= final.to_numpy())
    assert "in-JAX best eval" in (run_dir / "gymnasium_summary_best.md").read_text()


def test_policy_is_the_hidden_old_name_of_actor(run_dir, capsys):
    """Commands written before --actor still run (--policy best is --actor best); --help names only --actor."""
    import argparse

    parser = argparse.ArgumentParser()
    evaluate.add_actor_argument(parser, best="its best")
    assert parser.parse_args([]).actor == "final" and parser.parse_args(["--policy", "best"]).actor == "best"
    assert "--actor" in parser.format_help() and "--policy" not in parser.format_help()
    assert parser.parse_args(["--actor", "final", "--policy", "best"]).actor == "best"  # the last one given wins, as for any option
    with pytest.raises(SystemExit):
        parser.parse_args(["--policy", "worst"])
    capsys.readouterr()
    assert evaluate.main([str(run_dir), "--episodes", "1", "--member", "0", "--policy", "best"]) == 0
    assert "(best actor)" in (run_dir / "gymnasium_summary_best.md").read_text()


def test_a_run_written_under_old_field_names_still_evaluates_and_renders(run_dir, tmp_path, capsys):
    """A config.json that says members_per_chunk (the old name of members_per_slice) is read under the new name."""
    import shutil

    old = tmp_path / "old_run"
    shutil.copytree(run_dir, old)
    record = json.loads((old / "config.json").read_text())
    record["config"] = {("members_per_chunk" if k == "members_per_slice" else k): v for k, v in record["config"].items()}
    record["config"]["members_per_chunk"] = 3  # slices do not change an evaluation; a value other than the default shows it is read
    record["memory_plan"] = {k.replace("members_per_slice", "members_per_chunk"): v for k, v in record["memory_plan"].items()}
    (old / "config.json").write_text(json.dumps(record))
    assert "members_per_slice" not in json.dumps(record)
    spec, migrated = read_run_dir(old)
    assert spec.config.members_per_slice == 3 and "members_per_chunk" not in json.dumps(migrated)
    assert migrated["memory_plan"]["requested_members_per_slice"] == record["memory_plan"]["requested_members_per_chunk"]
    assert evaluate.main([str(old), "--episodes", "1", "--member", "1"]) == 0
    assert "error" not in capsys.readouterr().err
    assert render.main([str(old), "--member", "1", "--steps", "4", "--every", "2"]) == 0
    assert (old / "member_1.gif").is_file()


def test_evaluate_refuses_zero_episodes(run_dir, capsys):
    assert evaluate.main([str(run_dir), "--episodes", "0"]) == 2
    assert "--episodes must be >= 1" in capsys.readouterr().err


def test_render_best_actor_rolls_out_the_best_actor(run_dir, tmp_path):
    spec, _ = read_run_dir(run_dir)
    params = load_params(run_dir)
    member = _best_actor_is_final(params).index(False)
    totals = {actor: render.render_member(run_dir, member, tmp_path / f"{actor}.gif", steps=60, every=30, actor=actor)[1]
              for actor in ("final", "best")}
    _, best_total = render.rollout(make_train(spec.config), jax.tree.map(lambda x: np.asarray(x)[member], params["best_actor"]), 60, 0)
    assert totals["best"] == pytest.approx(best_total) and totals["best"] != totals["final"]


def test_render_mountain_car_gif(run_dir, tmp_path):
    from PIL import Image

    path, total = render.render_member(run_dir, member=0, out=tmp_path / "car.gif", steps=60, every=3)
    with Image.open(path) as img:
        assert img.n_frames == 21  # the reset state and 60 steps, every 3rd
        frame = np.asarray(img.convert("RGB"))
    assert frame.shape == (320, 480, 3) and frame.std() > 5  # something was drawn
    assert np.isfinite(total)
    assert render.main([str(run_dir), "--member", "7"]) == 2


def test_gl_backend_is_probed_not_assumed(monkeypatch):
    # A private environment: use_gl_backend writes to it.
    monkeypatch.setattr(os, "environ", {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")})
    monkeypatch.setattr(render, "GL_LIBRARIES", {"egl": ("libno-such-egl.so",), "osmesa": ("libno-such-osmesa.so",)})
    assert render.default_gl_backend() is None
    assert render.use_gl_backend() is None and "MUJOCO_GL" not in os.environ  # mujoco still imports
    monkeypatch.setattr(render, "GL_LIBRARIES", {"egl": ("libno-such-egl.so",), "osmesa": ("libc.so.6",)})
    assert render.use_gl_backend() == "osmesa" and os.environ["MUJOCO_GL"] == os.environ["PYOPENGL_PLATFORM"] == "osmesa"
    os.environ["MUJOCO_GL"] = "egl"
    assert render.default_gl_backend() == "egl"  # the user's choice stands


def _gl_env() -> dict | None:
    """This environment pointed at the headless OpenGL found here; None if there is none."""
    backend = render.default_gl_backend()
    return None if backend is None else dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)


def _gl_available() -> bool:
    import subprocess
    import sys

    code = "import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); r = mujoco.Renderer(m, 8, 8); r.render()"
    env = _gl_env()
    return env is not None and subprocess.run([sys.executable, "-c", code], env=env, capture_output=True).returncode == 0


@pytest.mark.slow
@pytest.mark.skipif(not _gl_available(), reason="no OpenGL for MuJoCo here (install libosmesa6); .ci/run installs it")
def test_render_swimmer_frames_with_mujoco(tmp_path):
    import subprocess
    import sys

    code = f"""
import json, jax, numpy as np
from ddpg_jax import Config, make_population, make_train, member_keys
from ddpg_jax.render import rollout, swimmer_frames, write_video
cfg = Config(env="Swimmer-v5", hidden_sizes=(8, 8))
trainer, pop = make_train(cfg), make_population(cfg)
actor = jax.tree.map(lambda x: x[0], trainer.init(member_keys(pop.seeds), pop.hparams).members.agent.actor)
states, total = rollout(trainer, actor, steps=10)
frames = swimmer_frames(trainer.env, states, width=64, height=48)
write_video(frames, r"{tmp_path / 'swim.gif'}")
print(json.dumps(dict(n=len(frames), shape=list(frames[0].shape), std=float(np.std(frames[0])))))
"""
    out = subprocess.run([sys.executable, "-c", code], env=_gl_env(), capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["n"] == 11 and result["shape"] == [48, 64, 3] and result["std"] > 1.0  # the scene was drawn
    assert (tmp_path / "swim.gif").stat().st_size > 0


LONG_NAME = "x" * 300  # more than any filesystem's NAME_MAX (255 bytes on Linux)


def test_evaluate_and_render_check_the_paths_they_are_given(run_dir, tmp_path, capsys):
    for main in (evaluate.main, render.main):
        assert main([str(tmp_path / LONG_NAME)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: run directory ") and "is 300 bytes long; this filesystem allows 255" in err and err.count("\n") == 1, err
    assert render.main([str(run_dir), "--out", str(tmp_path / "videos" / LONG_NAME / "m.gif")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --out ") and "is 300 bytes long" in err and err.count("\n") == 1, err
    assert not (tmp_path / "videos").exists()


def test_evaluate_leaves_diverged_members_out_as_the_summary_does(run_dir, tmp_path, capsys):
    """Members 1 and 3 diverged in training (divergence.csv): they are not evaluated, and the summary says so."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    pd.DataFrame({"member": [1, 3], "combination": [0, 1], "seed": [1, 1], "ou_theta": [0.1, 0.25], "step": [500, 1000]}).to_csv(
        run / "divergence.csv", index=False)
    assert evaluate.main([str(run), "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert "Left out: 2 of 4 members, which diverged in training (see divergence.csv): 1, 3." in out
    rows = pd.read_csv(run / "gymnasium_eval.csv")
    assert rows["member"].tolist() == [0, 0, 2, 2] and rows["episode"].tolist() == [0, 1, 0, 1]
    for column in ("member", "combination", "seed", "episode", "length"):
        assert rows[column].dtype == np.int64, column  # written as 0, not 0.0
    summary = (run / "gymnasium_summary.md").read_text()
    assert "| diverged |" in summary.replace("|   diverged |", "| diverged |") or "diverged" in summary
    table = evaluate.summarise(rows, run, 90.0, "final", [0, 1])
    assert table["seeds"].tolist() == [1, 1] and table["diverged"].tolist() == [1, 1]
    assert table["gymnasium mean"].tolist() == [rows[rows.member == 0]["return"].mean(), rows[rows.member == 2]["return"].mean()]
    assert evaluate.main([str(run), "--member", "1"]) == 2
    assert "every member asked for (1) diverged in training" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("corrupt, tool", [("_METADATA", "evaluate"), ("manifest.ocdbt", "render"), ("d", "evaluate")])
def test_corrupt_params_are_one_line_and_nothing_more(run_dir, tmp_path, corrupt, tool):
    """In a new process, as a user runs it: one error line, no orbax or asyncio noise as the process ends.

    Each part of orbax's layout is corrupted once, and each tool meets at least one (both read the parameters through
    ``evaluate.load_actor``)."""
    import shutil
    import subprocess
    import sys

    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    target = run / "params" / corrupt
    for path in sorted(target.iterdir()) if target.is_dir() else [target]:
        path.write_bytes(b"\xf9 not what orbax wrote")
    done = subprocess.run([sys.executable, "-m", f"ddpg_jax.{tool}", str(run), "--episodes" if tool == "evaluate" else "--steps", "1"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(f"error: the saved parameters in {run / 'params'} are unreadable (") and done.stderr.count("\n") == 1, done.stderr


def test_best_member_is_picked_by_the_in_jax_evaluation_and_read_on_gymnasium(run_dir, capsys, tmp_path):
    """experiments/best_member.py: the member with the best final in-JAX evaluation, and its own Gymnasium mean."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "experiments" / "best_member.py"
    spec = importlib.util.spec_from_file_location("best_member", path)
    best_member = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(best_member)
    assert evaluate.main([str(run_dir), "--episodes", "2"]) == 0
    row = best_member.best_member(run_dir)
    evaluations = pd.read_csv(run_dir / "eval.csv")
    final = evaluations[evaluations["step"] == evaluations["step"].max()].groupby("member")["return"].mean()
    assert row["best member"] == final.idxmax() and row["in-JAX final eval"] == final.max()
    gymnasium = pd.read_csv(run_dir / "gymnasium_eval.csv")
    assert row["its Gymnasium return"] == gymnasium[gymnasium["member"] == row["best member"]]["return"].mean()
    assert row["best of any member"] == gymnasium.groupby("member")["return"].mean().max()
    figure = tmp_path / "picks.png"
    assert best_member.main(["--group", "a", str(run_dir), "--group", "b", str(run_dir), "--plot", str(figure)]) == 0
    assert figure.read_bytes().startswith(b"\x89PNG")
    assert best_member.main(["--group", "a", str(run_dir / "missing")]) == 2
    assert "error:" in capsys.readouterr().err
