"""The differentiable model of the 3-RR redundantly actuated planar parallel robot.

The single source of truth for kinematics, Jacobians and dynamics (docs/model.md §2–§4; paper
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
variant can be modelled.  With l1 = l2 = L every formula below reduces to docs/model.md's:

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
from typing import NamedTuple, TypeVar

import jax
import jax.numpy as jnp
import numpy as np

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from ._pytree import is_concrete
from ._types import Array, Bool, Float, Mask, Mat2, Mat32, Mat62, Scalar, Vec2, Vec3
from .errors import InvalidInputError, SingularPoseError, UnreachablePoseError
from .params import RobotParams

__all__ = [
    "SINGULAR_TOL",
    "ArmGeometry",
    "ModelTerms",
    "SingularityMargins",
    "TaskDynamics",
    "WorkspaceTerms",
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
    "model_terms",
    "model_terms_batch",
    "min_norm_distribution",
    "null_space_vector",
    "pose_valid",
    "reachable",
    "singularity_margins",
    "task_dynamics",
]

#: Eager calls raise :class:`SingularPoseError` when |sin α_i| or σ_min(U) falls below this.
#: At |sin α| = 1e-6, J's entries exceed 5e6 rad/m and M̂'s condition number 1e12, so float64
#: results would carry almost no correct digits; yet 1e-6 is far below any margin that matters
#: physically (the verification suites certify ε of order 0.1).  It flags poses *on* (or
#: numerically at) a singularity, and nothing else.
SINGULAR_TOL: float = 1e-6

_TINY = 1e-300  # guard for divisions by quantities that are exactly zero only at invalid poses

FrictionFn = Callable[[Vec3], Vec3]
_T = TypeVar("_T")


# --------------------------------------------------------------------------- helpers


@jax.custom_jvp
def _sum_arms(x: Array) -> Array:
    """Σ over the leading arm axis (size 3), as explicit adds.

    Reductions over tiny axes are written out by hand throughout this module: XLA:CPU hands
    reductions to a library kernel, which breaks the elementwise fusion and materialises
    intermediates when the model is vmapped over many poses (``benchmarks/bench_model.py``).
    The tangent is a ``sum`` all the same: reverse mode transposes it into a broadcast, where
    the slices' transpose (pads) makes XLA:CPU re-evaluate the cotangent once per pad inside
    its fused kernels, compounding through the model (see :func:`_arms`).
    """
    return x[0] + x[1] + x[2]


@_sum_arms.defjvp
def _sum_arms_jvp(primals: tuple[Array], tangents: tuple[Array]) -> tuple[Array, Array]:
    (x,), (t,) = primals, tangents
    return _sum_arms(x), jnp.sum(t, axis=0)


@jax.custom_jvp
def _arms(x: Array) -> Array:
    """``x`` (S) broadcast along a new leading arm axis: (3, *S).

    Per-pose quantities that meet per-arm ones go through this rather than implicit
    broadcasting, for reverse mode: the tangent is a stack, which transposes into a sum of
    three slices (elementwise); a broadcast transposes into a reduction, which XLA:CPU fuses
    into the elementwise kernels that use it and re-evaluates per element (the closed loop's
    gradient runs an order of magnitude slower, ``python -m benchmarks.bench_tuning``).  The
    value is a plain broadcast (a stack here slows the forward pass).  Same values either way.
    """
    return jnp.broadcast_to(x, (3, *jnp.shape(x)))


@_arms.defjvp
def _arms_jvp(primals: tuple[Array], tangents: tuple[Array]) -> tuple[Array, Array]:
    (x,), (t,) = primals, tangents
    return _arms(x), jnp.stack([t, t, t])


def _safe_div(num: Array, den: Array) -> Array:
    """num/den, with den replaced by 1 where it is 0 (double-where: finite gradients too)."""
    ok = den != 0
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def _reciprocal(x: Array) -> Array:
    """1/x, 0 where x == 0 (double-where: finite values and gradients at invalid poses).

    The model divides only through this (once per quantity) and multiplies by the result:
    XLA treats a division as expensive and will not duplicate it into several fusions, so
    fewer divisions means fewer kernels and less memory traffic when vmapped (see
    ``benchmarks/bench_model.py``).
    """
    ok = x != 0
    return jnp.where(ok, 1.0 / jnp.where(ok, x, 1.0), 0.0)


def _safe_sqrt(x: Array) -> Array:
    ok = x > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


# Cephes' rational minimax approximation of atan on [−tan(π/8), tan(π/8)] (relative error
# ≈ 1e-16): atan(w) = w + w·z·P(z)/Q(z), z = w².
_ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
           -1.228866684490136173410e2, -6.485021904942025371773e1)
_ATAN_Q = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
           4.853903996359136964868e2, 1.945506571482613964425e2)
_TAN_PI_8 = 0.41421356237309503


def _atan2(y: Array, x: Array) -> Array:
    """atan2(y, x) ∈ [−π, π] (the same conventions as ``jnp.arctan2``, signed zeros included),
    as elementwise polynomial arithmetic with one range reduction and two divisions.

    XLA:CPU lowers float64 ``atan2`` to a scalar kernel it cannot fuse or vectorise (≈ 3× the
    cost of this, and half the run time of :func:`model_terms_batch`).  Agrees with
    ``jnp.arctan2`` to ≈ 2 ulp; its derivative is the rational's, equal to the exact one to
    ≈ 1e-15 relative.  atan2(0, 0) = 0 (±0, ±π for signed zeros, as the C library).
    """
    ax, ay = jnp.abs(x), jnp.abs(y)
    hi = jnp.maximum(ax, ay)
    lo = jnp.minimum(ax, ay)
    big = lo > _TAN_PI_8 * hi  # atan(lo/hi) > π/8: reduce by atan((t − 1)/(t + 1)) = atan t − π/4
    num = jnp.where(big, lo - hi, lo)
    den = jnp.where(big, lo + hi, hi)
    w = _safe_div(num, den)
    z = w * w
    pz = (((_ATAN_P[0] * z + _ATAN_P[1]) * z + _ATAN_P[2]) * z + _ATAN_P[3]) * z + _ATAN_P[4]
    qz = ((((z + _ATAN_Q[0]) * z + _ATAN_Q[1]) * z + _ATAN_Q[2]) * z + _ATAN_Q[3]) * z + _ATAN_Q[4]
    a = w + w * (z * pz / qz)
    a = jnp.where(big, a + 0.25 * np.pi, a)  # atan(lo/hi) ∈ [0, π/4]
    a = jnp.where(ay > ax, 0.5 * np.pi - a, a)
    a = jnp.where(jnp.signbit(x), np.pi - a, a)
    return jnp.copysign(a, y)


def _sym2_eigvals(a: Array, b: Array, c: Array) -> tuple[Array, Array]:
    """Eigenvalues (λ_min, λ_max) of the symmetric 2×2 matrix [[a, b], [b, c]]."""
    mean = 0.5 * (a + c)
    rad = _safe_sqrt((0.5 * (a - c)) ** 2 + b**2)
    return mean - rad, mean + rad


def _solve2(m: Mat2, r: Vec2) -> Vec2:
    """Solve the 2×2 system m x = r by Cramer's rule (m non-singular where used)."""
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    inv_det = _reciprocal(det)
    x0 = m[1, 1] * r[0] - m[0, 1] * r[1]
    x1 = m[0, 0] * r[1] - m[1, 0] * r[0]
    return jnp.stack([x0 * inv_det, x1 * inv_det])


