"""MuJoCo's physics for a planar chain, in closed form and pure JAX: the fast Swimmer.

Gymnasium's ``swimmer.xml`` is a planar chain: a root body on a slide x, a slide y and a
hinge about z, then one hinge about z per further body, with capsules in a viscous fluid
and two limited motor joints. For such a model everything ``mj_step`` does has a short
closed form, and this module evaluates it with scalar arithmetic only: no ``jnp.linalg``,
no small matmuls. Compiled by XLA (:func:`step`) it is fast on a CPU; on a GPU XLA still
splits an env step into well over a thousand small kernels, each launched on its own
(``benchmarks/RESULTS.md`` has what that costs), so :func:`step_kernel` runs the same scalar
code as one Pallas kernel per env step instead.

What is computed, each as MuJoCo's computation chapter and engine sources define it
(file names are ``src/engine/`` of MuJoCo):

* **kinematics**: body ``b`` turns by ``alpha_b = q[2] + ... + q[2+b]``; its inertial
  frame sits at ``body_ipos`` in the body frame, the next body at its ``body_pos``;
* **mass matrix** ``M = sum_b m_b J_b^T J_b + Izz_b jw_b^T jw_b + diag(armature)``, with
  ``J_b`` the Jacobian of body ``b``'s centre of mass (column ``k`` of a hinge is
  ``perp(com_b - origin_k)``) and ``Izz_b`` its inertia about world z; this is the matrix
  of MuJoCo's composite rigid-body algorithm for this tree;
* **bias forces**: the centripetal accelerations ``-alpha_dot_j^2 r_j`` of each centre of
  mass through ``J_b^T`` (what ``mj_rne`` gives with zero ``qacc``; a planar chain has no
  gyroscopic term on its hinges) and gravity, which has no component in the plane here;
* **fluid forces**: ``mj_inertiaBoxFluidModel`` (``engine_passive.c``) per body, from the
  body's 6-D velocity in its inertial frame (``mj_objectVelocity``, flg_local): viscous
  Stokes terms of the equivalent sphere and quadratic drag of the equivalent inertia
  box, mapped back through the centre-of-mass Jacobian (``mj_applyFT``);
* **actuators**: motors, ``qfrc = gear * gain * clamp(ctrl, ctrlrange)``;
* **joint limits** (``mj_instantiateLimit``, ``mj_makeImpedance``,
  ``mj_referenceConstraint`` in ``engine_core_constraint.c``): a row ``J = +-e_dof``
  for each violated side, with impedance ``imp(pos)`` from ``solimp``, reference
  acceleration ``aref = -B J qvel - K imp pos`` from ``solref`` and regulariser
  ``R = (1 - imp) / imp * dof_invweight0``. MuJoCo's solvers minimise the convex
  ``1/2 |qacc - qacc_smooth|_M^2 + sum_i 1/2 D_i min(J_i qacc - aref_i, 0)^2``,
  ``D = 1/R``, whose dual over the forces is ``min_{f >= 0} 1/2 f^T (A + R) f + r^T f``
  (``A = J M^-1 J^T``, ``r = J qacc_smooth - aref``). Each subset ``S`` of the violated rows
  gives ``(A + R)_SS f_S = -r_S`` in closed form; the optimum is the feasible one of least
  dual value, so trying every subset of the (at most a few) violated limits solves the
  problem exactly, where Newton's method converges to it;
* **RK4** (``mj_RungeKutta`` in ``engine_forward.c``): the same tableau, stage states and
  final ``mj_advance``, with the limits re-instantiated at every stage.

Every constant is read from the compiled ``mujoco.MjModel`` (:func:`chain_from_model`),
and :func:`validate_chain_model` refuses any model outside this family (contacts,
springs, other joints or actuators, other fluid shapes, wind, flags...) with one line that
names what is different, so a model it accepts is simulated as MuJoCo simulates it.
``tests/test_swimmer.py`` checks that against ``mujoco.mj_step`` and Gymnasium.

The functions work elementwise on arrays of any batch shape (``qpos[..., nq]``), so they
vmap, and in float32 or float64 as their inputs are. :func:`step_kernel` takes the same
inputs, but runs only on an NVIDIA GPU of compute capability 8.0 or newer with a jax whose
Pallas has its Triton backend (:func:`kernel_unavailable_reason`), or in Pallas'
interpreter when asked (``interpret=True``, for tests).
"""

from __future__ import annotations

import contextlib
import itertools
import math
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

MINVAL = float(mujoco.mjMINVAL)
MINIMP = float(mujoco.mjMINIMP)
MAXIMP = float(mujoco.mjMAXIMP)
RK4_A = (0.5, 0.5, 1.0)  # the nonzero (diagonal) entries of MuJoCo's RK4_A tableau
RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)


class BodyFluid(NamedTuple):
    """Coefficients of ``mj_inertiaBoxFluidModel`` for one body (0.0 where a term is off)."""

    rotation: tuple  # 3x3 rows: the inertial frame in the body frame (mju_quat2Mat(body_iquat))
    angular_viscous: float  # -pi diam^3 viscosity
    linear_viscous: float  # -3 pi diam viscosity
    linear_drag: tuple  # 0.5 density box_j box_k, per local axis
    angular_drag: tuple  # density box_i (box_j^4 + box_k^4), per local axis (then / 64)


class JointLimit(NamedTuple):
    """One limited hinge: its dof, range and MuJoCo's soft-constraint parameters."""

    dof: int
    lower: float
    upper: float
    margin: float
    stiffness: float  # K of mj_makeImpedance
    damping: float  # B
    solimp: tuple  # (dmin, dmax, width, midpoint, power), clamped as getsolparam does
    diag_approx: float  # dof_invweight0


