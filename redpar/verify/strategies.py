"""Hypothesis strategies for the verification suites (poses, velocities, targets, parameters).

Every strategy draws plain floats and builds NumPy arrays or :class:`~redpar.params.RobotParams`,
so examples shrink well and print readably.  Poses are drawn in the bounding box of the bases
(the workspace lies inside it) and kept only where :func:`redpar.model_jax.pose_valid` holds with
the requested singularity margins: |sin α_i| ≥ ``eps_sin`` for every arm and σ_min(U) ≥ ``eps_u``
(docs/model.md §3).  The default margins 0.15 keep about half of the box (mode (+1, +1, +1)) and keep the
model's condition numbers below ~50, where float64 residuals of 1e-10 relative are meaningful.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import strategies as st

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from .. import model_jax as mj
from ..params import RobotParams, SMCGains
from .singularity import WORKING_MODES

__all__ = [
    "DEFAULT_POSE_EPS",
    "MAX_TASK_SPEED",
    "WORKING_MODES",
    "perturbed_robots",
    "reachable_poses",
    "robot_and_pose",
    "smc_gains",
    "targets",
    "task_velocities",
    "working_modes",
]

#: Default singularity margin for drawn poses (|sin α_i| and σ_min(U)); see the module docstring.
DEFAULT_POSE_EPS: float = 0.15
#: Largest task speed drawn, m/s: well above the paper's motions (a few cm in ~1 s).
MAX_TASK_SPEED: float = 1.0

_pose_valid = jax.jit(mj.pose_valid)


def _box(p: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    b = np.asarray(p.base_positions)
    return b.min(axis=0), b.max(axis=0)


def working_modes() -> st.SearchStrategy[tuple[int, int, int]]:
    """One of the eight working modes."""
    return st.sampled_from(WORKING_MODES)


def reachable_poses(p: RobotParams, eps_sin: float = DEFAULT_POSE_EPS,
                    eps_u: float = DEFAULT_POSE_EPS) -> st.SearchStrategy[np.ndarray]:
    """Poses q (2,) [m] reachable by every arm of ``p`` (in ``p.working_mode``) with
    |sin α_i| ≥ ``eps_sin`` and σ_min(U) ≥ ``eps_u``."""
    lo, hi = _box(p)

    def valid(q: np.ndarray) -> bool:
        return bool(_pose_valid(p, jnp.asarray(q), eps_sin, eps_u))

    return st.tuples(st.floats(float(lo[0]), float(hi[0])), st.floats(float(lo[1]), float(hi[1]))).map(
        lambda xy: np.array(xy, dtype=np.float64)).filter(valid)


def targets(p: RobotParams, eps: float = 0.25) -> st.SearchStrategy[np.ndarray]:
    """Targets q_d (2,) [m]: reachable poses with a wider margin (default 0.25) than the states."""
    return reachable_poses(p, eps, eps)


def robot_and_pose(base: RobotParams | None = None, eps_sin: float = DEFAULT_POSE_EPS,
                   eps_u: float = DEFAULT_POSE_EPS) -> st.SearchStrategy[tuple[RobotParams, np.ndarray]]:
    """(robot in a drawn working mode, a pose valid for it), from ``base`` (the paper's robot)."""
    base = RobotParams.paper() if base is None else base
    robots = {m: base.replace(working_mode=m) for m in WORKING_MODES}
    return working_modes().flatmap(
        lambda m: reachable_poses(robots[m], eps_sin, eps_u).map(lambda q: (robots[m], q)))


def task_velocities(max_speed: float = MAX_TASK_SPEED) -> st.SearchStrategy[np.ndarray]:
    """Task velocities q̇ (2,) [m/s] with ‖q̇‖ ≤ ``max_speed`` (polar draw: zero and the axes too)."""
    return st.tuples(st.floats(0.0, max_speed), st.floats(-np.pi, np.pi)).map(
        lambda rt: np.array([rt[0] * np.cos(rt[1]), rt[0] * np.sin(rt[1])]))


def perturbed_robots(base: RobotParams | None = None, rel: float = 0.5,
                     max_end_effector_mass: float = 0.5) -> st.SearchStrategy[RobotParams]:
    """``base`` with every link mass and inertia scaled by an independent factor in
    [1 − rel, 1 + rel] (per arm and link; default ±50 %) and an end-effector mass in
    [0, ``max_end_effector_mass``] kg (default 0–0.5 kg).  Geometry and mode are kept."""
    base = RobotParams.paper() if base is None else base
    factor = st.floats(1.0 - rel, 1.0 + rel)
    trio = st.tuples(factor, factor, factor).map(np.array)

    def build(args: tuple[Any, ...]) -> RobotParams:
        f_m1, f_i1, f_m2, f_i2, m_e = args
        return base.replace(proximal_mass=base.proximal_mass * f_m1,
                            proximal_inertia=base.proximal_inertia * f_i1,
                            distal_mass=base.distal_mass * f_m2,
                            distal_inertia=base.distal_inertia * f_i2,
                            end_effector_mass=m_e)

    return st.tuples(trio, trio, trio, trio, st.floats(0.0, max_end_effector_mass)).map(build)


def smc_gains(lam: tuple[float, float] = (1.0, 30.0), k: tuple[float, float] = (1.0, 30.0),
              beta: tuple[float, float] = (1.0, 200.0)) -> st.SearchStrategy[SMCGains]:
    """SMC gains with Λ, K and β per axis drawn in the given ranges (defaults span the paper's)."""
    pair = lambda r: st.tuples(st.floats(*r), st.floats(*r)).map(np.array)
    return st.tuples(pair(lam), pair(k), pair(beta)).map(lambda t: SMCGains(lam=t[0], k=t[1], beta=t[2]))
