"""Live logging to TensorBoard or Weights & Biases, written from the host between chunks.

    python -m ddpg_jax.run sweep.py --log tensorboard      # RUN_DIR/tensorboard: tensorboard --logdir RUN_DIR/tensorboard
    python -m ddpg_jax.run sweep.py --log wandb            # WANDB_PROJECT (default ddpg-jax), WANDB_MODE=offline, ...

Both are optional (``pip install "ddpg-jax[tensorboard]"``, ``"ddpg-jax[wandb]"``) and off
by default. After every chunk, never inside the compiled program, the chunk's records
(the rows that ``eval.csv`` and ``losses.csv`` get) become scalars at the chunk's
environment step per member:

* per member ``k``: ``eval/return/member_k`` (the mean over its evaluation episodes) and,
  for each of the algorithm's metrics, ``losses/<metric>/member_k``;
* per combination ``c``: ``<name>/combination_c/mean``, ``.../ci95_low`` and
  ``.../ci95_high``, the mean over its seeds and its 95% bootstrap CI (as in the summary:
  a seed that diverged is left out from the chunk it diverged in on, and
  ``<name>/combination_c/seeds`` says how many remain; a population trained in slices of
  ``members_per_slice`` members logs, at each step, the seeds of the slice in training);
* for the whole population: ``eval/return/mean``, the mean evaluation return over its
  members (those that diverged left out, as above).

The run's spec (config, sweep, seeds, ...) is the hyperparameters: TensorBoard's
hparams, whose metric is ``eval/return/mean``, and a ``config`` text; W&B's run config.

Logging is part of the run: ``config.json`` keeps the backends (and the W&B run's id), and
``--resume`` logs on as the run did. A chunk is logged before it is checkpointed, and a
resumed run's loggers drop (TensorBoard) or key on (W&B) the steps the interrupted process
logged past its last checkpoint, so every step is in the logs once, wherever the run was
stopped or killed (see :class:`TensorBoardLogger`, :class:`WandbLogger`).
"""

from __future__ import annotations

import importlib.util
import json
import os
import secrets
import string
import time
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import numpy as np

from ddpg_jax.outputs import bootstrap_mean_ci
from ddpg_jax.population import Population

BACKENDS = {"tensorboard": "tensorboardX", "wandb": "wandb"}  # --log choice -> the module it needs
RUN_DIR_ENTRIES = {"tensorboard": "tensorboard", "wandb": "wandb"}  # --log choice -> the folder it writes in RUN_DIR
_EVENT_FILE = r"events\.out\.tfevents\.\d+\.[^/]+"  # tensorboardX's name: time and host
_WANDB_RUN = r"wandb/(offline-)?run-\d{8}_\d{6}-[a-z0-9]+"  # one folder per process that logged the W&B run
# What --log writes into a run directory, as paths relative to it (see run_dir.RUN_PATHS): TensorBoard's event
# files (a run in slices has a folder per slice, see TensorBoardLogger), and W&B's folders and files by W&B's names.
# Below a W&B run folder's files/, logs/ and tmp/, the names are W&B's own choice (its media, code and logs).
RUN_DIR_PATTERNS = (
    "tensorboard", rf"tensorboard/(slice_\d+/)?{_EVENT_FILE}", r"tensorboard/slice_\d+",
    "wandb", r"wandb/debug(-internal)?\.log", _WANDB_RUN, rf"{_WANDB_RUN}/run-[a-z0-9]+\.wandb(\.syncstate|\.synced)?",
    rf"{_WANDB_RUN}/(files|logs|tmp)(/.+)?",
)
RUN_DIR_LINKS = (r"wandb/latest-run", r"wandb/debug(-internal)?\.log", rf"{_WANDB_RUN}/logs/.+")  # the symbolic links W&B makes
POPULATION_METRIC = "eval/return/mean"  # one number per chunk for the whole run: TensorBoard's HParams metric


def missing_backend(name: str) -> str | None:
    """Why ``--log name`` cannot run here, or None when it can."""
    module = BACKENDS[name]
    if importlib.util.find_spec(module) is None:
        return f"--log {name} needs {module}: pip install \"ddpg-jax[{name}]\""
    return None