class PlanarChain(NamedTuple):
    """The constants of a planar chain model, as Python numbers (baked into the trace)."""

    num_bodies: int
    mass: tuple
    izz: tuple  # inertia about the world z axis through the centre of mass
    com: tuple  # (x, y) of body_ipos, per body
    link: tuple  # (x, y) of the next body's body_pos in this body's frame, per body but the last
    armature: tuple  # per dof
    gravity: tuple  # (x, y) of opt.gravity
    fluid: tuple  # BodyFluid per body, or () without fluid
    actuator_dof: tuple
    actuator_scale: tuple  # gear * gain
    ctrl_range: tuple  # (lo, hi) per actuator, or None where not ctrllimited
    limits: tuple  # JointLimit per limited hinge
    timestep: float

    @property
    def nq(self) -> int:
        return self.num_bodies + 2


# ------------------------------------------------------------------------ the model


def validate_chain_model(model: mujoco.MjModel) -> None:
    """Refuse a model that the closed form does not simulate exactly as MuJoCo does.

    Raises:
        ValueError: naming the first feature outside the family: a planar chain (slide x,
            slide y and hinge z on the root, one z hinge on each further body, joints at
            body origins, unrotated bodies), RK4, motors on hinges, joint limits as the only
            constraints, the inertia-box fluid model without wind, and no springs,
            dampers, friction loss, contacts, equalities, tendons, plugins or flags.
    """

    def refuse(what: str):
        raise ValueError(f"the closed-form planar chain cannot simulate this model: {what}; use the MJX physics instead")

    nb = model.nbody - 1
    if nb < 1 or model.nq != nb + 2 or model.nv != nb + 2 or model.njnt != nb + 2:
        refuse(f"nq={model.nq}, nv={model.nv}, njnt={model.njnt} for {nb} bodies (a chain needs nb + 2 of each)")
    if list(model.body_parentid[1:]) != list(range(nb)):
        refuse(f"body_parentid={list(model.body_parentid)} is not a serial chain")
    slide, hinge = mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE
    expected = [(slide, 1, (1, 0, 0)), (slide, 1, (0, 1, 0)), (hinge, 1, (0, 0, 1))]
    expected += [(hinge, b, (0, 0, 1)) for b in range(2, nb + 1)]
    for j, (jtype, body, axis) in enumerate(expected):
        if model.jnt_type[j] != jtype or model.jnt_bodyid[j] != body or tuple(model.jnt_axis[j]) != axis:
            refuse(f"joint {j} is not the chain's {'slide' if jtype == slide else 'hinge'} on body {body} along {axis}")
        if np.any(model.jnt_pos[j] != 0):
            refuse(f"joint {j} is not at its body's origin (jnt_pos={list(model.jnt_pos[j])})")
        if model.jnt_qposadr[j] != j or model.jnt_dofadr[j] != j:
            refuse(f"joint {j} is not at qpos/qvel index {j}")
        if model.jnt_limited[j] and jtype == slide:
            refuse(f"slide joint {j} is limited")
        if model.jnt_limited[j] and model.jnt_range[j, 1] - model.jnt_range[j, 0] <= 2 * model.jnt_margin[j]:
            refuse(f"joint {j}'s range is narrower than twice its margin (both sides could be active)")
    if np.any(model.body_quat[1:] != np.array([1.0, 0, 0, 0])):
        refuse("a body frame is rotated (body_quat is not the identity)")
    if np.any(model.body_mass[1:] < MINVAL):
        refuse("a body has no mass")
    counts = {
        "geoms that collide": int(np.sum((model.geom_contype != 0) | (model.geom_conaffinity != 0))),
        "equality constraints": model.neq,
        "tendons": model.ntendon,
        "plugins": model.nplugin,
        "flexes": model.nflex,
        "activations (actuator dynamics)": model.na,
        "mocap bodies": model.nmocap,
    }
    for what, count in counts.items():
        if count:
            refuse(f"it has {count} {what}")
    for name in ("jnt_stiffness", "dof_damping", "dof_frictionloss"):
        if np.any(getattr(model, name) != 0):
            refuse(f"{name} is nonzero")
    opt = model.opt
    if opt.integrator != mujoco.mjtIntegrator.mjINT_RK4:
        refuse(f"integrator {mujoco.mjtIntegrator(opt.integrator).name} (only RK4 is implemented)")
    if opt.disableflags or opt.enableflags:
        refuse(f"disableflags={opt.disableflags}, enableflags={opt.enableflags} (only the defaults are implemented)")
    if np.any(opt.wind != 0):
        refuse("opt.wind is nonzero")
    if np.any(model.geom_fluid[:, 0] != 0):
        refuse("a geom uses fluidshape='ellipsoid' (only the inertia-box model is implemented)")
    for i in range(model.nu):
        if (
            model.actuator_trntype[i] != mujoco.mjtTrn.mjTRN_JOINT
            or model.actuator_dyntype[i] != mujoco.mjtDyn.mjDYN_NONE
            or model.actuator_gaintype[i] != mujoco.mjtGain.mjGAIN_FIXED
            or model.actuator_biastype[i] != mujoco.mjtBias.mjBIAS_NONE
            or model.actuator_forcelimited[i]
            or np.any(model.actuator_gear[i, 1:] != 0)
            or model.actuator_trnid[i, 0] < 2
        ):
            refuse(f"actuator {i} is not a plain motor on a hinge (fixed gain, no bias, no dynamics, no force limit)")
    if np.any(model.jnt_actfrclimited):
        refuse("a joint has actuatorfrcrange")


