"""Torque-feasible workspace: the largest task force available in every direction (cvxpy).

With |τ_i| ≤ τ̄_i at the actuated joints, the task forces the drives can produce at a pose are the
zonotope Z = Jᵀ[−τ̄, τ̄] = {Σ_i τ_i g_i : |τ_i| ≤ τ̄_i}, g_i = (row i of J)ᵀ ∈ R² (eq. (15): the
task force is Jᵀτ).  The largest force available in *every* direction is the radius of the
largest disc about 0 inside Z, its inradius r(Z) = min over unit d of h_Z(d) (support function;
B_r ⊂ Z ⇔ r ≤ h_Z everywhere).

- **Closed form** (:func:`force_inradius`): a planar zonotope's facet normals are the
  generators turned by 90°, n_k = g_k⊥/‖g_k‖, and h_Z(n) = Σ_i τ̄_i|n·g_i|, so
  r = min_k Σ_i τ̄_i |n_k·g_i|.
- **LP** (:class:`ForceLP`, cvxpy, compiled once with ``cp.Parameter``\\ s J and τ̄ and solved per
  pose): maximise t such that t·d_k ∈ Z for m fixed directions d_k = (cos kπ/m, sin kπ/m),
  k = 0..m−1 (one torque vector per direction).  Z is symmetric, so Z contains the 2m points
  ±t d_k and their convex hull, which contains the disc of radius t cos(π/2m): the LP value t*
  brackets the inradius, t* cos(π/2m) ≤ r ≤ t*.  The tests check the closed form lies in this
  bracket.

A two-arm subset uses the rows of J of its arms (the third arm removed): Z is then a
parallelogram, which collapses to a segment at the subset's parallel singularity (u_i ∥ u_j).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import cvxpy as cp
import jax
import numpy as np

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from .. import model_jax as mj
from ..errors import CheckFailed, InvalidInputError
from ..params import RobotParams
from ._batching import map_poses
from .claims import Claim

__all__ = [
    "DEFAULT_DIRECTIONS",
    "ForceLP",
    "force_claims",
    "force_inradius",
    "force_map",
    "make_force_lp",
    "solve_force_lp",
]

#: Directions of the LP over [0, π): the bracket t* cos(π/2m) ≤ r ≤ t* is 0.12 % wide at m = 32.
DEFAULT_DIRECTIONS: int = 32


def force_inradius(jac: Any, tau_max: Any) -> np.ndarray:
    """Closed-form inradius [N] of Jᵀ[−τ̄, τ̄] for J (…, n_arms, 2) and τ̄ (n_arms,) [N·m]."""
    g = np.asarray(jac, dtype=np.float64) * np.asarray(tau_max, dtype=np.float64)[:, None]
    perp = np.stack([-g[..., 1], g[..., 0]], axis=-1)
    norm = np.linalg.norm(perp, axis=-1, keepdims=True)
    normals = perp / np.where(norm > 0, norm, 1.0)
    h = np.sum(np.abs(np.einsum("...kc,...ic->...ki", normals, g)), axis=-1)  # (…, k)
    h = np.where(norm[..., 0] > 0, h, np.inf)
    return np.min(h, axis=-1)


class ForceLP(NamedTuple):
    """A compiled cvxpy problem for the largest all-direction force at one pose."""

    problem: cp.Problem
    jac_t: cp.Parameter  #: (2, n_arms) Jᵀ [rad/m]
    tau_max: cp.Parameter  #: (n_arms,) τ̄ [N·m]
    t: cp.Variable  #: the force radius [N]
    directions: np.ndarray  #: (m, 2)


def make_force_lp(n_arms: int, n_directions: int = DEFAULT_DIRECTIONS) -> ForceLP:
    """Build (and compile, by a first solve) the parametrised LP of the module docstring."""
    if n_arms not in (2, 3) or n_directions < 2:
        raise InvalidInputError(f"need n_arms in (2, 3) and n_directions >= 2, got {n_arms}, {n_directions}")
    ang = np.pi * np.arange(n_directions) / n_directions
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    jac_t = cp.Parameter((2, n_arms), name="J_T")
    tau_max = cp.Parameter(n_arms, nonneg=True, name="tau_max")
    tau = cp.Variable((n_arms, n_directions), name="tau")
    t = cp.Variable(name="t")
    bound = cp.reshape(tau_max, (n_arms, 1), order="C") @ np.ones((1, n_directions))
    cons = [jac_t @ tau == t * dirs.T, cp.abs(tau) <= bound]
    prob = cp.Problem(cp.Maximize(t), cons)
    if not prob.is_dpp():  # pragma: no cover - a modelling error, caught by the tests
        raise CheckFailed("force LP is not DPP: it would be recompiled per pose")
    lp = ForceLP(prob, jac_t, tau_max, t, dirs)
    # compile once with a feasible dummy
    solve_force_lp(lp, np.eye(n_arms, 2) + 0.1, np.ones(n_arms))
    return lp


def solve_force_lp(lp: ForceLP, jac: Any, tau_max: Any) -> float:
    """t* [N] at one pose: J (n_arms, 2) [rad/m], τ̄ (n_arms,) [N·m] (see the module docstring)."""
    j = np.asarray(jac, dtype=np.float64)
    tm = np.asarray(tau_max, dtype=np.float64)
    if j.shape != (lp.jac_t.shape[1], 2) or tm.shape != (lp.jac_t.shape[1],):
        raise InvalidInputError(f"jac must be ({lp.jac_t.shape[1]}, 2) and tau_max ({lp.jac_t.shape[1]},)")
    if not (np.all(np.isfinite(j)) and np.all(np.isfinite(tm)) and np.all(tm >= 0)):
        raise InvalidInputError("jac and tau_max must be finite, tau_max >= 0")
    lp.jac_t.value = j.T
    lp.tau_max.value = tm
    lp.problem.solve(solver=cp.CLARABEL)
    if lp.problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or lp.t.value is None:
        raise CheckFailed(f"force LP not solved: status {lp.problem.status}")
    return float(lp.t.value)


def _jac_valid(p: RobotParams, q: Any) -> tuple[Any, Any]:
    return mj.jacobian_active(p, q), mj.pose_valid(p, q)


_jac_batch = jax.jit(jax.vmap(_jac_valid, in_axes=(None, 0)))


def force_map(p: RobotParams, points: Any, tau_max: Any, arms: Sequence[int] = (0, 1, 2),
              lp: ForceLP | None = None) -> dict[str, np.ndarray]:
    """Largest all-direction force at each of ``points`` (n, 2) [m] for the arm set ``arms``.

    Returns ``{"closed_form": (n,)}`` [N], plus ``"lp"`` (t*) and ``"lp_lower"`` (t* cos(π/2m)),
    the LP's bracket of the inradius, when a compiled ``lp`` (:func:`make_force_lp`) is given.
    The points must be valid poses (not singular).
    """
    if not isinstance(p, RobotParams):
        raise InvalidInputError(f"p: expected RobotParams, got {type(p).__name__}")
    a = [int(i) for i in arms]
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    tm = np.broadcast_to(np.asarray(tau_max, dtype=np.float64), (3,))[a]
    (jac, valid), _ = map_poses(_jac_batch, (p,), pts)
    if not np.all(valid):
        bad = pts[~np.asarray(valid)][0]
        raise InvalidInputError(f"force_map: pose ({bad[0]:.6g}, {bad[1]:.6g}) m is unreachable or singular")
    jac = np.asarray(jac)[:, a, :]
    out = {"closed_form": force_inradius(jac, tm)}
    if lp is not None:
        if lp.jac_t.shape[1] != len(a):
            raise InvalidInputError(f"lp is for {lp.jac_t.shape[1]} arms, arms has {len(a)}")
        t = np.array([solve_force_lp(lp, j, tm) for j in jac])
        out["lp"] = t
        out["lp_lower"] = t * np.cos(np.pi / (2 * len(lp.directions)))
    return out


def force_claims(p: RobotParams, points: Any, tau_max: Any, lp: ForceLP, arms: Sequence[int] = (0, 1, 2),
                 n_directions: int = 4096) -> dict[str, Claim]:
    """The force map's bounds as :class:`~redpar.verify.claims.Claim` objects at ``points`` (n, 2) [m]:

    - ``support`` (n, n_directions): the closed-form inradius r ≤ h_Z(d) = Σ_i τ̄_i |d·g_i| for unit
      directions d over [0, π) (r is their minimum, so the least sampled h_Z exceeds r by at most
      Σ_i ‖τ̄_i g_i‖·π/n_directions);
    - ``lp_upper`` (n,): r ≤ t*, the LP's value (the disc of radius r fits in Z, so t* ≥ r);
    - ``lp_lower`` (n,): t* cos(π/2m) ≤ r (the convex hull of ±t* d_k contains that disc).
    """
    out = force_map(p, points, tau_max, arms, lp)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    a = [int(i) for i in arms]
    tm = np.broadcast_to(np.asarray(tau_max, dtype=np.float64), (3,))[a]
    jac = np.asarray(map_poses(_jac_batch, (p,), pts)[0][0])[:, a, :]
    ang = np.pi * np.arange(n_directions) / n_directions
    d = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    h = np.sum(np.abs(np.einsum("mc,nic->nmi", d, jac * tm[None, :, None])), axis=-1)  # (n, m)
    r, t = out["closed_form"], out["lp"]
    tol = 1e-7 * np.max(r)  # the LP solver's tolerance
    return {
        "support": Claim("support", "inradius r ≤ h_Z(d) for every unit d [N]", r[:, None], h,
                         1e-12 * np.max(h)),
        "lp_upper": Claim("lp_upper", "r ≤ t* (LP) [N]", r, t, tol),
        "lp_lower": Claim("lp_lower", "t*·cos(π/2m) ≤ r [N]", out["lp_lower"], r, tol),
    }
