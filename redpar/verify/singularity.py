"""Singularity margins over the workspace, certified singularity-free regions, and redundancy.

Margins (docs/model.md §3) on a grid are computed by :func:`redpar.model_jax.singularity_margins`
(``vmap``, float64), sharded across every JAX device when there are several
(:func:`margins_grid`).

Certified region (:func:`certify_region`)
-----------------------------------------
A union of axis-aligned square cells on each of which, at **every** point (not only at samples),
|sin α_i| ≥ ε₁ for the arms considered and σ_min(U) ≥ ε₂, U the stack of those arms' distal
unit vectors u_i = (cos ψ_i, sin ψ_i); every arm of the robot reaches every point of the cell.
The argument, for a cell of centre c and half-diagonal ρ (so ‖q − c‖ ≤ ρ on it):

1. *Distances, exactly.*  d_i = ‖q − A_i‖ ranges over [d_lo, d_hi] = [distance from A_i to
   the box, distance from A_i to its farthest corner] (interval hull, exact for a box).
2. *Serial margin, exactly.*  The elbow's interior angle has cos = κ(d) = (l1² + l2² − d²)/(2 l1 l2),
   decreasing in d, and |sin α_i| = √(1 − κ²).  So κ ranges over [κ(d_hi), κ(d_lo)] and
   min |sin α_i| over the cell = √(1 − max(κ(d_lo)², κ(d_hi)²)) (0 if κ leaves [−1, 1], i.e.
   part of the cell is unreachable).
3. *Distal directions, by a Lipschitz bound.*  ψ_i = φ_i − s_i γ'_i with φ_i the direction of
   C − A_i and γ'_i the angle at C of the triangle A_i B_i C, cos γ' = (d² + l2² − l1²)/(2 l2 d).
   On the cell |φ_i(q) − φ_i(c)| ≤ asin(ρ/d_i(c)) (a disc of radius ρ seen from A_i), and
   γ'_i ranges over acos of the exact range of cos γ' on [d_lo, d_hi] (the function d/(2l2) +
   (l2² − l1²)/(2 l2 d) is monotone or convex with its minimum at √(l1² − l2²)).  Hence
   |ψ_i(q) − ψ_i(c)| ≤ Δψ_i := asin(ρ/d_c) + max|γ'_i − γ'_i(c)|.
4. *Parallel margin.*  For a set S of arms, UᵀU = (|S|/2)I + ½[[Σcos2ψ, Σsin2ψ], [Σsin2ψ, −Σcos2ψ]],
   so σ_min(U)² = |S|/2 − ½|Σ_{i∈S} e^{2jψ_i}|.  Since |e^{2ja} − e^{2jb}| = 2|sin(a − b)|,
   σ_min(U)²(q) ≥ σ_min(U)²(c) − Σ_{i∈S} sin(min(Δψ_i, π/2)).  The centre value σ_min(U)(c) is
   the model's (:func:`~redpar.model_jax.singularity_margins`; the closed form is checked against
   it by the tests).
5. Bounds are lowered by ``ROUNDING_SLACK`` (1e-12) for float64 rounding.

Each step's intermediate quantities are :class:`CellSteps` (the one computation :func:`cell_bounds` uses),
and :func:`cell_claims` states every step as a :class:`~redpar.verify.claims.Claim` with the model's value
at given points of the cells (:func:`cell_probe_points`: corners, edges, the points nearest the bases).

Cells are refined as a quadtree: a cell whose lower bounds meet (ε₁, ε₂) is certified; one
whose *upper* bounds (the same intervals, the other way) fail everywhere is discarded; the
rest are split in four, down to ``levels`` refinements.  Undecided cells at the finest level
are left out, so the region is conservative: its area is a lower bound of the true
singularity-free area.

Redundancy (:func:`redundancy_comparison`) compares the three-arm robot with each two-arm subset
(arms 1–2, 1–3, 2–3: the third arm removed) on the *same* set, the three-arm robot's reachable
workspace, at the same (ε₁, ε₂): a two-arm subset has a parallel singularity where u_i ∥ u_j
inside that workspace, which the third arm removes (the paper's claim).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from .. import model_jax as mj
from ..errors import InvalidInputError
from ..params import RobotParams
from ._batching import map_poses
from .claims import Claim

__all__ = [
    "DEFAULT_EPS_SIN",
    "DEFAULT_EPS_U",
    "DEFAULT_H0",
    "DEFAULT_LEVELS",
    "ROUNDING_SLACK",
    "SUBSETS",
    "WORKING_MODES",
    "CellBounds",
    "CellSteps",
    "CertifiedRegion",
    "GridMargins",
    "PointMargins",
    "cell_bounds",
    "cell_claims",
    "cell_probe_points",
    "certify_region",
    "margins_at",
    "margins_grid",
    "point_margins",
    "reachable_area",
    "redundancy_comparison",
    "region_contains",
    "sigma_min_u_subset",
    "workspace_box",
]

#: Serial margin ε₁ on |sin α_i|: ‖row i of J‖ = 1/(l1|sin α_i|) stays within 10× its best value,
#: so the joint speed and torque per unit task speed and force degrade at most tenfold.
DEFAULT_EPS_SIN: float = 0.1
#: Parallel margin ε₂ on σ_min(U): with |sin α_i| ≤ 1, σ_min(J) ≥ ε₂/l1 = 0.5 rad/m, so the
#: minimum-norm torques stay below ‖F‖·l1/ε₂ (2 N·m per 1 N): a tenfold loss from the isotropic
#: centroid (σ_min(U) = √1.5 there).
DEFAULT_EPS_U: float = 0.1
#: Side of the coarsest certification cells, m.
DEFAULT_H0: float = 0.016
#: Quadtree refinements: 0.016 m / 2⁴ = 1 mm finest cells (the encoder resolution at C is
#: ~45 µm, the paper's targets are cm apart).
DEFAULT_LEVELS: int = 4
#: Subtracted from every certified lower bound (float64 rounding of the quantities, ~1e-15).
ROUNDING_SLACK: float = 1e-12
#: All 2³ working modes s ∈ {+1, −1}³ (docs/model.md §2).
WORKING_MODES: tuple[tuple[int, int, int], ...] = tuple(
    (a, b, c) for a in (1, -1) for b in (1, -1) for c in (1, -1))
#: The arm sets compared (0-based arm indices).
SUBSETS: dict[str, tuple[int, ...]] = {"1-2-3": (0, 1, 2), "1-2": (0, 1), "1-3": (0, 2), "2-3": (1, 2)}


def _robot(p: Any) -> RobotParams:
    if not isinstance(p, RobotParams):
        raise InvalidInputError(f"p: expected RobotParams, got {type(p).__name__}")
    return p


def _arms(arms: Sequence[int]) -> tuple[int, ...]:
    a = tuple(int(i) for i in arms)
    if len(a) < 2 or len(set(a)) != len(a) or not all(0 <= i < 3 for i in a):
        raise InvalidInputError(f"arms: expected two or three distinct arm indices in 0..2, got {arms!r}")
    return a


def workspace_box(p: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) corners [m] of a box containing the reachable workspace (intersection of the
    bounding boxes of the discs of radius l1 + l2 about the bases)."""
    b = np.asarray(_robot(p).base_positions)
    r = float(p.proximal_length + p.distal_length)
    return b.max(axis=0) - r, b.min(axis=0) + r


