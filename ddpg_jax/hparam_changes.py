"""Hyperparameters that change during training, as a hook of the host loop: a replayed schedule, and PBT.

The decisions are :mod:`ddpg_jax.pbt`'s (:func:`~ddpg_jax.pbt.change_at`: the schedule's
values at a step, PBT's exploit and explore); this hook (:mod:`ddpg_jax.hooks`' contract)
keeps the slice's values now and applies each change between two chunks: the copies of
members' states on the device (:func:`~ddpg_jax.pbt.copy_members`), and the new values in
the slice's ``HParams``, which every update reads (learning rates included). It records
each member's values from each step they changed at (the ``hyperparameters`` table) and,
with PBT, each copy (the ``pbt`` table).
"""

from __future__ import annotations

import functools
from typing import Mapping

import jax
import numpy as np

from ddpg_jax import pbt as pbt_lib
from ddpg_jax.config import SWEEPABLE_FIELDS, Config, HParams
from ddpg_jax.hooks import SliceView
from ddpg_jax.population import Population
from ddpg_jax.records import Records

SAVED_PREFIX = "hparams_now"  # the checkpoint's arrays of the slice's values now: hparams_now/<field>, [n_real] float32


# Jitted once per process (not per run), so a second run, a benchmark's repeat or a notebook's
# next cell compiles it not again; it donates the population's state.
@functools.partial(jax.jit, static_argnames=("copy_buffer",), donate_argnums=0)
def _copy_members(state, child, parent, step, *, copy_buffer: bool):
    return state._replace(members=pbt_lib.copy_members(state.members, child, parent, copy_buffer, step))


def make_hooks(config: Config, population: Population, pbt: pbt_lib.PBT | None = None,
               schedule: pbt_lib.Schedule | None = None) -> list:
    """The hook for ``pbt`` and ``schedule`` (each validated against the run first), or none if neither is given."""
    if pbt is None and schedule is None:
        return []
    return [HyperparameterChanges(config, population, pbt, schedule)]


class HyperparameterChanges:
    """A slice's hyperparameters over training: its schedule's values and PBT's exploits and explores."""

    def __init__(self, config: Config, population: Population, pbt: pbt_lib.PBT | None, schedule: pbt_lib.Schedule | None):
        if pbt is not None:  # before anything is built: PBT runs over the whole population, in one slice
            pbt_lib.validate(pbt, config, population.swept, population.size)
        if schedule is not None:
            pbt_lib.validate_schedule(schedule, config, population.swept)
        pbt_lib.validate_ties(population.tied, pbt, schedule)
        self.config, self.pbt, self.schedule, self.tied = config, pbt, schedule, population.tied
        self.tables = {"hyperparameters": pbt_lib.HPARAM_COLUMNS, **({"pbt": pbt_lib.pbt_columns(pbt)} if pbt else {})}
        self.fingerprint = {**({"pbt": pbt.to_json()} if pbt else {}), **({"schedule": schedule.to_json()} if schedule else {})}
        self.now: dict[str, np.ndarray] = {}  # the slice's real members' values now: field -> [n_real] float32

    def start_slice(self, view: SliceView, hparams: HParams, records: Records, saved: Mapping[str, np.ndarray] | None) -> HParams:
        """A resumed slice's values as saved; a fresh one's the population's, the schedule's step-0 values in place (recorded)."""
        if saved is not None:
            self.now = {f: np.asarray(saved[f"{SAVED_PREFIX}/{f}"], np.float32) for f in SWEEPABLE_FIELDS}
        else:
            self.now = {f: np.asarray(getattr(view.population.hparams, f), np.float32)[: view.n_real].copy() for f in SWEEPABLE_FIELDS}
            for name, value in (self.schedule.at(0) if self.schedule is not None else {}).items():
                self.now[name][:] = np.float32(value)
            self.now = pbt_lib.with_ties(self.now, self.tied)
            records.add("hyperparameters", pbt_lib.hparam_rows(0, view.members[: view.n_real], self.now))
        return self._device_hparams(view)

    def between_chunks(self, view: SliceView, step: int, state, hparams: HParams, records: Records, diverged: set):
        """The change due at ``step``, if any: PBT's copies on the device, the new values, their rows."""
        members = view.members[: view.n_real]

        def fitness():
            if self.pbt.fitness == "train":
                since = step - self.pbt.fitness_window * self.config.eval_every
                return train_fitness(records.table("episodes"), members, since, step, diverged)
            return slice_fitness(records.table("evaluations"), members, self.pbt.fitness_window, diverged)

        change = pbt_lib.change_at(step, self.now, members, view.index, self.pbt, self.schedule, fitness, int(view.population.seeds[0]),
                                   self.tied)
        if change is None:
            return state, hparams
        replaced = change.parent != np.arange(view.n_real)
        if replaced.any():
            child = np.flatnonzero(replaced)
            as_int32 = lambda x: jax.numpy.asarray(x, np.int32)  # noqa: E731
            state = _copy_members(state, as_int32(child), as_int32(change.parent[child]), as_int32(step), copy_buffer=self.pbt.copy_buffer)
        self.now = change.hparams
        records.add("hyperparameters", pbt_lib.hparam_rows(step, members, change.hparams, change.changed | replaced))
        if change.pbt_rows:
            records.add("pbt", change.pbt_rows)
        return state, self._device_hparams(view)

    def arrays(self) -> dict[str, np.ndarray]:
        return {f"{SAVED_PREFIX}/{name}": np.asarray(v, np.float32) for name, v in self.now.items()}

    def revived(self, records: Records) -> set:
        return revived(records)

    def _device_hparams(self, view: SliceView) -> HParams:
        """The slice's ``HParams``: the values now for the real members, the padding's own after them."""
        padding = view.population.hparams
        return HParams(**{f: jax.numpy.asarray(np.concatenate([self.now[f], np.asarray(getattr(padding, f), np.float32)[view.n_real:]]))
                          for f in SWEEPABLE_FIELDS})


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


def train_fitness(episodes: Mapping[str, np.ndarray], members: np.ndarray, since: int, step: int, diverged) -> np.ndarray:
    """PBT's ``fitness="train"``: each member's mean return over its training episodes that ended in ``(since, step]``
    (-inf if diverged or none ended there)."""
    member, end, value = (np.asarray(episodes[c]) for c in ("member", "step", "return"))
    window = (end > since) & (end <= step)
    returns = np.full((members.size, 1), np.nan)
    for i, m in enumerate(members.tolist()):
        mine = value[window & (member == m)]
        if mine.size:
            returns[i, 0] = np.mean(mine, dtype=np.float64)
    return pbt_lib.fitness(returns, 1, np.isin(members, list(diverged)))


def revived(records: Records) -> set:
    """Members whose divergences PBT has all answered with a copy of another member: finite again. (A divergence no
    copy followed is open, as :func:`ddpg_jax.outputs.diverged_at_end` reads ``divergence.csv``.)"""
    if "pbt" not in records.schema:
        return set()
    divergence = records.table("divergence")
    open_ = np.isnan(pbt_lib.replaced_at(divergence, records.table("pbt")))
    return set(divergence["member"].tolist()) - set(divergence["member"][open_].tolist())
