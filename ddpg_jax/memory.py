"""Device memory, planned before anything is allocated: how many members to train at once.

A member's need is estimated from shapes alone (``jax.eval_shape``: nothing is compiled
or allocated), as ``benchmarks/memory.py`` counts it, plus the chunk's temporaries. The
algorithm's parts are the ones its contract names (:class:`~ddpg_jax.algorithms.base.Algorithm`'s
``trained`` networks and their ``optimizer_states``), and the observation and action
dimensions are the trainer's ``spaces``:

* its **state**, carried from chunk to chunk (replay buffer, the algorithm's networks and
  optimiser states, e.g. DDPG's four networks and two Adam states or TD3's twin critics,
  noise and environment states, best actor), donated to each chunk;
* the chunk's **temporaries**: its outputs stacked over the chunk's iterations (episode
  log, the algorithm's metrics), one update's gradients of the ``trained`` networks and
  their optimisers' new states (Adam's: two moments per parameter), from
  which each parameter's step is computed in place, a minibatch's activations forward and
  backward through the networks an update applies (three passes of the widest trained
  network, counted from its flax ``Dense`` kernels: DDPG's critic, or TD3's two critics
  side by side), and the environment step's intermediates.

On the CPU this is 1.0 to 1.6 times what XLA's memory analysis of the compiled chunk
reports per member (``tests/test_memory.py`` checks that it never falls below it).

The budget is the device's free memory (``memory_stats``) with 10% headroom, or on the
CPU half the available host memory (cgroup limits included; a checkpoint copies the
state once more), shared by all CPU devices. ``--memory-limit`` overrides it, e.g. to plan for a smaller device.
:func:`plan` then picks the members per slice: the whole population if it fits, else
as many as fit, a multiple of the device count (:func:`plan_for_devices`: for this
process's devices, and process 0's plan on every host). A resumed run keeps its slices;
:func:`resume_warning` says when they may not fit where it resumes.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.slicing import slice_size

HEADROOM = 0.9  # of an accelerator's free memory
CPU_FRACTION = 0.5  # of the host's available memory, when the device is the CPU
_UNITS = {"": 1, "b": 1, "k": 10**3, "kb": 10**3, "kib": 2**10, "m": 10**6, "mb": 10**6, "mib": 2**20,
          "g": 10**9, "gb": 10**9, "gib": 2**30, "t": 10**12, "tb": 10**12, "tib": 2**40}


class DoesNotFit(Exception):
    """Not even one member fits the memory budget; the message is one line for the user."""


def nbytes(tree) -> int:
    return int(sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree)))


def format_bytes(n: float) -> str:
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if abs(n) >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n:.0f} B"


def parse_size(text: str) -> int:
    """``"512MiB"``, ``"2.5GB"``, ``"80G"`` or a plain number of bytes, as bytes."""
    match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([A-Za-z]*)\s*", text)
    unit = match and match.group(2).lower()
    if not match or unit not in _UNITS:
        raise ValueError(f"{text!r} is not a size; write e.g. 512MiB, 2GB or 80GiB")
    value = float(match.group(1)) * _UNITS[unit]
    if not math.isfinite(value) or value < 1:
        raise ValueError(f"{text!r} is not a positive size")
    return int(value)


# --------------------------------------------------------------------------- one member
@dataclasses.dataclass(frozen=True)
class MemberEstimate:
    """Bytes one member needs on its device: ``state`` carried between chunks, ``temporaries`` within one."""

    state: int
    temporaries: int

    @property
    def total(self) -> int:
        return self.state + self.temporaries


def member_estimate(trainer) -> MemberEstimate:
    """The device memory of one member of ``trainer``'s population, from shapes (see the module docstring)."""
    from ddpg_jax.config import HParams
    from ddpg_jax.train import member_keys

    config = trainer.config
    keys = jax.eval_shape(member_keys, jax.ShapeDtypeStruct((1,), jnp.uint32))
    hparams = HParams(*[jax.ShapeDtypeStruct((1,), jnp.float32)] * len(HParams._fields))
    state = jax.eval_shape(trainer.init, keys, hparams).members
    algorithm, spaces = trainer.algorithm, trainer.spaces
    trained = [getattr(state.agent, name) for name in algorithm.trained]
    optimizer_states = [getattr(state.agent, algorithm.optimizer_states[name]) for name in algorithm.trained]
    iterations, envs, eval_episodes = config.chunk_iterations, config.num_envs, config.eval_episodes
    metrics = iterations * 4 * len(algorithm.metrics._fields)  # each iteration's metrics (float32 each)
    outputs = iterations * envs * 10 + metrics + eval_episodes * 9 + 4  # episode log, metrics, evaluation
    update = nbytes(trained) + nbytes(optimizer_states)  # gradients, and the optimiser's new state that steps the params in place
    units = max(_units_per_sample(tree, spaces.obs_dim + spaces.action_dim) for tree in trained)
    activations = 6 * config.batch_size * units * 4
    per_env = (nbytes(state.env_state) + nbytes(state.obs)) / envs
    environment = 4 * per_env * (envs + eval_episodes)  # a step's intermediates, in training and evaluation
    return MemberEstimate(state=nbytes(state), temporaries=int(outputs + update + activations + environment))