def _solve2_entries(a: Array, b: Array, c: Array, d: Array, r0: Array, r1: Array) -> tuple[Array, Array]:
    """Solve [[a, b], [c, d]] x = (r0, r1) by Cramer's rule, in components (any common shape)."""
    inv_det = _reciprocal(a * d - b * c)
    return (d * r0 - b * r1) * inv_det, (a * r1 - c * r0) * inv_det


def _min_norm_entries(jx: Array, jy: Array, fx: Array, fy: Array) -> Array:
    """τ = J (JᵀJ)⁻¹ F with J given by its columns ``jx``, ``jy`` (3, ...) and F = (fx, fy):
    the component form of :func:`min_norm_distribution` (3, ...)."""
    a = _sum_arms(jx * jx)
    b = _sum_arms(jx * jy)
    c = _sum_arms(jy * jy)
    x0, x1 = _solve2_entries(a, b, b, c, fx, fy)
    return jx * _arms(x0) + jy * _arms(x1)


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
    bad = [i for i in range(3) if not (lo < d[i] < hi)]
    if bad:
        detail = "; ".join(f"arm {i + 1}: distance to A{i + 1} is {d[i]:.6g} m" for i in bad)
        raise UnreachablePoseError(
            f"pose {qs} m is unreachable ({detail}; each must lie in the open interval "
            f"({lo:.6g}, {hi:.6g}) m)")
    if nonsingular:
        sin_a = np.asarray(g.sin_alpha)
        for i in range(3):
            if abs(sin_a[i]) < SINGULAR_TOL:
                raise SingularPoseError(
                    f"pose {qs} m is a serial (type I) singularity of arm {i + 1}: "
                    f"|sin α{i + 1}| = {abs(sin_a[i]):.3g} < {SINGULAR_TOL:g} (arm stretched or folded)")
        sig_u = float(_sigma_min_u(g))
        if sig_u < SINGULAR_TOL:
            raise SingularPoseError(
                f"pose {qs} m is a parallel (type II) singularity: the distal links of all arms are "
                f"parallel (σ_min(U) = {sig_u:.3g} < {SINGULAR_TOL:g})")
    return q


# --------------------------------------------------------------------------- kinematics


class ArmGeometry(NamedTuple):
    """Per-arm kinematic quantities at one pose (entry i is arm i), in components.

    Vectors are kept as separate x/y component arrays so that, vmapped over many poses, every
    operation is elementwise on contiguous arrays and XLA fuses the model into few kernels.
    """

    distance: Vec3  #: d_i = ‖C − A_i‖ [m]
    vx: Vec3  #: proximal link unit vector v_i = (cos θ_i, sin θ_i), x component
    vy: Vec3
    ux: Vec3  #: distal link unit vector u_i = (cos ψ_i, sin ψ_i), x component
    uy: Vec3
    sin_alpha: Vec3  #: sin α_i = v_i × u_i
    cos_alpha: Vec3  #: cos α_i = v_i · u_i
    reachable: Mask  #: every arm reaches C

    @property
    def v(self) -> Mat32:
        return jnp.stack([self.vx, self.vy], axis=-1)

    @property
    def u(self) -> Mat32:
        return jnp.stack([self.ux, self.uy], axis=-1)


class _Jac(NamedTuple):
    """Columns of J (rows θ_i) and J_α (rows α_i) as per-arm component arrays (3,)."""

    jx: Vec3
    jy: Vec3
    ax: Vec3
    ay: Vec3

    def active(self) -> Mat32:
        return jnp.stack([self.jx, self.jy], axis=-1)

    def all(self) -> Mat62:
        return jnp.concatenate([jnp.stack([self.jx, self.jy], axis=-1),
                                jnp.stack([self.ax, self.ay], axis=-1)], axis=0)


