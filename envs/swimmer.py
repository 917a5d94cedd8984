"""Gymnasium's ``Swimmer-v5``, step for step as Gymnasium's, on two physics engines.

Gymnasium's reference is ``gymnasium/envs/mujoco/swimmer_v5.py`` on top of
``mujoco_env.py``, wrapped in ``TimeLimit(max_episode_steps=1000)``. Per env step:

    ctrl       = action                        # raw; MuJoCo clamps it to ctrlrange [-1, 1]
    4 x mj_step                                # frame_skip=4, RK4, timestep 0.01 -> dt = 0.04
    x_velocity = (qpos_after[0] - qpos_before[0]) / dt
    reward     = forward_reward_weight * x_velocity - ctrl_cost_weight * sum(action**2)
    obs        = concat(qpos[2:], qvel)         # 8 values (10 with the positions)
    terminated = False                          # truncated at 1000 steps by the time limit

and a reset draws ``qpos = init_qpos + U(-0.1, 0.1)``, ``qvel = init_qvel + U(-0.1, 0.1)``
(uniform for both) and calls ``mj_forward``.

Physics
-------
The model is ``envs/assets/swimmer.xml``, Gymnasium's file vendored unmodified: RK4, fluid
forces (``density=4000``, ``viscosity=0.1``, the default *inertia-box* model, which is
what makes the swimmer swim), two motor hinges limited to +-100 degrees. ``physics``
picks the program that steps it (``Config(physics=...)``, ``envs.make(..., physics=...)``);
everything else (reset, reward, observation, info, the gymnax and Brax faces) is shared.

* ``"closed_form"``: :mod:`envs.planar_chain`, MuJoCo's equations for this planar chain
  written out in scalar arithmetic, every constant read from the compiled ``MjModel``, the
  joint limits solved exactly, compiled by XLA. On a CPU a Swimmer then costs about what a
  MountainCar costs; on a GPU XLA splits its env step into over a thousand small kernels,
  so there it is launch-bound. The state is :class:`ChainData` (``qpos``, ``qvel``). Its
  models are the planar chains that :func:`envs.planar_chain.validate_chain_model` accepts.
* ``"kernel"``: the same closed form, the same state, as one Pallas (Triton) kernel per
  env step (:func:`envs.planar_chain.step_kernel`): for NVIDIA GPUs of compute capability
  8.0 or newer.
* ``"auto"`` (the default): on a GPU the kernel where it compiles and matches the XLA
  program on a few states, else MuJoCo Warp if ``warp-lang`` is installed (Colab's T4),
  else the XLA closed form, with one warning line (:func:`auto_choice`). Anywhere else the
  XLA closed form.
* ``"mjx"``: MuJoCo MJX's JAX backend, the general path for any MuJoCo model. The state
  is an ``mjx.Data``. ``mjx.step`` dispatches ``integrator="RK4"`` to
  ``forward.rungekutta4`` (C's tableau and ``mj_advance``), ``passive.passive`` adds the
  inertia-box fluid model, ``fwd_actuation`` clamps ``ctrl``, the limits go through MJX's
  Newton solver. What MJX gets wrong *silently* is the other fluid model: it ignores
  ``geom_fluid`` and always uses the inertia box, so :func:`validate_model` refuses a geom
  with ``fluidshape="ellipsoid"``, and a model whose integrator is not RK4. It is pinned
  to MJX's JAX backend (``impl="jax"``), which the parity tests cover.
* ``"mjx_warp"``: the same MJX calls on MuJoCo Warp (``impl="warp"``; ``pip install
  "ddpg-jax[warp]"``), NVIDIA's engine for MuJoCo models on GPUs (compute capability 7.5
  and newer), which also runs on a CPU. It differs from C MuJoCo in three ways: float32
  only (under ``jax_enable_x64`` too), a solver tolerance clamped to at least 1e-6 (C
  MuJoCo's default is 1e-8), and on a GPU its reductions are not deterministic unless
  ``opt.deterministic`` is set (MuJoCo 4.2+). The Swimmer has no contacts, so its
  constraint rows are the two joint limits (``njmax``).

``tests/test_swimmer.py`` checks both against CPU ``mujoco.mj_step`` and
``gymnasium.make("Swimmer-v5")`` in float64, and measures their float32 drift side by side;
``benchmarks/env_throughput.py`` times both against Gymnasium.

Two front ends share one implementation of the math (:class:`Swimmer`'s
``reset_data`` / ``physics_step`` / ``obs_from_data``):

* :class:`Swimmer`, a gymnax ``Environment`` (gymnax >= 1.0 API, like
  ``envs/mountain_car.py``), for ``jax.vmap``/``lax.scan`` training loops;
* :class:`SwimmerBrax`, a ``brax.envs.base.Env`` registered as
  ``"ddpg_jax_swimmer"`` in brax's environment registry.

Precision follows JAX: float32 by default, float64 under ``jax_enable_x64``. The closed
form computes in the precision of its inputs. The MJX model is put on the device when
the environment is built, in the precision active then, and that environment refuses to
be traced in the other one (mixing a float64 model with float32 data, or the reverse,
silently changes precision). With JAX 0.10.2, tracing MJX in one precision after the
other in the same process also needs ``jax.clear_caches()`` in between: a JAX tracing
cache misses the x64 flag and the second trace fails to lower (``func.call op operand
type mismatch``).
"""

