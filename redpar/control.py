"""The paper's controllers as pure functions, and optax-style controller factories.

- PD, eqs. (16)–(18): F = K_p e + K_v ė with e = q_d − q (note the sign: PD's error is
  target minus state), τ = J(JᵀJ)⁻¹F.
- SMC, eqs. (19)–(26): e = q − q_d (state minus target, the opposite sign to PD),
  s = Λe + ė, and the law (26) with sign(·) replaced by tanh(β·):
  Jᵀτ = M̂ q̈_r + Ĉ q̇_r + N̂ − K tanh(βs),  q̇_r = q̇_d − Λe,  q̈_r = q̈_d − Λė.
  For a fixed target (q̇_d = q̈_d = 0) this is exactly (26): Jᵀτ = −M̂Λq̇ − ĈΛe − K tanh(βs),
  and V = ½sᵀM̂s has V̇ = −sᵀK tanh(βs) (27).  Departures from the paper, both vanishing for
  its experiments: the tracking terms (q̇_d, q̈_d) and N̂ (zero for the horizontal robot).
- :func:`smc_force_printed_eq28` is the law as *printed* in (28), whose Ĉ term has the wrong
  sign (docs/model.md §7).  It exists only so that the verification can show the erratum caught.

Gains are PyTrees (:class:`~redpar.params.PDGains`, :class:`~redpar.params.SMCGains`), so
``jax.grad`` differentiates through every law.  :func:`pd_controller` and
:func:`smc_controller` follow optax's pattern: a factory closes over parameters and gains and
returns pure ``init``/``update`` functions that tuning differentiates, verification checks
and deployment mirrors in NumPy.

Torque distribution (:mod:`redpar.distribution`): by default the paper's minimum-norm
τ = J(JᵀJ)⁻¹F (17)–(18).  The factories also take ``distribution`` ("min_norm", "minimax",
"preload"), ``torque_limit`` (N·m; then limits are met in the null space first and, where that
is impossible, by scaling the task force along its direction) and ``preload`` (N·m).  Every
tick on which the task force had to be scaled increments ``ControllerState.saturations``.
:func:`smc_printed_eq28_controller` runs the erratum (28) — for demonstrations only.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from . import _xla
from . import distribution as dist
from . import model_jax as mj
from ._types import Mat32, Vec2, Vec3
from .errors import InvalidInputError
from .params import PDGains, RobotParams, SMCGains

__all__ = [
    "Controller",
    "ControllerState",
    "pd_controller",
    "pd_force",
    "sliding_variable",
    "smc_controller",
    "smc_force",
    "smc_force_printed_eq28",
    "smc_printed_eq28_controller",
]


def pd_force(gains: PDGains, q: Vec2, qd: Vec2, q_des: Vec2, qd_des: Vec2 | None = None) -> Vec2:
    """Task force of the PD law (16) [N]: K_p (q_d − q) + K_v (q̇_d − q̇)."""
    qd_des = jnp.zeros(2) if qd_des is None else qd_des
    return gains.kp * (q_des - q) + gains.kv * (qd_des - qd)


def sliding_variable(gains: SMCGains, q: Vec2, qd: Vec2, q_des: Vec2,
                     qd_des: Vec2 | None = None) -> Vec2:
    """s = Λe + ė with e = q − q_d (eq. (19)) [m/s]."""
    qd_des = jnp.zeros(2) if qd_des is None else qd_des
    return gains.lam * (q - q_des) + (qd - qd_des)


def smc_force(p: RobotParams, gains: SMCGains, q: Vec2, qd: Vec2, q_des: Vec2,
              qd_des: Vec2 | None = None, qdd_des: Vec2 | None = None,
              dyn: mj.TaskDynamics | None = None) -> Vec2:
    """Task force Jᵀτ of the SMC law (26) with tanh(β·) [N].

    Args:
        p: the *model* the controller believes (the paper's, without friction).
        dyn: precomputed :func:`~redpar.model_jax.task_dynamics` at (q, q̇), to share work.
    """
    qd_des = jnp.zeros(2) if qd_des is None else qd_des
    qdd_des = jnp.zeros(2) if qdd_des is None else qdd_des
    dyn = mj.task_dynamics(p, q, qd) if dyn is None else dyn
    m, c, n = dyn.mass, dyn.coriolis, dyn.gravity
    fx, fy = _smc_force_entries(gains, (m[0, 0], m[0, 1], m[1, 0], m[1, 1]),
                                (c[0, 0], c[0, 1], c[1, 0], c[1, 1]), (n[0], n[1]),
                                q - q_des, qd - qd_des, qd_des, qdd_des)
    return jnp.stack([fx, fy])


def _smc_force_entries(gains: SMCGains, m: tuple[Any, ...], c: tuple[Any, ...], n: tuple[Any, Any],
                       e: Any, ed: Any, qd_des: Any, qdd_des: Any) -> tuple[Any, Any]:
    """The SMC law (26) in components: M̂ q̈_r + Ĉ q̇_r + N̂ − K tanh(β s), s = Λe + ė,
    q̇_r = q̇_d − Λe, q̈_r = q̈_d − Λė.  ``m``, ``c``: (xx, xy, yx, yy) entries; ``n``: (x, y);
    ``e``, ``ed``, ``qd_des``, ``qdd_des``: pairs (x, y) (indexable), any common shape."""
    s, rv, ra = _smc_reference(gains, e, ed, qd_des, qdd_des)
    h = (c[0] * rv[0] + c[1] * rv[1] + n[0], c[2] * rv[0] + c[3] * rv[1] + n[1])
    return _smc_combine(gains, m, h, ra, s)


def _smc_reference(gains: SMCGains, e: Any, ed: Any, qd_des: Any,
                   qdd_des: Any) -> tuple[tuple[Any, Any], tuple[Any, Any], tuple[Any, Any]]:
    """(s, q̇_r, q̈_r) of the SMC law in components: s = Λe + ė, q̇_r = q̇_d − Λe, q̈_r = q̈_d − Λė."""
    lam = gains.lam
    return ((lam[0] * e[0] + ed[0], lam[1] * e[1] + ed[1]),
            (qd_des[0] - lam[0] * e[0], qd_des[1] - lam[1] * e[1]),
            (qdd_des[0] - lam[0] * ed[0], qdd_des[1] - lam[1] * ed[1]))


def _smc_combine(gains: SMCGains, m: tuple[Any, ...], h: tuple[Any, Any], ra: tuple[Any, Any],
                 s: tuple[Any, Any]) -> tuple[Any, Any]:
    """F = M̂ q̈_r + h − K tanh(β s), h = Ĉ q̇_r + N̂ (eq. (26)); ``m``: (xx, xy, yx, yy) entries."""
    k, beta = gains.k, gains.beta
    return (m[0] * ra[0] + m[1] * ra[1] + h[0] - k[0] * jnp.tanh(beta[0] * s[0]),
            m[2] * ra[0] + m[3] * ra[1] + h[1] - k[1] * jnp.tanh(beta[1] * s[1]))


def smc_force_printed_eq28(p: RobotParams, gains: SMCGains, q: Vec2, qd: Vec2, q_des: Vec2,
                           dyn: mj.TaskDynamics | None = None) -> Vec2:
    """ERRATUM — the law as printed in eq. (28): −K tanh(βs) − Λ(M̂q̇ − Ĉe).

    Its Ĉ term has the opposite sign to (26), so V̇ = −sᵀK tanh(βs) no longer holds.  Kept
    only to demonstrate that the Lyapunov check catches it (docs/model.md §7).  Do not deploy.
    """
    dyn = mj.task_dynamics(p, q, qd) if dyn is None else dyn
    e = q - q_des
    s = gains.lam * e + qd
    return -gains.k * jnp.tanh(gains.beta * s) - gains.lam * (dyn.mass @ qd - dyn.coriolis @ e)


# --------------------------------------------------------------------------- factories


class ControllerState(NamedTuple):
    """State carried between ticks (the paper's laws are static): a tick counter and the
    number of ticks on which the torque limits forced the task force to be scaled down."""

    tick: Any
    saturations: Any = 0


class Controller(NamedTuple):
    """A pair of pure functions (optax style).

    ``init() -> ControllerState``;
    ``update(state, q, qd, q_des) -> (tau (3,), state)`` with q, q̇ the controller's estimate.
    """

    init: Callable[[], ControllerState]
    update: Callable[[ControllerState, Vec2, Vec2, Vec2], tuple[Vec3, ControllerState]]


def _init() -> ControllerState:
    return ControllerState(tick=jnp.zeros((), jnp.int32), saturations=jnp.zeros((), jnp.int32))


_DISTRIBUTIONS = ("min_norm", "minimax", "preload")
Distributor = Callable[[Mat32, Vec2], tuple[Vec3, Any]]


def _distributor(distribution: str, torque_limit: Any, preload: Any) -> Distributor:
    """τ from (J, F) and a 0/1 saturation increment, by the chosen distribution."""
    if distribution not in _DISTRIBUTIONS:
        raise InvalidInputError(f"distribution must be one of {_DISTRIBUTIONS}, got {distribution!r}")
    if distribution == "min_norm" and torque_limit is None:
        return lambda jac, force: (mj.min_norm_distribution(jac, force), jnp.zeros((), jnp.int32))

    def run(jac: Mat32, force: Vec2) -> tuple[Vec3, Any]:
        out = dist.distribute(jac, force, mode=distribution, limit=torque_limit, preload=preload)
        return out.tau, out.saturated.astype(jnp.int32)

    return run


def pd_controller(p: RobotParams, gains: PDGains, *, distribution: str = "min_norm",
                  torque_limit: Any = None, preload: Any = 0.0) -> Controller:
    """PD (16) with minimum-norm distribution (17)–(18) (or another, see the module docstring)."""
    distribute = _distributor(distribution, torque_limit, preload)

    def update(state: ControllerState, q: Vec2, qd: Vec2, q_des: Vec2) -> tuple[Vec3, ControllerState]:
        jac = mj.jacobian_active(p, q)
        tau, sat = distribute(jac, pd_force(gains, q, qd, q_des))
        return tau, ControllerState(state.tick + 1, state.saturations + sat)

    return Controller(_init, update)


def smc_controller(p: RobotParams, gains: SMCGains, *, distribution: str = "min_norm",
                   torque_limit: Any = None, preload: Any = 0.0) -> Controller:
    """SMC (26) with tanh(β·) and minimum-norm distribution (the paper's implemented law)."""
    distribute = _distributor(distribution, torque_limit, preload)

    def update(state: ControllerState, q: Vec2, qd: Vec2, q_des: Vec2) -> tuple[Vec3, ControllerState]:
        dyn = mj.task_dynamics(p, q, qd)
        tau, sat = distribute(dyn.jacobian, smc_force(p, gains, q, qd, q_des, dyn=dyn))
        return tau, ControllerState(state.tick + 1, state.saturations + sat)

    return Controller(_init, update)


# --------------------------------------------------------------------------- batched laws

#: τ = law(q_x, q_y, v_x, v_y, t_x, t_y) (3, ...) from component arrays of any common shape S.
ComponentLaw = Callable[..., Any]


def _smc_min_norm_law(p: RobotParams, gains: SMCGains, gravity: bool = True) -> ComponentLaw:
    """:func:`smc_controller`'s torque (default min-norm distribution) in components, for the
    batch-last closed loop of :mod:`redpar.sim` (``p``'s and ``gains``' leaves broadcast against
    (3, *S) / (2, *S); see :func:`redpar.model_jax._task_dynamics_entries`).  ``gravity``
    False: the model robot is known to be horizontal (N̂ = 0 not computed)."""

    def law(qx: Any, qy: Any, vx: Any, vy: Any, tx: Any, ty: Any) -> Any:
        zero = jnp.zeros_like(qx)
        s, rv, ra = _smc_reference(gains, (qx - tx, qy - ty), (vx, vy), (zero, zero), (zero, zero))
        # Ĉ q̇_r + N̂ without forming Ĉ (the same value as smc_force's Ĉ @ q̇_r + N̂, to rounding)
        a = mj._dynamics_action(p, (qx, qy), (vx, vy), rv, split=_xla.materialise_by_hand(),
                                gravity=gravity)
        fx, fy = _smc_combine(gains, (a.m_xx, a.m_xy, a.m_xy, a.m_yy), (a.h_x, a.h_y), ra, s)
        return mj._min_norm_entries(a.jx, a.jy, fx, fy)

    return law


def _pd_min_norm_law(p: RobotParams, gains: PDGains, gravity: bool = True) -> ComponentLaw:
    """:func:`pd_controller`'s torque (default min-norm distribution) in components (PD has no
    model term: ``gravity`` is accepted for the common signature)."""

    def law(qx: Any, qy: Any, vx: Any, vy: Any, tx: Any, ty: Any) -> Any:
        j = mj._jacobians(p, mj._arm_geometry(p, (qx, qy)))
        fx = gains.kp[0] * (tx - qx) + gains.kv[0] * (0.0 - vx)
        fy = gains.kp[1] * (ty - qy) + gains.kv[1] * (0.0 - vy)
        return mj._min_norm_entries(j.jx, j.jy, fx, fy)

    return law


def _component_law(factory: Any) -> Callable[[Any, Any], ComponentLaw] | None:
    """The component form of ``factory(p, gains)``'s torque when ``factory`` is one of the
    built-in factories called with its defaults (min-norm, no limit: the controller state then
    carries nothing observable), else ``None``."""
    return {smc_controller: _smc_min_norm_law, pd_controller: _pd_min_norm_law}.get(factory)


def smc_printed_eq28_controller(p: RobotParams, gains: SMCGains) -> Controller:
    """ERRATUM — the SMC law as printed in (28), minimum-norm distributed.  Only to show the
    verification (and simulation) catching the wrong-signed Ĉ term; never deploy it."""

    def update(state: ControllerState, q: Vec2, qd: Vec2, q_des: Vec2) -> tuple[Vec3, ControllerState]:
        dyn = mj.task_dynamics(p, q, qd)
        tau = mj.min_norm_distribution(dyn.jacobian, smc_force_printed_eq28(p, gains, q, qd, q_des, dyn=dyn))
        return tau, ControllerState(state.tick + 1, state.saturations)

    return Controller(_init, update)
