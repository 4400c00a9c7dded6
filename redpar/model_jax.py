"""The differentiable model of the 3-RR redundantly actuated planar parallel robot.

The single source of truth for kinematics, Jacobians and dynamics (SPEC.md §2–§4; paper
eqs. (1)–(18)).  Every function is pure JAX in float64, takes one pose (``q`` of shape (2,))
and is ``jit``-, ``vmap``- and ``grad``-able, including in the parameters ``p``.

Conventions
-----------
- ``q = (x, y)`` [m]: the end point C in the world frame (``q_in`` of the paper).
- ``theta`` (3,) [rad]: actuated base angles θ_i from +x; ``alpha`` (3,) [rad]: passive elbow
  angles, relative, so that the distal link points along ψ_i = θ_i + α_i.
- Joint vector of the open chain, in the order of W (eq. (14)): (θ1, θ2, θ3, α1, α2, α3).
- ``v_i = (cos θ_i, sin θ_i)``, ``u_i = (cos ψ_i, sin ψ_i)`` (unit vectors of the links).

Closed forms and where they depart from the paper
-------------------------------------------------
The paper's link lengths are equal (L = 0.2 m); redpar allows l1 ≠ l2 (proximal, distal) so a
variant can be modelled.  With l1 = l2 = L every formula below reduces to SPEC.md's:

- IK (6)–(9): cos γ_i = (d_i² + l1² − l2²)/(2 l1 d_i), θ_i = φ_i + s_i γ_i.  The unit vectors
  are computed algebraically (no trigonometry): v_i = cos γ e_i + s_i sin γ e_i⊥ and
  u_i = (C − A_i − l1 v_i)/l2, with sin α_i = v_i × u_i, cos α_i = v_i · u_i.
- J (13): row i = u_iᵀ/(l1 sin α_i).  W (14): rows 1–3 are J, row 3+i is
  −(v_i/l2 + u_i/l1)ᵀ / sin α_i.
- Ẇ along q̇: v̇ = θ̇ v⊥, u̇ = ψ̇ u⊥, (sin α)˙ = cos α · α̇ (closed form; tests compare it with
  ``jax.jvp`` of W).
- M̂ = WᵀMW and Ĉ = WᵀMẆ + WᵀCW (2) are computed arm by arm (block structure of the open
  chain: M and C are block-diagonal in the arms' (θ_i, α_i) pairs), plus the end-effector point
  mass m_e·I, which the paper does not have.
- N̂ = WᵀN + (−m_e g) for in-plane gravity (0 in the paper).

Validity
--------
Unreachable poses (d_i outside (|l1 − l2|, l1 + l2)) and singular ones (sin α_i = 0: type I;
u_1 ∥ u_2 ∥ u_3: type II) have no meaningful values.  The pure functions never produce NaN
there: inputs to square roots and divisions are guarded (the "double where" that keeps
gradients finite too), and :func:`pose_valid` returns the mask saying which results to
trust.  When called eagerly with concrete arrays (a script, not inside ``jit``/``vmap``),
every public function checks its inputs and raises :class:`~redpar.errors.InvalidInputError`,
:class:`~redpar.errors.UnreachablePoseError` or :class:`~redpar.errors.SingularPoseError`
naming the pose and the arm at fault.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._pytree import is_concrete
from ._types import Array, Mask, Mat2, Mat32, Mat62, Scalar, Vec2, Vec3
from .errors import InvalidInputError, SingularPoseError, UnreachablePoseError
from .params import RobotParams

__all__ = [
    "SINGULAR_TOL",
    "ArmGeometry",
    "SingularityMargins",
    "TaskDynamics",
    "closure_residuals",
    "coriolis_task",
    "elbow_positions",
    "forward_dynamics",
    "forward_kinematics",
    "gravity_task",
    "inverse_dynamics",
    "inverse_kinematics",
    "jacobian_active",
    "jacobian_all",
    "jacobian_all_dot",
    "joint_mass_matrices",
    "kinetic_energy",
    "mass_matrix_task",
    "min_norm_distribution",
    "null_space_vector",
    "pose_valid",
    "reachable",
    "singularity_margins",
    "task_dynamics",
]

#: Eager calls raise :class:`SingularPoseError` when |sin α_i| or σ_min(U) falls below this.
#: 1e-9 is far below any physically meaningful margin (the verification suites use ε of order
#: 0.1) and far above float64 rounding of the quantities involved (~1e-16): it flags poses
#: *on* a singularity, where J, W and the dynamics are not defined, and nothing else.
SINGULAR_TOL: float = 1e-9

_TINY = 1e-300  # guard for divisions by quantities that are exactly zero only at invalid poses

FrictionFn = Callable[[Vec3], Vec3]


# --------------------------------------------------------------------------- helpers


def _perp(a: Array) -> Array:
    """Rotate 2-vectors (last axis) by +90°: (x, y) → (−y, x)."""
    return jnp.stack([-a[..., 1], a[..., 0]], axis=-1)


def _cross(a: Array, b: Array) -> Array:
    """z-component of the planar cross product a × b (last axis)."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _safe_div(num: Array, den: Array) -> Array:
    """num/den, with den replaced by 1 where it is 0 (double-where: finite gradients too)."""
    ok = den != 0
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def _safe_sqrt(x: Array) -> Array:
    ok = x > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


