"""Population-based training: the population searches its hyperparameters while it trains.

Jaderberg et al. (2017), "Population Based Training of Neural Networks", as the report's
hand search would have done it: every ``interval`` environment steps (a multiple of the
chunk, ``eval_every``) each member's *fitness* is its in-JAX evaluation return averaged
over its last ``fitness_window`` evaluations; then

1. **exploit** (truncation selection): the bottom ``fraction`` of the members, by fitness,
   each take a copy of a member drawn uniformly from the top ``fraction``: its networks,
   their targets and optimiser states, its noise and environment states and, unless
   ``copy_buffer=False``, its replay buffer (everything in its ``MemberState`` but its
   PRNG key, which is forked so that the copy does not replay its parent's noise);
2. **explore**: each copied member's explored fields are its parent's values perturbed:
   multiplied by one of the ``factors`` (:class:`Perturb`, x0.8 or x1.2 by default), or
   with a probability drawn afresh from the field's range (:class:`Resample`), then
   clipped to the field's bounds.

A member that diverged (non-finite losses or parameters) has fitness -inf: it is the
first to be replaced, and never a parent; once replaced, its fitness is its returns again.

Where things happen: the decisions (ranks, parents, new values) are a few numbers per
member, made on the host from the evaluation records with a ``numpy`` generator seeded
afresh at each exploit step from ``seed`` and the step (:func:`change_at`: a resumed run
redraws them exactly, with no generator state to keep); the copy is one jitted gather over the population's
state on the device (:func:`copy_members`), so no replay buffer ever leaves it, and it
works on a population sharded over devices. PBT ranks the whole population at once, so
a population with PBT is never run in slices (:func:`validate` refuses one that would
be: ``members_per_slice`` below its size, set or planned to fit the device's memory).

:func:`exploit_and_explore` is pure over numpy arrays, and :func:`copy_members` over the
trainer's state; the driver calls them between chunks (never inside the compiled scan).
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Mapping, NamedTuple, Union

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.config import SWEEPABLE_FIELDS, Config, ConfigError, check_field_name


@dataclasses.dataclass(frozen=True)
class Perturb:
    """Explore a field by multiplying its parent's value by one of ``factors`` (drawn uniformly), clipped to [low, high]."""

    low: float  # the field's smallest explored value
    high: float  # its largest
    factors: tuple = (0.8, 1.2)  # Jaderberg et al.'s


@dataclasses.dataclass(frozen=True)
class Resample:
    """With ``probability``, draw the field afresh in [low, high] (log-uniformly if ``log``); else perturb it as :class:`Perturb`."""

    low: float
    high: float
    probability: float = 0.25
    log: bool = False  # log-uniform: for learning rates and other scales
    factors: tuple = (0.8, 1.2)


Explore = Union[Perturb, Resample]


FITNESS_SOURCES = ("eval", "train")  # PBT.fitness: the in-JAX evaluations, or the training episodes


@dataclasses.dataclass(frozen=True)
class PBT:
    """The ``pbt`` block of a config file: when and how the population exploits and explores."""

    interval: int  # environment steps between exploit steps: a multiple of eval_every, less than total_steps
    explore: Mapping[str, Explore]  # sweepable field -> how it is explored
    fraction: float = 0.25  # of the members replaced at each exploit step (the bottom), by copies of the top as many
    fitness_window: int = 1  # a member's fitness: its mean return over its last this many evaluations (or eval intervals)
    fitness: str = "eval"  # what it averages: "eval", the in-JAX evaluations; "train", the training episodes that ended
    # in those intervals, exploration noise included (on a sparse reward they see a goal reached by exploring)
    copy_buffer: bool = True  # a replaced member takes its parent's replay buffer (False: keeps its own)
    seed: int = 0  # of the exploit/explore decisions, with the first member's seed (so another base_seed is another run)

    def to_json(self) -> dict:
        """The block as JSON types (what config.json and a checkpoint's fingerprint hold: lists, not tuples)."""
        explore = {name: {"kind": type(e).__name__, **dataclasses.asdict(e)} for name, e in self.explore.items()}
        return json.loads(json.dumps({**dataclasses.asdict(self), "explore": explore}))

    @classmethod
    def from_json(cls, d: Mapping) -> "PBT":
        kinds = {"Perturb": Perturb, "Resample": Resample}
        explore = {}
        for name, e in d["explore"].items():
            e = dict(e)
            kind = kinds[e.pop("kind")]
            explore[name] = kind(**{k: tuple(v) if k == "factors" else v for k, v in e.items()})
        return cls(**{**d, "explore": explore})