# --------------------------------------------------------------------------- point margins


class PointMargins(NamedTuple):
    reachable: Any  #: every arm reaches q
    sin_alpha: Any  #: (3,) |sin α_i|
    sigma_min_u: Any  #: σ_min(U), all three arms
    sigma_min_j: Any  #: σ_min(J) [rad/m]
    cond_j: Any  #: cond(J)
    psi: Any  #: (3,) ψ_i = θ_i + α_i [rad]
    distance: Any  #: (3,) d_i [m]


def point_margins(p: RobotParams, q: Any) -> PointMargins:
    """Margins and distal angles at one pose q (2,) (pure JAX; valid only where reachable)."""
    m = mj.singularity_margins(p, q)
    theta, alpha = mj.inverse_kinematics(p, q)
    d = jnp.sqrt(jnp.sum((q[None, :] - p.base_positions) ** 2, axis=-1))
    return PointMargins(mj.reachable(p, q), m.sin_alpha, m.sigma_min_u, m.sigma_min_j, m.cond_j,
                        theta + alpha, d)


_point_batch = jax.jit(jax.vmap(point_margins, in_axes=(None, 0)))


def _evaluate(p: RobotParams, pts: np.ndarray) -> tuple[PointMargins, int]:
    """:func:`point_margins` at (n, 2) points, sharded over all JAX devices; (result, #devices)."""
    out, used = map_poses(_point_batch, (p,), np.asarray(pts, dtype=np.float64).reshape(-1, 2))
    return PointMargins(*out), used