def _arm_geometry(p: RobotParams, q: Vec2, split: bool = False) -> ArmGeometry:
    """Algebraic inverse kinematics (eqs. (6)–(9)) without trigonometry; NaN-free.  ``split``:
    shared intermediates computed once (:func:`_once`, for the closed loop's small batches).

    With r = C − A_i, d² = |r|², cos γ = (d² + l1² − l2²)/(2 l1 d) and γ the angle between r
    and the proximal link: v = (cos γ/d) r + s (sin γ/d) r⊥, where cos γ/d = (d² + l1² −
    l2²)/(2 l1 d²) and sin γ/d = √(1/d² − (cos γ/d)²), one square root and one division per
    arm.  Out of reach the root's argument is clamped at 0 (finite values; ``reachable`` False).
    """
    l1 = p.proximal_length
    l2 = p.distal_length
    rx = _arms(q[0]) - p.base_positions[:, 0]  # C − A_i
    ry = _arms(q[1]) - p.base_positions[:, 1]
    d2 = rx * rx + ry * ry
    inv_d2 = _reciprocal(d2)
    cg = (d2 + (l1**2 - l2**2)) * (0.5 / l1) * inv_d2  # cos γ / d
    sg = p.working_mode * _safe_sqrt(inv_d2 - cg * cg)  # s·sin γ / d
    ok = (d2 > (l1 - l2) ** 2) & (d2 < (l1 + l2) ** 2)
    cg, sg = _once(split, (cg, sg))
    vx = cg * rx - sg * ry  # v = cos γ e + s sin γ e⊥
    vy = cg * ry + sg * rx
    vx, vy = _once(split, (vx, vy))
    inv_l2 = 1.0 / l2
    ux = (rx - l1 * vx) * inv_l2
    uy = (ry - l1 * vy) * inv_l2
    # sin α = v × u = (v × r)/l2 = −(s sin γ/d) d²/l2 and cos α = v·u = ((cos γ/d) d² − l1)/l2
    return ArmGeometry(_safe_sqrt(d2), vx, vy, ux, uy, -sg * d2 * inv_l2, (cg * d2 - l1) * inv_l2,
                       ok[0] & ok[1] & ok[2])


def inverse_kinematics(p: RobotParams, q: Vec2) -> tuple[Vec3, Vec3]:
    """Joint angles for the end point ``q`` in the working mode ``p.working_mode``.

    Eqs. (6)–(9) (docs/model.md §2): θ_i = φ_i + s_i γ_i, α_i = −2 s_i γ_i for equal links, with
    atan2 so the working mode is kept (the trap of eq. (7) alone, docs/model.md §7).

    Args:
        p: robot parameters.
        q: (2,) end point C = (x, y) [m], world frame.

    Returns:
        ``(theta, alpha)``, each (3,) [rad]; θ_i ∈ (−π, π] from +x, α_i ∈ (−π, π] relative.
    """
    q = _check_pose(p, q, nonsingular=False)
    g = _arm_geometry(p, q)
    theta = _atan2(g.vy, g.vx)
    alpha = _atan2(g.sin_alpha, g.cos_alpha)
    return theta, alpha


def elbow_positions(p: RobotParams, theta: Vec3) -> Mat32:
    """B_i = A_i + l1 (cos θ_i, sin θ_i), (3, 2) [m]."""
    _check_params(p)
    theta = _check_shape("theta", theta, (3,))
    return p.base_positions + p.proximal_length * jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1)


def _circumcentre_entries(bx: Array, by: Array) -> tuple[Array, Array, Array]:
    """(x, y, D) of the circumcentre of the elbows, given their coordinates ``bx``, ``by`` (3, ...)."""
    x1, x2, x3 = bx[0], bx[1], bx[2]
    y1, y2, y3 = by[0], by[1], by[2]
    den = 2.0 * (x1 * (y2 - y3) + x2 * (y3 - y1) + x3 * (y1 - y2))
    n1, n2, n3 = x1**2 + y1**2, x2**2 + y2**2, x3**2 + y3**2
    x = n1 * (y2 - y3) + n2 * (y3 - y1) + n3 * (y1 - y2)
    y = n1 * (x3 - x2) + n2 * (x1 - x3) + n3 * (x2 - x1)
    return _safe_div(x, den), _safe_div(y, den), den


def _circumcentre(b: Mat32) -> tuple[Vec2, Scalar]:
    x, y, den = _circumcentre_entries(b[:, 0], b[:, 1])
    return jnp.stack([x, y]), den