def validate(pbt, config: Config, swept: tuple = (), population_size: int | None = None) -> None:
    """Raise :class:`ConfigError` (one line) for a ``pbt`` block that cannot run with ``config``, or could never act.

    ``swept``: the population's swept (and tied) fields. None is refused for being swept:
    an explored field may be swept too (the sweep gives its starting values, which a
    member's first copy clips into [low, high], and PBT changes them from there), and a
    swept field that is not explored comes with a copy from its parent. (A schedule's
    field may not be swept: there a member's value would come from both at once.)

    ``population_size``: the members PBT ranks. Given, a population that would run in
    slices (``config.members_per_slice`` below it) is refused, since PBT ranks the whole
    population at once, and so is a ``fraction`` that replaces none of its members."""
    if not isinstance(pbt, PBT):
        raise ConfigError(f"`pbt` must be a ddpg_jax.pbt.PBT(...), got {type(pbt).__name__}")
    if isinstance(pbt.interval, bool) or not isinstance(pbt.interval, int) or pbt.interval <= 0:
        raise ConfigError(f"pbt.interval must be a positive integer of environment steps, got {pbt.interval!r}")
    if pbt.interval % config.eval_every:
        raise ConfigError(f"pbt.interval={pbt.interval} must be a multiple of eval_every={config.eval_every} (exploit steps fall between chunks)")
    if pbt.interval >= config.total_steps:
        raise ConfigError(f"pbt.interval={pbt.interval} leaves no exploit step before total_steps={config.total_steps}")
    if isinstance(pbt.fraction, bool) or not isinstance(pbt.fraction, (int, float)) or not 0 <= pbt.fraction <= 0.5:
        raise ConfigError(f"pbt.fraction must be in (0, 0.5] (the bottom part copies the top part as large), got {pbt.fraction!r}")
    if pbt.fraction == 0:
        raise ConfigError(f"pbt.fraction={pbt.fraction!r} replaces no member: PBT would never act; use a fraction in (0, 0.5] "
                          "or drop the pbt block")
    if isinstance(pbt.fitness_window, bool) or not isinstance(pbt.fitness_window, int) or pbt.fitness_window < 1:
        raise ConfigError(f"pbt.fitness_window must be a positive integer of evaluations, got {pbt.fitness_window!r}")
    if pbt.fitness_window * config.eval_every > pbt.interval:
        # the evaluation at an exploit step is the replaced member's (it comes before the copy): a window of at most
        # interval / eval_every evaluations holds a copy's own returns only
        raise ConfigError(f"pbt.fitness_window={pbt.fitness_window} evaluations (one every eval_every={config.eval_every} steps) "
                          f"reaches back past the exploit step before (pbt.interval={pbt.interval}), into the returns of members "
                          f"since replaced; use fitness_window <= {pbt.interval // config.eval_every}")
    if pbt.fitness not in FITNESS_SOURCES:
        raise ConfigError(f"pbt.fitness must be one of {', '.join(map(repr, FITNESS_SOURCES))}, got {pbt.fitness!r}")
    if config.eval_episodes == 0 and pbt.fitness == "eval":
        raise ConfigError("pbt ranks members by their in-JAX evaluations, and eval_episodes=0: every member's fitness would be "
                          "-inf; use eval_episodes >= 1 or pbt.fitness='train'")
    if not isinstance(pbt.copy_buffer, bool):
        raise ConfigError(f"pbt.copy_buffer must be True or False, got {pbt.copy_buffer!r}")
    if isinstance(pbt.seed, bool) or not isinstance(pbt.seed, int) or not 0 <= pbt.seed < 2**32:
        raise ConfigError(f"pbt.seed must be an integer in [0, 2**32), got {pbt.seed!r}")
    if not isinstance(pbt.explore, Mapping) or not pbt.explore:
        raise ConfigError("pbt.explore must map at least one sweepable field to Perturb(...) or Resample(...)")
    for name, rule in pbt.explore.items():
        check_field_name(name)
        if name not in SWEEPABLE_FIELDS:
            raise ConfigError(f"pbt.explore[{name!r}]: {name} is a static field; PBT explores sweepable fields only")
        if not isinstance(rule, (Perturb, Resample)):
            raise ConfigError(f"pbt.explore[{name!r}] must be Perturb(low, high) or Resample(low, high), got {rule!r}")
        _validate_rule(name, rule, config)
    if population_size is not None:
        why = whole_population_error(population_size, config.members_per_slice)
        if why is not None:
            raise ConfigError(why)
        if math.floor(pbt.fraction * population_size) == 0:
            raise ConfigError(f"pbt.fraction={pbt.fraction!r} of the population's {population_size} members replaces none "
                              f"(floor({pbt.fraction!r} x {population_size}) = 0): PBT would never act; use fraction >= "
                              f"{1 / population_size:.3g} or more members")