def chunk_scalars(records: Mapping[str, Mapping[str, np.ndarray]], population: Population,
                  diverged: frozenset[int] = frozenset()) -> dict[str, float]:
    """One chunk's evaluations and metrics as scalars, per member, per combination and for the population (see the module docstring).

    Members in ``diverged`` (or in the chunk's own ``divergence`` rows) keep their
    per-member scalars but are left out of the per-combination and population ones.
    """
    diverged = set(diverged) | set(np.asarray(records.get("divergence", {}).get("member", [])).tolist())
    evals, losses = records["evaluations"], records["losses"]
    per_member = {"eval/return": _mean_by_member(evals["member"], evals["return"])}
    for name, values in losses.items():
        if name not in ("member", "step"):
            per_member[f"losses/{name}"] = dict(zip(losses["member"].tolist(), np.asarray(values, np.float64)))
    scalars = {}
    for name, by_member in per_member.items():
        for member, value in sorted(by_member.items()):
            scalars[f"{name}/member_{member}"] = float(value)
        for c in sorted({int(population.combination[m]) for m in by_member}):
            values = np.array([v for m, v in by_member.items() if population.combination[m] == c and m not in diverged])
            values = values[np.isfinite(values)]
            if values.size == 0:  # e.g. the losses before learning starts, or every seed diverged
                continue
            mean, low, high = bootstrap_mean_ci(values)
            scalars.update({f"{name}/combination_{c}/mean": mean, f"{name}/combination_{c}/ci95_low": low,
                            f"{name}/combination_{c}/ci95_high": high, f"{name}/combination_{c}/seeds": float(values.size)})
    kept = np.array([v for m, v in per_member["eval/return"].items() if m not in diverged], np.float64)
    kept = kept[np.isfinite(kept)]
    if kept.size:
        scalars[POPULATION_METRIC] = float(kept.mean())
    return scalars


def _mean_by_member(members: np.ndarray, values: np.ndarray) -> dict[int, float]:
    return {int(m): float(np.mean(values[members == m])) for m in np.unique(members)}


def hyperparameters(spec: Mapping[str, Any]) -> dict[str, float | str | bool]:
    """A run's spec (``RunSpec.to_json()``) as flat scalars: every config field, and the sweep's shape."""
    flat = {}
    for name, value in spec["config"].items():
        flat[name] = ",".join(map(str, value)) if isinstance(value, (list, tuple)) else value
    flat["sweep"] = json.dumps(spec["sweep"])
    flat["seeds"] = spec["seeds"]
    return flat


class TensorBoardLogger:
    """Event files in ``RUN_DIR/tensorboard`` (tensorboardX: no TensorFlow needed); a run in slices gets ``tensorboard/slice_<k>``
    per slice, a TensorBoard run of its own (the steps start again with each slice).

    Each writer this process opens marks its first step as a restart (a ``SessionLog.START``
    event, what tensorboardX's ``purge_step`` writes): TensorBoard's readers then drop what an earlier process of the same
    run logged at or after that step, the chunks that process trained past its last
    checkpoint. With chunks logged before they are checkpointed (see
    :func:`ddpg_jax.driver.run_population`), a resumed run's event files hold each step once."""

    def __init__(self, run_dir: str | Path, spec: Mapping[str, Any], wandb_run_id: str | None = None):
        self.root, self.spec = Path(run_dir) / RUN_DIR_ENTRIES["tensorboard"], spec
        self.writer, self.slice = None, None

    def _open(self, slice_index: int, num_slices: int, first_step: int) -> None:
        # tensorboardX's own event-file writer, without SummaryWriter's queue and thread: SummaryWriter's flush() does
        # not wait for the queue, so a kill just after it could lose the chunk's last events.
        from tensorboardX.event_file_writer import EventsWriter
        from tensorboardX.proto.event_pb2 import Event, SessionLog
        from tensorboardX.summary import hparams, text

        self.close()
        folder = self.root / f"slice_{slice_index}" if num_slices > 1 else self.root
        folder.mkdir(parents=True, exist_ok=True)
        started_before = any(folder.glob("events.out.tfevents.*"))
        self.writer, self.slice = EventsWriter(str(folder / "events")), slice_index
        self.writer.write_event(Event(wall_time=time.time(), step=first_step, session_log=SessionLog(status=SessionLog.START)))  # the purge
        if not started_before:  # the run's header, once per folder (a resume's writer would repeat it)
            summaries = [*hparams(hyperparameters(self.spec), {POPULATION_METRIC: float("nan")}),  # its values: that tag's scalars
                         text("config", "```json\n" + json.dumps(self.spec, indent=1) + "\n```")]
            for summary in summaries:
                self.writer.write_event(Event(wall_time=time.time(), step=0, summary=summary))

    def log(self, point: "LogPoint", scalars: Mapping[str, float]) -> None:
        from tensorboardX.proto.event_pb2 import Event
        from tensorboardX.summary import scalar

        if self.slice != point.slice:
            self._open(point.slice, point.num_slices, point.step)
        for tag, value in scalars.items():
            self.writer.write_event(Event(wall_time=time.time(), step=point.step, summary=scalar(tag, value)))
        self.writer.flush()  # written through to the file: a process killed now has logged the whole chunk

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