def _sym2_eigvals(a: Array, b: Array, c: Array) -> tuple[Array, Array]:
    """Eigenvalues (λ_min, λ_max) of the symmetric 2×2 matrix [[a, b], [b, c]]."""
    mean = 0.5 * (a + c)
    rad = _safe_sqrt((0.5 * (a - c)) ** 2 + b**2)
    return mean - rad, mean + rad


def _solve2(m: Mat2, r: Vec2) -> Vec2:
    """Solve the 2×2 system m x = r by Cramer's rule (m non-singular where used)."""
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    x0 = m[1, 1] * r[0] - m[0, 1] * r[1]
    x1 = m[0, 0] * r[1] - m[1, 0] * r[0]
    return jnp.stack([_safe_div(x0, det), _safe_div(x1, det)])


# --------------------------------------------------------------------------- input checks


def _check_shape(name: str, x: Array, shape: tuple[int, ...]) -> Array:
    x = jnp.asarray(x)
    if x.shape != shape:
        raise InvalidInputError(f"{name}: expected shape {shape}, got {x.shape}"
                                + (" (use jax.vmap for batches)" if x.ndim > len(shape) else ""))
    if not (jnp.issubdtype(x.dtype, jnp.floating) or jnp.issubdtype(x.dtype, jnp.integer)):
        raise InvalidInputError(f"{name}: expected real numbers, got dtype {x.dtype}")
    x = x.astype(jnp.float64)
    if is_concrete(x) and not bool(jnp.all(jnp.isfinite(x))):
        raise InvalidInputError(f"{name}: must be finite, got {np.asarray(x).tolist()}")
    return x


def _check_params(p: RobotParams) -> None:
    if not isinstance(p, RobotParams):
        raise InvalidInputError(f"p: expected RobotParams, got {type(p).__name__}")


def _check_pose(p: RobotParams, q: Array, *, nonsingular: bool) -> Array:
    """Shape/finite checks always (shapes are static); reach and singularity when eager."""
    _check_params(p)
    q = _check_shape("q", q, (2,))
    if not is_concrete(p, q):
        return q
    g = _arm_geometry(p, q)
    lo = np.abs(np.asarray(p.proximal_length) - np.asarray(p.distal_length))
    hi = np.asarray(p.proximal_length) + np.asarray(p.distal_length)
    d = np.asarray(g.distance)
    qs = f"({float(q[0]):.6g}, {float(q[1]):.6g})"
    for i in range(3):
        if not (lo < d[i] < hi):
            raise UnreachablePoseError(
                f"pose {qs} m is unreachable for arm {i + 1}: distance to A{i + 1} is {d[i]:.6g} m, "
                f"outside the open interval ({lo:.6g}, {hi:.6g}) m")
    if nonsingular:
        sin_a = np.asarray(g.sin_alpha)
        for i in range(3):
            if abs(sin_a[i]) < SINGULAR_TOL:
                raise SingularPoseError(
                    f"pose {qs} m is a serial (type I) singularity of arm {i + 1}: "
                    f"|sin α{i + 1}| = {abs(sin_a[i]):.3g} < {SINGULAR_TOL:g} (arm stretched or folded)")
        sig_u = float(_sigma_min_u(g.u))
        if sig_u < SINGULAR_TOL:
            raise SingularPoseError(
                f"pose {qs} m is a parallel (type II) singularity: the distal links of all arms are "
                f"parallel (σ_min(U) = {sig_u:.3g} < {SINGULAR_TOL:g})")
    return q


