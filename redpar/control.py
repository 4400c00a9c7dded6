"""The paper's controllers as pure functions, and optax-style controller factories.

- PD, eqs. (16)–(18): F = K_p e + K_v ė with e = q_d − q (note the sign: PD's error is
  target minus state), τ = J(JᵀJ)⁻¹F.
- SMC, eqs. (19)–(26): e = q − q_d (state minus target, the opposite sign to PD),
  s = Λe + ė, and the law (26) with sign(·) replaced by tanh(β·):
  Jᵀτ = M̂ q̈_r + Ĉ q̇_r + N̂ − K tanh(βs),  q̇_r = q̇_d − Λe,  q̈_r = q̈_d − Λė.
  For a fixed target (q̇_d = q̈_d = 0) this is exactly (26): Jᵀτ = −M̂Λq̇ − ĈΛe − K tanh(βs),
  and V = ½sᵀM̂s has V̇ = −sᵀK tanh(βs) (27).  Departures from the paper, both vanishing for
  its experiments: the tracking terms (q̇_d, q̈_d; what a moving reference in the closed loop,
  :class:`redpar.sim.Reference`, feeds through ``update`` and :class:`ComponentLaw`) and N̂
  (zero for the horizontal robot).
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

Each law is written once, in components (:func:`_pd_entries`, :func:`_smc_entries`): the vector
functions, the factories' ``update`` and the closed loop all evaluate that definition.  With the
default distribution (no limit) the factories' controllers also carry the law in component form
(:class:`ComponentLaw`), which the closed loop of :mod:`redpar.sim` runs on a whole batch at once;
a ``Controller(init, update)`` built by hand has ``law=None`` (the loop then runs per scenario,
vmapped over the batch).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from . import distribution as dist
from . import kernels as kn
from . import model_jax as mj
from ._types import Mat32, Vec2, Vec3
from .errors import InvalidInputError
from .params import PDGains, RobotParams, SMCGains

__all__ = [
    "ComponentLaw",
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


# --------------------------------------------------------------------------- the laws, once
#
# Each law is written once, in components: a task vector is a pair (x, y) of arrays of any common
# broadcast shape S (scalars for one pose, (B,) for a batch, the closed loop's batch-last layout),
# and the gains' leaves are indexed by their leading (component) axis, so they are (2,) or (2, *S).
# The vector functions and the factories below, and the closed loop (:mod:`redpar.sim`, through
# :class:`ComponentLaw`), all evaluate these.

Pair = tuple[Any, Any]


def _pd_entries(gains: PDGains, q: Pair, qd: Pair, q_des: Pair, qd_des: Pair) -> Pair:
    """The PD law (16) in components: F = K_p (q_d − q) + K_v (q̇_d − q̇) [N]."""
    kp, kv = gains.kp, gains.kv
    return (kp[0] * (q_des[0] - q[0]) + kv[0] * (qd_des[0] - qd[0]),
            kp[1] * (q_des[1] - q[1]) + kv[1] * (qd_des[1] - qd[1]))


def _sliding_entries(gains: SMCGains, e: Pair, ed: Pair) -> Pair:
    """s = Λe + ė (eq. (19)) in components [m/s]."""
    lam = gains.lam
    return lam[0] * e[0] + ed[0], lam[1] * e[1] + ed[1]


#: dynamics(q̇_r) -> ((M̂_xx, M̂_xy, M̂_yx, M̂_yy), (h_x, h_y), aux) with h = Ĉ q̇_r + N̂: the model
#: the SMC law needs, in components (``aux``: whatever the caller wants back, e.g. J).
SMCDynamics = Callable[[Pair], tuple[tuple[Any, Any, Any, Any], Pair, Any]]


def _smc_entries(gains: SMCGains, e: Pair, ed: Pair, qd_des: Pair, qdd_des: Pair,
                 dynamics: SMCDynamics) -> tuple[Pair, Any]:
    """The SMC law (26) with tanh(β·) in components: F = M̂ q̈_r + Ĉ q̇_r + N̂ − K tanh(β s),
    s = Λe + ė, q̇_r = q̇_d − Λe, q̈_r = q̈_d − Λė, e = q − q_d [N].  ``dynamics`` supplies M̂ and
    Ĉ q̇_r + N̂ at the state (matrices or the closed loop's matrix-free form).  Returns
    ((F_x, F_y), aux of ``dynamics``)."""
    lam, k, beta = gains.lam, gains.k, gains.beta
    s = _sliding_entries(gains, e, ed)
    rv = (qd_des[0] - lam[0] * e[0], qd_des[1] - lam[1] * e[1])
    ra = (qdd_des[0] - lam[0] * ed[0], qdd_des[1] - lam[1] * ed[1])
    m, h, aux = dynamics(rv)
    return ((m[0] * ra[0] + m[1] * ra[1] + h[0] - k[0] * jnp.tanh(beta[0] * s[0]),
             m[2] * ra[0] + m[3] * ra[1] + h[1] - k[1] * jnp.tanh(beta[1] * s[1])), aux)


def _pair(v: Any) -> Pair:
    v = jnp.asarray(v)
    return v[..., 0], v[..., 1]


def _components_first(gains: Any) -> Any:
    """The gains with their (2,) component axis first (a no-op for the usual (2,) leaves; a batch
    of gains (..., 2) becomes (2, ...), as the component laws index them)."""
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(jnp.asarray(x), -1, 0), gains)


def pd_force(gains: PDGains, q: Vec2, qd: Vec2, q_des: Vec2, qd_des: Vec2 | None = None) -> Vec2:
    """Task force of the PD law (16) [N]: K_p (q_d − q) + K_v (q̇_d − q̇)."""
    qd_des = jnp.zeros(2) if qd_des is None else qd_des
    f = _pd_entries(_components_first(gains), _pair(q), _pair(qd), _pair(q_des), _pair(qd_des))
    return jnp.stack(f, axis=-1)


def sliding_variable(gains: SMCGains, q: Vec2, qd: Vec2, q_des: Vec2,
                     qd_des: Vec2 | None = None) -> Vec2:
    """s = Λe + ė with e = q − q_d (eq. (19)) [m/s]."""
    qd_des = jnp.zeros(2) if qd_des is None else qd_des
    (qx, qy), (vx, vy), (tx, ty), (wx, wy) = (_pair(v) for v in (q, qd, q_des, qd_des))
    return jnp.stack(_sliding_entries(_components_first(gains), (qx - tx, qy - ty), (vx - wx, vy - wy)),
                     axis=-1)


def smc_force(p: RobotParams, gains: SMCGains, q: Vec2, qd: Vec2, q_des: Vec2,
              qd_des: Vec2 | None = None, qdd_des: Vec2 | None = None,
              dyn: mj.TaskDynamics | None = None) -> Vec2:
    """Task force Jᵀτ of the SMC law (26) with tanh(β·) [N].

    Args:
        p: the *model* the controller believes (the paper's, without friction).
        dyn: precomputed :func:`~redpar.model_jax.task_dynamics` at (q, q̇), to share work.
    """
    qd_des = jnp.zeros(2) if qd_des is None else jnp.asarray(qd_des)
    qdd_des = jnp.zeros(2) if qdd_des is None else jnp.asarray(qdd_des)
    q, qd, q_des = jnp.asarray(q), jnp.asarray(qd), jnp.asarray(q_des)
    dyn = mj.task_dynamics(p, q, qd) if dyn is None else dyn
    m, c, n = dyn.mass, dyn.coriolis, dyn.gravity

    def dynamics(rv: Pair) -> tuple[tuple[Any, Any, Any, Any], Pair, None]:
        return ((m[0, 0], m[0, 1], m[1, 0], m[1, 1]),
                (c[0, 0] * rv[0] + c[0, 1] * rv[1] + n[0], c[1, 0] * rv[0] + c[1, 1] * rv[1] + n[1]), None)

    f, _ = _smc_entries(gains, _pair(q - q_des), _pair(qd - qd_des), _pair(qd_des), _pair(qdd_des), dynamics)
    return jnp.stack(f)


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


class ComponentLaw(NamedTuple):
    """A controller's torque in component form, which the closed loop (:mod:`redpar.sim`) runs on
    a whole batch at once.

    ``fn(robot, gains, q, qd, q_des, materialise, gravity, qd_des=None, qdd_des=None) -> τ (3, *S)``
    [N·m], with ``q``, ``qd``, ``q_des`` pairs (x, y) of arrays of shape S, and ``robot``, ``gains``
    the model and the gains, whose leaves broadcast against (3, *S) / (2, *S) (the loop lays them
    out so).  ``materialise``, ``gravity``: the loop's compile choices
    (:class:`redpar.sim.CompileOptions`; ``gravity`` False: N̂ = 0 known, not computed).
    ``qd_des``, ``qdd_des``: the reference's velocity q̇_d [m/s] and acceleration q̈_d [m/s²] as
    pairs, or ``None`` for a set point (q̇_d = q̈_d = 0, not traced).  The law must be the torque of
    the controller's ``update``, with a state that carries nothing observable.
    """

    fn: Callable[..., Any]
    robot: RobotParams
    gains: Any


class Controller(NamedTuple):
    """A pair of pure functions (optax style), and optionally their torque in component form.

    ``init() -> ControllerState``;
    ``update(state, q, qd, q_des[, qd_des, qdd_des]) -> (tau (3,), state)`` with q, q̇ the
    controller's estimate and q_d, q̇_d, q̈_d (2,) the reference (``None`` or left out: a set point,
    q̇_d = q̈_d = 0; the closed loop passes the last two only when it follows a reference, so a
    controller that does not take them still regulates to set points);
    ``law``: a :class:`ComponentLaw` with the same torque, which the closed loop then runs on
    the whole batch at once, or ``None`` (the default: the loop runs per scenario, ``vmap``-ed).
    """

    init: Callable[[], ControllerState]
    update: Callable[..., tuple[Vec3, ControllerState]]
    law: ComponentLaw | None = None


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


def _smc_law(robot: RobotParams, gains: SMCGains, q: Pair, qd: Pair, q_des: Pair, materialise: bool,
             gravity: bool, qd_des: Pair | None = None, qdd_des: Pair | None = None) -> Any:
    """:func:`smc_controller`'s torque (min-norm, no limit) as a :class:`ComponentLaw` function:
    the law of :func:`_smc_entries` on the matrix-free model (Ĉ q̇_r + N̂ without forming Ĉ, the
    same value as ``smc_force``'s Ĉ @ q̇_r + N̂ to rounding).  ``qd_des``, ``qdd_des``: the
    reference's velocity and acceleration (pairs), ``None`` for a set point (then the traced
    program is the set-point law's, with no tracking terms)."""

    def dynamics(rv: Pair) -> tuple[tuple[Any, Any, Any, Any], Pair, Any]:
        a = kn.dynamics_action(robot, q, qd, rv, split=materialise, gravity=gravity)
        return (a.m_xx, a.m_xy, a.m_xy, a.m_yy), (a.h_x, a.h_y), a

    zero = jnp.zeros_like(q[0])
    wd = (zero, zero) if qd_des is None else qd_des
    ad = (zero, zero) if qdd_des is None else qdd_des
    (fx, fy), a = _smc_entries(gains, (q[0] - q_des[0], q[1] - q_des[1]), (qd[0] - wd[0], qd[1] - wd[1]),
                               wd, ad, dynamics)
    return kn.min_norm_entries(a.jx, a.jy, fx, fy)


def _pd_law(robot: RobotParams, gains: PDGains, q: Pair, qd: Pair, q_des: Pair, materialise: bool,
            gravity: bool, qd_des: Pair | None = None, qdd_des: Pair | None = None) -> Any:
    """:func:`pd_controller`'s torque (min-norm, no limit) as a :class:`ComponentLaw` function
    (PD has no model term: ``gravity`` is accepted for the common signature, and ``qdd_des``
    too: law (16) has no acceleration feedforward)."""
    del qdd_des
    j = kn.jacobians(robot, kn.arm_geometry(robot, q, split=materialise))
    fx, fy = _pd_entries(gains, q, qd, q_des, (0.0, 0.0) if qd_des is None else qd_des)
    return kn.min_norm_entries(j.jx, j.jy, fx, fy)


def pd_controller(p: RobotParams, gains: PDGains, *, distribution: str = "min_norm",
                  torque_limit: Any = None, preload: Any = 0.0) -> Controller:
    """PD (16) with minimum-norm distribution (17)–(18) (or another, see the module docstring).
    With the defaults the controller carries its :class:`ComponentLaw`."""
    distribute = _distributor(distribution, torque_limit, preload)

    def update(state: ControllerState, q: Vec2, qd: Vec2, q_des: Vec2, qd_des: Vec2 | None = None,
               qdd_des: Vec2 | None = None) -> tuple[Vec3, ControllerState]:
        del qdd_des  # law (16) has no acceleration feedforward
        jac = mj.jacobian_active(p, q)
        tau, sat = distribute(jac, pd_force(gains, q, qd, q_des, qd_des))
        return tau, ControllerState(state.tick + 1, state.saturations + sat)

    return Controller(_init, update, _law(_pd_law, p, gains, distribution, torque_limit))


def smc_controller(p: RobotParams, gains: SMCGains, *, distribution: str = "min_norm",
                   torque_limit: Any = None, preload: Any = 0.0) -> Controller:
    """SMC (26) with tanh(β·) and minimum-norm distribution (the paper's implemented law).
    With the defaults the controller carries its :class:`ComponentLaw`."""
    distribute = _distributor(distribution, torque_limit, preload)

    def update(state: ControllerState, q: Vec2, qd: Vec2, q_des: Vec2, qd_des: Vec2 | None = None,
               qdd_des: Vec2 | None = None) -> tuple[Vec3, ControllerState]:
        dyn = mj.task_dynamics(p, q, qd)
        tau, sat = distribute(dyn.jacobian, smc_force(p, gains, q, qd, q_des, qd_des, qdd_des, dyn=dyn))
        return tau, ControllerState(state.tick + 1, state.saturations + sat)

    return Controller(_init, update, _law(_smc_law, p, gains, distribution, torque_limit))


def _law(fn: Callable[..., Any], p: RobotParams, gains: Any, distribution: str,
         torque_limit: Any) -> ComponentLaw | None:
    """The component form, where the controller state carries nothing observable: the default
    min-norm distribution without a torque limit (no saturation count)."""
    return ComponentLaw(fn, p, gains) if distribution == "min_norm" and torque_limit is None else None


def smc_printed_eq28_controller(p: RobotParams, gains: SMCGains) -> Controller:
    """ERRATUM — the SMC law as printed in (28), minimum-norm distributed.  Only to show the
    verification (and simulation) catching the wrong-signed Ĉ term; never deploy it."""

    def update(state: ControllerState, q: Vec2, qd: Vec2, q_des: Vec2) -> tuple[Vec3, ControllerState]:
        dyn = mj.task_dynamics(p, q, qd)
        tau = mj.min_norm_distribution(dyn.jacobian, smc_force_printed_eq28(p, gains, q, qd, q_des, dyn=dyn))
        return tau, ControllerState(state.tick + 1, state.saturations)

    return Controller(_init, update)
