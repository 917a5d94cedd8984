"""Run the report's experiments (and the best configs beyond it) in one command.

Every experiment is its own ``python -m ddpg_jax.run`` process, so runs whose arms
differ in a static field (noise process, activation) are separate compiles. Several run
at once on one accelerator (``--parallel``): each small population leaves the device
idle between its steps, so side-by-side processes fill it. Each process gets an equal
share of device memory. A run past ``--time-limit`` stops at its next chunk boundary
with a checkpoint (``ddpg_jax.run --time-limit``); running this script again with the
same ``--out`` skips finished runs and resumes the stopped ones.

Each run is evaluated on the Gymnasium reference (``python -m ddpg_jax.evaluate``, on the
CPU) as soon as it is done, while the others train; then the two-run comparisons (Fig. 7,
Fig. 12) are drawn.

    python experiments/run_all.py --out runs/report                       # everything
    python experiments/run_all.py --out runs/report --only table1_fig9,fig8_theta --parallel 2
    python experiments/run_all.py --out runs/report_small --seeds 4 --set hidden_sizes=64,64   # a labelled smaller size
    python experiments/run_all.py --out /tmp/pairs --only pbt_swimmer_best_0,swimmer_best_16_0 --parallel 2 \
        --time-limit 500 --evaluate-best --bundle out/pairs.tar.gz     # resumed by the same command, bundled as they finish

``--seeds`` and ``--set`` change every new run alike (each run's ``config.json`` records its
command), for a reduced-size report on a machine that cannot afford the full one.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository, for a run from anywhere
from ddpg_jax.run_files import GYMNASIUM_SUMMARY_FILE, actor_suffix, run_status  # noqa: E402  (light: no JAX in this process)

HERE = Path(__file__).parent
GRACE_S = 60.0  # past --time-limit, how long a run may take to finish its chunk before SIGINT

# name -> (config file, extra command-line arguments)
EXPERIMENTS: dict[str, tuple[str, list[str]]] = {
    "table1_fig9": ("table1_fig9.py", []),
    "fig7_ou": ("fig7_exploration.py", []),
    "fig7_epsilon": ("fig7_exploration.py", ["--set", "noise=epsilon"]),
    "fig8_theta": ("fig8_theta.py", []),
    "fig10_swimmer_theta_sigma": ("fig10_swimmer_theta_sigma.py", []),
    "fig11_swimmer": ("fig11_swimmer.py", []),
    "fig12_relu": ("fig12_activation.py", []),
    "fig12_leaky": ("fig12_activation.py", ["--set", "activation=leaky_relu"]),
    "mountain_car_noise_sweep": ("mountain_car_noise_sweep.py", []),
    "mountain_car_best": ("mountain_car_best.py", []),
    # Swimmer's 500k-transition buffers make a checkpoint large: one every 2 chunks (100k steps)
    "swimmer_best": ("swimmer_best.py", ["--checkpoint-every", "2"]),
    "swimmer_sweep": ("swimmer_sweep.py", ["--checkpoint-every", "2"]),
    "swimmer_sweep_no_layer_norm": ("swimmer_sweep.py", ["--set", "layer_norm=false", "--checkpoint-every", "2"]),
    # PBT from swimmer_best's recipe and its no-PBT twin (the same 16 seeds), at two base seeds
    **{f"{arm}_{base}": (file, [*extra, "--base-seed", str(base), "--checkpoint-every", "2"])
       for base in (0, 1000) for arm, file, extra in [("pbt_swimmer_best", "pbt_swimmer_best.py", []),
                                                       ("swimmer_best_16", "swimmer_best.py", ["--seeds", "16"])]},
    "swimmer_best_32": ("swimmer_best.py", ["--seeds", "32", "--checkpoint-every", "2"]),
    # Fig. 10's theta x sigma grid against PBT on the Swimmer, at three base seeds
    **{f"pbt_swimmer_{arm}_{base}": (file, [*extra, "--base-seed", str(base)])
       for base in (0, 100, 200) for arm, file, extra in [("grid", "fig10_swimmer_theta_sigma.py", ["--seeds", "3"]),
                                                          ("pbt", "pbt_swimmer.py", [])]},
}

# figure name -> (runs, labels, title)
COMPARISONS = {
    "fig7": (["fig7_ou", "fig7_epsilon"], "OU,epsilon-random", "MountainCar: OU vs epsilon-random exploration"),
    "fig12": (["fig12_relu", "fig12_leaky"], "ReLU,LeakyReLU", "Swimmer: ReLU vs LeakyReLU"),
}


def status(run_dir: Path) -> str:
    """'done', 'interrupted' (a checkpoint to resume from) or 'new': :func:`ddpg_jax.run_files.run_status`."""
    return run_status(run_dir)


def training_time(run_dir: Path) -> tuple[float, int, int] | None:
    """A finished run's training seconds, agent-steps and calls, summed over every call (resumes included)."""
    path = run_dir / "timings.json"
    if not path.is_file():
        return None
    timings = json.loads(path.read_text())
    run = timings.get("run", {**timings, "calls": 1})  # a run directory written before runs kept every call's timings
    return float(run["chunks"]), int(run["agent_steps_trained"]), int(run["calls"])