def _units_per_sample(tree, inputs: int) -> int:
    """Activations of one sample through a network's params: its inputs and every Dense layer's outputs.

    A kernel is ``[member, *copies, in, out]``: stacked copies (TD3's twin critics, applied
    side by side) count once each.
    """
    units, copies = 0, 1
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        if path and getattr(path[-1], "key", None) == "kernel" and len(leaf.shape) >= 3:  # a bare array (a temperature) has no path
            n = math.prod(leaf.shape[1:-2])
            units, copies = units + n * leaf.shape[-1], max(copies, n)
    return units + copies * inputs


# --------------------------------------------------------------------------- the device
@dataclasses.dataclass(frozen=True)
class Budget:
    """Bytes that one device may use for members, and where the number comes from."""

    per_device: int
    source: str


def device_budget(devices=None, limit: int | None = None) -> Budget | None:
    """What each of ``devices`` may hold: ``limit`` if given, else measured; None if unknown."""
    devices = jax.devices() if devices is None else list(devices)
    if limit is not None:
        return Budget(limit, f"--memory-limit {format_bytes(limit)}")
    local = [d for d in devices if d.process_index == jax.process_index()] or devices  # another host's cannot be asked
    stats = [d.memory_stats() for d in local]
    if all(s and s.get("bytes_limit") for s in stats):
        free = min(s["bytes_limit"] - s.get("bytes_in_use", 0) for s in stats)
        return Budget(int(HEADROOM * free), f"{HEADROOM:.0%} of the {format_bytes(free)} free on {devices[0].device_kind}")
    available = host_available_memory()
    if available is None:
        return None
    shared = f", shared by {len(local)} devices" if len(local) > 1 else ""  # CPU devices all use the host's memory
    return Budget(int(CPU_FRACTION * available / len(local)),
                  f"{CPU_FRACTION:.0%} of the {format_bytes(available)} of host memory available{shared}")


def host_available_memory() -> int | None:
    """Available host memory: MemAvailable, or less if a cgroup (a container, a SLURM job) limits this process."""
    candidates = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                candidates.append(int(line.split()[1]) * 1024)
    except OSError:
        pass
    for limit_file, usage_file in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                                   ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            limit, usage = Path(limit_file).read_text().strip(), Path(usage_file).read_text().strip()
            if limit.isdigit() and int(limit) < 2**60:
                candidates.append(max(int(limit) - int(usage), 0))
        except (OSError, ValueError):
            pass
    if not candidates:
        try:
            candidates.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            return None
    return min(candidates)


