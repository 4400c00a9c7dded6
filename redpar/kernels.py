"""The component-level kernels of the model: what the closed loop, the laws and identification build on.

:mod:`redpar.model_jax` is the model for one pose, with matrices (J (3, 2), M̂ (2, 2), …), input checks
and typed errors.  The functions here are the same model in *components*: a task vector is a pair of
arrays ``(x, y)`` and a per-arm quantity one array whose leading axis (3) is the arm, and every array
may carry any common broadcast shape S after that (the closed loop's batch-last layout, a scalar pose,
or a grid).  No small matrix is built, every operation is elementwise, and nothing is checked or
inspected: values at unreachable or singular poses are finite but meaningless (use
:func:`pose_valid_entries`).  All are pure JAX in float64, ``jit``-, ``vmap``- and ``grad``-able in
every argument, parameters included.

Frames and units are those of :mod:`redpar.model_jax` (docs/model.md): q = (x, y) [m] is the end
point C in the world frame; θ_i [rad] the actuated base angle from +x; α_i the passive elbow angle,
relative, so that the distal link points along ψ_i = θ_i + α_i; v_i = (cos θ_i, sin θ_i) and
u_i = (cos ψ_i, sin ψ_i) the unit vectors of the proximal and distal links.

The parameters ``p`` (:class:`~redpar.params.RobotParams`) must broadcast against these shapes: for
S = () they are used as they are; otherwise every leaf carries trailing axes broadcasting against S
(per-arm leaves (3, *S), the base positions (3, 2, *S), scalars S; size-1 axes for one robot shared
by the batch, ``jax.tree_util.tree_map(lambda x: x[..., None], p)`` for S = (n,)).  Per-arm arrays
(3, *S) then meet per-pose ones (S) of a lower rank: where JAX's ``jax_numpy_rank_promotion`` is
"raise", call the kernels inside ``jax.numpy_rank_promotion("allow")``.

``split`` (where a kernel takes it) is a compile choice, not a value: True computes each shared
intermediate once (:func:`once`), which XLA:CPU needs where it runs without multi-output fusion
(``redpar.sim.CompileOptions.materialise`` is that choice for the closed loop); it changes no value
nor gradient.  Callers pass it explicitly; nothing here reads the environment.

Kernels
-------
- :func:`check_shape`, :func:`check_pose` — the eager input checks of :mod:`redpar.model_jax`.
- :func:`arm_geometry` (:class:`ArmGeometry`) — algebraic inverse kinematics, eqs. (6)–(9).
- :func:`jacobians` (:class:`Jacobians`) — J and J_α, eqs. (13)–(14).
- :func:`forward_kinematics_entries` — the circumcentre of the elbows, eqs. (3)–(5).
- :func:`pose_valid_entries` — the validity mask (reach, type I and type II margins).
- :func:`arm_constants` (:class:`ArmConstants`), :func:`dynamics_action` (:class:`DynamicsAction`)
  — J, M̂ and h = Ĉ w + N̂ of eq. (2) without forming Ĉ, and :func:`dynamics_entries`
  (:class:`DynamicsEntries`) — J, M̂, Ĉ and N̂ entry by entry: the one formulation of the dynamics.
- :func:`min_norm_entries` — the minimum-norm torque distribution, eqs. (17)–(18).
- :func:`solve2` — a 2×2 linear solve; :func:`atan2` — a fusible float64 atan2.
- :func:`sum_arms`, :func:`arms` — the sum over and the broadcast along the arm axis, with the
  tangents reverse mode needs; :func:`once` — the materialisation of shared intermediates.
"""

from __future__ import annotations

from ._dynamics import (
    ArmConstants,
    DynamicsAction,
    DynamicsEntries,
    arm_constants,
    dynamics_action,
    dynamics_entries,
)
from ._kinematics import (
    SINGULAR_TOL,
    ArmGeometry,
    Jacobians,
    arm_geometry,
    check_pose,
    check_shape,
    forward_kinematics_entries,
    jacobians,
    pose_valid_entries,
)
from ._numerics import arms, atan2, min_norm_entries, once, solve2, sum_arms

__all__ = [
    "SINGULAR_TOL",
    "ArmConstants",
    "ArmGeometry",
    "DynamicsAction",
    "DynamicsEntries",
    "Jacobians",
    "arm_constants",
    "arm_geometry",
    "arms",
    "atan2",
    "check_pose",
    "check_shape",
    "dynamics_action",
    "dynamics_entries",
    "forward_kinematics_entries",
    "jacobians",
    "min_norm_entries",
    "once",
    "pose_valid_entries",
    "solve2",
    "sum_arms",
]
