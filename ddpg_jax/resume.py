"""Where a run is, and the checkpoint that holds it: what must match to resume, saving, loading, migrating.

A checkpoint (:mod:`ddpg_jax.checkpoint`'s ``checkpoint.npz``) holds a :class:`Position`:
the slice in progress and its chunks done, that slice's whole ``TrainState`` (real members
only, so that a run resumes on another number of devices), the final params of the slices
before it, the records so far, what the hooks keep (:mod:`ddpg_jax.hooks`), and every
call's timings. Its meta holds the run's fingerprint (:func:`run_fingerprint`): a
checkpoint of another run is refused. Resuming is bit-exact on the same device: the
restored state is the saved state, and the compiled chunk is the same function of it.

Checkpoints of format 1 (leaves named by position, learning rates in the optimiser states)
are migrated on load (:func:`_from_format_1`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
import warnings
from typing import Any, Sequence

import jax
import numpy as np
import optax

from ddpg_jax import checkpoint as ckpt
from ddpg_jax import renamed
from ddpg_jax.cluster import to_host
from ddpg_jax.config import SWEEPABLE_FIELDS, Config
from ddpg_jax.pbt import PBT
from ddpg_jax.population import Population
from ddpg_jax.records import Records, Schema
from ddpg_jax.sharding import pad_members
from ddpg_jax.train import Trainer, member_keys

BEST_ACTOR = "best_actor"  # params/'s copy of each member's acting network at its best in-JAX evaluation (the name old runs have)
FINGERPRINT_LIST_LIMIT = 10_000


class ResumeWarning(UserWarning):
    """A checkpoint resumed with less than a fresh run would record (see ``Records.from_arrays``)."""


@dataclasses.dataclass
class Position:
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
    saved: dict | None = None  # the checkpoint's arrays, for the hooks of the slice it resumes (None: a fresh slice)


@dataclasses.dataclass(frozen=True)
class Cadence:
    """When a run checkpoints besides each slice's end: every ``chunks`` chunks of the whole run, and once ``seconds``
    of wall time have passed since the last checkpoint; either may be None (not that rule)."""

    chunks: int | None = 1
    seconds: float | None = None

    def __post_init__(self):
        if self.chunks is not None and self.chunks < 1:
            raise ValueError(f"checkpoint_every must be >= 1 or None, got {self.chunks}")
        if self.seconds is not None and not self.seconds > 0:
            raise ValueError(f"checkpoint_seconds must be > 0 or None, got {self.seconds}")

    def due(self, chunks_done_in_run: int, seconds_since_last: float) -> bool:
        return ((self.chunks is not None and chunks_done_in_run % self.chunks == 0)
                or (self.seconds is not None and seconds_since_last >= self.seconds))


def run_fingerprint(config: Config, population: Population, members_per_slice: int, hooks: Sequence = ()) -> dict:
    """What a checkpoint must share with the run that resumes it (JSON-able, exact).

    Seeds and hyperparameters are listed, or for a population of more than
    ``FINGERPRINT_LIST_LIMIT`` members given by a digest, which keeps the meta small. Each
    hook adds its own (a ``pbt`` block, a ``schedule``: absent from checkpoints of runs without)."""
    fingerprint = {
        "config": config.to_dict(),
        "seeds": _exact(np.asarray(population.seeds, np.int64)),
        "hparams": {name: _exact(np.asarray(getattr(population.hparams, name))) for name in SWEEPABLE_FIELDS},
        "slice_size": members_per_slice,
    }
    for hook in hooks:
        fingerprint.update(hook.fingerprint)
    return fingerprint


def _exact(values: np.ndarray):
    if values.size <= FINGERPRINT_LIST_LIMIT:
        return values.tolist()
    return {"sha256": hashlib.sha256(np.ascontiguousarray(values).tobytes()).hexdigest(), "dtype": str(values.dtype), "size": int(values.size)}


def param_trees(state, networks: Sequence[str]) -> dict:
    """A slice's saved networks (the algorithm's ``networks``) and each member's best-evaluation actor."""
    agent = state.members.agent
    return {**{name: getattr(agent, name) for name in networks}, BEST_ACTOR: state.members.best_actor}