def chain_from_model(model: mujoco.MjModel) -> PlanarChain:
    """Read every constant of the closed form from ``model`` (after :func:`validate_chain_model`)."""
    validate_chain_model(model)
    nb = model.nbody - 1
    opt = model.opt
    bodies = range(1, nb + 1)
    rotations = []
    for b in bodies:
        r = np.zeros(9)
        mujoco.mju_quat2Mat(r, model.body_iquat[b])
        rotations.append(r.reshape(3, 3))
    # The inertial frame turns with the body about z, so world-z inertia is e_z^T R I R^T e_z.
    izz = tuple(float(np.sum(rot[2] ** 2 * model.body_inertia[b])) for rot, b in zip(rotations, bodies))

    fluid = ()
    if opt.viscosity > 0 or opt.density > 0:
        fluid = tuple(_body_fluid(model, b, rot) for rot, b in zip(rotations, bodies))

    limits = []
    for j in range(2, nb + 2):
        if model.jnt_limited[j]:
            limits.append(_joint_limit(model, j))

    ctrl_range = tuple(
        tuple(map(float, model.actuator_ctrlrange[i])) if model.actuator_ctrllimited[i] else None for i in range(model.nu)
    )
    return PlanarChain(
        num_bodies=nb,
        mass=tuple(float(model.body_mass[b]) for b in bodies),
        izz=izz,
        com=tuple((float(model.body_ipos[b, 0]), float(model.body_ipos[b, 1])) for b in bodies),
        link=tuple((float(model.body_pos[b, 0]), float(model.body_pos[b, 1])) for b in range(2, nb + 1)),
        armature=tuple(map(float, model.dof_armature)),
        gravity=(float(opt.gravity[0]), float(opt.gravity[1])),
        fluid=fluid,
        actuator_dof=tuple(int(model.jnt_dofadr[model.actuator_trnid[i, 0]]) for i in range(model.nu)),
        actuator_scale=tuple(float(model.actuator_gear[i, 0] * model.actuator_gainprm[i, 0]) for i in range(model.nu)),
        ctrl_range=ctrl_range,
        limits=tuple(limits),
        timestep=float(opt.timestep),
    )


def _body_fluid(model: mujoco.MjModel, b: int, rotation: np.ndarray) -> BodyFluid:
    # The same expressions, in the same order, as mj_inertiaBoxFluidModel.
    inertia, mass, opt = model.body_inertia[b], model.body_mass[b], model.opt
    box = [
        math.sqrt(max(MINVAL, inertia[1] + inertia[2] - inertia[0]) / mass * 6.0),
        math.sqrt(max(MINVAL, inertia[0] + inertia[2] - inertia[1]) / mass * 6.0),
        math.sqrt(max(MINVAL, inertia[0] + inertia[1] - inertia[2]) / mass * 6.0),
    ]
    angular_viscous = linear_viscous = 0.0
    if opt.viscosity > 0:
        diam = (box[0] + box[1] + box[2]) / 3.0
        angular_viscous = -math.pi * diam * diam * diam * opt.viscosity
        linear_viscous = -3.0 * math.pi * diam * opt.viscosity
    linear_drag = angular_drag = (0.0, 0.0, 0.0)
    if opt.density > 0:
        rho = opt.density
        linear_drag = (0.5 * rho * box[1] * box[2], 0.5 * rho * box[0] * box[2], 0.5 * rho * box[0] * box[1])
        angular_drag = (
            rho * box[0] * (box[1] ** 4 + box[2] ** 4),
            rho * box[1] * (box[0] ** 4 + box[2] ** 4),
            rho * box[2] * (box[0] ** 4 + box[1] ** 4),
        )
    return BodyFluid(
        rotation=tuple(tuple(map(float, row)) for row in rotation),
        angular_viscous=float(angular_viscous),
        linear_viscous=float(linear_viscous),
        linear_drag=tuple(map(float, linear_drag)),
        angular_drag=tuple(map(float, angular_drag)),
    )


def _joint_limit(model: mujoco.MjModel, j: int) -> JointLimit:
    # getsolparam: refsafe and the clamps on solimp; mj_makeImpedance: K and B.
    solref = [float(v) for v in model.jnt_solref[j]]
    solimp = [float(v) for v in model.jnt_solimp[j]]
    if (solref[0] > 0) ^ (solref[1] > 0):
        raise ValueError(f"joint {j} mixes the standard and direct solref formats, which MuJoCo replaces with its default")
    if solref[0] > 0:
        solref[0] = max(solref[0], 2 * float(model.opt.timestep))
    solimp[0] = min(MAXIMP, max(MINIMP, solimp[0]))
    solimp[1] = min(MAXIMP, max(MINIMP, solimp[1]))
    solimp[2] = max(0.0, solimp[2])
    solimp[3] = min(MAXIMP, max(MINIMP, solimp[3]))
    solimp[4] = max(1.0, solimp[4])
    dmax = solimp[1]
    if solref[0] > 0:
        stiffness = 1 / max(MINVAL, dmax * dmax * solref[0] * solref[0] * solref[1] * solref[1])
    else:
        stiffness = -solref[0] / max(MINVAL, dmax * dmax)
    if solref[1] > 0:
        damping = 2 / max(MINVAL, dmax * solref[0])
    else:
        damping = -solref[1] / max(MINVAL, dmax)
    dof = int(model.jnt_dofadr[j])
    return JointLimit(
        dof=dof,
        lower=float(model.jnt_range[j, 0]),
        upper=float(model.jnt_range[j, 1]),
        margin=float(model.jnt_margin[j]),
        stiffness=float(stiffness),
        damping=float(damping),
        solimp=tuple(solimp),
        diag_approx=float(model.dof_invweight0[dof]),
    )


# ----------------------------------------------------------------- scalar helpers
# Matrices are nested lists of scalars: Python floats where a value is a constant of the
# model (so that structural zeros cost nothing), jax arrays elsewhere.


def _is_zero(x) -> bool:
    return isinstance(x, float) and x == 0.0


def _mul(a, b):
    return 0.0 if _is_zero(a) or _is_zero(b) else a * b


def _add(a, b):
    if _is_zero(a):
        return b
    return a if _is_zero(b) else a + b


