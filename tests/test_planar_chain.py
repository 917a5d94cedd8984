"""The closed-form Swimmer physics (``envs.planar_chain``) against C MuJoCo and Gymnasium.

``tests/test_swimmer.py`` runs every environment test on this physics and on MJX; this
module checks the closed form piece by piece and over whole episodes, in float64:

* its mass matrix, smooth forces and constrained accelerations are ``mj_fullM``,
  ``qfrc_passive + qfrc_actuator - qfrc_bias`` and ``qacc`` of C MuJoCo at random states;
* 1000 env steps from a Gymnasium reset with uniform random actions: every env step,
  started from C MuJoCo's state, lands on C MuJoCo's next state (the joint limits active
  in at least 50 of them), and on Gymnasium's observation and reward;
* the same episodes run free, and the trained gait of ``tests/data/swimmer_actor.npz``;
* a model with other constants (the constants are read from the ``MjModel``), the
  unrolled program a GPU gets, and the models it refuses.

Two references. MuJoCo's Newton solver stops once an iteration improves the cost by less
than ``opt.tolerance`` (1e-8): its ``qacc`` is then close to, not at, the optimum of the
convex problem that the closed form solves exactly. ``CONVERGED`` is the same model with
the tolerance at 0, so the solver runs to its fixed point; the closed form matches it to
round-off. Against the default model, the remaining difference is exactly the default
solver's own residual, which is rare (most steps converge) and measured per step here.

Free-running trajectories are compared with the converged solver and with the reference's
own sensitivity: the Swimmer's joint limits are stiff (``solimp`` width 1 mm), so a
difference of 1e-14 in the state at one limit contact grows by orders of magnitude by the
next. How far C MuJoCo runs from itself after a 1e-14 perturbation bounds what any other
implementation can reach; on trajectories where that is small, the closed form is held to
1e-9.
"""

from __future__ import annotations

import math
import os

import gymnasium
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs import planar_chain
from envs.swimmer import DEFAULT_XML, Swimmer

FRAME_SKIP = 4
LIMIT = np.deg2rad(100.0)
ACTOR_FILE = os.path.join(os.path.dirname(__file__), "data", "swimmer_actor.npz")


@pytest.fixture(scope="module", autouse=True)
def _float64():
    """float64 throughout; JAX's caches are cleared on the way in and out, so that no
    program traced here is reused in float32 by another module (see test_swimmer.py)."""
    jax.clear_caches()
    with jax.enable_x64(True):
        yield
    jax.clear_caches()


def load_model(xml: str = DEFAULT_XML, converged: bool = False) -> mujoco.MjModel:
    model = mujoco.MjModel.from_xml_path(xml)
    if converged:  # run the Newton solver to its fixed point
        model.opt.tolerance = 0.0
        model.opt.iterations = 1000
        model.opt.ls_iterations = 1000
    return model


MODEL = load_model()
CONVERGED = load_model(converged=True)


def mj_data(model, qpos, qvel) -> mujoco.MjData:
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(model, d)
    return d


def c_env_step(model, d, action) -> bool:
    """One env step (``FRAME_SKIP`` x ``mj_step``) in place; whether a limit was active."""
    d.ctrl[:] = action
    active = False
    for _ in range(FRAME_SKIP):
        mujoco.mj_step(model, d)
        active |= d.nefc > 0
    return active


def state(d) -> np.ndarray:
    return np.concatenate([d.qpos, d.qvel])