def final_params(state, networks: Sequence[str]) -> dict:
    """:func:`param_trees` as host arrays."""
    return {name: jax.tree.map(np.array, to_host(tree)) for name, tree in param_trees(state, networks).items()}


def concat_params(blocks: list[dict]) -> dict:
    return jax.tree.map(lambda *xs: np.concatenate(xs), *blocks) if len(blocks) > 1 else blocks[0]


# --------------------------------------------------------------------------- saving
def state_on_host(position: Position, n_real: int):
    """The slice's state in host memory, real members only (the padding depends on the device count, which may differ
    when the run resumes). Every process of a multi-process run calls it: gathering the members is a collective."""
    if position.state is None:
        return None
    real = to_host(position.state)
    return real._replace(members=jax.tree.map(lambda x: x[:n_real], real.members))


def save(directory, position: Position, state_on_host, hook_arrays: dict, fingerprint: dict, num_slices: int,
         num_chunks: int, timings: dict) -> None:
    """Write ``position`` as the checkpoint in ``directory`` (atomically; ``hook_arrays`` only for a slice in progress)."""
    arrays = position.records.to_arrays()
    if state_on_host is not None:
        arrays.update(ckpt.flatten_tree("state", state_on_host))
        arrays.update(hook_arrays)
    if position.done_params:
        arrays.update(ckpt.flatten_tree("params", concat_params(position.done_params)))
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


# --------------------------------------------------------------------------- loading
def restore(checkpoint_dir, fingerprint: dict, trainer: Trainer, population: Population, slices, schema: Schema) -> Position:
    """Where the run is: the checkpoint's position if ``checkpoint_dir`` holds one of this run, else its start."""
    if checkpoint_dir is None:
        return Position(Records(schema))
    loaded = ckpt.load_checkpoint(checkpoint_dir)
    if loaded is None:
        return Position(Records(schema))
    arrays, meta = loaded
    stored = _with_later_defaults(meta)
    differs = [k for k in fingerprint if stored.get(k) != fingerprint[k]]
    if differs:
        raise ckpt.CheckpointError(
            f"the checkpoint in {checkpoint_dir} belongs to another run ({', '.join(differs)} differ); "
            "remove it or use another directory"
        )
    first = population.select(slices[0][0])
    state_template = jax.eval_shape(trainer.init, member_keys(first.seeds), first.hparams)
    params_template = param_trees(state_template, trainer.algorithm.networks)
    if meta["format"] == 1:
        arrays = _from_format_1(arrays, state_template, params_template, trainer.algorithm.optimizer_states)
    arrays = _with_later_hparams(arrays)
    records, missing = Records.from_arrays(arrays, schema)
    if missing:
        warnings.warn(f"the checkpoint in {checkpoint_dir} predates the metric(s) {', '.join(missing)}: "
                      "they are NaN for the chunks before this resume", ResumeWarning, stacklevel=3)
    position = Position(records, slice=meta["slice"], chunks_done=meta["chunks_done"], earlier_calls=meta.get("timings", []))
    if meta["chunks_done"]:
        state = ckpt.unflatten_tree("state", arrays, state_template, leading=False)
        padded = slices[meta["slice"]][0].size
        position.state = jax.device_put(state._replace(members=pad_members(state.members, padded)))
        position.saved = arrays
    if meta["slice"]:
        position.done_params = [ckpt.unflatten_tree("params", arrays, params_template, leading=False)]
    return position