# --------------------------------------------------------------------------- the plan
@dataclasses.dataclass(frozen=True)
class MemoryPlan:
    """How a population is split into slices so that each fits its devices."""

    members: int
    per_member: MemberEstimate
    budget: Budget | None
    devices: int
    requested: int  # config.members_per_slice as given (0: as many as fit)
    members_per_slice: int  # what to run with (0: everyone in one slice)

    @property
    def slice_size(self) -> int:
        return slice_size(self.members, self.members_per_slice)

    @property
    def num_slices(self) -> int:
        return -(-self.members // self.slice_size)

    def describe(self) -> str:
        need = self.per_member
        line = (f"memory: ~{format_bytes(need.total)} per member (state {format_bytes(need.state)}, "
                f"chunk temporaries {format_bytes(need.temporaries)})")
        if self.budget is None:
            return line + "; the device's memory is unknown, so the population is not sliced to fit it"
        where = f"{format_bytes(self.budget.per_device)} per device ({self.budget.source})"
        if self.devices > 1:
            where += f" x {self.devices} devices"
        slices = "one slice" if self.num_slices == 1 else f"{self.num_slices:,} slices of {self.slice_size:,} (members_per_slice={self.members_per_slice})"
        fits = "fit in" if self.num_slices == 1 else "do not fit in"
        return f"{line}; {self.members:,} members {fits} {where}: {slices}"

    def to_json(self) -> dict:
        return {
            "bytes_per_member": self.per_member.total, "state_bytes_per_member": self.per_member.state,
            "temporary_bytes_per_member": self.per_member.temporaries,
            "budget_bytes_per_device": None if self.budget is None else self.budget.per_device,
            "budget_source": None if self.budget is None else self.budget.source,
            "devices": self.devices, "requested_members_per_slice": self.requested,
            "members_per_slice": self.members_per_slice, "slices": self.num_slices,
        }


def plan(members: int, per_member: MemberEstimate, budget: Budget | None, devices: int = 1, requested: int = 0) -> MemoryPlan:
    """Members per slice for ``members`` members over ``devices`` devices of ``budget`` each.

    ``requested`` (``members_per_slice``) is kept if its slices fit, and lowered to what
    fits otherwise; 0 asks for as many as fit. Raises :class:`DoesNotFit` if not even one
    member fits a device.
    """
    if budget is None:
        return MemoryPlan(members, per_member, None, devices, requested, requested)
    fit_per_device = budget.per_device // per_member.total
    if fit_per_device < 1:
        raise DoesNotFit(f"one member needs ~{format_bytes(per_member.total)} of device memory (state "
                         f"{format_bytes(per_member.state)}, chunk temporaries {format_bytes(per_member.temporaries)}), more than the "
                         f"{format_bytes(budget.per_device)} there is ({budget.source}); make buffer_size, hidden_sizes, batch_size "
                         "or eval_every smaller")
    fit = fit_per_device * devices  # a slice is padded to a multiple of the device count and split over them
    if -(-slice_size(members, requested) // devices) <= fit_per_device:
        chosen = requested  # fits as asked
    else:
        chosen = fit
    return MemoryPlan(members, per_member, budget, devices, requested, chosen)


def plan_for_devices(members: int, trainer, limit: int | None = None, requested: int = 0) -> MemoryPlan:
    """:func:`plan` for this process's devices (``limit`` bytes each if given); in a multi-host run, process 0's plan on every host.

    Raises :class:`DoesNotFit` as :func:`plan` does."""
    devices = jax.devices()
    budget = device_budget(devices, limit)
    if jax.process_count() > 1:  # every process must run the same slices: planned for the one with the least memory
        budget = _smallest_budget(budget)
    return plan(members, member_estimate(trainer), budget, len(devices), requested)


def _smallest_budget(mine: Budget | None) -> Budget | None:
    """The least of every process's budget, the same on every process, naming the process it is from."""
    from ddpg_jax import cluster

    each = cluster.gather_int(-1 if mine is None else mine.per_device)
    known = [(b, k) for k, b in enumerate(each) if b >= 0]
    if not known:
        return None
    least, process = min(known)
    if mine is not None and least == mine.per_device and process == jax.process_index():
        return Budget(least, f"{mine.source}, on process {process}, the least of {len(each)} processes")
    return Budget(least, f"process {process}'s memory, the least of {len(each)} processes")


def resume_warning(members: int, members_per_slice: int, trainer) -> str | None:
    """A warning line if a resumed run's slices (kept: its checkpoint needs them) may not fit this process's devices, else None."""
    devices = jax.devices()
    budget = device_budget(devices)
    size = slice_size(members, members_per_slice)
    per_device = -(-size // len(devices)) * member_estimate(trainer).total
    if budget is None or per_device <= budget.per_device:
        return None
    return (f"warning: this run's slices of {size:,} members need ~{format_bytes(per_device)} per device, more than the "
            f"{format_bytes(budget.per_device)} there is ({budget.source}); the run may run out of memory here")
