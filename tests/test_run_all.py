"""experiments/run_all.py: runs experiments side by side, resumes interrupted ones, evaluates on Gymnasium."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("run_all", ROOT / "experiments" / "run_all.py")
run_all = importlib.util.module_from_spec(spec)
spec.loader.exec_module(run_all)

TINY = """
from ddpg_jax import Config
config = Config(total_steps=600, eval_every=300, eval_episodes=1, hidden_sizes=(16, 16), batch_size=32,
                buffer_size=1_000, learning_starts=64, max_episode_steps=100)
seeds = 2
"""


def test_every_experiment_file_exists():
    for name, (file, _) in run_all.EXPERIMENTS.items():
        assert (ROOT / "experiments" / file).is_file(), name
    for runs, _, _ in run_all.COMPARISONS.values():
        assert set(runs) <= set(run_all.EXPERIMENTS)


@pytest.mark.parametrize("name", sorted(run_all.EXPERIMENTS))
def test_every_experiment_loads_with_its_arguments(name):
    """Each run's config file and its extra --set arguments make a valid population."""
    from ddpg_jax import config_file, cli

    file, extra = run_all.EXPERIMENTS[name]
    args = cli.build_parser().parse_args([str(ROOT / "experiments" / file), *extra])  # the CLI's own parsing
    spec = config_file.apply_overrides(config_file.load_config_file(args.config_file), config_file.parse_assignments(args.assignments), args.seeds)
    assert spec.population().size >= max(8, spec.seeds)  # full size: no run of a handful of members by mistake


def test_interrupted_runs_are_resumed(tmp_path, monkeypatch):
    monkeypatch.setitem(run_all.EXPERIMENTS, "x", ("x.py", ["--set", "tau=0.5"]))
    (tmp_path / "x").mkdir()
    assert run_all.status(tmp_path / "x") == "new"
    assert "--set" in run_all.command("x", tmp_path)
    (tmp_path / "x" / "config.json").write_text("{}")
    assert run_all.status(tmp_path / "x") == "interrupted"
    assert run_all.command("x", tmp_path)[-3:] == ["--resume", str(tmp_path / "x"), "--quiet"]
    monkeypatch.setitem(run_all.EXPERIMENTS, "x", ("x.py", ["--set", "tau=0.5", "--checkpoint-every", "2"]))
    assert run_all.command("x", tmp_path)[-5:] == ["--resume", str(tmp_path / "x"), "--quiet", "--checkpoint-every", "2"]
    assert run_all.command("x", tmp_path, time_limit=90)[-2:] == ["--time-limit", "90"]


def test_overrides_reach_new_runs_only(tmp_path, monkeypatch):
    """``--seeds``/``--set`` of run_all go to every new run after its own arguments (so they
    win), and never to a resumed one, which continues with the settings it started with."""
    monkeypatch.setitem(run_all.EXPERIMENTS, "x", ("x.py", ["--set", "tau=0.5"]))
    overrides = ("--seeds", "4", "--set", "hidden_sizes=64,64")
    cmd = run_all.command("x", tmp_path, overrides=overrides)
    assert cmd[cmd.index("tau=0.5") + 1 :][: len(overrides)] == list(overrides)
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "config.json").write_text("{}")
    assert not set(overrides) & set(run_all.command("x", tmp_path, overrides=overrides))
    from ddpg_jax import config_file, cli  # the CLI parses them as it parses its own

    args = cli.build_parser().parse_args([str(ROOT / "experiments" / "fig10_swimmer_theta_sigma.py"), *overrides])
    spec = config_file.apply_overrides(config_file.load_config_file(args.config_file), config_file.parse_assignments(args.assignments), args.seeds)
    assert spec.seeds == 4 and spec.config.hidden_sizes == (64, 64)


@pytest.mark.slow
def test_runs_two_at_once_and_evaluates_on_gymnasium(tmp_path, monkeypatch):
    (tmp_path / "tiny.py").write_text(TINY)
    monkeypatch.setattr(run_all, "EXPERIMENTS", {"a": (str(tmp_path / "tiny.py"), []),
                                                 "b": (str(tmp_path / "tiny.py"), ["--set", "tau=0.05"])})
    monkeypatch.setattr(run_all, "COMPARISONS", {"ab": (["a", "b"], "A,B", "tiny")})
    out = tmp_path / "report"
    assert run_all.main(["--out", str(out), "--parallel", "2", "--episodes", "1", "--evaluate-best",
                         "--bundle", str(tmp_path / "back" / "runs.tar.gz")]) == 0
    for name, tau in [("a", 0.01), ("b", 0.05)]:
        assert run_all.status(out / name) == "done"
        assert json.loads((out / name / "config.json").read_text())["config"]["tau"] == pytest.approx(tau)
        assert "Gymnasium" in (out / name / "gymnasium_summary.md").read_text()
        assert "best" in (out / name / "gymnasium_summary_best.md").read_text()
    import tarfile

    with tarfile.open(tmp_path / "back" / "runs.tar.gz") as tar:
        names = tar.getnames()
    assert {"a/summary.csv", "b/gymnasium_eval_best.csv"} <= set(names) and not any("/params" in n for n in names)
    assert (out / "ab.png").stat().st_size > 0
    # a second call finds everything done and runs nothing
    before = (out / "a" / "summary.csv").stat().st_mtime_ns
    assert run_all.main(["--out", str(out), "--episodes", "1"]) == 0
    assert (out / "a" / "summary.csv").stat().st_mtime_ns == before
    # each run's training time and the total, from timings.json
    seconds = {n: json.loads((out / n / "timings.json").read_text())["run"]["chunks"] for n in ("a", "b")}
    table = run_all.timing_table(["a", "b"], out, {})
    assert f"| a | done | - | {seconds['a']:,.0f} s | 1,200 | 1 |" in table
    assert f"| total | | | {seconds['a'] + seconds['b']:,.0f} s | | |" in table


