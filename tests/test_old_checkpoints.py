"""Run directories checkpointed by an earlier version resume, and finish as an uninterrupted run of that version did.

``tests/data/checkpoints_960dcd5`` holds three runs interrupted by ``--time-limit`` (written by
commit 960dcd5, the last before the checkpoint layout changed): DDPG with PBT on MountainCar
after 3 of 6 chunks (a PBT copy done, the live hyperparameters kept), DDPG on Pendulum in two
slices, stopped in the second (the first slice's final params kept), and TD3 on Pendulum after
1 of 3 chunks. ``expected/`` holds the tables of the same runs left uninterrupted, written by
that version on the same machine. ``make.sh`` and the config files beside them made them.

XLA's CPU programs depend on the processor they compile for (vector widths, instruction set), and a
few thousand training steps turn a last-bit difference into visibly different returns. So the tables
are compared to the last digit only where this machine computes as the one that wrote them did:
``arithmetic.txt`` holds a digest of a small program of the operations these runs use, computed
there, with that machine's jax and processor. Elsewhere the test asks for what does not depend on rounding: the run finishes, with the
same tables, columns and rows of (member, step).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import as_a_user_would

from ddpg_jax.config import SWEEPABLE_FIELDS, Config

DATA = Path(__file__).parent / "data" / "checkpoints_960dcd5"
pytestmark = pytest.mark.slow  # three full runs in subprocesses; the quick tier resumes today's checkpoints (test_checkpoint.py)
RUNS = ["ddpg_pbt", "ddpg", "td3"]


def _written_with(run: Path) -> dict:
    return json.loads((run / "config.json").read_text())["environment"]["packages"]


@functools.cache
def arithmetic_digest() -> str:
    """A digest of what this machine's XLA computes for the operations of these runs, in float32.

    Matmuls over a batch, relu and tanh, sin/cos/exp/log, sums and means, and Adam's square root:
    two machines with the same digest and the same jax give these runs the same numbers.
    """
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(0)
    x, w1, w2 = (jnp.asarray(rng.standard_normal(shape), jnp.float32) for shape in [(32, 3), (3, 16), (16, 16)])

    @jax.jit
    def program(x, w1, w2):
        h = jnp.tanh(jax.nn.relu(x @ w1) @ w2)
        loss = lambda w: jnp.mean((jnp.tanh(jax.nn.relu(x @ w1) @ w) - jnp.sin(x[:, :1]) * jnp.cos(3.0 * x[:, 1:2])) ** 2)
        g = jax.grad(loss)(w2)
        step = g / (jnp.sqrt(g * g * 1e-3) + 1e-8)
        return jnp.concatenate([h.ravel(), step.ravel(), jnp.exp(-h).ravel(), jnp.log1p(h * h).ravel(), jnp.sum(h, 0)])

    out = np.asarray(program(x, w1, w2))
    return f"{hashlib.sha256(out.tobytes()).hexdigest()[:16]} jax {jax.__version__} on {_processor()}"


def _processor() -> str:
    """The processor's model (name, family and number: its generation) and vector instruction sets: what XLA's CPU
    code is compiled for."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return "unknown"
    fields = {}
    for line in info.splitlines():
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())  # the first processor's
    isa = " ".join(sorted(f for f in set(fields.get("flags", "").split()) if f.startswith(("avx", "fma", "sse", "amx"))))
    return f"{fields.get('model name', 'unknown')}, family {fields.get('cpu family', '?')} model {fields.get('model', '?')} ({isa})"


@pytest.mark.parametrize("name", RUNS)
def test_a_checkpoint_of_the_earlier_layout_resumes_to_that_version_s_uninterrupted_results(name, tmp_path):
    run = tmp_path / name
    shutil.copytree(DATA / name, run, ignore=shutil.ignore_patterns("expected"))
    done = subprocess.run([sys.executable, "-m", "ddpg_jax.run", "--resume", str(run), "--quiet", "--no-compile-cache"],
                          env=as_a_user_would(os.environ), capture_output=True, text=True)  # started as a user's
    assert done.returncode == 0, done.stderr[-3000:]
    expected_dir = DATA / name / "expected"
    same_jax = _written_with(DATA / name)["jax"] == importlib.metadata.version("jax")
    same_arithmetic = same_jax and arithmetic_digest() == (DATA / "arithmetic.txt").read_text().strip()
    for table in sorted(p.name for p in expected_dir.iterdir()):
        got, expected = pd.read_csv(run / table, dtype=str), pd.read_csv(expected_dir / table, dtype=str)
        added = [c for c in got.columns if c not in expected.columns]  # sweepable fields added since: every member at its default
        assert set(added) <= set(SWEEPABLE_FIELDS) and set(expected.columns) <= set(got.columns), table
        for name in added:
            assert (got[name].astype(np.float32) == np.float32(getattr(Config(), name))).all(), (table, name)
        got = got[list(expected.columns)]
        assert len(got) == len(expected) or table == "episodes.csv", table  # another jax may end episodes elsewhere
        numbers = got[[c for c in got.columns if c not in ("terminated",)]].astype(np.float64)
        assert np.isfinite(numbers.to_numpy()).all(), table
        if same_arithmetic:  # the same program computed the same way: the same numbers to the last digit written
            pd.testing.assert_frame_equal(got, expected, obj=table)
        elif same_jax and table != "episodes.csv":  # what no rounding decides: who was recorded when
            pd.testing.assert_frame_equal(got[["member", "step"]], expected[["member", "step"]], obj=table)
    assert not (run / "checkpoint.npz").exists()  # finished: params/ written, the checkpoint gone
    assert (run / "params").is_dir()