# --------------------------------------------------------------------------- kinematics


class ArmGeometry(NamedTuple):
    """Per-arm kinematic quantities at one pose (each row is arm i)."""

    distance: Vec3  #: d_i = ‖C − A_i‖ [m]
    v: Mat32  #: unit vector of the proximal link, (cos θ_i, sin θ_i)
    u: Mat32  #: unit vector of the distal link, (cos ψ_i, sin ψ_i)
    sin_alpha: Vec3  #: sin α_i
    cos_alpha: Vec3  #: cos α_i
    reachable: Mask  #: every arm reaches C


def _arm_geometry(p: RobotParams, q: Vec2) -> ArmGeometry:
    """Algebraic inverse kinematics (eqs. (6)–(9)) without trigonometry; NaN-free."""
    l1 = p.proximal_length
    l2 = p.distal_length
    r = q[None, :] - p.base_positions  # (3, 2) C − A_i
    d2 = jnp.sum(r * r, axis=-1)
    d = _safe_sqrt(d2)
    cos_g = _safe_div(d2 + l1**2 - l2**2, 2.0 * l1 * d)
    ok = (d > jnp.abs(l1 - l2)) & (d < l1 + l2)
    cos_g = jnp.clip(cos_g, -1.0, 1.0)
    sin_g = p.working_mode * _safe_sqrt(1.0 - cos_g**2)
    e = jnp.where(d[:, None] > 0, r / jnp.where(d > 0, d, 1.0)[:, None], jnp.array([1.0, 0.0]))
    v = cos_g[:, None] * e + sin_g[:, None] * _perp(e)
    u = (r - l1 * v) / l2
    return ArmGeometry(d, v, u, _cross(v, u), jnp.sum(v * u, axis=-1), jnp.all(ok))


def inverse_kinematics(p: RobotParams, q: Vec2) -> tuple[Vec3, Vec3]:
    """Joint angles for the end point ``q`` in the working mode ``p.working_mode``.

    Eqs. (6)–(9) (SPEC.md §2): θ_i = φ_i + s_i γ_i, α_i = −2 s_i γ_i for equal links, with
    atan2 so the working mode is kept (the trap of eq. (7) alone, SPEC.md §7).

    Args:
        p: robot parameters.
        q: (2,) end point C = (x, y) [m], world frame.

    Returns:
        ``(theta, alpha)``, each (3,) [rad]; θ_i ∈ (−π, π] from +x, α_i ∈ (−π, π] relative.
    """
    q = _check_pose(p, q, nonsingular=False)
    g = _arm_geometry(p, q)
    theta = jnp.arctan2(g.v[:, 1], g.v[:, 0])
    alpha = jnp.arctan2(g.sin_alpha, g.cos_alpha)
    return theta, alpha


def elbow_positions(p: RobotParams, theta: Vec3) -> Mat32:
    """B_i = A_i + l1 (cos θ_i, sin θ_i), (3, 2) [m]."""
    _check_params(p)
    theta = _check_shape("theta", theta, (3,))
    return p.base_positions + p.proximal_length * jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1)


def _circumcentre(b: Mat32) -> tuple[Vec2, Scalar]:
    (x1, y1), (x2, y2), (x3, y3) = b[0], b[1], b[2]
    den = 2.0 * (x1 * (y2 - y3) + x2 * (y3 - y1) + x3 * (y1 - y2))
    n1, n2, n3 = x1**2 + y1**2, x2**2 + y2**2, x3**2 + y3**2
    x = n1 * (y2 - y3) + n2 * (y3 - y1) + n3 * (y1 - y2)
    y = n1 * (x3 - x2) + n2 * (x1 - x3) + n3 * (x2 - x1)
    return jnp.stack([_safe_div(x, den), _safe_div(y, den)]), den