def test_the_timing_table_counts_every_call_of_a_resumed_run(tmp_path):
    """A run stopped by --time-limit and resumed twice: its training time is the three calls' together."""
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "summary.csv").write_text("")
    calls = [{"chunks": 100.0, "agent_steps_trained": 10}, {"chunks": 200.0, "agent_steps_trained": 20},
             {"chunks": 50.0, "agent_steps_trained": 5}]
    from ddpg_jax.resume import run_timings

    (tmp_path / "x" / "timings.json").write_text(json.dumps({**calls[-1], "run": run_timings(calls)}))
    assert run_all.training_time(tmp_path / "x") == (350.0, 35, 3)
    assert "| x | done | 0 | 350 s | 35 | 3 |" in run_all.timing_table(["x", "y"], tmp_path, {"x": 0})
    assert "| y | new | - | - | - | - |" in run_all.timing_table(["x", "y"], tmp_path, {"x": 0})


@pytest.mark.slow
def test_a_finished_run_is_handed_on_before_the_next_one_trains(tmp_path, monkeypatch):
    (tmp_path / "tiny.py").write_text(TINY)
    monkeypatch.setattr(run_all, "EXPERIMENTS", {"a": (str(tmp_path / "tiny.py"), []), "b": (str(tmp_path / "tiny.py"), [])})
    seen = []
    codes = run_all.run_experiments(["a", "b"], tmp_path, parallel=1, time_limit=None,
                                    on_done=lambda name: seen.append((name, run_all.status(tmp_path / "b"))))
    assert codes == {"a": 0, "b": 0}
    assert seen == [("a", "new"), ("b", "done")]  # a's evaluation could start while b had not begun


def test_unknown_experiment_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        run_all.main(["--out", str(tmp_path), "--only", "fig99"])
    assert e.value.code == 2 and "unknown experiment 'fig99'" in capsys.readouterr().err


@pytest.mark.slow
def test_a_chain_of_time_limited_calls_gives_the_unbroken_runs_tables(tmp_path, monkeypatch):
    """What a GPU session chains across its commands (benchmarks/gpu_session.py's training parts): each call of run_all
    stops its runs at a time limit, with a checkpoint, and the next call resumes them; the tables are the unbroken run's."""
    (tmp_path / "tiny.py").write_text(TINY)
    monkeypatch.setattr(run_all, "EXPERIMENTS", {"a": (str(tmp_path / "tiny.py"), [])})
    monkeypatch.setattr(run_all, "COMPARISONS", {})
    assert run_all.main(["--out", str(tmp_path / "whole"), "--episodes", "1"]) == 0
    chained, calls = tmp_path / "chained", 0
    while run_all.status(chained / "a") != "done":
        run_all.main(["--out", str(chained), "--episodes", "1", "--time-limit", "0.001"])  # stops after each chunk
        calls += 1
        assert calls <= 3
    assert calls == 2  # the first call stopped after its first chunk of two, the second finished it
    for name in ("episodes.csv", "eval.csv", "losses.csv", "summary.csv", "gymnasium_eval.csv"):
        assert (chained / "a" / name).read_text() == (tmp_path / "whole" / "a" / name).read_text(), name
    assert json.loads((chained / "a" / "timings.json").read_text())["run"]["calls"] == 2


def test_run_status_is_the_one_answer_to_is_this_run_finished(tmp_path):
    """new, then interrupted once config.json exists, done only when the results are written and the checkpoint gone
    (a run killed between the two is resumed, which writes its results again); the names are the writers' own."""
    from ddpg_jax import checkpoint, outputs, run_spec
    from ddpg_jax.run_files import run_status

    run = tmp_path / "run"
    run.mkdir()
    assert run_status(run) == "new"
    (run / run_spec.CONFIG_FILE).write_text("{}")
    assert run_status(run) == "interrupted"
    checkpoint.save_checkpoint(run, {}, {})
    outputs.table_csv(run, "summary").write_text("combination\n")
    assert run_status(run) == "interrupted"
    checkpoint.remove_checkpoint(run)
    assert run_status(run) == "done"


def test_the_bundle_holds_the_runs_without_checkpoints_or_params(tmp_path):
    import tarfile

    for name in ("a", "b"):
        (tmp_path / name / "params" / "actor").mkdir(parents=True)
        (tmp_path / name / "params" / "actor" / "x").write_text("weights")
        (tmp_path / name / "checkpoint.npz").write_text("state")
        (tmp_path / name / "summary.csv").write_text("s")
    path = run_all.bundle(tmp_path, ["a", "b"], tmp_path / "out" / "runs.tar.gz")
    with tarfile.open(path) as tar:
        assert sorted(tar.getnames()) == ["a", "a/summary.csv", "b", "b/summary.csv"]
    assert not list((tmp_path / "out").glob(".*partial"))
