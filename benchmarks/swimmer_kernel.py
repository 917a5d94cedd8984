"""The Swimmer's one-kernel step (``envs.planar_chain.step_kernel``): its grid, compile and parity.

Three tables, in this order (the most important first, so a run cut short still says it):

1. **parity**: 1,000 env steps of C MuJoCo's own trajectory (float64, uniform random
   actions in [-1, 1] scaled by ``--action-scale`` so that the joint limits engage), each
   started from C MuJoCo's state and stepped once by the kernel and by the XLA closed form,
   both in float32 on the default device, side by side. The error is the max-abs difference
   from C MuJoCo's next (qpos, qvel), per env step; the table gives its median, 90th
   percentile and max for each program.
2. **grid**: the vectorised env step (``frame_skip`` mj_steps, the physics alone) in a
   jitted ``lax.scan`` at each batch, for each ``--variants`` (envs per program x warps),
   with the XLA closed form beside it (``--xla``). Median of 3 timed scans after a
   compiling warm-up.
3. **compile**: the seconds ``jit(...).lower(...).compile()`` takes for one env step of each
   ``--compile`` program: the kernel as it runs (loops over the frame skip and RK4 stages),
   the XLA program, and the kernel as straight-line code (16 copies of the dynamics, which
   Triton compiled for minutes on an H100: last, so that a timeout cuts only it).

    python benchmarks/swimmer_kernel.py                                     # a GPU
    python benchmarks/swimmer_kernel.py --batches 1,64 --variants 32x1 --steps 5 --xla-steps 5   # a CPU (interpreter)
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import header, print_table  # noqa: E402

from envs import planar_chain  # noqa: E402
from envs.swimmer import DEFAULT_XML  # noqa: E402

FRAME_SKIP = 4
INTERPRET = jax.default_backend() != "gpu"  # off a GPU the kernel runs in Pallas' interpreter (slow: a smoke test)


def c_mujoco_trajectory(steps: int, action_scale: float, seed: int = 0):
    """(qpos, qvel, action, next qpos, next qvel) of C MuJoCo's Swimmer, float64, one env step apart."""
    import mujoco

    model = mujoco.MjModel.from_xml_path(DEFAULT_XML)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    data.qpos[:] = rng.uniform(-0.1, 0.1, model.nq)
    data.qvel[:] = rng.uniform(-0.1, 0.1, model.nv)
    mujoco.mj_forward(model, data)
    rows = {k: [] for k in ("qpos", "qvel", "action", "qpos_next", "qvel_next")}
    for _ in range(steps):
        action = np.clip(rng.uniform(-1, 1, model.nu) * action_scale, -1, 1)
        rows["qpos"].append(data.qpos.copy())
        rows["qvel"].append(data.qvel.copy())
        rows["action"].append(action)
        data.ctrl[:] = action
        for _ in range(FRAME_SKIP):
            mujoco.mj_step(model, data)
        rows["qpos_next"].append(data.qpos.copy())
        rows["qvel_next"].append(data.qvel.copy())
    limited = int(np.sum(np.any(np.abs(np.asarray(rows["qpos"])[:, 3:]) > np.deg2rad(100.0) - 1e-9, axis=1)))
    return {k: np.asarray(v) for k, v in rows.items()}, limited


def parity_rows(chain, steps: int, action_scale: float):
    traj, limited = c_mujoco_trajectory(steps, action_scale)
    inputs = [jnp.asarray(traj[k], jnp.float32) for k in ("qpos", "qvel", "action")]
    programs = {
        "kernel": jax.jit(lambda q, v, u: planar_chain.step_kernel(chain, q, v, u, FRAME_SKIP, interpret=INTERPRET)),
        "XLA closed form (loops)": jax.jit(lambda q, v, u: planar_chain.step(chain, q, v, u, FRAME_SKIP, unroll=False)),
    }
    reference = np.concatenate([traj["qpos_next"], traj["qvel_next"]], axis=1)
    rows = []
    for name, program in programs.items():
        q, v = jax.block_until_ready(program(*inputs))
        got = np.concatenate([np.asarray(q, np.float64), np.asarray(v, np.float64)], axis=1)
        assert np.all(np.isfinite(got)), f"{name}: non-finite output"
        err = np.max(np.abs(got - reference), axis=1)
        rows.append({"program (float32)": name, "env steps": steps, "limit active (steps)": limited,
                     "median max-abs error": float(np.median(err)), "p90": float(np.percentile(err, 90)),
                     "max": float(err.max())})
        print(f"# parity {rows[-1]}", flush=True)
    return rows


def scan_program(step_fn, steps: int):
    def run(qpos, qvel, ctrl):
        def body(carry, u):
            q, v = step_fn(*carry, u)
            return (q, v), ()

        (q, v), _ = jax.lax.scan(body, (qpos, qvel), ctrl)
        return q, v

    return jax.jit(run)


def time_program(program, args, repeats: int = 3) -> tuple[float, float]:
    """(median seconds of one call, seconds of the first, compiling call)."""
    t = time.perf_counter()
    jax.block_until_ready(program(*args))
    first = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(program(*args))
        times.append(time.perf_counter() - t)
    return statistics.median(times), first