def whole_population_error(population_size: int, members_per_slice: int, why: str = "",
                           advice: str = "set members_per_slice to at least {n} or shrink the population") -> str | None:
    """The line that refuses PBT over a population run in slices of ``members_per_slice``; None if it runs in one.

    PBT ranks every member against every other at once: in slices it would rank each
    slice apart, a different run for each way of slicing the same population."""
    size = population_size if members_per_slice <= 0 else min(members_per_slice, population_size)
    if size >= population_size:
        return None
    slices = -(-population_size // size)
    return (f"PBT runs over the whole population at once; this population is split into {slices} slices of {size} "
            f"(members_per_slice={members_per_slice}{why}); {advice.format(n=population_size)}")


def _validate_rule(name: str, rule, config: Config) -> None:
    where = f"pbt.explore[{name!r}]"
    for bound in ("low", "high"):
        value = getattr(rule, bound)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{where}.{bound} must be a finite number, got {value!r}")
        try:
            config.replace(**{name: float(value)})  # each bound must be a valid value of the field itself
        except ConfigError as e:
            raise ConfigError(f"{where}.{bound}={value!r} is not a valid {name}: {e}") from None
    if not rule.low < rule.high:
        raise ConfigError(f"{where}: low={rule.low!r} must be below high={rule.high!r}")
    factors = rule.factors
    if not isinstance(factors, tuple) or not factors or any(
            isinstance(f, bool) or not isinstance(f, (int, float)) or not (math.isfinite(f) and f > 0) for f in factors):
        raise ConfigError(f"{where}.factors must be a non-empty tuple of positive numbers, got {factors!r}")
    if isinstance(rule, Resample):
        if isinstance(rule.probability, bool) or not isinstance(rule.probability, (int, float)) or not 0 <= rule.probability <= 1:
            raise ConfigError(f"{where}.probability must be in [0, 1], got {rule.probability!r}")
        if rule.log and rule.low <= 0:
            raise ConfigError(f"{where}: log=True needs low > 0, got low={rule.low!r}")
    # The starting values may lie outside [low, high]: a member's first copy clips them in.


class Decision(NamedTuple):
    """One exploit step over the ``n`` real members of a slice."""

    parent: np.ndarray  # [n] int: each member's parent (itself if it was kept)
    replaced: np.ndarray  # [n] bool
    fitness: np.ndarray  # [n] float64 (-inf: diverged or never evaluated)
    hparams: dict  # field -> [n] float32: every sweepable field after the step


def fitness(returns: np.ndarray, window: int, diverged: np.ndarray) -> np.ndarray:
    """``[n]``: the mean of each member's last ``window`` evaluation returns (``returns`` [n, evaluations]); -inf where diverged."""
    recent = np.asarray(returns, np.float64)[:, -window:]
    seen = ~np.isnan(recent)
    count = seen.sum(axis=1)
    total = np.where(seen, recent, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):  # a member with no return: 0/0, NaN, then -inf below
        value = total / count
    value = np.where(np.isfinite(value) & ~np.asarray(diverged, bool), value, -np.inf)
    return value


def exploit_and_explore(rng: np.random.Generator, member_fitness: np.ndarray, hparams: Mapping[str, np.ndarray],
                        pbt: PBT) -> Decision:
    """Truncation selection and perturbation over one slice's real members (see the module docstring).

    Ties in fitness are broken by member index (the lower index ranks higher), so a decision
    depends only on the fitness values and ``rng``."""
    n = member_fitness.shape[0]
    count = int(math.floor(pbt.fraction * n))
    parent = np.arange(n)
    replaced = np.zeros(n, bool)
    new = {name: np.asarray(v, np.float32).copy() for name, v in hparams.items()}
    if count == 0:
        return Decision(parent, replaced, member_fitness, new)
    order = np.lexsort((np.arange(n), -member_fitness))  # best first; equal fitness: lower index first
    top, bottom = order[:count], order[n - count:]
    for child in bottom:
        p = int(rng.choice(top))
        parent[child], replaced[child] = p, True
        for name, rule in pbt.explore.items():
            new[name][child] = explore_value(rng, float(new[name][p]), rule)
        for name in hparams:
            if name not in pbt.explore:
                new[name][child] = new[name][p]  # the parent's hyperparameters come with its state
    return Decision(parent, replaced, member_fitness, new)


def explore_value(rng: np.random.Generator, value: float, rule) -> np.float32:
    """The parent's ``value`` explored by ``rule``, within [low, high], as the float32 the program will use."""
    if isinstance(rule, Resample) and rng.uniform() < rule.probability:
        if rule.log:
            fresh = math.exp(rng.uniform(math.log(rule.low), math.log(rule.high)))
        else:
            fresh = rng.uniform(rule.low, rule.high)
        out = fresh
    else:
        out = value * float(rule.factors[int(rng.integers(len(rule.factors)))])
    # clip in float32: the bounds as float32, so that the stored value is within them exactly
    return np.clip(np.float32(out), np.float32(rule.low), np.float32(rule.high))


def copy_members(members, child: jax.Array, parent: jax.Array, copy_buffer: bool, step: jax.Array):
    """``members`` with each ``child[i]``'s state replaced by ``parent[i]``'s (both [k] int32 member indices).

    ``members`` is a population's ``MemberState`` (leading member axis). Only the children's
    entries are written (a scatter, in place when the state is donated), so an exploit step
    moves ``k`` members' state, not the population's. A child's key is its parent's folded
    with the exploit ``step`` and its own index, so that it draws its own noise from there;
    with ``copy_buffer=False`` its replay buffer stays its own. Every other member is bit for
    bit what it was."""
    copied = jax.tree.map(lambda x: x.at[child].set(jnp.take(x, parent, axis=0)), members)
    if not copy_buffer:
        copied = copied._replace(buffer=members.buffer)
    forked = jax.vmap(lambda k, i: jax.random.fold_in(jax.random.fold_in(k, step), i))(jnp.take(members.key, parent, axis=0), child)
    return copied._replace(key=members.key.at[child].set(forked))


# --------------------------------------------------------------------------- what a run leaves behind
def lineage(pbt_rows: Mapping[str, np.ndarray], member: int) -> list[tuple[int, int]]:
    """``[(step, ancestor), ...]`` from step 0: whose state ``member`` carried from each step on.

    ``pbt_rows`` is the ``pbt`` table (one row per replaced member per exploit step). The
    first entry is ``(0, initial member)``; each later one an exploit step at which the
    line was copied from another member."""
    steps, members, parents = (np.asarray(pbt_rows[c]) for c in ("step", "member", "parent"))
    line, current = [], int(member)
    for step in sorted(set(steps.tolist()), reverse=True):
        here = np.flatnonzero((steps == step) & (members == current))
        if here.size:
            line.append((int(step), current))
            current = int(parents[here[0]])
    return [(0, current), *reversed(line)]


def member_schedule(hparams_rows: Mapping[str, np.ndarray], pbt_rows: Mapping[str, np.ndarray], member: int,
                    fields: tuple[str, ...]) -> dict:
    """``member``'s hyperparameters over training, as a schedule a plain run can replay (``schedule`` in a config file).

    ``hparams_rows`` (the ``hyperparameters`` table) holds each member's values from every
    step at which they changed (step 0 included). Along the member's :func:`lineage`, the
    values in force at a step are those of the ancestor whose state the line carried then.
    Returns ``{"member", "steps", "values": {field: [...]}}``: ``values[f][i]`` from ``steps[i]`` on."""
    steps, members = np.asarray(hparams_rows["step"]), np.asarray(hparams_rows["member"])
    line = lineage(pbt_rows, member)
    starts = [s for s, _ in line]

    def values_at(ancestor: int, step: int) -> dict:
        rows = np.flatnonzero((members == ancestor) & (steps <= step))
        row = rows[np.lexsort((rows, steps[rows]))[-1]]  # the latest change at or before ``step`` (the last row of that step)
        return {f: float(hparams_rows[f][row]) for f in fields}

    points = set(starts)
    for i, (start, ancestor) in enumerate(line):
        end = starts[i + 1] if i + 1 < len(line) else math.inf
        points.update(int(t) for t in steps[(members == ancestor) & (steps > start) & (steps < end)])
    schedule_steps, values = [], []
    for t in sorted(points):
        ancestor = line[max(i for i, s in enumerate(starts) if s <= t)][1]
        v = values_at(ancestor, t)
        if not values or v != values[-1]:
            schedule_steps.append(t)
            values.append(v)
    return {"member": int(member), "steps": schedule_steps, "values": {f: [v[f] for v in values] for f in fields}}


# --------------------------------------------------------------------------- a replayed schedule
@dataclasses.dataclass(frozen=True)
class Schedule:
    """Hyperparameters that change at given steps: ``values[field][i]`` holds from ``steps[i]`` on, for every member.

    What ``pbt_schedule.json`` holds (a PBT run's best member, :func:`member_schedule`) and
    what a plain run replays (``schedule = "RUN_DIR/pbt_schedule.json"`` in a config file)."""

    steps: tuple  # environment steps, increasing, multiples of eval_every
    values: Mapping[str, tuple]  # sweepable field -> one value per step

    @classmethod
    def from_json(cls, d: Mapping) -> "Schedule":
        if not isinstance(d, Mapping) or not {"steps", "values"} <= set(d):
            raise ConfigError("a schedule is a dict (or JSON file) with 'steps' and 'values' (field -> one value per step)")
        if not isinstance(d["values"], Mapping) or not all(isinstance(v, (list, tuple)) for v in d["values"].values()):
            raise ConfigError("a schedule's 'values' must map each field to a list of values, one per step")
        return cls(tuple(d["steps"]), {k: tuple(v) for k, v in d["values"].items()})

    def to_json(self) -> dict:
        return {"steps": [int(s) for s in self.steps], "values": {k: [float(x) for x in v] for k, v in self.values.items()}}

    def at(self, step: int) -> dict:
        """The values that take effect at ``step`` (empty if none)."""
        return {f: float(v[self.steps.index(step)]) for f, v in self.values.items()} if step in self.steps else {}


def validate_schedule(schedule, config: Config, swept: tuple = ()) -> None:
    """Raise :class:`ConfigError` (one line) for a schedule that cannot be replayed by ``config``'s run."""
    steps = schedule.steps
    if not steps or any(isinstance(s, bool) or not isinstance(s, int) for s in steps):
        raise ConfigError(f"a schedule's steps must be a non-empty list of integers, got {list(steps)!r}")
    if any(b <= a for a, b in zip(steps, steps[1:])) or steps[0] < 0:
        raise ConfigError(f"a schedule's steps must increase from 0 or more, got {list(steps)!r}")
    late = [s for s in steps if s % config.eval_every or s >= config.total_steps]
    if late:
        raise ConfigError(f"schedule step {late[0]} must be a multiple of eval_every={config.eval_every} below "
                          f"total_steps={config.total_steps} (changes fall between chunks)")
    if not schedule.values:
        raise ConfigError("a schedule must give at least one field's values")
    for name, values in schedule.values.items():
        check_field_name(name)
        if name not in SWEEPABLE_FIELDS:
            raise ConfigError(f"schedule field {name!r} is a static field; a schedule sets sweepable fields")
        if name in swept:
            raise ConfigError(f"schedule field {name!r} is also swept: a member's value cannot come from both")
        if len(values) != len(steps):
            raise ConfigError(f"schedule field {name!r} has {len(values)} values for {len(steps)} steps")
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"schedule field {name!r}: value {v!r} must be a number")
            try:
                config.replace(**{name: float(v)})
            except ConfigError as e:
                raise ConfigError(f"schedule field {name!r}: {e}") from None