def margins_at(p: RobotParams, points: Any) -> PointMargins:
    """:func:`point_margins` at each of ``points`` (n, 2) [m] (batched, sharded); fields gain a
    leading axis n.  Entries of unreachable points are meaningless (see ``reachable``)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
        raise InvalidInputError(f"points: expected finite (n, 2) poses, got shape {pts.shape}")
    return _evaluate(_robot(p), pts)[0]


def sigma_min_u_subset(psi: Any, arms: Sequence[int]) -> np.ndarray:
    """σ_min of U_S = [u_i]_{i∈S} from the distal angles ψ (…, 3): √(|S|/2 − ½|Σ_S e^{2jψ_i}|)."""
    a = list(_arms(arms))
    z = np.sum(np.exp(2j * np.asarray(psi)[..., a]), axis=-1)
    return np.sqrt(np.maximum(0.0, 0.5 * len(a) - 0.5 * np.abs(z)))


class GridMargins(NamedTuple):
    """Margins on a grid (row j, column i ↔ (x_i, y_j)); entries where ``reachable`` is False
    are meaningless."""

    x: np.ndarray  #: (nx,) m
    y: np.ndarray  #: (ny,) m
    reachable: np.ndarray  #: (ny, nx) bool
    sin_alpha: np.ndarray  #: (ny, nx, 3)
    sigma_min_u: np.ndarray  #: (ny, nx)
    sigma_min_j: np.ndarray  #: (ny, nx) rad/m
    cond_j: np.ndarray  #: (ny, nx)
    psi: np.ndarray  #: (ny, nx, 3) rad
    devices: int  #: how many JAX devices the grid was sharded over

    def free(self, eps_sin: float, eps_u: float, arms: Sequence[int] = (0, 1, 2)) -> np.ndarray:
        """(ny, nx) bool: reachable and meeting both margins for the arm set ``arms``."""
        a = list(_arms(arms))
        sig = sigma_min_u_subset(self.psi, a)
        return self.reachable & np.all(self.sin_alpha[..., a] >= eps_sin, axis=-1) & (sig >= eps_u)


def margins_grid(p: RobotParams, xs: Any, ys: Any) -> GridMargins:
    """Margins at every (x, y) of the grid ``xs`` × ``ys`` [m], in ``p.working_mode``."""
    p = _robot(p)
    xs = np.asarray(xs, dtype=np.float64)
    ys = np.asarray(ys, dtype=np.float64)
    if xs.ndim != 1 or ys.ndim != 1 or xs.size == 0 or ys.size == 0:
        raise InvalidInputError("xs and ys must be non-empty 1-D arrays")
    if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ys))):
        raise InvalidInputError("xs and ys must be finite")
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    m, used = _evaluate(p, pts)
    shp = gx.shape
    return GridMargins(xs, ys, m.reachable.reshape(shp), m.sin_alpha.reshape(shp + (3,)),
                       m.sigma_min_u.reshape(shp), m.sigma_min_j.reshape(shp), m.cond_j.reshape(shp),
                       m.psi.reshape(shp + (3,)), used)


# --------------------------------------------------------------------------- cell bounds


class CellBounds(NamedTuple):
    """Lower and upper bounds of the margins over cells (n,)."""

    reachable: np.ndarray  #: every point of the cell is reachable by every arm
    sin_lower: np.ndarray  #: (n, 3) min |sin α_i| over the cell
    sin_upper: np.ndarray  #: (n, 3) max |sin α_i| over the cell
    sigma_lower: np.ndarray  #: (n,) lower bound of σ_min(U_S)
    sigma_upper: np.ndarray  #: (n,) upper bound of σ_min(U_S)
    centre_ok: np.ndarray  #: (n,) the centre itself meets the margins (sampled, for diagnostics)


def _range_cos_gamma(d_lo: np.ndarray, d_hi: np.ndarray, la: float, lb: float) -> tuple[np.ndarray, ...]:
    """Exact range over d ∈ [d_lo, d_hi] of f(d) = (d² + la² − lb²)/(2 la d) = d/(2la) + k/d,
    k = (la² − lb²)/(2la): increasing when k ≤ 0, else convex with its minimum at √(la² − lb²)."""
    f = lambda d: d / (2.0 * la) + (la**2 - lb**2) / (2.0 * la * d)
    f_lo, f_hi = f(d_lo), f(d_hi)
    hi = np.maximum(f_lo, f_hi)
    lo = np.minimum(f_lo, f_hi)
    if la > lb:
        d_star = np.sqrt(la**2 - lb**2)
        inside = (d_lo < d_star) & (d_star < d_hi)
        lo = np.where(inside, f(np.full_like(d_lo, d_star)), lo)
    return lo, hi


class CellSteps(NamedTuple):
    """The intermediate quantities of the cell certificate (module docstring, steps 1–4), per cell
    (n,) or per cell and arm (n, 3); every angle in rad, every length in m."""

    reach: np.ndarray  #: (n,) every arm reaches every point of the cell (from the distance range)
    d_lo: np.ndarray  #: (n, 3) distance from A_i to the cell (step 1)
    d_hi: np.ndarray  #: (n, 3) distance from A_i to the cell's farthest corner (step 1)
    d_c: np.ndarray  #: (n, 3) distance from A_i to the centre
    sin_lower: np.ndarray  #: (n, 3) min |sin α_i| over the cell (step 2)
    sin_upper: np.ndarray  #: (n, 3) max |sin α_i| over the cell (step 2)
    rho: np.ndarray  #: (n, 1) the Lipschitz radius: the half-diagonal √2·h (‖q − c‖ ≤ ρ on the cell)
    dphi: np.ndarray  #: (n, 3) bound of |φ_i(q) − φ_i(c)|, asin(ρ/d_c) (step 3)
    gamma_c: np.ndarray  #: (n, 3) γ'_i at the centre
    gamma_lo: np.ndarray  #: (n, 3) min of γ'_i over the cell (exact range of cos γ', step 3)
    gamma_hi: np.ndarray  #: (n, 3) max of γ'_i over the cell
    dpsi: np.ndarray  #: (n, 3) bound Δψ_i of |ψ_i(q) − ψ_i(c)| (π where some arm cannot reach)
    slack: np.ndarray  #: (n,) Σ_{i∈S} sin(min(Δψ_i, π/2)): the bound of |σ²(q) − σ²(c)| (step 4)
    sigma2_c: np.ndarray  #: (n,) σ_min(U_S)² at the centre (the model's)


def _cell_steps(p: RobotParams, c: np.ndarray, h: np.ndarray, a: list[int], pm: PointMargins) -> CellSteps:
    """Steps 1–4 of the module docstring for cells of centres ``c`` (n, 2), half-sides ``h`` (n,)."""
    l1, l2 = float(p.proximal_length), float(p.distal_length)
    base = np.asarray(p.base_positions)
    rel = c[:, None, :] - base[None, :, :]  # (n, 3, 2)
    # step 1: distances, exactly (interval hull of the box)
    gap = np.maximum(np.abs(rel) - h[:, None, None], 0.0)
    d_lo = np.sqrt(np.sum(gap**2, axis=-1))
    far = np.abs(rel) + h[:, None, None]
    d_hi = np.sqrt(np.sum(far**2, axis=-1))
    d_c = np.sqrt(np.sum(rel**2, axis=-1))
    reach = np.all((d_lo > abs(l1 - l2)) & (d_hi < l1 + l2), axis=-1)
    # step 2: serial margin
    kap = lambda d: (l1**2 + l2**2 - d**2) / (2.0 * l1 * l2)
    k_lo, k_hi = kap(d_hi), kap(d_lo)  # κ decreasing in d
    in_range = (k_lo > -1.0) & (k_hi < 1.0)
    sin_lower = np.where(in_range, np.sqrt(np.clip(1.0 - np.maximum(k_lo**2, k_hi**2), 0.0, 1.0)), 0.0)
    k_min_abs = np.where((k_lo <= 0.0) & (k_hi >= 0.0), 0.0, np.minimum(np.abs(k_lo), np.abs(k_hi)))
    sin_upper = np.sqrt(np.clip(1.0 - np.minimum(k_min_abs, 1.0) ** 2, 0.0, 1.0))
    sin_lower = np.maximum(sin_lower - ROUNDING_SLACK, 0.0)
    # step 3: distal directions; the cell lies in the disc of radius ρ = half-diagonal about c
    rho = np.sqrt(2.0) * h[:, None]
    dphi = np.where(rho < d_c, np.arcsin(np.minimum(rho / np.maximum(d_c, 1e-300), 1.0)), np.pi)
    safe_lo = np.maximum(d_lo, 1e-300)
    cg_lo, cg_hi = _range_cos_gamma(safe_lo, d_hi, l2, l1)
    cg_c = (d_c**2 + l2**2 - l1**2) / (2.0 * l2 * np.maximum(d_c, 1e-300))
    g_c = np.arccos(np.clip(cg_c, -1.0, 1.0))
    g_min = np.arccos(np.clip(cg_hi, -1.0, 1.0))
    g_max = np.arccos(np.clip(cg_lo, -1.0, 1.0))
    dgam = np.maximum(g_max - g_c, g_c - g_min)
    dpsi = np.where(reach[:, None], dphi + dgam, np.pi)
    slack = np.sum(np.sin(np.minimum(dpsi[:, a], 0.5 * np.pi)), axis=-1)
    # step 4: parallel margin, from the model's centre value
    sig_c = np.asarray(pm.sigma_min_u) if a == [0, 1, 2] else sigma_min_u_subset(pm.psi, a)
    return CellSteps(reach, d_lo, d_hi, d_c, sin_lower, sin_upper, rho, dphi, g_c, g_min, g_max, dpsi,
                     slack, sig_c**2)


def _cells(p: RobotParams, centres: Any, half: Any) -> tuple[np.ndarray, np.ndarray]:
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    h = np.broadcast_to(np.asarray(half, dtype=np.float64), (len(c),))
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(h)) and np.all(h > 0)):
        raise InvalidInputError("centres must be finite and half > 0")
    return c, h


def cell_bounds(p: RobotParams, centres: Any, half: Any, arms: Sequence[int] = (0, 1, 2),
                centre_margins: PointMargins | None = None) -> CellBounds:
    """Sound bounds of |sin α_i| and σ_min(U_S) over square cells (module docstring, steps 1–5).

    Args:
        centres: (n, 2) cell centres [m]; half: (n,) or scalar half-side [m].
        arms: the arm set S for σ_min(U_S) (and whose |sin α| count).
        centre_margins: :func:`point_margins` at the centres, if already computed.
    """
    p = _robot(p)
    a = list(_arms(arms))
    c, h = _cells(p, centres, half)
    pm = _evaluate(p, c)[0] if centre_margins is None else centre_margins
    st = _cell_steps(p, c, h, a, pm)
    reach = st.reach
    sigma_lower = np.where(reach, np.sqrt(np.maximum(st.sigma2_c - st.slack, 0.0)), 0.0)
    sigma_lower = np.maximum(sigma_lower - ROUNDING_SLACK, 0.0)
    cap = 0.5 * len(a)
    sigma_upper = np.where(reach, np.sqrt(np.minimum(st.sigma2_c + st.slack, cap)), np.sqrt(cap))
    centre_ok = np.asarray(pm.reachable) & np.all(np.asarray(pm.sin_alpha)[:, a] > 0, axis=-1)
    return CellBounds(reach, st.sin_lower, st.sin_upper, sigma_lower, sigma_upper, centre_ok)


def cell_probe_points(p: RobotParams, centres: Any, half: Any, per_edge: int = 8) -> np.ndarray:
    """Where the cell bounds are attained or nearly so, (n, k, 2) [m] per cell: the four corners,
    ``per_edge`` points along each edge, the point of the cell nearest to each base A_i (where d_i
    is least) and the centre; k = 4 + 4·per_edge + 3 + 1."""
    c, h = _cells(_robot(p), centres, half)
    lo, hi = c - h[:, None], c + h[:, None]
    t = (np.arange(per_edge) + 0.5) / per_edge
    pts = [np.stack([np.column_stack([lo[:, 0], lo[:, 1]]), np.column_stack([hi[:, 0], lo[:, 1]]),
                     np.column_stack([lo[:, 0], hi[:, 1]]), np.column_stack([hi[:, 0], hi[:, 1]])], axis=1)]
    for k in range(per_edge):
        x = lo[:, 0] + t[k] * (hi[:, 0] - lo[:, 0])
        y = lo[:, 1] + t[k] * (hi[:, 1] - lo[:, 1])
        pts.append(np.stack([np.column_stack([x, lo[:, 1]]), np.column_stack([x, hi[:, 1]]),
                             np.column_stack([lo[:, 0], y]), np.column_stack([hi[:, 0], y])], axis=1))
    base = np.asarray(p.base_positions)
    pts.append(np.clip(base[None, :, :], lo[:, None, :], hi[:, None, :]))
    pts.append(c[:, None, :])
    return np.concatenate(pts, axis=1)


def _wrap(x: np.ndarray) -> np.ndarray:
    return np.abs((x + np.pi) % (2.0 * np.pi) - np.pi)


def cell_claims(p: RobotParams, centres: Any, half: Any, points: Any,
                arms: Sequence[int] = (0, 1, 2)) -> dict[str, Claim]:
    """Every step of the cell certificate (module docstring) as a :class:`~redpar.verify.claims.Claim`,
    its bound side from :func:`cell_bounds`' own intermediate quantities and its other side from the
    model at ``points`` (n, k, 2) [m], k points inside each cell (e.g. :func:`cell_probe_points`).

    Claims (per cell, point and, where it says so, arm): ``distance_lower`` d_lo ≤ d_i(q),
    ``distance_upper`` d_i(q) ≤ d_hi; ``sin_lower`` / ``sin_upper`` the bounds of |sin α_i(q)|;
    ``phi`` |φ_i(q) − φ_i(c)| ≤ asin(ρ/d_c) with the Lipschitz radius ρ = √2·h; ``gamma``
    |γ'_i(q) − γ'_i(c)| ≤ max|γ'_i − γ'_i(c)| over the exact range; ``psi`` |ψ_i(q) − ψ_i(c)| ≤ Δψ_i;
    ``sigma2_change`` |σ²(q) − σ²(c)| ≤ Σ sin Δψ_i; ``sigma_lower`` / ``sigma_upper`` the final bounds of
    σ_min(U_S)(q).  Cells that some arm cannot wholly reach get only the distance and φ claims (pure
    geometry; their other bounds are not claimed); the points must lie in their cells (checked).
    """
    p = _robot(p)
    a = list(_arms(arms))
    c, h = _cells(p, centres, half)
    q = np.asarray(points, dtype=np.float64)
    if q.ndim != 3 or q.shape[0] != len(c) or q.shape[2] != 2 or not np.all(np.isfinite(q)):
        raise InvalidInputError(f"points: expected finite ({len(c)}, k, 2), got shape {q.shape}")
    if np.any(np.abs(q - c[:, None, :]) > h[:, None, None] * (1 + 1e-12)):
        raise InvalidInputError("points: every point must lie in its cell")
    n, k = q.shape[:2]
    pc = _evaluate(p, c)[0]
    st = _cell_steps(p, c, h, a, pc)
    b = cell_bounds(p, c, h, a, centre_margins=pc)
    pq = _evaluate(p, q.reshape(-1, 2))[0]
    d = np.asarray(pq.distance).reshape(n, k, 3)
    base = np.asarray(p.base_positions)
    rel_q = q[:, :, None, :] - base[None, None]
    rel_c = c[:, None, :] - base[None]
    phi_q = np.arctan2(rel_q[..., 1], rel_q[..., 0])  # direction of C − A_i: geometry, every cell
    phi_c = np.arctan2(rel_c[..., 1], rel_c[..., 0])
    out = {
        "distance_lower": Claim("distance_lower", "d_lo ≤ d_i(q) [m]", st.d_lo[:, None, :], d, 1e-15),
        "distance_upper": Claim("distance_upper", "d_i(q) ≤ d_hi [m]", d, st.d_hi[:, None, :], 1e-15),
        "phi": Claim("phi", "|φ_i(q) − φ_i(c)| ≤ asin(ρ/d_i(c)), ρ = √2·h [rad]",
                     _wrap(phi_q - phi_c[:, None, :]), st.dphi[:, None, :], 1e-12),
    }
    ok = st.reach & np.asarray(pq.reachable).reshape(n, k).all(axis=1)
    if not np.any(ok):
        return out
    m = np.flatnonzero(ok)
    sin_q = np.asarray(pq.sin_alpha).reshape(n, k, 3)[m]
    psi_q = np.asarray(pq.psi).reshape(n, k, 3)[m]
    psi_c = np.asarray(pc.psi)[m]
    s = np.asarray(p.working_mode, dtype=np.float64)
    # ψ_i = φ_i − s_i γ'_i: the model's ψ gives γ'_i = s_i (φ_i − ψ_i)
    gam_q = _wrap(s * (phi_q[m] - psi_q))
    gam_c = _wrap(s * (phi_c[m] - psi_c))
    sig2_q = sigma_min_u_subset(psi_q, a) ** 2
    sig_q = np.sqrt(sig2_q)
    eps = 1e-12
    out |= {
        "sin_lower": Claim("sin_lower", "min over the cell ≤ |sin α_i(q)|", st.sin_lower[m][:, None, :],
                           sin_q, eps),
        "sin_upper": Claim("sin_upper", "|sin α_i(q)| ≤ max over the cell", sin_q,
                           st.sin_upper[m][:, None, :], eps),
        "gamma": Claim("gamma", "|γ'_i(q) − γ'_i(c)| ≤ max over the exact range of γ'_i [rad]",
                       np.abs(gam_q - gam_c[:, None, :]),
                       np.maximum(st.gamma_hi - st.gamma_c, st.gamma_c - st.gamma_lo)[m][:, None, :], 1e-9),
        "psi": Claim("psi", "|ψ_i(q) − ψ_i(c)| ≤ Δψ_i [rad]", _wrap(psi_q - psi_c[:, None, :]),
                     st.dpsi[m][:, None, :], 1e-9),
        "sigma2_change": Claim("sigma2_change", "|σ_min(U_S)²(q) − σ_min(U_S)²(c)| ≤ Σ_S sin(min(Δψ_i, π/2))",
                               np.abs(sig2_q - st.sigma2_c[m][:, None]), st.slack[m][:, None], eps),
        "sigma_lower": Claim("sigma_lower", "certified lower bound ≤ σ_min(U_S)(q)",
                             b.sigma_lower[m][:, None], sig_q, eps),
        "sigma_upper": Claim("sigma_upper", "σ_min(U_S)(q) ≤ certified upper bound", sig_q,
                             b.sigma_upper[m][:, None], eps),
    }
    return out


# --------------------------------------------------------------------------- certified region


class CertifiedRegion(NamedTuple):
    """A union of square cells on which the margins hold everywhere (module docstring)."""

    arms: tuple[int, ...]  #: the arm set S (0-based)
    working_mode: tuple[int, int, int]
    eps_sin: float  #: ε₁
    eps_u: float  #: ε₂
    cells: np.ndarray  #: (n, 4) x0, y0, x1, y1 [m]
    sin_lower: np.ndarray  #: (n,) certified min over arms in S of |sin α_i| on each cell
    sigma_u_lower: np.ndarray  #: (n,) certified lower bound of σ_min(U_S) on each cell
    area_m2: float  #: total area of the cells
    finest_cell_m: float  #: side of the smallest cells
    undecided_area_m2: float  #: area of finest-level cells neither certified nor excluded

    @property
    def description(self) -> str:
        arms = "-".join(str(i + 1) for i in self.arms)
        return (f"union of {len(self.cells)} square cells (sides {self.finest_cell_m * 1e3:.3g} mm and up, "
                f"quadtree) on which, everywhere, every arm reaches C, |sin α_i| ≥ {self.eps_sin:g} "
                f"(arms {arms}) and σ_min(U) ≥ {self.eps_u:g}: exact interval bounds of |sin α_i| "
                f"from the distance range over each cell, and a Lipschitz bound of σ_min(U)² through "
                f"bounds on the distal angles ψ_i (redpar.verify.singularity)")


def certify_region(p: RobotParams, eps_sin: float = DEFAULT_EPS_SIN, eps_u: float = DEFAULT_EPS_U, *,
                   arms: Sequence[int] = (0, 1, 2), h0: float = DEFAULT_H0,
                   levels: int = DEFAULT_LEVELS) -> CertifiedRegion:
    """The certified singularity-free region of ``p`` (in its working mode) for arm set ``arms``."""
    p = _robot(p)
    a = _arms(arms)
    if not (eps_sin > 0 and eps_u > 0):
        raise InvalidInputError(f"eps_sin and eps_u must be > 0, got {eps_sin}, {eps_u}")
    if not (h0 > 0 and 0 <= int(levels) <= 8):
        raise InvalidInputError(f"need h0 > 0 and 0 <= levels <= 8, got {h0}, {levels}")
    lo, hi = workspace_box(p)
    nx = int(np.ceil((hi[0] - lo[0]) / h0))
    ny = int(np.ceil((hi[1] - lo[1]) / h0))
    cx = lo[0] + h0 * (np.arange(nx) + 0.5)
    cy = lo[1] + h0 * (np.arange(ny) + 0.5)
    gx, gy = np.meshgrid(cx, cy)
    centres = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    half = 0.5 * h0
    kept: list[np.ndarray] = []
    kept_sin: list[np.ndarray] = []
    kept_sig: list[np.ndarray] = []
    undecided_area = 0.0
    for level in range(int(levels) + 1):
        if len(centres) == 0:
            break
        b = cell_bounds(p, centres, half, a)
        sin_lo = b.sin_lower[:, list(a)].min(axis=1)
        sin_hi = b.sin_upper[:, list(a)].min(axis=1)
        good = b.reachable & (sin_lo >= eps_sin) & (b.sigma_lower >= eps_u)
        # excluded: some arm cannot reach any of it, or the margins fail on all of it
        d_c = np.sqrt(np.sum((centres[:, None, :] - np.asarray(p.base_positions)) ** 2, axis=-1))
        r_reach = float(p.proximal_length + p.distal_length)
        nowhere = np.any(d_c - np.sqrt(2.0) * half >= r_reach, axis=1)
        bad = nowhere | (sin_hi < eps_sin) | (b.sigma_upper < eps_u)
        kept.append(np.column_stack([centres - half, centres + half])[good])
        kept_sin.append(sin_lo[good])
        kept_sig.append(b.sigma_lower[good])
        todo = centres[~good & ~bad]
        if level == int(levels):
            undecided_area = float(len(todo) * (2 * half) ** 2)
            break
        q = 0.5 * half
        centres = np.concatenate([todo + np.array([sx * q, sy * q]) for sx in (-1, 1) for sy in (-1, 1)])
        half = q
    cells = np.concatenate(kept) if kept else np.zeros((0, 4))
    area = float(np.sum((cells[:, 2] - cells[:, 0]) * (cells[:, 3] - cells[:, 1])))
    return CertifiedRegion(a, tuple(int(s) for s in np.asarray(p.working_mode)), float(eps_sin),
                           float(eps_u), cells, np.concatenate(kept_sin), np.concatenate(kept_sig), area,
                           2 * half, undecided_area)


def region_contains(region: CertifiedRegion, points: Any) -> np.ndarray:
    """(n,) bool: which of ``points`` (n, 2) [m] lie in a cell of ``region`` (closed cells)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    c = region.cells
    inside = ((pts[:, None, 0] >= c[None, :, 0]) & (pts[:, None, 0] <= c[None, :, 2])
              & (pts[:, None, 1] >= c[None, :, 1]) & (pts[:, None, 1] <= c[None, :, 3]))
    return np.any(inside, axis=1)


