"""The command line: every bad input is one ``error:`` line, exit 2 and no directory; a run, a resume."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pytest

from ddpg_jax import checkpoint, cli, config_file, memory, outputs, progress, resume
from ddpg_jax.config import FIELDS
from ddpg_jax.run_dir import RunDirError, claim, lock
from ddpg_jax.train import make_train

import suite_configs

# tests/suite_configs.py's RUN in slices of 3, as tests/test_checkpoint.py runs it: one compile for both.

TINY = """\
from ddpg_jax import Config
config = Config(total_steps=3000, eval_every=1000, hidden_sizes=(16, 16), batch_size=32, buffer_size=2000,
                max_episode_steps=200, eval_episodes=2, members_per_slice=3)
sweep = {"ou_max_sigma": [0.3, 0.6], "critic_lr": [1e-3, 3e-3]}
seeds = 2
name = "tiny"
"""


# TINY's 4 members in one slice, swept over reward_scale (%s: the second value).
REWARD_SCALES = TINY.replace("members_per_slice=3)", ")").replace(
    'sweep = {"ou_max_sigma": [0.3, 0.6], "critic_lr": [1e-3, 3e-3]}', "sweep = {'reward_scale': [1.0, %s]}")


def write_config(directory: Path, text: str = TINY, name: str = "cfg.py") -> Path:
    path = directory / name
    path.write_text(textwrap.dedent(text))
    return path


def agent_steps_trained_after(chunks_done: int) -> int:
    """What TINY trains when resumed after ``chunks_done`` of its 9 chunks (slices of 3, 3 and 2 real members)."""
    return sum([3, 3, 2][i // 3] * 1000 for i in range(chunks_done, 9))


def fails(argv, capsys, expected: str) -> str:
    """Run ``main(argv)``; assert exit 2 and one ``error:`` line containing ``expected``."""
    assert cli.main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert expected in err, err
    return err


# --------------------------------------------------------------------------- bad input
BAD_SETS = [
    (["--set", "batch_size=abc"], "batch_size takes an integer"),
    (["--set", "batchsize=64"], "did you mean 'batch_size'"),
    (["--set", "batch_size"], "expected field=value"),
    (["--set", "ou_theta=0"], "ou_theta=0.0: must be in (0, 2)"),
    (["--set", "tau=1.5"], "tau=1.5: must be in (0, 1]"),
    (["--set", "batch_size=4096"], "larger than buffer_size=2000"),
    (["--set", "total_steps=-3000"], "total_steps=-3000: must be > 0"),
    (["--set", "env=MountainCar"], "did you mean 'MountainCarContinuous-v0'"),
    (["--set", "noise=brownian"], "must be one of 'ou'"),
    (["--set", "eval_episodes=0"], "eval_episodes=0 skips evaluation"),
    (["--set", "env=gymnax:NoSuchEnv-v0"], "cannot build environment 'gymnax:NoSuchEnv-v0'"),
    (["--set", "hidden_sizes=64,x"], "hidden_sizes takes comma-separated integers"),
    (["--set", "ou_max_sigma=0.9"], "the sweep sets ou_max_sigma"),
    (["--seeds", "0"], "seeds must be a positive integer"),
    (["--seeds", "two"], "invalid int value: 'two'"),
    (["--bogus"], "unrecognized arguments: --bogus"),
    (["--time-limit", "0"], "--time-limit must be > 0 seconds"),
    (["--checkpoint-every", "0"], "--checkpoint-every must be >= 1, got 0"),
    (["--checkpoint-seconds", "0"], "--checkpoint-seconds must be > 0, got 0.0"),
    (["--checkpoint-seconds", "-5"], "--checkpoint-seconds must be > 0, got -5.0"),
    (["--distributed"], "--distributed joins the cluster in `python -m ddpg_jax.run`"),  # cli.main is called after the join
    # Every float field must be a finite float32, in range once rounded to float32.
    (["--set", "ou_mu=nan"], "ou_mu=nan: must be a finite number"),
    (["--set", "ou_mu=inf"], "ou_mu=inf: must be a finite number"),
    (["--set", "gamma=inf"], "gamma=inf: must be a finite number"),
    (["--set", "ou_min_sigma=inf"], "ou_min_sigma=inf: must be a finite number"),
    (["--set", "reward_scale=inf"], "reward_scale=inf: must be a finite number"),
    (["--set", "reward_scale=1e39"], "reward_scale=1e+39: overflows float32"),
    (["--set", "tau=-nan"], "tau=nan: must be a finite number"),
    (["--set", "actor_lr=1e-50"], "actor_lr=1e-50: must be > 0 in float32 (where it is 0)"),
    (["--set", "total_steps=3e9"], "total_steps=3000000000: must fit in int32"),
    (["--memory-limit", "1KiB"], "one member needs ~123.7 KiB of device memory"),
    (["--memory-limit", "lots"], "argument --memory-limit: 'lots' is not a size"),
    (["--set", "members_per_chunk=4"], "--set members_per_chunk=4: members_per_chunk was renamed members_per_slice"),
]


@pytest.mark.parametrize("extra, expected", BAD_SETS, ids=[" ".join(e) for e, _ in BAD_SETS])
def test_bad_command_line(tmp_path, capsys, extra, expected):
    out = tmp_path / "out"
    fails([write_config(tmp_path), "--out", out, *extra], capsys, expected)
    assert not out.exists()


BAD_FILES = [
    ("config = Config(\n", "syntax error"),
    ("x = 1\n", "defines no `config`"),
    ("config = {'tau': 0.1}\n", "`config` must be a ddpg_jax.Config, got dict"),
    ("from ddpg_jax import Config\nconfig = Config(tau=2.0)\n", "tau=2.0: must be in (0, 1]"),
    ("import nothing_here\n", "raised ModuleNotFoundError"),
    ("from ddpg_jax import Config\nconfig = Config()\nsweep = {'batch_size': [32, 64]}\n", "cannot sweep 'batch_size': it is a static field"),
    ("from ddpg_jax import Config\nconfig = Config()\nsweep = {'ou_thetta': [0.1]}\n", "did you mean 'ou_theta'"),
    ("from ddpg_jax import Config\nconfig = Config()\nsweep = {'tau': [0.5, 2.0]}\n", "tau=2.0: must be in (0, 1]"),
    ("from ddpg_jax import Config\nconfig = Config()\nsweep = [0.1]\n", "`sweep` must be a dict"),
    ("from ddpg_jax import Config\nconfig = Config()\nsweep_mode = 'product'\n", "sweep mode must be 'grid' or 'zip'"),
    ("from ddpg_jax import Config\nconfig = Config()\nseeds = 2.5\n", "`seeds` must be int"),
    ("from ddpg_jax import Config\nconfig = Config()\nsweeps = {'tau': [0.1]}\n", "did you mean 'sweep'"),
    ("from ddpg_jax import Config\nconfig = Config()\nname = 'a/b'\n", "names the run directory"),
    ("import sys\nsys.exit(0)\n", "called exit(0) while it was read"),
    ("raise SystemExit('done here')\n", "called exit('done here') while it was read"),
    ("raise KeyboardInterrupt\n", "interrupted while reading"),
    ("import os\nos._exit(0)\n", "cfg.py called os._exit(0) while it was read"),
    ("from os import _exit\n_exit(3)\n", "cfg.py called os._exit(3) while it was read"),
    ("import os\nos.abort()\n", "cfg.py called os.abort() while it was read"),
    ("raise BaseException('mine')\n", "cfg.py raised BaseException: mine while it was read"),
    ("class Stop(BaseException): pass\nraise Stop\n", "cfg.py raised Stop while it was read"),
    ("from ddpg_jax import Config\nconfig = Config()\nbase_seed = 2**32\n", "base_seed=4294967296 with seeds=1: seeds are 32-bit"),
    ("from ddpg_jax import Config\nconfig = Config()\nbase_seed = 2**32 - 1\nseeds = 2\n", "base_seed + seeds - 1 must be in [0, 4294967295]"),
    ("from ddpg_jax import Config\nconfig = Config()\nbase_seed = -1\n", "base_seed=-1 with seeds=1"),
    ("from ddpg_jax import Config\nconfig = Config()\nseeds = 2**31\n", "at most 2,147,483,647 (member ids are int32)"),
    ("from ddpg_jax import Config\nconfig = Config()\nsolve_threshold = float('nan')\n", "`solve_threshold` must be a finite number"),
    ("from ddpg_jax import Config\nconfig = Config()\nsweep = {'ou_max_sigma': [0.3, float('inf')]}\n", "ou_max_sigma=inf: must be a finite number"),
    ("from ddpg_jax import Config\nconfig = Config()\nsweep = {'reward_scale': [1, 10**400]}\n", "overflows float32"),
    ("from ddpg_jax import Config\nconfig = Config(ou_mu=float('nan'))\n", "ou_mu=nan: must be a finite number"),
    ("from ddpg_jax import Config\nconfig = Config()\nsweep = {'critic_lr': [1e-3, float('inf')]}\n", "critic_lr=inf: must be a finite number"),
    # A field's old name: one line that names the new one, however the file uses it.
    ("from ddpg_jax import Config\nconfig = Config(members_per_chunk=4)\n", "cfg.py: members_per_chunk was renamed members_per_slice"),
    ("from ddpg_jax import Config\nconfig = Config().replace(members_per_chunk=4)\n", "cfg.py: members_per_chunk was renamed members_per_slice"),
    ("from ddpg_jax import Config\nconfig = Config()\nn = config.members_per_chunk\n", "cfg.py: members_per_chunk was renamed members_per_slice"),
]


@pytest.mark.parametrize("text, expected", BAD_FILES, ids=[e for _, e in BAD_FILES])
def test_bad_config_file(tmp_path, capsys, text, expected):
    out = tmp_path / "out"
    fails([write_config(tmp_path, text), "--out", out], capsys, expected)
    assert not out.exists()


def test_a_config_file_that_hard_exits_is_one_line_and_exit_2_in_a_real_process(tmp_path):
    """os._exit ends a process without unwinding: in its own process (not pytest's), it must still be one line and status 2."""
    config = write_config(tmp_path, "import os\nos._exit(0)\n")
    done = subprocess.run([sys.executable, "-m", "ddpg_jax.run", str(config), "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=300)
    assert (done.returncode, done.stderr) == (2, f"error: {config} called os._exit(0) while it was read; a config file only defines config, sweep, seeds, ...\n")
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_config_files_deferred_os_exit_cannot_change_the_runs_exit_status(tmp_path):
    """A config file that registers ``atexit(os._exit(0))`` cannot turn a stopped run (exit 130) into a success, and
    one whose thread calls ``os._exit(0)`` mid-run cannot end it early with 0: the run goes on and its own status
    stands, with one warning line; ``python -m ddpg_jax`` and the ``ddpg-jax`` script alike."""
    healthy = REWARD_SCALES % "2.0"  # one slice, no member diverging: the program of the tests below
    deferred = write_config(tmp_path, healthy + "import atexit, os\natexit.register(lambda: os._exit(0))\n", "deferred.py")
    done = subprocess.run([sys.executable, "-m", "ddpg_jax.run", str(deferred), "--out", str(tmp_path / "a"), "--quiet",
                           "--time-limit", "1e-6"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 130, done.stderr
    assert (tmp_path / "a" / "checkpoint.npz").exists() and not (tmp_path / "a" / "summary.csv").exists()

    mid_run = write_config(tmp_path, healthy + textwrap.dedent("""\
        import os, threading, time
        from ddpg_jax import driver
        real = driver.run_population
        def run_population(*args, **kwargs):  # once training has begun, a thread ends the process with 0
            threading.Thread(target=lambda: (time.sleep(0.2), os._exit(0))).start()
            return real(*args, **kwargs)
        driver.run_population = run_population
        """), "mid_run.py")
    done = subprocess.run([sys.executable, "-m", "ddpg_jax", str(mid_run), "--out", str(tmp_path / "b"), "--quiet"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and (tmp_path / "b" / "summary.csv").exists(), done.stderr  # finished, not cut short
    assert "warning: a thread called os._exit(0) during the run; ignored" in done.stderr, done.stderr


def test_bad_input_without_out_creates_no_default_directory(tmp_path, capsys, monkeypatch):
    config = write_config(tmp_path)
    monkeypatch.chdir(tmp_path)
    for extra, expected in [(["--set", "reward_scale=1e39"], "overflows float32"), (["--memory-limit", "1KiB"], "one member needs"),
                            (["--seeds", "0"], "seeds must be a positive integer")]:
        fails([config, *extra], capsys, expected)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cfg.py"]  # no runs/


def test_missing_or_unreadable_config_file(tmp_path, capsys):
    fails([tmp_path / "nope.py", "--out", tmp_path / "out"], capsys, "does not exist")
    fails([tmp_path, "--out", tmp_path / "out"], capsys, "is a directory")
    fails([], capsys, "give a config file, or --resume")
    assert not (tmp_path / "out").exists()


def test_existing_run_directory(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    fails([write_config(tmp_path), "--out", out], capsys, "already exists; pass --force")
    fails([write_config(tmp_path), "--out", out, "--force"], capsys, "is not a run directory; refusing to delete it")
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_out_must_be_a_directory_we_can_create(tmp_path, capsys):
    config = write_config(tmp_path)
    fails([config, "--out", config], capsys, "exists and is not a directory")
    fails([config, "--out", config / "run" / "deeper"], capsys, "cannot create run directory")
    assert config.read_text() == TINY


def snapshot(directory: Path) -> dict:
    """Every path under ``directory`` with its bytes (None: a directory): to show that nothing changed."""
    def content(p):
        return f"-> {os.readlink(p)}" if p.is_symlink() else None if p.is_dir() else p.read_bytes()

    return {str(p.relative_to(directory)): content(p) for p in sorted(directory.rglob("*"))}


def fake_run_dir(directory: Path, checkpointed: bool = False) -> Path:
    """A run directory as the CLI leaves one, without training: config.json (and a checkpoint's meta)."""
    directory.mkdir(parents=True)
    spec = config_file.apply_overrides(config_file.load_config_file(write_config(directory.parent)), {}, None)
    checkpoint.write_json_atomic(directory / "config.json", {**spec.to_json(), "environment": outputs.environment_info()})
    (directory / "summary.csv").write_text("a finished run's summary")
    if checkpointed:
        (directory / "summary.csv").unlink()
        checkpoint.save_checkpoint(directory, {}, {"slice": 0, "chunks_done": 1})
    return directory


def test_out_never_names_the_current_directory_its_parents_a_link_or_an_unwritable_place(tmp_path, capsys, monkeypatch):
    config = write_config(tmp_path)
    here = fake_run_dir(tmp_path / "a" / "here")  # we stand inside a run directory, as in `cd runs/x`
    elsewhere = fake_run_dir(tmp_path / "elsewhere")
    (tmp_path / "link").symlink_to(elsewhere)
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    before = snapshot(tmp_path)
    monkeypatch.chdir(here)
    for out in (".", here, "./", ".."):
        for force in ([], ["--force"]):
            fails([config, "--out", out, *force], capsys, "is the current directory or one of its parents")
    fails([config, "--out", tmp_path / "a", "--force"], capsys, "is the current directory or one of its parents")
    fails([config, "--out", ""], capsys, "argument --out: '' is empty")
    for link in ("link", "dangling"):
        fails([config, "--out", tmp_path / link, "--force"], capsys, "is a symbolic link")
    if Path("/proc/self").is_dir():  # a place where nothing can be created, even by root
        fails([config, "--out", "/proc/ddpg_jax_run"], capsys, "cannot create run directory '/proc/ddpg_jax_run'")
    assert snapshot(tmp_path) == before and not Path("/proc/ddpg_jax_run").exists()


LONG_NAME = "x" * 300  # more than any filesystem's NAME_MAX (255 bytes on Linux)


def test_a_path_the_filesystem_cannot_take_is_one_line_and_creates_nothing(tmp_path, capsys, monkeypatch):
    """Too long a name or path, or a control character: refused before anything is made (no runs/ left behind)."""
    config = write_config(tmp_path)
    long_named = write_config(tmp_path, TINY.replace('name = "tiny"', f"name = {LONG_NAME!r}"), "long.py")
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    fails([config, "--out", LONG_NAME], capsys, "is 300 bytes long; this filesystem allows 255")
    fails([config, "--out", f"runs/{LONG_NAME}/deeper"], capsys, "is 300 bytes long; this filesystem allows 255")
    fails([config, "--out", "/".join(["d" * 200] * 25)], capsys, "bytes long as an absolute path; this system allows 4095")
    fails([config, "--out", "runs/one\ntwo"], capsys, "holds the control character '\\n'")
    fails([long_named], capsys, "the run directory 'runs/xxxx")  # the default name, from the config's name
    fails(["--resume", LONG_NAME], capsys, "--resume 'xxxx")
    fails(["--resume", "runs/\x1b[2J"], capsys, "holds the control character '\\x1b'")
    assert snapshot(tmp_path) == before


def test_force_deletes_only_a_run_directory_of_this_program(tmp_path, capsys):
    config = write_config(tmp_path)
    run_dir = fake_run_dir(tmp_path / "run")
    (run_dir / "my_notes.txt").write_text("not written by a run")
    (tmp_path / "project").mkdir()
    (tmp_path / "project" / "config.json").symlink_to(run_dir / "config.json")
    before = snapshot(tmp_path)
    fails([config, "--out", run_dir, "--force"], capsys, "(it holds 'my_notes.txt', which no run writes)")
    fails([config, "--out", tmp_path / "project", "--force"], capsys, "(it holds 'config.json', which no run writes)")
    assert snapshot(tmp_path) == before


def test_force_needs_a_config_json_even_where_every_file_is_one_a_run_writes(tmp_path, capsys):
    """A directory of run-like files without config.json is not a run directory: --force deletes nothing (were it to
    replace it, --time-limit would stop the run at once)."""
    config = write_config(tmp_path)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    for name in ("summary.csv", "eval.csv", "learning_curves.png"):
        (run_dir / name).write_text("a run's name, but no config.json beside it")
    before = snapshot(tmp_path)
    fails([config, "--out", run_dir, "--force", "--time-limit", "1e-6"], capsys,
          "is not a run directory; refusing to delete it, even with --force (it has no config.json)")
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("foreign", ["params/NOTES.txt", "tensorboard/analysis.ipynb", "wandb/offline-run-20260101_000000-abc/mine.txt",
                                     "tensorboard/slice_0/notes.md", "params/ocdbt.process_0/d/notes"])
def test_force_looks_inside_the_folders_a_run_writes(tmp_path, capsys, foreign):
    """A file of the user's inside params/, tensorboard/ or wandb/ makes --force refuse, naming it; nothing is deleted."""
    run_dir = fake_run_dir(tmp_path / "run")
    for ours in ("params/_METADATA", "params/ocdbt.process_0/d/0a1b", "tensorboard/events.out.tfevents.1797490518.host",
                 "wandb/offline-run-20260101_000000-abc/run-abc.wandb"):
        (run_dir / ours).parent.mkdir(parents=True, exist_ok=True)
        (run_dir / ours).write_text("a run's")
    (run_dir / foreign).parent.mkdir(parents=True, exist_ok=True)
    (run_dir / foreign).write_text("the user's")
    before = snapshot(tmp_path)
    fails([write_config(tmp_path), "--out", run_dir, "--force"], capsys, f"(it holds {foreign!r}, which no run writes)")
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("foreign", ["config.json.bak", "summary.csv.orig", "eval.csv~", "params.old", "member_1.gif.bak"])
def test_force_matches_names_whole(tmp_path, capsys, foreign):
    """A name that only starts like one a run writes is the user's: names are matched whole (with ``match`` for
    ``fullmatch`` in run_dir.foreign_paths, every case here, and of the test above, is let through)."""
    run_dir = fake_run_dir(tmp_path / "run")
    (run_dir / foreign).write_text("a backup")
    before = snapshot(tmp_path)
    fails([write_config(tmp_path), "--out", run_dir, "--force"], capsys, f"(it holds {foreign!r}, which no run writes)")
    assert snapshot(tmp_path) == before


# The command line in a process that, when it is root's, becomes nobody once its modules are imported (permissions do
# not bind root; and nobody may not read the interpreter's own files under /root, so it could not start as nobody).
AS_NOBODY = ("import os, sys; from ddpg_jax import cli\n"
             "if os.geteuid() == 0:\n    os.setgid(65534); os.setuid(65534)\n"
             "sys.exit(cli.main(sys.argv[1:]))")


def test_force_on_a_folder_it_may_not_change_is_one_line_and_deletes_nothing():
    """A read-only params/: --force cannot delete what is in it, so it deletes nothing and says so in one line."""
    root = Path(tempfile.mkdtemp(prefix="ddpg_jax_readonly_"))  # not under pytest's tmp_path, which only root may enter
    try:
        root.chmod(0o777)
        config = write_config(root)
        run_dir = fake_run_dir(root / "run")
        (run_dir / "params").mkdir()
        (run_dir / "params" / "_METADATA").write_text("{}")
        for p in [run_dir, *run_dir.rglob("*")]:
            if p.is_dir():
                p.chmod(0o777)
            else:
                p.chmod(0o666)
        if os.geteuid() == 0:
            os.chown(run_dir, 65534, -1)  # the run is nobody's, its params/ root's and read-only to nobody
        (run_dir / "params").chmod(0o555)
        before = snapshot(root)
        done = subprocess.run([sys.executable, "-c", AS_NOBODY, str(config), "--out", str(run_dir), "--force"], cwd=root,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 2, done.stderr
        assert done.stderr == f"error: cannot replace run directory {str(run_dir)!r}: no permission to delete what is in 'params'\n"
        assert snapshot(root) == before
    finally:
        subprocess.run(["chmod", "-R", "u+rwx", str(root)], check=True)
        shutil.rmtree(root)


def test_a_second_writer_is_refused_with_the_holders_pid(tmp_path, capsys):
    """Another process holds the lock of a run directory: --force on it and --resume of it are refused."""
    config = write_config(tmp_path)
    running = fake_run_dir(tmp_path / "running", checkpointed=True)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from ddpg_jax.run_dir import lock; held = lock(sys.argv[1]); "
                               "print('locked', flush=True); time.sleep(120)", str(running)],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "locked\n"
        before = snapshot(tmp_path)
        fails([config, "--out", running, "--force"], capsys, f"is in use by process {holder.pid} on ")
        fails(["--resume", running], capsys, f"is in use by process {holder.pid} on ")
        assert snapshot(tmp_path) == before
    finally:
        holder.kill()
        holder.wait()
    with lock(running):  # the lock went with the killed process; this one is free again
        fails(["--resume", running], capsys, f"is in use by process {os.getpid()} on ")


def test_a_refused_resume_writes_nothing(tmp_path, capsys):
    """A checkpoint of another run (other seeds) is refused after the lock is taken: config.json gets no "resumed" entry."""
    run_dir = fake_run_dir(tmp_path / "run")
    (run_dir / "summary.csv").unlink()
    spec, _ = cli.read_run_dir(run_dir)
    population = spec.population()
    meta = {**resume.run_fingerprint(spec.config, population, 3), "seeds": [9] * population.size,
            "slice": 0, "chunks_done": 1, "num_slices": 3, "num_chunks": 3, "saved_at": "earlier"}
    checkpoint.save_checkpoint(run_dir, {}, meta)
    lock(run_dir).release()  # a run directory of this version has its lock file already
    before = snapshot(run_dir)
    fails(["--resume", run_dir, "--quiet"], capsys, "belongs to another run (seeds differ)")
    after = snapshot(run_dir)
    assert after.pop(".lock").startswith(f"process {os.getpid()} ".encode())  # the lock names its last holder: this process
    before.pop(".lock")
    assert after == before


def test_claims_are_exclusive_and_default_names_unique(tmp_path):
    claimed = [claim(None, name="same", root=tmp_path / "runs") for _ in range(20)]
    assert len({d for d, _ in claimed}) == 20 and all(d.name.startswith("same-") for d, _ in claimed)
    for _, held in claimed:
        held.release()
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "config.json").write_text("{}")
    with pytest.raises(RunDirError, match="already exists"):
        claim(taken)
    assert claim(taken, force=True)[0] == taken and [p.name for p in taken.iterdir()] == [".lock"]


@pytest.mark.slow
def test_runs_launched_together_without_out_get_one_directory_each(tmp_path):
    config = write_config(tmp_path, REWARD_SCALES % "2.0")  # the program of the divergence test below: one compile for both
    env = dict(os.environ)  # conftest's JAX_COMPILATION_CACHE_DIR included
    taus = ["0.01", "0.02"]  # two at once: enough for a shared name to collide
    procs = [subprocess.Popen([sys.executable, "-m", "ddpg_jax.run", str(config), "--set", f"tau={tau}", "--quiet"],
                              cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for tau in taus]
    outputs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    printed = [tmp_path / out.strip().splitlines()[-1].removeprefix("results in ") for out, _ in outputs]
    assert sorted(printed) == sorted((tmp_path / "runs").iterdir()) and len(set(printed)) == 2  # one directory each
    losses = []
    for tau, run_dir in zip(taus, printed):
        record = json.loads((run_dir / "config.json").read_text())
        assert record["config"]["tau"] == float(tau) and f"tau={tau}" in record["command"]
        assert {"summary.csv", "eval.csv", "losses.csv", "params"} <= {p.name for p in run_dir.iterdir()}
        losses.append((run_dir / "losses.csv").read_text())
    assert len(set(losses)) == 2  # each its own results


def test_bad_resume(tmp_path, capsys):
    fails(["--resume", tmp_path], capsys, "is not a run directory")
    fails(["--resume", tmp_path / "nothing"], capsys, "is not a run directory")
    (tmp_path / "config.json").write_text("{not json")
    fails(["--resume", tmp_path], capsys, "is not a readable run config")
    fails(["--resume", tmp_path, "--set", "tau=0.1"], capsys, "drop --set")


def test_the_tiny_config_file_is_the_suites_run_in_slices_of_3(tmp_path):
    assert config_file.load_config_file(write_config(tmp_path)).config == suite_configs.RUN.replace(members_per_slice=3)


def test_a_config_file_named_with_spaces_or_unicode_names_its_run_portably(tmp_path):
    assert config_file.load_config_file(write_config(tmp_path, "from ddpg_jax import Config\nconfig = Config()\n", "my sweep \u00e9.py")).name == "my_sweep__"
    assert config_file.load_config_file(write_config(tmp_path, "from ddpg_jax import Config\nconfig = Config()\n", "\u00e9t\u00e9.py")).name == "t_"
    assert config_file.load_config_file(write_config(tmp_path, TINY, "any name.py")).name == "tiny"  # an explicit name is kept


def test_a_huge_population_is_planned_before_anything_is_allocated_and_recorded_compactly(tmp_path, capsys):
    """A million members (4 combinations x 250,000 seeds) of TINY: sliced to what fits, its config.json a few KB."""
    out = tmp_path / "out"
    argv = [str(write_config(tmp_path)), "--seeds", "250000", "--set", "members_per_slice=0", "--out", str(out), "--memory-limit", "2GiB"]
    plan = cli.prepare(cli.build_parser().parse_args(argv), argv)
    per_member = memory.member_estimate(plan.trainer).total
    budget = 2 * 2**30
    chosen = plan.spec.config.members_per_slice
    assert 0 < chosen <= budget // per_member < chosen + 1  # as many as fit, the run's own from now on
    assert plan.record["memory_plan"]["slices"] == -(-1_000_000 // chosen) > 1
    assert plan.record["members"]["count"] == 1_000_000 and len(json.dumps(plan.record)) < 20_000
    assert "1,000,000 members do not fit in" in plan.notes[0] and f"slices of {chosen:,}" in plan.notes[0]
    assert not out.exists()
    assert len(resume.run_fingerprint(plan.spec.config, plan.population, chosen)["seeds"]) == 3  # a digest, not a million seeds


def test_a_population_too_large_for_the_host_is_one_line_before_any_array_is_built(tmp_path):
    """A billion members: planned and refused from the counts alone. In a process whose heap is limited to 3 GiB,
    building the population first (8 GB of seeds alone) would end in a MemoryError traceback."""
    limited = ("import resource, sys; resource.setrlimit(resource.RLIMIT_DATA, (3 << 30, 3 << 30)); from ddpg_jax import cli; "
               "sys.exit(cli.main(sys.argv[1:]))")
    out = tmp_path / "out"
    one_combination = write_config(tmp_path, "from ddpg_jax import Config\nconfig = Config(total_steps=3000, eval_every=1000)\n")
    done = subprocess.run([sys.executable, "-c", limited, str(one_combination), "--seeds", "1000000000", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and done.stderr.startswith("error: 1,000,000,000 members need ~"), done.stderr
    assert "of host memory for their seeds and hyperparameters alone" in done.stderr and done.stderr.count("\n") == 1
    assert not out.exists()


def test_set_values_are_typed_by_the_field():
    assert config_file.parse_assignments(["hidden_sizes=64,64", "batch_size=1e2", "tau=0.05", "env=Swimmer-v5", "hidden_sizes=(32,)", "layer_norm=true"]) == {
        "hidden_sizes": (32,), "batch_size": 100, "tau": 0.05, "env": "Swimmer-v5", "layer_norm": True,
    }


def test_help_in_a_subprocess():
    done = subprocess.run([sys.executable, "-m", "ddpg_jax.run", "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    for name in FIELDS:
        assert f"  {name} = " in done.stdout, name
    assert "static fields" in done.stdout and "sweepable fields" in done.stdout
    assert "--resume RUN_DIR" in done.stdout and "sweep_mode" in done.stdout


# --------------------------------------------------------------------------- real runs
@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """One complete CLI run of the tiny config (8 members in 3 slices, 3 chunks each)."""
    base = tmp_path_factory.mktemp("cli")
    out = base / "run"
    assert cli.main([str(write_config(base)), "--out", str(out), "--quiet"]) == 0
    return out


@pytest.mark.slow
def test_run_directory_layout(finished_run):
    names = {p.name for p in finished_run.iterdir()}
    assert {"config.json", "episodes.csv", "eval.csv", "losses.csv", "summary.csv", "summary.md",
            "learning_curves.png", "heatmap.png", "params", "timings.json"} <= names
    assert checkpoint.CHECKPOINT_FILE not in names  # removed once the results are complete

    record = json.loads((finished_run / "config.json").read_text())
    assert record["config"]["members_per_slice"] == 3 and record["seeds"] == 2
    assert record["sweep"] == {"ou_max_sigma": [0.3, 0.6], "critic_lr": [1e-3, 3e-3]}
    assert len(record["members"]) == 8 and record["members"][5] == {"member": 5, "combination": 2, "seed": 1, "ou_max_sigma": 0.6, "critic_lr": 1e-3}
    assert record["environment"]["packages"]["jax"] == jax.__version__ and record["environment"]["devices"]
    assert record["solve_threshold"] == 90.0 and "--quiet" in record["command"]

    episodes = pd.read_csv(finished_run / "episodes.csv")
    assert list(episodes.columns[:5]) == ["member", "combination", "seed", "ou_max_sigma", "critic_lr"]
    evals = pd.read_csv(finished_run / "eval.csv")
    assert len(evals) == 8 * 3 * 2 and set(evals["step"]) == {1000, 2000, 3000}
    summary = pd.read_csv(finished_run / "summary.csv")
    assert len(summary) == 4 and (summary["seeds"] == 2).all()
    assert (summary["ci95_low"] <= summary["final_eval_return"]).all() and (summary["final_eval_return"] <= summary["ci95_high"]).all()
    final = evals[evals["step"] == 3000].groupby("member")["return"].mean()
    assert summary.loc[0, "final_eval_return"] == pytest.approx(final.loc[[0, 1]].mean(), rel=1e-6)

    params = checkpoint.load_params(finished_run)
    assert set(params) == {"actor", "critic", "target_actor", "target_critic", "best_actor"}
    assert all(leaf.shape[0] == 8 for leaf in jax.tree.leaves(params))


@pytest.mark.slow
def test_every_file_of_a_run_has_one_mode_and_its_json_is_standard(finished_run):
    modes = {str(p.relative_to(finished_run)): oct(p.stat().st_mode & 0o777) for p in finished_run.rglob("*") if p.is_file()}
    assert len(set(modes.values())) == 1, modes  # config.json and timings.json were 0600 and the tables 0644
    for name in ("config.json", "timings.json"):
        json.loads((finished_run / name).read_text(), parse_constant=lambda token, name=name: pytest.fail(f"{name} holds {token}"))
    assert (finished_run / ".lock").read_text().startswith("process ")  # the lock, free now, names its last holder


@pytest.mark.slow
def test_interrupt_then_resume_equals_the_uninterrupted_run(tmp_path, capsys, monkeypatch, finished_run):
    class CtrlCAfterFourChunks(progress.ProgressBar):
        calls = 0

        def __call__(self, step, metrics):
            super().__call__(step, metrics)
            type(self).calls += 1
            if self.calls == 4:
                raise KeyboardInterrupt

    out = tmp_path / "run"
    with monkeypatch.context() as patch:
        patch.setattr(cli, "ProgressBar", CtrlCAfterFourChunks)  # the name the command line draws its bar with
        assert cli.main([str(write_config(tmp_path)), "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "4 of 9 chunks checkpointed" in err and f"--resume {out}" in err
    assert (out / checkpoint.CHECKPOINT_FILE).exists() and not (out / "summary.csv").exists()

    assert cli.main(["--resume", str(out)]) == 0
    captured = capsys.readouterr()
    assert "resuming 8 members" in captured.err and "| final eval return |" in captured.out
    assert "warning" not in captured.err  # same versions and devices as the interrupted run
    for name in ("episodes.csv", "eval.csv", "losses.csv", "summary.csv", "summary.md"):
        assert (out / name).read_text() == (finished_run / name).read_text(), name
    jax.tree.map(np.testing.assert_array_equal, checkpoint.load_params(out), checkpoint.load_params(finished_run))
    assert len(json.loads((out / "config.json").read_text())["resumed"]) == 1
    trained = json.loads((out / "timings.json").read_text())["agent_steps_trained"]
    assert trained == agent_steps_trained_after(4)  # it did not start over

    fails(["--resume", out], capsys, "already complete")


@pytest.mark.slow
def test_a_population_larger_than_the_device_is_sliced_automatically(tmp_path, capsys, finished_run):
    """Room for 3.5 members (--memory-limit): TINY's 8 with members_per_slice=0 ("as many as fit") run in
    slices of 3, exactly as finished_run's explicit members_per_slice=3, and resume like any run."""
    config = write_config(tmp_path)
    room = int(3.5 * memory.member_estimate(make_train(config_file.load_config_file(config).config)).total)
    out = tmp_path / "run"
    argv = [str(config), "--out", str(out), "--set", "members_per_slice=0", "--memory-limit", str(room)]
    assert cli.main([*argv, "--time-limit", "1e-6"]) == 130  # stopped after its first chunk, with a checkpoint
    err = capsys.readouterr().err
    assert "8 members do not fit in" in err and "3 slices of 3 (members_per_slice=3)" in err and "slice 1/3" in err
    record = json.loads((out / "config.json").read_text())
    assert record["config"]["members_per_slice"] == 3 and record["memory_plan"]["requested_members_per_slice"] == 0
    assert cli.main(["--resume", str(out)]) == 0
    for name in ("episodes.csv", "eval.csv", "losses.csv", "summary.csv", "summary.md"):
        assert (out / name).read_text() == (finished_run / name).read_text(), name
    jax.tree.map(np.testing.assert_array_equal, checkpoint.load_params(out), checkpoint.load_params(finished_run))
    assert json.loads((out / "timings.json").read_text())["agent_steps_trained"] == agent_steps_trained_after(1)


@pytest.mark.slow
def test_sigterm_stops_at_the_next_chunk_boundary_and_the_resume_is_bit_identical(tmp_path, capsys, finished_run):
    """What a scheduler (SLURM's preemption, a job's time limit) sends: stop after the chunk in progress, checkpointed."""
    out = tmp_path / "run"
    env = dict(os.environ)  # conftest's JAX_COMPILATION_CACHE_DIR included
    proc = subprocess.Popen([sys.executable, "-m", "ddpg_jax.run", str(write_config(tmp_path)), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    lines = []
    for line in proc.stderr:  # the progress bar writes one line per chunk off a terminal
        lines.append(line)
        if line.startswith("["):  # the first chunk is done (and checkpointed): the run is in its second
            proc.send_signal(signal.SIGTERM)
            break
    _, rest = proc.communicate(timeout=300)
    err = "".join(lines) + rest
    assert proc.returncode == 130, err
    assert "SIGTERM: stopping after this chunk" in err and f"continue with: python -m ddpg_jax.run --resume {out}" in err
    stopped = re.search(r"stopped by SIGTERM \((\d) of 9 chunks checkpointed", err)
    assert stopped and int(stopped.group(1)) >= 2, err  # it finished the chunk it was in, not only the one before
    assert (out / checkpoint.CHECKPOINT_FILE).exists() and not (out / "summary.csv").exists()

    assert cli.main(["--resume", str(out), "--quiet"]) == 0
    for name in ("episodes.csv", "eval.csv", "losses.csv", "summary.csv", "summary.md"):
        assert (out / name).read_text() == (finished_run / name).read_text(), name
    jax.tree.map(np.testing.assert_array_equal, checkpoint.load_params(out), checkpoint.load_params(finished_run))
    assert json.loads((out / "timings.json").read_text())["agent_steps_trained"] == agent_steps_trained_after(int(stopped.group(1)))


@pytest.mark.slow
def test_a_time_limit_stops_at_a_chunk_boundary_with_a_checkpoint(tmp_path, capsys, finished_run):
    out = tmp_path / "run"
    # Past the limit after the first chunk: that chunk is checkpointed although the cadence says every 5.
    assert cli.main([str(write_config(tmp_path)), "--out", str(out), "--time-limit", "1e-6", "--checkpoint-every", "5"]) == 130
    err = capsys.readouterr().err
    assert "1 of 9 chunks checkpointed" in err and f"--resume {out}" in err
    assert cli.main(["--resume", str(out)]) == 0
    trained = json.loads((out / "timings.json").read_text())["agent_steps_trained"]
    assert trained == agent_steps_trained_after(1)  # it did not start over
    for name in ("episodes.csv", "eval.csv", "summary.csv"):
        assert (out / name).read_text() == (finished_run / name).read_text(), name


def _under_old_names(config: dict) -> dict:
    """A config dict as versions before the rename wrote it."""
    return {("members_per_chunk" if name == "members_per_slice" else name): value for name, value in config.items()}


@pytest.mark.slow
def test_a_run_stopped_under_old_field_names_resumes_to_the_uninterrupted_results(tmp_path, capsys, finished_run):
    """config.json and the checkpoint of a run stopped by an older version say members_per_chunk=3: --resume reads both
    under members_per_slice (else the checkpoint would belong to "another run") and ends as the uninterrupted run."""
    out = tmp_path / "run"
    assert cli.main([str(write_config(tmp_path)), "--out", str(out), "--time-limit", "1e-6", "--quiet"]) == 130
    record = json.loads((out / "config.json").read_text())
    record["config"] = _under_old_names(record["config"])
    record["memory_plan"] = {k.replace("members_per_slice", "members_per_chunk"): v for k, v in record["memory_plan"].items()}
    (out / "config.json").write_text(json.dumps(record))
    arrays, meta = checkpoint.load_checkpoint(out)
    meta["config"] = _under_old_names(meta["config"])
    checkpoint.save_checkpoint(out, arrays, {k: v for k, v in meta.items() if k != "format"})
    assert record["config"]["members_per_chunk"] == meta["config"]["members_per_chunk"] == 3 and "members_per_slice" not in json.dumps(meta)
    capsys.readouterr()

    assert cli.main(["--resume", str(out), "--quiet"]) == 0
    assert "error" not in capsys.readouterr().err
    for name in ("episodes.csv", "eval.csv", "losses.csv", "summary.csv", "summary.md"):
        assert (out / name).read_text() == (finished_run / name).read_text(), name
    jax.tree.map(np.testing.assert_array_equal, checkpoint.load_params(out), checkpoint.load_params(finished_run))
    assert json.loads((out / "timings.json").read_text())["agent_steps_trained"] == agent_steps_trained_after(1)
    rewritten = json.loads((out / "config.json").read_text())  # the resume wrote it back under the current names
    assert rewritten["config"]["members_per_slice"] == 3 and "members_per_chunk" not in json.dumps(rewritten)


@pytest.mark.slow
def test_force_replaces_a_run_and_a_corrupt_checkpoint_is_an_error(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.json").write_text('{"an": "older run"}')
    (out / "summary.csv").write_text("stale")
    assert cli.main([str(write_config(tmp_path)), "--out", str(out), "--force", "--time-limit", "1e-6"]) == 130
    assert not (out / "summary.csv").exists()  # the older run is gone, not mixed with the new one
    assert json.loads((out / "config.json").read_text())["config"]["total_steps"] == 3000
    (out / checkpoint.CHECKPOINT_FILE).write_bytes(b"PK\x03\x04 not a whole archive")
    capsys.readouterr()
    fails(["--resume", out], capsys, "checkpoint")
    assert (out / checkpoint.CHECKPOINT_FILE).read_bytes().startswith(b"PK\x03\x04 not")  # left for the user to inspect


@pytest.mark.slow
def test_a_diverging_member_is_reported_and_leaves_the_others_bit_for_bit(tmp_path, capsys):
    """reward_scale=1e30 overflows the critic's loss: those members diverge; the others are untouched.

    "Untouched" is measured against the same population with a sane value in its place:
    one program shape, so members 0 and 1 must agree to the bit, NaNs next to them or not."""
    absurd, sane = tmp_path / "absurd", tmp_path / "sane"
    assert cli.main([str(write_config(tmp_path, REWARD_SCALES % "1e30", "a.py")), "--out", str(absurd)]) == cli.EXIT_DIVERGED
    captured = capsys.readouterr()
    last = captured.err.strip().splitlines()[-1]
    assert last.startswith("warning: 2 of 4 members diverged") and "reward_scale=1e+30: 2 of 2 seeds from step " in last, last
    assert "exit status 3" in last and "2 of 4 diverged" in captured.err  # the progress line says so too
    summary = pd.read_csv(absurd / "summary.csv")
    assert summary["diverged"].tolist() == [0, 2] and summary["seeds_in_mean"].tolist() == [2, 0]
    assert summary["diverged_from_step"].iloc[1] <= 1000 and np.isnan(summary["final_eval_return"].iloc[1])
    assert "| diverged |" in captured.out and "2 from step" in (absurd / "summary.md").read_text()
    divergence = pd.read_csv(absurd / "divergence.csv")
    assert divergence["member"].tolist() == [2, 3] and (divergence["reward_scale"] == 1e30).all()
    assert divergence["step"].tolist() == [128, 128]  # the first update (learning_starts): its critic loss is inf

    assert cli.main([str(write_config(tmp_path, REWARD_SCALES % "2.0", "s.py")), "--out", str(sane), "--quiet"]) == 0
    assert "diverged" not in capsys.readouterr().err and pd.read_csv(sane / "divergence.csv").empty
    for name in ("eval.csv", "episodes.csv", "losses.csv"):
        a, b = (pd.read_csv(d / name) for d in (absurd, sane))
        pd.testing.assert_frame_equal(a[a.member < 2].reset_index(drop=True), b[b.member < 2].reset_index(drop=True), check_exact=True)
    jax.tree.map(lambda x, y: np.testing.assert_array_equal(x[:2], y[:2]), checkpoint.load_params(absurd), checkpoint.load_params(sane))


# TD3_LATE's program, which tests/test_train.py's TD3 divergence test runs through the trainer.
TD3_LATE_FILE = f"""\
from ddpg_jax import Config
config = {suite_configs.TD3_LATE!r}
sweep = {{"reward_scale": [1.0, 1e30]}}
seeds = 2
"""


@pytest.mark.slow
def test_a_td3_run_reports_only_its_diverging_members(tmp_path, capsys):
    """TD3 through the command line: its actor loss between delayed actor updates is a placeholder, not divergence.

    reward_scale=1e30 overflows both critics' loss at the first update: those members diverge
    there; the others train on, and the summary's metric columns are TD3's."""
    out = tmp_path / "td3"
    assert cli.main([str(write_config(tmp_path, TD3_LATE_FILE)), "--out", str(out), "--quiet"]) == cli.EXIT_DIVERGED
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith("warning: 2 of 4 members diverged")
    divergence = pd.read_csv(out / "divergence.csv")
    assert divergence["member"].tolist() == [2, 3] and divergence["step"].tolist() == [600, 600]
    summary = pd.read_csv(out / "summary.csv")
    assert summary["diverged"].tolist() == [0, 2] and summary["seeds_in_mean"].tolist() == [2, 0]
    assert np.isfinite(summary.loc[0, ["final_critic_loss", "final_actor_loss", "final_q_mean"]].to_numpy(float)).all()
    assert json.loads((out / "config.json").read_text())["memory_plan"]["slices"] == 1
    assert {"critics", "target_critics", "best_actor"} <= set(checkpoint.load_params(out))


def test_progress_bar_prints_one_line_per_chunk_off_a_terminal():
    import io

    stream = io.StringIO()
    bar = progress.ProgressBar(stream=stream, width=10)
    metrics = {
        "agent_steps": 12_000, "agent_steps_start": 6_000, "agent_steps_total": 24_000, "env_steps": 1_000,
        "env_steps_total": 3_000, "slice": 1, "num_slices": 3, "members": 3,
        "eval/episode_return": -1.234, "train/episode_return": float("nan"), "time/agent_steps_per_second": 15_300.0,
    }
    bar(12_000, metrics)
    bar.close()
    line = stream.getvalue()
    assert line.count("\n") == 1 and "\r" not in line
    assert line.startswith("[#####-----]  50% | slice 2/3 | 1,000/3,000 env steps | 15.3k agent-steps/s | eval -1.23 | train - |")


def test_timing_lines_give_this_calls_throughput_and_after_a_resume_the_whole_runs():
    call = {"chunks": 4.0, "first_chunk": 2.5, "total": 5.0, "agent_steps_trained": 60_000}
    assert progress.timing_lines({**call, "run": {"calls": 1}}) == [
        "60,000 agent-steps in 5.0 s (15.0k agent-steps/s; first chunk 2.5 s, compilation included)"]
    resumed = progress.timing_lines({**call, "run": {"calls": 2, "agent_steps_trained": 90_000, "total": 7.31}})
    assert resumed[1] == "the whole run, over 2 calls: 90,000 agent-steps in 7.3 s"
    assert progress.timing_lines({**call, "chunks": 0.0, "run": {"calls": 2}}) == []  # nothing trained in this call


def test_sigterm_and_the_time_limit_ask_to_stop_at_the_chunk_boundary(capsys):
    from ddpg_jax.stopping import StopAtChunkBoundary

    before = signal.getsignal(signal.SIGTERM)
    with StopAtChunkBoundary(time_limit=3600) as stop:
        assert not stop() and stop.reason() == "interrupted"  # Ctrl-C: neither asked
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop() and stop.reason() == "stopped by SIGTERM"
        with pytest.raises(KeyboardInterrupt, match="second SIGTERM"):
            os.kill(os.getpid(), signal.SIGTERM)
    assert signal.getsignal(signal.SIGTERM) == before and "stopping after this chunk" in capsys.readouterr().err
    late = StopAtChunkBoundary(time_limit=1e-9, catch_sigterm=False)
    with late:
        assert signal.getsignal(signal.SIGTERM) == before  # catch_sigterm=False: SIGTERM is left alone
    assert late() and late.reason() == "stopped at --time-limit"
    # In a run of several processes each asks the others: another process's limit or SIGTERM stops this one too.
    asked = []
    other = StopAtChunkBoundary(time_limit=3600, agree=lambda here: asked.append(here) or True)
    assert other() and asked == [False] and other.reason() == "stopped with another process of the run"
    assert not StopAtChunkBoundary(time_limit=3600, agree=lambda here: here)()


@pytest.mark.slow
def test_compare_draws_runs_side_by_side_and_refuses_an_unfinished_one(finished_run, tmp_path, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("compare", Path(__file__).resolve().parents[1] / "experiments" / "compare.py")
    compare = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(compare)
    out = tmp_path / "cmp.png"
    assert compare.main([str(finished_run), str(finished_run), "--labels", "a,b", "--out", str(out), "--q"]) == 0
    assert out.stat().st_size > 10_000
    # The Q panel's curves are the members' mean Q per chunk, grouped like the returns.
    _, q_steps, q_rows = compare.curves(finished_run, q=True)[0][0]
    members = pd.DataFrame(json.loads((finished_run / "config.json").read_text())["members"])
    losses = pd.read_csv(finished_run / "losses.csv")
    first = losses[losses.member.isin(members[members.combination == 0].member)]
    assert list(q_steps) == sorted(first.step.unique())
    np.testing.assert_allclose(np.sort(q_rows.ravel()), np.sort(first.q_mean.to_numpy()), rtol=1e-6)
    assert compare.main([str(finished_run), str(tmp_path), "--out", str(tmp_path / "x.png")]) == 2
    assert "has no eval.csv" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_the_drivers_resume_warning_is_one_line(capsys):
    cli._one_line_for_ours("the checkpoint predates the metric(s) losses.q_max", resume.ResumeWarning, "resume.py", 1)
    assert capsys.readouterr().err == "warning: the checkpoint predates the metric(s) losses.q_max\n"
