"""The dynamics of the 3-RR robot in task space: M̂, Ĉ, N̂ of eq. (2), the forward and inverse dynamics
of eq. (15) and the minimum-norm distribution of eqs. (17)–(18) (docs/model.md §4–§6).

One formulation serves every use.  The open chain's joint coordinates (θ_i, α_i) are replaced, arm
by arm, by the absolute angles φ_i = (θ_i, ψ_i), ψ = θ + α: a constant linear change of coordinates
that leaves Ŵᵀ M Ŵ and the Christoffel-form Ŵᵀ(M Ẇ + C Ŵ) unchanged, and in which each arm's
inertia, Coriolis and gravity terms are

- M_φ = [[a1, b cos α], [b cos α, a2]], a1 = m1 lc1² + I1 + m2 l1² + I_act, a2 = m2 lc2² + I2,
  b = m2 l1 lc2 (:class:`ArmConstants`);
- C_φ = b sin α [[0, −ψ̇], [θ̇, 0]];
- N_φ = (−(m1 lc1 + m2 l1) v⊥·g, −m2 lc2 u⊥·g);

with the rows Ŵ_φ,i = [u_i/(l1 sin α_i); −v_i/(l2 sin α_i)] (eq. (13), ψ̇ = θ̇ + α̇), and the closure
C̈ = l1 θ̈ v⊥ − l1 θ̇² v + l2 ψ̈ u⊥ − l2 ψ̇² u giving Ẇ_φ,i along q̇ applied to a vector w (the symmetric
bilinear form of the Hessians of θ_i and ψ_i):

    J̇ w = (l1 cos α θ̇ θ̇_w + l2 ψ̇ ψ̇_w)/(l1 sin α),   J̇_ψ w = −(l1 θ̇ θ̇_w + l2 cos α ψ̇ ψ̇_w)/(l2 sin α),

θ̇_w = J w, ψ̇_w = J_ψ w.  Hence the action h = Ĉ(q, q̇) w + N̂ on one vector (:func:`dynamics_action`,
what the plant and the SMC law need), and Ĉ itself as its action on the unit vectors
(:func:`dynamics_entries`).  The end-effector point mass adds m_e I to M̂ and −m_e g to N̂.

Private: :mod:`redpar.model_jax` re-exports the public functions and :mod:`redpar.kernels` the
component-level ones.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from ._kinematics import ArmGeometry, arm_geometry, check_pose, check_shape
from ._numerics import arms, barrier, min_norm_entries, once, reciprocal, safe_div, solve2, sum_arms
from ._types import Array, Mat2, Mat32, Scalar, Vec2, Vec3
from .params import RobotParams

FrictionFn = Callable[[Vec3], Vec3]
Pair = tuple[Array, Array]


class ArmConstants(NamedTuple):
    """The pose-independent per-arm coefficients of the dynamics, each (3,) (or broadcasting against
    (3, *S)); linear in the inertial parameters (identification builds them from its own)."""

    inv_l1: Array  #: 1/l1 [1/m]
    inv_l2: Array  #: 1/l2 [1/m]
    a1: Array  #: m1 lc1² + I1 + m2 l1² + I_act [kg·m²]
    a2: Array  #: m2 lc2² + I2 [kg·m²]
    b: Array  #: m2 l1 lc2 [kg·m²]
    g_t: Array  #: m1 lc1 + m2 l1 [kg·m]
    g_p: Array  #: m2 lc2 [kg·m]


def arm_constants(p: RobotParams) -> ArmConstants:
    """The :class:`ArmConstants` of ``p``: compute once where the model is evaluated many times on one
    robot (the closed loop evaluates it several times per tick)."""
    l1 = p.proximal_length
    return ArmConstants(
        1.0 / l1 + jnp.zeros_like(p.distal_mass), 1.0 / p.distal_length + jnp.zeros_like(p.distal_mass),
        p.proximal_mass * p.proximal_com**2 + p.proximal_inertia + p.distal_mass * l1**2 + p.actuator_inertia,
        p.distal_mass * p.distal_com**2 + p.distal_inertia, p.distal_mass * l1 * p.distal_com,
        p.proximal_mass * p.proximal_com + p.distal_mass * l1, p.distal_mass * p.distal_com)


def joint_mass_matrices(p: RobotParams, alpha_cos: Vec3) -> tuple[Vec3, Vec3, Vec3]:
    """Entries (m11, m12, m22) of each arm's 2×2 open-chain inertia M_i in (θ_i, α_i), eq. (10) [kg·m²].

    M_i = [[m1 lc1² + I1 + m2(l1² + lc2² + 2 l1 lc2 c) + I2 + I_act, m2(lc2² + l1 lc2 c) + I2],
           [m2(lc2² + l1 lc2 c) + I2,                               m2 lc2² + I2]],
    c = cos α_i; I_act the actuator (rotor) inertia, 0 in the paper.  In the constants of
    :class:`ArmConstants`: m22 = a2, m12 = a2 + b c, m11 = a1 + 2 b c + a2 (M_φ in relative angles).
    """
    k = arm_constants(p)
    bc = k.b * alpha_cos
    return k.a1 + 2.0 * bc + k.a2, k.a2 + bc, k.a2 + jnp.zeros_like(bc)


class _Rows(NamedTuple):
    """Per-arm terms at a pose shared by M̂, Ĉ and N̂, each (3, *S)."""

    kt: Array  #: 1/(l1 sin α) [1/m]
    kp: Array  #: −1/(l2 sin α) [1/m]
    jx: Array  #: J_i = u_i kt (eq. (13)) [rad/m]
    jy: Array
    px: Array  #: J_ψ,i = v_i kp [rad/m]
    py: Array
    sin_a: Array  #: sin α_i
    cos_a: Array  #: cos α_i


def _rows(g: ArmGeometry, k: ArmConstants, split: bool) -> _Rows:
    inv_s = reciprocal(g.sin_alpha)
    kt = inv_s * k.inv_l1
    kp = -inv_s * k.inv_l2
    jx, jy = g.ux * kt, g.uy * kt
    px, py = g.vx * kp, g.vy * kp
    return _Rows(*once(split, (kt, kp, jx, jy, px, py, g.sin_alpha, g.cos_alpha)))


def _velocity_forces(p: RobotParams, k: ArmConstants, r: _Rows, th_d: Array, ps_d: Array,
                     th_w: Array, ps_w: Array) -> Pair:
    """Per arm, M_φ (Ẇ_φ w) + C_φ(φ̇) (Ŵ_φ w) in (θ, ψ): Ĉ's action on w before the map Ŵ_φᵀ, given the
    rates φ̇ = (θ̇, ψ̇) along q̇ and φ̇_w = (θ̇_w, ψ̇_w) along w (3, *S)."""
    l1, l2 = p.proximal_length, p.distal_length
    tt, pp = th_d * th_w, ps_d * ps_w
    jdw = (l1 * r.cos_a * tt + l2 * pp) * r.kt
    pdw = (l1 * tt + l2 * r.cos_a * pp) * r.kp
    bc, bs = k.b * r.cos_a, k.b * r.sin_a
    bt = k.a1 * jdw + bc * pdw - bs * ps_d * ps_w
    bp = bc * jdw + k.a2 * pdw + bs * th_d * th_w
    return bt, bp


def _gravity_forces(p: RobotParams, k: ArmConstants, g: ArmGeometry) -> Pair:
    """Per arm, N_φ = (−(m1 lc1 + m2 l1) v⊥·g, −m2 lc2 u⊥·g) [N·m] (eq. (2))."""
    gx, gy = p.gravity[0], p.gravity[1]
    return -k.g_t * (g.vx * gy - g.vy * gx), -k.g_p * (g.ux * gy - g.uy * gx)


def _mass(p: RobotParams, k: ArmConstants, r: _Rows) -> tuple[Array, Array, Array]:
    """(m_xx, m_xy, m_yy) of M̂ = Σ_i Ŵ_φ,iᵀ M_φ,i Ŵ_φ,i + m_e I [kg]."""
    bc = k.b * r.cos_a
    r0x, r0y = k.a1 * r.jx + bc * r.px, k.a1 * r.jy + bc * r.py  # rows of M_φ Ŵ_φ
    r1x, r1y = bc * r.jx + k.a2 * r.px, bc * r.jy + k.a2 * r.py
    me = p.end_effector_mass
    return (sum_arms(r.jx * r0x + r.px * r1x) + me, sum_arms(r.jx * r0y + r.px * r1y),
            sum_arms(r.jy * r0y + r.py * r1y) + me)


class DynamicsAction(NamedTuple):
    """J's columns (3, *S) [rad/m], M̂'s entries (S) [kg] and h = Ĉ(q, q̇) w + N̂ (S) [N]
    (see :func:`dynamics_action`)."""

    jx: Array
    jy: Array
    m_xx: Array
    m_xy: Array  #: = m_yx (M̂ is symmetric)
    m_yy: Array
    h_x: Array
    h_y: Array


def dynamics_action(p: RobotParams, q: Vec2 | Pair, qd: Vec2 | Pair, w: Vec2 | Pair, split: bool = False,
                    k: ArmConstants | None = None, gravity: bool = True) -> DynamicsAction:
    """J, M̂ and the action h = Ĉ(q, q̇)·w + N̂ on one vector ``w`` [m/s], without forming Ĉ (eq. (2)).

    What the plant (w = q̇: M̂q̈ = Jᵀτ − h, eq. (15)) and the SMC law (w = q̇_r) need, in about half
    the arithmetic of the matrices (the formulation is in this module's docstring).  No checks.

    Args:
        p: robot parameters; per-arm leaves broadcast against (3, *S).
        q: end point C [m], world frame: a (2,) vector or a pair (x, y) of arrays of common shape S.
        qd: task velocity q̇ [m/s], as ``q``.
        w: the vector Ĉ acts on [m/s], as ``q``.
        split: shared intermediates computed once (:func:`~redpar._numerics.once`, a compile choice).
        k: :func:`arm_constants` of ``p``, if precomputed.
        gravity: False when the caller knows ``p.gravity`` is zero (the horizontal robot): N̂ = 0 is
            then not computed.
    """
    k = arm_constants(p) if k is None else k
    g = arm_geometry(p, q, split)
    r = _rows(g, k, split)
    vx, vy = arms(qd[0]), arms(qd[1])
    wx, wy = arms(w[0]), arms(w[1])  # = (vx, vy) for w = q̇: XLA merges the two
    th_d = r.jx * vx + r.jy * vy
    ps_d = r.px * vx + r.py * vy
    th_w = r.jx * wx + r.jy * wy
    ps_w = r.px * wx + r.py * wy
    bt, bp = _velocity_forces(p, k, r, th_d, ps_d, th_w, ps_w)
    if gravity:
        nt, np_ = _gravity_forces(p, k, g)
        bt, bp = bt + nt, bp + np_
    bt, bp = once(split, (bt, bp))
    hx, hy = sum_arms(r.jx * bt + r.px * bp), sum_arms(r.jy * bt + r.py * bp)
    if gravity:
        hx, hy = hx - p.end_effector_mass * p.gravity[0], hy - p.end_effector_mass * p.gravity[1]
    return DynamicsAction(r.jx, r.jy, *_mass(p, k, r), hx, hy)


class DynamicsEntries(NamedTuple):
    """J's columns (3, *S) and the entries (S) of M̂ [kg], Ĉ [kg/s] and N̂ [N] (:func:`dynamics_entries`)."""

    jx: Array
    jy: Array
    m_xx: Array
    m_xy: Array  #: = m_yx (M̂ is symmetric)
    m_yy: Array
    c_xx: Array
    c_xy: Array
    c_yx: Array
    c_yy: Array
    n_x: Array
    n_y: Array


def dynamics_entries_at(p: RobotParams, g: ArmGeometry, qd: Vec2 | Pair,
                        k: ArmConstants | None = None) -> DynamicsEntries:
    """:func:`dynamics_entries` from a precomputed :func:`~redpar._kinematics.arm_geometry` ``g``.

    Ĉ's columns are its action on the unit vectors: θ̇_w = J e_x = J's first column, and so on.
    """
    k = arm_constants(p) if k is None else k
    r = barrier(_rows(g, k, False))
    th_d = r.jx * arms(qd[0]) + r.jy * arms(qd[1])
    ps_d = r.px * arms(qd[0]) + r.py * arms(qd[1])
    btx, bpx = _velocity_forces(p, k, r, th_d, ps_d, r.jx, r.px)  # w = e_x
    bty, bpy = _velocity_forces(p, k, r, th_d, ps_d, r.jy, r.py)  # w = e_y
    nt, np_ = _gravity_forces(p, k, g)
    me = p.end_effector_mass
    entries = barrier((
        *_mass(p, k, r),
        sum_arms(r.jx * btx + r.px * bpx), sum_arms(r.jx * bty + r.px * bpy),
        sum_arms(r.jy * btx + r.py * bpx), sum_arms(r.jy * bty + r.py * bpy),
        sum_arms(r.jx * nt + r.px * np_) - me * p.gravity[0],
        sum_arms(r.jy * nt + r.py * np_) - me * p.gravity[1]))
    return DynamicsEntries(r.jx, r.jy, *entries)


def dynamics_entries(p: RobotParams, q: Vec2 | Pair, qd: Vec2 | Pair,
                     k: ArmConstants | None = None) -> DynamicsEntries:
    """J, M̂, Ĉ and N̂ at (q, q̇) in components (eq. (2)), Ĉ in Christoffel form; no checks.

    Shapes as :func:`dynamics_action`.  The ``optimization_barrier`` calls inside change no value:
    they keep the shared intermediates single values through XLA's early passes, which shortens
    compile times; XLA:CPU removes them before fusion.
    """
    return dynamics_entries_at(p, barrier(arm_geometry(p, q)), qd, k)


class TaskDynamics(NamedTuple):
    """Everything the controllers need at one state, computed in one pass (shared terms)."""

    jacobian: Mat32  #: J (3, 2) [rad/m]
    mass: Mat2  #: M̂ (2, 2) [kg]
    coriolis: Mat2  #: Ĉ (2, 2) [kg/s]
    gravity: Vec2  #: N̂ (2,) [N]


def mat2(a: Scalar, b: Scalar, c: Scalar, d: Scalar) -> Mat2:
    """[[a, b], [c, d]] (2, 2) from its entries."""
    return jnp.stack([jnp.stack([a, b]), jnp.stack([c, d])])


def task_dynamics(p: RobotParams, q: Vec2, qd: Vec2) -> TaskDynamics:
    """J, M̂, Ĉ and N̂ at the state (q, q̇) in one pass (eqs. (2), (13)–(15))."""
    q = check_pose(p, q, nonsingular=True)
    qd = check_shape("qd", qd, (2,))
    e = dynamics_entries(p, q, qd)
    return TaskDynamics(jnp.stack([e.jx, e.jy], axis=-1), mat2(e.m_xx, e.m_xy, e.m_xy, e.m_yy),
                        mat2(e.c_xx, e.c_xy, e.c_yx, e.c_yy), jnp.stack([e.n_x, e.n_y]))


def mass_matrix_task(p: RobotParams, q: Vec2) -> Mat2:
    """M̂ = WᵀMW (+ m_e I), (2, 2) [kg], eq. (2): symmetric positive definite off singularities."""
    q = check_pose(p, q, nonsingular=True)
    k = arm_constants(p)
    m_xx, m_xy, m_yy = _mass(p, k, _rows(arm_geometry(p, q), k, False))
    return mat2(m_xx, m_xy, m_xy, m_yy)


def coriolis_task(p: RobotParams, q: Vec2, qd: Vec2) -> Mat2:
    """Ĉ = WᵀMẆ + WᵀCW, (2, 2) [kg/s], eq. (2), with C in Christoffel form (docs/model.md §4), so
    that dM̂/dt − 2Ĉ is skew-symmetric."""
    return task_dynamics(p, q, qd).coriolis


def gravity_task(p: RobotParams, q: Vec2) -> Vec2:
    """N̂ = WᵀN (+ end-effector weight), (2,) [N], eq. (2); 0 for the horizontal paper robot."""
    q = check_pose(p, q, nonsingular=True)
    k = arm_constants(p)
    g = arm_geometry(p, q)
    r = _rows(g, k, False)
    nt, np_ = _gravity_forces(p, k, g)
    me = p.end_effector_mass
    return jnp.stack([sum_arms(r.jx * nt + r.px * np_) - me * p.gravity[0],
                      sum_arms(r.jy * nt + r.py * np_) - me * p.gravity[1]])


def kinetic_energy(p: RobotParams, q: Vec2, qd: Vec2) -> Scalar:
    """½ q̇ᵀ M̂ q̇ [J]."""
    qd = check_shape("qd", qd, (2,))
    return 0.5 * qd @ mass_matrix_task(p, q) @ qd


def null_space_vector(jac: Mat32) -> Vec3:
    """Unit n with Jᵀn = 0 (3,): the cross product of J's columns, normalised.

    Every τ = τ_mn + λ n gives the same task force Jᵀτ (docs/model.md §6, redundancy).
    """
    n = jnp.cross(jac[:, 0], jac[:, 1])
    return safe_div(n, jnp.sqrt(jnp.sum(n * n)))


def min_norm_distribution(jac: Mat32, force: Vec2) -> Vec3:
    """τ = J (JᵀJ)⁻¹ F, the minimum-norm solution of Jᵀτ = F (eqs. (17)–(18)), (3,) [N·m]."""
    return min_norm_entries(jac[:, 0], jac[:, 1], force[0], force[1])


def forward_dynamics(p: RobotParams, q: Vec2, qd: Vec2, tau: Vec3,
                     friction: FrictionFn | None = None) -> Vec2:
    """q̈ from M̂ q̈ + Ĉ q̇ + N̂ + Jᵀ f(J q̇) = Jᵀ τ (eqs. (15), (31)), (2,) [m/s²].

    Args:
        tau: (3,) actuator torques [N·m].
        friction: optional f(q̇_a) → (3,) friction torques at the actuated joints [N·m], given
            the joint rates q̇_a = J q̇ (3,) [rad/s]; ``None`` for the frictionless paper model.
    """
    q = check_pose(p, q, nonsingular=True)
    qd = check_shape("qd", qd, (2,))
    tau = check_shape("tau", tau, (3,))
    a = dynamics_action(p, q, qd, qd)
    tau_net = tau if friction is None else tau - friction(a.jx * qd[0] + a.jy * qd[1])
    rx = jnp.sum(a.jx * tau_net) - a.h_x
    ry = jnp.sum(a.jy * tau_net) - a.h_y
    return jnp.stack(solve2(a.m_xx, a.m_xy, a.m_xy, a.m_yy, rx, ry))


def inverse_dynamics(p: RobotParams, q: Vec2, qd: Vec2, qdd: Vec2) -> Vec3:
    """Minimum-norm actuator torques for (q, q̇, q̈) (eqs. (15), (17)–(18)), (3,) [N·m]."""
    q = check_pose(p, q, nonsingular=True)
    qd = check_shape("qd", qd, (2,))
    qdd = check_shape("qdd", qdd, (2,))
    a = dynamics_action(p, q, qd, qd)
    fx = a.m_xx * qdd[0] + a.m_xy * qdd[1] + a.h_x
    fy = a.m_xy * qdd[0] + a.m_yy * qdd[1] + a.h_y
    return min_norm_entries(a.jx, a.jy, fx, fy)
