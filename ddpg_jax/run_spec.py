"""A run's spec and its record: what ``RUN_DIR/config.json`` holds, written and read back.

``python -m ddpg_jax.run`` writes a run's :class:`RunSpec` into ``RUN_DIR/config.json``, with
what else defines the run (:func:`run_record`: the member table, the memory plan, the
command, versions and devices; a resume adds an entry, :func:`record_resume`);
``--resume``, :mod:`ddpg_jax.evaluate` and :mod:`ddpg_jax.render` read it back with
:func:`read_run_dir`, under the current field names if an older version wrote it
(:mod:`ddpg_jax.renamed`), after registering again the environment a user registered
(``env_source``, see ``envs.SOURCES``). The directory itself (claims, locks, what
``--force`` may delete) is :mod:`ddpg_jax.run_dir`'s.
"""

from __future__ import annotations

import dataclasses
import json
import re
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import envs
from ddpg_jax import checkpoint, cluster, outputs, pbt, renamed
from ddpg_jax.config import Config, ConfigError
from ddpg_jax.run_files import CONFIG_FILE
from ddpg_jax.population import Population, make_population, population_size

RUN_DIR_PATTERNS = (re.escape(CONFIG_FILE),)


# --------------------------------------------------------------------------- the spec
class UsageError(Exception):
    """Bad input from the user: reported as one ``error:`` line, exit status 2."""


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """Everything that defines a run, as read from a config file or a run's config.json."""

    config: Config
    sweep: dict = dataclasses.field(default_factory=dict)
    sweep_mode: str = "grid"
    tied: dict = dataclasses.field(default_factory=dict)
    seeds: int = 1
    base_seed: int = 0
    name: str = "run"
    solve_threshold: float | None = None  # None: the environment's default, if known
    pbt: pbt.PBT | None = None  # population-based training over the whole population, in one slice (ddpg_jax.pbt)
    schedule: pbt.Schedule | None = None  # hyperparameters every member takes at given steps (e.g. a PBT run's pbt_schedule.json)

    def population(self) -> Population:
        """The members; raises :class:`ConfigError` for a sweep, ``pbt`` block or ``schedule`` that cannot run."""
        population = make_population(self.config, self.sweep, self.seeds, self.base_seed, self.sweep_mode, self.tied)
        swept = (*population.swept, *self.tied)
        if self.pbt is not None:
            pbt.validate(self.pbt, self.config, swept, population.size)
        if self.schedule is not None:
            pbt.validate_schedule(self.schedule, self.config, swept)
        pbt.validate_ties(self.tied, self.pbt, self.schedule)
        if self.pbt is not None and self.schedule is not None and set(self.pbt.explore) & set(self.schedule.values):
            raise ConfigError(f"{sorted(set(self.pbt.explore) & set(self.schedule.values))[0]!r} is both explored by pbt and set by the schedule")
        return population

    def population_size(self) -> int:
        """The population's size from the counts alone (every check of :meth:`population`, no array built)."""
        return population_size(self.config, self.sweep, self.seeds, self.base_seed, self.sweep_mode, self.tied)

    @property
    def threshold(self) -> float | None:
        return self.solve_threshold if self.solve_threshold is not None else outputs.solve_threshold(self.config.env)

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "config": self.config.to_dict(),
            "sweep": self.sweep,
            "sweep_mode": self.sweep_mode,
            "tied": self.tied,
            "seeds": self.seeds,
            "base_seed": self.base_seed,
            "solve_threshold": self.threshold,
            "pbt": None if self.pbt is None else self.pbt.to_json(),
            "schedule": None if self.schedule is None else self.schedule.to_json(),
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "RunSpec":
        return cls(
            config=Config(**renamed.migrate_config(d["config"])),
            sweep=dict(d["sweep"]),
            sweep_mode=d["sweep_mode"],
            tied=dict(d.get("tied", {})),
            seeds=d["seeds"],
            base_seed=d["base_seed"],
            name=d["name"],
            solve_threshold=d["solve_threshold"],
            pbt=None if d.get("pbt") is None else pbt.PBT.from_json(d["pbt"]),  # absent from runs written before PBT
            schedule=None if d.get("schedule") is None else pbt.Schedule.from_json(d["schedule"]),
        )


def read_run_dir(run_dir: str | Path) -> tuple[RunSpec, dict]:
    """The spec of an existing run and its whole config.json (fields under their current names), for ``--resume``."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise UsageError(f"{str(run_dir)!r} is not a run directory (it has no {CONFIG_FILE})")
    try:
        record = renamed.migrate_record(json.loads(path.read_text()))
    except (ValueError, KeyError, TypeError) as e:
        raise UsageError(f"{path} is not a readable run config ({type(e).__name__}: {e})") from None
    if isinstance(record.get("env_source"), Mapping):  # an environment the user registered: register it here too
        try:
            envs.load_source(record["config"]["env"], record["env_source"])
        except ValueError as e:
            raise UsageError(f"cannot read {path}: {e}") from None
    try:
        return RunSpec.from_json(record), record
    except (ValueError, KeyError, TypeError) as e:
        raise UsageError(f"{path} is not a readable run config ({type(e).__name__}: {e})") from None


# --------------------------------------------------------------------------- config.json
MEMBER_TABLE_LIMIT = 10_000
"""Up to this many members, config.json lists each one; beyond, it gives the rule that numbers them."""


def member_record(spec: RunSpec, population: Population):
    """config.json's ``members``: one entry per member, or for a huge population the rule (every table has the columns)."""
    if population.size <= MEMBER_TABLE_LIMIT:
        return population.member_table()
    return {
        "count": population.size,
        "combinations": len(population.combinations),
        "seeds_per_combination": spec.seeds,
        "rule": "member k is combination k // seeds_per_combination of the sweep (see sweep, sweep_mode, tied) "
                "with seed base_seed + k % seeds_per_combination; every table has member, combination, seed and the swept values",
    }


def run_record(spec: RunSpec, population: Population, config_file: str | Path, memory_plan: Mapping, command: Sequence[str]) -> dict:
    """A new run's config.json: its spec, and what else a reader needs to know how it came about."""
    return {
        **spec.to_json(),
        "config_file": str(Path(config_file).absolute()),
        "members": member_record(spec, population),
        "memory_plan": dict(memory_plan),
        **({"env_source": envs.SOURCES[spec.config.env]} if spec.config.env in envs.SOURCES else {}),  # see read_run_dir
        "command": list(command),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "environment": outputs.environment_info(),
    }


def record_resume(record: dict, command: Sequence[str]) -> None:
    """Add this resume, and where it runs, to ``record``'s ``resumed`` entries."""
    entry = {"at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "command": list(command), "environment": outputs.environment_info()}
    record.setdefault("resumed", []).append(entry)


def resumed_elsewhere(record: Mapping) -> bool:
    """Whether the last resume runs on other package versions or devices than the run started on (its results may differ)."""
    here = record["resumed"][-1]["environment"]
    return any(here[k] != record.get("environment", {}).get(k) for k in ("packages", "devices"))


def write_record(run_dir: str | Path, record: Mapping) -> None:
    """Write config.json atomically; in a multi-host run only process 0 writes, the others only compute."""
    if cluster.is_writer():
        checkpoint.write_json_atomic(Path(run_dir) / CONFIG_FILE, record)