def _forward_kinematics_entries(p: RobotParams, theta: Array) -> tuple[Array, Array]:
    """(x, y) of :func:`forward_kinematics` for angles ``theta`` (3, ...), without checks."""
    bx = p.base_positions[:, 0] + p.proximal_length * jnp.cos(theta)
    by = p.base_positions[:, 1] + p.proximal_length * jnp.sin(theta)
    x, y, _ = _circumcentre_entries(bx, by)
    return x, y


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
    reading of the three encoders; non-zero flags an encoder fault or slip (docs/model.md §2)."""
    b = elbow_positions(p, theta)
    c, _ = _circumcentre(b)
    return jnp.sqrt(jnp.sum((c[None, :] - b) ** 2, axis=-1)) - p.distal_length


def _jacobians(p: RobotParams, g: ArmGeometry) -> _Jac:
    """J rows u_i/(l1 sin α_i) and J_α rows −(v_i/l2 + u_i/l1)/sin α_i (eqs. (13)–(14))."""
    inv_l1 = 1.0 / p.proximal_length
    inv_l2 = 1.0 / p.distal_length
    inv_s = _reciprocal(g.sin_alpha)
    k = inv_l1 * inv_s
    return _Jac(g.ux * k, g.uy * k, -(g.vx * inv_l2 + g.ux * inv_l1) * inv_s,
                -(g.vy * inv_l2 + g.uy * inv_l1) * inv_s)


def _jacobian_dots(p: RobotParams, g: ArmGeometry, j: _Jac, qd: Vec2) -> tuple[_Jac, Vec3, Vec3]:
    """(J̇ and J̇_α, θ̇, α̇) along the task velocity ``qd`` (closed form):
    v̇ = θ̇ v⊥, u̇ = ψ̇ u⊥, (sin α)˙ = cos α · α̇, with v⊥ = (−v_y, v_x)."""
    inv_l1 = 1.0 / p.proximal_length
    inv_l2 = 1.0 / p.distal_length
    th_d = j.jx * qd[0] + j.jy * qd[1]
    al_d = j.ax * qd[0] + j.ay * qd[1]
    psi_d = th_d + al_d
    inv_s = _reciprocal(g.sin_alpha)
    rate = g.cos_alpha * al_d * inv_s  # (sin α)˙ / sin α
    w = psi_d * inv_s * inv_l1
    t = th_d * inv_s * inv_l2
    jd = _Jac(-w * g.uy - j.jx * rate, w * g.ux - j.jy * rate,
              t * g.vy + w * g.uy - j.ax * rate, -t * g.vx - w * g.ux - j.ay * rate)
    return jd, th_d, al_d


def jacobian_active(p: RobotParams, q: Vec2) -> Mat32:
    """J = ∂(θ1, θ2, θ3)/∂(x, y), (3, 2) [rad/m], eq. (13): q̇_a = J q̇_in."""
    q = _check_pose(p, q, nonsingular=True)
    return _jacobians(p, _arm_geometry(p, q)).active()


def jacobian_all(p: RobotParams, q: Vec2) -> Mat62:
    """W = ∂(θ1, θ2, θ3, α1, α2, α3)/∂(x, y), (6, 2) [rad/m], eq. (14)."""
    q = _check_pose(p, q, nonsingular=True)
    return _jacobians(p, _arm_geometry(p, q)).all()


def jacobian_all_dot(p: RobotParams, q: Vec2, qd: Vec2) -> Mat62:
    """Ẇ = dW/dt along the task velocity ``qd`` [m/s], (6, 2) [rad/(m·s)] (used in eq. (2))."""
    q = _check_pose(p, q, nonsingular=True)
    qd = _check_shape("qd", qd, (2,))
    g = _arm_geometry(p, q)
    return _jacobian_dots(p, g, _jacobians(p, g), qd)[0].all()


class SingularityMargins(NamedTuple):
    """Distances from the singularities at a pose (docs/model.md §3); larger is safer."""

    sin_alpha: Vec3  #: |sin α_i|: 0 at a serial (type I) singularity of arm i
    sigma_min_u: Scalar  #: σ_min(U), U = [u1 u2 u3]ᵀ: 0 at a parallel (type II) singularity
    sigma_min_j: Scalar  #: σ_min(J) [rad/m]
    cond_j: Scalar  #: σ_max(J)/σ_min(J) (1 = isotropic); +inf where J loses rank


def _sigma_min_u(g: ArmGeometry) -> Scalar:
    """σ_min(U), U = [u1 u2 u3]ᵀ, from the 2×2 Gram matrix UᵀU."""
    lo, _ = _sym2_eigvals(_sum_arms(g.ux**2), _sum_arms(g.ux * g.uy), _sum_arms(g.uy**2))
    return _safe_sqrt(lo)


def _margins(g: ArmGeometry, j: _Jac) -> SingularityMargins:
    lo, hi = _sym2_eigvals(_sum_arms(j.jx**2), _sum_arms(j.jx * j.jy), _sum_arms(j.jy**2))
    s_lo = _safe_sqrt(lo)
    cond = jnp.where(lo > 0, _safe_sqrt(hi * _reciprocal(lo)), jnp.inf)
    return SingularityMargins(jnp.abs(g.sin_alpha), _sigma_min_u(g), s_lo, cond)


def singularity_margins(p: RobotParams, q: Vec2) -> SingularityMargins:
    """|sin α_i|, σ_min(U), σ_min(J) and cond(J) at ``q`` (docs/model.md §3).

    Defined at every reachable pose (a singular pose is allowed here: its margin is 0).
    """
    q = _check_pose(p, q, nonsingular=False)
    g = _arm_geometry(p, q)
    return _margins(g, _jacobians(p, g))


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
    return _pose_valid_entries(p, q, eps_sin, eps_u)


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


class TaskDynamics(NamedTuple):
    """Everything the controllers need at one state, computed in one pass (shared terms)."""

    jacobian: Mat32  #: J (3, 2) [rad/m]
    mass: Mat2  #: M̂ (2, 2) [kg]
    coriolis: Mat2  #: Ĉ (2, 2) [kg/s]
    gravity: Vec2  #: N̂ (2,) [N]


def _gravity_arms(p: RobotParams, g: ArmGeometry) -> tuple[Vec3, Vec3]:
    """Per arm, N_i = ∂V_i/∂(θ_i, α_i) of the open chain's potential (eq. (2)): (n_θ, n_α)."""
    gx, gy = p.gravity[0], p.gravity[1]
    vperp_g = -g.vy * gx + g.vx * gy  # v⊥ · g
    uperp_g = -g.uy * gx + g.ux * gy
    n_a = -p.distal_mass * p.distal_com * uperp_g
    n_t = -(p.proximal_mass * p.proximal_com + p.distal_mass * p.proximal_length) * vperp_g + n_a
    return n_t, n_a


def _gravity_entries(p: RobotParams, g: ArmGeometry, j: _Jac) -> tuple[Scalar, Scalar]:
    """N̂ = WᵀN − m_e g, with N = ∂V/∂(θ, α) of the open chain's potential (eq. (2))."""
    n_t, n_a = _gravity_arms(p, g)
    me = p.end_effector_mass
    return (_sum_arms(j.jx * n_t + j.ax * n_a) - me * p.gravity[0],
            _sum_arms(j.jy * n_t + j.ay * n_a) - me * p.gravity[1])


def _gravity(p: RobotParams, g: ArmGeometry, j: _Jac) -> Vec2:
    return jnp.stack(_gravity_entries(p, g, j))


def _mat2(a: Scalar, b: Scalar, c: Scalar, d: Scalar) -> Mat2:
    return jnp.stack([jnp.stack([a, b]), jnp.stack([c, d])])


