"""The host loop: train a population chunk by chunk, with progress, records, checkpoints and hooks.

``trainer.train`` runs a whole population in one program, but it says nothing until it
ends. :func:`run_population` instead calls ``trainer.chunk`` once per ``eval_every``
environment steps, and between two calls (never inside one) it

1. moves the chunk's metrics to the host and keeps its rows (:mod:`ddpg_jax.records`);
2. calls each hook (:mod:`ddpg_jax.hooks`), which may change the members' state and
   hyperparameters: a schedule's values, PBT's copies (:mod:`ddpg_jax.hparam_changes`);
3. calls ``progress_fn(step, metrics)`` (the Brax contract);
4. every ``checkpoint_every`` chunks, or once ``checkpoint_seconds`` have passed since the
   last one, and at every slice's end, writes the run's position (:mod:`ddpg_jax.resume`)
   atomically, so that an interrupted run resumes exactly.

A population larger than ``config.members_per_slice`` runs in slices of that many members,
one after the other (:mod:`ddpg_jax.slicing`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import jax
import numpy as np

from ddpg_jax.cluster import is_writer
from ddpg_jax.config import Config
from ddpg_jax.hooks import Hook, SliceView
from ddpg_jax.hparam_changes import make_hooks
from ddpg_jax.pbt import PBT, Schedule
from ddpg_jax.population import Population
from ddpg_jax.records import chunk_records, chunk_summary, tables
from ddpg_jax.resume import (Cadence, Position, agent_steps_done, concat_params, final_params, restore, run_fingerprint, run_timings,
                             save, state_on_host)
from ddpg_jax.sharding import make_mesh, shard_trainer
from ddpg_jax.slicing import member_slices, slice_size
from ddpg_jax.train import Trainer, make_train, member_keys

ProgressFn = Callable[[int, Mapping[str, Any]], None]


@dataclasses.dataclass(frozen=True)
class RunResult:
    """What a finished run hands to :mod:`ddpg_jax.outputs`: records and final networks.

    ``episodes``, ``evaluations`` and ``losses`` are dicts of equal-length numpy columns (see
    :func:`ddpg_jax.records.tables`); ``params`` maps the algorithm's ``networks`` to param trees with a leading member
    axis, in population order, plus ``best_actor`` (each member's actor at its best in-JAX evaluation). ``divergence``
    has one row per divergence (a member's first non-finite step; PBT's copy may revive it, and it may diverge again).
    ``timings`` are wall-clock seconds of this call: ``chunks`` (device work, the first chunk's compile included),
    ``first_chunk``, ``checkpoint`` and ``progress`` (host overheads), ``total``, ``agent_steps_trained`` by this call,
    and ``run``, the same summed over every call of the run (:func:`ddpg_jax.resume.run_timings`)."""

    episodes: dict
    evaluations: dict
    losses: dict
    params: dict
    timings: dict
    divergence: dict = dataclasses.field(default_factory=dict)  # see records.DIVERGENCE_COLUMNS; empty: none diverged
    hyperparameters: dict = dataclasses.field(default_factory=dict)  # pbt.HPARAM_COLUMNS; empty: they never changed
    pbt: dict = dataclasses.field(default_factory=dict)  # pbt.pbt_columns; empty: no pbt block


def run_population(
    config: Config,
    population: Population,
    progress_fn: ProgressFn | None = None,
    checkpoint_dir: str | Path | None = None,
    checkpoint_every: int | None = 1,
    trainer: Trainer | None = None,
    devices=None,
    stop_fn: Callable[[], bool] | None = None,
    started_fn: Callable[[], None] | None = None,
    pbt: PBT | None = None,
    schedule: Schedule | None = None,
    hooks: Sequence[Hook] = (),
    checkpoint_seconds: float | None = None,
) -> RunResult:
    """Train every member of ``population`` for ``config.total_steps`` and return the records.

    Args:
      progress_fn: called once per chunk as ``progress_fn(step, metrics)``, where
        ``step`` is the agent-steps done so far (environment steps summed over
        members, monotonic across slices) and ``metrics`` holds ``env_steps`` (per
        member, in the current slice), ``env_steps_total``, ``agent_steps``,
        ``agent_steps_total``, ``agent_steps_start`` (done before this call: a resume),
        ``slice``, ``num_slices``, ``members``, ``chunks_done`` (of the whole run, this one
        included: 1, 2, ... across slices), ``diverged`` (how many members of the whole
        run have non-finite losses or parameters now, PBT's revived copies not counted; ``diverged_members``, which)
        and ``members_total``, the
        slice's ``eval/episode_return``, ``train/episode_return`` (both without diverged
        members), ``train/episodes``,
        ``losses/*`` and ``time/chunk_seconds``, ``time/env_steps_per_second``,
        ``time/agent_steps_per_second``; and ``records``, the chunk's rows of every table
        (what :mod:`ddpg_jax.loggers` writes). It is called before the chunk's checkpoint
        (if one is due), so that a checkpointed chunk has always been reported: a run
        killed in between reports that chunk again when it resumes, never not at all.
        Raising ``KeyboardInterrupt`` from it stops the run like Ctrl-C, after the chunk's
        checkpoint.
      checkpoint_dir: where ``checkpoint.npz`` lives. If it already holds a checkpoint
        of this same run (config, seeds, hyperparameters), training continues from it;
        one of another run raises :class:`~ddpg_jax.checkpoint.CheckpointError`.
      checkpoint_every, checkpoint_seconds: write a checkpoint every this many chunks of the
        whole run, and after the first chunk that ends this many seconds after the last
        checkpoint (:class:`~ddpg_jax.resume.Cadence`; None: not that rule); always after a slice's last chunk.
      trainer: a prebuilt ``make_train(config)``, to share its compile between calls.
      devices: the devices to shard each slice's members over (default: all of
        ``jax.devices()``, every host's in a multi-host run). A slice is padded to a
        multiple of their number; checkpoints hold only real members, so a run can
        resume on a different number of devices.
      stop_fn: asked after every chunk; when it returns True, the run writes a
        checkpoint (whatever ``checkpoint_every`` says) and stops by raising
        ``KeyboardInterrupt``: a time limit that loses no finished chunk.
      started_fn: called once the checkpoint (if any) is restored and checked, before
        the first chunk: what a caller writes there is not written for a run that its
        checkpoint refuses.
      pbt: population-based training (:class:`ddpg_jax.pbt.PBT`) over the whole population: one
        that would run in slices (``config.members_per_slice`` below its size) raises
        :class:`~ddpg_jax.config.ConfigError`, as any block that could never act does.
      schedule: hyperparameters that every member takes at given steps
        (:class:`ddpg_jax.pbt.Schedule`, e.g. a PBT run's ``pbt_schedule.json``).
        ``pbt`` and ``schedule`` are one hook (:mod:`ddpg_jax.hparam_changes`).
      hooks: more between-chunks hooks (:mod:`ddpg_jax.hooks`), called in order after it.

    On ``KeyboardInterrupt`` nothing more is written: the last checkpoint is the
    resume point, and the exception propagates.
    """
    cadence = Cadence(checkpoint_every, checkpoint_seconds)
    hooks = [*make_hooks(config, population, pbt, schedule), *hooks]  # validated before anything is built
    trainer = trainer if trainer is not None else make_train(config)
    devices = jax.devices() if devices is None else list(devices)
    if len(devices) > 1:  # members are independent: split each slice over the devices
        trainer = shard_trainer(trainer, make_mesh(devices))
    slices = member_slices(population.size, config.members_per_slice, multiple=len(devices))
    fingerprint = run_fingerprint(config, population, slice_size(population.size, config.members_per_slice), hooks)
    schema = tables(trainer.algorithm.metrics, {name: columns for hook in hooks for name, columns in hook.tables.items()})
    position = restore(checkpoint_dir, fingerprint, trainer, population, slices, schema)
    if started_fn is not None:
        started_fn()
    loop = _ChunkLoop(config, population, trainer, slices, position, checkpoint_dir, cadence, fingerprint, hooks)
    while not loop.finished:
        loop.train_slice(progress_fn, stop_fn)
    return loop.result()


class _CallTimings:
    """Wall-clock seconds of one call of :func:`run_population` (see :class:`RunResult`), and its agent-steps so far."""

    def __init__(self, agent_steps_start: int):
        self.seconds = {"chunks": 0.0, "first_chunk": math.nan, "checkpoint": 0.0, "progress": 0.0}
        self.started = time.perf_counter()
        self.agent_steps_start = self.agent_steps = agent_steps_start

    def chunk(self, seconds: float, agent_steps: int) -> None:
        self.seconds["chunks"] += seconds
        if math.isnan(self.seconds["first_chunk"]):
            self.seconds["first_chunk"] = seconds
        self.agent_steps += agent_steps

    def add(self, what: str, since: float) -> None:
        self.seconds[what] += time.perf_counter() - since

    def so_far(self) -> dict:
        return {**self.seconds, "total": time.perf_counter() - self.started, "agent_steps_trained": self.agent_steps - self.agent_steps_start}


class _ChunkLoop:
    """The chunks of one call of :func:`run_population`, from ``position`` on: train, keep the rows, hooks, report, checkpoint."""

    clock = staticmethod(time.monotonic)  # what checkpoint_seconds is measured on

    def __init__(self, config: Config, population: Population, trainer: Trainer, slices, position: Position,
                 checkpoint_dir, cadence: Cadence, fingerprint: dict, hooks: Sequence[Hook]):
        self.config, self.population, self.trainer, self.slices, self.position = config, population, trainer, slices, position
        self.checkpoint_dir = checkpoint_dir if is_writer() else None  # in a multi-host run, process 0 writes; the others only compute
        self.cadence, self.fingerprint, self.hooks = cadence, fingerprint, hooks
        self.last_checkpoint = self.clock()
        self.diverged = self._diverged_now()  # before a resume too
        self.timings = _CallTimings(agent_steps_done(slices, position, config))

    @property
    def finished(self) -> bool:
        return self.position.slice == len(self.slices)

    def train_slice(self, progress_fn: ProgressFn | None, stop_fn: Callable[[], bool] | None) -> None:
        """The current slice's remaining chunks. Raises ``KeyboardInterrupt`` when ``stop_fn`` asks, after that chunk's checkpoint."""
        position, records = self.position, self.position.records
        members, n_real = self.slices[position.slice]
        view = SliceView(position.slice, members, n_real, self.population.select(members))
        hparams = view.population.hparams
        for hook in self.hooks:
            hparams = hook.start_slice(view, hparams, records, position.saved)
        position.saved = None
        state = position.state if position.state is not None else self.trainer.init(member_keys(view.population.seeds), hparams)
        for chunk_index in range(position.chunks_done, self.config.num_chunks):
            started = time.perf_counter()
            state, metrics = self.trainer.chunk(state, hparams)  # donates the previous state
            rows = self._new_divergences(chunk_records(metrics, members, n_real, chunk_index, self.config))  # waits for the device
            seconds = time.perf_counter() - started
            self.timings.chunk(seconds, n_real * self.config.eval_every)
            records.add_rows(rows)
            self._advance(state, n_real, chunk_index + 1)
            if position.chunks_done:  # between two chunks of this slice (its last closed it)
                for hook in self.hooks:
                    state, hparams = hook.between_chunks(view, position.chunks_done * self.config.eval_every, state, hparams,
                                                         records, self.diverged)
                self.diverged = self._diverged_now()
                position.state = state  # what the checkpoint keeps: after the hooks' changes
            self._after_chunk(progress_fn, stop_fn, rows, view, chunk_index + 1, seconds)

    def _after_chunk(self, progress_fn, stop_fn, rows: dict, view: SliceView, chunks_done: int, seconds: float) -> None:
        """Report the chunk, then checkpoint if due; stop (``KeyboardInterrupt``) if ``stop_fn`` or ``progress_fn`` asks."""
        stop = stop_fn is not None and not self.finished and stop_fn()
        interrupted = None
        if progress_fn is not None:  # before the checkpoint: a chunk checkpointed is always reported (and logged) too
            try:
                self._report(progress_fn, rows, view, chunks_done, seconds)
            except KeyboardInterrupt as e:  # stops the run after the chunk's checkpoint, as a Ctrl-C there would
                interrupted = e
        if stop or self._checkpoint_due(view.index * self.config.num_chunks + chunks_done):
            self._checkpoint(view.n_real)
        if interrupted is not None:
            raise interrupted
        if stop:
            raise KeyboardInterrupt("stop_fn asked to stop")

    def _diverged_now(self) -> set:
        """The members whose last recorded divergence no hook has answered with a finite state (``Hook.revived``)."""
        records = self.position.records
        return set(records.table("divergence")["member"].tolist()) - set().union(*(h.revived(records) for h in self.hooks))

    def _new_divergences(self, rows: dict) -> dict:
        """``rows`` with divergence rows only for members not diverged now: a diverged member stays so until revived."""
        divergence = rows["divergence"]
        new = ~np.isin(divergence["member"], list(self.diverged))
        rows["divergence"] = {c: v[new] for c, v in divergence.items()}
        self.diverged.update(rows["divergence"]["member"].tolist())
        return rows

    def _advance(self, state, n_real: int, chunks_done: int) -> None:
        """Move past the chunk. A slice's last chunk closes it (its final params kept, its state dropped) before the
        checkpoint, so that the checkpoint says so."""
        if chunks_done == self.config.num_chunks:
            params = final_params(state, self.trainer.algorithm.networks)
            self.position.done_params.append(jax.tree.map(lambda x: x[:n_real], params))
            self.position.slice, self.position.chunks_done, self.position.state = self.position.slice + 1, 0, None
        else:
            self.position.chunks_done, self.position.state = chunks_done, state

    def _checkpoint_due(self, chunks_done_in_run: int) -> bool:
        """After a slice's last chunk (it has just closed), and when the cadence says."""
        return self.position.chunks_done == 0 or self.cadence.due(chunks_done_in_run, self.clock() - self.last_checkpoint)

    def _checkpoint(self, n_real: int) -> None:
        if self.checkpoint_dir is None and jax.process_count() == 1:
            return
        started = time.perf_counter()
        state = state_on_host(self.position, n_real)  # on every process, the writer's or not
        if self.checkpoint_dir is not None:
            hook_arrays = {k: v for hook in self.hooks for k, v in hook.arrays().items()}
            save(self.checkpoint_dir, self.position, state, hook_arrays, self.fingerprint, len(self.slices),
                 self.config.num_chunks, self.timings.so_far())
        self.timings.add("checkpoint", started)
        self.last_checkpoint = self.clock()

    def _report(self, progress_fn: ProgressFn, rows: dict, view: SliceView, chunks_done: int, seconds: float) -> None:
        started = time.perf_counter()
        config, agent_steps = self.config, self.timings.agent_steps
        progress_fn(agent_steps, {
            "env_steps": chunks_done * config.eval_every, "env_steps_total": config.total_steps,
            "agent_steps": agent_steps, "agent_steps_start": self.timings.agent_steps_start,
            "agent_steps_total": self.population.size * config.total_steps,
            "slice": view.index, "num_slices": len(self.slices), "members": view.n_real,
            "chunks_done": view.index * config.num_chunks + chunks_done,
            "diverged": len(self.diverged), "diverged_members": sorted(self.diverged), "members_total": self.population.size,
            **chunk_summary(rows, self.diverged), "records": rows,
            "time/chunk_seconds": seconds,
            "time/env_steps_per_second": config.eval_every / seconds,
            "time/agent_steps_per_second": view.n_real * config.eval_every / seconds,
        })  # fmt: skip
        self.timings.add("progress", started)

    def result(self) -> RunResult:
        timings = self.timings.so_far()
        timings["run"] = run_timings([*self.position.earlier_calls, dict(timings)])
        records = self.position.records
        return RunResult(
            episodes=records.table("episodes"),
            evaluations=records.table("evaluations"),
            losses=records.table("losses"),
            params=concat_params(self.position.done_params),
            timings=timings,
            divergence=records.table("divergence"),
            hyperparameters=records.table("hyperparameters") if "hyperparameters" in records.schema else {},
            pbt=records.table("pbt") if "pbt" in records.schema else {},
        )
