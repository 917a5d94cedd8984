"""The GPU runner (benchmarks/gpu_session.py): its logs, its timeouts, its refusals, and commands that can run."""

from __future__ import annotations

import importlib.util
import re
import shlex
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("gpu_session", ROOT / "benchmarks" / "gpu_session.py")
gpu_session = importlib.util.module_from_spec(spec)
sys.modules["gpu_session"] = gpu_session  # dataclasses look their module up by name
spec.loader.exec_module(gpu_session)
sys.path.insert(0, str(ROOT / "experiments"))
import run_all  # noqa: E402


def test_a_step_never_overwrites_the_log_of_an_earlier_step_of_its_name(tmp_path):
    for word in ("first", "second"):
        assert gpu_session.run_step(gpu_session.Step("part", 30, f"echo {word}"), tmp_path) == 0
    assert (tmp_path / "part.txt").read_text().splitlines()[0] == "first"
    assert (tmp_path / "part-2.txt").read_text().splitlines()[0] == "second"
    assert re.match(r"# \[part-2\] exit 0 after \d+ s", (tmp_path / "part-2.txt").read_text().splitlines()[-1])


def test_a_step_past_its_timeout_is_stopped_with_its_children_and_says_so(tmp_path):
    start = time.monotonic()
    code = gpu_session.run_step(gpu_session.Step("slow", 1, "echo started; sleep 60 & sleep 60"), tmp_path)
    assert code == 124 and time.monotonic() - start < 20
    log = (tmp_path / "slow.txt").read_text()
    assert log.startswith("started") and "exit 124 (timed out)" in log


def test_steps_side_by_side_each_keep_their_log_and_status(tmp_path):
    together = gpu_session.Together((gpu_session.Step("a", 30, "echo a; exit 3"), gpu_session.Step("b", 30, "echo b")))
    assert gpu_session.run_part([together], tmp_path) == [3, 0]
    assert (tmp_path / "a.txt").read_text().startswith("a\n") and (tmp_path / "b.txt").read_text().startswith("b\n")


def test_an_unknown_part_is_refused_before_anything_runs(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        gpu_session.main(["auto", "bogus", "--out", str(tmp_path / "out")])
    assert stop.value.code == 2 and "unknown part 'bogus'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_ad_hoc_commands_are_one_step_each(tmp_path, monkeypatch):
    monkeypatch.setattr(gpu_session, "record_device", lambda out: None)
    assert gpu_session.main(["--out", str(tmp_path), "--", "echo one", "exit 5"]) == 1
    assert (tmp_path / "cmd1.txt").read_text().startswith("one") and "exit 5" in (tmp_path / "cmd2.txt").read_text()


def _steps(every):
    for _, steps in every.values():
        yield from gpu_session.each_step(steps)


def test_every_parts_commands_name_scripts_flags_and_experiments_that_exist(tmp_path):
    every = gpu_session.parts(gpu_session.Settings(tmp_path))
    assert len({step.name for step in _steps(every)}) == len(list(_steps(every)))  # names tell their logs apart
    checked = 0
    for step in _steps(every):
        lexer = shlex.shlex(step.command, posix=True, punctuation_chars=True)
        lexer.whitespace_split = True
        tokens, commands = list(lexer), [[]]
        for token in tokens:  # one list of words per simple command (between ;, &&, |, ...)
            if set(token) <= set(";&|()<>"):
                commands.append([])
            else:
                commands[-1].append(token)
        for words in commands:
            scripts = [w for w in words if w.endswith(".py") and "/" in w and not w.startswith("/")]
            if not scripts or not words or words[0] != gpu_session.PY:
                continue
            source = (ROOT / scripts[0]).read_text()
            for flag in (w.split("=")[0] for w in words if w.startswith("--")):
                assert f'"{flag}"' in source, (step.name, scripts[0], flag)
            if scripts[0] == "experiments/run_all.py":
                for name in words[words.index("--only") + 1].split(","):
                    assert name in run_all.EXPERIMENTS, (step.name, name)
            checked += 1
    assert checked >= 15
