"""The host loop: train a population chunk by chunk, with progress, records and checkpoints.

``trainer.train`` runs a whole population in one program, but it says nothing until it
ends. :func:`run_population` instead calls ``trainer.chunk`` once per ``eval_every``
environment steps, and between two calls (never inside one) it

1. moves the chunk's metrics to the host and keeps the compact records: one row per
   finished training episode, per evaluation episode, per member's chunk losses, and
   per member that diverged (its first non-finite loss or parameters, found in JAX);
2. calls ``progress_fn(step, metrics)`` (the Brax contract);
3. every ``checkpoint_every`` chunks, writes the whole ``TrainState`` and those records
   atomically (:mod:`ddpg_jax.checkpoint`), so that an interrupted run resumes exactly.

Between two chunks a run may also change its members' hyperparameters (:mod:`ddpg_jax.pbt`):
a replayed ``schedule`` sets them at given steps, and population-based training
(``pbt``) copies the best members' states over the worst and perturbs their values.
Then the ``hyperparameters`` table records each member's values from each step they
changed at, and the ``pbt`` table each copy.

A population larger than ``config.members_per_slice`` runs in *slices* of that many
members, one after the other. The last slice is padded (its last member repeated) to
the same size, so that every slice reuses one compile; padding is dropped from the
results. Members never interact: a member's results depend on its seed and
hyperparameters, not on its neighbours (given one slice size, i.e. one compiled program).

Resuming is bit-exact on the same device: the restored state is the saved state, and
the compiled chunk is the same function of it.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import time
import warnings
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import jax
import numpy as np

from ddpg_jax import checkpoint as ckpt
from ddpg_jax import pbt as pbt_lib
from ddpg_jax import renamed
from ddpg_jax.config import SWEEPABLE_FIELDS, Config, HParams
from ddpg_jax.population import Population
from ddpg_jax.cluster import is_writer, to_host
from ddpg_jax.sharding import make_mesh, pad_members, shard_trainer
from ddpg_jax.train import ChunkMetrics, Trainer, make_train, member_keys

ProgressFn = Callable[[int, Mapping[str, Any]], None]


class ResumeWarning(UserWarning):
    """A checkpoint resumed with less than a fresh run would record (see ``Records.from_arrays``)."""

# The host-side tables, column name -> dtype. Member ids are the population's.
EPISODE_COLUMNS = {"member": np.int32, "env": np.int32, "step": np.int64, "return": np.float32, "length": np.int32, "terminated": np.bool_}
EVAL_COLUMNS = {"member": np.int32, "step": np.int64, "eval_episode": np.int32, "return": np.float32, "length": np.int32, "terminated": np.bool_}
LOSS_KEYS = {"member": np.int32, "step": np.int64}  # then one float32 column per field of the algorithm's metrics
# One row per diverged member: the step of its first non-finite loss (or parameters).
DIVERGENCE_COLUMNS = {"member": np.int32, "step": np.int64}
BEST_ACTOR = "best_actor"  # params/'s copy of each member's acting network at its best in-JAX evaluation (the name old runs have)


def tables(metrics: type, pbt=None, schedule=None) -> dict[str, dict]:
    """Every table's columns and dtypes, the losses' from the algorithm's ``metrics`` NamedTuple type.

    A run whose hyperparameters change (a ``pbt`` block or a ``schedule``) also keeps the
    ``hyperparameters`` table, and with ``pbt`` the ``pbt`` table (:mod:`ddpg_jax.pbt`)."""
    losses = {**LOSS_KEYS, **{name: np.float32 for name in metrics._fields}}
    schema = {"episodes": EPISODE_COLUMNS, "evaluations": EVAL_COLUMNS, "losses": losses, "divergence": DIVERGENCE_COLUMNS}
    if pbt is not None or schedule is not None:
        schema["hyperparameters"] = pbt_lib.HPARAM_COLUMNS
    if pbt is not None:
        schema["pbt"] = pbt_lib.pbt_columns(pbt)
    return schema


# --------------------------------------------------------------------------- results
@dataclasses.dataclass(frozen=True)
class RunResult:
    """What a finished run hands to :mod:`ddpg_jax.outputs`: records and final networks.

    ``episodes``, ``evaluations`` and ``losses`` are dicts of equal-length numpy
    columns (see :func:`tables`); ``params`` maps the algorithm's ``networks`` to param
    trees with a leading member axis, in population order, plus ``best_actor`` (each
    member's actor at its best in-JAX evaluation). ``divergence`` has one row per member
    whose losses or parameters became non-finite, with the step it happened at. ``timings`` are wall-clock seconds of
    this call: ``chunks`` (device work, the first chunk's compile included),
    ``first_chunk``, ``checkpoint`` and ``progress`` (host overheads) and ``total``;
    and ``agent_steps_trained`` by this call (less than the run's after a resume); and
    ``run``, the same summed over every call of the run (:func:`run_timings`: a resumed
    run's training time is ``timings["run"]["chunks"]``).
    """

    episodes: dict
    evaluations: dict
    losses: dict
    params: dict
    timings: dict
    divergence: dict = dataclasses.field(default_factory=dict)  # see DIVERGENCE_COLUMNS; empty: none diverged
    hyperparameters: dict = dataclasses.field(default_factory=dict)  # pbt.HPARAM_COLUMNS; empty: they never changed
    pbt: dict = dataclasses.field(default_factory=dict)  # pbt.pbt_columns; empty: no pbt block


class Records:
    """Host-side tables grown chunk by chunk, as lists of column blocks (cheap to append)."""

    def __init__(self, schema: Mapping[str, Mapping[str, Any]]):
        self.schema = schema  # table -> column -> dtype: see tables()
        self._blocks = {table: [] for table in schema}

    def add(self, table: str, columns: Mapping[str, np.ndarray]) -> None:
        self._blocks[table].append({c: np.asarray(columns[c], dtype) for c, dtype in self.schema[table].items()})

    def table(self, table: str) -> dict[str, np.ndarray]:
        """One table's columns, concatenated (empty arrays of the right dtype if no rows)."""
        schema, blocks = self.schema[table], self._blocks[table]
        columns = {c: np.concatenate([b[c] for b in blocks]) if blocks else np.zeros(0, dtype) for c, dtype in schema.items()}
        self._blocks[table] = [columns]  # keep it concatenated: checkpoints ask again after every chunk
        return columns

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {f"records/{t}/{c}": v for t in self.schema for c, v in self.table(t).items()}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], schema: Mapping[str, Mapping[str, Any]]) -> tuple["Records", list[str]]:
        """The records a checkpoint holds, and the metric columns it lacks (``table.column``).

        A checkpoint written before a metric existed has no column for it: its rows get NaN
        there, so that the run resumes. One written before the divergence table existed has
        none of it: no divergence was recorded. Any other missing column is a checkpoint
        this version cannot continue.
        """
        records, missing = cls(schema), []
        for t, columns in schema.items():
            rows = arrays.get(f"records/{t}/member")
            if rows is None and t in ("divergence", "hyperparameters", "pbt"):  # none recorded yet (or by an older version)
                continue
            block = {}
            for c, dtype in columns.items():
                key = f"records/{t}/{c}"
                if key in arrays:
                    block[c] = arrays[key]
                elif t == "losses" and c not in LOSS_KEYS and rows is not None:
                    block[c], missing = np.full(rows.shape, np.nan, dtype), [*missing, f"{t}.{c}"]
                else:
                    raise ckpt.CheckpointError(f"the checkpoint has no {t}.{c} records: it was written by a version this one cannot continue")
            records.add(t, block)
        return records, missing


# --------------------------------------------------------------------------- member slices
def slice_size(population_size: int, members_per_slice: int) -> int:
    """Real members per slice: ``members_per_slice``, or everyone when it is 0 or larger (the memory plan's rule too)."""
    return population_size if members_per_slice <= 0 else min(members_per_slice, population_size)


def member_slices(population_size: int, members_per_slice: int, multiple: int = 1) -> list[tuple[np.ndarray, int]]:
    """``(member indices padded to the slice size, number of real members)`` per slice.

    ``members_per_slice=0`` (or a value >= the population) means one slice of everyone.
    Every slice is padded (repeating its last member) to one size, a multiple of
    ``multiple`` (the device count, so that a slice shards evenly), so all slices share
    one compile.
    """
    size = slice_size(population_size, members_per_slice)
    padded_size = -(-size // multiple) * multiple
    slices = []
    for start in range(0, population_size, size):
        real = np.arange(start, min(start + size, population_size))
        padded = np.concatenate([real, np.full(padded_size - real.size, real[-1])])
        slices.append((padded, int(real.size)))
    return slices


def chunk_records(metrics: ChunkMetrics, members: np.ndarray, n_real: int, chunk_index: int, config: Config) -> dict:
    """The rows that one chunk adds to each table, for the real (unpadded) members only.

    ``step`` counts a member's environment steps: an episode that ends at iteration
    ``t`` of the run ends at step ``(t + 1) * num_envs``; an evaluation after chunk
    ``c`` is at step ``(c + 1) * eval_every``.
    """
    metrics = to_host(metrics)
    ep = jax.tree.map(lambda x: np.asarray(x)[:n_real], metrics.episodes)
    m, t, e = np.nonzero(ep.done)
    first_iteration = chunk_index * config.chunk_iterations
    episodes = {
        "member": members[m],
        "env": e,
        "step": (first_iteration + t + 1).astype(np.int64) * config.num_envs,
        "return": ep.episode_return[m, t, e],
        "length": ep.episode_length[m, t, e],
        "terminated": ep.terminated[m, t, e],
    }
    ev = jax.tree.map(lambda x: np.asarray(x)[:n_real], metrics.evaluation)
    eval_step = (chunk_index + 1) * config.eval_every
    n_eval = ev.episode_return.shape[1]
    evaluations = {
        "member": np.repeat(members[:n_real], n_eval),
        "step": np.full(n_real * n_eval, eval_step),
        "eval_episode": np.tile(np.arange(n_eval), n_real),
        "return": ev.episode_return.reshape(-1),
        "length": ev.episode_length.reshape(-1),
        "terminated": ev.terminated.reshape(-1),
    }
    losses = {"member": members[:n_real], "step": np.full(n_real, eval_step)}
    losses.update({name: np.asarray(v)[:n_real] for name, v in metrics.losses._asdict().items()})
    nonfinite = np.asarray(metrics.nonfinite)[:n_real]
    bad = np.flatnonzero(nonfinite >= 0)
    divergence = {"member": members[bad], "step": (nonfinite[bad].astype(np.int64) + 1) * config.num_envs}
    return {"episodes": episodes, "evaluations": evaluations, "losses": losses, "divergence": divergence}


def chunk_summary(rows: Mapping[str, Mapping[str, np.ndarray]], diverged=()) -> dict[str, float]:
    """Population means of one chunk's rows, for progress: eval return, training return, every metric.

    Members in ``diverged`` are left out, as the summary leaves them out."""
    diverged = np.asarray(list(diverged), np.int64)

    def mean(table, column):
        x = np.asarray(rows[table][column], np.float64)[~np.isin(rows[table]["member"], diverged)]
        return float(np.nanmean(x)) if np.size(x) and not np.all(np.isnan(x)) else math.nan

    return {
        "eval/episode_return": mean("evaluations", "return"),
        "train/episode_return": mean("episodes", "return"),
        "train/episodes": int(np.size(rows["episodes"]["return"])),
        **{f"losses/{k}": mean("losses", k) for k in rows["losses"] if k not in LOSS_KEYS},
    }


def final_params(state, networks: Sequence[str]) -> dict:
    """The saved ``networks`` and the best-evaluation actor of every member of a slice, as host arrays."""
    return {name: jax.tree.map(np.array, to_host(tree)) for name, tree in _param_trees(state, networks).items()}


def _param_trees(state, networks: Sequence[str]) -> dict:
    agent = state.members.agent
    return {**{name: getattr(agent, name) for name in networks}, BEST_ACTOR: state.members.best_actor}


# --------------------------------------------------------------------------- checkpoints
def run_fingerprint(config: Config, population: Population, members_per_slice: int, pbt=None, schedule=None) -> dict:
    """What a checkpoint must share with the run that resumes it (JSON-able, exact).

    Seeds and hyperparameters are listed, or for a population of more than
    ``FINGERPRINT_LIST_LIMIT`` members given by a digest, which keeps the meta small.
    A ``pbt`` block or ``schedule`` is part of it (absent from checkpoints of runs without)."""
    fingerprint = {
        "config": config.to_dict(),
        "seeds": _exact(np.asarray(population.seeds, np.int64)),
        "hparams": {name: _exact(np.asarray(getattr(population.hparams, name))) for name in SWEEPABLE_FIELDS},
        "slice_size": members_per_slice,
    }
    if pbt is not None:
        fingerprint["pbt"] = pbt.to_json()
    if schedule is not None:
        fingerprint["schedule"] = schedule.to_json()
    return fingerprint


FINGERPRINT_LIST_LIMIT = 10_000


def _exact(values: np.ndarray):
    if values.size <= FINGERPRINT_LIST_LIMIT:
        return values.tolist()
    return {"sha256": hashlib.sha256(np.ascontiguousarray(values).tobytes()).hexdigest(), "dtype": str(values.dtype), "size": int(values.size)}


@dataclasses.dataclass
class _Position:
    """Where a run is, and everything kept so far: what a checkpoint holds.

    Either a slice in progress (``chunks_done > 0`` and its ``state``), or the start of
    slice ``slice`` (``chunks_done == 0``, ``state`` None: it is built fresh from the
    seeds). ``slice == num_slices`` means the run is complete.
    """

    records: Records
    slice: int = 0
    chunks_done: int = 0
    state: Any = None
    done_params: list = dataclasses.field(default_factory=list)  # final params of finished slices
    earlier_calls: list = dataclasses.field(default_factory=list)  # timings of the calls before a resume, to their last checkpoint
    live: dict | None = None  # the slice in progress' real members' hyperparameters now (field -> [n] float32), if they change


def _state_on_host(position: _Position, n_real: int):
    """The slice's state in host memory, real members only (the padding depends on the device count, which may differ
    when the run resumes). Every process of a multi-process run calls it: gathering the members is a collective."""
    if position.state is None:
        return None
    real = to_host(position.state)
    return real._replace(members=jax.tree.map(lambda x: x[:n_real], real.members))


def _save(directory, position: _Position, state_on_host, fingerprint: dict, num_slices: int, num_chunks: int,
          timings: dict) -> None:
    arrays = position.records.to_arrays()
    if state_on_host is not None:
        arrays.update(ckpt.flatten_tree("state", state_on_host))
    if position.done_params:
        arrays.update(ckpt.flatten_tree("params", _concat_params(position.done_params)))
    if position.state is not None and position.live is not None:
        arrays.update({f"live/{name}": np.asarray(v, np.float32) for name, v in position.live.items()})
    meta = {
        **fingerprint,
        "slice": position.slice,
        "chunks_done": position.chunks_done,
        "num_slices": num_slices,
        "num_chunks": num_chunks,
        "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "timings": [*position.earlier_calls, timings],  # every call's, this one's up to now
    }
    ckpt.save_checkpoint(directory, arrays, meta)


def _with_later_defaults(meta: dict) -> dict:
    """A checkpoint's fingerprint with its config's fields under their current names, and those added since at their defaults.

    A field a checkpoint predates could not be swept either, so every member had its
    default; a checkpoint of this version is returned as it is.
    """
    config = {**Config().to_dict(), **renamed.migrate_config(meta.get("config", {}))}
    members = len(meta.get("seeds", []))
    defaults = {name: [float(np.float32(config[name]))] * members for name in SWEEPABLE_FIELDS}
    return {**meta, "config": config, "hparams": {**defaults, **meta.get("hparams", {})}}


def _load(directory, fingerprint: dict, state_template, params_template, slices, schema) -> _Position | None:
    loaded = ckpt.load_checkpoint(directory)
    if loaded is None:
        return None
    arrays, meta = loaded
    stored = _with_later_defaults(meta)
    differs = [k for k in fingerprint if stored.get(k) != fingerprint[k]]
    if differs:
        raise ckpt.CheckpointError(
            f"the checkpoint in {directory} belongs to another run ({', '.join(differs)} differ); "
            "remove it or use another directory"
        )
    records, missing = Records.from_arrays(arrays, schema)
    if missing:
        warnings.warn(f"the checkpoint in {directory} predates the metric(s) {', '.join(missing)}: "
                      "they are NaN for the chunks before this resume", ResumeWarning, stacklevel=3)
    position = _Position(records, slice=meta["slice"], chunks_done=meta["chunks_done"], earlier_calls=meta.get("timings", []))
    if meta["chunks_done"]:
        state = ckpt.unflatten_tree("state", arrays, state_template, leading=False)
        padded = slices[meta["slice"]][0].size
        position.state = jax.device_put(state._replace(members=pad_members(state.members, padded)))
        if any(key.startswith("live/") for key in arrays):
            position.live = {name: np.asarray(arrays[f"live/{name}"], np.float32) for name in SWEEPABLE_FIELDS}
    if meta["slice"]:
        position.done_params = [ckpt.unflatten_tree("params", arrays, params_template, leading=False)]
    return position


def run_timings(calls: list[dict]) -> dict:
    """The whole run's timings from each call's (a run resumed twice has three): sums, and the calls themselves.

    A call's time counts up to its last checkpoint: chunks trained after it were lost
    with the call and trained again by the next one, which counts them. A checkpoint
    written before checkpoints kept timings contributes none.
    """
    summed = {k: float(sum(c.get(k, 0.0) for c in calls)) for k in ("chunks", "checkpoint", "progress", "total")}
    return {**summed, "agent_steps_trained": int(sum(c.get("agent_steps_trained", 0) for c in calls)),
            "first_chunk": [c.get("first_chunk", math.nan) for c in calls], "calls": len(calls)}


def _agent_steps_done(slices, position: _Position, config: Config) -> int:
    """Agent-steps (environment steps summed over real members) before ``position``."""
    finished = sum(n_real for _, n_real in slices[: position.slice]) * config.total_steps
    in_progress = slices[position.slice][1] * position.chunks_done * config.eval_every if position.slice < len(slices) else 0
    return finished + in_progress


def _concat_params(blocks: list[dict]) -> dict:
    return jax.tree.map(lambda *xs: np.concatenate(xs), *blocks) if len(blocks) > 1 else blocks[0]


def describe_checkpoint(directory) -> str | None:
    """A one-line account of the checkpoint in ``directory`` (for the resume hint), or None."""
    try:
        meta = ckpt.load_checkpoint_meta(directory)
    except ckpt.CheckpointError as e:
        return str(e)
    if meta is None:
        return None
    done = meta["slice"] * meta["num_chunks"] + meta["chunks_done"]
    return f"{done} of {meta['num_slices'] * meta['num_chunks']} chunks checkpointed at {meta['saved_at']}"


# --------------------------------------------------------------------------- the loop
def run_population(
    config: Config,
    population: Population,
    progress_fn: ProgressFn | None = None,
    checkpoint_dir: str | Path | None = None,
    checkpoint_every: int = 1,
    trainer: Trainer | None = None,
    devices=None,
    stop_fn: Callable[[], bool] | None = None,
    started_fn: Callable[[], None] | None = None,
    pbt: pbt_lib.PBT | None = None,
    schedule: pbt_lib.Schedule | None = None,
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
        run had losses or parameters become non-finite so far; ``diverged_members``, which)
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
      checkpoint_every: write a checkpoint every this many chunks (counted over the
        whole run), and always after a slice's last chunk.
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

    On ``KeyboardInterrupt`` nothing more is written: the last checkpoint is the
    resume point, and the exception propagates.
    """
    if checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be >= 1, got {checkpoint_every}")
    if pbt is not None:  # before anything is built: PBT runs over the whole population, in one slice
        pbt_lib.validate(pbt, config, population.swept, population.size)
    if schedule is not None:
        pbt_lib.validate_schedule(schedule, config, population.swept)
    trainer = trainer if trainer is not None else make_train(config)
    devices = jax.devices() if devices is None else list(devices)
    if len(devices) > 1:  # members are independent: split each slice over the devices
        trainer = shard_trainer(trainer, make_mesh(devices))
    slices = member_slices(population.size, config.members_per_slice, multiple=len(devices))
    fingerprint = run_fingerprint(config, population, slice_size(population.size, config.members_per_slice), pbt, schedule)
    schema = tables(trainer.algorithm.metrics, pbt, schedule)
    position = _restore(checkpoint_dir, fingerprint, trainer, population, slices, schema)
    if started_fn is not None:
        started_fn()
    control = _HyperparameterControl(config, trainer, pbt, schedule) if pbt is not None or schedule is not None else None
    loop = _ChunkLoop(config, population, trainer, slices, position, checkpoint_dir, checkpoint_every, fingerprint, control)
    while not loop.finished:
        loop.train_slice(progress_fn, stop_fn)
    return loop.result()


def _restore(checkpoint_dir, fingerprint: dict, trainer: Trainer, population: Population, slices, schema) -> _Position:
    """Where the run is: the checkpoint's position if ``checkpoint_dir`` holds one of this run, else its start."""
    if checkpoint_dir is None:
        return _Position(Records(schema))
    first = population.select(slices[0][0])
    state_template = jax.eval_shape(trainer.init, member_keys(first.seeds), first.hparams)
    params_template = _param_trees(state_template, trainer.algorithm.networks)
    return _load(checkpoint_dir, fingerprint, state_template, params_template, slices, schema) or _Position(Records(schema))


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


# Jitted once per process (not per run), so a second run with the same trainer, a benchmark's
# repeat or a notebook's next cell, compiles neither again; both donate the population's state.
@functools.partial(jax.jit, static_argnames=("copy_buffer",), donate_argnums=0)
def _copy_members(state, child, parent, step, *, copy_buffer: bool):
    return state._replace(members=pbt_lib.copy_members(state.members, child, parent, copy_buffer, step))


@functools.partial(jax.jit, static_argnames=("with_hparams",), donate_argnums=0)
def _set_hparams(state, hparams, *, with_hparams):
    agent = jax.vmap(with_hparams)(state.members.agent, hparams)
    return state._replace(members=state.members._replace(agent=agent))


class _HyperparameterControl:
    """A run's hyperparameters that change between chunks (a schedule, PBT): a slice's values now, and their changes.

    The decisions are :func:`ddpg_jax.pbt.change_at`'s; here they are applied on the device:
    the copies of members' states (:func:`ddpg_jax.pbt.copy_members`) and the new values in
    the agents' state (the learning rates in their optimiser states,
    ``Algorithm.with_hparams``): ``_copy_members`` and ``_set_hparams``, jitted once per process."""

    def __init__(self, config: Config, trainer: Trainer, pbt, schedule):
        self.config, self.pbt, self.schedule = config, pbt, schedule
        self._with_hparams = trainer.algorithm.with_hparams

    def start(self, sub: Population, n_real: int) -> dict:
        """A fresh slice's real members' values: the population's, with the schedule's step-0 values in place."""
        live = {f: np.asarray(getattr(sub.hparams, f), np.float32)[:n_real].copy() for f in SWEEPABLE_FIELDS}
        for name, value in (self.schedule.at(0) if self.schedule is not None else {}).items():
            live[name][:] = np.float32(value)
        return live

    @staticmethod
    def device_hparams(sub: Population, live: Mapping[str, np.ndarray], n_real: int) -> HParams:
        """The slice's ``HParams`` for the device: ``live`` for the real members, the padding's own values after them."""
        return HParams(**{f: jax.numpy.asarray(np.concatenate([live[f], np.asarray(getattr(sub.hparams, f), np.float32)[n_real:]]))
                          for f in SWEEPABLE_FIELDS})

    def between_chunks(self, step: int, state, live, sub: Population, members: np.ndarray, n_real: int, slice_index: int,
                       fitness: Callable[[], np.ndarray]):
        """``(state, live, hparams, rows)`` after the change due at ``step``, or None if nothing changes."""
        change = pbt_lib.change_at(step, live, members[:n_real], slice_index, self.pbt, self.schedule, fitness, int(sub.seeds[0]))
        if change is None:
            return None
        replaced = change.parent != np.arange(n_real)
        if replaced.any():
            child = np.flatnonzero(replaced)
            as_int32 = lambda x: jax.numpy.asarray(x, np.int32)  # noqa: E731
            state = _copy_members(state, as_int32(child), as_int32(change.parent[child]), as_int32(step), copy_buffer=self.pbt.copy_buffer)
        hparams = self.device_hparams(sub, change.hparams, n_real)
        # a copy's optimisers came with its parent's rates: every member gets its own
        state = _set_hparams(state, hparams, with_hparams=self._with_hparams)
        rows = {"hyperparameters": pbt_lib.hparam_rows(step, members[:n_real], change.hparams, change.changed | replaced)}
        if change.pbt_rows:
            rows["pbt"] = change.pbt_rows
        return state, change.hparams, hparams, rows


def slice_fitness(evaluations: Mapping[str, np.ndarray], members: np.ndarray, window: int, diverged) -> np.ndarray:
    """PBT's fitness of ``members``: each one's mean evaluation return over its last ``window`` evaluations
    (-inf if diverged or not yet evaluated)."""
    returns = np.full((members.size, window), np.nan)
    mask = np.isin(evaluations["member"], members)
    member, step, value = (np.asarray(evaluations[c])[mask] for c in ("member", "step", "return"))
    last = np.unique(step)[-window:]
    position = {int(m): i for i, m in enumerate(members)}
    for j, t in enumerate(last):
        at = step == t
        for m in np.unique(member[at]):
            returns[position[int(m)], j] = np.mean(value[at & (member == m)])
    return pbt_lib.fitness(returns, window, np.isin(members, list(diverged)))


class _ChunkLoop:
    """The chunks of one call of :func:`run_population`, from ``position`` on: train, keep the rows, checkpoint, report."""

    def __init__(self, config: Config, population: Population, trainer: Trainer, slices, position: _Position,
                 checkpoint_dir, checkpoint_every: int, fingerprint: dict, control: _HyperparameterControl | None = None):
        self.control = control
        self.config, self.population, self.trainer, self.slices, self.position = config, population, trainer, slices, position
        self.checkpoint_dir = checkpoint_dir if is_writer() else None  # in a multi-host run, process 0 writes; the others only compute
        self.checkpoint_every, self.fingerprint = checkpoint_every, fingerprint
        self.diverged = set(position.records.table("divergence")["member"].tolist())  # members reported so far, before a resume too
        self.timings = _CallTimings(_agent_steps_done(slices, position, config))

    @property
    def finished(self) -> bool:
        return self.position.slice == len(self.slices)

    def train_slice(self, progress_fn: ProgressFn | None, stop_fn: Callable[[], bool] | None) -> None:
        """The current slice's remaining chunks. Raises ``KeyboardInterrupt`` when ``stop_fn`` asks, after that chunk's checkpoint."""
        slice_index = self.position.slice
        members, n_real = self.slices[slice_index]
        sub = self.population.select(members)
        hparams = self._slice_hparams(sub, members, n_real)
        state = self.position.state if self.position.state is not None else self.trainer.init(member_keys(sub.seeds), hparams)
        for chunk_index in range(self.position.chunks_done, self.config.num_chunks):
            started = time.perf_counter()
            state, metrics = self.trainer.chunk(state, hparams)  # donates the previous state
            rows = self._only_first_divergence(chunk_records(metrics, members, n_real, chunk_index, self.config))  # waits for the device
            seconds = time.perf_counter() - started
            self.timings.chunk(seconds, n_real * self.config.eval_every)
            self._advance(state, rows, n_real, chunk_index + 1)
            if self.control is not None and self.position.chunks_done:  # between two chunks of this slice
                state, hparams = self._change_hparams(state, hparams, sub, members, n_real, slice_index)
            stop = stop_fn is not None and not self.finished and stop_fn()
            interrupted = None
            if progress_fn is not None:  # before the checkpoint: a chunk checkpointed is always reported (and logged) too
                try:
                    self._report(progress_fn, rows, slice_index, n_real, chunk_index + 1, seconds)
                except KeyboardInterrupt as e:  # stops the run after the chunk's checkpoint, as a Ctrl-C there would
                    interrupted = e
            if stop or self._checkpoint_due(slice_index * self.config.num_chunks + chunk_index + 1):
                self._checkpoint(n_real)
            if interrupted is not None:
                raise interrupted
            if stop:
                raise KeyboardInterrupt("stop_fn asked to stop")

    def _slice_hparams(self, sub: Population, members: np.ndarray, n_real: int) -> HParams:
        """The slice's hyperparameters for its next chunk: the population's, or where they change, the values now."""
        if self.control is None:
            return sub.hparams
        if self.position.live is None:  # a fresh slice: its values at step 0, recorded
            self.position.live = self.control.start(sub, n_real)
            self.position.records.add("hyperparameters", pbt_lib.hparam_rows(0, members[:n_real], self.position.live))
        return self.control.device_hparams(sub, self.position.live, n_real)

    def _change_hparams(self, state, hparams: HParams, sub: Population, members: np.ndarray, n_real: int, slice_index: int):
        """After a chunk: the schedule's values and PBT's exploit and explore, if due (kept in the position before its checkpoint)."""
        pbt = self.control.pbt
        fitness = lambda: slice_fitness(self.position.records.table("evaluations"), members[:n_real], pbt.fitness_window,  # noqa: E731
                                        self.diverged - self._replaced_since_diverging())
        changed = self.control.between_chunks(self.position.chunks_done * self.config.eval_every, state, self.position.live,
                                              sub, members, n_real, slice_index, fitness)
        if changed is None:
            return state, hparams
        state, self.position.live, hparams, rows = changed
        for table, columns in rows.items():
            self.position.records.add(table, columns)
        self.position.state = state
        return state, hparams

    def _replaced_since_diverging(self) -> set:
        """Diverged members that PBT has since replaced by a copy of another: their fitness counts again."""
        table, divergence = self.position.records, self.position.records.table("divergence")
        if "pbt" not in table.schema:
            return set()
        rows = table.table("pbt")
        first = {}
        for member, step in zip(divergence["member"].tolist(), divergence["step"].tolist()):
            first[member] = min(step, first.get(member, step))
        return {m for m, s in zip(rows["member"].tolist(), rows["step"].tolist()) if m in first and s >= first[m]}

    def _only_first_divergence(self, rows: dict) -> dict:
        """``rows`` with divergence rows only for members not reported before: a diverged member stays so, its first step is kept."""
        divergence = rows["divergence"]
        new = ~np.isin(divergence["member"], list(self.diverged))
        rows["divergence"] = {c: v[new] for c, v in divergence.items()}
        self.diverged.update(rows["divergence"]["member"].tolist())
        return rows

    def _advance(self, state, rows: dict, n_real: int, chunks_done: int) -> None:
        """Keep the chunk's rows and move past the chunk. A slice's last chunk closes it (its final params kept, its state
        dropped) before the checkpoint, so that the checkpoint says so."""
        for table, columns in rows.items():
            self.position.records.add(table, columns)
        if chunks_done == self.config.num_chunks:
            params = final_params(state, self.trainer.algorithm.networks)
            self.position.done_params.append(jax.tree.map(lambda x: x[:n_real], params))
            self.position.slice, self.position.chunks_done, self.position.state = self.position.slice + 1, 0, None
            self.position.live = None
        else:
            self.position.chunks_done, self.position.state = chunks_done, state

    def _checkpoint_due(self, chunks_done_in_run: int) -> bool:
        """After a slice's last chunk (it has just closed), and every ``checkpoint_every`` chunks of the whole run."""
        return self.position.chunks_done == 0 or chunks_done_in_run % self.checkpoint_every == 0

    def _checkpoint(self, n_real: int) -> None:
        if self.checkpoint_dir is None and jax.process_count() == 1:
            return
        started = time.perf_counter()
        state = _state_on_host(self.position, n_real)  # on every process, the writer's or not
        if self.checkpoint_dir is not None:
            _save(self.checkpoint_dir, self.position, state, self.fingerprint, len(self.slices), self.config.num_chunks,
                  self.timings.so_far())
        self.timings.add("checkpoint", started)

    def _report(self, progress_fn: ProgressFn, rows: dict, slice_index: int, n_real: int, chunks_done: int, seconds: float) -> None:
        started = time.perf_counter()
        config, agent_steps = self.config, self.timings.agent_steps
        progress_fn(agent_steps, {
            "env_steps": chunks_done * config.eval_every, "env_steps_total": config.total_steps,
            "agent_steps": agent_steps, "agent_steps_start": self.timings.agent_steps_start,
            "agent_steps_total": self.population.size * config.total_steps,
            "slice": slice_index, "num_slices": len(self.slices), "members": n_real,
            "chunks_done": slice_index * config.num_chunks + chunks_done,
            "diverged": len(self.diverged), "diverged_members": sorted(self.diverged), "members_total": self.population.size,
            **chunk_summary(rows, self.diverged), "records": rows,
            "time/chunk_seconds": seconds,
            "time/env_steps_per_second": config.eval_every / seconds,
            "time/agent_steps_per_second": n_real * config.eval_every / seconds,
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
            params=_concat_params(self.position.done_params),
            timings=timings,
            divergence=records.table("divergence"),
            hyperparameters=records.table("hyperparameters") if "hyperparameters" in records.schema else {},
            pbt=records.table("pbt") if "pbt" in records.schema else {},
        )
