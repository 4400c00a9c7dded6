"""The identification model: the closed chain's task-space inverse dynamics, linear in a parameter vector.

The model (eqs. (2), (15), (29)–(31)).  Along a motion (q, q̇, q̈) of the end point C, the applied joint
torques τ (3,) act on the motion only through the task force Jᵀτ (2,):

    Jᵀ(q) τ = M̂(q) q̈ + Ĉ(q, q̇) q̇ + N̂(q) + Jᵀ(q) f(ω),     ω = J(q) q̇   (the actuated joint rates),
    f_i(ω_i) = b_i ω_i + τ_c,i sgn(ω_i).

J ∈ R^{3×2} has a one-dimensional null space n (Jᵀn = 0): the component of τ along n only loads the
chain internally and is invisible to the motion, so the identification fits the two task-space equations per
sample, with the one applied torque vector projected by Jᵀ.

The right-hand side is linear in the **standard parameter vector** π (:data:`PARAM_NAMES`, 28 entries):

- per arm i (``armi.``): ``proximal_mass`` m₁ [kg], ``proximal_first_moment`` m₁l_c1 [kg·m],
  ``proximal_inertia_joint`` J₁ = m₁l_c1² + I₁ about A_i [kg·m²], ``distal_mass`` m₂,
  ``distal_first_moment`` m₂l_c2, ``distal_inertia_joint`` J₂ = m₂l_c2² + I₂ about B_i,
  ``reflected_inertia`` I_act = the robot's ``actuator_inertia`` + N²J_m of the drive [kg·m²];
- ``end_effector_mass`` m_e [kg];
- per joint i (``jointi.``): ``viscous`` b_i [N·m·s/rad] and ``coulomb`` τ_c,i [N·m] (joint side, after the
  gear, as :class:`~redpar.params.FrictionParams`).

The dynamics core is the model's own (:mod:`redpar.kernels`): in each arm's absolute angles (θ_i, ψ_i) it
needs only a₁ = J₁ + m₂l₁² + I_act, a₂ = J₂, b = l₁·m₂l_c2 and the gravity moments g_θ = m₁l_c1 + m₂l₁,
g_ψ = m₂l_c2 (:class:`redpar.kernels.ArmConstants`), each linear in π, so :func:`task_force` maps π to those
constants and calls :func:`redpar.kernels.dynamics_action`.  The regressor Y(q, q̇, q̈) = ∂F/∂π (2×28) is
obtained by ``jax.jacfwd``: F is linear in π, so the Jacobian is exact and independent of the point of
evaluation (tests compare it with central finite differences).

Which parameters the data can determine (:func:`base_parameters`).  Structurally, for the horizontal robot:
the proximal mass and first moment never appear (they act only through gravity); J₁, m₂ and I_act of an arm
appear only in a₁ = J₁ + l₁²m₂ + I_act; and, since |Ċ|² = l₁²θ̇_i² + 2l₁l₂cos α_i θ̇_iψ̇_i + l₂²ψ̇_i² for every
arm, the end-effector mass acts exactly like l₁² on a₁, l₁l₂ on b and l₂² on a₂ of any one arm.  The QR
decomposition of the stacked, column-scaled regressor (columns in a stated order of preference) finds these
numerically and names them.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from .. import kernels as kn
from ..params import DriveParams, FrictionParams, RobotParams

__all__ = [
    "ARM_FIELDS",
    "JOINT_FIELDS",
    "N_PARAMS",
    "PARAM_NAMES",
    "PARAM_UNITS",
    "BaseParameters",
    "base_parameters",
    "param_index",
    "regressor",
    "regressor_batch",
    "standard_parameters",
    "task_force",
    "task_force_batch",
    "to_params",
]

#: Per-arm standard parameters, in the order of π (arm-major within each field: field, then arm 1..3).
ARM_FIELDS: tuple[str, ...] = (
    "proximal_mass",
    "proximal_first_moment",
    "proximal_inertia_joint",
    "distal_mass",
    "distal_first_moment",
    "distal_inertia_joint",
    "reflected_inertia",
)
#: Per-joint friction parameters.
JOINT_FIELDS: tuple[str, ...] = ("viscous", "coulomb")

PARAM_NAMES: tuple[str, ...] = (
    *(f"arm{i + 1}.{f}" for f in ARM_FIELDS for i in range(3)),
    "end_effector_mass",
    *(f"joint{i + 1}.{f}" for f in JOINT_FIELDS for i in range(3)),
)
N_PARAMS = len(PARAM_NAMES)

_UNITS = {
    "proximal_mass": "kg",
    "proximal_first_moment": "kg·m",
    "proximal_inertia_joint": "kg·m²",
    "distal_mass": "kg",
    "distal_first_moment": "kg·m",
    "distal_inertia_joint": "kg·m²",
    "reflected_inertia": "kg·m²",
    "end_effector_mass": "kg",
    "viscous": "N·m·s/rad",
    "coulomb": "N·m",
}
#: Unit of each entry of π.
PARAM_UNITS: tuple[str, ...] = tuple(_UNITS[n.split(".")[-1]] for n in PARAM_NAMES)


def param_index(name: str) -> int:
    """Position of ``name`` in π."""
    return PARAM_NAMES.index(name)


def _field(pi: Any, field: str) -> Any:
    """The (3,) slice of π holding ``field`` for the three arms (or joints)."""
    if field in ARM_FIELDS:
        k = 3 * ARM_FIELDS.index(field)
    else:
        k = 3 * len(ARM_FIELDS) + 1 + 3 * JOINT_FIELDS.index(field)
    return pi[k : k + 3]


_ME = 3 * len(ARM_FIELDS)


# --------------------------------------------------------------------------- parameter sets


def standard_parameters(robot: RobotParams, drive: DriveParams, friction: FrictionParams) -> np.ndarray:
    """π (28,) of a parameter set: ``robot`` (Table I fields, ``actuator_inertia``, ``end_effector_mass``),
    ``drive`` (its reflected rotor inertia N²J_m adds to ``actuator_inertia``) and ``friction``."""
    m1, lc1, i1 = (np.asarray(getattr(robot, f"proximal_{n}"), float) for n in ("mass", "com", "inertia"))
    m2, lc2, i2 = (np.asarray(getattr(robot, f"distal_{n}"), float) for n in ("mass", "com", "inertia"))
    iact = np.asarray(robot.actuator_inertia, float) + float(drive.reflected_inertia)
    parts = [m1, m1 * lc1, m1 * lc1**2 + i1, m2, m2 * lc2, m2 * lc2**2 + i2, iact,
             np.array([float(robot.end_effector_mass)]),
             np.asarray(friction.viscous, float), np.asarray(friction.coulomb, float)]
    return np.concatenate(parts)


def to_params(pi: np.ndarray, robot: RobotParams, drive: DriveParams,
              friction: FrictionParams) -> tuple[RobotParams, DriveParams, FrictionParams]:
    """The parameter objects for π, the rest taken from ``robot``/``drive``/``friction``.

    Inverse of :func:`standard_parameters`: l_c = (m l_c)/m and I = J − m l_c² (about the centre of mass),
    which are valid (I > 0) exactly when the planar pseudo-inertia condition [[J, m l_c], [m l_c, m]] ≻ 0
    holds (:mod:`redpar.identify.estimate`).  The reflected inertia is split as the drive's
    ``rotor_inertia`` J_m = min_i I_act,i / N² (a property of the motor type) and the robot's per-joint
    ``actuator_inertia`` = I_act,i − N²J_m ≥ 0, so that :meth:`~redpar.params.PlantParams.robot` adds them
    back to I_act,i.  Raises :class:`~redpar.errors.ParameterError` for values that are not physical.
    """
    pi = np.asarray(pi, float)
    g = lambda f: np.asarray(_field(pi, f), float)  # noqa: E731
    m1, c1, j1 = g("proximal_mass"), g("proximal_first_moment"), g("proximal_inertia_joint")
    m2, c2, j2 = g("distal_mass"), g("distal_first_moment"), g("distal_inertia_joint")
    iact = g("reflected_inertia")
    n2 = float(drive.gear_ratio) ** 2
    jm = float(np.min(iact)) / n2
    new_robot = robot.replace(
        proximal_mass=m1, proximal_com=c1 / m1, proximal_inertia=j1 - c1**2 / m1,
        distal_mass=m2, distal_com=c2 / m2, distal_inertia=j2 - c2**2 / m2,
        actuator_inertia=iact - float(np.min(iact)), end_effector_mass=float(pi[_ME]),
    )
    return (new_robot, drive.replace(rotor_inertia=jm),
            friction.replace(viscous=g("viscous"), coulomb=g("coulomb")))


# --------------------------------------------------------------------------- the model


def task_force(robot: RobotParams, pi: Any, q: Any, qd: Any, qdd: Any, sign_scale: float = 0.0) -> Any:
    """F = M̂q̈ + Ĉq̇ + N̂ + Jᵀf(Jq̇) (2,) [N] for the standard parameters ``pi`` (28,) at one state.

    ``robot`` supplies the geometry (bases, link lengths, working mode) and gravity only.  ``q`` (2,) [m],
    ``qd`` (2,) [m/s], ``qdd`` (2,) [m/s²].  ``sign_scale`` [rad/s]: 0 for the exact sgn(ω) of the Coulomb
    term; > 0 for the smooth tanh(ω/sign_scale) (the excitation design, which needs gradients in q).
    """
    l1 = robot.proximal_length
    m2 = _field(pi, "distal_mass")
    c2 = _field(pi, "distal_first_moment")
    k = kn.ArmConstants(
        1.0 / l1 + jnp.zeros(3), 1.0 / robot.distal_length + jnp.zeros(3),
        _field(pi, "proximal_inertia_joint") + m2 * l1**2 + _field(pi, "reflected_inertia"),
        _field(pi, "distal_inertia_joint"), l1 * c2,
        _field(pi, "proximal_first_moment") + m2 * l1, c2,
    )
    p = robot.replace(end_effector_mass=pi[_ME])
    d = kn.dynamics_action(p, q, qd, qd, k=k)
    omega = d.jx * qd[0] + d.jy * qd[1]
    sgn = jnp.sign(omega) if sign_scale == 0.0 else jnp.tanh(omega / sign_scale)
    f = _field(pi, "viscous") * omega + _field(pi, "coulomb") * sgn
    fx = d.m_xx * qdd[0] + d.m_xy * qdd[1] + d.h_x + jnp.sum(d.jx * f)
    fy = d.m_xy * qdd[0] + d.m_yy * qdd[1] + d.h_y + jnp.sum(d.jy * f)
    return jnp.stack([fx, fy])


def regressor(robot: RobotParams, q: Any, qd: Any, qdd: Any, sign_scale: float = 0.0) -> Any:
    """Y (2, 28) with F = Y π: ``jax.jacfwd`` of :func:`task_force` in π (exact: F is linear in π)."""
    return jax.jacfwd(lambda pi: task_force(robot, pi, q, qd, qdd, sign_scale))(jnp.zeros(N_PARAMS))


@functools.lru_cache(maxsize=8)
def _batched(kind: str, sign_scale: float) -> Any:
    if kind == "regressor":
        fn = lambda r, q, qd, qdd: regressor(r, q, qd, qdd, sign_scale)  # noqa: E731
        return jax.jit(jax.vmap(fn, in_axes=(None, 0, 0, 0)))
    fn2 = lambda r, pi, q, qd, qdd: task_force(r, pi, q, qd, qdd, sign_scale)  # noqa: E731
    return jax.jit(jax.vmap(fn2, in_axes=(None, None, 0, 0, 0)))


#: Batched evaluations run in chunks of this many states (the last one padded), so that one compilation
#: serves every data length.
CHUNK = 4096


def chunked(fn: Any, *arrays: Any, chunk: int = CHUNK) -> np.ndarray:
    """``fn(*arrays)`` over the leading axis, in chunks of ``chunk`` rows (the last padded by repeating its
    final row): a jitted ``fn`` compiles once for every length n (≥ 1)."""
    arrs = [np.asarray(a, np.float64) for a in arrays]
    n = arrs[0].shape[0]
    if n == 0:  # the output's shape from one padding chunk
        return np.asarray(fn(*(jnp.zeros((chunk, *a.shape[1:])) for a in arrs)))[:0]
    out = []
    for s in range(0, n, chunk):
        part = [a[s:s + chunk] for a in arrs]
        m = part[0].shape[0]
        if m < chunk:
            part = [np.concatenate([p, np.repeat(p[-1:], chunk - m, axis=0)]) for p in part]
        out.append(np.asarray(fn(*(jnp.asarray(p) for p in part)))[:m])
    return np.concatenate(out)


def regressor_batch(robot: RobotParams, q: Any, qd: Any, qdd: Any, sign_scale: float = 0.0) -> np.ndarray:
    """Y over n states: (n, 2, 28), from (n, 2) arrays of q [m], q̇ [m/s], q̈ [m/s²] (jitted, cached)."""
    fn = _batched("regressor", float(sign_scale))
    return chunked(lambda a, b, c: fn(robot, a, b, c), q, qd, qdd)


def task_force_batch(robot: RobotParams, pi: Any, q: Any, qd: Any, qdd: Any,
                     sign_scale: float = 0.0) -> np.ndarray:
    """F over n states (n, 2) [N] for one parameter vector ``pi`` (28,)."""
    fn = _batched("force", float(sign_scale))
    p = jnp.asarray(pi, jnp.float64)
    return chunked(lambda a, b, c: fn(robot, p, a, b, c), q, qd, qdd)


# --------------------------------------------------------------------------- identifiability


class BaseParameters(NamedTuple):
    """The identifiable structure of a stacked regressor (:func:`base_parameters`).

    - ``rank``: the numerical rank r of the column-scaled regressor.
    - ``independent``: names of the r independent columns (each base parameter is one of them plus the
      combination of dependent ones in ``combinations``).
    - ``combinations``: per base parameter, ``{name: coefficient}`` — the base parameter is
      Σ coefficient·π_name (coefficient 1 for its own column).
    - ``unidentifiable``: names of parameters with no effect on the data at all (zero columns).
    - ``not_separable``: names of parameters that act only in combination with others (dependent columns).
    - ``singular_values``: of the column-scaled regressor, descending; ``condition_number``: σ₁/σ_r.
    """

    rank: int
    independent: tuple[str, ...]
    combinations: dict[str, dict[str, float]]
    unidentifiable: tuple[str, ...]
    not_separable: tuple[str, ...]
    singular_values: np.ndarray
    condition_number: float


#: The order in which :func:`base_parameters` prefers parameters as representatives of a base parameter:
#: friction first, then what redpar's plant parameters name directly (payload, rotor inertia), then the links.
PREFERENCE: tuple[str, ...] = (
    *(f"joint{i + 1}.{f}" for f in JOINT_FIELDS for i in range(3)),
    "end_effector_mass",
    *(f"arm{i + 1}.{f}" for f in ("reflected_inertia", "distal_first_moment", "distal_inertia_joint",
                                   "proximal_inertia_joint", "distal_mass", "proximal_first_moment",
                                   "proximal_mass") for i in range(3)),
)


def base_parameters(y: np.ndarray, names: tuple[str, ...] = PARAM_NAMES, scale: np.ndarray | None = None,
                    rtol: float = 1e-7, preference: tuple[str, ...] = PREFERENCE) -> BaseParameters:
    """Base parameters of the stacked regressor ``y`` (m, p) by QR of its columns in ``preference`` order.

    Columns are first scaled by ``scale`` (p,) — the typical magnitude of each parameter (default: 1), so
    that the decisions compare contributions to the force rather than raw units — and normalised.  A column
    whose norm is below ``rtol`` times the largest is *unidentifiable* (no effect on the data).  The rest are
    taken in ``preference`` order; in the QR decomposition of that matrix (``scipy.linalg.qr``) a column
    whose |R_kk| is below ``rtol`` lies in the span of the earlier ones, and is *not separable*: it is written
    as Y_D = Y_B K (least squares, exact to rounding), and the data determine only the base parameters
    π_B + K π_D.  Preference order rather than magnitude pivoting makes the base parameters readable (e.g.
    ``end_effector_mass`` + Σ J₂/l₂²) without changing the rank or the span.  The condition number is that of
    the normalised base columns (σ₁/σ_r).
    """
    y = np.asarray(y, float)
    p = y.shape[1]
    s = np.ones(p) if scale is None else np.asarray(scale, float)
    ys = y * s[None, :]
    norms = np.linalg.norm(ys, axis=0)
    zero = norms <= rtol * max(float(norms.max()), 1e-300)
    order = [names.index(n) for n in preference if n in names]
    order += [j for j in range(p) if j not in order]
    live = np.asarray([j for j in order if not zero[j]], dtype=int)
    yn = ys[:, live] / norms[live][None, :]
    r = scipy.linalg.qr(yn, mode="r")[0]
    diag = np.abs(np.diag(r))
    keep = diag >= rtol
    base_cols, dep_cols = live[keep], live[~keep]
    zb = yn[:, keep]
    sv = np.linalg.svd(zb, compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv.size else float("inf")
    k = np.linalg.lstsq(zb, yn[:, ~keep], rcond=None)[0] if dep_cols.size else np.zeros((keep.sum(), 0))
    combos: dict[str, dict[str, float]] = {}
    for a, bc in enumerate(base_cols):
        entry = {names[bc]: 1.0}
        for d_i, dc in enumerate(dep_cols):
            # in the scaled, normalised coordinates ξ_j = (‖y_j s_j‖/s_j) π_j the base parameter is
            # ξ_a + Σ_d K[a, d] ξ_d; back in π's units:
            if abs(k[a, d_i]) > 1e-6:
                entry[names[dc]] = float(k[a, d_i] * norms[dc] * s[bc] / (s[dc] * norms[bc]))
        combos[names[bc]] = entry
    return BaseParameters(int(keep.sum()), tuple(names[c] for c in base_cols), combos,
                          tuple(names[c] for c in np.flatnonzero(zero)),
                          tuple(names[c] for c in dep_cols), sv, cond)