def random_states(rng, n: int):
    """Any heading, fast, joints up to 50% past their limits: every kind of limit row."""
    qpos = np.column_stack([rng.uniform(-3, 3, (n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.5, 1.5, (n, 2)) * LIMIT])
    return qpos, rng.uniform(-3, 3, (n, 5)), rng.uniform(-1.5, 1.5, (n, 2))


def make_stepper(model: mujoco.MjModel, n_steps: int = FRAME_SKIP, unroll: bool = False):
    """``jit(vmap)`` of ``n_steps`` closed-form ``mj_step``s on states ``[B, nq + nv]``."""
    chain = planar_chain.chain_from_model(model)
    nq = chain.nq

    @jax.jit
    def step(x, ctrl):
        q, v = jax.vmap(lambda x, u: planar_chain.step(chain, x[:nq], x[nq:], u, n_steps, unroll=unroll))(x, ctrl)
        return jnp.concatenate([q, v], axis=-1)

    return lambda x, ctrl: np.asarray(step(jnp.asarray(x, jnp.float64), jnp.asarray(ctrl, jnp.float64)))


STEP = make_stepper(MODEL)


def _stack(scalars, batch):
    """A list of scalars (Python constants or arrays ``[B]``) as one array ``[B, n]``."""
    return jnp.stack([jnp.broadcast_to(jnp.asarray(s, jnp.float64), batch) for s in scalars], axis=-1)


def _split(x):
    return [x[:, i] for i in range(x.shape[1])]


# ---------------------------------------------------------------- the pieces, one state


def test_mass_matrix_and_smooth_force_are_mujocos():
    """``mj_fullM`` and ``qfrc_passive + qfrc_actuator - qfrc_bias`` at 64 random states
    (ctrl beyond its range: the clamp is part of the force)."""
    chain = planar_chain.chain_from_model(MODEL)
    qpos, qvel, ctrl = random_states(np.random.default_rng(0), 64)

    @jax.jit
    def smooth(q, v, u):
        M, f = planar_chain.smooth_dynamics(chain, _split(q), _split(v), _split(u))
        return jnp.stack([_stack(row, q.shape[:1]) for row in M], axis=1), _stack(f, q.shape[:1])

    M, f = map(np.asarray, smooth(jnp.asarray(qpos), jnp.asarray(qvel), jnp.asarray(ctrl)))
    for i in range(64):
        d = mujoco.MjData(MODEL)
        d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[i], qvel[i], ctrl[i]
        mujoco.mj_forward(MODEL, d)
        full = np.zeros((5, 5))
        mujoco.mj_fullM(MODEL, d, full)
        np.testing.assert_allclose(M[i], full, rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(f[i], d.qfrc_passive + d.qfrc_actuator - d.qfrc_bias, rtol=1e-12, atol=1e-10)
        assert np.abs(d.qfrc_fluid).max() > 1.0  # the fluid forces are a real part of it


def test_constrained_acceleration_is_mujocos():
    """``qacc`` at 1024 random states, limits violated or not, against the converged solver;
    the states cover no row, one row and two rows, rows that push and rows that do not."""
    chain = planar_chain.chain_from_model(MODEL)
    n = 1024
    qpos, qvel, ctrl = random_states(np.random.default_rng(1), n)

    @jax.jit
    def acc(q, v, u):
        return _stack(planar_chain.acceleration(chain, _split(q), _split(v), _split(u)), q.shape[:1])

    ours = np.asarray(acc(jnp.asarray(qpos), jnp.asarray(qvel), jnp.asarray(ctrl)))
    rows, pushing, idle = np.zeros(3, int), 0, 0
    for i in range(n):
        d = mujoco.MjData(CONVERGED)
        d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[i], qvel[i], ctrl[i]
        mujoco.mj_forward(CONVERGED, d)
        rows[d.nefc] += 1
        pushing += int(np.sum(d.efc_force[: d.nefc] > 0))
        idle += int(np.sum(d.efc_force[: d.nefc] == 0))
        np.testing.assert_allclose(ours[i], d.qacc, rtol=1e-11, atol=1e-10, err_msg=f"state {i}, nefc {d.nefc}")
    assert rows.min() >= 50 and pushing >= 100 and idle >= 10, (rows, pushing, idle)


# ------------------------------------------------------------------- 1000-step episodes


def gymnasium_episode(seed: int, actions: np.ndarray):
    """Gymnasium's Swimmer-v5 from ``reset(seed)``: the state before each step, and each
    step's observation, reward and state after; plus C MuJoCo's limit count per step."""
    g = gymnasium.make("Swimmer-v5")
    g.reset(seed=seed)
    data = g.unwrapped.data
    d = mj_data(MODEL, data.qpos, data.qvel)  # C MuJoCo beside it, to count limit steps per mj_step
    before, after, obs, reward, limited = [], [], [], [], []
    for t, a in enumerate(actions):
        before.append(state(data))
        limited.append(c_env_step(MODEL, d, a))
        o, r, terminated, truncated, _ = g.step(a)
        assert not terminated and truncated == (t == 999)  # TimeLimit(1000)
        after.append(state(data))
        np.testing.assert_array_equal(state(d), after[-1])  # the same C MuJoCo as Gymnasium's
        obs.append(o)
        reward.append(r)
    return tuple(map(np.array, (before, after, obs, reward, limited)))


def converged_steps(before: np.ndarray, actions: np.ndarray) -> np.ndarray:
    out = []
    for x, a in zip(before, actions):
        d = mj_data(CONVERGED, x[:5], x[5:])
        c_env_step(CONVERGED, d, a)
        out.append(state(d))
    return np.array(out)


@pytest.mark.parametrize("seed", [0, 1])
def test_every_env_step_of_an_episode_lands_on_mujocos(seed):
    """The issue's episode: 1000 env steps of U[-1, 1] actions from a Gymnasium reset.

    From each state of Gymnasium's own trajectory, one closed-form env step lands within
    1e-12 of C MuJoCo with a converged solver, and within 1e-9 of Gymnasium (C MuJoCo's
    default solver) plus that solver's own residual at this step. Observation and reward
    likewise. At least 50 steps have a joint limit active (C MuJoCo's nefc > 0)."""
    actions = np.random.default_rng(seed).uniform(-1, 1, (1000, 2))
    before, after, obs, reward, limited = gymnasium_episode(seed, actions)
    exact = converged_steps(before, actions)
    ours = STEP(before, actions)
    np.testing.assert_allclose(ours, exact, rtol=1e-12, atol=1e-12)
    residual = np.abs(after - exact)  # C MuJoCo's default solver against its fixed point
    assert np.all(np.abs(ours - after) <= 1e-9 + 1e-9 * np.abs(after) + residual)
    assert np.mean(residual.max(axis=1) > 1e-12) < 0.02  # the allowance is rarely used
    dt = MODEL.opt.timestep * FRAME_SKIP
    ours_obs = np.concatenate([ours[:, 2:5], ours[:, 5:]], axis=1)
    ours_reward = (ours[:, 0] - before[:, 0]) / dt - 1e-4 * np.sum(actions**2, axis=1)
    np.testing.assert_array_less(np.abs(ours_obs - obs), 1e-9 + np.concatenate([residual[:, 2:5], residual[:, 5:]], 1) + 1e-12)
    np.testing.assert_array_less(np.abs(ours_reward - reward), 1e-9 + residual[:, 0] / dt)
    assert limited.sum() >= 50, limited.sum()


def free_run(model, qpos, qvel, actions) -> np.ndarray:
    d = mj_data(model, qpos, qvel)
    out = []
    for a in actions:
        c_env_step(model, d, a)
        out.append(state(d))
    return np.array(out)


@pytest.fixture(scope="module")
def ours_free_run():
    chain = planar_chain.chain_from_model(MODEL)

    @jax.jit
    def run(qpos, qvel, actions):
        def body(carry, a):
            q, v = planar_chain.step(chain, carry[0], carry[1], a, FRAME_SKIP, unroll=False)
            return (q, v), jnp.concatenate([q, v])

        return jax.lax.scan(body, (qpos, qvel), actions)[1]

    return lambda q, v, a: np.asarray(run(jnp.asarray(q), jnp.asarray(v), jnp.asarray(a)))


def sensitivity(qpos, qvel, actions, reference, rng) -> float:
    """How far C MuJoCo runs from itself when its start moves by 1e-14 (two draws)."""
    return max(
        np.abs(free_run(CONVERGED, qpos + 1e-14 * rng.standard_normal(5), qvel + 1e-14 * rng.standard_normal(5), actions) - reference).max()
        for _ in range(2)
    )


@pytest.mark.slow
def test_free_running_episodes_stay_with_mujoco(ours_free_run):
    """Eight 1000-step episodes run free from Gymnasium resets: each stays within 1e-9 of
    C MuJoCo, or within 10x of how far C MuJoCo itself strays after a 1e-14 nudge where
    the episode's limit contacts make that larger."""
    g = gymnasium.make("Swimmer-v5")
    strict = 0
    for seed in range(8):
        g.reset(seed=seed)
        qpos, qvel = g.unwrapped.data.qpos.copy(), g.unwrapped.data.qvel.copy()
        actions = np.random.default_rng(seed).uniform(-1, 1, (1000, 2))
        reference = free_run(CONVERGED, qpos, qvel, actions)
        err = np.abs(ours_free_run(qpos, qvel, actions) - reference).max()
        s = sensitivity(qpos, qvel, actions, reference, np.random.default_rng(1000 + seed))
        strict += s < 1e-10
        assert err <= max(1e-9, 10 * s), (seed, err, s)
    assert strict >= 2  # the 1e-9 bound itself was tested


def load_actor():
    """The trained actor of ``tests/data/swimmer_actor.npz`` as a function of one observation.

    The file holds the flax parameters flattened with ``/`` and the network's settings
    (written by ``tests/data/README.md``'s command from a ``swimmer_best`` run)."""
    from flax import traverse_util

    from ddpg_jax.networks import Actor

    stored = dict(np.load(ACTOR_FILE))
    net = Actor(tuple(int(h) for h in stored.pop("hidden_sizes")), str(stored.pop("activation")), 2, (-1.0, -1.0), (1.0, 1.0),
                bool(stored.pop("layer_norm")))
    params = traverse_util.unflatten_dict({tuple(k.split("/")): v for k, v in stored.items()})
    apply = jax.jit(net.apply)
    return lambda obs: np.asarray(apply(params, jnp.asarray(obs, jnp.float64)), np.float64)


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists(ACTOR_FILE), reason="no trained actor committed")
def test_trained_gait_lands_on_mujoco(ours_free_run):
    """A trained swimmer_best actor driving Gymnasium's Swimmer-v5 for 1000 steps: each env
    step from Gymnasium's state matches as above, and the whole closed-loop episode run on
    the closed form (the actor acting on its own observations) stays within 1e-9 of C
    MuJoCo's. Measured: 1.2e-14 per step, 1.6e-13 over the closed loop, return 363.6; the
    gait keeps its joints inside their limits, so nothing amplifies the round-off."""
    act = load_actor()
    g = gymnasium.make("Swimmer-v5")
    obs, _ = g.reset(seed=0)
    data = g.unwrapped.data
    before, after, actions, limited, ret = [], [], [], 0, 0.0
    for _ in range(1000):
        a = act(obs)
        before.append(state(data))
        limited += c_env_step(MODEL, mj_data(MODEL, data.qpos, data.qvel), a)
        obs, r, _, _, _ = g.step(a)
        after.append(state(data))
        actions.append(a)
        ret += r
    before, after, actions = map(np.array, (before, after, actions))
    exact = converged_steps(before, actions)
    np.testing.assert_allclose(STEP(before, actions), exact, rtol=1e-12, atol=1e-12)
    assert ret > 300  # it is a real gait (Gymnasium's return)

    # Closed loop on the closed form alone, against C MuJoCo's converged closed loop.
    x = before[0].copy()
    d = mj_data(CONVERGED, x[:5], x[5:])
    worst = 0.0
    for _ in range(1000):
        a = act(np.concatenate([x[2:5], x[5:]]))
        x = STEP(x[None], a[None])[0]
        c_env_step(CONVERGED, d, act(np.concatenate([d.qpos[2:], d.qvel])))
        worst = max(worst, np.abs(x - state(d)).max())
    assert worst < 1e-9, worst


# --------------------------------------------------------------- other models, other code


def _write_xml(tmp_path, replacements) -> str:
    with open(DEFAULT_XML) as f:
        text = f.read()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "chain.xml"
    path.write_text(text)
    return str(path)


def test_constants_come_from_the_model(tmp_path):
    """A Swimmer with other masses, armature, gear, ranges, soft-limit parameters, fluid and
    timestep: 400 env steps along C MuJoCo's trajectory match as for the real one."""
    xml = _write_xml(
        tmp_path,
        [
            ('timestep="0.01"', 'timestep="0.005"'),
            ('density="4000"', 'density="2500"'),
            ('viscosity="0.1"', 'viscosity="0.3"'),
            ("armature='0.1'", "armature='0.25'"),
            ('gear="150.0"', 'gear="90.0"'),
            ('range="-100 100"', 'range="-40 55" solreflimit="0.05 1.5" solimplimit="0.8 0.99 0.01 0.3 3"'),
            ('<body name="back" pos="-1 0 0">\n          <geom density="1000" fromto="0 0 0 -1 0 0" size="0.1"',
             '<body name="back" pos="-1 0 0">\n          <geom density="700" fromto="0 0 0 -1.3 0 0" size="0.08"'),
        ],
    )
    model, converged = load_model(xml), load_model(xml, converged=True)
    chain = planar_chain.chain_from_model(model)
    assert chain.timestep == 0.005 and chain.armature == (0.25,) * 5 and chain.actuator_scale == (90.0, 90.0)
    rng = np.random.default_rng(7)
    d = mj_data(model, rng.uniform(-0.1, 0.1, 5), rng.uniform(-0.1, 0.1, 5))
    before, actions, limited = [], rng.uniform(-1, 1, (400, 2)), 0
    for a in actions:
        before.append(state(d))
        limited += c_env_step(model, d, a)
    before = np.array(before)
    exact = []
    for x, a in zip(before, actions):
        e = mj_data(converged, x[:5], x[5:])
        c_env_step(converged, e, a)
        exact.append(state(e))
    np.testing.assert_allclose(make_stepper(model)(before, actions), np.array(exact), rtol=1e-12, atol=1e-12)
    assert limited >= 20


@pytest.mark.slow
def test_unrolled_program_is_the_same_physics():
    """``unroll=True`` (straight-line code, what a GPU gets): one mj_step from 256 random
    states, limits included, against C MuJoCo."""
    qpos, qvel, ctrl = random_states(np.random.default_rng(3), 256)
    ours = make_stepper(MODEL, n_steps=1, unroll=True)(np.concatenate([qpos, qvel], 1), ctrl)
    for i in range(256):
        d = mj_data(CONVERGED, qpos[i], qvel[i])
        d.ctrl[:] = ctrl[i]
        mujoco.mj_step(CONVERGED, d)
        np.testing.assert_allclose(ours[i], state(d), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "replacements, match",
    [
        ([("armature='0.1'", "armature='0.1' damping='0.5'")], "dof_damping"),
        ([('conaffinity="0" condim="1" contype="0"', 'conaffinity="1" condim="1" contype="1"')], "collide"),
        ([('type="hinge"/>\n        <body name="back"', 'type="slide"/>\n        <body name="back"')], "joint 3"),
        ([('<body name="back" pos="-1 0 0">', '<body name="back" pos="-1 0 0" euler="0 0 30">')], "rotated"),
        ([('viscosity="0.1"', 'viscosity="0.1" wind="1 0 0"')], "wind"),
        ([('integrator="RK4"', 'integrator="Euler"')], "RK4"),
        ([('<motor ctrllimited="true" ctrlrange="-1 1" gear="150.0" joint="motor1_rot"/>',
           '<position ctrllimited="true" ctrlrange="-1 1" kp="10" joint="motor1_rot"/>')], "actuator 0"),
    ],
)
def test_refuses_models_outside_the_family(tmp_path, replacements, match):
    """Each change takes the model outside what the closed form computes: one line saying
    what, pointing at MJX (which accepts these models)."""
    model = mujoco.MjModel.from_xml_path(_write_xml(tmp_path, replacements))
    with pytest.raises(ValueError, match=match) as info:
        planar_chain.chain_from_model(model)
    assert "MJX" in str(info.value) and "\n" not in str(info.value)


def test_swimmer_physics_is_one_option():
    """``Swimmer-v5`` picks its physics program by one option, not by registry ids: on a CPU
    ``auto`` is the closed form; ``physics="mjx"`` is the same environment on MJX, known to the
    config and evaluated against the same Gymnasium environment; the ids of earlier versions
    (``mjx:Swimmer-v5``, ``kernel:Swimmer-v5``) are refused with one line naming the new form."""
    import envs
    from ddpg_jax import Config
    from ddpg_jax.config import ConfigError

    env = Swimmer()
    assert env.physics == "closed_form" and env.chain == planar_chain.chain_from_model(env.mj_model)
    assert envs.make("Swimmer-v5")[0].physics == "closed_form"
    assert "chosen by physics='auto'" in envs.describe_physics(env) and "XLA" in envs.describe_physics(env)
    mjx_env, params = envs.make("Swimmer-v5", physics="mjx", max_episode_steps=50)
    assert mjx_env.physics == "mjx" and params.max_steps_in_episode == 50
    assert Config(env="Swimmer-v5", physics="mjx").physics == "mjx"
    assert not [name for name in envs.REGISTRY if ":" in name]  # prefixes name sources (gymnax:, brax:) again
    for old, physics in (("mjx:Swimmer-v5", "mjx"), ("kernel:Swimmer-v5", "kernel")):
        with pytest.raises(ValueError, match=f"is now env='Swimmer-v5' with physics='{physics}'") as info:
            envs.make(old)
        assert "\n" not in str(info.value)
        with pytest.raises(ConfigError, match=f"with physics='{physics}'"):
            Config(env=old)
    with pytest.raises(ConfigError, match="has one physics program"):
        Config(env="MountainCarContinuous-v0", physics="mjx")


# ------------------------------------------------------------- the Pallas kernel


@pytest.mark.slow
def test_kernel_is_the_same_physics_as_the_straight_line_program():
    """``step_kernel`` (one Pallas kernel, here in Pallas' interpreter) runs the straight-line
    program's arithmetic: one env step from 300 random states, limits included, the same to
    round-off at batch shapes (), (300,) and (20, 15), and under nested vmap (the trainer's
    per-env call); and against C MuJoCo."""
    qpos, qvel, ctrl = random_states(np.random.default_rng(5), 300)
    chain = planar_chain.chain_from_model(MODEL)
    q, v, u = (jnp.asarray(x, jnp.float64) for x in (qpos, qvel, ctrl))
    ref_q, ref_v = jax.jit(lambda q, v, u: planar_chain.step(chain, q, v, u, FRAME_SKIP, unroll=True))(q, v, u)
    kernel = jax.jit(lambda q, v, u: planar_chain.step_kernel(chain, q, v, u, FRAME_SKIP, interpret=True))
    for shape in [(300,), (20, 15)]:
        got_q, got_v = kernel(q.reshape(*shape, 5), v.reshape(*shape, 5), u.reshape(*shape, 2))
        assert got_q.shape == (*shape, 5) and got_v.shape == (*shape, 5)
        np.testing.assert_allclose(got_q.reshape(300, 5), ref_q, rtol=0, atol=1e-13)
        np.testing.assert_allclose(got_v.reshape(300, 5), ref_v, rtol=0, atol=1e-13)
    one_q, _ = kernel(q[7], v[7], u[7])
    np.testing.assert_allclose(one_q, ref_q[7], rtol=0, atol=1e-13)
    nested = jax.jit(jax.vmap(jax.vmap(lambda q, v, u: planar_chain.step_kernel(chain, q, v, u, FRAME_SKIP, interpret=True))))
    vm_q, vm_v = nested(q.reshape(20, 15, 5), v.reshape(20, 15, 5), u.reshape(20, 15, 2))
    np.testing.assert_allclose(vm_q.reshape(300, 5), ref_q, rtol=0, atol=1e-13)
    np.testing.assert_allclose(vm_v.reshape(300, 5), ref_v, rtol=0, atol=1e-13)

    limited = 0
    for i in range(0, 300, 10):  # and it is MuJoCo's env step
        d = mj_data(CONVERGED, qpos[i], qvel[i])
        limited += c_env_step(CONVERGED, d, ctrl[i])
        np.testing.assert_allclose(np.concatenate([vm_q.reshape(300, 5)[i], vm_v.reshape(300, 5)[i]]), state(d),
                                   rtol=1e-11, atol=1e-11)
    assert limited >= 10


@pytest.mark.slow
def test_kernel_lowers_to_one_triton_kernel_for_a_gpu(monkeypatch):
    """Without a GPU, lower the float32 program for CUDA: the env step, batched and under
    nested vmap, is one Triton kernel and nothing else of consequence (the reshapes and
    pads around it are copies)."""
    export = pytest.importorskip("jax.export")
    monkeypatch.setattr(planar_chain, "_backend", lambda: "gpu")  # traced as for a GPU: what export lowers for
    chain = planar_chain.chain_from_model(MODEL)
    check = [export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")]
    with jax.enable_x64(False):
        programs = {
            "batched": (lambda q, v, u: planar_chain.step_kernel(chain, q, v, u, FRAME_SKIP, interpret=False), (4096,)),
            "nested vmap": (jax.vmap(jax.vmap(lambda q, v, u: planar_chain.step_kernel(chain, q, v, u, FRAME_SKIP,
                                                                                  interpret=False))), (16, 8)),
        }
        for name, (fn, batch) in programs.items():
            args = [jax.ShapeDtypeStruct((*batch, n), jnp.float32) for n in (5, 5, 2)]
            module = export.export(jax.jit(fn), platforms=["cuda"], disabled_checks=check)(*args).mlir_module()
            assert module.count("stablehlo.custom_call") == 1 and "__gpu$xla.gpu.triton" in module, name
            assert "__nv_cosf" in module and "__nv_sinf" in module, name  # float32 libdevice, the physics inside
            # the vmapped envs join the kernel's blocks (128 envs a program), not a grid axis per vmap
            assert f"grid_x = {math.prod(batch) // planar_chain.KERNEL_BLOCK} : i32, grid_y = 1 : i32, grid_z = 1" in module, name


@pytest.mark.slow
def test_the_kernel_holds_one_copy_of_the_dynamics(monkeypatch):
    """The kernel loops over the frame skip and the RK4 stages: lowered for CUDA its module is a fraction of the
    straight-line kernel's (16 copies of the dynamics at a frame skip of 4), whose Triton compile is far longer
    (benchmarks/RESULTS.md)."""
    export = pytest.importorskip("jax.export")
    monkeypatch.setattr(planar_chain, "_backend", lambda: "gpu")
    chain = planar_chain.chain_from_model(MODEL)
    check = [export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")]
    sizes = {}
    with jax.enable_x64(False):
        args = [jax.ShapeDtypeStruct((4096, n), jnp.float32) for n in (5, 5, 2)]
        for unroll in (None, True):  # the kernel as every caller gets it, and the straight line
            kwargs = {} if unroll is None else {"unroll": unroll}
            fn = jax.jit(lambda q, v, u, kwargs=kwargs: planar_chain.step_kernel(chain, q, v, u, FRAME_SKIP, **kwargs))
            sizes[unroll] = len(export.export(fn, platforms=["cuda"], disabled_checks=check)(*args).mlir_module())
    assert sizes[None] * 4 < sizes[True], sizes


@pytest.mark.slow
def test_kernel_edges_are_steps():
    """What ``step`` takes, ``step_kernel`` takes alike: no envs (shape kept, no kernel
    launched), batch shapes that broadcast (one state, many controls), and float32 mixed with
    float64, which gives float64 as ``step`` does rather than falling to ``qpos``'s dtype (the
    kernel promotes its inputs before it computes: ``step`` on the promoted inputs)."""
    chain = planar_chain.chain_from_model(MODEL)
    qpos, qvel, ctrl = random_states(np.random.default_rng(8), 6)
    kernel = lambda q, v, u: planar_chain.step_kernel(chain, q, v, u, FRAME_SKIP, interpret=True)  # noqa: E731
    ref = lambda q, v, u: planar_chain.step(chain, q, v, u, FRAME_SKIP, unroll=True)  # noqa: E731  (straight-line: it promotes)

    empty = kernel(jnp.zeros((0, 5)), jnp.zeros((0, 5)), jnp.zeros((0, 2)))
    assert [x.shape for x in empty] == [(0, 5), (0, 5)]
    assert "pallas_call" not in str(jax.make_jaxpr(kernel)(jnp.zeros((0, 5)), jnp.zeros((0, 5)), jnp.zeros((0, 2))))

    q1, v1, us = jnp.asarray(qpos[0]), jnp.asarray(qvel[0]), jnp.asarray(ctrl)  # [5], [5], [6, 2]
    got, want = kernel(q1, v1, us), ref(q1, v1, us)
    for a, b in zip(got, want):
        assert a.shape == b.shape == (6, 5)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)

    q32 = jnp.asarray(qpos, jnp.float32)
    got = kernel(q32, jnp.asarray(qvel), jnp.asarray(ctrl))
    assert [x.dtype for x in ref(q32, jnp.asarray(qvel), jnp.asarray(ctrl))] == [jnp.float64] * 2  # what step returns
    want = ref(q32.astype(jnp.float64), jnp.asarray(qvel), jnp.asarray(ctrl))  # the kernel promotes its inputs first
    for a, b in zip(got, want):
        assert a.dtype == jnp.float64
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_the_kernel_off_a_gpu_refuses_in_one_line():
    """Asked for by name where it cannot run, the kernel never runs Pallas' interpreter
    unasked: ``step_kernel`` and ``Swimmer(physics="kernel")`` refuse in one line, which says
    how to get the interpreter (an explicit flag) or the XLA program."""
    chain = planar_chain.chain_from_model(MODEL)
    with pytest.raises(planar_chain.KernelUnavailable, match="interpret=True") as info:
        planar_chain.step_kernel(chain, jnp.zeros(5), jnp.zeros(5), jnp.zeros(2), FRAME_SKIP)
    assert "\n" not in str(info.value)
    with pytest.raises(planar_chain.KernelUnavailable, match="no GPU.*physics='auto'") as info:
        Swimmer(physics="kernel")
    assert "\n" not in str(info.value)
    assert Swimmer(physics="kernel", interpret=True).physics == "kernel"
    with pytest.raises(ValueError, match="needs physics='kernel'"):
        Swimmer(interpret=True)


class FakeGPU:
    """What ``resolve_physics`` reads of a device: a GPU of a given compute capability."""

    platform = "gpu"

    def __init__(self, capability: str):
        self.compute_capability, self.device_kind = capability, f"Fake GPU sm_{capability.replace('.', '')}"

    def __str__(self):
        return f"fake-gpu:{self.compute_capability}"


@pytest.fixture
def fresh_choices(monkeypatch):
    from envs import swimmer

    monkeypatch.setattr(swimmer, "_AUTO_CHOICES", {})  # physics="auto" probes once per process: forget earlier probes
    monkeypatch.setattr(swimmer, "warp_unavailable_reason", lambda: "no module named 'warp'")  # unless a test installs it
    return swimmer


def _auto_on(device, swimmer) -> tuple[str, list]:
    import warnings

    chain = planar_chain.chain_from_model(MODEL)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        physics = swimmer.resolve_physics("auto", chain, FRAME_SKIP, device=device)
        again = swimmer.resolve_physics("auto", chain, FRAME_SKIP, device=device)  # decided once: no second warning
    assert again == physics
    return physics, [w for w in caught if issubclass(w.category, swimmer.PhysicsFallbackWarning)]


@pytest.mark.parametrize("warp", [False, True], ids=["without warp", "with warp"])
@pytest.mark.parametrize("gpu", ["9.0, kernel matches", "9.0, probe fails", "9.0, no Triton", "7.5"])
def test_auto_on_a_gpu_is_the_kernel_where_it_runs_else_mujoco_warp_else_the_xla_closed_form(gpu, warp, fresh_choices,
                                                                                             monkeypatch):
    """``physics="auto"`` on a GPU steps the one-kernel closed form wherever it can run and its
    probe finds it compiling and matching, silently; else MuJoCo Warp where it is installed
    (Colab's T4: silently; a Hopper whose kernel failed its probe: one warning line with why);
    else the XLA closed form, with one warning line saying what it costs and what to do."""
    swimmer = fresh_choices
    if warp:
        monkeypatch.setattr(swimmer, "warp_unavailable_reason", lambda: None)
    probes = []
    probe = {"9.0, probe fails": "the kernel failed to compile (CompilationError: ptxas)"}.get(gpu)
    monkeypatch.setattr(planar_chain, "kernel_probe_failure", lambda *a, **k: probes.append(1) or probe)
    if gpu == "9.0, no Triton":
        monkeypatch.setattr(planar_chain, "_import_pallas_triton", lambda: (_ for _ in ()).throw(ImportError("no triton")))
    device = FakeGPU(gpu.split(",")[0])
    physics, warned = _auto_on(device, swimmer)
    reason = swimmer.auto_choice(device, planar_chain.chain_from_model(MODEL), FRAME_SKIP)[1]  # what config.json keeps
    messages = [str(w.message) for w in warned]
    assert all("\n" not in m for m in messages) and len(probes) == (1 if gpu.startswith("9.0,") and "Triton" not in gpu else 0)
    if gpu == "9.0, kernel matches":
        assert (physics, messages) == ("kernel", []) and "compiled and matched" in reason
    elif warp:
        assert physics == "mjx_warp" and "MuJoCo Warp runs instead" in reason
        assert len(messages) == (1 if gpu == "9.0, probe fails" else 0)
        assert all("CompilationError: ptxas" in m for m in messages)
    else:
        assert physics == "closed_form" and len(messages) == 1 and "XLA closed form runs instead" in reason
        assert "ddpg-jax[warp]" in messages[0] and "JAX_PLATFORMS=cpu" in messages[0] and "launch-bound" in messages[0]
        assert "docs/swimmer-physics.md" in messages[0]  # where its step times are
        assert ("capability 7.5" in messages[0]) == (gpu == "7.5")


def test_the_kernels_probe_says_whether_it_compiles_and_matches_the_xla_program(monkeypatch):
    """The probe compares the kernel on the default device with the XLA program on the CPU: the kernel's own arithmetic
    (here in Pallas' interpreter) passes; a wrong result or a failed compile is one line saying which."""
    chain, real = planar_chain.chain_from_model(MODEL), planar_chain.step_kernel
    with jax.enable_x64(False):
        monkeypatch.setattr(planar_chain, "step_kernel", lambda *a, **k: real(*a, **k, interpret=True))
        assert planar_chain.kernel_probe_failure(chain, FRAME_SKIP) is None
        monkeypatch.setattr(planar_chain, "step_kernel", lambda *a, **k: tuple(x + 0.01 for x in real(*a, **k, interpret=True)))
        assert "its qpos differs from the XLA program's" in planar_chain.kernel_probe_failure(chain, FRAME_SKIP)

        def fails(*a, **k):
            raise RuntimeError("Triton: out of resources\nmore lines")

        monkeypatch.setattr(planar_chain, "step_kernel", fails)
        assert planar_chain.kernel_probe_failure(chain, FRAME_SKIP) == "the kernel failed to compile (RuntimeError: Triton: out of resources)"


def test_the_registry_offers_every_physics_the_swimmer_takes():
    import envs
    from envs import swimmer

    assert envs.REGISTRY["Swimmer-v5"].physics == tuple(p for p in swimmer.PHYSICS_CHOICES if p != "auto")


def test_mjx_warp_asked_for_where_warp_is_missing_is_one_line(fresh_choices):
    with pytest.raises(planar_chain.KernelUnavailable, match=r"physics='mjx_warp' cannot run here: .*ddpg-jax\[warp\]"):
        fresh_choices.resolve_physics("mjx_warp", planar_chain.chain_from_model(MODEL), FRAME_SKIP)


def test_the_kernel_is_taken_by_name_where_it_can_run_and_refused_in_one_line_where_not(fresh_choices):
    chain = planar_chain.chain_from_model(MODEL)
    assert fresh_choices.resolve_physics("kernel", chain, FRAME_SKIP, device=FakeGPU("9.0")) == "kernel"
    with pytest.raises(planar_chain.KernelUnavailable, match=r"compute capability 7.5; Triton needs 8.0"):
        fresh_choices.resolve_physics("kernel", chain, FRAME_SKIP, device=FakeGPU("7.5"))
    assert fresh_choices.resolve_physics("auto", chain, FRAME_SKIP, device=jax.devices("cpu")[0]) == "closed_form"


@pytest.mark.slow
def test_the_trainer_runs_on_the_kernel():
    """The kernel in the trainer (the env step inside vmaps over envs and agents, inside the
    scan and the warm-up conds; Pallas' interpreter on a CPU): the same evaluations as the
    default program, to float32 round-off (the two programs order a few float32 operations
    differently)."""
    from ddpg_jax import Config, make_population, make_train
    from ddpg_jax.driver import run_population

    returns = {}
    with jax.enable_x64(False):
        config = Config(env="Swimmer-v5", total_steps=100, eval_every=100, hidden_sizes=(8, 8), batch_size=16, buffer_size=100,
                        learning_starts=32, eval_episodes=1, max_episode_steps=50, num_envs=2)
        for physics in ("closed_form", "kernel"):
            env = Swimmer(physics=physics, interpret=physics == "kernel")
            trainer = make_train(config, env=env, env_params=env.default_params.replace(max_steps_in_episode=50))
            returns[physics] = run_population(config, make_population(config, seeds=2), trainer=trainer).evaluations["return"]
    assert np.all(returns["closed_form"] != 0)
    np.testing.assert_allclose(returns["kernel"], returns["closed_form"], rtol=1e-3, atol=1e-3)


def test_a_run_recorded_under_an_old_env_id_is_read_with_its_physics():
    """config.json of a run made with ``env="mjx:Swimmer-v5"`` (an earlier version) resumes and evaluates as Swimmer-v5 on MJX."""
    from ddpg_jax import Config, renamed

    old = {**Config().to_dict(), "env": "mjx:Swimmer-v5"}
    del old["physics"]  # that version had no such field
    migrated = renamed.migrate_config(old)
    assert (migrated["env"], migrated["physics"]) == ("Swimmer-v5", "mjx")
    assert Config(**{**migrated, "hidden_sizes": tuple(migrated["hidden_sizes"])}).physics == "mjx"
