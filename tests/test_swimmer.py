"""``envs.swimmer`` against its references: CPU MuJoCo and ``gymnasium.make("Swimmer-v5")``.

Every test of the environment runs on both physics engines (the ``physics`` fixture:
the closed form, the default, and MJX); ``tests/test_planar_chain.py`` adds the closed
form's own checks (its pieces, 1000-step trajectories, the trained gait). Nothing here
compares against typed-in numbers. The float64 tests step CPU MuJoCo
(``mujoco.mj_step``, four times per env step, on the same ``MjModel``) and
Gymnasium's own environment side by side with the MJX environment and compare
states, observations and rewards; the float32 tests measure how far the default
precision drifts from them.

Compilation dominates the cost: one MJX env step (4 RK4 steps, each 4 ``forward``
passes) takes far longer to compile than to run, and an eager (un-jitted)
``mjx.forward`` compiles every op on its own. So no test calls MJX eagerly, and all
of them share three compiled programs, held by module-scoped fixtures:

* ``brax64`` -- ``SwimmerBrax``'s jitted ``reset`` and a jitted ``lax.scan`` of
  ``CHUNK`` ``step``s, in float64: all the float64 parity tests run through it
  (``SwimmerBrax`` and ``Swimmer`` share ``Swimmer.physics_step``/``obs_from_data``);
* ``f32`` -- ``jit(vmap(Swimmer.step))`` (gymnax, with its auto-reset) over ``B32``
  envs in float32, the trainer's use: float32 drift, vmap, auto-reset.

``test_brax_matches_swimmer`` ties the two front ends together, and sits between
the float64 and the float32 tests so that it reuses both programs.

float64 runs under ``jax.enable_x64`` (through ``precision``, which also works
around a JAX cache bug), so the rest of the test session stays in float32. The
float64 environment is *built* inside the context too (its MJX model is
float64) and only used inside it; ``Swimmer`` refuses to be traced in the other
precision.
"""

from __future__ import annotations

import contextlib
import os
from types import SimpleNamespace

import brax.envs
import gymnasium
import gymnasium.envs.mujoco
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import scipy.stats
from mujoco import mjx

from envs.swimmer import DEFAULT_XML, ChainData, EnvParams, EnvState, Swimmer, SwimmerBrax, validate_model

GYM_XML = os.path.join(os.path.dirname(gymnasium.envs.mujoco.__file__), "assets", "swimmer.xml")
LIMIT = np.deg2rad(100.0)  # motor1_rot / motor2_rot range in swimmer.xml

# float64 parity tolerance, relative and absolute (assert_allclose: |a-b| <= ATOL + RTOL*|b|).
# MJX and C MuJoCo evaluate the same formulas in a different order (XLA fusion, vmapped
# per-body loops, a different but converged Newton solve), so they differ by float64
# round-off, growing slowly over the 200-step trajectories (mostly at joint-limit hits;
# the fluid damps the rest). 1e-9 leaves a wide margin over that for other BLAS/XLA
# builds while staying orders of magnitude below what any modelling difference does to
# one env step (test_tolerance_is_discriminative). The measured sizes of both:
# benchmarks/RESULTS.md, "What the tests' tolerances rest on".
RTOL64 = ATOL64 = 1e-9

CHUNK = 20  # env steps per call of the float64 rollout program
B32 = 32  # envs per call of the float32 program (one shape throughout: it compiles once)
INFO_KEYS = ("x_position", "y_position", "distance_from_origin", "x_velocity", "y_velocity", "reward_forward", "reward_ctrl")


# ------------------------------------------------------------------------------ helpers


_TRACED_X64 = [False]  # the precision this process last ran JAX code in (default: float32)


@contextlib.contextmanager
def precision(x64: bool):
    """Run a block with ``jax_enable_x64 = x64``, clearing JAX's caches when it changes.

    JAX 0.10.2 caches the jaxpr of a jitted ``jnp`` function called on a NumPy constant
    inside a trace (MJX's RK4 does ``jnp.tril`` of its float64 tableau) without the x64
    flag in the key: after a float64 trace, the float32 trace of the same code fails to
    lower ("func.call op operand type mismatch ... f32 ... f64"), and the other way
    round. Clearing the caches at each switch avoids it. The tests are ordered (float64
    ones first) so that this happens twice per run, and the module leaves the process
    cleared (``_leave_caches_clean``) for the other test modules.
    """
    if _TRACED_X64[0] != x64:
        jax.clear_caches()
        _TRACED_X64[0] = x64
    with jax.enable_x64(x64):
        yield


@pytest.fixture(scope="module", autouse=True)
def _leave_caches_clean():
    yield
    if _TRACED_X64[0]:
        jax.clear_caches()
        _TRACED_X64[0] = False


@pytest.fixture(autouse=True)
def _test_precision(request):
    """Tests that use the float64 fixture alone run under x64, tests without it in
    float32; a test using both switches itself (``test_brax_matches_swimmer``)."""
    names = set(request.fixturenames)
    if "brax64" in names and "f32" in names:
        yield
    else:
        with precision("brax64" in names):
            yield


