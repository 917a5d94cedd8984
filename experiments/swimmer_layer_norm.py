"""Swimmer-v5 with LayerNorm in actor and critic: the lever against the critic's growth.

Eight seeds of ``swimmer_best.py`` at 64x64 and gamma 0.999 found the gait (two members
swam, up to 341 on Gymnasium) and lost it as the single critic's Q grew to 570-1,330 for
policies worth about nothing (experiments/README.md). LayerNorm between each hidden layer
and its activation, as in OpenAI Baselines' DDPG, bounds the hidden features whatever the
weights do, which is what keeps the critic's scale from running away in the studies of DDPG's
variance (Bjorck et al., 2022). Everything else is the 8-seed run's: same seeds, same
settings, so the two runs compare member by member.

    python -m ddpg_jax.run experiments/swimmer_layer_norm.py
    python -m ddpg_jax.evaluate runs/swimmer_layer_norm --policy best
"""

import dataclasses
import pathlib
import runpy

_base = runpy.run_path(str(pathlib.Path(__file__).with_name("swimmer_best.py")))["config"]

config = dataclasses.replace(_base, hidden_sizes=(64, 64), gamma=0.999, actor_lr=1e-3, layer_norm=True, eval_every=50_000)
seeds = 8
name = "swimmer_layer_norm"
