"""Everything pending on a GPU, most important first: named parts, each step under its own timeout.

Each step's output goes to ``$OUT/NAME.txt`` as it runs (``NAME-2.txt``, ... where a step of that name
already wrote one: nothing is overwritten), so a step cut short still leaves its rows; the last line of
each says how it ended. Training goes through ``experiments/run_all.py``, which skips finished runs,
resumes stopped ones (so the same command on a warm machine carries on where the last one stopped),
evaluates each on Gymnasium as soon as it is done, and bundles the finished ones into ``$OUT``.

    python3 benchmarks/gpu_session.py auto pbt_pairs          # these parts, in order
    python3 benchmarks/gpu_session.py --list                  # every part and what it measures
    python3 benchmarks/gpu_session.py --dry-run trainer       # the commands, without running them
    python3 benchmarks/gpu_session.py -- "python3 benchmarks/x.py ..."   # ad-hoc commands, one step each

``benchmarks/gpu_session.sh`` is the same with the wheels a GPU host without a package index needs
installed first (benchmarks/RESULTS.md, "Wheels").
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
QUIET = ("Failed to import warp", "Failed to import mujoco_warp")  # mujoco-mjx's import-time notes where warp-lang is absent


@dataclass(frozen=True)
class Step:
    """One command under a timeout; its output lands in ``$OUT/<name>.txt``."""

    name: str
    timeout_s: float
    command: str  # run by bash, from the repository's root
    env: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Together:
    """Steps run side by side (they share the card); the part goes on when all have ended."""

    steps: tuple


@dataclass(frozen=True)
class Settings:
    """What the command line sets for every part."""

    out: Path
    physics: str = "auto"  # the Swimmer's physics for training runs
    chain_s: float = 590.0  # the most a training step may take, evaluation and bundle included
    run_limit_s: float = 500.0  # each run's own --time-limit (it stops at a chunk boundary, resumable)


def _q(path) -> str:
    return shlex.quote(str(path))


def physics_auto(timeout_s: float) -> Step:
    """What physics="auto" picks on this card, and how long the choice (the kernel's probe) takes."""
    code = ("import time, envs; t = time.perf_counter(); e = envs.make('Swimmer-v5')[0]; "
            "print(envs.describe_physics(e), f'; built in {time.perf_counter() - t:.1f} s')")
    return Step("kernel_auto", timeout_s, f"{PY} -c {_q(code)}")


def experiments(name: str, runs: list[str], s: Settings, parallel: int, evaluate_best: bool = True, env=None) -> Step:
    """``runs`` (names in run_all.EXPERIMENTS) trained or resumed until the limit; the finished ones to ``$OUT/<name>.tar.gz``."""
    return Step(name, s.chain_s, " ".join([
        PY, "experiments/run_all.py", "--out", _q(Path("/tmp") / name), "--parallel", str(parallel),
        "--time-limit", f"{s.run_limit_s:g}", "--only", ",".join(runs), *(["--evaluate-best"] if evaluate_best else []),
        "--set", _q(f"physics={s.physics}"), "--bundle", _q(s.out / f"{name}.tar.gz")]), env or {})


def trainer(name: str, physics: str, populations: str, timeout_s: float, s: Settings) -> Step:
    return Step(name, timeout_s, f"{PY} benchmarks/gpu.py --part swimmer_vs_mountaincar --swimmer-physics {physics} "
                f"--populations {populations} --chunk-steps 500 --json {_q(s.out / (name + '.json'))}")


def pbt_overhead(population: int, total_steps: int, eval_every: int, repeats: int, timeout_s: float) -> Step:
    return Step(f"pbt_overhead_{population}", timeout_s, f"{PY} benchmarks/pbt_overhead.py --population {population} "
                f"--hidden 256,256 --total-steps {total_steps} --eval-every {eval_every} --repeats {repeats}")


def notebooks(s: Settings) -> Together:
    """Notebooks 02 and 03 at full size side by side, each executed in place and copied to $OUT with its outputs."""
    return Together(tuple(Step(f"notebook_{nb}", 560, f"{PY} notebooks/build.py --execute --only {nb}.ipynb "
                               f"&& cp notebooks/{nb}.ipynb {_q(s.out)}/", {"DDPG_JAX_NOTEBOOK_SIZE": "full"})
                          for nb in ("02_sweep_theta_sigma", "03_swimmer")))


def warp_part(s: Settings) -> list:
    """One piece of warp-lang's wheel (more than a call carries), carried in .warp_parts/; the wheel once all are here.

    Here: ``split -b 50M -d WHEEL .warp_parts/WHEEL.part`` (WHEEL: the file's own name, which pip needs); each call
    carries one piece into /tmp/warp_parts on the warm machine; once every piece (WARP_PARTS, default 3) is there,
    they are joined and installed into /tmp/site."""
    script = (
        "mkdir -p /tmp/warp_parts; [ -d .warp_parts ] && cp .warp_parts/*.part* /tmp/warp_parts/; ls -la /tmp/warp_parts; "
        "pieces=(/tmp/warp_parts/*.part*); if [ ${#pieces[@]} -ge ${WARP_PARTS:-3} ]; then "
        "wheel=/tmp/$(basename ${pieces[0]%.part*}); cat ${pieces[@]} > $wheel && "
        f"{PY} -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site $wheel && "
        f"{PY} -c 'import warp; print(\"warp\", warp.__version__)'; fi")
    return [Step("warp_part", 120, script)]


def parts(s: Settings) -> dict[str, tuple[str, list]]:
    """Every part: name -> (what it measures, its steps). The first ones are what is pending, in the order to run them."""
    kernel_grid = (f"{PY} benchmarks/swimmer_kernel.py --parts parity,grid --json {_q(s.out / 'swimmer_kernel.json')} "
                   "--steps 500 --variants 128x4,32x1,64x2 --batches 1,256,4096,16384")
    swimmer_pairs = ["pbt_swimmer_best_0", "swimmer_best_16_0", "pbt_swimmer_best_1000", "swimmer_best_16_1000"]
    pbt_swimmer = [f"pbt_swimmer_{arm}_{seed}" for seed in (0, 100, 200) for arm in ("grid", "pbt")]
    figures = ["fig10_swimmer_theta_sigma", "fig11_swimmer", "fig12_relu", "fig12_leaky"]
    return {
        "auto": ("what physics='auto' picks on this card (under a minute)", [physics_auto(45)]),
        "pbt_pairs": ("#39: PBT from swimmer_best's recipe against its no-PBT twin at two base seeds, 16 members each",
                      [experiments("pairs", swimmer_pairs, s, parallel=4)]),
        "trainer": ("the trainer on the Swimmer (the kernel) beside MountainCar at populations 1, 1024 and 4096",
                    [trainer("trainer", "kernel", "1,1024,4096", 420, s)]),
        "pbt": ("what PBT costs: agent-steps/s with PBT every chunk against the same population without it",
                [pbt_overhead(1024, 6000, 1000, 1, 280), pbt_overhead(16, 20_000, 2000, 3, 120)]),
        "kernel": ("the one-kernel step: compile time beside the XLA program, parity with C MuJoCo, envs per program",
                   [Step("kernel_compile", 120, f"{PY} benchmarks/swimmer_kernel.py --parts compile --compile kernel,xla "
                         f"--json {_q(s.out / 'kernel_compile.json')}"),
                    Step("kernel_grid", 150, kernel_grid)]),
        "physics": ("the Swimmer's physics alone at batches 1 and 4096, Gymnasium beside it",
                    [Step("physics", 120, f"{PY} benchmarks/swimmer_physics.py --batches 1,4096 --unroll kernel --steps 1000 "
                          "--mjx-batches= --gymnasium-steps 20000"),
                     Step("kernels", 90, f"{PY} benchmarks/op_profile.py --program physics --physics kernel --population 1 "
                          "--steps 200 --executions 2")]),
        "profile_trainer": ("the trainer at population 1, MountainCar beside the Swimmer: every kernel of an iteration",
                            [Step(f"profile_trainer_{tag}", 90, f"{PY} benchmarks/op_profile.py --program trainer --env {env} "
                                  f"--population 1 --steps 500 --executions 3 --top 80 --json {_q(s.out / f'profile_trainer_{tag}.json')}")
                             for tag, env in (("mountaincar", "MountainCarContinuous-v0"), ("swimmer", "Swimmer-v5"))]),
        "profile": ("the update at populations 1 and 1024: where its time goes",
                    [Step(f"profile_update_{p}", 60, f"{PY} benchmarks/op_profile.py --program update --population {p} "
                          f"--steps {200 if p == 1 else 100} --executions 2") for p in (1, 1024)]),
        "rejax": ("ours and rejax's TD3 at the same 256x256 networks (carry .whl_rejax)",
                  [Step("ours_mountaincar", 120, f"{PY} benchmarks/gpu.py --part mountaincar --populations 1,1024 --chunk-steps 500"),
                   Step("rejax", 150, f"{PY} benchmarks/gpu.py --part rejax --populations 1,1024 --chunk-steps 500 --rejax-hidden 256")]),
        "td3": ("our TD3 and rejax's TD3 as published, same networks (carry .whl_rejax)",
                [Step("td3", 300, f"{PY} benchmarks/gpu.py --part td3 --populations 1,1024 --chunk-steps 500 --rejax-hidden 256")]),
        "pbt_swimmer": ("Fig. 10's grid against PBT on the Swimmer, 3 base seeds a side",
                        [experiments("pbt_swimmer", pbt_swimmer, s, parallel=6, evaluate_best=False)]),
        "notebooks": ("notebooks 02 and 03 at full size, executed and copied to $OUT (carry .whl_nb)", [notebooks(s)]),
        "report": ("the report's Swimmer figures (Fig. 10-12) at full size, evaluated on Gymnasium",
                   [experiments("report", figures, s, parallel=4, evaluate_best=False)]),
        "warp_part": ("one piece of warp-lang's wheel (three calls, then warp_physics and warp_trainer)", warp_part(s)),
        "warp_physics": ("MuJoCo Warp beside the kernel and the XLA closed form, physics alone",
                         [Step("warp_physics", 300, f"{PY} benchmarks/swimmer_physics.py --batches 1,4096 --unroll kernel,false "
                               "--mjx-batches= --warp-batches 1,256,4096,16384 --steps 200 --warp-steps 200 --gymnasium-steps 20000")]),
        "warp_trainer": ("the trainer on MuJoCo Warp and on the XLA closed form beside MountainCar",
                         [trainer("warp_trainer", "mjx_warp", "1,1024", 240, s),
                          trainer("closed_form_trainer", "closed_form", "1,1024", 240, s)]),
    }


def log_path(out: Path, name: str) -> Path:
    """``out/name.txt``, or ``name-2.txt``, ``name-3.txt``, ... : never a file a step already wrote."""
    path, n = out / f"{name}.txt", 2
    while path.exists():
        path, n = out / f"{name}-{n}.txt", n + 1
    return path


_LOG_NAMES = threading.Lock()  # two steps of one name side by side still get two files


def _stop_group(pid: int) -> None:
    try:
        os.killpg(pid, signal.SIGKILL)
    except ProcessLookupError:  # it ended as the timeout came
        pass


def run_step(step: Step, out: Path) -> int:
    """Run one step to its end or its timeout; its output to the terminal and to its own log. Returns its exit status
    (124 past the timeout, as ``timeout(1)``)."""
    with _LOG_NAMES:
        path = log_path(out, step.name)
        path.touch()
    print(f"+ [{path.stem}, {step.timeout_s:g}s] {step.command}", flush=True)
    start = time.monotonic()
    env = {**os.environ, "PYTHONUNBUFFERED": "1", **step.env}
    with open(path, "a") as log:
        proc = subprocess.Popen(["bash", "-c", step.command], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, start_new_session=True)
        timer = threading.Timer(step.timeout_s, _stop_group, (proc.pid,))
        timer.start()
        for line in proc.stdout:
            if not line.startswith(QUIET):
                sys.stdout.write(line)
                log.write(line)
                log.flush()
        code = proc.wait()
        timed_out = not timer.is_alive() and code < 0
        timer.cancel()
        code = 124 if timed_out else code
        end = f"# [{path.stem}] exit {code}{' (timed out)' if timed_out else ''} after {time.monotonic() - start:.0f} s\n"
        log.write(end)
    sys.stdout.write(end)
    sys.stdout.flush()
    return code


def each_step(steps: list):
    """The steps of a part one by one, those side by side included."""
    for step in steps:
        yield from step.steps if isinstance(step, Together) else [step]


def run_part(steps: list, out: Path) -> list[int]:
    codes = []
    for step in steps:
        if isinstance(step, Together):
            with ThreadPoolExecutor(len(step.steps)) as pool:
                codes += list(pool.map(lambda st: run_step(st, out), step.steps))
        else:
            codes.append(run_step(step, out))
    return codes


def record_device(out: Path) -> None:
    """The card, its driver and the versions in play (benchmarks/_common.py's, as every benchmark prints them), to
    ``$OUT/device.txt`` (appended)."""
    lines = []
    if shutil.which("nvidia-smi"):
        smi = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total,driver_version,clocks.sm,utilization.gpu",
                              "--format=csv,noheader"], capture_output=True, text=True)
        lines.append(smi.stdout.strip())
    code = ("import jax, _common; d = jax.devices()[0]; "
            "print(_common.describe_device(), _common.versions(), 'compute capability', getattr(d, 'compute_capability', '-'))")
    versions = subprocess.run([PY, "-c", code], capture_output=True, text=True, cwd=ROOT / "benchmarks")
    lines.append(versions.stdout.strip() or f"versions unknown: {versions.stderr.strip()[-300:]}")
    text = "\n".join(line for line in lines if line)
    print(text, flush=True)
    with open(out / "device.txt", "a") as f:
        f.write(text + "\n")


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    adhoc = argv[argv.index("--") + 1:] if "--" in argv else None
    argv = argv[:argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("parts", nargs="*", help="parts to run, in this order (default: every part; --list names them)")
    parser.add_argument("--out", type=Path, default=Path(os.environ.get("OUT") or "/tmp/out"), help="logs and results (default $OUT)")
    parser.add_argument("--physics", default=os.environ.get("PHYSICS", "auto"), help="the Swimmer's physics for training runs")
    parser.add_argument("--chain-s", type=float, default=float(os.environ.get("CHAIN_S", 590)),
                        help="the most a training step may take, evaluation and bundle included (default 590)")
    parser.add_argument("--run-limit-s", type=float, default=float(os.environ.get("RUN_LIMIT_S", 500)),
                        help="each training run's --time-limit: it stops at a chunk boundary, and the next call resumes it")
    parser.add_argument("--timeout-s", type=float, default=590, help="each ad-hoc command's timeout (after --)")
    parser.add_argument("--list", action="store_true", help="name every part and what it measures, and stop")
    parser.add_argument("--dry-run", action="store_true", help="print each step's command and stop")
    args = parser.parse_args(argv)
    settings = Settings(args.out, args.physics, args.chain_s, args.run_limit_s)
    every = parts(settings)
    if args.list:
        for name, (what, _) in every.items():
            print(f"{name:14} {what}")
        return 0
    unknown = [p for p in args.parts if p not in every]
    if unknown:  # before anything runs: a typo must not cost a machine's time
        parser.error(f"unknown part {unknown[0]!r}; the parts are: {', '.join(every)}")
    if adhoc is not None:
        plan = [("adhoc", [Step(f"cmd{i}", args.timeout_s, cmd) for i, cmd in enumerate(adhoc, 1)])]
    else:
        plan = [(p, every[p][1]) for p in (args.parts or every)]
    if args.dry_run:
        for name, steps in plan:
            for step in each_step(steps):
                print(f"{name}: [{step.name}, {step.timeout_s:g}s] {step.command}")
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    record_device(args.out)
    codes = [code for _, steps in plan for code in run_part(steps, args.out)]
    return 0 if all(c == 0 for c in codes) else 1


if __name__ == "__main__":
    sys.exit(main())