def _mass_entries(p: RobotParams, j: _Jac, m11: Vec3, m12: Vec3, m22: Vec3) -> tuple[Scalar, Scalar, Scalar]:
    """Entries (m_xx, m_xy, m_yy) of M̂ = Σ_i Ŵ_iᵀ M_i Ŵ_i + m_e I, Ŵ_i = [J_i; J_α,i] (eq. (2))."""
    me = p.end_effector_mass
    # rows of M_i Ŵ_i
    r0x, r0y = m11 * j.jx + m12 * j.ax, m11 * j.jy + m12 * j.ay
    r1x, r1y = m12 * j.jx + m22 * j.ax, m12 * j.jy + m22 * j.ay
    return (_sum_arms(j.jx * r0x + j.ax * r1x) + me,
            _sum_arms(j.jx * r0y + j.ax * r1y),  # = the (y, x) entry: M̂ is symmetric
            _sum_arms(j.jy * r0y + j.ay * r1y) + me)


def _mass_coriolis_entries(p: RobotParams, g: ArmGeometry, j: _Jac, jd: _Jac, th_d: Vec3, al_d: Vec3,
                           m11: Vec3, m12: Vec3, m22: Vec3) -> tuple[Scalar, ...]:
    """Entries (m_xx, m_xy, m_yy, c_xx, c_xy, c_yx, c_yy) of M̂ = Σ_i Ŵ_iᵀ M_i Ŵ_i and
    Ĉ = Σ_i Ŵ_iᵀ (M_i Ẇ_i + C_i Ŵ_i), Ŵ_i = [J_i; J_α,i] (2×2): the block structure of W, M and
    C over the arms, written out entry by entry (eq. (2))."""
    m_xx, m_xy, m_yy = _mass_entries(p, j, m11, m12, m22)
    # C_i = [[h α̇, h(θ̇+α̇)], [−h θ̇, 0]], h = −m2 l1 lc2 sin α (Christoffel form, docs/model.md §4)
    h = -p.distal_mass * p.proximal_length * p.distal_com * g.sin_alpha
    ha, hp, ht = h * al_d, h * (th_d + al_d), h * th_d
    c0x = m11 * jd.jx + m12 * jd.ax + ha * j.jx + hp * j.ax
    c0y = m11 * jd.jy + m12 * jd.ay + ha * j.jy + hp * j.ay
    c1x = m12 * jd.jx + m22 * jd.ax - ht * j.jx
    c1y = m12 * jd.jy + m22 * jd.ay - ht * j.jy
    return (m_xx, m_xy, m_yy,
            _sum_arms(j.jx * c0x + j.ax * c1x), _sum_arms(j.jx * c0y + j.ax * c1y),
            _sum_arms(j.jy * c0x + j.ay * c1x), _sum_arms(j.jy * c0y + j.ay * c1y))


def _mass_coriolis(p: RobotParams, g: ArmGeometry, j: _Jac, jd: _Jac, th_d: Vec3,
                   al_d: Vec3) -> tuple[Mat2, Mat2]:
    """(M̂, Ĉ) as 2×2 matrices (see :func:`_mass_coriolis_entries`)."""
    m_xx, m_xy, m_yy, c_xx, c_xy, c_yx, c_yy = _mass_coriolis_entries(
        p, g, j, jd, th_d, al_d, *joint_mass_matrices(p, g.cos_alpha))
    return _mat2(m_xx, m_xy, m_xy, m_yy), _mat2(c_xx, c_xy, c_yx, c_yy)


def _materialize_leaf(x: Array) -> Array:
    if not jnp.issubdtype(jnp.result_type(x), jnp.floating):
        return x
    # x + (−0) == x exactly for every x (±0, ±inf and NaN included); XLA keeps the reduction
    # as its own kernel, so x is computed once and read by its consumers
    return jnp.sum(jnp.stack([x, jnp.full_like(x, -0.0)]), axis=0)


_barrier = jax.lax.optimization_barrier


def _once(split: bool, tree: _T) -> _T:
    """Each floating leaf of ``tree`` computed once by XLA:CPU when ``split``: a sum with −0 over a
    new axis of size 2 (:func:`_materialize_leaf`), a reduction, which XLA:CPU without
    multi-output fusion does not duplicate into every consumer (:func:`redpar._xla.materialise_by_hand`).
    Changes no value, nor gradient."""
    return jax.tree_util.tree_map(_materialize_leaf, tree) if split else tree


class _TaskDynamicsEntries(NamedTuple):
    """:class:`TaskDynamics` in components: J's columns (3, ...) and the entries of M̂, Ĉ, N̂."""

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


def _task_dynamics_entries(p: RobotParams, q: Vec2 | tuple[Array, Array],
                           qd: Vec2 | tuple[Array, Array]) -> tuple[_TaskDynamicsEntries, ArmGeometry]:
    """J, M̂, Ĉ, N̂ in components, with shared intermediates; no checks.

    ``q`` and ``qd`` may be (2,) vectors or pairs of component arrays of any common shape S,
    provided the per-arm leaves of ``p`` broadcast as (3, *S) (the closed loop's batch-last
    layout, :mod:`redpar.sim`): every operation is elementwise, and no small matrix is built.

    The ``optimization_barrier`` calls change no value.  They mark the shared intermediates
    (geometry, Jacobians, matrix entries) so that XLA's early passes keep them as single values;
    measured on the closed-loop benchmark they halve its compile time (8.2 s → 4.4 s,
    ``python -m benchmarks sim -- --duration 1``).  XLA:CPU removes the barriers before
    fusion, so they do not change run time there.  (The closed loop uses
    :func:`_dynamics_action` instead.)
    """
    g = _barrier(_arm_geometry(p, q))
    j = _barrier(_jacobians(p, g))
    jd, th_d, al_d = _barrier(_jacobian_dots(p, g, j, qd))
    m11, m12, m22 = joint_mass_matrices(p, g.cos_alpha)
    entries = _barrier(_mass_coriolis_entries(p, g, j, jd, th_d, al_d, m11, m12, m22)
                       + tuple(_gravity_entries(p, g, j)))
    return _TaskDynamicsEntries(j.jx, j.jy, *entries), g