# --------------------------------------------------------------------------- one slice's hyperparameters over training
class Change(NamedTuple):
    """What happens to a slice's ``n`` real members between two chunks."""

    parent: np.ndarray  # [n] int: whose state each member takes (itself: kept)
    hparams: dict  # field -> [n] float32: every sweepable field from now on
    changed: np.ndarray  # [n] bool: whose hyperparameters differ from before
    pbt_rows: dict  # the pbt table's rows of this step (empty without an exploit)


def change_at(step: int, live: Mapping[str, np.ndarray], members: np.ndarray, slice_index: int, pbt: PBT | None,
              schedule: Schedule | None, member_fitness, first_seed: int = 0, tied: Mapping[str, str] | None = None) -> Change | None:
    """The change after the chunk that ends at ``step`` (environment steps per member), or None.

    ``live`` holds the slice's hyperparameters now, ``members`` the population ids of its
    real members, ``member_fitness()`` their fitness (asked only at an exploit step). The
    decisions draw from ``numpy.random.default_rng([pbt.seed, first_seed, slice_index,
    step])``, ``first_seed`` the seed of the slice's first member: a resumed run redraws
    them exactly, with no generator state to keep, and a run with other seeds (another
    ``base_seed``) is an independent PBT run. A ``tied`` field (follower -> leader, the
    population's ties) takes its leader's new value, as it did when the population was built."""
    hparams = {f: np.asarray(v, np.float32).copy() for f, v in live.items()}
    for name, value in (schedule.at(step) if schedule is not None else {}).items():
        hparams[name][:] = np.float32(value)
    parent, pbt_rows = np.arange(len(members)), {}
    if pbt is not None and step % pbt.interval == 0:
        score = np.asarray(member_fitness(), np.float64)
        decision = exploit_and_explore(np.random.default_rng([pbt.seed, first_seed, slice_index, step]), score, hparams, pbt)
        parent, hparams = decision.parent, decision.hparams
        pbt_rows = exploit_rows(step, members, decision, live, pbt)
    hparams = with_ties(hparams, tied)
    changed = np.zeros(len(members), bool)
    for f in hparams:
        changed |= hparams[f] != np.asarray(live[f], np.float32)
    if not changed.any() and np.array_equal(parent, np.arange(len(members))):
        return None
    return Change(parent, hparams, changed, pbt_rows)