def forward_kinematics(p: RobotParams, theta: Vec3) -> Vec2:
    """End point from the actuated angles: the circumcentre of B1 B2 B3 (eqs. (3)–(5)).

    With three encoders for two degrees of freedom the reading is redundant; see
    :func:`closure_residuals` for its consistency.  Collinear elbows (D = 0) have no solution:
    eagerly that raises :class:`SingularPoseError`; inside ``jit`` the result is (0, 0) there.

    Args:
        theta: (3,) actuated angles [rad].

    Returns:
        (2,) end point C [m], world frame.
    """
    b = elbow_positions(p, theta)
    c, den = _circumcentre(b)
    if is_concrete(den) and abs(float(den)) < SINGULAR_TOL * float(p.proximal_length) ** 2:
        raise SingularPoseError(
            f"forward kinematics undefined for theta = {np.asarray(theta).tolist()} rad: "
            f"the elbows B1, B2, B3 are collinear (D = {float(den):.3g})")
    return c


def closure_residuals(p: RobotParams, theta: Vec3) -> Vec3:
    """‖C − B_i‖ − l2 for C = :func:`forward_kinematics` (3,) [m]: zero for a consistent
    reading of the three encoders; non-zero flags an encoder fault or slip (SPEC.md §2)."""
    b = elbow_positions(p, theta)
    c, _ = _circumcentre(b)
    return jnp.sqrt(jnp.sum((c[None, :] - b) ** 2, axis=-1)) - p.distal_length


def _jacobians(p: RobotParams, g: ArmGeometry) -> tuple[Mat32, Mat32]:
    """(J, J_alpha): rows u_i/(l1 sin α_i) and −(v_i/l2 + u_i/l1)/sin α_i (eqs. (13)–(14))."""
    s = g.sin_alpha[:, None]
    jac = _safe_div(g.u, p.proximal_length * s)
    jac_a = -_safe_div(g.v / p.distal_length + g.u / p.proximal_length, s)
    return jac, jac_a


def _jacobian_dots(p: RobotParams, g: ArmGeometry, jac: Mat32, jac_a: Mat32,
                   qd: Vec2) -> tuple[Mat32, Mat32, Vec3, Vec3]:
    """(J̇, J̇_alpha, θ̇, α̇) along the task velocity ``qd`` (closed form)."""
    th_d = jac @ qd
    al_d = jac_a @ qd
    psi_d = th_d + al_d
    s = g.sin_alpha[:, None]
    rate = _safe_div(g.cos_alpha * al_d, g.sin_alpha)[:, None]  # (sin α)˙ / sin α
    jac_dot = _safe_div(psi_d[:, None] * _perp(g.u), p.proximal_length * s) - jac * rate
    jac_a_dot = (-_safe_div(th_d[:, None] * _perp(g.v) / p.distal_length
                            + psi_d[:, None] * _perp(g.u) / p.proximal_length, s)
                 - jac_a * rate)
    return jac_dot, jac_a_dot, th_d, al_d


def jacobian_active(p: RobotParams, q: Vec2) -> Mat32:
    """J = ∂(θ1, θ2, θ3)/∂(x, y), (3, 2) [rad/m], eq. (13): q̇_a = J q̇_in."""
    q = _check_pose(p, q, nonsingular=True)
    return _jacobians(p, _arm_geometry(p, q))[0]


def jacobian_all(p: RobotParams, q: Vec2) -> Mat62:
    """W = ∂(θ1, θ2, θ3, α1, α2, α3)/∂(x, y), (6, 2) [rad/m], eq. (14)."""
    q = _check_pose(p, q, nonsingular=True)
    jac, jac_a = _jacobians(p, _arm_geometry(p, q))
    return jnp.concatenate([jac, jac_a], axis=0)


