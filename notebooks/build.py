"""Write the notebooks from the cell sources below, so they are reviewed as code.

    python notebooks/build.py            # writes notebooks/*.ipynb whose cells changed (unchanged cells keep their outputs)
    python notebooks/build.py --execute  # also runs them (SIZE from DDPG_JAX_NOTEBOOK_SIZE)

Each notebook has one size knob, ``SIZE``: ``"tiny"`` (CI, a CPU, a few minutes for all
three) or ``"full"`` (a real GPU run); notebook 02 also takes ``"medium"`` (its full grid
at 64x64 networks and 4 seeds, for a CPU). The environment variable DDPG_JAX_NOTEBOOK_SIZE
overrides it, which is how the test suite runs them tiny.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).parent

INSTALL = '''\
# Install: where ddpg_jax is missing, pip installs it and keeps the runtime's GPU jax: the clone
# this notebook sits in, or else DDPG_JAX_REPOSITORY (any pip location, e.g. git+https://...).
import importlib.util, os, pathlib, subprocess, sys
if importlib.util.find_spec("ddpg_jax") is None:
    here = pathlib.Path.cwd()
    clone = next((p for p in (here, *here.parents) if (p / "ddpg_jax" / "__init__.py").is_file()), None)
    source = str(clone) if clone else os.environ.get("DDPG_JAX_REPOSITORY")
    if not source:
        raise SystemExit("ddpg_jax is not installed and this notebook is not in a clone of it: set "
                         "os.environ['DDPG_JAX_REPOSITORY'] = 'git+https://<host>/<owner>/ddpg-jax' and run this cell again")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", source], check=True)

import jax
backend = jax.default_backend()
print(f"jax {jax.__version__} on {backend}: {[d.device_kind for d in jax.devices()]}")
if backend == "cpu":
    print("No GPU found: SIZE='full' will be slow. On Colab: Runtime > Change runtime type > GPU.")'''

SIZE_CELL = '''\
SIZE = "full"  # "tiny" for a quick CPU check, "full" for a real GPU run
SIZE = os.environ.get("DDPG_JAX_NOTEBOOK_SIZE", SIZE)
assert SIZE in ("tiny", "full"), SIZE'''

# Notebook 02's knob has a third value: "medium", the full grid at 64x64 networks and 4 seeds (80 agents x 50k steps,
# then 4 noises x 4 seeds: 4.8M agent-steps; on a 2-core CPU shared with two other jobs it had not finished in 75 minutes).
SIZE_CELL_MEDIUM = SIZE_CELL.replace(
    '"tiny" for a quick CPU check, "full" for a real GPU run', '"tiny": a quick CPU check; "medium": the grid on a CPU; "full": a GPU'
).replace('("tiny", "full")', '("tiny", "medium", "full")')


def quickstart():
    return [
        new_markdown_cell(
            "# ddpg-jax quickstart: a MountainCar population in one compile\n\n"
            "A population of DDPG agents with the report's Table I settings (OU mu 0.1, theta 0.25, "
            "sigma 0.3; gamma 0.99; tau 0.01; batch 128; replay 50000; Adam 1e-4 / 1e-3) trains on "
            "`MountainCarContinuous-v0` at once, in one compiled program; then the learning curves "
            "with 95% confidence intervals over seeds, and an episode of a trained car."
        ),
        new_code_cell(INSTALL),
        new_code_cell(SIZE_CELL),
        new_code_cell(
            '''\
from ddpg_jax import Config, make_population
from ddpg_jax.driver import run_population
from ddpg_jax import outputs

if SIZE == "full":
    config, seeds = Config(total_steps=50_000, eval_every=5_000), 32            # Table I networks, 256x256
else:
    config, seeds = Config(total_steps=3_000, eval_every=1_500, hidden_sizes=(32, 32), eval_episodes=1,
                           max_episode_steps=300, learning_starts=128), 2
population = make_population(config, seeds=seeds)
print(f"{population.size} members, {config.total_steps} steps each")

def progress(step, metrics):
    print(f"agent-steps {step:>10,}  eval return {metrics['eval/episode_return']:8.2f}  "
          f"{metrics['time/agent_steps_per_second']:10,.0f} agent-steps/s")

result = run_population(config, population, progress_fn=progress)'''
        ),
        new_code_cell(
            '''\
import tempfile
from IPython.display import Image, Markdown, display

run_dir = tempfile.mkdtemp(prefix="quickstart-")
summary, markdown = outputs.write_results(run_dir, result, population, "MountainCar, Table I", config.total_steps,
                                          outputs.solve_threshold(config.env))
display(Markdown(markdown))
display(Image(f"{run_dir}/learning_curves.png"))'''
        ),
        new_markdown_cell("## A trained car\n\nThe member with the best final evaluation drives one deterministic episode."),
        new_code_cell(
            '''\
import matplotlib.pyplot as plt
import numpy as np
from ddpg_jax import make_train
from ddpg_jax.render import mountain_car_frames, rollout

final = outputs.member_eval_curves(outputs.eval_table(result.evaluations, population)).iloc[:, -1]
best = int(final.idxmax())
actor = jax.tree.map(lambda x: x[best], result.params["actor"])
states, total = rollout(make_train(config), actor, steps=999)
frames = mountain_car_frames(states[:: max(1, len(states) // 8)][:8])
fig, axes = plt.subplots(1, len(frames), figsize=(2.2 * len(frames), 2))
for ax, frame in zip(np.atleast_1d(axes), frames):
    ax.imshow(frame); ax.axis("off")
fig.suptitle(f"member {best}: return {total:.1f} in {len(states) - 1} steps")
plt.show()'''
        ),
    ]


def sweep_theta_sigma():
    return [
        new_markdown_cell(
            "# Which OU theta and sigma? The report's Fig. 8 question, over a grid and many seeds\n\n"
            "The report tuned OU theta by hand (0.10 against 0.25) and kept mu 0.1, theta 0.25, sigma 0.3. "
            "Here a theta x sigma x seeds grid trains in one compile; the heatmaps show the final return "
            "and the fraction of seeds that solve MountainCar (deterministic return >= 90). Then OU "
            "against Gaussian, epsilon-random and pink noise."
        ),
        new_code_cell(INSTALL),
        new_code_cell(SIZE_CELL_MEDIUM),
        new_code_cell(
            '''\
import tempfile
from IPython.display import Image, Markdown, display
from ddpg_jax import Config, make_population, outputs
from ddpg_jax.driver import run_population

if SIZE == "full":
    config, seeds = Config(total_steps=50_000, eval_every=5_000), 16
    sweep = {"ou_theta": [0.05, 0.10, 0.15, 0.25, 0.5], "ou_max_sigma": [0.1, 0.3, 0.6, 0.9]}
elif SIZE == "medium":  # the same grid and steps with 64x64 networks and 4 seeds: a CPU's size
    config, seeds = Config(total_steps=50_000, eval_every=5_000, hidden_sizes=(64, 64)), 4
    sweep = {"ou_theta": [0.05, 0.10, 0.15, 0.25, 0.5], "ou_max_sigma": [0.1, 0.3, 0.6, 0.9]}
else:
    config, seeds = Config(total_steps=1_500, eval_every=1_500, hidden_sizes=(16, 16), eval_episodes=1,
                           max_episode_steps=200, batch_size=32, buffer_size=2_000, learning_starts=64), 2
    sweep = {"ou_theta": [0.1, 0.25], "ou_max_sigma": [0.3, 0.9]}
# A constant sigma, as in the report's Table I: min sigma is tied to max sigma.
grid = make_population(config, sweep, seeds=seeds, tied={"ou_min_sigma": "ou_max_sigma"})
print(f"{len(grid.combinations)} combinations x {seeds} seeds = {grid.size} agents in one compile")
result = run_population(config, grid)
run_dir = tempfile.mkdtemp(prefix="theta-sigma-")
summary, markdown = outputs.write_results(run_dir, result, grid, "OU theta x sigma", config.total_steps, 90.0)
display(Markdown(markdown))
display(Image(f"{run_dir}/heatmap.png"))'''
        ),
        new_code_cell(
            '''\
report = summary[(summary["ou_theta"] == 0.25) & (summary["ou_max_sigma"] == 0.3)]
best = summary.sort_values("final_eval_return", ascending=False).iloc[0]
print("the report's choice (theta 0.25, sigma 0.3):")
print(report[["final_eval_return", "ci95_low", "ci95_high", "solved_at_end_fraction"]].to_string(index=False))
print(f"the best cell: theta {best['ou_theta']}, sigma {best['ou_max_sigma']}: "
      f"{best['final_eval_return']:.1f} [{best['ci95_low']:.1f}, {best['ci95_high']:.1f}], "
      f"solved at the end {best['solved_at_end_fraction']:.0%}")'''
        ),
        new_markdown_cell("## OU against Gaussian, epsilon-random and pink noise\n\nThe noise process is static (it picks code), so each is its own compile; the seeds are the same."),
        new_code_cell(
            '''\
import pandas as pd
rows = []
for noise in ["ou", "gaussian", "epsilon", "coloured"]:
    cfg = config.replace(noise=noise, gaussian_sigma=0.3, colour_beta=1.0, epsilon=0.3)
    pop = make_population(cfg, seeds=seeds)
    res = run_population(cfg, pop)
    s = outputs.summarise(outputs.eval_table(res.evaluations, pop), outputs.loss_table(res.losses, pop), pop, 90.0)
    rows.append({"noise": "pink (beta=1)" if noise == "coloured" else noise, **s.iloc[0][
        ["final_eval_return", "ci95_low", "ci95_high", "solved_at_end_fraction"]].to_dict()})
display(pd.DataFrame(rows))'''
        ),
    ]


def swimmer():
    return [
        new_markdown_cell(
            "# The Swimmer: training, Gymnasium evaluation, and the gait\n\n"
            "Gymnasium's `Swimmer-v5` (same XML, RK4, fluid forces, joint limits, frame skip 4), stepped by "
            "`envs/planar_chain.py`: the chain's physics in closed form, within 1e-14 of C MuJoCo per step "
            "(`envs.make(\"Swimmer-v5\", physics=\"mjx\")` steps it on MuJoCo MJX instead). "
            "A population trains on the GPU; its actors are then evaluated in Gymnasium's own "
            "CPU `Swimmer-v5`, and one swims for the camera."
        ),
        new_code_cell(INSTALL),
        new_code_cell(SIZE_CELL),
        new_code_cell(
            '''\
from ddpg_jax.render import use_gl_backend
gl = use_gl_backend()  # before mujoco is imported
print("MuJoCo rendering through", gl or "nothing: no EGL or OSMesa here, the gait is drawn as a path")
import tempfile
from IPython.display import Image, Markdown, display
from ddpg_jax import Config, make_population, outputs
from ddpg_jax.driver import run_population

if SIZE == "full":
    # experiments/swimmer_best.py, shortened: 16 Swimmers per agent, 8 updates per step,
    # gamma 0.999, 64x64 networks with LayerNorm
    config, seeds = Config(env="Swimmer-v5", total_steps=300_000, num_envs=16, updates_per_step=8,
                           buffer_size=300_000, batch_size=256, learning_starts=10_000, random_steps=10_000,
                           noise="gaussian", gaussian_sigma=0.1, actor_lr=1e-3, critic_lr=1e-3, tau=5e-3,
                           gamma=0.999, hidden_sizes=(64, 64), layer_norm=True,
                           eval_every=50_000, eval_episodes=3), 8
else:
    config, seeds = Config(env="Swimmer-v5", total_steps=400, eval_every=200, hidden_sizes=(16, 16),
                           eval_episodes=1, max_episode_steps=100, batch_size=32, buffer_size=1_000,
                           learning_starts=64), 2
population = make_population(config, seeds=seeds)
result = run_population(config, population)
run_dir = tempfile.mkdtemp(prefix="swimmer-")
summary, markdown = outputs.write_results(run_dir, result, population, "Swimmer-v5", config.total_steps, None)
display(Markdown(markdown))
display(Image(f"{run_dir}/learning_curves.png"))'''
        ),
        new_code_cell(
            '''\
import numpy as np
from ddpg_jax.evaluate import gymnasium_returns
gym = gymnasium_returns(config, result.params["actor"], episodes=2 if SIZE == "tiny" else 10)
print("Gymnasium Swimmer-v5 mean return per member:", np.round(gym["return"].mean(axis=1), 1))'''
        ),
        new_code_cell(
            '''\
import matplotlib.pyplot as plt
from ddpg_jax import make_train
from ddpg_jax.render import rollout, swimmer_frames
best = int(np.argmax(gym["return"].mean(axis=1)))
trainer = make_train(config)
states, total = rollout(trainer, jax.tree.map(lambda x: x[best], result.params["actor"]), steps=1000)
frames = None
if gl:  # no headless OpenGL here: the body's x-y path instead
    try:
        frames = swimmer_frames(trainer.env, states[:: max(1, len(states) // 6)][:6])
    except Exception as e:
        print(f"MuJoCo rendering failed ({type(e).__name__}: {e}); plotting the path instead")
if frames:
    fig, axes = plt.subplots(1, len(frames), figsize=(2.5 * len(frames), 2))
    for ax, frame in zip(np.atleast_1d(axes), frames):
        ax.imshow(frame); ax.axis("off")
else:
    xy = np.array([np.asarray(s.data.qpos[:2]) for s in states])
    fig, ax = plt.subplots(figsize=(6, 2)); ax.plot(xy[:, 0], xy[:, 1]); ax.set_xlabel("x"); ax.set_ylabel("y")
fig.suptitle(f"member {best}: in-JAX return {total:.1f}")
plt.show()'''
        ),
    ]


NOTEBOOKS = {"01_quickstart.ipynb": quickstart, "02_sweep_theta_sigma.ipynb": sweep_theta_sigma, "03_swimmer.ipynb": swimmer}


def build(name: str):
    nb = new_notebook(cells=NOTEBOOKS[name]())
    for i, cell in enumerate(nb.cells):  # stable ids: rebuilding an unchanged notebook changes nothing
        cell.id = f"cell-{i}"
        if cell.cell_type == "code" and cell.source == INSTALL:
            # Its output (jax's version, the devices) does not depend on how it installs: a new
            # install line keeps the card a committed run printed.
            cell.metadata["tags"] = ["keeps-outputs"]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.metadata["accelerator"] = "GPU"
    return nb


def _same_sources(path: Path, nb) -> bool:
    if not path.is_file():
        return False
    return [c.source for c in nbformat.read(path, as_version=4).cells] == [c.source for c in nb.cells]


def _carry_outputs(path: Path, nb) -> None:
    """Into ``nb``, the committed run's outputs of every code cell whose source is unchanged, and
    of the cells tagged ``keeps-outputs`` (the install cell) whatever their source: rebuilding
    after an edit keeps the rest of a real run's outputs."""
    if not path.is_file():
        return
    old = nbformat.read(path, as_version=4).cells
    if len(old) != len(nb.cells):
        return  # cells added or removed: the old outputs no longer line up
    for before, cell in zip(old, nb.cells):
        if cell.cell_type == "code" and before.cell_type == "code" and (
                before.source == cell.source or "keeps-outputs" in cell.metadata.get("tags", [])):
            cell.outputs, cell.execution_count = before.outputs, before.execution_count
            if "execution" in before.metadata:  # when the run executed it
                cell.metadata["execution"] = before.metadata["execution"]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--execute", action="store_true")
    parser.add_argument("--only", help="one notebook name")
    args = parser.parse_args(argv)
    for name in NOTEBOOKS:
        if args.only and args.only != name:
            continue
        nb = build(name)
        if not args.execute and _same_sources(HERE / name, nb):
            continue  # keeps the outputs of the last real run
        if not args.execute:
            _carry_outputs(HERE / name, nb)
        if args.execute:
            from nbclient import NotebookClient

            NotebookClient(nb, timeout=3600, kernel_name="python3", resources={"metadata": {"path": str(HERE)}}).execute()
        nbformat.write(nb, HERE / name)
        print(f"wrote {HERE / name}", file=sys.stderr)


if __name__ == "__main__":
    main()