def reachable_area(p: RobotParams, step: float = 5e-4) -> float:
    """Area [m²] of the reachable workspace (every arm reaches), by the midpoint rule on a grid of
    ``step`` (error of order perimeter × step², well below 0.1 % at the default 0.5 mm)."""
    p = _robot(p)
    lo, hi = workspace_box(p)
    xs = np.arange(lo[0] + 0.5 * step, hi[0], step)
    ys = np.arange(lo[1] + 0.5 * step, hi[1], step)
    gx, gy = np.meshgrid(xs, ys)
    base = np.asarray(p.base_positions)
    l1, l2 = float(p.proximal_length), float(p.distal_length)
    ok = np.ones(gx.shape, dtype=bool)
    for bx, by in base:
        d = np.hypot(gx - bx, gy - by)
        ok &= (d > abs(l1 - l2)) & (d < l1 + l2)
    return float(ok.sum() * step**2)


def redundancy_comparison(p: RobotParams, eps_sin: float = DEFAULT_EPS_SIN, eps_u: float = DEFAULT_EPS_U, *,
                          h0: float = DEFAULT_H0, levels: int = DEFAULT_LEVELS,
                          grid_step: float = 2e-3) -> tuple[list[dict[str, Any]], dict[str, CertifiedRegion]]:
    """Singularity-free fraction of the three-arm reachable workspace, redundant vs two-arm.

    Returns ``(rows, regions)``: one row per arm set of :data:`SUBSETS` with ``arms``,
    ``certified_area_m2``, ``certified_fraction`` (of the reachable area), ``sampled_fraction``
    (reachable grid points, step ``grid_step``, meeting the margins) and ``reachable_area_m2``;
    ``regions`` maps the same names to their :class:`CertifiedRegion`.
    """
    p = _robot(p)
    lo, hi = workspace_box(p)
    grid = margins_grid(p, np.arange(lo[0], hi[0], grid_step), np.arange(lo[1], hi[1], grid_step))
    n_reach = int(grid.reachable.sum())
    area = reachable_area(p)
    rows: list[dict[str, Any]] = []
    regions: dict[str, CertifiedRegion] = {}
    for name, arms in SUBSETS.items():
        reg = certify_region(p, eps_sin, eps_u, arms=arms, h0=h0, levels=levels)
        regions[name] = reg
        free = grid.free(eps_sin, eps_u, arms)
        rows.append({"arms": name, "certified_area_m2": reg.area_m2,
                     "certified_fraction": reg.area_m2 / area,
                     "sampled_fraction": float(free.sum()) / max(n_reach, 1),
                     "reachable_area_m2": area})
    return rows, regions