from __future__ import annotations

import functools
import os
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from envs import planar_chain
from envs.base import EnvWarning, gymnax_base, without_optional_backend_noise

environment, spaces = gymnax_base()  # gymnax's base class and spaces, without gymnax's package import

with without_optional_backend_noise():
    from brax.envs import base as brax_base
    from brax.envs import register_environment
    from mujoco import mjx

DEFAULT_XML = os.path.join(os.path.dirname(os.path.abspath(__file__)), "assets", "swimmer.xml")
"""Path of the vendored, unmodified Gymnasium ``swimmer.xml``."""

PHYSICS = ("closed_form", "mjx", "mjx_warp")
"""The engines a :class:`Swimmer` can step with (see the module docstring)."""

PHYSICS_CHOICES = ("auto", "closed_form", "kernel", "mjx", "mjx_warp")
"""What ``Swimmer(physics=...)`` takes: an engine, the closed form's one-kernel program, or ``auto``."""

MJX_IMPL = {"mjx": "jax", "mjx_warp": "warp"}
"""The MJX backend (``impl``) of each MJX physics."""


class PhysicsFallbackWarning(EnvWarning):
    """``physics="auto"`` on a GPU could not run its first choice, the one-kernel closed form (its probe failed), or
    runs the launch-bound XLA closed form (neither the kernel nor MuJoCo Warp can run)."""


_AUTO_CHOICES: dict = {}  # str(device) -> (physics, reason): decided (and warned) once per process


def warp_unavailable_reason() -> str | None:
    """Why MJX's Warp backend cannot be used here (``warp-lang`` missing, or an MJX without it), or None if it can."""
    try:
        import warp  # noqa: F401

        from mujoco.mjx import warp as _mjx_warp  # noqa: F401  MJX's bundled MuJoCo Warp (mujoco-mjx >= 3.3)
    except Exception as error:  # ImportError, or warp failing to load its library
        return f"MJX's Warp backend cannot be imported ({type(error).__name__}: {(str(error).splitlines() or [''])[0][:120]})"
    return None


