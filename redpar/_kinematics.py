"""Kinematics of the 3-RR robot: geometry, inverse and forward kinematics, Jacobians, singularity
margins, validity, and the eager input checks (docs/model.md §2–§3; paper eqs. (3)–(9), (13)–(14)).

Frames, units and conventions are those of :mod:`redpar.model_jax`, which re-exports the public
functions defined here; the component-level ones (``arm_geometry``, ``jacobians``, …) are public
through :mod:`redpar.kernels`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from ._numerics import arms, once, reciprocal, safe_div, safe_sqrt, sum_arms, sym2_eigvals
from ._numerics import atan2 as atan2
from ._pytree import is_concrete
from ._types import Array, Mask, Mat32, Mat62, Scalar, Vec2, Vec3
from .errors import InvalidInputError, SingularPoseError, UnreachablePoseError
from .params import RobotParams

#: Eager calls raise :class:`SingularPoseError` when |sin α_i| or σ_min(U) falls below this.
#: At |sin α| = 1e-6, J's entries exceed 5e6 rad/m and M̂'s condition number 1e12, so float64
#: results would carry almost no correct digits; yet 1e-6 is far below any margin that matters
#: physically (the verification suites certify ε of order 0.1).  It flags poses *on* (or
#: numerically at) a singularity, and nothing else.
SINGULAR_TOL: float = 1e-6


# --------------------------------------------------------------------------- input checks


def check_shape(name: str, x: Array, shape: tuple[int, ...]) -> Array:
    """``x`` as a float64 array of exactly ``shape``, or :class:`InvalidInputError` naming ``name``.

    The shape and dtype are checked always (they are static under ``jit``); finiteness only when
    ``x`` is concrete (an eager call).
    """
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


def check_params(p: RobotParams) -> None:
    """:class:`InvalidInputError` unless ``p`` is a :class:`~redpar.params.RobotParams`."""
    if not isinstance(p, RobotParams):
        raise InvalidInputError(f"p: expected RobotParams, got {type(p).__name__}")


def check_pose(p: RobotParams, q: Array, *, nonsingular: bool) -> Array:
    """``q`` (2,) [m] checked for the model: shape and dtype always (static under ``jit``); when
    eager also finiteness, reach (:class:`UnreachablePoseError` naming the arm) and, with
    ``nonsingular``, the type I and type II singularities (:class:`SingularPoseError`, at
    :data:`SINGULAR_TOL`).  Returns ``q`` as float64."""
    check_params(p)
    q = check_shape("q", q, (2,))
    if not is_concrete(p, q):
        return q
    g = arm_geometry(p, q)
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
        sig_u = float(sigma_min_u(g))
        if sig_u < SINGULAR_TOL:
            raise SingularPoseError(
                f"pose {qs} m is a parallel (type II) singularity: the distal links of all arms are "
                f"parallel (σ_min(U) = {sig_u:.3g} < {SINGULAR_TOL:g})")
    return q


# --------------------------------------------------------------------------- kinematics


class ArmGeometry(NamedTuple):
    """Per-arm kinematic quantities at a pose, in components: each per-arm field is (3, *S) (entry i is
    arm i), ``reachable`` is (S).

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


class Jacobians(NamedTuple):
    """The columns of J (rows θ_i, eq. (13)) and J_α (rows α_i, W's rows 4–6, eq. (14)) as per-arm
    component arrays (3, *S) [rad/m]: θ̇_i = jx_i ẋ + jy_i ẏ, α̇_i = ax_i ẋ + ay_i ẏ."""

    jx: Vec3  #: ∂θ_i/∂x
    jy: Vec3  #: ∂θ_i/∂y
    ax: Vec3  #: ∂α_i/∂x
    ay: Vec3  #: ∂α_i/∂y

    def active(self) -> Mat32:
        """J (3, 2), for one pose."""
        return jnp.stack([self.jx, self.jy], axis=-1)

    def all(self) -> Mat62:
        """W (6, 2), for one pose."""
        return jnp.concatenate([jnp.stack([self.jx, self.jy], axis=-1),
                                jnp.stack([self.ax, self.ay], axis=-1)], axis=0)


