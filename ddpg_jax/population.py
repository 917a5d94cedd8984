"""Populations: a sweep of sweepable values times seeds, as arrays with a member axis.

A *sweep* maps sweepable field names to lists of values. ``mode="grid"`` takes their
Cartesian product (theta x sigma x ...); ``mode="zip"`` pairs the i-th values of every
list. Each combination is trained with ``seeds`` seeds, so the population has
``combinations * seeds`` members, ordered combination-major: member ``k`` is
combination ``k // seeds`` with seed ``base_seed + k % seeds``.

``tied`` makes one sweepable field follow another in every combination, e.g.
``{"ou_min_sigma": "ou_max_sigma"}`` sweeps a constant OU sigma (the report's Table I
has max sigma = min sigma) without gridding the two against each other.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Mapping, Sequence

import jax.numpy as jnp
import numpy as np

from ddpg_jax.config import SWEEPABLE_FIELDS, Config, ConfigError, HParams, check_field_name

MAX_SEED = 2**32 - 1  # seeds become uint32 PRNG keys
MAX_MEMBERS = 2**31 - 1


@dataclasses.dataclass(frozen=True)
class Population:
    """The members of a run: their hyperparameters, seeds, and which combination each is."""

    hparams: HParams  # each field [P] float32
    seeds: np.ndarray  # [P] int
    combination: np.ndarray  # [P] index into ``combinations``
    combinations: list  # [C] dicts of the swept values
    swept: tuple  # names of the swept fields, in sweep order
    tied: dict = dataclasses.field(default_factory=dict)  # follower -> leader: a field that takes another's value

    @property
    def size(self) -> int:
        return int(self.seeds.shape[0])

    def member_table(self) -> list[dict]:
        """One dict per member: id, combination, seed and the swept values."""
        return [
            {"member": k, "combination": int(c), "seed": int(s), **self.combinations[int(c)]}
            for k, (c, s) in enumerate(zip(self.combination, self.seeds))
        ]

    def select(self, members: Sequence[int]) -> "Population":
        idx = np.asarray(members)
        return dataclasses.replace(
            self,
            hparams=HParams(*(jnp.asarray(np.asarray(v)[idx]) for v in self.hparams)),
            seeds=self.seeds[idx],
            combination=self.combination[idx],
        )


def validate_sweep(config: Config, sweep: Mapping[str, Sequence], mode: str = "grid") -> None:
    """Raise :class:`ConfigError` for anything a sweep cannot do."""
    if mode not in ("grid", "zip"):
        raise ConfigError(f"sweep mode must be 'grid' or 'zip', got {mode!r}")
    lengths = set()
    for name, values in sweep.items():
        check_field_name(name)
        if name not in SWEEPABLE_FIELDS:
            raise ConfigError(
                f"cannot sweep {name!r}: it is a static field (it fixes shapes or code paths); "
                f"sweepable fields are {', '.join(SWEEPABLE_FIELDS)}"
            )
        if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) or len(values) == 0:
            raise ConfigError(f"sweep[{name!r}] must be a non-empty list of numbers")
        for v in values:
            # Each value must make a valid config on its own: the same range checks apply.
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"sweep[{name!r}] value {v!r} must be a number")
            try:
                value = float(v)
            except OverflowError:  # an int too large for a float
                raise ConfigError(f"sweep[{name!r}] value {v!r} overflows float32") from None
            config.replace(**{name: value})
        lengths.add(len(values))
    if mode == "zip" and len(lengths) > 1:
        raise ConfigError(f"sweep mode 'zip' needs lists of equal length, got lengths {sorted(lengths)}")


# Host bytes per member while a population is built and fingerprinted: its seeds and combination indices (int64) and
# their intermediates, and each sweepable field's float32 column, copied three times (numpy, jax, the checkpoint's digest).
HOST_BYTES_PER_MEMBER = 3 * 8 + 3 * 4 * len(SWEEPABLE_FIELDS)


def population_size(
    config: Config,
    sweep: Mapping[str, Sequence] | None = None,
    seeds: int = 1,
    base_seed: int = 0,
    mode: str = "grid",
    tied: Mapping[str, str] | None = None,
) -> int:
    """How many members :func:`make_population` would make, from the counts alone: every check, no array of that size.

    Raises :class:`ConfigError` for a population that cannot be made."""
    sweep = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in (sweep or {}).items()}
    if not isinstance(seeds, int) or isinstance(seeds, bool) or seeds < 1:
        raise ConfigError(f"seeds must be a positive integer, got {seeds!r}")
    if not isinstance(base_seed, (int, np.integer)) or isinstance(base_seed, bool):
        raise ConfigError(f"base_seed must be an integer, got {base_seed!r}")
    if base_seed < 0 or base_seed + seeds - 1 > MAX_SEED:  # member_keys makes uint32 seeds: 2**32 would be seed 0 again
        raise ConfigError(f"base_seed={base_seed} with seeds={seeds}: seeds are 32-bit, so base_seed and "
                          f"base_seed + seeds - 1 must be in [0, {MAX_SEED}]")
    validate_sweep(config, sweep, mode)
    for follower, leader in dict(tied or {}).items():
        for name in (follower, leader):
            check_field_name(name)
            if name not in SWEEPABLE_FIELDS:
                raise ConfigError(f"cannot tie {name!r}: it is a static field")
        if follower in sweep:
            raise ConfigError(f"{follower!r} is tied to {leader!r}, so it cannot be swept itself")
    size = seeds * (math.prod(len(v) for v in sweep.values()) if mode == "grid" else len(next(iter(sweep.values()), [0])))
    if size > MAX_MEMBERS:
        raise ConfigError(f"the population has {size:,} members; at most {MAX_MEMBERS:,} (member ids are int32)")
    return size


def make_population(
    config: Config,
    sweep: Mapping[str, Sequence] | None = None,
    seeds: int = 1,
    base_seed: int = 0,
    mode: str = "grid",
    tied: Mapping[str, str] | None = None,
) -> Population:
    """The population of ``sweep`` combinations times ``seeds`` seeds (see module docstring)."""
    population_size(config, sweep, seeds, base_seed, mode, tied)  # every check, before any array of that size is made
    sweep = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in (sweep or {}).items()}
    tied = dict(tied or {})
    names = tuple(sweep)
    if not names:
        combos = [{}]
    elif mode == "grid":
        combos = [dict(zip(names, map(float, vals))) for vals in itertools.product(*(sweep[n] for n in names))]
    else:
        combos = [dict(zip(names, map(float, vals))) for vals in zip(*(sweep[n] for n in names))]

    for combo in combos:
        for follower, leader in tied.items():
            combo[follower] = combo.get(leader, float(getattr(config, leader)))
            config.replace(**{follower: combo[follower]})  # the tied value must be valid too
    base = config.hparams()
    combination = np.repeat(np.arange(len(combos)), seeds)
    member_seeds = base_seed + np.tile(np.arange(seeds), len(combos))
    columns = {}
    for name in SWEEPABLE_FIELDS:
        per_combo = np.array([c.get(name, float(getattr(base, name))) for c in combos], np.float32)
        columns[name] = jnp.asarray(per_combo[combination])
    return Population(
        hparams=HParams(**columns),
        seeds=member_seeds,
        combination=combination,
        combinations=combos,
        swept=names,
        tied=tied,
    )