def _task_dynamics(p: RobotParams, q: Vec2, qd: Vec2) -> tuple[TaskDynamics, ArmGeometry]:
    """J, M̂, Ĉ, N̂ as matrices, assembled from :func:`_task_dynamics_entries`."""
    e, g = _task_dynamics_entries(p, q, qd)
    return TaskDynamics(jnp.stack([e.jx, e.jy], axis=-1), _mat2(e.m_xx, e.m_xy, e.m_xy, e.m_yy),
                        _mat2(e.c_xx, e.c_xy, e.c_yx, e.c_yy), jnp.stack([e.n_x, e.n_y])), g


class _DynamicsAction(NamedTuple):
    """J's columns (3, ...), M̂'s entries and h = Ĉ(q, q̇) w + N̂ (see :func:`_dynamics_action`)."""

    jx: Array
    jy: Array
    m_xx: Array
    m_xy: Array  #: = m_yx
    m_yy: Array
    h_x: Array
    h_y: Array


class _ArmConstants(NamedTuple):
    """Pose-independent per-arm coefficients of :func:`_dynamics_action` (3, ...)."""

    inv_l1: Array  #: 1/l1 [1/m]
    inv_l2: Array  #: 1/l2 [1/m]
    a1: Array  #: m1 lc1² + I1 + m2 l1² + I_act [kg·m²]
    a2: Array  #: m2 lc2² + I2 [kg·m²]
    b: Array  #: m2 l1 lc2 [kg·m²]
    g_t: Array  #: (m1 lc1 + m2 l1) [kg·m]
    g_p: Array  #: m2 lc2 [kg·m]


def _arm_constants(p: RobotParams) -> _ArmConstants:
    """The coefficients :func:`_dynamics_action` needs from ``p`` (compute once per simulation:
    the closed loop evaluates the model 17 times per tick on the same robot)."""
    l1 = p.proximal_length
    return _ArmConstants(
        1.0 / l1 + jnp.zeros_like(p.distal_mass), 1.0 / p.distal_length + jnp.zeros_like(p.distal_mass),
        p.proximal_mass * p.proximal_com**2 + p.proximal_inertia + p.distal_mass * l1**2 + p.actuator_inertia,
        p.distal_mass * p.distal_com**2 + p.distal_inertia, p.distal_mass * l1 * p.distal_com,
        p.proximal_mass * p.proximal_com + p.distal_mass * l1, p.distal_mass * p.distal_com)


def _dynamics_action(p: RobotParams, q: Vec2 | tuple[Array, Array], qd: Vec2 | tuple[Array, Array],
                     w: Vec2 | tuple[Array, Array], split: bool = False,
                     k: _ArmConstants | None = None, gravity: bool = True) -> _DynamicsAction:
    """J, M̂ and the action h = Ĉ(q, q̇)·w + N̂ on one vector ``w`` [m/s], without forming Ĉ.

    What the plant (w = q̇: M̂q̈ = Jᵀτ − h) and the SMC law (w = q̇_r) need, in about half the
    arithmetic of :func:`_task_dynamics_entries` (the closed loop evaluates it 17 times per tick).
    The same M̂ and Ĉ (eq. (2)), written in each arm's absolute angles φ_i = (θ_i, ψ_i),
    ψ = θ + α, a constant linear change of the joint coordinates that leaves Ŵᵀ M Ŵ and the
    Christoffel-form Ŵᵀ(M Ẇ + C Ŵ) unchanged:

    - M_φ = [[a1, b cos α], [b cos α, a2]], a1 = m1 lc1² + I1 + m2 l1² + I_act,
      a2 = m2 lc2² + I2, b = m2 l1 lc2; C_φ = b sin α [[0, −ψ̇], [θ̇, 0]];
      N_φ = (−(m1 lc1 + m2 l1) v⊥·g, −m2 lc2 u⊥·g).
    - Rows W_i = [u_i/(l1 sin α_i); −v_i/(l2 sin α_i)] (eq. (13), ψ̇ = θ̇ + α̇), and the closure
      C̈ = l1 θ̈ v⊥ − l1 θ̇² v + l2 ψ̈ u⊥ − l2 ψ̇² u gives Ẇ_i along q̇ applied to w (the
      symmetric bilinear form of the Hessians of θ_i, ψ_i):
      J̇ w = (l1 cos α θ̇ θ̇_w + l2 ψ̇ ψ̇_w)/(l1 sin α), J̇_ψ w = −(l1 θ̇ θ̇_w + l2 cos α ψ̇ ψ̇_w)/(l2 sin α),
      θ̇_w = J w, ψ̇_w = J_ψ w.

    Shapes as :func:`_task_dynamics_entries` (components of any common shape, arms leading);
    agreement with the matrix form to rounding is tested (``tests/test_model.py``).  ``split``:
    shared intermediates computed once (:func:`_once`; only without multi-output fusion).  ``k``:
    :func:`_arm_constants` of ``p``, if precomputed.  ``gravity`` False: the caller knows
    ``p.gravity`` is zero (the horizontal robot), and N̂ = 0 is not computed.
    """
    k = _arm_constants(p) if k is None else k
    g = _arm_geometry(p, q, split)
    l1, l2 = p.proximal_length, p.distal_length
    inv_s = _reciprocal(g.sin_alpha)
    kt = inv_s * k.inv_l1
    kp = -inv_s * k.inv_l2
    jx, jy = g.ux * kt, g.uy * kt  # J_i (eq. (13))
    px, py = g.vx * kp, g.vy * kp  # J_ψ,i
    kt, kp, jx, jy, px, py, sin_a, c = _once(split, (kt, kp, jx, jy, px, py, g.sin_alpha, g.cos_alpha))
    vx, vy = _arms(qd[0]), _arms(qd[1])
    wx, wy = _arms(w[0]), _arms(w[1])  # = (vx, vy) for w = q̇: XLA merges the two
    th_d = jx * vx + jy * vy
    ps_d = px * vx + py * vy
    th_w = jx * wx + jy * wy
    ps_w = px * wx + py * wy
    tt, pp = th_d * th_w, ps_d * ps_w
    jdw = (l1 * c * tt + l2 * pp) * kt
    pdw = (l1 * tt + l2 * c * pp) * kp
    a1, a2 = k.a1, k.a2
    bc, bs = k.b * c, k.b * sin_a
    bt = a1 * jdw + bc * pdw - bs * ps_d * ps_w
    bp = bc * jdw + a2 * pdw + bs * th_d * th_w
    if gravity:
        gx, gy = p.gravity[0], p.gravity[1]
        bt = bt - k.g_t * (g.vx * gy - g.vy * gx)
        bp = bp - k.g_p * (g.ux * gy - g.uy * gx)
    bt, bp = _once(split, (bt, bp))
    me = p.end_effector_mass
    r0x, r0y = a1 * jx + bc * px, a1 * jy + bc * py
    r1x, r1y = bc * jx + a2 * px, bc * jy + a2 * py
    hx, hy = _sum_arms(jx * bt + px * bp), _sum_arms(jy * bt + py * bp)
    if gravity:
        hx, hy = hx - me * p.gravity[0], hy - me * p.gravity[1]
    return _DynamicsAction(
        jx, jy, _sum_arms(jx * r0x + px * r1x) + me, _sum_arms(jx * r0y + px * r1y),
        _sum_arms(jy * r0y + py * r1y) + me, hx, hy)


