"""A run directory's definition: :class:`RunSpec`, and reading it back from ``config.json``.

``python -m ddpg_jax.run`` writes a run's spec into ``RUN_DIR/config.json``;
``--resume``, :mod:`ddpg_jax.evaluate` and :mod:`ddpg_jax.render` read it back from there
with :func:`read_run_dir`.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Mapping

from ddpg_jax import outputs
from ddpg_jax.config import Config
from ddpg_jax.population import Population, make_population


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

    def population(self) -> Population:
        return make_population(self.config, self.sweep, self.seeds, self.base_seed, self.sweep_mode, self.tied)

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
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "RunSpec":
        return cls(
            config=Config(**d["config"]),
            sweep=dict(d["sweep"]),
            sweep_mode=d["sweep_mode"],
            tied=dict(d.get("tied", {})),
            seeds=d["seeds"],
            base_seed=d["base_seed"],
            name=d["name"],
            solve_threshold=d["solve_threshold"],
        )


def read_run_dir(run_dir: str | Path) -> tuple[RunSpec, dict]:
    """The spec of an existing run and its whole config.json, for ``--resume``."""
    path = Path(run_dir) / outputs.CONFIG_FILE
    if not path.is_file():
        raise UsageError(f"{str(run_dir)!r} is not a run directory (it has no {outputs.CONFIG_FILE})")
    try:
        record = json.loads(path.read_text())
        return RunSpec.from_json(record), record
    except (ValueError, KeyError, TypeError) as e:
        raise UsageError(f"{path} is not a readable run config ({type(e).__name__}: {e})") from None