def _sub(a, b):
    return a if _is_zero(b) else a - b


def _ldl(matrix: Sequence[Sequence]):
    """``M = L^T D L`` of a small symmetric positive-definite matrix, unrolled.

    Eliminating from the last dof to the first, as MuJoCo's ``mj_factorM`` does for a
    tree, keeps the leaves' small entries away from the root's large ones (the total mass
    on x and y), for less float32 error in ``qacc`` than the other order (benchmarks/RESULTS.md,
    "What the tests' tolerances rest on").
    """
    return _ldl_forward([row[::-1] for row in matrix[::-1]])


def _ldl_solve(factors, rhs: Sequence) -> list:
    """``M^-1 rhs`` from :func:`_ldl`'s factors."""
    return _ldl_forward_solve(factors, list(rhs)[::-1])[::-1]


def _ldl_forward(matrix: Sequence[Sequence]):
    n = len(matrix)
    lower = [[0.0] * n for _ in range(n)]
    diag = [0.0] * n
    for j in range(n):
        d = matrix[j][j]
        for k in range(j):
            d = _sub(d, _mul(_mul(lower[j][k], lower[j][k]), diag[k]))
        diag[j] = d
        for i in range(j + 1, n):
            s = matrix[i][j]
            for k in range(j):
                s = _sub(s, _mul(_mul(lower[i][k], lower[j][k]), diag[k]))
            lower[i][j] = 0.0 if _is_zero(s) else s / d
    return lower, diag


def _ldl_forward_solve(factors, rhs: Sequence) -> list:
    lower, diag = factors
    n = len(rhs)
    z = list(rhs)
    for i in range(n):
        for k in range(i):
            z[i] = _sub(z[i], _mul(lower[i][k], z[k]))
    z = [0.0 if _is_zero(zi) else zi / di for zi, di in zip(z, diag)]
    for i in reversed(range(n)):
        for k in range(i + 1, n):
            z[i] = _sub(z[i], _mul(lower[k][i], z[k]))
    return z


def _cross(w, f):
    """z component of ``w x f`` for planar vectors: the torque of force ``f`` at lever ``w``."""
    return w[0] * f[1] - w[1] * f[0]


# --------------------------------------------------------------- forward dynamics


def _impedance(solimp: tuple, pos, margin: float):
    """MuJoCo's ``getimpedance`` (the value; its derivative is not needed)."""
    dmin, dmax, width, mid, power = solimp
    if dmin == dmax or width <= MINVAL:
        return jnp.full_like(pos, 0.5 * (dmin + dmax))
    x = jnp.abs((pos - margin) / width)
    if power == 1:
        y = x
    else:

        def pw(a, p):
            return a * a if p == 2 else a**p

        a = 1 / pw(mid, power - 1)
        b = 1 / pw(1 - mid, power - 1)
        y = jnp.where(x <= mid, a * pw(x, power), 1 - b * pw(1 - x, power))
    imp = dmin + y * (dmax - dmin)
    return jnp.where(x >= 1, dmax, jnp.where(x <= 0, dmin, imp))


def acceleration(chain: PlanarChain, qpos: Sequence, qvel: Sequence, ctrl: Sequence) -> list:
    """``qacc`` of ``mj_forward`` at (qpos, qvel, ctrl), each a sequence of scalars (arrays)."""
    mass_matrix, qfrc_smooth = smooth_dynamics(chain, qpos, qvel, ctrl)
    factors = _ldl(mass_matrix)
    qacc = _ldl_solve(factors, qfrc_smooth)
    if chain.limits:
        qacc = _solve_limits(chain, factors, qpos, qvel, qacc)
    return qacc