def _with_later_defaults(meta: dict) -> dict:
    """A checkpoint's fingerprint with its config's fields under their current names, and those added since at their defaults.

    A field a checkpoint predates could not be swept either, so every member had its
    default; a checkpoint of this version is returned as it is.
    """
    config = {**Config().to_dict(), **renamed.migrate_config(meta.get("config", {}))}
    members = len(meta.get("seeds", []))
    defaults = {name: [float(np.float32(config[name]))] * members for name in SWEEPABLE_FIELDS}
    later = {"pbt": PBT.from_json(meta["pbt"]).to_json()} if "pbt" in meta else {}  # its fields added since, at their defaults
    return {**meta, "config": config, "hparams": {**defaults, **meta.get("hparams", {})}, **later}


def _with_later_hparams(arrays: dict) -> dict:
    """A checkpoint's hyperparameter arrays with the sweepable fields added since at their defaults.

    As in :func:`_with_later_defaults`: every member had the default of a field the checkpoint
    predates, in the ``hyperparameters`` table's rows and in a hook's values now."""
    arrays = dict(arrays)
    defaults = Config()
    for prefix, like in (("records/hyperparameters", "records/hyperparameters/member"), ("hparams_now", None)):
        present = [k for k in arrays if k.startswith(prefix + "/")]
        if not present:
            continue
        rows = arrays[like].shape if like else arrays[present[0]].shape
        for name in SWEEPABLE_FIELDS:
            arrays.setdefault(f"{prefix}/{name}", np.full(rows, np.float32(getattr(defaults, name)), np.float32))
    return arrays


def _from_format_1(arrays: dict, state_template, params_template, optimizer_states) -> dict:
    """A format-1 checkpoint's arrays as format 2 names them.

    Format 1 named leaves by position (``state/00000``), kept each optimiser state as
    ``optax.inject_hyperparams(optax.adam)``'s (the learning rate inside it, which format 2
    reads from ``HParams``: Adam's moments are its inner state's first part), and the live
    hyperparameters of a hook as ``live/<field>``."""
    migrated = {k: v for k, v in arrays.items() if not k.startswith(("state/", "params/", "live/"))}
    migrated.update({f"hparams_now/{k[len('live/'):]}": v for k, v in arrays.items() if k.startswith("live/")})
    if any(k.startswith("state/") for k in arrays):
        agent = state_template.members.agent
        old_opt = optax.inject_hyperparams(optax.adam)(learning_rate=1e-3)
        old_states = {field: jax.eval_shape(jax.vmap(old_opt.init), getattr(agent, network))
                      for network, field in optimizer_states.items()}
        old_template = state_template._replace(members=state_template.members._replace(agent=agent._replace(**old_states)))
        state = ckpt.unflatten_positional("state", arrays, old_template)
        old_agent = state.members.agent
        new_states = {field: getattr(old_agent, field).inner_state[0] for field in optimizer_states.values()}
        state = state._replace(members=state.members._replace(agent=old_agent._replace(**new_states)))
        migrated.update(ckpt.flatten_tree("state", state))
    if any(k.startswith("params/") for k in arrays):
        migrated.update(ckpt.flatten_tree("params", ckpt.unflatten_positional("params", arrays, params_template)))
    return migrated


# --------------------------------------------------------------------------- accounts
def run_timings(calls: list[dict]) -> dict:
    """The whole run's timings from each call's (a run resumed twice has three): sums, and the calls themselves.

    A call's time counts up to its last checkpoint: chunks trained after it were lost
    with the call and trained again by the next one, which counts them. A checkpoint
    written before checkpoints kept timings contributes none.
    """
    summed = {k: float(sum(c.get(k, 0.0) for c in calls)) for k in ("chunks", "checkpoint", "progress", "total")}
    return {**summed, "agent_steps_trained": int(sum(c.get("agent_steps_trained", 0) for c in calls)),
            "first_chunk": [c.get("first_chunk", math.nan) for c in calls], "calls": len(calls)}


def agent_steps_done(slices, position: Position, config: Config) -> int:
    """Agent-steps (environment steps summed over real members) before ``position``."""
    finished = sum(n_real for _, n_real in slices[: position.slice]) * config.total_steps
    in_progress = slices[position.slice][1] * position.chunks_done * config.eval_every if position.slice < len(slices) else 0
    return finished + in_progress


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