def timing_table(names: list[str], out: Path, codes: dict[str, int]) -> str:
    """Each experiment's status and training time (device work, compiles included: timings.json's ``run.chunks``), and the total."""
    lines = ["", "| experiment | status | exit | training time | agent-steps | calls |", "| --- | --- | --- | --- | --- | --- |"]
    total = 0.0
    for name in names:
        timed = training_time(out / name) if status(out / name) == "done" else None
        cells = [f"{timed[0]:,.0f} s", f"{timed[1]:,}", str(timed[2])] if timed else ["-", "-", "-"]
        total += timed[0] if timed else 0.0
        lines.append(f"| {name} | {status(out / name)} | {codes.get(name, '-')} | " + " | ".join(cells) + " |")
    lines.append(f"| total | | | {total:,.0f} s | | |")
    return "\n".join(lines)


def command(name: str, out: Path, time_limit: float | None = None, overrides: tuple[str, ...] = ()) -> list[str]:
    """The ``ddpg_jax.run`` command line of one experiment: a new run, or the resumption of a stopped one.

    ``overrides`` (command-line arguments such as ``--seeds 4``) go to new runs only: a
    resumed run continues with the settings it was started with."""
    file, extra = EXPERIMENTS[name]
    run_dir = out / name
    limit = [] if time_limit is None else ["--time-limit", f"{time_limit:g}"]
    if status(run_dir) == "interrupted":  # a resumed run keeps its checkpoint cadence, not its overrides
        cadence = extra[extra.index("--checkpoint-every"):][:2] if "--checkpoint-every" in extra else []
        return [sys.executable, "-m", "ddpg_jax.run", "--resume", str(run_dir), "--quiet", *cadence, *limit]
    return [sys.executable, "-m", "ddpg_jax.run", str(HERE / file), "--out", str(run_dir), "--quiet", *extra, *overrides, *limit]


