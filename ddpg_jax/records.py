"""The host-side tables of a run: their columns, the rows one chunk adds, and the tables grown chunk by chunk.

A run keeps one row per finished training episode (``episodes``), per evaluation episode
(``evaluations``), per member and chunk of losses (``losses``) and per member that diverged
(``divergence``: the step of its first non-finite loss or parameters, found in JAX). A
between-chunks hook (:mod:`ddpg_jax.hparam_changes`) adds its own tables. Member ids are the
population's; ``step`` counts one member's environment steps.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import jax
import numpy as np

from ddpg_jax.checkpoint import CheckpointError
from ddpg_jax.cluster import to_host
from ddpg_jax.config import Config
from ddpg_jax.train import ChunkMetrics

EPISODE_COLUMNS = {"member": np.int32, "env": np.int32, "step": np.int64, "return": np.float32, "length": np.int32, "terminated": np.bool_}
EVAL_COLUMNS = {"member": np.int32, "step": np.int64, "eval_episode": np.int32, "return": np.float32, "length": np.int32, "terminated": np.bool_}
LOSS_KEYS = {"member": np.int32, "step": np.int64}  # then one float32 column per field of the algorithm's metrics
DIVERGENCE_COLUMNS = {"member": np.int32, "step": np.int64}  # one row per diverged member: its first non-finite step
CORE_TABLES = ("episodes", "evaluations", "losses")  # every checkpoint has these; any other table may be absent from an older one

Schema = Mapping[str, Mapping[str, Any]]  # table -> column -> dtype


def tables(metrics: type, extra: Schema | None = None) -> dict[str, dict]:
    """Every table's columns and dtypes: the losses' from the algorithm's ``metrics`` NamedTuple type, then ``extra``'s."""
    losses = {**LOSS_KEYS, **{name: np.float32 for name in metrics._fields}}
    return {"episodes": EPISODE_COLUMNS, "evaluations": EVAL_COLUMNS, "losses": losses, "divergence": DIVERGENCE_COLUMNS,
            **(extra or {})}


class Records:
    """Host-side tables grown chunk by chunk, as lists of column blocks (cheap to append)."""

    def __init__(self, schema: Schema):
        self.schema = schema
        self._blocks = {table: [] for table in schema}

    def add(self, table: str, columns: Mapping[str, np.ndarray]) -> None:
        self._blocks[table].append({c: np.asarray(columns[c], dtype) for c, dtype in self.schema[table].items()})

    def add_rows(self, rows: Mapping[str, Mapping[str, np.ndarray]]) -> None:
        """Each table's block of ``rows`` (table -> columns)."""
        for table, columns in rows.items():
            self.add(table, columns)

    def table(self, table: str) -> dict[str, np.ndarray]:
        """One table's columns, concatenated (empty arrays of the right dtype if no rows)."""
        schema, blocks = self.schema[table], self._blocks[table]
        columns = {c: np.concatenate([b[c] for b in blocks]) if blocks else np.zeros(0, dtype) for c, dtype in schema.items()}
        self._blocks[table] = [columns]  # keep it concatenated: checkpoints ask again after every chunk
        return columns

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {f"records/{t}/{c}": v for t in self.schema for c, v in self.table(t).items()}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], schema: Schema) -> tuple["Records", list[str]]:
        """The records a checkpoint holds, and the metric columns it lacks (``table.column``).

        A checkpoint written before a metric existed has no column for it: its rows get NaN
        there, so that the run resumes. One written before a table other than the core ones
        existed has none of it: none of its rows were recorded. Any other missing column is
        a checkpoint this version cannot continue (:class:`~ddpg_jax.checkpoint.CheckpointError`).
        """
        records, missing = cls(schema), []
        for t, columns in schema.items():
            rows = arrays.get(f"records/{t}/member")
            if rows is None and t not in CORE_TABLES:
                continue
            block = {}
            for c, dtype in columns.items():
                key = f"records/{t}/{c}"
                if key in arrays:
                    block[c] = arrays[key]
                elif t == "losses" and c not in LOSS_KEYS and rows is not None:
                    block[c], missing = np.full(rows.shape, np.nan, dtype), [*missing, f"{t}.{c}"]
                else:
                    raise CheckpointError(f"the checkpoint has no {t}.{c} records: it was written by a version this one cannot continue")
            records.add(t, block)
        return records, missing


def chunk_records(metrics: ChunkMetrics, members: np.ndarray, n_real: int, chunk_index: int, config: Config) -> dict:
    """The rows that one chunk adds to each core table, for the real (unpadded) members only.

    An episode that ends at iteration ``t`` of the run ends at step ``(t + 1) * num_envs``;
    an evaluation after chunk ``c`` is at step ``(c + 1) * eval_every``. Every row of the
    divergence table is a member non-finite in this chunk (the loop keeps the first).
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
