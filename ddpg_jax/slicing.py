"""Populations larger than ``members_per_slice`` train in slices: which members each slice holds.

Every slice is padded (its last member repeated) to one size, so that all slices share one
compile; the padding is dropped from the results. Members never interact, so a member's
results depend on its seed and hyperparameters, not on its neighbours (given one slice
size, i.e. one compiled program).
"""

from __future__ import annotations

import numpy as np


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
