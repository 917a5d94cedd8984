"""``physics="mjx_warp"``: the Swimmer on MuJoCo Warp through MJX (its CPU path here), against C MuJoCo in float64,
beside the closed form in float32 on the same trajectories (``tests/test_swimmer.py`` puts the closed form beside MJX's
JAX backend, and C MuJoCo, in float32)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs import swimmer as swimmer_module
from envs.swimmer import Swimmer


@pytest.fixture(scope="module", autouse=True)
def needs_warp():
    """Skips the module where MJX's Warp backend cannot be imported; asked when a test runs, not at collection
    (importing warp takes seconds, and the quick tier runs none of these tests)."""
    reason = swimmer_module.warp_unavailable_reason()
    if reason is not None:
        pytest.skip(f"{reason} (pip install 'ddpg-jax[warp]')")


STEPS = 1000  # env steps (4 MuJoCo steps each) along each trajectory, each stepped once from C MuJoCo's state
FREE_STEPS = 100  # of those, free-running from the first state: sequential steps, most of the test's time on the CPU
ENVS = 2
assert STEPS * ENVS % FREE_STEPS == 0  # each free step carries an equal slice of the teacher-forced ones
PHYSICS = ("closed_form", "mjx_warp")


def _reference(model: mujoco.MjModel, seed: int):
    """C MuJoCo float64 trajectories of ``ENVS`` Swimmers from Gymnasium-like resets under actions U[-1, 1]:
    states [STEPS + 1, ENVS, 10] and actions [STEPS, ENVS, 2]."""
    rng = np.random.default_rng(seed)
    data = [mujoco.MjData(model) for _ in range(ENVS)]
    for d in data:
        d.qpos[:] += rng.uniform(-0.1, 0.1, model.nq)
        d.qvel[:] += rng.uniform(-0.1, 0.1, model.nv)
        mujoco.mj_forward(model, d)
    states, actions = [np.stack([np.concatenate([d.qpos, d.qvel]) for d in data])], rng.uniform(-1, 1, (STEPS, ENVS, model.nu))
    for t in range(STEPS):
        for d, a in zip(data, actions[t]):
            d.ctrl[:] = a
            mujoco.mj_step(model, d, nstep=4)
        states.append(np.stack([np.concatenate([d.qpos, d.qvel]) for d in data]))
    return np.array(states), actions


def _errors(env: Swimmer, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per env step and env, max |x32 - x64| over qpos and qvel: one env step from C MuJoCo's state (teacher-forced,
    every step of every trajectory), and free-running from the same first state over ``FREE_STEPS`` steps.

    One compiled program per physics steps both: each of its ``FREE_STEPS`` calls advances the free-running envs
    one step and the next slice of the teacher-forced states (an MJX step's compile is the longest part, once per
    shape). The env's state is (qpos, qvel): each step starts from ``set_state``."""
    nq = env.mj_model.nq
    template = jax.jit(env.reset_data)(jax.random.key(0))  # unjitted, MJX runs its forward pass op by op

    @jax.jit
    @jax.vmap
    def step(q, v, a):
        data, _, _ = env.physics_step(env.set_state(template, q, v), a)
        return jnp.concatenate([data.qpos, data.qvel])

    x32, a32 = np.asarray(states, np.float32), np.asarray(actions, np.float32)
    starts, forced_actions = x32[:-1].reshape(STEPS * ENVS, -1), a32.reshape(STEPS * ENVS, -1)
    per_call = STEPS * ENVS // FREE_STEPS
    free_x, forced, free = x32[0], [], []
    for t in range(FREE_STEPS):
        block = slice(t * per_call, (t + 1) * per_call)
        x = np.concatenate([free_x, starts[block]])
        out = np.asarray(step(x[:, :nq], x[:, nq:], np.concatenate([a32[t], forced_actions[block]])))
        free_x = out[:ENVS]
        free.append(free_x)
        forced.append(out[ENVS:])
    forced = np.concatenate(forced).astype(np.float64).reshape(STEPS, ENVS, -1)
    free = np.stack(free).astype(np.float64)
    return np.abs(forced - states[1:]).max(axis=2), np.abs(free - states[1:FREE_STEPS + 1]).max(axis=2)


@pytest.fixture(scope="module")
def drift():
    with jax.enable_x64(False):
        envs = {p: Swimmer(physics=p) for p in PHYSICS}
        states, actions = _reference(envs["mjx_warp"].mj_model, seed=3)
        return {p: _errors(envs[p], states, actions) for p in PHYSICS}


@pytest.mark.slow
def test_mjx_warp_float32_tracks_c_mujoco_within_10x_of_the_closed_form(drift):
    """Over 1,000 env steps of each of 2 trajectories: MuJoCo Warp's float32 error against C MuJoCo's float64, one env step
    from C's state (and free-running over the first 100), is within 10x of the float32 closed form's on the same
    trajectories (medians and 90th percentiles; a free run's largest errors are the limits' chaos, any program's, see
    tests/test_planar_chain.py). The closed form is nearer C MuJoCo than MJX's JAX backend in one step and alike in free
    runs (tests/test_swimmer.py), so this bound is about as tight as one against that backend."""
    rows = []
    for p, (forced, free) in drift.items():
        row = (np.median(forced), np.percentile(forced, 90), forced.max(), np.median(free), np.percentile(free, 90))
        rows.append(row)
        print(f"{p:12s} one step: median {row[0]:.2e}  p90 {row[1]:.2e}  max {row[2]:.2e} | free run: median {row[3]:.2e}  p90 {row[4]:.2e}")
        assert np.all(np.isfinite(forced)) and np.all(np.isfinite(free)), p
    closed_form, warp = rows
    for statistic in (0, 1, 3, 4):
        assert warp[statistic] <= 10 * closed_form[statistic], (statistic, warp, closed_form)
    assert warp[0] < 1e-4  # float32 round-off, not another model


@pytest.mark.slow  # MuJoCo Warp compiles its CPU kernels on first use: tens of seconds
def test_mjx_warp_steps_the_same_env_inside_vmap_and_scan():
    """What the trainer does with an env: scan(vmap(step)) with gymnax's auto-reset, float32, finite."""
    with jax.enable_x64(False):
        env = Swimmer(physics="mjx_warp")
        assert env.describe_physics().startswith("physics=mjx_warp: MuJoCo Warp")
        params = env.default_params.replace(max_steps_in_episode=5)
        keys = jax.random.split(jax.random.key(0), 4)
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)

        def body(carry, key):
            state = carry
            keys = jax.random.split(key, 4)
            obs, state, reward, _, done, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(keys, state, jnp.full((4, 2), 0.5), params)
            return state, (obs, reward, done)

        _, (obs, reward, done) = jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.key(1), 12)))(state)
        assert obs.dtype == jnp.float32 and np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))
        assert np.asarray(done).sum(axis=0).tolist() == [2, 2, 2, 2]  # truncated at steps 5 and 10, then reset