class WandbLogger:
    """A W&B run in ``RUN_DIR/wandb``, configured by W&B's own variables (WANDB_PROJECT, WANDB_MODE, ...).

    The run's id is the one ``config.json`` keeps (``log.wandb_run_id``), so a resumed run continues the same W&B run
    (``resume="allow"``). Each chunk is W&B step ``chunks_done`` of the whole run (1, 2, ... across slices), with
    ``env_steps`` as the charts' x axis: a chunk logged again after a resume (trained past the last checkpoint, then
    again from it, with the same numbers) is the same W&B step, which W&B keeps once."""

    def __init__(self, run_dir: str | Path, spec: Mapping[str, Any], wandb_run_id: str | None = None):
        import wandb

        self.run = wandb.init(project=os.environ.get("WANDB_PROJECT", "ddpg-jax"), name=spec["name"], dir=str(run_dir),
                              config=dict(spec), id=wandb_run_id, resume="allow")
        self.run.define_metric("env_steps")
        self.run.define_metric("*", step_metric="env_steps")

    def log(self, point: "LogPoint", scalars: Mapping[str, float]) -> None:
        self.run.log({"env_steps": point.step, **scalars}, step=point.chunks_done)

    def close(self) -> None:
        self.run.finish()


LOGGERS = {"tensorboard": TensorBoardLogger, "wandb": WandbLogger}


class LogPoint(NamedTuple):
    """Where a chunk's scalars go: its environment step (the x axis), its slice, and the chunks done in the whole run."""

    step: int
    slice: int = 0
    num_slices: int = 1
    chunks_done: int = 1


def new_wandb_run_id() -> str:
    """An id for a new W&B run (W&B's own form: 8 lowercase letters and digits), kept in config.json to resume it."""
    alphabet = string.ascii_lowercase + string.digits
    return "".join(secrets.choice(alphabet) for _ in range(8))


class ChunkLogger:
    """A driver ``progress_fn`` that writes each chunk's scalars to ``loggers``, then calls ``then``."""

    def __init__(self, loggers: Sequence[Any], population: Population, then: Callable | None = None):
        self.loggers, self.population, self.then = list(loggers), population, then

    def __call__(self, step: int, metrics: Mapping[str, Any]) -> None:
        # every member that diverged so far, before this run was resumed too
        scalars = chunk_scalars(metrics["records"], self.population, frozenset(metrics.get("diverged_members", ())))
        point = LogPoint(metrics["env_steps"], metrics.get("slice", 0), metrics.get("num_slices", 1), metrics.get("chunks_done", 1))
        for logger in self.loggers:
            logger.log(point, scalars)
        if self.then is not None:
            self.then(step, metrics)

    def close(self) -> None:
        for logger in self.loggers:
            logger.close()


def make_loggers(names: Sequence[str], run_dir: str | Path, spec: Mapping[str, Any], wandb_run_id: str | None = None) -> list:
    return [LOGGERS[name](run_dir, spec, wandb_run_id) for name in dict.fromkeys(names)]