def _pose_valid_entries(p: RobotParams, q: Vec2 | tuple[Array, Array], eps_sin: float,
                        eps_u: float, split: bool = False) -> Array:
    """:func:`pose_valid` without checks, for component arrays (see :func:`_task_dynamics_entries`)."""
    g = _arm_geometry(p, q, split)
    s = jnp.abs(g.sin_alpha)
    ok_sin = (s[0] >= eps_sin) & (s[1] >= eps_sin) & (s[2] >= eps_sin)
    return g.reachable & ok_sin & (_sigma_min_u(g) >= eps_u)


class ModelTerms(NamedTuple):
    """The whole model at one state (see :func:`model_terms`)."""

    theta: Vec3  #: actuated angles [rad]
    alpha: Vec3  #: passive elbow angles [rad]
    jacobian_all: Mat62  #: W (its first three rows are J) [rad/m]
    jacobian_all_dot: Mat62  #: Ẇ along q̇ [rad/(m·s)]
    mass: Mat2  #: M̂ [kg]
    coriolis: Mat2  #: Ĉ [kg/s]
    gravity: Vec2  #: N̂ [N]
    margins: SingularityMargins
    valid: Mask  #: :func:`pose_valid` with the default tolerances


def _model_terms(p: RobotParams, q: Vec2, qd: Vec2) -> ModelTerms:
    g = _arm_geometry(p, q)
    j = _jacobians(p, g)
    jd, th_d, al_d = _jacobian_dots(p, g, j, qd)
    mass, cor = _mass_coriolis(p, g, j, jd, th_d, al_d)
    mg = _margins(g, j)
    valid = g.reachable & jnp.all(mg.sin_alpha >= SINGULAR_TOL) & (mg.sigma_min_u >= SINGULAR_TOL)
    return ModelTerms(_atan2(g.vy, g.vx), _atan2(g.sin_alpha, g.cos_alpha), j.all(), jd.all(),
                      mass, cor, _gravity(p, g, j), mg, valid)


def model_terms(p: RobotParams, q: Vec2, qd: Vec2) -> ModelTerms:
    """IK angles, W, Ẇ, M̂, Ĉ, N̂, the singularity margins and the validity mask at (q, q̇),
    computed in one pass with shared intermediates.  For many poses use
    :func:`model_terms_batch`."""
    q = _check_pose(p, q, nonsingular=False)
    qd = _check_shape("qd", qd, (2,))
    return _model_terms(p, q, qd)


class WorkspaceTerms(NamedTuple):
    """The whole model over n states, as a structure of arrays (from :func:`model_terms_batch`).

    Every field has the batch axis first: per-arm fields are (n, 3) (column i is arm i), the
    rest (n,).  The properties assemble the familiar matrices, (n, 3, 2), (n, 6, 2), (n, 2, 2),
    when asked for.  Keeping the columns apart is what makes the batch evaluation fast: XLA
    would otherwise recompute the model inside the kernels that interleave the outputs.
    """

    theta: Float[Array, "n 3"]  #: actuated angles [rad]
    alpha: Float[Array, "n 3"]  #: passive elbow angles [rad]
    j_x: Float[Array, "n 3"]  #: ∂θ_i/∂x, column 0 of J [rad/m]
    j_y: Float[Array, "n 3"]  #: ∂θ_i/∂y
    j_alpha_x: Float[Array, "n 3"]  #: ∂α_i/∂x, column 0 of W's rows 4–6
    j_alpha_y: Float[Array, "n 3"]
    jd_x: Float[Array, "n 3"]  #: d/dt of j_x along q̇ [rad/(m·s)]
    jd_y: Float[Array, "n 3"]
    jd_alpha_x: Float[Array, "n 3"]
    jd_alpha_y: Float[Array, "n 3"]
    mass_xx: Float[Array, " n"]  #: M̂ entries [kg] (M̂ is symmetric: xy = yx)
    mass_xy: Float[Array, " n"]
    mass_yy: Float[Array, " n"]
    coriolis_xx: Float[Array, " n"]  #: Ĉ entries [kg/s]
    coriolis_xy: Float[Array, " n"]
    coriolis_yx: Float[Array, " n"]
    coriolis_yy: Float[Array, " n"]
    sin_alpha: Float[Array, "n 3"]  #: |sin α_i|
    sigma_min_u: Float[Array, " n"]  #: σ_min(U)
    sigma_min_j: Float[Array, " n"]  #: σ_min(J) [rad/m]
    cond_j: Float[Array, " n"]  #: cond(J)
    valid: Bool[Array, " n"]  #: :func:`pose_valid` with the default tolerances

    @property
    def jacobian_active(self) -> Float[Array, "n 3 2"]:
        return jnp.stack([self.j_x, self.j_y], axis=-1)

    @property
    def jacobian_all(self) -> Float[Array, "n 6 2"]:
        return jnp.stack([jnp.concatenate([self.j_x, self.j_alpha_x], -1),
                          jnp.concatenate([self.j_y, self.j_alpha_y], -1)], axis=-1)

    @property
    def jacobian_all_dot(self) -> Float[Array, "n 6 2"]:
        return jnp.stack([jnp.concatenate([self.jd_x, self.jd_alpha_x], -1),
                          jnp.concatenate([self.jd_y, self.jd_alpha_y], -1)], axis=-1)

    @property
    def mass(self) -> Float[Array, "n 2 2"]:
        return jnp.stack([jnp.stack([self.mass_xx, self.mass_xy], -1),
                          jnp.stack([self.mass_xy, self.mass_yy], -1)], axis=-2)

    @property
    def coriolis(self) -> Float[Array, "n 2 2"]:
        return jnp.stack([jnp.stack([self.coriolis_xx, self.coriolis_xy], -1),
                          jnp.stack([self.coriolis_yx, self.coriolis_yy], -1)], axis=-2)