def smooth_dynamics(chain: PlanarChain, qpos: Sequence, qvel: Sequence, ctrl: Sequence):
    """The mass matrix (``mj_fullM``, armature included) and the smooth force
    ``qfrc_passive + qfrc_actuator - qfrc_bias``, as nested lists of scalars."""
    n, nv = chain.num_bodies, chain.nq

    # Kinematics: body angles and rates, world-frame link and centre-of-mass vectors.
    alpha, omega = [qpos[2]], [qvel[2]]
    for b in range(1, n):
        alpha.append(alpha[-1] + qpos[2 + b])
        omega.append(omega[-1] + qvel[2 + b])
    # Nearly everything below reads cos and sin. XLA's CPU fusion copies cheap elementwise
    # producers into each fusion that reads them, so each would be computed once per reader;
    # a division, which it never copies, by a 1 it cannot fold away makes each computed once,
    # bit-identically (benchmarks/RESULTS.md's optimisation log of the closed form has the effect).
    one = qvel[0] * 0.0 + 1.0  # non-finite only where the state already is
    cos = [jnp.cos(a) / one for a in alpha]
    sin = [jnp.sin(a) / one for a in alpha]

    def to_world(b, p):
        return (cos[b] * p[0] - sin[b] * p[1], sin[b] * p[0] + cos[b] * p[1])

    link = [to_world(b, chain.link[b]) for b in range(n - 1)]  # origin b -> origin b+1
    com = [to_world(b, chain.com[b]) for b in range(n)]  # origin b -> centre of mass b
    # lever[b][k]: from the origin of body k (the axis of hinge dof 2+k) to the com of b >= k.
    lever = [[None] * n for _ in range(n)]
    for b in range(n):
        lever[b][b] = com[b]
        for k in reversed(range(b)):
            lever[b][k] = (link[k][0] + lever[b][k + 1][0], link[k][1] + lever[b][k + 1][1])

    # Velocity and velocity-product (centripetal) acceleration of each centre of mass.
    com_vel, com_acc = [], []
    vx, vy, ax, ay = qvel[0], qvel[1], 0.0, 0.0
    for b in range(n):
        w2 = omega[b] * omega[b]
        com_vel.append((vx - omega[b] * com[b][1], vy + omega[b] * com[b][0]))
        com_acc.append((ax - w2 * com[b][0], ay - w2 * com[b][1]))
        if b < n - 1:
            vx, vy = vx - omega[b] * link[b][1], vy + omega[b] * link[b][0]
            ax, ay = ax - w2 * link[b][0], ay - w2 * link[b][1]

    # Mass matrix (armature on the diagonal).
    total_mass = sum(chain.mass)
    M = [[0.0] * nv for _ in range(nv)]
    M[0][0] = total_mass + chain.armature[0]
    M[1][1] = total_mass + chain.armature[1]
    for k in range(n):
        M[0][2 + k] = M[2 + k][0] = -_sum(chain.mass[b] * lever[b][k][1] for b in range(k, n))
        M[1][2 + k] = M[2 + k][1] = _sum(chain.mass[b] * lever[b][k][0] for b in range(k, n))
        for l in range(k, n):
            rot = sum(chain.izz[b] for b in range(l, n))
            trans = _sum(
                chain.mass[b] * (lever[b][k][0] * lever[b][l][0] + lever[b][k][1] * lever[b][l][1]) for b in range(l, n)
            )
            M[2 + k][2 + l] = M[2 + l][2 + k] = trans + rot + (chain.armature[2 + k] if k == l else 0.0)

    # Smooth force: the world force on each centre of mass (fluid + gravity - m a_centripetal)
    # and the fluid torque about z, mapped to dofs through the com Jacobian.
    force, torque = [], []
    for b in range(n):
        m = chain.mass[b]
        fx = chain.gravity[0] * m - m * com_acc[b][0] if chain.gravity[0] else -m * com_acc[b][0]
        fy = chain.gravity[1] * m - m * com_acc[b][1] if chain.gravity[1] else -m * com_acc[b][1]
        tz = 0.0
        if chain.fluid:
            ffx, ffy, tz = _fluid_force(chain.fluid[b], cos[b], sin[b], com_vel[b], omega[b])
            fx, fy = fx + ffx, fy + ffy
        force.append((fx, fy))
        torque.append(tz)
    qfrc = [_sum(f[0] for f in force), _sum(f[1] for f in force)]
    for k in range(n):
        qfrc.append(_sum(_add(_cross(lever[b][k], force[b]), torque[b]) for b in range(k, n)))
    for dof, scale, rng, u in zip(chain.actuator_dof, chain.actuator_scale, chain.ctrl_range, ctrl):
        if rng is not None:
            u = jnp.clip(u, rng[0], rng[1])
        qfrc[dof] = qfrc[dof] + scale * u
    return M, qfrc


def _sum(terms):
    """``sum`` that leaves out structural zeros."""
    total = 0.0
    for t in terms:
        total = _add(total, t)
    return total


def _fluid_force(fluid: BodyFluid, cos, sin, vel, omega):
    """World force (x, y) at the centre of mass and torque about z of one body's fluid model."""
    rot = fluid.rotation
    # The body's 6-D velocity in its inertial frame: the frame is R_z(alpha) @ rot.
    vbx, vby = cos * vel[0] + sin * vel[1], -sin * vel[0] + cos * vel[1]
    lang = [_mul(rot[2][i], omega) for i in range(3)]
    llin = [_add(_mul(rot[0][i], vbx), _mul(rot[1][i], vby)) for i in range(3)]
    lt = [_mul(w, fluid.angular_viscous) for w in lang]
    lf = [_mul(v, fluid.linear_viscous) for v in llin]
    for i in range(3):
        if fluid.linear_drag[i] and not _is_zero(llin[i]):
            lf[i] = _sub(lf[i], fluid.linear_drag[i] * jnp.abs(llin[i]) * llin[i])
        if fluid.angular_drag[i] and not _is_zero(lang[i]):
            lt[i] = _sub(lt[i], fluid.angular_drag[i] * jnp.abs(lang[i]) * lang[i] / 64.0)
    # Back to the body frame, then to the world: only the planar force and the z torque act
    # on the chain's dofs.
    bfx = _sum(_mul(rot[0][i], lf[i]) for i in range(3))
    bfy = _sum(_mul(rot[1][i], lf[i]) for i in range(3))
    tz = _sum(_mul(rot[2][i], lt[i]) for i in range(3))
    return cos * bfx - sin * bfy, sin * bfx + cos * bfy, tz


def limit_rows(chain: PlanarChain, qpos: Sequence):
    """Per limited joint: (violated, sign of its Jacobian row, signed distance), as MuJoCo instantiates it."""
    rows = []
    for lim in chain.limits:
        q = qpos[lim.dof]
        dist_lower, dist_upper = q - lim.lower, lim.upper - q
        upper = dist_upper < dist_lower  # at most one side can be violated (validated)
        dist = jnp.where(upper, dist_upper, dist_lower)
        rows.append((dist < lim.margin, jnp.where(upper, -1.0, 1.0), dist))
    return rows


