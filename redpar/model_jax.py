"""The differentiable model of the 3-RR redundantly actuated planar parallel robot.

The single source of truth for kinematics, Jacobians and dynamics (docs/model.md §2–§4; paper
eqs. (1)–(18)).  Every function is pure JAX in float64, takes one pose (``q`` of shape (2,))
and is ``jit``-, ``vmap``- and ``grad``-able, including in the parameters ``p``.

The definitions live in private modules (``_kinematics``, ``_dynamics``, ``_numerics``); this
module is the public model and re-exports them.  The same model in components, for any common
broadcast shape (the closed loop, the laws, identification), is :mod:`redpar.kernels`.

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
  chain: M and C are block-diagonal in the arms' joint pairs), in each arm's absolute angles
  (θ_i, ψ_i), which leaves both unchanged and needs fewer operations (one formulation for every
  use, in ``redpar._dynamics``), plus the end-effector point mass m_e·I, which the paper does not
  have.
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

from typing import NamedTuple

import jax
import jax.numpy as jnp

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from ._dynamics import (
    TaskDynamics,
    coriolis_task,
    dynamics_entries_at,
    forward_dynamics,
    gravity_task,
    inverse_dynamics,
    joint_mass_matrices,
    kinetic_energy,
    mass_matrix_task,
    mat2,
    min_norm_distribution,
    null_space_vector,
    task_dynamics,
)
from ._kinematics import (
    SINGULAR_TOL,
    ArmGeometry,
    SingularityMargins,
    arm_geometry,
    check_params,
    check_pose,
    check_shape,
    closure_residuals,
    elbow_positions,
    forward_kinematics,
    inverse_kinematics,
    jacobian_active,
    jacobian_all,
    jacobian_all_dot,
    jacobian_dots,
    jacobians,
    margins,
    pose_valid,
    reachable,
    singularity_margins,
)
from ._numerics import atan2
from ._types import Array, Bool, Float, Mask, Mat2, Mat62, Vec2, Vec3
from .errors import InvalidInputError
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
    g = arm_geometry(p, q)
    j = jacobians(p, g)
    jd = jacobian_dots(p, g, j, qd)
    e = dynamics_entries_at(p, g, qd)
    mg = margins(g, j)
    valid = g.reachable & jnp.all(mg.sin_alpha >= SINGULAR_TOL) & (mg.sigma_min_u >= SINGULAR_TOL)
    return ModelTerms(atan2(g.vy, g.vx), atan2(g.sin_alpha, g.cos_alpha), j.all(), jd.all(),
                      mat2(e.m_xx, e.m_xy, e.m_xy, e.m_yy), mat2(e.c_xx, e.c_xy, e.c_yx, e.c_yy),
                      jnp.stack([e.n_x, e.n_y]), mg, valid)


def model_terms(p: RobotParams, q: Vec2, qd: Vec2) -> ModelTerms:
    """IK angles, W, Ẇ, M̂, Ĉ, N̂, the singularity margins and the validity mask at (q, q̇),
    computed in one pass with shared intermediates.  For many poses use
    :func:`model_terms_batch`."""
    q = check_pose(p, q, nonsingular=False)
    qd = check_shape("qd", qd, (2,))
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
    g = jax.lax.optimization_barrier(arm_geometry(p, q))
    j = jax.lax.optimization_barrier(jacobians(p, g))
    jd = jax.lax.optimization_barrier(jacobian_dots(p, g, j, qd))
    # the entries themselves: stacking them into 2×2 matrices and slicing them out again
    # leaves (2, n) concatenations in the compiled program that recompute the whole chain
    e = dynamics_entries_at(p, g, qd)
    mg = margins(g, j)
    ok_sin = mg.sin_alpha >= SINGULAR_TOL
    valid = g.reachable & ok_sin[0] & ok_sin[1] & ok_sin[2] & (mg.sigma_min_u >= SINGULAR_TOL)
    return WorkspaceTerms(
        atan2(g.vy, g.vx), atan2(g.sin_alpha, g.cos_alpha), j.jx, j.jy, j.ax, j.ay,
        jd.jx, jd.jy, jd.ax, jd.ay, e.m_xx, e.m_xy, e.m_yy, e.c_xx, e.c_xy, e.c_yx, e.c_yy,
        mg.sin_alpha, mg.sigma_min_u, mg.sigma_min_j, mg.cond_j, valid)


def model_terms_batch(p: RobotParams, q: Float[Array, "n 2"], qd: Float[Array, "n 2"]) -> WorkspaceTerms:
    """The whole model over a batch of states (leading axis n), for workspace sweeps.

    The same closed forms as the single-pose functions, vmapped.  The result is a structure of
    arrays (:class:`WorkspaceTerms`) rather than stacked matrices: XLA:CPU would otherwise
    recompute the model inside each kernel that interleaves entries into (n, 6, 2) and (n, 2, 2)
    outputs, which measured slower (``python -m benchmarks model``).  No per-pose
    validation (use ``valid``); wrap in ``jax.jit`` for repeated use.
    """
    check_params(p)
    q, qd = jnp.asarray(q, jnp.float64), jnp.asarray(qd, jnp.float64)
    if q.ndim != 2 or q.shape[-1] != 2 or qd.shape != q.shape:
        raise InvalidInputError(f"q and qd: expected matching shapes (n, 2), got {q.shape} and {qd.shape}")
    return jax.vmap(lambda a, b: _workspace_terms(p, a, b))(q, qd)