def _workspace_terms(p: RobotParams, q: Vec2, qd: Vec2) -> WorkspaceTerms:
    g = jax.lax.optimization_barrier(_arm_geometry(p, q))
    j = jax.lax.optimization_barrier(_jacobians(p, g))
    jd, th_d, al_d = jax.lax.optimization_barrier(_jacobian_dots(p, g, j, qd))
    # the entries themselves: stacking them into 2×2 matrices and slicing them out again
    # leaves (2, n) concatenations in the compiled program that recompute the whole chain
    m_xx, m_xy, m_yy, c_xx, c_xy, c_yx, c_yy = _mass_coriolis_entries(
        p, g, j, jd, th_d, al_d, *joint_mass_matrices(p, g.cos_alpha))
    mg = _margins(g, j)
    ok_sin = mg.sin_alpha >= SINGULAR_TOL
    valid = g.reachable & ok_sin[0] & ok_sin[1] & ok_sin[2] & (mg.sigma_min_u >= SINGULAR_TOL)
    return WorkspaceTerms(
        _atan2(g.vy, g.vx), _atan2(g.sin_alpha, g.cos_alpha), j.jx, j.jy, j.ax, j.ay,
        jd.jx, jd.jy, jd.ax, jd.ay, m_xx, m_xy, m_yy, c_xx, c_xy, c_yx, c_yy, mg.sin_alpha,
        mg.sigma_min_u, mg.sigma_min_j, mg.cond_j, valid)


def model_terms_batch(p: RobotParams, q: Float[Array, "n 2"], qd: Float[Array, "n 2"]) -> WorkspaceTerms:
    """The whole model over a batch of states (leading axis n), for workspace sweeps.

    The same closed forms as the single-pose functions, vmapped.  The result is a structure of
    arrays (:class:`WorkspaceTerms`) rather than stacked matrices: XLA:CPU would otherwise
    recompute the model inside each kernel that interleaves entries into (n, 6, 2) and (n, 2, 2)
    outputs, which measured slower (``benchmarks/bench_model.py``).  No per-pose
    validation (use ``valid``); wrap in ``jax.jit`` for repeated use.
    """
    _check_params(p)
    q, qd = jnp.asarray(q, jnp.float64), jnp.asarray(qd, jnp.float64)
    if q.ndim != 2 or q.shape[-1] != 2 or qd.shape != q.shape:
        raise InvalidInputError(f"q and qd: expected matching shapes (n, 2), got {q.shape} and {qd.shape}")
    return jax.vmap(lambda a, b: _workspace_terms(p, a, b))(q, qd)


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
    """Ĉ = WᵀMẆ + WᵀCW, (2, 2) [kg/s], eq. (2), with C in Christoffel form (docs/model.md §4), so
    that dM̂/dt − 2Ĉ is skew-symmetric."""
    q = _check_pose(p, q, nonsingular=True)
    qd = _check_shape("qd", qd, (2,))
    return _task_dynamics(p, q, qd)[0].coriolis


def gravity_task(p: RobotParams, q: Vec2) -> Vec2:
    """N̂ = WᵀN (+ end-effector weight), (2,) [N], eq. (2); 0 for the horizontal paper robot."""
    q = _check_pose(p, q, nonsingular=True)
    g = _arm_geometry(p, q)
    return _gravity(p, g, _jacobians(p, g))


def kinetic_energy(p: RobotParams, q: Vec2, qd: Vec2) -> Scalar:
    """½ q̇ᵀ M̂ q̇ [J]."""
    qd = _check_shape("qd", qd, (2,))
    return 0.5 * qd @ mass_matrix_task(p, q) @ qd


def null_space_vector(jac: Mat32) -> Vec3:
    """Unit n with Jᵀn = 0 (3,): the cross product of J's columns, normalised.

    Every τ = τ_mn + λ n gives the same task force Jᵀτ (docs/model.md §6, redundancy).
    """
    n = jnp.cross(jac[:, 0], jac[:, 1])
    return _safe_div(n, jnp.sqrt(jnp.sum(n * n)))


def min_norm_distribution(jac: Mat32, force: Vec2) -> Vec3:
    """τ = J (JᵀJ)⁻¹ F, the minimum-norm solution of Jᵀτ = F (eqs. (17)–(18)), (3,) [N·m]."""
    return _min_norm_entries(jac[:, 0], jac[:, 1], force[0], force[1])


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