def jacobian_all_dot(p: RobotParams, q: Vec2, qd: Vec2) -> Mat62:
    """Ẇ = dW/dt along the task velocity ``qd`` [m/s], (6, 2) [rad/(m·s)] (used in eq. (2))."""
    q = _check_pose(p, q, nonsingular=True)
    qd = _check_shape("qd", qd, (2,))
    g = _arm_geometry(p, q)
    jac, jac_a = _jacobians(p, g)
    jd, jad, _, _ = _jacobian_dots(p, g, jac, jac_a, qd)
    return jnp.concatenate([jd, jad], axis=0)


class SingularityMargins(NamedTuple):
    """Distances from the singularities at a pose (SPEC.md §3); larger is safer."""

    sin_alpha: Vec3  #: |sin α_i|: 0 at a serial (type I) singularity of arm i
    sigma_min_u: Scalar  #: σ_min(U), U = [u1 u2 u3]ᵀ: 0 at a parallel (type II) singularity
    sigma_min_j: Scalar  #: σ_min(J) [rad/m]
    cond_j: Scalar  #: σ_max(J)/σ_min(J) (1 = isotropic); +inf where J loses rank


def _sigma_min_u(u: Mat32) -> Scalar:
    a = jnp.sum(u[:, 0] ** 2)
    b = jnp.sum(u[:, 0] * u[:, 1])
    c = jnp.sum(u[:, 1] ** 2)
    lo, _ = _sym2_eigvals(a, b, c)
    return _safe_sqrt(lo)


def _margins(g: ArmGeometry, jac: Mat32) -> SingularityMargins:
    a = jnp.sum(jac[:, 0] ** 2)
    b = jnp.sum(jac[:, 0] * jac[:, 1])
    c = jnp.sum(jac[:, 1] ** 2)
    lo, hi = _sym2_eigvals(a, b, c)
    s_lo, s_hi = _safe_sqrt(lo), _safe_sqrt(hi)
    cond = jnp.where(s_lo > 0, s_hi / jnp.where(s_lo > 0, s_lo, 1.0), jnp.inf)
    return SingularityMargins(jnp.abs(g.sin_alpha), _sigma_min_u(g.u), s_lo, cond)


def singularity_margins(p: RobotParams, q: Vec2) -> SingularityMargins:
    """|sin α_i|, σ_min(U), σ_min(J) and cond(J) at ``q`` (SPEC.md §3).

    Defined at every reachable pose (a singular pose is allowed here: its margin is 0).
    """
    q = _check_pose(p, q, nonsingular=False)
    g = _arm_geometry(p, q)
    return _margins(g, _jacobians(p, g)[0])


def reachable(p: RobotParams, q: Vec2, margin: float = 0.0) -> Mask:
    """True when every arm reaches ``q``: |l1 − l2| + margin < d_i < l1 + l2 − margin."""
    _check_params(p)
    q = _check_shape("q", q, (2,))
    d = jnp.sqrt(jnp.sum((q[None, :] - p.base_positions) ** 2, axis=-1))
    lo = jnp.abs(p.proximal_length - p.distal_length) + margin
    hi = p.proximal_length + p.distal_length - margin
    return jnp.all((d > lo) & (d < hi))


def pose_valid(p: RobotParams, q: Vec2, eps_sin: float = SINGULAR_TOL,
               eps_u: float = SINGULAR_TOL) -> Mask:
    """The validity mask: reachable, and |sin α_i| ≥ eps_sin, σ_min(U) ≥ eps_u (no NaN, jit-able)."""
    _check_params(p)
    q = _check_shape("q", q, (2,))
    g = _arm_geometry(p, q)
    return g.reachable & jnp.all(jnp.abs(g.sin_alpha) >= eps_sin) & (_sigma_min_u(g.u) >= eps_u)


# --------------------------------------------------------------------------- dynamics


def joint_mass_matrices(p: RobotParams, alpha_cos: Vec3) -> tuple[Vec3, Vec3, Vec3]:
    """Entries (m11, m12, m22) of each arm's 2×2 open-chain inertia M_i in (θ_i, α_i), eq. (10).

    M_i = [[m1 lc1² + I1 + m2(l1² + lc2² + 2 l1 lc2 c) + I2 + I_act, m2(lc2² + l1 lc2 c) + I2],
           [m2(lc2² + l1 lc2 c) + I2,                               m2 lc2² + I2]],
    c = cos α_i; I_act the actuator (rotor) inertia, 0 in the paper.
    """
    l1 = p.proximal_length
    m2, lc2, i2 = p.distal_mass, p.distal_com, p.distal_inertia
    m22 = m2 * lc2**2 + i2
    m12 = m22 + m2 * l1 * lc2 * alpha_cos
    m11 = (p.proximal_mass * p.proximal_com**2 + p.proximal_inertia + m2 * l1**2
           + 2.0 * m2 * l1 * lc2 * alpha_cos + m22 + p.actuator_inertia)
    return m11, m12, m22