def cpu_data(model: mujoco.MjModel, qpos, qvel) -> mujoco.MjData:
    """A fresh ``MjData`` in the given state, as Gymnasium's ``set_state``."""
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    d.qvel[:] = qvel
    mujoco.mj_forward(model, d)
    return d


def cpu_env_step(model: mujoco.MjModel, d: mujoco.MjData, action, frame_skip: int = 4) -> float:
    """One Swimmer env step on CPU MuJoCo, in place; returns the reward (Gymnasium's formula)."""
    x_before = d.qpos[0]
    d.ctrl[:] = action
    mujoco.mj_step(model, d, nstep=frame_skip)
    return (d.qpos[0] - x_before) / (model.opt.timestep * frame_skip) - 1e-4 * np.sum(np.square(action))


def random_states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """States well beyond the reset distribution: any heading, fast, and joints past
    their +-100 degree limits, so that the limit constraints are active from the start."""
    qpos = np.column_stack(
        [rng.uniform(-1, 1, (n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.1 * LIMIT, 1.1 * LIMIT, (n, 2))]
    )
    qvel = rng.uniform(-2, 2, (n, 5))
    return qpos, qvel


def uncommitted(tree):
    """Copy a pytree's arrays through NumPy, so that they are *uncommitted* like the
    outputs of a jitted function: jit keys its cache on committed-ness too, so
    ``mjx.make_data``'s (committed) arrays followed by a step's outputs would compile
    the same program twice."""
    return jax.tree.map(lambda x: jnp.asarray(np.asarray(x)), tree)


# ----------------------------------------------------------------------------- fixtures


PHYSICS = ("closed_form", "mjx")  # the engines checked in float64 here (MuJoCo Warp computes in float32: tests/test_mjx_warp.py)


@pytest.fixture(scope="module", params=PHYSICS)
def physics(request):
    """The engine under test; the fixtures below build their environments on it."""
    return request.param


@pytest.fixture(scope="module")
def brax64(physics):
    """float64 ``SwimmerBrax``: jitted ``reset`` and ``rollout(state, actions[CHUNK])``."""
    with precision(True):
        env = SwimmerBrax(physics=physics)
        reset = jax.jit(env.reset)
        template = reset(jax.random.key(0))

    @jax.jit
    def rollout(state, actions):
        """``CHUNK`` brax steps; returns the last state and every step's state."""

        def body(state, action):
            state = env.step(state, action)
            return state, state

        return jax.lax.scan(body, state, actions)

    def start(qpos, qvel):
        """A brax state at (qpos, qvel); the step recomputes everything else from them."""
        data = template.pipeline_state.replace(qpos=jnp.asarray(qpos, jnp.float64), qvel=jnp.asarray(qvel, jnp.float64))
        return template.replace(pipeline_state=data)

    return SimpleNamespace(env=env, reset=reset, rollout=rollout, start=start)


# Built at import, in float32 (before this module runs anything in float64), so that the
# ``f32`` fixture's setup runs no JAX code: ``test_brax_matches_swimmer`` needs the
# float64 programs to stay cached until its float64 part has run.
ENV32 = {physics: Swimmer(physics=physics) for physics in PHYSICS}
TEMPLATE32 = {
    "closed_form": uncommitted(ChainData(jnp.zeros(5), jnp.zeros(5))),
    "mjx": uncommitted(mjx.make_data(ENV32["mjx"].mj_model, impl="jax")),
}


STEP32 = {physics: jax.jit(jax.vmap(ENV32[physics].step, in_axes=(0, 0, 0, None))) for physics in PHYSICS}


def states32(physics: str, qpos, qvel, time=0) -> EnvState:
    """A batch of float32 ``EnvState`` at (qpos, qvel), each (B32, 5)."""
    data = jax.tree.map(lambda x: jnp.broadcast_to(x, (B32,) + x.shape), TEMPLATE32[physics])
    data = data.replace(qpos=jnp.asarray(qpos, jnp.float32), qvel=jnp.asarray(qvel, jnp.float32))
    if physics == "mjx":  # the other fields from (qpos, qvel), as Gymnasium's set_state
        data = MJX_FORWARD32(data)
    return EnvState(data=uncommitted(data), time=jnp.full((B32,), time, jnp.int32))


MJX_FORWARD32 = jax.jit(jax.vmap(lambda d: mjx.forward(ENV32["mjx"].mjx_model, d)))


@pytest.fixture(scope="module")
def f32(physics):
    """The float32 ``Swimmer`` and ``jit(vmap(step))`` over ``B32`` envs."""
    env = ENV32[physics]
    return SimpleNamespace(env=env, step=STEP32[physics], states=lambda *a, **k: states32(physics, *a, **k), params=env.default_params)


# ------------------------------------------------------------------- model and the XML


def test_vendored_xml_is_gymnasiums():
    with open(DEFAULT_XML, "rb") as ours, open(GYM_XML, "rb") as theirs:
        assert ours.read() == theirs.read()


def test_model_is_what_gymnasium_simulates():
    """RK4, fluid on, frame skip 4; MJX and the closed form carry the options through."""
    env = Swimmer(physics="mjx")
    m = env.mj_model
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert (m.opt.timestep, m.opt.density, m.opt.viscosity) == (0.01, 4000.0, 0.1)
    assert np.all(m.geom_fluid[:, 0] == 0)  # inertia-box fluid model everywhere
    assert env.mjx_model.opt.integrator == mjx.IntegratorType.RK4
    assert env.mjx_model.opt._impl.has_fluid_params  # MJX adds passive fluid forces
    chain = Swimmer().chain
    assert chain.timestep == 0.01 and len(chain.fluid) == 3 and len(chain.limits) == 2
    gym_env = gymnasium.make("Swimmer-v5").unwrapped
    assert env.dt == gym_env.dt == 0.04
    np.testing.assert_array_equal(env.init_qpos, gym_env.init_qpos)
    np.testing.assert_array_equal(env.init_qvel, gym_env.init_qvel)
    assert Swimmer(frame_skip=5).dt == pytest.approx(0.05)


def test_spaces_and_sizes():
    env = Swimmer()
    assert env.name == "Swimmer-v5" and env.num_actions == 2
    a = env.action_space(env.default_params)
    np.testing.assert_array_equal(a.low, [-1, -1])
    np.testing.assert_array_equal(a.high, [1, 1])
    assert a.shape == (2,) and a.dtype == jnp.float32
    assert env.observation_space(env.default_params).shape == (8,)
    assert Swimmer(exclude_current_positions_from_observation=False).observation_space().shape == (10,)
    assert env.default_params == EnvParams(max_steps_in_episode=1000)


@pytest.mark.parametrize("physics", PHYSICS)
def test_observation_layout(physics):
    """concat(qpos[2:], qvel), or the full qpos with the positions included (pure slicing,
    checked on a template state without any compiled physics)."""
    env, env_full = Swimmer(physics=physics), Swimmer(exclude_current_positions_from_observation=False, physics=physics)
    data = TEMPLATE32[physics].replace(qpos=jnp.arange(5.0), qvel=jnp.arange(5.0) + 10)
    np.testing.assert_array_equal(env.obs_from_data(data), [2, 3, 4, 10, 11, 12, 13, 14])
    np.testing.assert_array_equal(env_full.obs_from_data(data), [0, 1, 2, 3, 4, 10, 11, 12, 13, 14])


def test_refuses_unknown_physics():
    with pytest.raises(ValueError, match="physics must be one of"):
        Swimmer(physics="bullet")


# ----------------------------------------------------------------- construction checks


def _write_xml(tmp_path, old: str, new: str) -> str:
    with open(DEFAULT_XML) as f:
        text = f.read()
    assert old in text
    path = tmp_path / "swimmer_modified.xml"
    path.write_text(text.replace(old, new, 1))
    return str(path)


def test_refuses_ellipsoid_fluid_model(tmp_path):
    """MJX ignores geom_fluid and would silently use the inertia box instead."""
    xml = _write_xml(tmp_path, '<geom density="1000" fromto="1.5 0 0', '<geom fluidshape="ellipsoid" density="1000" fromto="1.5 0 0')
    assert mujoco.MjModel.from_xml_path(xml).geom_fluid[:, 0].any()
    with pytest.raises(ValueError, match="ellipsoid"):
        Swimmer(xml_file=xml)


@pytest.mark.parametrize("integrator", ["Euler", "implicit", "implicitfast"])
def test_refuses_integrator_other_than_rk4(tmp_path, integrator):
    xml = _write_xml(tmp_path, 'integrator="RK4"', f'integrator="{integrator}"')
    with pytest.raises(ValueError, match="RK4"):
        Swimmer(xml_file=xml)
    with pytest.raises(ValueError, match="RK4"):
        validate_model(mujoco.MjModel.from_xml_path(xml))


def test_accepts_custom_but_valid_xml(tmp_path):
    """A changed model that both engines handle (here, another viscosity) builds fine."""
    xml = _write_xml(tmp_path, 'viscosity="0.1"', 'viscosity="0.2"')
    assert Swimmer(xml_file=xml, physics="mjx").mj_model.opt.viscosity == 0.2
    assert Swimmer(xml_file=xml).chain.fluid[0].linear_viscous == 2 * Swimmer().chain.fluid[0].linear_viscous


def test_refuses_other_precision():
    """A float32 MJX env traced under x64 (or the reverse) would mix precisions; it raises.
    (The closed form has no model on the device: it computes in its inputs' precision.)

    The check comes before any JAX operation, so the raw context manager (no cache
    clearing, see ``precision``) is safe here: nothing is traced or cached under x64."""
    env = Swimmer(physics="mjx")
    key = jax.random.key(0)
    with jax.enable_x64(True):
        with pytest.raises(RuntimeError, match="precision"):
            env.reset_data(key)


# ---------------------------------------------------------- float64 parity with CPU MuJoCo


def test_tolerance_is_discriminative():
    """On CPU MuJoCo alone: each physics ingredient MJX must get right moves one env step
    by orders of magnitude more than RTOL64/ATOL64, so the parity tests would catch a
    backend that dropped it."""
    rng = np.random.default_rng(1)
    qpos, qvel = random_states(rng, 20)
    actions = rng.uniform(-2, 2, (20, 2))
    variants = {
        "no fluid": lambda m: (setattr(m.opt, "density", 0.0), setattr(m.opt, "viscosity", 0.0)),
        "no density": lambda m: setattr(m.opt, "density", 0.0),
        "no viscosity": lambda m: setattr(m.opt, "viscosity", 0.0),
        "Euler": lambda m: setattr(m.opt, "integrator", mujoco.mjtIntegrator.mjINT_EULER),
        "no ctrl clamp": lambda m: setattr(m.opt, "disableflags", m.opt.disableflags | mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL),
        "no joint limits": lambda m: setattr(m.opt, "disableflags", m.opt.disableflags | mujoco.mjtDisableBit.mjDSBL_LIMIT),
    }
    ref = mujoco.MjModel.from_xml_path(DEFAULT_XML)
    for name, change in variants.items():
        m = mujoco.MjModel.from_xml_path(DEFAULT_XML)
        change(m)
        diff = 0.0
        for q, v, a in zip(qpos, qvel, actions):
            d_ref, d = cpu_data(ref, q, v), cpu_data(m, q, v)
            cpu_env_step(ref, d_ref, a)
            cpu_env_step(m, d, a)
            diff = max(diff, np.abs(np.concatenate([d.qpos - d_ref.qpos, d.qvel - d_ref.qvel])).max())
        assert diff > 1e-4, f"{name}: {diff}"  # 1e5 x RTOL64


def _check_chunk_against_cpu(traj, m, d, actions):
    """Step CPU MuJoCo ``d`` through ``actions``, comparing with each step of ``traj``;
    returns how many of the steps had an active joint-limit constraint."""
    qpos, qvel, obs, reward = map(np.asarray, (traj.pipeline_state.qpos, traj.pipeline_state.qvel, traj.obs, traj.reward))
    limited = 0
    for t, a in enumerate(np.asarray(actions)):
        reward_cpu = cpu_env_step(m, d, a)
        limited += d.nefc > 0
        np.testing.assert_allclose(qpos[t], d.qpos, rtol=RTOL64, atol=ATOL64)
        np.testing.assert_allclose(qvel[t], d.qvel, rtol=RTOL64, atol=ATOL64)
        np.testing.assert_allclose(reward[t], reward_cpu, rtol=RTOL64, atol=ATOL64)
        np.testing.assert_allclose(obs[t], np.concatenate([d.qpos[2:], d.qvel]), rtol=RTOL64, atol=ATOL64)
    return limited


@pytest.mark.slow
def test_single_steps_match_cpu_mujoco_x64(brax64):
    """Env steps (4 x mj_step) from 24 random states, actions in [-2, 2]: the first step of
    each chunk is a single step from an arbitrary state; the rest follow on from it."""
    rng = np.random.default_rng(2)
    qpos, qvel = random_states(rng, 24)
    m = brax64.env.swimmer.mj_model
    limited_at_first_step = 0
    for q, v in zip(qpos, qvel):
        actions = jnp.asarray(rng.uniform(-2, 2, (CHUNK, 2)))
        _, traj = brax64.rollout(brax64.start(q, v), actions)
        assert traj.obs.dtype == jnp.float64
        d = cpu_data(m, q, v)
        d_first = cpu_data(m, q, v)
        cpu_env_step(m, d_first, actions[0])
        limited_at_first_step += d_first.nefc > 0
        _check_chunk_against_cpu(traj, m, d, actions)
    assert limited_at_first_step >= 5  # the joint-limit constraints were active in some


@pytest.mark.slow
def test_trajectories_match_cpu_mujoco_x64(brax64):
    """Four 200-step trajectories from ``reset`` states; the MJX state is carried from step
    to step (including its solver warm start), as CPU MuJoCo's ``MjData`` is."""
    rng = np.random.default_rng(3)
    m = brax64.env.swimmer.mj_model
    limited = 0
    for i in range(4):
        state = brax64.reset(jax.random.key(100 + i))
        d = cpu_data(m, state.pipeline_state.qpos, state.pipeline_state.qvel)
        for _ in range(200 // CHUNK):
            actions = jnp.asarray(rng.uniform(-2, 2, (CHUNK, 2)))
            state, traj = brax64.rollout(state, actions)
            limited += _check_chunk_against_cpu(traj, m, d, actions)
    assert limited > 0  # the trajectories hit the joint limits


# ------------------------------------------------------------ float64 parity with Gymnasium


def _check_chunk_against_gymnasium(traj, g, actions):
    traj = jax.tree.map(np.asarray, (traj.obs, traj.reward, traj.done, traj.metrics))
    obs, reward, done, metrics = traj
    for t, a in enumerate(np.asarray(actions)):
        g_obs, g_reward, g_terminated, g_truncated, g_info = g.step(a)
        np.testing.assert_allclose(obs[t], g_obs, rtol=RTOL64, atol=ATOL64)
        np.testing.assert_allclose(reward[t], g_reward, rtol=RTOL64, atol=ATOL64)
        assert g_terminated is False and done[t] == 0.0 and not g_truncated
        for k in INFO_KEYS:
            np.testing.assert_allclose(metrics[k][t], g_info[k], rtol=RTOL64, atol=ATOL64, err_msg=k)


@pytest.mark.slow
def test_matches_gymnasium_x64(brax64):
    """Observation, reward, termination and info against ``gymnasium.make("Swimmer-v5")``:
    from random states set with ``set_state``, then a 100-step trajectory from Gymnasium's
    own reset; actions in [-2, 2] exercise MuJoCo's ctrl clamping and the raw-action
    control cost."""
    rng = np.random.default_rng(4)
    g = gymnasium.make("Swimmer-v5")
    g.reset(seed=0)
    qpos, qvel = random_states(rng, 12)
    for q, v in zip(qpos, qvel):
        actions = jnp.asarray(rng.uniform(-2, 2, (CHUNK, 2)))
        g.unwrapped.set_state(q, v)
        _, traj = brax64.rollout(brax64.start(q, v), actions)
        _check_chunk_against_gymnasium(traj, g, actions)

    g.reset(seed=1)
    state = brax64.start(g.unwrapped.data.qpos.copy(), g.unwrapped.data.qvel.copy())
    for _ in range(100 // CHUNK):
        actions = jnp.asarray(rng.uniform(-2, 2, (CHUNK, 2)))
        state, traj = brax64.rollout(state, actions)
        _check_chunk_against_gymnasium(traj, g, actions)


@pytest.mark.slow
def test_reset_distribution(brax64):
    """qpos = init + U(-0.1, 0.1), qvel = init + U(-0.1, 0.1), independent coordinates,
    then mj_forward (checked against CPU MuJoCo's kinematics). ``SwimmerBrax.reset`` is
    ``Swimmer.reset_data`` (``test_vmap_jit_and_auto_reset`` checks gymnax's reset draws
    the same values)."""
    n = 2048
    env = brax64.env.swimmer
    states = [brax64.reset(k) for k in jax.random.split(jax.random.key(11), n)]
    qpos = np.stack([s.pipeline_state.qpos for s in states])
    qvel = np.stack([s.pipeline_state.qvel for s in states])
    obs = np.stack([s.obs for s in states])
    np.testing.assert_array_equal(obs, np.concatenate([qpos[:, 2:], qvel], axis=1))
    noise = np.concatenate([qpos - env.init_qpos, qvel - env.init_qvel], axis=1)  # (n, 10)
    scale, sigma = 0.1, 0.1 / np.sqrt(3.0)  # uniform on [-a, a] has std a/sqrt(3)
    assert noise.min() >= -scale and noise.max() <= scale
    assert noise.min() < -0.099 and noise.max() > 0.099
    # Mean within 5 standard errors; std within 5% (the standard error of a uniform's
    # sample std is sigma*sqrt(0.2/n), 1% here); uniform per coordinate (KS test).
    np.testing.assert_array_less(np.abs(noise.mean(0)), 5 * sigma / np.sqrt(n))
    np.testing.assert_allclose(noise.std(0), sigma, rtol=0.05)
    for column in noise.T:
        assert scipy.stats.kstest(column, scipy.stats.uniform(-scale, 2 * scale).cdf).pvalue > 1e-3
    corr = np.corrcoef(noise.T) - np.eye(10)
    assert np.abs(corr).max() < 0.1  # qpos and qvel noise (and coordinates) independent
    # Against Gymnasium's own resets (1000 seeds): the same distribution per coordinate (two-sample KS).
    g = gymnasium.make("Swimmer-v5").unwrapped
    gym_noise = []
    for seed in range(1000):
        g.reset(seed=seed)
        gym_noise.append(np.concatenate([g.data.qpos - g.init_qpos, g.data.qvel - g.init_qvel]))
    for ours, theirs in zip(noise.T, np.asarray(gym_noise).T):
        assert scipy.stats.ks_2samp(ours, theirs).pvalue > 1e-4  # 10 tests: 1e-3 overall
    # forward() ran (MJX): body positions and velocities are CPU MuJoCo's for the drawn state.
    for s in states[:4] if isinstance(states[0].pipeline_state, mjx.Data) else []:
        d = cpu_data(env.mj_model, s.pipeline_state.qpos, s.pipeline_state.qvel)
        np.testing.assert_allclose(s.pipeline_state.xpos, d.xpos, rtol=RTOL64, atol=ATOL64)
        np.testing.assert_allclose(s.pipeline_state.cvel, d.cvel, rtol=RTOL64, atol=ATOL64)


@pytest.mark.slow
def test_brax_env_api(brax64):
    """Registry, sizes, and ``reset(key)`` = init + U(-0.1, 0.1) drawn from ``split(key)``."""
    env = brax64.env
    assert isinstance(brax.envs.get_environment("ddpg_jax_swimmer"), SwimmerBrax)
    assert (env.observation_size, env.action_size, env.backend, env.dt) == (8, 2, env.swimmer.physics, 0.04)
    key = jax.random.key(7)
    state = brax64.reset(key)
    key_qpos, key_qvel = jax.random.split(key)
    noise_q = jax.random.uniform(key_qpos, (5,), jnp.float64, -0.1, 0.1)
    noise_v = jax.random.uniform(key_qvel, (5,), jnp.float64, -0.1, 0.1)
    np.testing.assert_array_equal(state.pipeline_state.qpos, noise_q)  # init_qpos = 0
    np.testing.assert_array_equal(state.pipeline_state.qvel, noise_v)
    assert float(state.reward) == 0.0 and float(state.done) == 0.0
    assert set(state.metrics) == set(INFO_KEYS)
    np.testing.assert_array_equal(state.metrics["x_position"], noise_q[0])


# --------------------------------------------- the two front ends, then float32 (the default)


@pytest.mark.slow
def test_brax_matches_swimmer(brax64, f32):
    """``SwimmerBrax`` (jitted, float64) and ``Swimmer`` (gymnax, jit+vmap, float32) from
    the same B32 states with the same actions: one step's obs, reward and info agree to
    float32 round-off. (Both call ``Swimmer.physics_step``; what this checks is the
    wiring of each front end: observation, reward, info and action handling.)"""
    rng = np.random.default_rng(5)
    qpos, qvel = random_states(rng, B32)
    qpos, qvel = qpos.astype(np.float32), qvel.astype(np.float32)  # exactly representable
    actions = rng.uniform(-2, 2, (B32, 2)).astype(np.float32)
    with precision(True):  # float64 first: the float64 programs are compiled already
        ref = []
        for q, v, a in zip(qpos, qvel, actions):
            _, traj = brax64.rollout(brax64.start(q, v), jnp.broadcast_to(jnp.asarray(a, jnp.float64), (CHUNK, 2)))
            ref.append((np.asarray(traj.obs[0]), float(traj.reward[0]), {k: float(traj.metrics[k][0]) for k in INFO_KEYS}))
    with precision(False):  # from here on float32; the float32 program compiles here
        keys = jax.random.split(jax.random.key(0), B32)
        obs, _, reward, terminated, truncated, info = f32.step(keys, f32.states(qpos, qvel), jnp.asarray(actions), f32.params)
    assert not terminated.any() and not truncated.any()
    # One env step from these (fast, limit-violating) states: float32 and float64 differ
    # by float32 round-off (|obs| up to ~6); the bounds leave at least 10x over it
    # (benchmarks/RESULTS.md, "What the tests' tolerances rest on"). A wiring mistake (a
    # wrong slice, sign, weight or action path) would be off by far more: obs entries are
    # O(0.1-1), the control cost up to 8e-4.
    for i, (r_obs, r_reward, r_info) in enumerate(ref):
        np.testing.assert_allclose(obs[i], r_obs, rtol=1e-5, atol=5e-5)
        np.testing.assert_allclose(reward[i], r_reward, rtol=1e-5, atol=5e-5)
        for k in INFO_KEYS:
            np.testing.assert_allclose(info[k][i], r_info[k], rtol=1e-5, atol=5e-5, err_msg=k)


# float32 trajectories against CPU MuJoCo in float64, from the same initial states with
# the same actions U[-2, 2]. err = max over the 10 coordinates of |x32 - x64| (qpos and
# qvel; states reach |x| ~ 7). The bounds are at least 10x the worst of 8 batches of 32
# trajectories x 200 steps (benchmarks/RESULTS.md, "What the tests' tolerances rest on"):
# the max over envs in steps 1-20, the median and 90th percentile over envs at any step,
# and the max at any step, which only has to stay finite (no blow-up).
#
# The first steps show float32 round-off (not accumulating: the fluid damps it). Later
# the error grows by jumps, in a few envs: when a joint reaches its +-100 degree limit,
# the two runs activate the limit constraint an env step apart, so for one step their
# joint velocities differ by the whole impulse (~1), and afterwards by what that did to
# the trajectory. This is the dynamics, not float32 MJX: CPU MuJoCo in float64 perturbed
# at t=0 by float32 round-off gives the same distribution. Hence the bounds: tight on
# the max early, on robust statistics over the whole 200 steps.
F32_MAX_FIRST_20 = 2e-4
F32_MEDIAN = 2e-4
F32_P90 = 1e-2
F32_MAX = 5.0


def _f32_rollout_vs_cpu(f32, seed: int, steps: int):
    """Run the float32 vmapped gymnax step and CPU MuJoCo float64 from the same reset-like
    states with the same actions. Returns per-env state and reward errors, (steps, B32)."""
    rng = np.random.default_rng(seed)
    qpos = (f32.env.init_qpos + rng.uniform(-0.1, 0.1, (B32, 5))).astype(np.float32)
    qvel = (f32.env.init_qvel + rng.uniform(-0.1, 0.1, (B32, 5))).astype(np.float32)
    state = f32.states(qpos, qvel)
    keys = jax.random.split(jax.random.key(seed), B32)
    m = f32.env.mj_model
    cpu = [cpu_data(m, q.astype(np.float64), v.astype(np.float64)) for q, v in zip(qpos, qvel)]
    errors, reward_errors = [], []
    for _ in range(steps):
        actions = rng.uniform(-2, 2, (B32, 2))
        obs, state, reward, terminated, truncated, info = f32.step(keys, state, jnp.asarray(actions, jnp.float32), f32.params)
        rewards_cpu = np.array([cpu_env_step(m, d, a.astype(np.float32)) for d, a in zip(cpu, actions)])
        x32 = np.concatenate([state.data.qpos, state.data.qvel], axis=1)
        x64 = np.stack([np.concatenate([d.qpos, d.qvel]) for d in cpu])
        errors.append(np.abs(x32 - x64).max(axis=1))
        reward_errors.append(np.abs(np.asarray(reward) - rewards_cpu))
        assert not np.any(terminated) and not np.any(truncated)
    return np.array(errors), np.array(reward_errors)


@pytest.mark.slow
def test_float32_trajectories_track_cpu_mujoco(f32):
    errors, reward_errors = _f32_rollout_vs_cpu(f32, seed=21, steps=200)
    assert errors[:20].max() < F32_MAX_FIRST_20, errors[:20].max()
    assert np.median(errors, axis=1).max() < F32_MEDIAN, np.median(errors, axis=1).max()
    assert np.percentile(errors, 90, axis=1).max() < F32_P90, np.percentile(errors, 90, axis=1).max()
    assert errors.max() < F32_MAX, errors.max()
    # reward ~ dx/dt: a qpos error divided by dt = 0.04, so 25x the state bound
    assert np.median(reward_errors, axis=1).max() < 25 * F32_MEDIAN


@pytest.mark.slow
def test_vmap_jit_and_auto_reset(f32):
    """Batched gymnax steps: shapes and dtypes, no termination, truncation exactly at the
    1000th step with gymnax's auto-reset to ``reset_env(split(key)[1])``, and
    info["final_observation"] the observation before the reset."""
    rng = np.random.default_rng(6)
    state = f32.states(rng.uniform(-0.1, 0.1, (B32, 5)), rng.uniform(-0.1, 0.1, (B32, 5)))
    actions = jnp.asarray(rng.uniform(-1, 1, (B32, 2)), jnp.float32)
    keys = jax.random.split(jax.random.key(32), B32)

    obs, state1, reward, terminated, truncated, info = f32.step(keys, state, actions, f32.params)
    assert obs.shape == (B32, 8) and obs.dtype == jnp.float32
    assert reward.shape == (B32,) and reward.dtype == jnp.float32
    assert not terminated.any() and not truncated.any()
    np.testing.assert_array_equal(state1.time, 1)
    np.testing.assert_array_equal(info["final_observation"], obs)
    np.testing.assert_array_equal(obs, np.concatenate([state1.data.qpos[:, 2:], state1.data.qvel], axis=1))
    assert set(info) >= set(INFO_KEYS) | {"final_observation", "terminated", "truncated"}
    np.testing.assert_allclose(info["reward_forward"] + info["reward_ctrl"], reward, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(info["reward_ctrl"], -1e-4 * jnp.sum(actions**2, axis=1), rtol=1e-6)

    # The same states and actions, half of them on the 1000th step of their episode.
    last = np.arange(B32) % 2 == 1
    late = state.replace(time=jnp.where(last, 999, 0).astype(jnp.int32))
    obs_t, state_t, reward_t, terminated_t, truncated_t, info_t = f32.step(keys, late, actions, f32.params)
    np.testing.assert_array_equal(truncated_t, last)
    assert not terminated_t.any()
    np.testing.assert_array_equal(state_t.time, np.where(last, 0, 1))
    # final_observation is the observation the step reached, for all envs ...
    np.testing.assert_array_equal(info_t["final_observation"], obs)
    np.testing.assert_array_equal(reward_t, reward)
    # ... which the others return, while the truncated ones return a fresh reset: Swimmer's
    # reset_env with gymnax's reset key split(key)[1], i.e. init + U(-0.1, 0.1) from it.
    np.testing.assert_array_equal(obs_t[~last], obs[~last])
    for i in np.flatnonzero(last):
        key_qpos, key_qvel = jax.random.split(jax.random.split(keys[i])[1])
        qpos = f32.env.init_qpos + jax.random.uniform(key_qpos, (5,), jnp.float32, -0.1, 0.1)
        qvel = f32.env.init_qvel + jax.random.uniform(key_qvel, (5,), jnp.float32, -0.1, 0.1)
        np.testing.assert_array_equal(state_t.data.qpos[i], qpos)
        np.testing.assert_array_equal(state_t.data.qvel[i], qvel)
        np.testing.assert_array_equal(obs_t[i], np.concatenate([qpos[2:], qvel]))
        # and the reset ran forward() (MJX): the kinematics are CPU MuJoCo's for that state
        if f32.env.physics == "mjx":
            d = cpu_data(f32.env.mj_model, np.asarray(qpos, np.float64), np.asarray(qvel, np.float64))
            np.testing.assert_allclose(state_t.data.xpos[i], d.xpos, atol=1e-5)

    # A shorter time limit through params (a traced leaf, so no recompilation).
    _, state_s, _, _, truncated_s, _ = f32.step(keys, state, actions, EnvParams(max_steps_in_episode=1))
    assert truncated_s.all()
    np.testing.assert_array_equal(state_s.time, 0)
    assert f32.step._cache_size() == 1  # every call above reused one compiled program


# --------------------------------------------------- float32: the two engines side by side


def _converged_model() -> mujoco.MjModel:
    m = mujoco.MjModel.from_xml_path(DEFAULT_XML)
    m.opt.tolerance, m.opt.iterations, m.opt.ls_iterations = 0.0, 1000, 1000  # Newton to its fixed point
    return m


@pytest.mark.slow
def test_float32_closed_form_no_further_from_mujoco_than_mjx():
    """Both engines in float32 from the same states with the same actions, against C MuJoCo
    in float64 (solver converged):

    * one env step from 1024 states along a C MuJoCo trajectory (limits included): the
      closed form's error is below MJX's in median and 90th percentile (the closed form
      eliminates from the leaves, as MuJoCo's own factorisation does, and never subtracts
      world positions);
    * 32 episodes of 500 steps run free: float32 round-off, amplified at every joint-limit
      contact, dominates both alike; the closed form's mean log10 error per episode is no
      worse than MJX's beyond noise."""
    m = _converged_model()
    rng = np.random.default_rng(8)
    keys = jax.random.split(jax.random.key(0), B32)
    long_episodes = EnvParams(max_steps_in_episode=10_000)  # no auto-reset inside the 500 steps

    def step(physics, x, actions):  # the module's compiled B32 step, on states [B32, 10]
        _, state, *_ = STEP32[physics](keys, states32(physics, x[:, :5], x[:, 5:]), jnp.asarray(actions, jnp.float32), long_episodes)
        return np.concatenate([state.data.qpos, state.data.qvel], axis=1).astype(np.float64)

    with precision(False):
        # One step from 1024 states along a C MuJoCo trajectory (float32-representable).
        d = cpu_data(m, rng.uniform(-0.1, 0.1, 5), rng.uniform(-0.1, 0.1, 5))
        x0, actions, x1 = [], rng.uniform(-1, 1, (32 * B32, 2)).astype(np.float32), []
        for a in actions:
            x = np.concatenate([d.qpos, d.qvel]).astype(np.float32)
            e = cpu_data(m, x[:5], x[5:])
            cpu_env_step(m, e, a)
            x0.append(x)
            x1.append(np.concatenate([e.qpos, e.qvel]))
            cpu_env_step(m, d, a)
        x0, x1 = np.array(x0), np.array(x1)
        one_step = {
            p: np.concatenate([np.abs(step(p, x0[i : i + B32], actions[i : i + B32]) - x1[i : i + B32]).max(axis=1)
                               for i in range(0, len(x0), B32)])
            for p in PHYSICS
        }
        assert np.median(one_step["closed_form"]) < np.median(one_step["mjx"])
        assert np.percentile(one_step["closed_form"], 90) < np.percentile(one_step["mjx"], 90)

        # 32 episodes of 500 steps run free from reset-like states.
        x = np.concatenate([rng.uniform(-0.1, 0.1, (B32, 5)), rng.uniform(-0.1, 0.1, (B32, 5))], axis=1).astype(np.float32)
        acts = rng.uniform(-1, 1, (500, B32, 2)).astype(np.float32)
        cpu = [cpu_data(m, xi[:5], xi[5:]) for xi in x]
        ours = {p: x.astype(np.float64) for p in PHYSICS}
        log_err = {p: np.zeros(B32) for p in PHYSICS}
        for a in acts:
            ref = np.stack([(cpu_env_step(m, di, ai), np.concatenate([di.qpos, di.qvel]))[1] for di, ai in zip(cpu, a)])
            for p in PHYSICS:
                ours[p] = step(p, ours[p], a)
                log_err[p] += np.log10(np.abs(ours[p] - ref).max(axis=1) + 1e-12) / len(acts)
        diff = log_err["closed_form"] - log_err["mjx"]
        assert diff.mean() < 0.15 + 2 * diff.std() / np.sqrt(B32), (diff.mean(), diff.std())


def test_mjx_import_noise_is_dropped_and_other_output_kept(capsys):
    """MJX prints "Failed to import warp" for a backend this project never uses; the Swimmer's imports drop just that."""
    from envs.base import without_optional_backend_noise

    with without_optional_backend_noise():
        print("Failed to import warp: No module named 'warp'")
        print("Failed to import mujoco_warp: No module named 'warp'")
        print("something else a library says")
    assert capsys.readouterr().out == "something else a library says\n"


@pytest.mark.slow
def test_a_swimmer_is_made_without_the_warp_lines():
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", "import envs; envs.make('Swimmer-v5')"], capture_output=True, text=True, check=True)
    assert "warp" not in done.stdout + done.stderr, done.stdout + done.stderr
