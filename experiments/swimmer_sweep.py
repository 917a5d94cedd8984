"""Around swimmer_best.py: the discount against the actor's learning rate, 8 seeds each.

The literature puts Swimmer's discount at 0.9999 (rl-baselines3-zoo's TD3), DDPG's
references at 0.99 (Spinning Up, Tianshou); swimmer_best.py uses 0.999. This sweeps
gamma (0.99, 0.999, 0.9999) x actor lr (3e-4, 1e-3) over 8 seeds, 48 agents in one
compile, with swimmer_best.py's LayerNorm networks; ``--set layer_norm=false`` is the
ablation (``run_all.py`` runs both arms: ``swimmer_sweep`` and ``swimmer_sweep_no_layer_norm``).
GPU work: 48 agents x 1M steps is about 14 hours on a 2-core CPU.

    python -m ddpg_jax.run experiments/swimmer_sweep.py
"""

import pathlib
import runpy

config = runpy.run_path(str(pathlib.Path(__file__).with_name("swimmer_best.py")))["config"]
sweep = {"gamma": [0.99, 0.999, 0.9999], "actor_lr": [3e-4, 1e-3]}
seeds = 8
name = "swimmer_sweep"