def _solve_limits(chain: PlanarChain, factors, qpos, qvel, qacc_smooth):
    """The constrained ``qacc``: MuJoCo's constraint problem solved exactly over its active sets.

    With forces ``f`` on the rows, ``qacc = qacc_smooth + M^-1 J^T f`` and ``J qacc - aref =
    r + A f`` (``A = J M^-1 J^T``, ``r = J qacc_smooth - aref``). The primal problem that
    MuJoCo's Newton solver minimises has the dual ``min_{f >= 0} 1/2 f^T (A + R) f + r^T f``
    over the violated rows (the problem its PGS solver works on), strictly convex since
    ``R > 0``. Each subset ``S`` of the rows has the candidate ``(A + R)_SS f_S = -r_S``, of
    dual value ``1/2 r_S^T f_S``; the optimum is the feasible candidate (``f_S >= 0`` on
    violated rows) of least value.
    """
    nv, limits = chain.nq, chain.limits
    rows = limit_rows(chain, qpos)
    active = [r[0] for r in rows]
    sign = [r[1] for r in rows]
    inv_cols = [_ldl_solve(factors, [1.0 if i == lim.dof else 0.0 for i in range(nv)]) for lim in limits]  # M^-1 e_dof
    L = len(limits)
    A = [[sign[i] * sign[j] * inv_cols[j][limits[i].dof] for j in range(L)] for i in range(L)]
    r, R = [], []
    for lim, (_, s, dist) in zip(limits, rows):
        imp = _impedance(lim.solimp, dist, lim.margin)
        aref = -lim.damping * (s * qvel[lim.dof]) - lim.stiffness * imp * (dist - lim.margin)
        r.append(s * qacc_smooth[lim.dof] - aref)
        R.append(jnp.maximum(MINVAL, (1 - imp) * lim.diag_approx / imp))

    best_force, best_value = [0.0] * L, 0.0  # the empty set: no limit pushes
    for size in range(1, L + 1):
        for subset in itertools.combinations(range(L), size):
            system = [[A[i][j] + (R[i] if i == j else 0.0) for j in subset] for i in subset]
            f_sub = _ldl_solve(_ldl(system), [-r[i] for i in subset])
            value = 0.5 * _sum(r[i] * f for i, f in zip(subset, f_sub))
            better = value < best_value
            for i, f in zip(subset, f_sub):
                better = better & active[i] & (f >= 0)
            force = [0.0] * L
            for i, f in zip(subset, f_sub):
                force[i] = f
            best_value = jnp.where(better, value, best_value)
            best_force = [f if _is_zero(f) and _is_zero(g) else jnp.where(better, f, g) for f, g in zip(force, best_force)]

    qacc = list(qacc_smooth)
    for i in range(L):
        for d in range(nv):
            qacc[d] = _add(qacc[d], _mul(sign[i] * best_force[i], inv_cols[i][d]))
    return qacc


# ------------------------------------------------------------------- integration


def mj_step_scalars(chain: PlanarChain, qpos: Sequence, qvel: Sequence, ctrl: Sequence) -> tuple[list, list]:
    """:func:`mj_step` on sequences of scalars (arrays of one shape), as straight-line code.

    The same stage states and sums as :func:`mj_step`, elementwise; what both the
    straight-line program and :func:`step_kernel`'s kernel run.
    """
    h = chain.timestep
    v, a = list(qvel), acceleration(chain, qpos, qvel, ctrl)
    dq, dv = [0.0] * len(v), [0.0] * len(v)
    for i in range(3):
        dq = [_add(d, x * RK4_B[i]) for d, x in zip(dq, v)]
        dv = [_add(d, x * RK4_B[i]) for d, x in zip(dv, a)]
        v_next = [v0 + (x * RK4_A[i]) * h for v0, x in zip(qvel, a)]
        q_stage = [q0 + h * (x * RK4_A[i]) for q0, x in zip(qpos, v)]
        v, a = v_next, acceleration(chain, q_stage, v_next, ctrl)
    dq = [d + x * RK4_B[3] for d, x in zip(dq, v)]
    dv = [d + x * RK4_B[3] for d, x in zip(dv, a)]
    return [q0 + h * d for q0, d in zip(qpos, dq)], [v0 + d * h for v0, d in zip(qvel, dv)]


def mj_step_scalars_rolled(chain: PlanarChain, qpos: Sequence, qvel: Sequence, ctrl: Sequence) -> tuple[list, list]:
    """:func:`mj_step_scalars` with its four stages as one loop over one copy of the dynamics.

    Stage ``k`` evaluates the acceleration at its state, adds ``B_k`` of it to the sums,
    then forms stage ``k + 1``'s state from ``A_k``: MuJoCo's arithmetic in MuJoCo's order,
    with each stage's tableau entries picked by the loop index (a select, no table to index:
    Pallas' Triton kernels take no constant arrays). The code a compiler sees is a quarter
    of the straight-line program's, which is what a Triton compile's time follows.
    """
    h, dtype = chain.timestep, jnp.result_type(*qpos, *qvel)

    def pick(k, values):  # values[k] for a traced k, as a chain of selects
        out = jnp.asarray(values[-1], dtype)
        for i in range(len(values) - 2, -1, -1):
            out = jax.lax.select(k == i, jnp.asarray(values[i], dtype), out)
        return out

    def stage(k, carry):
        q, v, dq, dv = carry
        a = acceleration(chain, q, v, ctrl)
        b, a_k = pick(k, RK4_B), pick(k, (*RK4_A, 0.0))
        dq = [d + x * b for d, x in zip(dq, v)]
        dv = [d + x * b for d, x in zip(dv, a)]
        v_next = [v0 + (x * a_k) * h for v0, x in zip(qvel, a)]
        q_next = [q0 + h * (x * a_k) for q0, x in zip(qpos, v)]
        return q_next, v_next, dq, dv

    zeros = [jnp.zeros_like(x) for x in qvel]
    _, _, dq, dv = jax.lax.fori_loop(0, 4, stage, (list(qpos), list(qvel), zeros, list(zeros)))
    return [q0 + h * d for q0, d in zip(qpos, dq)], [v0 + d * h for v0, d in zip(qvel, dv)]