def arm_geometry(p: RobotParams, q: Vec2 | tuple[Array, Array], split: bool = False) -> ArmGeometry:
    """Algebraic inverse kinematics (eqs. (6)–(9)) without trigonometry; NaN-free; no checks.

    ``q``: the end point C [m], world frame, a (2,) vector or a pair (x, y) of arrays of any common
    shape S (then ``p``'s per-arm leaves must broadcast against (3, *S)).  ``split``: shared
    intermediates computed once (:func:`~redpar._numerics.once`, a compile choice).

    With r = C − A_i, d² = |r|², cos γ = (d² + l1² − l2²)/(2 l1 d) and γ the angle between r
    and the proximal link: v = (cos γ/d) r + s (sin γ/d) r⊥, where cos γ/d = (d² + l1² −
    l2²)/(2 l1 d²) and sin γ/d = √(1/d² − (cos γ/d)²), one square root and one division per
    arm.  Out of reach the root's argument is clamped at 0 (finite values; ``reachable`` False).
    """
    l1 = p.proximal_length
    l2 = p.distal_length
    rx = arms(q[0]) - p.base_positions[:, 0]  # C − A_i
    ry = arms(q[1]) - p.base_positions[:, 1]
    d2 = rx * rx + ry * ry
    inv_d2 = reciprocal(d2)
    cg = (d2 + (l1**2 - l2**2)) * (0.5 / l1) * inv_d2  # cos γ / d
    sg = p.working_mode * safe_sqrt(inv_d2 - cg * cg)  # s·sin γ / d
    ok = (d2 > (l1 - l2) ** 2) & (d2 < (l1 + l2) ** 2)
    cg, sg = once(split, (cg, sg))
    vx = cg * rx - sg * ry  # v = cos γ e + s sin γ e⊥
    vy = cg * ry + sg * rx
    vx, vy = once(split, (vx, vy))
    inv_l2 = 1.0 / l2
    ux = (rx - l1 * vx) * inv_l2
    uy = (ry - l1 * vy) * inv_l2
    # sin α = v × u = (v × r)/l2 = −(s sin γ/d) d²/l2 and cos α = v·u = ((cos γ/d) d² − l1)/l2
    return ArmGeometry(safe_sqrt(d2), vx, vy, ux, uy, -sg * d2 * inv_l2, (cg * d2 - l1) * inv_l2,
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
    q = check_pose(p, q, nonsingular=False)
    g = arm_geometry(p, q)
    theta = atan2(g.vy, g.vx)
    alpha = atan2(g.sin_alpha, g.cos_alpha)
    return theta, alpha


def elbow_positions(p: RobotParams, theta: Vec3) -> Mat32:
    """B_i = A_i + l1 (cos θ_i, sin θ_i), (3, 2) [m]."""
    check_params(p)
    theta = check_shape("theta", theta, (3,))
    return p.base_positions + p.proximal_length * jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1)


def circumcentre_entries(bx: Array, by: Array) -> tuple[Array, Array, Array]:
    """(x, y, D) of the circumcentre of the elbows B_i (eqs. (3)–(5)), given their coordinates ``bx``,
    ``by`` (3, *S) [m]; D = 0 (collinear elbows) gives (0, 0)."""
    x1, x2, x3 = bx[0], bx[1], bx[2]
    y1, y2, y3 = by[0], by[1], by[2]
    den = 2.0 * (x1 * (y2 - y3) + x2 * (y3 - y1) + x3 * (y1 - y2))
    n1, n2, n3 = x1**2 + y1**2, x2**2 + y2**2, x3**2 + y3**2
    x = n1 * (y2 - y3) + n2 * (y3 - y1) + n3 * (y1 - y2)
    y = n1 * (x3 - x2) + n2 * (x1 - x3) + n3 * (x2 - x1)
    return safe_div(x, den), safe_div(y, den), den


def circumcentre(b: Mat32) -> tuple[Vec2, Scalar]:
    """(C (2,), D) for the elbows ``b`` (3, 2) [m] (see :func:`circumcentre_entries`)."""
    x, y, den = circumcentre_entries(b[:, 0], b[:, 1])
    return jnp.stack([x, y]), den


