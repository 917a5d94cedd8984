"""Faults at the edges of a run: a full disk while a checkpoint or the final files are written, a garbage checkpoint,
a run directory that cannot be written. Each is one ``error:`` line and a nonzero exit; no file is left half written,
and the last checkpoint still resumes."""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import textwrap
from pathlib import Path

import pytest

from ddpg_jax import cli, outputs
from ddpg_jax.checkpoint import CHECKPOINT_FILE, load_checkpoint_meta

CONFIG = """\
from ddpg_jax import Config
config = Config(total_steps=3000, eval_every=500, hidden_sizes=(16, 16), batch_size=32, buffer_size=%d,
                learning_starts=200, random_steps=200, max_episode_steps=200, eval_episodes=1)
seeds = 2
name = "faults"
"""


@contextlib.contextmanager
def small_disk(path: Path, size: int):
    """A tmpfs of ``size`` bytes at ``path`` (root only: elsewhere the test is skipped)."""
    path.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({mounted.stderr.decode().strip() or 'not root'})")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def _config(tmp_path: Path, buffer_size: int) -> Path:
    path = tmp_path / "cfg.py"
    path.write_text(textwrap.dedent(CONFIG % buffer_size))
    return path


def _checkpoint_size(tmp_path: Path, config: Path) -> int:
    """The size of this config's checkpoint after one chunk, measured on an ordinary disk."""
    probe = tmp_path / "probe"
    assert cli.main([str(config), "--out", str(probe), "--quiet", "--time-limit", "1e-6"]) == 130
    return (probe / CHECKPOINT_FILE).stat().st_size


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in err, err
    return errors[0]


def _no_partial_files(run_dir: Path) -> None:
    for path in run_dir.rglob("*"):
        if path.is_file():
            assert path.stat().st_size > 0 or path.name == ".lock", f"{path} is empty"
            assert not path.name.endswith(".tmp"), f"{path} is a temporary left behind"


@pytest.mark.slow
def test_a_full_disk_at_a_checkpoint_is_one_line_and_the_previous_checkpoint_resumes(tmp_path, capsys):
    config = _config(tmp_path, buffer_size=60_000)  # a checkpoint of a few MB: the replay buffers
    size = _checkpoint_size(tmp_path, config)
    capsys.readouterr()
    with small_disk(tmp_path / "disk", int(1.6 * size)) as disk:  # the first checkpoint fits, the second (beside it) cannot
        run = disk / "run"
        assert cli.main([str(config), "--out", str(run), "--quiet"]) == cli.EXIT_FAILED
        line = _one_error_line(capsys.readouterr().err)
        assert "could not write" in line and "--resume" in line and "No space left on device" in line
        assert load_checkpoint_meta(run)["chunks_done"] == 1  # the previous checkpoint, whole
        _no_partial_files(run)
        moved = tmp_path / "moved"
        shutil.copytree(run, moved, ignore=shutil.ignore_patterns(".lock"))
    assert cli.main(["--resume", str(moved), "--quiet"]) == 0  # on a disk with room, from that checkpoint
    assert outputs.table_csv(moved, "summary").exists() and not (moved / CHECKPOINT_FILE).exists()


@pytest.mark.slow
def test_a_full_disk_while_the_final_files_are_written_leaves_no_empty_file_and_resumes(tmp_path, capsys, monkeypatch):
    import os

    config = _config(tmp_path, buffer_size=1_000)
    size = _checkpoint_size(tmp_path, config)
    capsys.readouterr()
    with small_disk(tmp_path / "disk", 8 * size) as disk:
        real = outputs.write_results

        def fill_the_disk_first(*args, **kwargs):  # training is done: the disk fills up just as the results begin
            free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
            (disk / "filler").write_bytes(b"x" * max(0, free - 16 * 1024))
            return real(*args, **kwargs)

        monkeypatch.setattr(outputs, "write_results", fill_the_disk_first)
        run = disk / "run"
        assert cli.main([str(config), "--out", str(run), "--quiet"]) == cli.EXIT_FAILED
        monkeypatch.setattr(outputs, "write_results", real)
        (disk / "filler").unlink()
        line = _one_error_line(capsys.readouterr().err)
        assert "could not write" in line and "No space left on device" in line
        assert load_checkpoint_meta(run)["slice"] == 1  # training finished: its checkpoint says so
        _no_partial_files(run)
        moved = tmp_path / "moved"
        shutil.copytree(run, moved, ignore=shutil.ignore_patterns(".lock"))
    assert cli.main(["--resume", str(moved), "--quiet"]) == 0
    assert (moved / outputs.SUMMARY_MARKDOWN).stat().st_size > 0 and not (moved / CHECKPOINT_FILE).exists()


@pytest.mark.slow
def test_a_garbage_checkpoint_is_named_as_such_not_as_pickled_data(tmp_path, capsys):
    config = _config(tmp_path, buffer_size=1_000)
    run = tmp_path / "run"
    assert cli.main([str(config), "--out", str(run), "--quiet", "--time-limit", "1e-6"]) == 130
    (run / CHECKPOINT_FILE).write_bytes(b"this is not a checkpoint\n" * 10)
    capsys.readouterr()
    assert cli.main(["--resume", str(run), "--quiet"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "not an .npz archive" in line and "pickle" not in line


@pytest.mark.slow
def test_a_resume_whose_params_folder_cannot_be_changed_is_refused_before_training(capsys):
    """A read-only params/ (nobody's run, root's params/): refused in one line before any training, not after it."""
    import os
    import sys
    import tempfile

    root = Path(tempfile.mkdtemp(prefix="ddpg_jax_readonly_"))  # not under pytest's tmp_path, which only root may enter
    try:
        root.chmod(0o777)
        config = _config(root, buffer_size=1_000)
        run = root / "run"
        assert cli.main([str(config), "--out", str(run), "--quiet", "--time-limit", "1e-6"]) == 130
        (run / "params").mkdir()
        for path in [root, *root.rglob("*")]:
            path.chmod(0o777 if path.is_dir() else 0o666)
            if os.geteuid() == 0:
                os.chown(path, 65534, 65534)
        if os.geteuid() == 0:
            os.chown(run / "params", 0, 0)
        (run / "params").chmod(0o555)
        as_nobody = ("import os, sys; from ddpg_jax import cli\n"
                     "if os.geteuid() == 0:\n    os.setgid(65534); os.setuid(65534)\n"
                     "sys.exit(cli.main(sys.argv[1:]))")
        done = subprocess.run([sys.executable, "-c", as_nobody, "--resume", str(run), "--quiet"], cwd=root,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 2, done.stderr[-2000:]
        line = _one_error_line(done.stderr)
        assert "params" in line and "cannot be changed" in line
        assert load_checkpoint_meta(run)["chunks_done"] == 1  # nothing trained
    finally:
        subprocess.run(["chmod", "-R", "u+rwx", str(root)], check=True)
        shutil.rmtree(root)