def auto_choice(device=None, chain=None, frame_skip: int = 4) -> tuple[str, str]:
    """What ``physics="auto"`` picks on ``device`` and why, in one phrase (``config.json`` keeps both).

    On a GPU, in this order: the one-kernel closed form wherever it can run (compute
    capability 8.0+, Pallas' Triton backend) and :func:`~envs.planar_chain.kernel_probe_failure`
    finds it compiling and matching the XLA program; else MuJoCo Warp where it is installed;
    else the XLA closed form. The kernel is the fastest program measured on a GPU at every
    batch (``benchmarks/RESULTS.md``), so no timing is needed to prefer it. A kernel that
    should have run but failed its probe, and the XLA closed form (launch-bound on a GPU),
    each say so in one :class:`PhysicsFallbackWarning` per process. Anywhere else: the XLA
    closed form. The probe needs ``chain`` (without it the kernel is taken on capability alone).
    """
    device = jax.devices()[0] if device is None else device
    if device.platform != "gpu":
        return "closed_form", f"the closed form compiled by XLA is the fastest program on a {device.platform}"
    key = str(device)
    if key in _AUTO_CHOICES:
        return _AUTO_CHOICES[key]
    kind = getattr(device, "device_kind", device)
    why_not_kernel = planar_chain.kernel_unavailable_reason(device)
    probed = why_not_kernel is None and chain is not None
    if probed:
        why_not_kernel = planar_chain.kernel_probe_failure(chain, frame_skip, device)
    why_not_warp = warp_unavailable_reason()
    if why_not_kernel is None:
        choice = ("kernel", "the one-kernel closed form " + ("compiled and matched the XLA program" if probed else "can run here"))
    elif why_not_warp is None:
        choice = ("mjx_warp", f"the one-kernel closed form cannot run ({why_not_kernel}); MuJoCo Warp runs instead")
    else:
        choice = ("closed_form", f"neither the one-kernel closed form ({why_not_kernel}) nor MuJoCo Warp ({why_not_warp}) "
                                 "can run; the XLA closed form runs instead")
    import warnings

    if choice[0] == "closed_form":
        warnings.warn(f"Swimmer physics='auto' on {kind}: {choice[1]}, which is launch-bound on a GPU (its step "
                      "times: docs/swimmer-physics.md): install ddpg-jax[warp] for MuJoCo Warp, or train on the CPU with "
                      "JAX_PLATFORMS=cpu", PhysicsFallbackWarning, stacklevel=4)
    elif choice[0] == "mjx_warp" and probed:  # the kernel should have run here: say why it did not
        warnings.warn(f"Swimmer physics='auto' on {kind}: {choice[1]}", PhysicsFallbackWarning, stacklevel=4)
    _AUTO_CHOICES[key] = choice
    return choice


def resolve_physics(physics: str, chain, frame_skip: int, device=None) -> str:
    """The program ``physics`` names on ``device`` (JAX's first by default): ``closed_form``, ``kernel``, ``mjx`` or ``mjx_warp``.

    ``auto`` is :func:`auto_choice`'s: on a GPU the one-kernel closed form where it compiles
    and matches, else MuJoCo Warp where it is installed, else the XLA closed form (with one
    warning). ``kernel`` or ``mjx_warp`` asked for by name where it cannot run is an error.
    """
    if physics not in PHYSICS_CHOICES:
        raise ValueError(f"physics must be one of {PHYSICS_CHOICES}, got {physics!r}")
    if physics in ("closed_form", "mjx"):
        return physics
    if physics == "mjx_warp":
        if (reason := warp_unavailable_reason()) is not None:
            raise planar_chain.KernelUnavailable(f"physics='mjx_warp' cannot run here: {reason}; pip install \"ddpg-jax[warp]\"")
        return physics
    device = jax.devices()[0] if device is None else device
    if physics == "kernel":
        reason = planar_chain.kernel_unavailable_reason(device)
        if reason:
            raise planar_chain.KernelUnavailable(f"physics='kernel' cannot run here: {reason}; use physics='auto' or 'closed_form'")
        return "kernel"
    return auto_choice(device, chain, frame_skip)[0]


def validate_model(model: mujoco.MjModel) -> None:
    """Refuse a model that MJX's JAX backend would simulate differently from MuJoCo.

    Raises:
        ValueError: if any geom asks for the ellipsoid fluid model (MJX ignores
            ``geom_fluid`` and silently applies the inertia-box model instead), or if
            the integrator is not RK4 (the integrator Swimmer-v5 uses, and the one
            whose MJX implementation the parity tests cover).
    """
    # geom_fluid[:, 0] is fluidshape: 0 = none (body uses the inertia box), 1 = ellipsoid.
    ellipsoid = np.flatnonzero(model.geom_fluid[:, 0] != 0)
    if ellipsoid.size:
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(i)) or f"#{i}" for i in ellipsoid]
        raise ValueError(
            f"geoms {names} use fluidshape='ellipsoid'; MJX's JAX backend only implements "
            "the inertia-box fluid model and would silently apply that instead. Remove "
            "fluidshape (or set fluidshape='none') to use the inertia-box model."
        )
    if model.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4:
        got = mujoco.mjtIntegrator(model.opt.integrator).name
        raise ValueError(
            f"Swimmer expects integrator='RK4' (as Gymnasium's swimmer.xml), got {got}; "
            "the dynamics and the MJX parity checks assume RK4."
        )