def forward_kinematics_entries(p: RobotParams, theta: Array) -> tuple[Array, Array]:
    """End point (x, y) [m] of :func:`forward_kinematics` (eqs. (3)–(5)) for actuated angles ``theta``
    (3, *S) [rad], without checks; (0, 0) where the elbows are collinear."""
    bx = p.base_positions[:, 0] + p.proximal_length * jnp.cos(theta)
    by = p.base_positions[:, 1] + p.proximal_length * jnp.sin(theta)
    x, y, _ = circumcentre_entries(bx, by)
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
    c, den = circumcentre(b)
    if is_concrete(den) and abs(float(den)) < SINGULAR_TOL * float(p.proximal_length) ** 2:
        raise SingularPoseError(
            f"forward kinematics undefined for theta = {np.asarray(theta).tolist()} rad: "
            f"the elbows B1, B2, B3 are collinear (D = {float(den):.3g})")
    return c


def closure_residuals(p: RobotParams, theta: Vec3) -> Vec3:
    """‖C − B_i‖ − l2 for C = :func:`forward_kinematics` (3,) [m]: zero for a consistent
    reading of the three encoders; non-zero flags an encoder fault or slip (docs/model.md §2)."""
    b = elbow_positions(p, theta)
    c, _ = circumcentre(b)
    return jnp.sqrt(jnp.sum((c[None, :] - b) ** 2, axis=-1)) - p.distal_length


def jacobians(p: RobotParams, g: ArmGeometry) -> Jacobians:
    """J rows u_i/(l1 sin α_i) and J_α rows −(v_i/l2 + u_i/l1)/sin α_i (eqs. (13)–(14)) from the
    geometry ``g`` (components (3, *S)); 0 rows where sin α_i = 0 (no NaN)."""
    inv_l1 = 1.0 / p.proximal_length
    inv_l2 = 1.0 / p.distal_length
    inv_s = reciprocal(g.sin_alpha)
    k = inv_l1 * inv_s
    return Jacobians(g.ux * k, g.uy * k, -(g.vx * inv_l2 + g.ux * inv_l1) * inv_s,
                     -(g.vy * inv_l2 + g.uy * inv_l1) * inv_s)


def jacobian_dots(p: RobotParams, g: ArmGeometry, j: Jacobians, qd: Vec2 | tuple[Array, Array]) -> Jacobians:
    """J̇ and J̇_α along the task velocity ``qd`` [m/s] (closed form), components (3, *S) [rad/(m·s)]:
    v̇ = θ̇ v⊥, u̇ = ψ̇ u⊥, (sin α)˙ = cos α · α̇, with v⊥ = (−v_y, v_x)."""
    inv_l1 = 1.0 / p.proximal_length
    inv_l2 = 1.0 / p.distal_length
    th_d = j.jx * qd[0] + j.jy * qd[1]
    al_d = j.ax * qd[0] + j.ay * qd[1]
    psi_d = th_d + al_d
    inv_s = reciprocal(g.sin_alpha)
    rate = g.cos_alpha * al_d * inv_s  # (sin α)˙ / sin α
    w = psi_d * inv_s * inv_l1
    t = th_d * inv_s * inv_l2
    return Jacobians(-w * g.uy - j.jx * rate, w * g.ux - j.jy * rate,
                     t * g.vy + w * g.uy - j.ax * rate, -t * g.vx - w * g.ux - j.ay * rate)


def jacobian_active(p: RobotParams, q: Vec2) -> Mat32:
    """J = ∂(θ1, θ2, θ3)/∂(x, y), (3, 2) [rad/m], eq. (13): q̇_a = J q̇_in."""
    q = check_pose(p, q, nonsingular=True)
    return jacobians(p, arm_geometry(p, q)).active()


def jacobian_all(p: RobotParams, q: Vec2) -> Mat62:
    """W = ∂(θ1, θ2, θ3, α1, α2, α3)/∂(x, y), (6, 2) [rad/m], eq. (14)."""
    q = check_pose(p, q, nonsingular=True)
    return jacobians(p, arm_geometry(p, q)).all()