def validate_ties(tied: Mapping[str, str], pbt, schedule) -> None:
    """A tied field follows its leader: PBT exploring it, or a schedule setting it, would break the tie."""
    for follower, leader in tied.items():
        for what, fields in (("PBT explores", pbt.explore if pbt else {}), ("the schedule sets", schedule.values if schedule else {})):
            if follower in fields:
                raise ConfigError(f"{what} {follower!r}, which is tied to {leader!r} (it takes {leader!r}'s values): "
                                  f"set {leader!r} instead, or drop the tie")


def with_ties(hparams: Mapping[str, np.ndarray], tied: Mapping[str, str] | None) -> dict:
    """``hparams`` with each tied field (follower -> leader) set to its leader's values."""
    hparams = dict(hparams)
    for follower, leader in (tied or {}).items():
        hparams[follower] = np.asarray(hparams[leader], np.float32).copy()
    return hparams


def exploit_rows(step: int, members: np.ndarray, decision: Decision, before: Mapping[str, np.ndarray], pbt: PBT) -> dict:
    """The ``pbt`` table's rows for one exploit step: one per replaced member (see :func:`pbt_columns`)."""
    child = np.flatnonzero(decision.replaced)
    rows = {"step": np.full(child.size, step, np.int64), "member": members[child], "parent": members[decision.parent[child]],
            "fitness": decision.fitness[child], "parent_fitness": decision.fitness[decision.parent[child]]}
    for name in pbt.explore:
        rows[f"{name}_before"] = np.asarray(before[name], np.float32)[child]
        rows[f"{name}_after"] = decision.hparams[name][child]
    return rows