def run_experiments(names: list[str], out: Path, parallel: int, time_limit: float | None,
                    on_done: Callable[[str], None] = lambda name: None, overrides: tuple[str, ...] = ()) -> dict[str, int]:
    """Run ``names`` at most ``parallel`` at a time; returns each one's exit status.

    ``on_done(name)`` is called as soon as a run has finished its results, while the others
    still train (the Gymnasium evaluation starts there, so a later time limit cannot cost it).
    """
    env = dict(os.environ)
    env.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", f"{0.9 / parallel:.3f}")
    pending, running, codes, interrupted = list(names), {}, {}, set()
    while pending or running:
        while pending and len(running) < parallel:
            name = pending.pop(0)
            log = open(out / f"{name}.log", "a")
            proc = subprocess.Popen(command(name, out, time_limit, overrides), stdout=log, stderr=subprocess.STDOUT, env=env)
            running[name] = (proc, time.monotonic(), log)
            print(f"[start] {name}", flush=True)
        time.sleep(1.0)
        for name, (proc, start, log) in list(running.items()):
            elapsed = time.monotonic() - start
            if proc.poll() is None:
                # The run stops itself at the first chunk boundary past its --time-limit, with a
                # checkpoint; one whose chunk overruns by GRACE_S is stopped at its last checkpoint.
                if time_limit and elapsed > time_limit + GRACE_S and name not in interrupted:
                    proc.send_signal(signal.SIGINT)
                    interrupted.add(name)
                continue
            log.close()
            codes[name] = proc.returncode
            print(f"[exit {proc.returncode}] {name} after {elapsed:.0f} s", flush=True)
            del running[name]
            if status(out / name) == "done":
                on_done(name)
    return codes


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, type=Path, help="one run directory per experiment goes here")
    parser.add_argument("--only", help=f"comma-separated subset of: {','.join(EXPERIMENTS)}")
    parser.add_argument("--parallel", type=int, default=1, help="experiments at once on the device (default 1)")
    parser.add_argument("--time-limit", type=float, help="seconds per run before it stops at a chunk boundary (resumable)")
    parser.add_argument("--episodes", type=int, default=10, help="Gymnasium evaluation episodes per member")
    parser.add_argument("--seeds", type=int, help="seeds per combination for every new run (default: each config's own)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="a config override for every new run (repeatable), as ddpg_jax.run --set")
    parser.add_argument("--evaluate-best", action="store_true",
                        help="also evaluate each member's best-evaluation actor on Gymnasium (ddpg_jax.evaluate --actor best)")
    parser.add_argument("--bundle", type=Path, metavar="FILE.tar.gz",
                        help="at the end, every finished run's directory without its checkpoint and params, in one file")
    args = parser.parse_args(argv)
    names = args.only.split(",") if args.only else list(EXPERIMENTS)
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown or args.parallel < 1:
        parser.error(f"unknown experiment {unknown[0]!r}" if unknown else "--parallel must be >= 1")
    args.out.mkdir(parents=True, exist_ok=True)

    evaluations = []  # on the CPU (Gymnasium), each as soon as its run is done

    def evaluate(name: str) -> None:
        actors = ["final", "best"] if args.evaluate_best else ["final"]
        todo = [a for a in actors if not (args.out / name / GYMNASIUM_SUMMARY_FILE.format(suffix=actor_suffix(a))).is_file()]
        if todo:
            log = open(args.out / f"{name}.eval.log", "w")
            cmds = [[sys.executable, "-m", "ddpg_jax.evaluate", str(args.out / name), "--episodes", str(args.episodes),
                     "--actor", actor] for actor in todo]
            script = " && ".join(" ".join(map(shlex.quote, cmd)) for cmd in cmds)  # one after the other, beside the training
            evaluations.append((subprocess.Popen(["bash", "-c", script], stdout=log, stderr=subprocess.STDOUT), log))

    for name in names:
        if status(args.out / name) == "done":
            evaluate(name)
    todo = [n for n in names if status(args.out / n) != "done"]
    overrides = (*(["--seeds", str(args.seeds)] if args.seeds else []), *[a for kv in args.set for a in ("--set", kv)])
    codes = run_experiments(todo, args.out, args.parallel, args.time_limit, on_done=evaluate, overrides=tuple(overrides))
    for proc, log in evaluations:
        proc.wait()
        log.close()
    for figure, (runs, labels, title) in COMPARISONS.items():
        if all(status(args.out / r) == "done" for r in runs):
            subprocess.run([sys.executable, str(HERE / "compare.py"), *[str(args.out / r) for r in runs],
                            "--labels", labels, "--title", title, "--out", str(args.out / f"{figure}.png")])
    print(timing_table(names, args.out, codes))
    if args.bundle is not None:
        finished = [n for n in names if status(args.out / n) == "done"]
        print(f"bundled {len(finished)} finished runs into {bundle(args.out, finished, args.bundle)}")
    return 0 if all(status(args.out / n) == "done" for n in names) else 1


def bundle(out: Path, names: list[str], path: Path) -> Path:
    """``names``' run directories under ``out``, without their checkpoints and parameters, as one ``.tar.gz``
    (written whole or not at all): what a machine that is given back can hand over."""
    import tarfile

    def light(info: tarfile.TarInfo):
        parts = Path(info.name).parts
        return None if "checkpoint.npz" in parts or (len(parts) > 1 and parts[1] == "params") else info

    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.partial")
    with tarfile.open(partial, "w:gz") as tar:
        for name in names:
            tar.add(out / name, arcname=name, filter=light)
    partial.replace(path)
    return path


if __name__ == "__main__":
    sys.exit(main())