def grid_rows(chain, batches, variants, steps: int, xla: list[str], xla_steps: int, rows: list, on_row=lambda: None):
    """One row per (variant, batch) appended to ``rows``, variants in the order given (the most wanted first)."""
    rng = np.random.default_rng(1)
    inputs = {}
    for batch in batches:
        qpos = jnp.asarray(rng.uniform(-0.1, 0.1, (batch, 5)), jnp.float32)
        qvel = jnp.asarray(rng.uniform(-0.1, 0.1, (batch, 5)), jnp.float32)
        inputs[batch] = (qpos, qvel, jnp.asarray(rng.uniform(-1, 1, (max(steps, xla_steps), batch, 2)), jnp.float32))
    programs = [(f"kernel block {b}, {w} warps", steps, lambda q, v, u, b=b, w=w: planar_chain.step_kernel(
        chain, q, v, u, FRAME_SKIP, block=b, num_warps=w, interpret=INTERPRET)) for b, w in variants]
    programs += [(f"XLA closed form, unroll={x}", xla_steps, lambda q, v, u, unroll=(x == "true"): planar_chain.step(
        chain, q, v, u, FRAME_SKIP, unroll=unroll)) for x in xla]
    for name, n, fn in programs:
        for batch in batches:
            qpos, qvel, ctrl = inputs[batch]
            try:
                seconds, first = time_program(scan_program(fn, n), (qpos, qvel, ctrl[:n]))
            except Exception as error:  # one failed variant must not cost the others
                print(f"# grid {name} batch {batch}: FAILED {type(error).__name__}: {str(error)[:300]}", flush=True)
                continue
            us = 1e6 * seconds / n
            rows.append({"program": name, "batch": batch, "us per vectorised step": us,
                         "env-steps/s": batch / (us * 1e-6), "first call s": first})
            print(f"# grid {rows[-1]}", flush=True)
            on_row()
    return rows


COMPILED = {  # --compile's names: the programs whose compile is timed, one env step each
    "kernel": ("kernel (loops)", lambda chain, q, v, u: planar_chain.step_kernel(chain, q, v, u, FRAME_SKIP, interpret=INTERPRET)),
    "kernel_straight": ("kernel (straight line)",
                        lambda chain, q, v, u: planar_chain.step_kernel(chain, q, v, u, FRAME_SKIP, unroll=True,
                                                                                             interpret=INTERPRET)),
    "xla": ("XLA closed form (loops)", lambda chain, q, v, u: planar_chain.step(chain, q, v, u, FRAME_SKIP, unroll=False)),
}


def compile_rows(chain, batch: int, names):
    args = [jnp.zeros((batch, 5), jnp.float32) + 0.01, jnp.zeros((batch, 5), jnp.float32), jnp.zeros((batch, 2), jnp.float32)]
    rows = []
    for name in names:
        name, program = COMPILED[name]
        fn = functools.partial(program, chain)
        t = time.perf_counter()
        lowered = jax.jit(fn).lower(*args)
        lower_s = time.perf_counter() - t
        t = time.perf_counter()
        lowered.compile()
        rows.append({"program": name, "batch": batch, "trace + lower s": lower_s, "compile s": time.perf_counter() - t})
        print(f"# compile {rows[-1]}", flush=True)
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batches", default="1,256,4096,16384")
    parser.add_argument("--variants", default="128x4,32x1,64x2,256x8,128x2,128x1,64x1,256x4",
                        help="kernel variants, BLOCKxWARPS (envs per program x warps), the most wanted first")
    parser.add_argument("--steps", type=int, default=1000, help="vectorised env steps per timed scan")
    parser.add_argument("--xla", default="false", help="XLA closed-form rows beside the kernel: unroll values, '' for none")
    parser.add_argument("--xla-steps", type=int, default=50, help="steps per timed scan of the XLA rows (slow on a GPU)")
    parser.add_argument("--parity-steps", type=int, default=1000)
    parser.add_argument("--action-scale", type=float, default=1.0)
    parser.add_argument("--parts", default="parity,compile,grid")
    parser.add_argument("--compile", default="kernel,xla,kernel_straight",
                        help=f"the compile part's programs, in order: {', '.join(COMPILED)}")
    parser.add_argument("--json", help="also write the tables to this file")
    args = parser.parse_args(argv)
    header("Swimmer one-kernel step")
    import mujoco

    chain = planar_chain.chain_from_model(mujoco.MjModel.from_xml_path(DEFAULT_XML))
    tables = {}

    def save():
        if args.json:
            Path(args.json).write_text(json.dumps(tables, indent=1))

    for part in args.parts.split(","):
        if part == "parity":
            tables[part] = parity_rows(chain, args.parity_steps, args.action_scale)
        elif part == "compile":
            tables[part] = compile_rows(chain, 4096, [n for n in args.compile.split(",") if n])
        elif part == "grid":
            tables[part] = []
            variants = [tuple(int(x) for x in v.split("x")) for v in args.variants.split(",") if v]
            grid_rows(chain, [int(b) for b in args.batches.split(",")], variants, args.steps,
                      [u for u in args.xla.split(",") if u], args.xla_steps, tables[part], on_row=save)
        save()
    for part, rows in tables.items():
        print(f"\n## {part}")
        print_table(rows)


if __name__ == "__main__":
    main()