def _no_rows(rows) -> bool:
    """Whether a table (a dict of columns or a DataFrame; None or {} when there is none) has no rows."""
    return rows is None or len(rows) == 0 or len(rows["member"]) == 0


def replaced_at(divergence: Mapping[str, np.ndarray], pbt_rows: Mapping[str, np.ndarray] | None) -> np.ndarray:
    """For each divergence row (``member``, ``step``), the step at which PBT next replaced that member with a copy of
    another (float64; NaN: never). A copy at step ``s`` follows the evaluation at ``s``, so that evaluation is still
    the diverged member's; every later one is the copy's."""
    members, steps = (np.asarray(divergence[c]) for c in ("member", "step"))
    out = np.full(members.shape, np.nan)
    if _no_rows(pbt_rows):
        return out
    copied, at = np.asarray(pbt_rows["member"]), np.asarray(pbt_rows["step"], np.float64)
    for i, (member, step) in enumerate(zip(members.tolist(), steps.tolist())):
        later = at[(copied == member) & (at >= step)]
        if later.size:
            out[i] = later.min()
    return out


def best_eval_returns(per_eval: Mapping[tuple[int, int], float], pbt_rows: Mapping[str, np.ndarray] | None) -> dict[int, float]:
    """Each member's best in-JAX evaluation return, as its ``best_actor`` holds it: a copy takes the parent's best actor
    and best return with it, so after a copy a member's best is its parent's then, not the maximum of its own id's
    evaluations. ``per_eval`` maps (member, step) to that evaluation's mean return.

    In each step's order: every member's evaluation at the step updates its best, then that step's copies (which
    follow the evaluation) give each child its parent's best.
    """
    copies: dict[int, list] = {}
    if not _no_rows(pbt_rows):
        for step, child, parent in zip(*(np.asarray(pbt_rows[c]).tolist() for c in ("step", "member", "parent"))):
            copies.setdefault(int(step), []).append((int(child), int(parent)))
    evaluations: dict[int, list] = {}
    for (member, step), value in per_eval.items():
        evaluations.setdefault(int(step), []).append((int(member), float(value)))
    best: dict[int, float] = {}
    for step in sorted(evaluations.keys() | copies.keys()):
        for member, value in evaluations.get(step, ()):
            best[member] = max(best.get(member, -np.inf), value)
        before = dict(best)
        for child, parent in copies.get(step, ()):
            best[child] = before.get(parent, -np.inf)
    return best


def pbt_columns(pbt: PBT | None) -> dict:
    """The ``pbt`` table's columns and dtypes (``pbt.csv``)."""
    if pbt is None:
        return {}
    columns = {"step": np.int64, "member": np.int32, "parent": np.int32, "fitness": np.float64, "parent_fitness": np.float64}
    for name in pbt.explore:
        columns.update({f"{name}_before": np.float32, f"{name}_after": np.float32})
    return columns


HPARAM_COLUMNS = {"member": np.int32, "step": np.int64, **{name: np.float32 for name in SWEEPABLE_FIELDS}}
"""The ``hyperparameters`` table (``hyperparameters.csv``): each member's values from each step at which they changed."""


def hparam_rows(step: int, members: np.ndarray, hparams: Mapping[str, np.ndarray], which: np.ndarray | None = None) -> dict:
    """Rows of the ``hyperparameters`` table for ``members[which]`` (all when None) from ``step`` on."""
    which = np.arange(len(members)) if which is None else np.flatnonzero(which)
    return {"member": members[which], "step": np.full(which.size, step, np.int64),
            **{f: np.asarray(hparams[f], np.float32)[which] for f in SWEEPABLE_FIELDS}}