def _outer_sum(w1: Mat32, x: Mat32, w2: Mat32, y: Mat32) -> Mat2:
    """Σ_i (w1_i x_iᵀ + w2_i y_iᵀ), (2, 2): Ŵ_iᵀ [x_i; y_i] summed over arms."""
    return jnp.einsum("ik,il->kl", w1, x) + jnp.einsum("ik,il->kl", w2, y)


class TaskDynamics(NamedTuple):
    """Everything the controllers need at one state, computed in one pass (shared terms)."""

    jacobian: Mat32  #: J (3, 2) [rad/m]
    mass: Mat2  #: M̂ (2, 2) [kg]
    coriolis: Mat2  #: Ĉ (2, 2) [kg/s]
    gravity: Vec2  #: N̂ (2,) [N]


def _gravity(p: RobotParams, g: ArmGeometry, jac: Mat32, jac_a: Mat32) -> Vec2:
    """N̂ = WᵀN − m_e g, with N = ∂V/∂(θ, α) of the open chain's potential (eq. (2))."""
    grav = p.gravity
    l1 = p.proximal_length
    vperp_g = _perp(g.v) @ grav
    uperp_g = _perp(g.u) @ grav
    n_a = -p.distal_mass * p.distal_com * uperp_g
    n_t = -(p.proximal_mass * p.proximal_com + p.distal_mass * l1) * vperp_g + n_a
    return jac.T @ n_t + jac_a.T @ n_a - p.end_effector_mass * grav


def _task_dynamics(p: RobotParams, q: Vec2, qd: Vec2) -> tuple[TaskDynamics, ArmGeometry]:
    g = _arm_geometry(p, q)
    jac, jac_a = _jacobians(p, g)
    jd, jad, th_d, al_d = _jacobian_dots(p, g, jac, jac_a, qd)
    m11, m12, m22 = joint_mass_matrices(p, g.cos_alpha)
    # M̂ = Σ Ŵ_iᵀ M_i Ŵ_i: rows of M_i Ŵ_i
    r0 = m11[:, None] * jac + m12[:, None] * jac_a
    r1 = m12[:, None] * jac + m22[:, None] * jac_a
    mass = _outer_sum(jac, r0, jac_a, r1) + p.end_effector_mass * jnp.eye(2)
    # Ĉ = Σ Ŵ_iᵀ (M_i Ẇ_i + C_i Ŵ_i), C_i = [[h α̇, h(θ̇+α̇)], [−h θ̇, 0]], h = −m2 l1 lc2 sin α
    h = -p.distal_mass * p.proximal_length * p.distal_com * g.sin_alpha
    c0 = (m11[:, None] * jd + m12[:, None] * jad
          + (h * al_d)[:, None] * jac + (h * (th_d + al_d))[:, None] * jac_a)
    c1 = m12[:, None] * jd + m22[:, None] * jad - (h * th_d)[:, None] * jac
    cor = _outer_sum(jac, c0, jac_a, c1)
    mass = 0.5 * (mass + mass.T)  # exact in exact arithmetic; removes rounding asymmetry
    return TaskDynamics(jac, mass, cor, _gravity(p, g, jac, jac_a)), g


def task_dynamics(p: RobotParams, q: Vec2, qd: Vec2) -> TaskDynamics:
    """J, M̂, Ĉ and N̂ at the state (q, q̇) in one pass (eqs. (2), (13)–(15))."""
    q = _check_pose(p, q, nonsingular=True)
    qd = _check_shape("qd", qd, (2,))
    return _task_dynamics(p, q, qd)[0]