def jacobian_all_dot(p: RobotParams, q: Vec2, qd: Vec2) -> Mat62:
    """Ẇ = dW/dt along the task velocity ``qd`` [m/s], (6, 2) [rad/(m·s)] (used in eq. (2))."""
    q = check_pose(p, q, nonsingular=True)
    qd = check_shape("qd", qd, (2,))
    g = arm_geometry(p, q)
    return jacobian_dots(p, g, jacobians(p, g), qd).all()


class SingularityMargins(NamedTuple):
    """Distances from the singularities at a pose (docs/model.md §3); larger is safer."""

    sin_alpha: Vec3  #: |sin α_i|: 0 at a serial (type I) singularity of arm i
    sigma_min_u: Scalar  #: σ_min(U), U = [u1 u2 u3]ᵀ: 0 at a parallel (type II) singularity
    sigma_min_j: Scalar  #: σ_min(J) [rad/m]
    cond_j: Scalar  #: σ_max(J)/σ_min(J) (1 = isotropic); +inf where J loses rank


def sigma_min_u(g: ArmGeometry) -> Scalar:
    """σ_min(U), U = [u1 u2 u3]ᵀ, from the 2×2 Gram matrix UᵀU."""
    lo, _ = sym2_eigvals(sum_arms(g.ux**2), sum_arms(g.ux * g.uy), sum_arms(g.uy**2))
    return safe_sqrt(lo)


def margins(g: ArmGeometry, j: Jacobians) -> SingularityMargins:
    """:class:`SingularityMargins` from the geometry and the Jacobians (closed-form 2×2 eigenvalues)."""
    lo, hi = sym2_eigvals(sum_arms(j.jx**2), sum_arms(j.jx * j.jy), sum_arms(j.jy**2))
    s_lo = safe_sqrt(lo)
    cond = jnp.where(lo > 0, safe_sqrt(hi * reciprocal(lo)), jnp.inf)
    return SingularityMargins(jnp.abs(g.sin_alpha), sigma_min_u(g), s_lo, cond)


def singularity_margins(p: RobotParams, q: Vec2) -> SingularityMargins:
    """|sin α_i|, σ_min(U), σ_min(J) and cond(J) at ``q`` (docs/model.md §3).

    Defined at every reachable pose (a singular pose is allowed here: its margin is 0).
    """
    q = check_pose(p, q, nonsingular=False)
    g = arm_geometry(p, q)
    return margins(g, jacobians(p, g))


def reachable(p: RobotParams, q: Vec2, margin: float = 0.0) -> Mask:
    """True when every arm reaches ``q``: |l1 − l2| + margin < d_i < l1 + l2 − margin."""
    check_params(p)
    q = check_shape("q", q, (2,))
    d = jnp.sqrt(jnp.sum((q[None, :] - p.base_positions) ** 2, axis=-1))
    lo = jnp.abs(p.proximal_length - p.distal_length) + margin
    hi = p.proximal_length + p.distal_length - margin
    return jnp.all((d > lo) & (d < hi))


def pose_valid(p: RobotParams, q: Vec2, eps_sin: float = SINGULAR_TOL,
               eps_u: float = SINGULAR_TOL) -> Mask:
    """The validity mask: reachable, and |sin α_i| ≥ eps_sin, σ_min(U) ≥ eps_u (no NaN, jit-able)."""
    check_params(p)
    q = check_shape("q", q, (2,))
    return pose_valid_entries(p, q, eps_sin, eps_u)


def pose_valid_entries(p: RobotParams, q: Vec2 | tuple[Array, Array], eps_sin: float,
                       eps_u: float, split: bool = False) -> Mask:
    """:func:`pose_valid` without checks, for a pose given as a (2,) vector or a pair of component
    arrays of any common shape S: the mask (S)."""
    g = arm_geometry(p, q, split)
    s = jnp.abs(g.sin_alpha)
    ok_sin = (s[0] >= eps_sin) & (s[1] >= eps_sin) & (s[2] >= eps_sin)
    return g.reachable & ok_sin & (sigma_min_u(g) >= eps_u)
