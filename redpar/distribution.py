"""Torque distribution for the redundantly actuated robot: three joint torques for a task force.

Every τ with Jᵀτ = F (the task force, eq. (17)) is τ = τ_mn + λn, where τ_mn = J(JᵀJ)⁻¹F is
the minimum-norm solution (eqs. (17)–(18), :func:`redpar.model_jax.min_norm_distribution`),
n the unit null vector of Jᵀ (:func:`redpar.model_jax.null_space_vector`, Jᵀn = 0) and λ ∈ R
the internal (squeeze) torque.  Because τ_mn ⟂ n, ‖τ‖² = ‖τ_mn‖² + λ².  This module chooses λ
in closed form (no solver at run time; the tests compare each choice with cvxpy):

- :func:`minimax_lambda`: the λ minimising max_i w_i|τ_i| (w_i = 1/limit_i, or 1): the
  distribution furthest from the torque limits.  The objective is convex and piecewise
  linear in λ, so its minimum lies at a breakpoint: where two weighted torques are equal in
  magnitude, w_iτ_i = ±w_jτ_j (six candidates), or where one vanishes (three); it is the best
  of those (and λ = 0).
- :func:`preload_lambda`: the smallest |λ| (hence the least ‖τ‖) such that every actuator's
  torque keeps a prescribed sign with a margin, σ_i τ_i ≥ p_i (against gear backlash: a
  joint whose torque never crosses zero never crosses its backlash).  Each constraint is a
  half-line in λ; their intersection [lo, hi] is empty (infeasible) or λ = clip(0, lo, hi).
  The default sign pattern σ = sign(n) is the one any large positive λ reaches; it varies
  continuously with the pose away from singularities.
- :func:`limit_distribution`: saturation that keeps the *direction* of the task force.  If the
  preferred λ violates |τ_i| ≤ limit_i, λ moves to the nearest point of the feasible interval;
  if that interval is empty the force is scaled, F → cF with the largest c ≤ 1 that the limits
  allow, c = 1/ρ(F), ρ(F) = min_λ max_i |τ_i|/limit_i (the minimax value: the achievable task
  forces form a zonotope, and ρ is its gauge).  The result reports whether λ was moved
  (``limited``) and whether the force was scaled (``saturated``), so callers can count both.

All functions take one pose (J (3, 2) rad/m, F (2,) N); ``vmap`` for batches.  Units: N·m.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from . import model_jax as mj
from ._pytree import is_concrete
from ._types import Array, Mask, Mat32, Scalar, Vec2, Vec3
from .errors import InvalidInputError

__all__ = [
    "Distribution",
    "distribute",
    "limit_distribution",
    "minimax_lambda",
    "preload_lambda",
    "torque_from_lambda",
]

_MODES = ("min_norm", "minimax", "preload")


class Distribution(NamedTuple):
    """A torque distribution and what it took to get it."""

    tau: Vec3  #: (3,) N·m, with Jᵀτ = scale·F
    lam: Scalar  #: λ of τ = scale·τ_mn(F) + λn
    scale: Scalar  #: c ∈ (0, 1]: the fraction of the task force delivered (1 unless saturated)
    limited: Mask  #: the null space was used to meet the torque limits (λ moved off its preference)
    saturated: Mask  #: the limits could not be met: the task force was scaled down (c < 1)
    feasible: Mask  #: the requested preload could be met (always True for other modes)


def _check(jac: Any, force: Any) -> tuple[Array, Array]:
    jac = jnp.asarray(jac, jnp.float64)
    force = jnp.asarray(force, jnp.float64)
    if jac.shape != (3, 2):
        raise InvalidInputError(f"jac: expected shape (3, 2), got {jac.shape}")
    if force.shape != (2,):
        raise InvalidInputError(f"force: expected shape (2,), got {force.shape}")
    if is_concrete(jac, force) and not (np.all(np.isfinite(np.asarray(jac)))
                                        and np.all(np.isfinite(np.asarray(force)))):
        raise InvalidInputError("jac and force must be finite")
    return jac, force


def _vec3(name: str, x: Any, positive: bool = False) -> Array:
    x = jnp.broadcast_to(jnp.asarray(x, jnp.float64), (3,))
    if is_concrete(x):
        v = np.asarray(x)
        if not np.all(np.isfinite(v)) or (positive and not np.all(v > 0)) or (not positive and np.any(v < 0)):
            raise InvalidInputError(f"{name}: expected {'positive' if positive else 'non-negative'} "
                                    f"finite values, got {v.tolist()}")
    return x


def _div(num: Array, den: Array) -> tuple[Array, Array]:
    ok = den != 0
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0), ok


def torque_from_lambda(jac: Mat32, force: Vec2, lam: Scalar | float) -> Vec3:
    """τ = τ_mn + λn (3,) N·m for the task force ``force`` at Jacobian ``jac``."""
    jac, force = _check(jac, force)
    return mj.min_norm_distribution(jac, force) + lam * mj.null_space_vector(jac)


def _minimax(a: Vec3, b: Vec3, w: Vec3) -> tuple[Scalar, Scalar]:
    """argmin_λ max_i w_i|a_i + λ b_i| and its value (closed form over the breakpoints)."""
    aw, bw = w * a, w * b
    i, j = np.array([0, 0, 1]), np.array([1, 2, 2])
    c_eq, ok_eq = _div(-(aw[i] - aw[j]), bw[i] - bw[j])
    c_op, ok_op = _div(-(aw[i] + aw[j]), bw[i] + bw[j])
    c_z, ok_z = _div(-aw, bw)
    cands = jnp.concatenate([c_eq, c_op, c_z, jnp.zeros(1)])
    valid = jnp.concatenate([ok_eq, ok_op, ok_z, jnp.ones(1, bool)])
    vals = jnp.max(jnp.abs(aw[None, :] + cands[:, None] * bw[None, :]), axis=-1)
    vals = jnp.where(valid, vals, jnp.inf)
    k = jnp.argmin(vals)
    return cands[k], vals[k]


def minimax_lambda(jac: Mat32, force: Vec2, limit: Vec3 | float | None = None) -> tuple[Scalar, Scalar]:
    """λ minimising max_i |τ_i|/limit_i over τ = τ_mn + λn (closed form).

    Args:
        jac: J (3, 2) [rad/m]; force: F (2,) [N]; limit: (3,) N·m weights (None: unweighted).

    Returns:
        ``(lam, value)``: λ [N·m] and the minimal max_i |τ_i|/limit_i (N·m if unweighted).
    """
    jac, force = _check(jac, force)
    w = jnp.ones(3) if limit is None else 1.0 / _vec3("limit", limit, positive=True)
    return _minimax(mj.min_norm_distribution(jac, force), mj.null_space_vector(jac), w)


def _interval(coef: Vec3, rhs: Vec3) -> tuple[Scalar, Scalar, Mask]:
    """{λ : coef_i λ ≥ rhs_i ∀i} = [lo, hi] (±inf when unbounded) and whether it is non-empty."""
    bound, nz = _div(rhs, coef)
    lo = jnp.max(jnp.where(nz & (coef > 0), bound, -jnp.inf))
    hi = jnp.min(jnp.where(nz & (coef < 0), bound, jnp.inf))
    ok_zero = jnp.all(jnp.where(nz, True, rhs <= 0))
    return lo, hi, ok_zero & (lo <= hi)


def _preload(a: Vec3, n: Vec3, preload: Vec3, sign: Vec3) -> tuple[Scalar, Mask]:
    lo, hi, ok = _interval(sign * n, preload - sign * a)
    return jnp.clip(0.0, lo, hi), ok


def preload_lambda(jac: Mat32, force: Vec2, preload: Vec3 | float,
                   sign: Vec3 | None = None) -> tuple[Scalar, Mask]:
    """Smallest |λ| with σ_i(τ_mn,i + λn_i) ≥ p_i for every actuator (closed form).

    Args:
        preload: p (3,) N·m ≥ 0, the minimum torque magnitude kept in the prescribed sign.
        sign: σ (3,) ∈ {±1}; default sign(n) (the pattern a large positive λ reaches).

    Returns:
        ``(lam, feasible)``; where infeasible, λ = min(max(0, lo), hi) of the empty interval.
    """
    jac, force = _check(jac, force)
    p = _vec3("preload", preload)
    n = mj.null_space_vector(jac)
    sgn = jnp.where(n >= 0, 1.0, -1.0) if sign is None else jnp.broadcast_to(
        jnp.asarray(sign, jnp.float64), (3,))
    if sign is not None and is_concrete(sgn) and not np.all(np.isin(np.asarray(sgn), (-1.0, 1.0))):
        raise InvalidInputError(f"sign: expected ±1 per actuator, got {np.asarray(sgn).tolist()}")
    return _preload(mj.min_norm_distribution(jac, force), n, p, sgn)


def _limit(a: Vec3, n: Vec3, limit: Vec3, lam_pref: Scalar) -> tuple[Vec3, Scalar, Scalar, Mask, Mask]:
    # feasible λ for |a_i + λ n_i| ≤ L_i: n_i λ ≤ L_i − a_i and −n_i λ ≤ L_i + a_i
    coef = jnp.concatenate([-n, n])
    rhs = jnp.concatenate([a - limit, -a - limit])
    lo, hi, fits = _interval(coef, rhs)
    lam_fit = jnp.clip(lam_pref, lo, hi)
    lam_mm, rho = _minimax(a, n, 1.0 / limit)
    scale = jnp.where(fits, 1.0, 1.0 / jnp.where(fits, 1.0, rho))
    lam = jnp.where(fits, lam_fit, scale * lam_mm)
    tau = scale * a + lam * n
    limited = fits & (lam_fit != lam_pref)
    return tau, lam, scale, limited, ~fits


def limit_distribution(jac: Mat32, force: Vec2, limit: Vec3 | float,
                       lam_pref: Scalar | float = 0.0) -> Distribution:
    """Meet |τ_i| ≤ limit_i keeping the task force's direction (see the module docstring).

    Args:
        lam_pref: the preferred λ (0: minimum norm; a preload's λ).

    Returns:
        :class:`Distribution` with Jᵀτ = scale·F.
    """
    jac, force = _check(jac, force)
    lim = _vec3("limit", limit, positive=True)
    a = mj.min_norm_distribution(jac, force)
    n = mj.null_space_vector(jac)
    tau, lam, scale, limited, sat = _limit(a, n, lim, jnp.asarray(lam_pref, jnp.float64))
    return Distribution(tau, lam, scale, limited, sat, jnp.ones((), bool))


def distribute(jac: Mat32, force: Vec2, mode: str = "min_norm", limit: Vec3 | float | None = None,
               preload: Vec3 | float = 0.0, sign: Vec3 | None = None) -> Distribution:
    """The torques for task force F: choose λ by ``mode``, then (with ``limit``) meet the limits.

    - ``"min_norm"``: λ = 0, the paper's (17)–(18).
    - ``"minimax"``: λ minimising max|τ_i|/limit_i (unweighted if no limit).
    - ``"preload"``: the smallest |λ| keeping σ_iτ_i ≥ p_i (``preload``, ``sign``).
    """
    if mode not in _MODES:
        raise InvalidInputError(f"distribution mode must be one of {_MODES}, got {mode!r}")
    jac, force = _check(jac, force)
    a = mj.min_norm_distribution(jac, force)
    n = mj.null_space_vector(jac)
    feasible = jnp.ones((), bool)
    if mode == "min_norm":
        lam = jnp.zeros(())
    elif mode == "minimax":
        w = jnp.ones(3) if limit is None else 1.0 / _vec3("limit", limit, positive=True)
        lam, _ = _minimax(a, n, w)
    else:
        p = _vec3("preload", preload)
        sgn = jnp.where(n >= 0, 1.0, -1.0) if sign is None else jnp.broadcast_to(
            jnp.asarray(sign, jnp.float64), (3,))
        lam, feasible = _preload(a, n, p, sgn)
    if limit is None:
        return Distribution(a + lam * n, lam, jnp.ones(()), jnp.zeros((), bool), jnp.zeros((), bool),
                            feasible)
    tau, lam2, scale, limited, sat = _limit(a, n, _vec3("limit", limit, positive=True), lam)
    return Distribution(tau, lam2, scale, limited, sat, feasible)