def mj_step(chain: PlanarChain, qpos: jax.Array, qvel: jax.Array, ctrl: jax.Array, unroll: bool = True):
    """One ``mj_step`` with the RK4 integrator (``mj_forward`` + ``mj_RungeKutta``).

    The stage states and sums are MuJoCo's, in its order of operations: stage ``i`` is
    ``q0 + h (A_i v_{i-1})``, ``v0 + (A_i a_{i-1}) h``; the update adds ``B_j v_j`` and
    ``B_j a_j`` from zero, then ``mj_advance`` moves ``qvel`` and ``qpos`` by ``h`` times
    them. ``unroll=False`` keeps the three later stages a rolled loop (one copy of the
    dynamics in the program: fast to compile, and on a CPU, fast to run).
    """
    h = chain.timestep
    split = lambda x: [x[..., i] for i in range(x.shape[-1])]  # noqa: E731
    if unroll:
        q, v = mj_step_scalars(chain, split(qpos), split(qvel), split(ctrl))
        return jnp.stack(q, axis=-1), jnp.stack(v, axis=-1)

    def acc(q, v):
        return jnp.stack(acceleration(chain, split(q), split(v), split(ctrl)), axis=-1)

    def stage(i, carry):
        v, a, dq, dv = carry  # stage i-1's velocity and acceleration, and the weighted sums
        dq, dv = dq + v * rk4_b[i], dv + a * rk4_b[i]
        v_next = qvel + (a * rk4_a[i]) * h
        return v_next, acc(qpos + h * (v * rk4_a[i]), v_next), dq, dv

    zeros = jnp.zeros_like(qvel)
    carry = (qvel, acc(qpos, qvel), zeros, zeros)
    rk4_a, rk4_b = jnp.asarray(RK4_A, qvel.dtype), jnp.asarray(RK4_B, qvel.dtype)
    carry = jax.lax.fori_loop(0, 3, stage, carry)
    v, a, dq, dv = carry
    dq, dv = dq + v * RK4_B[3], dv + a * RK4_B[3]
    return qpos + h * dq, qvel + dv * h


def step(chain: PlanarChain, qpos: jax.Array, qvel: jax.Array, ctrl: jax.Array, n_steps: int = 1, unroll: bool = True):
    """``n_steps`` calls of ``mj_step`` on ``qpos[..., nq]``, ``qvel[..., nv]``, ``ctrl[..., nu]``.

    ``unroll=True`` traces every step and stage as straight-line code (no loop conditions;
    on a GPU XLA still makes over a thousand kernels of it, :func:`step_kernel` one);
    ``unroll=False`` loops over steps and stages with one copy of the dynamics.
    """
    if unroll:
        for _ in range(n_steps):
            qpos, qvel = mj_step(chain, qpos, qvel, ctrl, unroll=True)
        return qpos, qvel
    return jax.lax.fori_loop(0, n_steps, lambda _, s: mj_step(chain, s[0], s[1], ctrl, unroll=False), (qpos, qvel))


KERNEL_BLOCK = 128  # envs per program of step_kernel's grid (a power of two, as Triton wants)
MIN_COMPUTE_CAPABILITY = (8, 0)  # Triton's oldest NVIDIA target is Ampere


class KernelUnavailable(ValueError):
    """:func:`step_kernel` cannot run here; the message says why in one line."""


def _backend() -> str:
    return jax.default_backend()  # one seam, so that tests can stand a CPU in for a GPU


def _import_pallas_triton():
    """Pallas and its Triton backend (deprecated in JAX 0.11, to be removed): ImportError where gone."""
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as pl_triton

    return pl, pl_triton


def kernel_unavailable_reason(device=None) -> str | None:
    """Why :func:`step_kernel` cannot run on ``device`` (default: JAX's first device), or None if it can.

    It needs an NVIDIA GPU of compute capability 8.0 or newer (Triton's targets) and a jax
    whose Pallas still has its Triton backend.
    """
    device = jax.devices()[0] if device is None else device
    if device.platform != "gpu":
        return f"no GPU (the device is {device.platform})"
    capability = str(getattr(device, "compute_capability", "") or "")
    try:
        major_minor = tuple(int(x) for x in capability.split(".")[:2])
    except ValueError:
        major_minor = ()
    if len(major_minor) != 2:
        return f"{getattr(device, 'device_kind', 'this GPU')} is not an NVIDIA GPU of known compute capability"
    if major_minor < MIN_COMPUTE_CAPABILITY:
        return (f"{getattr(device, 'device_kind', 'this GPU')} has compute capability {capability}; "
                f"Triton needs {'.'.join(map(str, MIN_COMPUTE_CAPABILITY))} or newer")
    try:
        _import_pallas_triton()
    except ImportError as error:
        return f"this jax ({jax.__version__}) has no Pallas Triton backend ({error})"
    return None


def kernel_probe_failure(chain: PlanarChain, n_steps: int, device=None) -> str | None:
    """Compile and run :func:`step_kernel` once on ``device`` (JAX's default) on a few random float32 states: None if
    it gives :func:`step`'s result on the CPU backend (float32 round-off), else why not, in one line.

    The reference runs on the CPU so that the probe costs the kernel's compile alone (about a
    second), not the XLA program's GPU compile (tens of seconds).
    """
    rng = np.random.default_rng(0)
    q, v = (rng.uniform(-0.5, 0.5, (3, chain.nq)).astype(np.float32) for _ in range(2))
    u = rng.uniform(-1, 1, (3, len(chain.actuator_dof))).astype(np.float32)
    try:
        with jax.default_device(device) if device is not None else contextlib.nullcontext():
            got = jax.block_until_ready(jax.jit(lambda q, v, u: step_kernel(chain, q, v, u, n_steps))(q, v, u))
    except Exception as error:  # whatever Triton or the lowering raises: another program still works
        first_line = (str(error).strip().splitlines() or [""])[0][:200]
        return f"the kernel failed to compile ({type(error).__name__}: {first_line})"
    with jax.default_device(jax.devices("cpu")[0]):
        want = jax.jit(lambda q, v, u: step(chain, q, v, u, n_steps, unroll=False))(q, v, u)
    for name, a, b in zip(("qpos", "qvel"), got, want):
        a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
        if not np.all(np.isfinite(a)) or np.max(np.abs(a - b)) > 1e-3 * (1.0 + np.max(np.abs(b))):
            return f"the kernel compiled but its {name} differs from the XLA program's (max {np.max(np.abs(a - b)):.3g})"
    return None