@struct.dataclass
class ChainData:
    """The closed-form physics state: MuJoCo's ``qpos`` and ``qvel`` (all an RK4 step needs)."""

    qpos: jax.Array
    qvel: jax.Array


@struct.dataclass
class EnvState(environment.EnvState):
    """The physics state (:class:`ChainData` or ``mjx.Data``) and the env steps taken in the episode."""

    data: Any
    time: jax.Array


@struct.dataclass
class EnvParams(environment.EnvParams):
    """Gymnasium registers Swimmer-v5 with ``max_episode_steps=1000``."""

    max_steps_in_episode: int = 1000


class Swimmer(environment.Environment[EnvState, EnvParams]):
    """Gymnasium's ``Swimmer-v5`` as a pure-functional gymnax environment.

    Args:
        physics: ``"auto"`` (the default: the fastest correct program for the device,
            see :func:`resolve_physics`), ``"closed_form"`` (:mod:`envs.planar_chain`
            compiled by XLA, the fast exact path for planar chains on a CPU),
            ``"kernel"`` (the same closed form as one Pallas/Triton kernel per env step,
            :func:`envs.planar_chain.step_kernel`: NVIDIA GPUs of compute capability 8.0
            or newer) or ``"mjx"`` (MuJoCo MJX, for any model). The program chosen is
            ``self.physics``.
        unroll: ``closed_form`` only: trace the frame skip and RK4 stages as straight-line
            code (True: no loop conditions, the GPU default) or as loops over one copy of
            the dynamics (False: quick to compile, and the faster on a CPU). ``None``
            picks by JAX's default backend when the step is traced.
        interpret: ``kernel`` only: run the kernel in Pallas' interpreter, which works
            on any device (slow: for tests).
        xml_file: MJCF model; defaults to the vendored Gymnasium ``swimmer.xml``.
        frame_skip: MuJoCo steps per env step (``dt = frame_skip * timestep``).
        forward_reward_weight: weight of the forward velocity in the reward.
        ctrl_cost_weight: weight of ``sum(action**2)`` (raw action) in the reward.
        reset_noise_scale: half-width of the uniform reset noise on qpos and qvel.
        exclude_current_positions_from_observation: drop ``qpos[:2]`` (x, y).

    The keyword arguments are Gymnasium's (``gymnasium.make("Swimmer-v5", **kwargs)``)
    except ``default_camera_config``, which only concerns rendering.
    """

    def __init__(
        self,
        xml_file: str = DEFAULT_XML,
        frame_skip: int = 4,
        forward_reward_weight: float = 1.0,
        ctrl_cost_weight: float = 1e-4,
        reset_noise_scale: float = 0.1,
        exclude_current_positions_from_observation: bool = True,
        physics: str = "auto",
        unroll: bool | None = None,
        interpret: bool = False,
    ):
        super().__init__()
        if int(frame_skip) < 1:
            raise ValueError(f"frame_skip must be >= 1, got {frame_skip}")
        if physics not in PHYSICS_CHOICES:
            raise ValueError(f"physics must be one of {PHYSICS_CHOICES}, got {physics!r}")
        if interpret and physics != "kernel":
            raise ValueError(f"interpret=True runs the kernel in Pallas' interpreter; it needs physics='kernel', not {physics!r}")
        self.unroll = unroll
        self.interpret = bool(interpret)
        self.requested_physics = physics
        self.xml_file = str(xml_file)
        self.frame_skip = int(frame_skip)  # set before the physics is resolved: the kernel's probe steps it
        self.forward_reward_weight = float(forward_reward_weight)
        self.ctrl_cost_weight = float(ctrl_cost_weight)
        self.reset_noise_scale = float(reset_noise_scale)
        self.exclude_current_positions_from_observation = bool(exclude_current_positions_from_observation)

        self.mj_model = mujoco.MjModel.from_xml_path(self.xml_file)
        validate_model(self.mj_model)
        self.chain = None if physics in MJX_IMPL else planar_chain.chain_from_model(self.mj_model)
        # The interpreter runs anywhere; otherwise the device decides (and may refuse "kernel" or "mjx_warp").
        physics = "kernel" if self.interpret else resolve_physics(physics, self.chain, self.frame_skip)
        self.auto_reason = auto_choice(chain=self.chain, frame_skip=self.frame_skip)[1] if self.requested_physics == "auto" else None
        if physics in MJX_IMPL and physics != self.requested_physics:  # auto picked MuJoCo Warp: the closed form's checks hold
            self.chain = None
        self.physics = physics  # the program that steps: closed_form, kernel, mjx or mjx_warp
        self.engine = "mjx" if physics in MJX_IMPL else "closed_form"  # the state it steps: mjx.Data or ChainData
        if self.engine == "mjx":
            self.x64 = bool(jax.config.jax_enable_x64) and physics == "mjx"  # MuJoCo Warp computes in float32 only
            self.mjx_impl = MJX_IMPL[physics]
            self.mjx_model = mjx.put_model(self.mj_model, impl=self.mjx_impl)
            self._warp_template = None
            if self.mjx_impl == "warp":
                self._make_mjx_data()
        # Gymnasium: init_qpos/init_qvel are the state of a fresh MjData (qpos0, 0).
        data = mujoco.MjData(self.mj_model)
        self.init_qpos = data.qpos.copy()
        self.init_qvel = data.qvel.copy()
        # Same expression as MujocoEnv.dt, so the reward divides by the same float.
        self.dt = self.mj_model.opt.timestep * self.frame_skip
        self._obs_size = self.mj_model.nq + self.mj_model.nv - 2 * self.exclude_current_positions_from_observation

    def describe_physics(self) -> str:
        """One line naming the program that steps this Swimmer (the run's plan prints it, config.json keeps it)."""
        if self.physics == "kernel":
            program = "closed form, one Pallas/Triton kernel per env step" + (" (Pallas' interpreter)" if self.interpret else "")
        elif self.physics == "closed_form":
            unroll = jax.default_backend() != "cpu" if self.unroll is None else self.unroll  # as physics_step picks
            program = "closed form compiled by XLA" + (" (straight-line)" if unroll else " (loops)")
        elif self.physics == "mjx_warp":
            program = "MuJoCo Warp through MJX (float32)"
        else:
            program = "MuJoCo MJX"
        chosen = f"chosen by physics='auto': {self.auto_reason}" if self.auto_reason else "as asked"
        return f"physics={self.physics}: {program}; {chosen}"

    # ----------------------------------------------------------------- shared math
    # One implementation of the physics, reward and observation, used by both the
    # gymnax front end (step_env/reset_env) and the brax one (SwimmerBrax).

    def _check_precision(self) -> None:
        if self.physics == "mjx" and bool(jax.config.jax_enable_x64) != self.x64:
            built = "float64 (jax_enable_x64 on)" if self.x64 else "float32 (jax_enable_x64 off)"
            raise RuntimeError(
                f"this Swimmer's MJX model was built in {built} and must be used in the "
                "same precision; build a new Swimmer after changing jax_enable_x64."
            )

    def reset_data(self, key: jax.Array):
        """Gymnasium's ``reset_model``: uniform noise on qpos and qvel, then ``mj_forward``."""
        self._check_precision()
        key_qpos, key_qvel = jax.random.split(key)
        dtype = jnp.zeros(()).dtype  # float32, or float64 under jax_enable_x64
        data = ChainData(jnp.zeros(self.mj_model.nq, dtype), jnp.zeros(self.mj_model.nv, dtype))
        if self.engine == "mjx":
            data = self._make_mjx_data()
            dtype = data.qpos.dtype
        lo, hi = -self.reset_noise_scale, self.reset_noise_scale
        qpos = jnp.asarray(self.init_qpos, dtype) + jax.random.uniform(
            key_qpos, (self.mj_model.nq,), dtype, minval=lo, maxval=hi
        )
        qvel = jnp.asarray(self.init_qvel, dtype) + jax.random.uniform(
            key_qvel, (self.mj_model.nv,), dtype, minval=lo, maxval=hi
        )
        return self.set_state(data, qpos, qvel)

    def _make_mjx_data(self):
        if self.mjx_impl == "jax":
            return mjx.make_data(self.mj_model, impl="jax")
        if self._warp_template is None:  # made once, outside any trace: MuJoCo Warp's data must not be built under one
            # No contacts (the Swimmer's geoms collide with nothing); a row for each limited joint's limit.
            self._warp_template = mjx.make_data(self.mj_model, impl="warp", naconmax=0,
                                                njmax=max(1, int(np.sum(self.mj_model.jnt_limited))))
        return self._warp_template

    def set_state(self, data, qpos: jax.Array, qvel: jax.Array):
        """Gymnasium's ``MujocoEnv.set_state``: write qpos/qvel, then ``mj_forward``.

        ``mj_forward`` changes neither, so the closed-form state is the pair itself.
        """
        self._check_precision()
        dtype = data.qpos.dtype
        data = data.replace(qpos=jnp.asarray(qpos, dtype), qvel=jnp.asarray(qvel, dtype))
        return data if self.engine == "closed_form" else mjx.forward(self.mjx_model, data)

    def obs_from_data(self, data) -> jax.Array:
        """``concat(qpos[2:], qvel)``, or ``concat(qpos, qvel)`` with the positions."""
        qpos = data.qpos[2:] if self.exclude_current_positions_from_observation else data.qpos
        return jnp.concatenate([qpos, data.qvel])

    def physics_step(self, data, action: jax.Array) -> tuple[Any, jax.Array, dict[str, jax.Array]]:
        """One env step: ``frame_skip`` MuJoCo steps with ``ctrl = action``, reward and info.

        The raw action goes into ``ctrl`` (the physics clamps it to ``ctrlrange``, as
        MuJoCo does) and into the control cost, as in Gymnasium.
        """
        self._check_precision()
        action = jnp.asarray(action, data.qpos.dtype).reshape((self.mj_model.nu,))
        xy_before = data.qpos[:2]
        if self.engine == "closed_form":
            if self.physics == "kernel":
                qpos, qvel = planar_chain.step_kernel(self.chain, data.qpos, data.qvel, action, self.frame_skip, interpret=self.interpret)
            else:
                unroll = jax.default_backend() != "cpu" if self.unroll is None else self.unroll
                qpos, qvel = planar_chain.step(self.chain, data.qpos, data.qvel, action, self.frame_skip, unroll=unroll)
            data = data.replace(qpos=qpos, qvel=qvel)
        else:
            # fori_loop, not a Python loop: the (large) RK4 step body is traced and
            # compiled once, and stays one loop under vmap/scan.
            data = data.replace(ctrl=action)
            data = jax.lax.fori_loop(0, self.frame_skip, lambda _, d: mjx.step(self.mjx_model, d), data)
        xy_after = data.qpos[:2]
        xy_velocity = (xy_after - xy_before) / self.dt
        reward_forward = self.forward_reward_weight * xy_velocity[0]
        ctrl_cost = self.ctrl_cost_weight * jnp.sum(jnp.square(action))
        reward = reward_forward - ctrl_cost
        info = {
            "x_position": xy_after[0],
            "y_position": xy_after[1],
            "distance_from_origin": jnp.linalg.norm(xy_after),
            "x_velocity": xy_velocity[0],
            "y_velocity": xy_velocity[1],
            "reward_forward": reward_forward,
            "reward_ctrl": -ctrl_cost,
        }
        return data, reward, info

    # ---------------------------------------------------------------- gymnax API

    @property
    def default_params(self) -> EnvParams:
        return EnvParams()

    @functools.partial(jax.jit, static_argnames=("self",))
    def step(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams | None = None):
        """gymnax's ``Environment.step`` (auto-reset on termination or truncation), with MJX's state merged by
        ``mjx.Data.where``: MuJoCo Warp's data has fields without a batch axis, which a leaf-by-leaf select would
        give one."""
        if self.engine != "mjx" or not hasattr(state.data, "where"):  # mjx.Data.where: mujoco-mjx >= 3.3.6
            return super().step(key, state, action, params)
        params = self.default_params if params is None else params
        key_step, key_reset = jax.random.split(key)
        obs_st, state_st, reward, terminated, info = self.step_env(key_step, state, action, params)
        truncated = self.is_truncated(state_st, params)
        done = jnp.logical_or(terminated, truncated)
        obs_re, state_re = self.reset_env(key_reset, params)
        state = EnvState(data=state_st.data.where(done, state_re.data), time=jax.lax.select(done, state_re.time, state_st.time))
        obs = jax.lax.select(done, obs_re, obs_st)
        return obs, state, reward, terminated, truncated, {**info, "terminated": terminated, "truncated": truncated,
                                                            "final_observation": obs_st}

    def step_env(
        self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, dict[str, Any]]:
        del key, params  # deterministic dynamics; the time limit is gymnax's truncation
        data, reward, info = self.physics_step(state.data, action)
        state = EnvState(data=data, time=state.time + 1)
        return self.get_obs(state), state, reward, jnp.bool_(False), info

    def reset_env(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        del params
        state = EnvState(data=self.reset_data(key), time=jnp.int32(0))
        return self.get_obs(state), state

    def get_obs(self, state: EnvState, params: EnvParams | None = None, key=None) -> jax.Array:
        return self.obs_from_data(state.data)

    def is_terminated(self, state: EnvState, params: EnvParams) -> jax.Array:
        return jnp.bool_(False)  # Swimmer never terminates

    @property
    def name(self) -> str:
        return "Swimmer-v5"

    @property
    def num_actions(self) -> int:
        return self.mj_model.nu

    @property
    def observation_size(self) -> int:
        return self._obs_size

    def action_space(self, params: EnvParams | None = None) -> spaces.Box:
        # Gymnasium: Box(ctrlrange[:, 0], ctrlrange[:, 1], float32).
        low, high = self.mj_model.actuator_ctrlrange.astype(np.float32).T
        return spaces.Box(low=jnp.asarray(low), high=jnp.asarray(high), shape=(self.mj_model.nu,), dtype=jnp.float32)

    def observation_space(self, params: EnvParams | None = None) -> spaces.Box:
        return spaces.Box(-jnp.inf, jnp.inf, shape=(self._obs_size,), dtype=jnp.float32)


class SwimmerBrax(brax_base.Env):
    """``Swimmer-v5`` as a brax environment, sharing :class:`Swimmer`'s math.

    ``State.pipeline_state`` is the physics state (:class:`ChainData`, or the ``mjx.Data``
    with ``physics="mjx"``); ``backend`` is the physics' name; ``metrics`` carries Gymnasium's
    info entries (``x_position``, ``x_velocity``, ``reward_forward``, ``reward_ctrl``,
    ...). ``done`` is always 0: the swimmer never terminates, and episode length is
    left to brax's ``EpisodeWrapper`` (use ``episode_length=1000``) as brax does for
    its own environments. The same key gives the same initial state as
    ``Swimmer.reset_env``. Constructor arguments are :class:`Swimmer`'s; the wrapped
    :class:`Swimmer` is ``self.swimmer``.
    """

    def __init__(self, **kwargs: Any):  # Swimmer's arguments and defaults, kept in one place
        self.swimmer = Swimmer(**kwargs)

    def reset(self, rng: jax.Array) -> brax_base.State:
        data = self.swimmer.reset_data(rng)
        zero = jnp.zeros((), data.qpos.dtype)
        # The step's metrics with zero values, so reset and step states have one structure.
        metrics = dict.fromkeys(
            ("x_position", "y_position", "distance_from_origin", "x_velocity", "y_velocity", "reward_forward", "reward_ctrl"),
            zero,
        )
        xy = data.qpos[:2]
        metrics.update(x_position=xy[0], y_position=xy[1], distance_from_origin=jnp.linalg.norm(xy))
        return brax_base.State(
            pipeline_state=data, obs=self.swimmer.obs_from_data(data), reward=zero, done=zero, metrics=metrics
        )

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        data, reward, info = self.swimmer.physics_step(state.pipeline_state, action)
        metrics = {**state.metrics, **info}
        return state.replace(
            pipeline_state=data,
            obs=self.swimmer.obs_from_data(data),
            reward=reward,
            done=jnp.zeros_like(state.done),
            metrics=metrics,
        )

    @property
    def observation_size(self) -> int:
        return self.swimmer.observation_size

    @property
    def action_size(self) -> int:
        return self.swimmer.num_actions

    @property
    def backend(self) -> str:
        return self.swimmer.physics  # closed_form, kernel or mjx

    @property
    def dt(self) -> float:
        return self.swimmer.dt


register_environment("ddpg_jax_swimmer", SwimmerBrax)
