"""The files that say where a run directory's run is, and :func:`run_status`: light, no JAX import.

``experiments/run_all.py`` (and through it ``benchmarks/gpu_session.py``) asks :func:`run_status` from a
process that must not start a JAX backend (it would take device memory from the runs it
launches), so this module imports nothing of the package.
"""

from __future__ import annotations

from pathlib import Path

CONFIG_FILE = "config.json"  # the run's spec: written first, read by --resume
CHECKPOINT_FILE = "checkpoint.npz"  # while the run is unfinished: its position
SUMMARY_FILE = "summary.csv"  # the summary table: written with the results (ddpg_jax.outputs.table_csv's name for it)
GYMNASIUM_EVAL_FILE = "gymnasium_eval{suffix}.csv"  # ddpg_jax.evaluate's rows, per --actor (actor_suffix)
GYMNASIUM_SUMMARY_FILE = "gymnasium_summary{suffix}.md"  # and its summary


def actor_suffix(actor: str) -> str:
    """The suffix of ddpg_jax.evaluate's files for ``--actor`` (none for the final actor)."""
    return "" if actor == "final" else f"_{actor}"


def run_status(run_dir) -> str:
    """The one answer to "is this run finished?": ``done``, ``interrupted`` or ``new``.

    ``done``: its results are written (``summary.csv``) and its checkpoint is gone, the last
    thing a finished run does; ``interrupted``: it has a ``config.json`` and is not done
    (``--resume`` continues it, or writes the results that a run killed while writing them
    left unwritten); ``new``: neither. The command line and ``experiments/run_all.py`` (the GPU
    runner's training goes through it) both ask this."""
    run_dir = Path(run_dir)
    if (run_dir / SUMMARY_FILE).is_file() and not (run_dir / CHECKPOINT_FILE).exists():
        return "done"
    return "interrupted" if (run_dir / CONFIG_FILE).is_file() else "new"
