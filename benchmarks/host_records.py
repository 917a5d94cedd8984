"""What a chunk's records cost the host: ``chunk_records`` on a chunk's metrics, per agent-step.

Every chunk brings its episode log to the host ([members, iterations, envs] of done, return,
length, terminated: 10 bytes an agent-step) and keeps the rows of the episodes that ended.
This times that host work on synthetic metrics (episodes of about 999 steps, MountainCar's),
to say whether reducing episode statistics on the device would pay.

    python benchmarks/host_records.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import header, print_table  # noqa: E402

from ddpg_jax.algorithms.ddpg import UpdateMetrics  # noqa: E402
from ddpg_jax.config import Config  # noqa: E402
from ddpg_jax.records import chunk_records  # noqa: E402
from ddpg_jax.train import ChunkMetrics, EpisodeLog, EvalResult  # noqa: E402


def main():
    header("chunk_records: host seconds per chunk")
    rows = []
    for members, iterations, envs in [(1024, 500, 1), (1024, 500, 16), (16, 5000, 16)]:
        config = Config(eval_every=iterations * envs, num_envs=envs, total_steps=2 * iterations * envs)
        rng = np.random.default_rng(0)
        done = rng.random((members, iterations, envs)) < 1 / 999
        log = EpisodeLog(done, rng.normal(size=done.shape).astype(np.float32), np.ones(done.shape, np.int32),
                         np.zeros(done.shape, bool))
        evaluation = EvalResult(*(np.zeros((members, 5), t) for t in (np.float32, np.int32, bool)))
        losses = UpdateMetrics(*(np.zeros(members, np.float32) for _ in UpdateMetrics._fields))
        metrics = ChunkMetrics(log, losses, evaluation, np.full(members, -1, np.int32))
        times = []
        for _ in range(5):
            started = time.perf_counter()
            chunk_records(metrics, np.arange(members), members, 0, config)
            times.append(time.perf_counter() - started)
        agent_steps = members * iterations * envs
        rows.append({"members": members, "iterations": iterations, "envs": envs, "agent-steps": agent_steps,
                     "ms (median of 5)": 1e3 * float(np.median(times)), "ns per agent-step": 1e9 * float(np.median(times)) / agent_steps,
                     "episode log MB": 10 * agent_steps / 1e6})
    print_table(rows)


if __name__ == "__main__":
    main()
