"""What a run shows while it trains and when it ends: the progress bar, and the line of its timings.

:class:`ProgressBar` is a driver ``progress_fn`` (:func:`ddpg_jax.driver.run_population`):
it draws one line per chunk (``eval_every`` environment steps), never per step, from the
metrics the driver hands it. :func:`timing_lines` reads a finished run's timings.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Mapping, TextIO


class ProgressBar:
    """A one-line text progress bar, redrawn once per chunk: the driver's ``progress_fn``.

    On a terminal the line is redrawn in place; elsewhere (a log file, CI) each update
    is a new line.
    """

    def __init__(self, stream: TextIO | None = None, width: int = 24):
        self.stream = stream or sys.stderr
        self.width = width
        self.started = time.perf_counter()
        self.in_place = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._drawn = False

    def __call__(self, step: int, metrics: Mapping[str, Any]) -> None:
        done = metrics["agent_steps"] / metrics["agent_steps_total"]
        elapsed = time.perf_counter() - self.started
        this_run = (metrics["agent_steps"] - metrics["agent_steps_start"]) / metrics["agent_steps_total"]
        filled = int(round(done * self.width))
        parts = [f"[{'#' * filled}{'-' * (self.width - filled)}] {done:4.0%}"]
        if metrics["num_slices"] > 1:
            parts.append(f"slice {metrics['slice'] + 1}/{metrics['num_slices']}")
        parts += [
            f"{metrics['env_steps']:,}/{metrics['env_steps_total']:,} env steps",
            f"{si(metrics['time/agent_steps_per_second'])} agent-steps/s",
            f"eval {fixed(metrics['eval/episode_return'])}",
            f"train {fixed(metrics['train/episode_return'])}",
            *([f"{metrics['diverged']:,} of {metrics['members_total']:,} diverged"] if metrics.get("diverged") else []),
            f"{clock(elapsed)} elapsed, ETA {clock(elapsed * (1 - done) / this_run) if this_run else '?'}",
        ]
        self._write(" | ".join(parts))

    def note(self, text: str) -> None:
        self._write(text)

    def close(self) -> None:
        if self.in_place and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
        self._drawn = False

    def _write(self, line: str) -> None:
        self.stream.write(f"\r{line}\033[K" if self.in_place else line + "\n")
        self.stream.flush()
        self._drawn = True


def timing_lines(timings: Mapping[str, Any]) -> list[str]:
    """A finished call's throughput (:class:`~ddpg_jax.driver.RunResult`'s ``timings``), and the whole run's after a resume."""
    if not timings["chunks"]:  # nothing trained: a resume of a run whose last checkpoint was its end
        return []
    trained = timings["agent_steps_trained"]
    lines = [f"{trained:,} agent-steps in {timings['total']:.1f} s ({si(trained / timings['chunks'])} agent-steps/s; "
             f"first chunk {timings['first_chunk']:.1f} s, compilation included)"]
    whole = timings["run"]
    if whole["calls"] > 1:
        lines.append(f"the whole run, over {whole['calls']} calls: {whole['agent_steps_trained']:,} agent-steps in {whole['total']:.1f} s")
    return lines


def si(x: float) -> str:
    """``x`` with an SI prefix: 15300 -> 15.3k."""
    for unit, scale in (("M", 1e6), ("k", 1e3)):
        if abs(x) >= scale:
            return f"{x / scale:.1f}{unit}"
    return f"{x:.0f}"


def fixed(x: float) -> str:
    return "-" if x != x else f"{x:.2f}"  # NaN: no episode ended in this chunk


def clock(seconds: float) -> str:
    """``seconds`` as m:ss, or h:mm:ss from an hour."""
    minutes, s = divmod(int(round(seconds)), 60)
    h, m = divmod(minutes, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"