def step_kernel(chain: PlanarChain, qpos: jax.Array, qvel: jax.Array, ctrl: jax.Array, n_steps: int = 1,
                interpret: bool = False, block: int | None = None, num_warps: int | None = None,
                unroll: bool = False):
    """:func:`step` as one Pallas kernel: ``n_steps`` ``mj_step``s per call.

    On a GPU XLA cuts :func:`step`'s scalar program into well over a thousand small
    kernels; here the whole of it is one kernel (Triton), each program of its grid taking
    ``KERNEL_BLOCK`` envs (fewer when fewer are given), each scalar of the code a vector
    over them. Each dof travels as its own 1-D array, since a Triton block's sides must be
    powers of two. Under ``vmap`` (the trainer steps each env in a ``vmap`` over envs and
    agents) the mapped axes join the batch: one kernel over all the envs, in full blocks.
    Batch shapes broadcast and dtypes promote as in :func:`step`; a batch of no envs is
    returned as it is.

    It runs on an NVIDIA GPU (:func:`kernel_unavailable_reason`); elsewhere it raises
    :class:`KernelUnavailable` at trace time, unless ``interpret=True`` asks for Pallas'
    interpreter (slow: how the tests run it on a CPU). ``block`` (envs per program, a
    power of two; default ``KERNEL_BLOCK``) and ``num_warps`` (default: one warp per 32
    envs of a block, at most 4) tune the grid. ``unroll=True`` makes the kernel the
    straight-line program (every step and stage traced: 16 copies of the dynamics at a
    frame skip of 4, whose Triton compile is far longer: benchmarks/RESULTS.md); by default it loops over
    steps and stages (:func:`mj_step_scalars_rolled`), one copy.
    """

    @jax.custom_batching.custom_vmap
    def call(qpos, qvel, ctrl):
        return _pallas_step(chain, qpos, qvel, ctrl, n_steps, interpret, block, num_warps, unroll)

    @call.def_vmap
    def call_batched(axis_size, in_batched, *args):  # a mapped axis is one more batch axis (nested vmaps recurse)
        args = [x if batched else jnp.broadcast_to(x, (axis_size, *x.shape)) for x, batched in zip(args, in_batched)]
        return call(*args), (True, True)

    if not interpret and _backend() != "gpu":
        raise KernelUnavailable(f"step_kernel runs on a GPU and the backend is {_backend()}; "
                                "interpret=True runs it in Pallas' interpreter (slow, for tests)")
    return call(qpos, qvel, ctrl)


def _pallas_step(chain: PlanarChain, qpos, qvel, ctrl, n_steps: int, interpret: bool, max_block: int | None,
                 num_warps: int | None, unroll: bool):
    try:
        pl, pl_triton = _import_pallas_triton()
    except ImportError as error:
        raise KernelUnavailable(f"this jax ({jax.__version__}) has no Pallas Triton backend ({error})") from None
    # As step's arithmetic would: the inputs' batch shapes broadcast, their dtypes promote.
    dtype = jnp.result_type(qpos, qvel, ctrl)
    batch = jnp.broadcast_shapes(qpos.shape[:-1], qvel.shape[:-1], ctrl.shape[:-1])
    qpos, qvel, ctrl = (jnp.broadcast_to(jnp.asarray(x, dtype), (*batch, x.shape[-1])) for x in (qpos, qvel, ctrl))
    n = math.prod(batch)
    if n == 0:  # nothing to step (a grid of no programs is not a kernel Triton accepts)
        return qpos, qvel
    max_block = KERNEL_BLOCK if max_block is None else int(max_block)
    if max_block < 1 or max_block & (max_block - 1):
        raise ValueError(f"block must be a power of two, got {max_block}")
    block = min(max_block, 1 << max(n - 1, 0).bit_length())
    padded = -(-n // block) * block
    sizes = (qpos.shape[-1], qvel.shape[-1], ctrl.shape[-1])

    def columns(x):  # [..., k] -> k arrays [padded]; the padding envs (all zeros) are dropped after
        flat = jnp.pad(x.reshape(n, x.shape[-1]), ((0, padded - n), (0, 0)))
        return [flat[:, i] for i in range(x.shape[-1])]

    def kernel(*refs):
        values = [ref[...] for ref in refs[: sum(sizes)]]
        q, v, c = values[: sizes[0]], values[sizes[0] : sizes[0] + sizes[1]], values[sizes[0] + sizes[1] :]
        if unroll:
            for _ in range(n_steps):
                q, v = mj_step_scalars(chain, q, v, c)
        else:
            q, v = jax.lax.fori_loop(0, n_steps, lambda _, s: mj_step_scalars_rolled(chain, *s, c), (q, v))
        for ref, x in zip(refs[sum(sizes) :], q + v):
            ref[...] = x

    spec = pl.BlockSpec((block,), lambda i: (i,))
    out = pl.pallas_call(
        kernel,
        out_shape=[jax.ShapeDtypeStruct((padded,), dtype)] * (sizes[0] + sizes[1]),
        grid=(padded // block,),
        in_specs=[spec] * sum(sizes),
        out_specs=[spec] * (sizes[0] + sizes[1]),
        # Triton, not Mosaic GPU (which takes no vmapped grids). A warp per 32 envs of a
        # block, at least one.
        compiler_params=pl_triton.CompilerParams(num_warps=max(1, min(4, block // 32)) if num_warps is None else int(num_warps)),
        interpret=interpret,
    )(*columns(qpos), *columns(qvel), *columns(ctrl))
    unpad = lambda cols: jnp.stack(cols, axis=-1)[:n].reshape(*batch, len(cols))  # noqa: E731
    return unpad(out[: sizes[0]]), unpad(out[sizes[0] :])
