"""The suite's own set-up (``tests/conftest.py``): what it changes in the test processes changes no result."""

import os
import subprocess
import sys

import jax
import pytest
from conftest import unroll_threefry_on_the_cpu

DRAWS = """
import jax, numpy as np
key = jax.random.fold_in(jax.random.key(7), 3)
keys = jax.random.split(key, 5)
draws = jax.jit(jax.vmap(lambda k: (jax.random.normal(k, (64,)), jax.random.uniform(k, (3, 3)), jax.random.bits(k, (8,)))))(keys)
print(b"".join(np.asarray(x).tobytes() for x in (jax.random.key_data(keys), *draws)).hex())
"""


def test_the_suites_unrolled_threefry_draws_the_bits_of_jaxs_own_cpu_lowering():
    """In the test processes the CPU's threefry has no loop (conftest lowers it unrolled); its keys, splits and draws
    are those of a plain process, where JAX lowers it as a loop."""
    hlo = jax.jit(lambda k: jax.random.bits(k, (8,))).lower(jax.random.key(0)).as_text()
    if "while" in hlo and not unroll_threefry_on_the_cpu():
        pytest.skip("this jax keeps threefry's lowering elsewhere: the suite runs JAX's own")
    assert "while" not in hlo  # conftest's lowering is the one in use
    plain = subprocess.run([sys.executable, "-c", DRAWS], env=dict(os.environ, JAX_PLATFORMS="cpu"), capture_output=True,
                           text=True, timeout=120)
    assert plain.returncode == 0, plain.stderr[-2000:]
    namespace = {}
    exec(DRAWS.replace("print(", "result = ("), namespace)
    assert namespace["result"] == plain.stdout.strip()