def mass_matrix_task(p: RobotParams, q: Vec2) -> Mat2:
    """M̂ = WᵀMW (+ m_e I), (2, 2) [kg], eq. (2): symmetric positive definite off singularities."""
    q = _check_pose(p, q, nonsingular=True)
    return _task_dynamics(p, q, jnp.zeros(2))[0].mass


def coriolis_task(p: RobotParams, q: Vec2, qd: Vec2) -> Mat2:
    """Ĉ = WᵀMẆ + WᵀCW, (2, 2) [kg/s], eq. (2), with C in Christoffel form (SPEC.md §4), so
    that dM̂/dt − 2Ĉ is skew-symmetric."""
    q = _check_pose(p, q, nonsingular=True)
    qd = _check_shape("qd", qd, (2,))
    return _task_dynamics(p, q, qd)[0].coriolis


def gravity_task(p: RobotParams, q: Vec2) -> Vec2:
    """N̂ = WᵀN (+ end-effector weight), (2,) [N], eq. (2); 0 for the horizontal paper robot."""
    q = _check_pose(p, q, nonsingular=True)
    g = _arm_geometry(p, q)
    jac, jac_a = _jacobians(p, g)
    return _gravity(p, g, jac, jac_a)


def kinetic_energy(p: RobotParams, q: Vec2, qd: Vec2) -> Scalar:
    """½ q̇ᵀ M̂ q̇ [J]."""
    qd = _check_shape("qd", qd, (2,))
    return 0.5 * qd @ mass_matrix_task(p, q) @ qd


def null_space_vector(jac: Mat32) -> Vec3:
    """Unit n with Jᵀn = 0 (3,): the cross product of J's columns, normalised.

    Every τ = τ_mn + λ n gives the same task force Jᵀτ (SPEC.md §6, redundancy).
    """
    n = jnp.cross(jac[:, 0], jac[:, 1])
    return _safe_div(n, jnp.sqrt(jnp.sum(n * n)))


def min_norm_distribution(jac: Mat32, force: Vec2) -> Vec3:
    """τ = J (JᵀJ)⁻¹ F, the minimum-norm solution of Jᵀτ = F (eqs. (17)–(18)), (3,) [N·m]."""
    return jac @ _solve2(jac.T @ jac, force)


def forward_dynamics(p: RobotParams, q: Vec2, qd: Vec2, tau: Vec3,
                     friction: FrictionFn | None = None) -> Vec2:
    """q̈ from M̂ q̈ + Ĉ q̇ + N̂ + Jᵀ f(J q̇) = Jᵀ τ (eqs. (15), (31)), (2,) [m/s²].

    Args:
        tau: (3,) actuator torques [N·m].
        friction: optional f(q̇_a) → (3,) friction torques at the actuated joints [N·m], given
            the joint rates q̇_a = J q̇ (3,) [rad/s]; ``None`` for the frictionless paper model.
    """
    q = _check_pose(p, q, nonsingular=True)
    qd = _check_shape("qd", qd, (2,))
    tau = _check_shape("tau", tau, (3,))
    td, _ = _task_dynamics(p, q, qd)
    tau_net = tau if friction is None else tau - friction(td.jacobian @ qd)
    rhs = td.jacobian.T @ tau_net - td.coriolis @ qd - td.gravity
    return _solve2(td.mass, rhs)


def inverse_dynamics(p: RobotParams, q: Vec2, qd: Vec2, qdd: Vec2) -> Vec3:
    """Minimum-norm actuator torques for (q, q̇, q̈) (eqs. (15), (17)–(18)), (3,) [N·m]."""
    q = _check_pose(p, q, nonsingular=True)
    qd = _check_shape("qd", qd, (2,))
    qdd = _check_shape("qdd", qdd, (2,))
    td, _ = _task_dynamics(p, q, qd)
    force = td.mass @ qdd + td.coriolis @ qd + td.gravity
    return min_norm_distribution(td.jacobian, force)


def jit_vmap(fn: Callable[..., object], in_axes: tuple[int | None, ...]) -> Callable[..., object]:
    """``jax.jit(jax.vmap(fn, in_axes))``: a batched, compiled version of a model function."""
    return jax.jit(jax.vmap(fn, in_axes=in_axes))
