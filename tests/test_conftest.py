"""The suite's own set-up (``tests/conftest.py``, ``tests/startup/``): what it changes in the test processes, and in
the processes they start, changes no result."""

import os
import subprocess
import sys

import jax
import pytest
from conftest import SUITE_XLA_FLAGS, as_a_user_would, unroll_threefry_on_the_cpu

DRAWS = """
import jax, numpy as np
key = jax.random.fold_in(jax.random.key(7), 3)
keys = jax.random.split(key, 5)
draws = jax.jit(jax.vmap(lambda k: (jax.random.normal(k, (64,)), jax.random.uniform(k, (3, 3)), jax.random.bits(k, (8,)))))(keys)
loops = jax.jit(lambda k: jax.random.bits(k, (8,))).lower(jax.random.key(0)).as_text().count("while")
print(loops, b"".join(np.asarray(x).tobytes() for x in (jax.random.key_data(keys), *draws)).hex())
"""


def _draws_in_a_new_process(env: dict) -> tuple[int, str]:
    done = subprocess.run([sys.executable, "-c", DRAWS], env={**env, "JAX_PLATFORMS": "cpu"}, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    loops, bits = done.stdout.split()
    return int(loops), bits


def test_the_suites_unrolled_threefry_draws_the_bits_of_jaxs_own_cpu_lowering(request):
    """In the test processes and in the processes they start, the CPU's threefry has no loop; their keys, splits and
    draws are those of a process started as a user's, where JAX lowers it as a loop (and XLA has its default flags)."""
    if request.config.getoption("--xla-defaults"):
        pytest.skip("--xla-defaults: the suite compiles as a user's process does")
    assert SUITE_XLA_FLAGS in os.environ["XLA_FLAGS"]  # this process's children compile as this one does
    hlo = jax.jit(lambda k: jax.random.bits(k, (8,))).lower(jax.random.key(0)).as_text()
    if "while" in hlo and not unroll_threefry_on_the_cpu():
        pytest.skip("this jax keeps threefry's lowering elsewhere: the suite runs JAX's own")
    namespace = {}
    exec(DRAWS.replace("print(", "result = ("), namespace)
    here_loops, here = namespace["result"]
    started_loops, started = _draws_in_a_new_process(dict(os.environ))
    plain_loops, plain = _draws_in_a_new_process(as_a_user_would(os.environ))
    assert (here_loops, started_loops) == (0, 0)  # the unrolled lowering is the one in use, here and in a child
    assert plain_loops > 0  # a user's process: JAX's own lowering
    assert here == started == plain
