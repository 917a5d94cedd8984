"""pbt_swimmer.py with the OU sigmas resampled, not only perturbed: PBT's reach in one exploit step.

In ``pbt_swimmer.py`` a copy's sigma moves by x0.8 or x1.2 per exploit step, so from Table I's
0.3 its best members reached 0.41-0.52 in 100k steps while the grid's best arm was 0.9
(``experiments/README.md``). Here, as in ``pbt_mountain_car.py``, each copy's ``ou_max_sigma``
and ``ou_min_sigma`` are, with probability 0.3 each, drawn afresh in [0.05, 1.5], and otherwise
perturbed as before; everything else is ``pbt_swimmer.py``'s (the same members, seeds and
agent-steps):

    python -m ddpg_jax.run experiments/pbt_swimmer_resample.py --set hidden_sizes=64,64
"""

import dataclasses
import runpy
from pathlib import Path

from ddpg_jax import Resample

_base = runpy.run_path(str(Path(__file__).with_name("pbt_swimmer.py")))
config = _base["config"]
seeds = _base["seeds"]
name = "pbt_swimmer_resample"
pbt = dataclasses.replace(_base["pbt"], explore={
    **_base["pbt"].explore,
    "ou_max_sigma": Resample(0.05, 1.5, probability=0.3),
    "ou_min_sigma": Resample(0.05, 1.5, probability=0.3),
})
