"""The trainer's configuration: static fields fixed at trace time, sweepable fields traced.

The split is the contract between a config and the compiled program:

* **static** fields set shapes, sizes, counts and code paths (network sizes, batch size,
  buffer size, step counts, the noise process, the environment). Changing one means
  a new compile, so they cannot differ across a population.
* **sweepable** fields are float32 scalars passed into the program as data
  (:class:`HParams`). A population may give every member its own value, and
  ``jax.vmap`` trains them all in one compile.

Noise scales are in one of two units, named in each field's doc: **action units**
(absolute: added to the action as is, whatever its bounds; the exploration noise) or
**half action ranges** (``(high - low) / 2`` per action dimension; TD3's target policy
smoothing, Fujimoto et al.'s scaling by ``max_action``).

Defaults are the report's Table I (``../shared/seed/ddpg_report.txt``): actor lr 1e-4,
critic lr 1e-3, two hidden layers of 256, Adam, gamma 0.99, tau 1e-2, batch 128,
replay 50000, OU mu 0.1, theta 0.25, max/min sigma 0.3, decay period 100000. An
algorithm's own fields, and their defaults, are declared in its module (TD3's are
Fujimoto et al.'s, 2018): :func:`ddpg_jax.algorithms.algorithm_fields`.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

import envs
from ddpg_jax.algorithms import ALGORITHMS, algorithm_fields
from ddpg_jax.fields import non_negative, one_of, positive, static, sweepable, unit_closed, unit_open_closed

NOISE_KINDS = ("ou", "gaussian", "epsilon", "coloured", "none")
FLOAT32_MAX = float(np.finfo(np.float32).max)
INT32_MAX = 2**31 - 1  # the program counts steps and indexes the buffer in int32
ACTIVATIONS = ("relu", "leaky_relu", "tanh")


class ConfigError(ValueError):
    """A configuration that cannot be trained; the message says which field and why."""


def _env_name(v):
    if not isinstance(v, str):
        return "must be a string"
    if v in envs.REGISTRY or v.startswith(("gymnax:", "brax:")):
        return None
    if (renamed := envs.renamed_message(v)) is not None:
        return renamed.replace(f"env {v!r} is now", "is now")
    return one_of(tuple(envs.REGISTRY))(v) + "; or 'gymnax:<id>' / 'brax:<name>'"


def _algorithm_name(v):
    return one_of(tuple(ALGORITHMS))(v)  # read when checked: an algorithm registered later counts


def _hidden(v):
    if not (isinstance(v, tuple) and len(v) >= 1 and all(isinstance(h, int) and h > 0 for h in v)):
        return "must be a non-empty tuple of positive ints, e.g. (256, 256)"
    return None


@dataclasses.dataclass(frozen=True)
class CommonConfig:
    """The fields every run has, whatever its algorithm (``Config`` adds each algorithm's own after them)."""

    # ---- environment (static) ----
    env: str = static("MountainCarContinuous-v0", "an envs.REGISTRY id (MountainCarContinuous-v0, Swimmer-v5, Pendulum-v1), gymnax:<id>, brax:<name>", _env_name)
    physics: str = static("auto", "the env's physics program where it has several; auto: the fastest correct one here (Swimmer-v5: closed_form, kernel, mjx, mjx_warp)")
    num_envs: int = static(1, "parallel environments per agent (each adds one transition per step)", positive)
    max_episode_steps: int = static(0, "episode length cap; 0 keeps the environment's own (999 MountainCar, 1000 Swimmer)", non_negative)

    # ---- algorithm (static) ----
    algorithm: str = static("ddpg", "a name of ddpg_jax.algorithms.ALGORITHMS (ddpg is the report's); its own fields follow the common ones", _algorithm_name)

    # ---- schedule (static) ----
    total_steps: int = static(100_000, "environment steps per agent, summed over its num_envs envs", positive)
    learning_starts: int = static(128, "environment steps before the first update (the buffer must hold a batch)", non_negative)
    random_steps: int = static(0, "environment steps of uniformly random actions at the start (warm-up)", non_negative)
    updates_per_step: int = static(1, "gradient updates per vectorised environment step", positive)
    eval_every: int = static(5_000, "environment steps between deterministic evaluations; also the progress/checkpoint chunk", positive)
    eval_episodes: int = static(5, "deterministic (noise-free) episodes per evaluation; 0 skips the in-JAX evaluation (benchmarks)", non_negative)

    # ---- networks and replay (static) ----
    hidden_sizes: tuple = static((256, 256), "hidden layer widths of both actor and critic", _hidden)
    activation: str = static("relu", "hidden activation: relu, leaky_relu (the report's Fig. 12) or tanh", one_of(ACTIVATIONS))
    layer_norm: bool = static(False, "LayerNorm before each hidden activation of actor and critic (OpenAI Baselines' DDPG)")
    batch_size: int = static(128, "minibatch size of each update", positive)
    buffer_size: int = static(50_000, "replay buffer capacity in transitions", positive)
    noise: str = static("ou", "exploration: ou, gaussian, epsilon (random actions), coloured (beta), none", one_of(NOISE_KINDS))
    members_per_slice: int = static(
        0, "train at most this many members at once (0: all; the command line: as many as fit the device); larger populations run in slices",
        non_negative)

    # ---- optimisation (sweepable) ----
    actor_lr: float = sweepable(1e-4, "Adam learning rate of the actor", positive)
    critic_lr: float = sweepable(1e-3, "Adam learning rate of the critic", positive)
    gamma: float = sweepable(0.99, "discount factor", unit_closed)
    tau: float = sweepable(1e-2, "Polyak rate of the target networks: target <- tau*online + (1-tau)*target", unit_open_closed)
    reward_scale: float = sweepable(1.0, "multiplies rewards stored in the buffer (not the reported returns)", positive)

    # ---- exploration (sweepable) ----
    ou_mu: float = sweepable(0.1, "OU mean the noise reverts to, in action units (the report's Table I: 0.1)")
    ou_theta: float = sweepable(0.25, "OU mean-reversion rate per step, in (0, 2)", lambda v: None if 0 < v < 2 else "must be in (0, 2)")
    ou_max_sigma: float = sweepable(0.3, "OU noise scale (std of each step's Gaussian increment) at the start of the decay, in action units", non_negative)
    ou_min_sigma: float = sweepable(0.3, "OU noise scale after decay_period steps, in action units", non_negative)
    ou_decay_period: float = sweepable(100_000.0, "env steps (summed over envs, like total_steps) over which OU sigma decays linearly from max to min", positive)
    gaussian_sigma: float = sweepable(0.1, "std of Gaussian noise, and of coloured noise, in action units", non_negative)
    epsilon: float = sweepable(0.1, "probability of a uniformly random action (noise='epsilon')", unit_closed)
    colour_beta: float = sweepable(1.0, "coloured-noise exponent: PSD ~ 1/f^beta (0 white, 1 pink, 2 red)", lambda v: None if 0 <= v <= 4 else "must be in [0, 4]")

    def __post_init__(self):
        errors = [f"{name}={getattr(self, name)!r}: {msg}" for name, msg in _field_errors(self)]
        if errors:  # the checks across fields below need every field to be of its type
            raise ConfigError("; ".join(errors))
        if (physics := envs.physics_error(self.env, self.physics)) is not None:
            errors.append(physics)
        if self.batch_size > self.buffer_size:
            errors.append(f"batch_size={self.batch_size} is larger than buffer_size={self.buffer_size}")
        if self.buffer_size % self.num_envs:
            errors.append(f"buffer_size={self.buffer_size} must be a multiple of num_envs={self.num_envs}")
        if self.eval_every % self.num_envs:
            errors.append(f"eval_every={self.eval_every} must be a multiple of num_envs={self.num_envs}")
        if self.total_steps % self.eval_every:
            errors.append(f"total_steps={self.total_steps} must be a multiple of eval_every={self.eval_every}")
        if errors:
            raise ConfigError("; ".join(errors))

    # ---- derived quantities ----
    @property
    def iterations(self) -> int:
        """Vectorised environment steps per agent (each steps num_envs envs)."""
        return self.total_steps // self.num_envs

    @property
    def num_chunks(self) -> int:
        return self.total_steps // self.eval_every

    @property
    def chunk_iterations(self) -> int:
        return self.eval_every // self.num_envs

    def hparams(self) -> "HParams":
        """The sweepable fields as float32 scalars, the traced input of the program."""
        return HParams(**{name: jnp.float32(getattr(self, name)) for name in SWEEPABLE_FIELDS})

    def replace(self, **changes) -> "Config":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["hidden_sizes"] = list(self.hidden_sizes)
        return d


Config = dataclasses.make_dataclass(
    "Config", algorithm_fields(), bases=(CommonConfig,), frozen=True,
    namespace={"__module__": __name__, "__qualname__": "Config",
               "__doc__": "Everything that defines a run: :class:`CommonConfig`'s fields, then each algorithm's own "
                          "(its module's ``FIELDS``). See the module docstring for static vs sweepable."})


def _field_errors(config: CommonConfig):
    """(field, message) for every field of the wrong type or out of range.

    An int given for a float field, or a list for a tuple field, is normalised in place
    (the dataclass is frozen, hence ``object.__setattr__``), so ``Config(tau=1)`` works.
    """
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        expected = type(f.default)
        if expected is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
            object.__setattr__(config, f.name, value)
        if expected is tuple and isinstance(value, list):
            value = tuple(value)
            object.__setattr__(config, f.name, value)
        if isinstance(value, bool) and expected is not bool or not isinstance(value, expected):
            yield f.name, f"must be of type {expected.__name__}, got {type(value).__name__}"
            continue
        if expected is float:  # the program computes in float32: the value must be a finite float32
            if not math.isfinite(value):
                yield f.name, "must be a finite number"
                continue
            if abs(value) > FLOAT32_MAX:
                yield f.name, f"overflows float32 (its largest finite value is {FLOAT32_MAX:.7g})"
                continue
        if expected is int and not -INT32_MAX <= value <= INT32_MAX:
            yield f.name, f"must fit in int32 (at most {INT32_MAX})"
            continue
        check = f.metadata.get("check")
        msg = check(value) if check else None
        if not msg and check and expected is float:  # e.g. a learning rate of 1e-50 is 0 in float32
            as_float32 = float(np.float32(value))
            msg = check(as_float32) and f"{check(as_float32)} in float32 (where it is {as_float32:g})"
        if msg:
            yield f.name, msg


FIELDS = {f.name: f for f in dataclasses.fields(Config)}
SWEEPABLE_FIELDS = tuple(name for name, f in FIELDS.items() if f.metadata["sweepable"])
STATIC_FIELDS = tuple(name for name, f in FIELDS.items() if not f.metadata["sweepable"])

HParams = NamedTuple("HParams", [(name, Any) for name in SWEEPABLE_FIELDS])
HParams.__doc__ = """The sweepable fields of :class:`Config` as traced float32 arrays.

A single agent holds scalars; a population holds arrays with a leading member axis."""


def check_field_name(name: str) -> None:
    """Raise :class:`ConfigError` for a name that is not a field, suggesting the closest."""
    if name in FIELDS:
        return
    close = difflib.get_close_matches(name, list(FIELDS), n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise ConfigError(f"unknown config field {name!r}{hint}")


def field_doc(name: str) -> str:
    return FIELDS[name].metadata["doc"]
