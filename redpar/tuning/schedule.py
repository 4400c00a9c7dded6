"""Scheduled SMC gains: Λ, K and β as smooth functions of the target position.

A :class:`GainSchedule` gives each gain f ∈ {Λ, K, β} of the law (19)–(26), per task axis a ∈ {x, y}, at
the target q_d = (x, y) [m, world frame] in a box [lo, hi] covering the certified region the targets are
drawn from (:func:`default_domain`):

    g_f,a(q_d) = base_f,a · exp( Σ_i Σ_j B_i(u) B_j(v) c_f,a,i,j ),   (u, v) = (q_d − lo)/(hi − lo) ∈ [0, 1]²,

with B_i the clamped uniform cubic B-splines on n_x (n_y) ≥ 4 control points.  The field is C² in q_d,
positive, and linear in the coefficients c inside the exponential, so the gains are smooth in c; the
B-splines sum to one, hence c ≡ 0 is the constant gains ``base`` exactly (:meth:`GainSchedule.constant`)
and c ≡ κ multiplies them by e^κ everywhere.  With the default 4 × 4 control points the schedule has
3 gains × 2 axes × 16 = 96 coefficients (log-multipliers): the parameter space in which a gradient
pays for its cost.

- :func:`evaluate` — the gains at a target, pure JAX: ``jit``-, ``vmap``- (over targets or over schedules)
  and ``grad``-able in the coefficients (and in the target).  Its basis is the dense Cox–de Boor recursion;
  the deploy side evaluates the same schedule in plain Python with the local algorithm of
  :mod:`redpar.deploy.schedule_np` (the two are checked against each other by a hypothesis test).
- :func:`beta_limit_check` — the sampled loop's chattering limit per target: at every point of a grid of
  the region, β_a(q) ≤ (1 − margin)·β_max,a(q) for the gains at q, the envelope's exact limit
  (:func:`redpar.envelope.scale_at`) with its margin :data:`redpar.envelope.BETA_MARGIN`.
- :func:`scheduled_smc_controller` — the SMC law (26) with the schedule's gains at the reference's current
  point q_d(t_k), per tick: what the deploy tick runs along a task (its gains precomputed along the reference,
  :meth:`redpar.deploy.reference.ReferenceTable.with_gains_from`), as a controller factory of the closed loop
  (:func:`redpar.sim.make_batch_simulator`); :func:`task_domain` — the domain box of a schedule for a task.
- :func:`schedule_to_dict` — the ``schedule`` document of ``tuned.json`` (written by the one writer,
  :func:`redpar.schedule_format.schedule_document`; :mod:`redpar.deploy.schedule_np` reads it and
  :func:`from_table` turns what it read back into a :class:`GainSchedule`).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from .. import control
from .. import envelope as env
from .._pytree import is_concrete, pytree_dataclass
from .._types import Array
from ..errors import InvalidInputError
from ..params import RobotParams, SMCGains
from ..schedule_format import BASIS, DEGREE, DOMAIN_TOL_M, FIELDS, schedule_document
from . import objective as obj

__all__ = [
    "BASIS",
    "DEFAULT_SHAPE",
    "FIELDS",
    "BetaLimitCheck",
    "GainSchedule",
    "basis_matrix",
    "beta_limit_check",
    "default_domain",
    "evaluate",
    "evaluate_many",
    "from_table",
    "gains_unchecked",
    "region_grid",
    "schedule_to_dict",
    "scheduled_smc_controller",
    "task_domain",
    "tensor_basis",
]

#: Control points per axis of :meth:`GainSchedule.constant` (3 · 2 · 4 · 4 = 96 coefficients).
DEFAULT_SHAPE: tuple[int, int] = (4, 4)


def _knots(n: int) -> np.ndarray:
    """The clamped uniform knot vector (n + 4,) on [0, 1] for n control points."""
    m = n - DEGREE
    return np.concatenate([np.zeros(DEGREE), np.linspace(0.0, 1.0, m + 1), np.ones(DEGREE)])


def basis_matrix(n: int, u: Array) -> Array:
    """The n cubic B-splines at ``u`` ∈ [0, 1] (any shape (...,)) → (..., n); traceable, smooth in u.

    Cox–de Boor's recursion on the clamped uniform knots, with the degree-0 functions the indicator of
    the knot span ⌊u·m⌋ (m = n − 3 segments; u = 1 in the last span) and 0/0 read as 0.
    """
    if not (isinstance(n, int) and n >= DEGREE + 1):
        raise InvalidInputError(f"a cubic B-spline needs an integer n >= {DEGREE + 1} control points, "
                                f"got {n!r}")
    t = _knots(n)
    m = n - DEGREE
    u_in = jnp.asarray(u, jnp.float64)
    u = u_in.reshape(-1, 1)  # (N, 1): every operand below is 2-D (no implicit rank promotion)
    span = DEGREE + jnp.clip(jnp.floor(u * m).astype(jnp.int32), 0, m - 1)
    b = (jnp.arange(t.size - 1)[None, :] == span).astype(jnp.float64)  # (N, n + 3) degree 0
    for p in range(1, DEGREE + 1):
        k = t.size - 1 - p
        d1 = t[p:p + k] - t[:k]
        d2 = t[p + 1:p + 1 + k] - t[1:1 + k]
        inv1 = np.where(d1 > 0, 1.0 / np.where(d1 > 0, d1, 1.0), 0.0)[None, :]
        inv2 = np.where(d2 > 0, 1.0 / np.where(d2 > 0, d2, 1.0), 0.0)[None, :]
        b = ((u - t[None, :k]) * inv1 * b[:, :k]
             + (t[None, p + 1:p + 1 + k] - u) * inv2 * b[:, 1:k + 1])
    return b.reshape((*u_in.shape, n))


# --------------------------------------------------------------------------- the schedule


@pytree_dataclass
class GainSchedule:
    """Λ, K, β as functions of the target (module docstring); a frozen PyTree, every field a leaf.

    ``base``: the constant :class:`~redpar.params.SMCGains` the field multiplies; ``log_scale`` (3, 2, n_x,
    n_y): the log-multipliers c_f,a,i,j of gain ``FIELDS[f]`` on axis a at control point (i, j) (i along x);
    ``lo``, ``hi`` (2,) m: the corners of the domain box.  Validated when built from concrete values.
    """

    base: SMCGains
    log_scale: Any
    lo: Any
    hi: Any

    def __post_init__(self) -> None:
        if not is_concrete(self.log_scale, self.lo, self.hi):
            return
        if not isinstance(self.base, SMCGains):
            raise InvalidInputError(f"GainSchedule.base must be SMCGains, got {type(self.base).__name__}")
        c = np.asarray(self.log_scale, dtype=np.float64)
        if c.ndim != 4 or c.shape[:2] != (3, 2) or min(c.shape[2:]) < DEGREE + 1:
            raise InvalidInputError(f"GainSchedule.log_scale must have shape (3, 2, n_x, n_y) with n >= "
                                    f"{DEGREE + 1}, got {c.shape}")
        if not np.all(np.isfinite(c)):
            raise InvalidInputError("GainSchedule.log_scale must be finite")
        lo, hi = (np.asarray(v, dtype=np.float64).reshape(-1) for v in (self.lo, self.hi))
        if lo.shape != (2,) or hi.shape != (2,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise InvalidInputError(f"GainSchedule.lo/hi must be finite (2,) corners, got {lo}, {hi}")
        if not np.all(lo < hi):
            raise InvalidInputError(f"GainSchedule domain needs lo < hi on both axes, got {lo}, {hi}")
        object.__setattr__(self, "log_scale", jnp.asarray(c))
        object.__setattr__(self, "lo", jnp.asarray(lo))
        object.__setattr__(self, "hi", jnp.asarray(hi))

    @property
    def shape(self) -> tuple[int, int]:
        """(n_x, n_y) control points."""
        return int(self.log_scale.shape[2]), int(self.log_scale.shape[3])

    @property
    def n_params(self) -> int:
        """The number of coefficients (3 · 2 · n_x · n_y)."""
        return int(np.prod(self.log_scale.shape))

    @classmethod
    def constant(
        cls, gains: SMCGains, lo: Any, hi: Any, shape: tuple[int, int] = DEFAULT_SHAPE
    ) -> GainSchedule:
        """The schedule equal to ``gains`` at every target of the box [lo, hi] (all log-multipliers 0)."""
        nx, ny = (int(v) for v in shape)
        return cls(base=gains, log_scale=jnp.zeros((3, 2, nx, ny)), lo=lo, hi=hi)

    def with_log_scale(self, log_scale: Any) -> GainSchedule:
        """The same base and domain with other coefficients (3, 2, n_x, n_y) (e.g. from an optimiser)."""
        return GainSchedule(base=self.base, log_scale=log_scale, lo=self.lo, hi=self.hi)

    def contains(self, points: Any) -> np.ndarray:
        """(n,) bool: which of ``points`` (n, 2) m lie in the domain (within 1e-12 m)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        return np.all((p >= lo - DOMAIN_TOL_M) & (p <= hi + DOMAIN_TOL_M), axis=-1)


def default_domain(centre: Any, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (2,) m: the square circumscribing the target disc of the scenario batch
    (:class:`~redpar.tuning.objective.ScenarioSpec`'s ``target_radius`` about the base centroid)."""
    c = np.asarray(centre, dtype=np.float64).reshape(2)
    r = float(radius)
    if not (math.isfinite(r) and r > 0 and np.all(np.isfinite(c))):
        raise InvalidInputError(f"default_domain: need a finite centre and radius > 0, got {c}, {radius!r}")
    return c - r, c + r


def tensor_basis(shape: tuple[int, int], lo: Any, hi: Any, points: Any) -> Array:
    """B_i(u) B_j(v) at each of ``points`` (..., 2) m → (..., n_x·n_y), index i·n_y + j (the
    row-major order of ``log_scale[f, a]``); (u, v) the points scaled to the box [lo, hi] and
    clamped to [0, 1]².  Traceable; the log-gain field is this basis times the coefficients
    (:func:`redpar.tuning.objective.field_gains`)."""
    nx, ny = (int(v) for v in shape)
    p = jnp.asarray(points, jnp.float64)
    flat = p.reshape(-1, 2)
    lo_a, hi_a = jnp.asarray(lo, jnp.float64).reshape(1, 2), jnp.asarray(hi, jnp.float64).reshape(1, 2)
    uv = jnp.clip((flat - lo_a) / (hi_a - lo_a), 0.0, 1.0)
    bu = basis_matrix(nx, uv[:, 0])
    bv = basis_matrix(ny, uv[:, 1])
    return (bu[:, :, None] * bv[:, None, :]).reshape((*p.shape[:-1], nx * ny))


def _log_field(schedule: GainSchedule, target: Array) -> Array:
    """Σ_ij B_i(u) B_j(v) c_f,a,i,j (3, 2) at one target (2,)."""
    b = tensor_basis(schedule.shape, schedule.lo, schedule.hi, target)
    return jnp.einsum("j,faj->fa", b, schedule.log_scale.reshape(3, 2, -1))


def evaluate(schedule: GainSchedule, target: Array) -> SMCGains:
    """The gains at ``target`` (2,) m: :class:`~redpar.params.SMCGains` with (2,) per-axis Λ [1/s], K [N],
    β [s/m] (module docstring).  Pure and traceable; a target outside the domain is clamped to its boundary
    inside ``jit``, and refused (InvalidInputError) when called eagerly."""
    if is_concrete(schedule, target):
        t = np.asarray(target, dtype=np.float64)
        if t.shape != (2,) or not np.all(np.isfinite(t)):
            raise InvalidInputError(f"target must be a finite (2,) point in metres, got {t.tolist()}")
        if not bool(schedule.contains(t)[0]):
            lo, hi = np.asarray(schedule.lo).tolist(), np.asarray(schedule.hi).tolist()
            raise InvalidInputError(f"target {t.tolist()} m lies outside the schedule's domain {lo}–{hi} m")
    f = jnp.exp(_log_field(schedule, target))
    b = schedule.base
    return SMCGains(lam=jnp.asarray(b.lam) * f[0], k=jnp.asarray(b.k) * f[1], beta=jnp.asarray(b.beta) * f[2])


@jax.jit
def _evaluate_many(schedule: GainSchedule, points: Array) -> Array:
    return jax.vmap(lambda q: jnp.exp(_log_field(schedule, q)))(points)


def evaluate_many(schedule: GainSchedule, points: Any) -> dict[str, np.ndarray]:
    """The gains at each of ``points`` (n, 2) m: {"lam", "k", "beta"} → (n, 2) arrays (a jitted ``vmap`` of
    :func:`evaluate`); InvalidInputError if a point is non-finite or outside the domain."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(p)):
        raise InvalidInputError("evaluate_many: points must be finite")
    if not np.all(schedule.contains(p)):
        raise InvalidInputError(f"evaluate_many: {int(np.sum(~schedule.contains(p)))} of {len(p)} points lie "
                                "outside the schedule's domain")
    f = np.asarray(_evaluate_many(schedule, jnp.asarray(p)))  # (n, 3, 2)
    b = schedule.base
    return {name: np.asarray(getattr(b, name))[None, :] * f[:, i] for i, name in enumerate(FIELDS)}


# --------------------------------------------------------------------------- along a reference


def gains_unchecked(lam: Array, k: Array, beta: Array) -> SMCGains:
    """:class:`~redpar.params.SMCGains` with these leaves as they are: any shape (e.g. (2, *S), the closed
    loop's batch-last layout), no validation (traced values)."""
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(SMCGains.paper()), [lam, k, beta])


def _scheduled_law(robot: RobotParams, schedule: GainSchedule, q: Any, qd: Any, q_des: Any, materialise: bool,
                   gravity: bool, qd_des: Any = None, qdd_des: Any = None) -> Any:
    """The :class:`~redpar.control.ComponentLaw` function of :func:`scheduled_smc_controller`: the gains
    of ``schedule`` at ``q_des`` (pairs of shape S; the schedule's leaves with S as trailing axes, the closed
    loop's batch-last layout: ``base`` (2, *S), ``log_scale`` (3, 2, n_x, n_y, *S), ``lo``, ``hi`` (2, *S)),
    then :func:`redpar.control.smc_controller`'s law with them.  The target is clamped to the domain."""
    nx, ny = int(schedule.log_scale.shape[2]), int(schedule.log_scale.shape[3])
    lo, hi = schedule.lo, schedule.hi
    bu = basis_matrix(nx, jnp.clip((q_des[0] - lo[0]) / (hi[0] - lo[0]), 0.0, 1.0))  # (*S, n_x)
    bv = basis_matrix(ny, jnp.clip((q_des[1] - lo[1]) / (hi[1] - lo[1]), 0.0, 1.0))
    field = jnp.einsum("...i,...j,faij...->fa...", bu, bv, schedule.log_scale)  # (3, 2, *S)
    b = schedule.base
    gains = gains_unchecked(b.lam * jnp.exp(field[0]), b.k * jnp.exp(field[1]), b.beta * jnp.exp(field[2]))
    law = control.smc_controller(robot, gains).law
    assert law is not None  # the default distribution carries its component form
    return law.fn(robot, gains, q, qd, q_des, materialise, gravity, qd_des, qdd_des)


def scheduled_smc_controller(p: RobotParams, schedule: GainSchedule) -> control.Controller:
    """The SMC law (26) (tanh(β·), minimum-norm distribution, :func:`redpar.control.smc_controller`) whose
    gains at each tick are the ``schedule``'s at the reference's current point q_d(t_k) (:func:`evaluate`):
    a controller factory for :func:`redpar.sim.make_batch_simulator` with the schedule as its gains (a
    PyTree: traced and differentiated in its coefficients).  Following a :class:`redpar.sim.Reference`, the
    gains move with q_d as the deploy tick's do (precomputed per row of its table); at a set point they are
    the schedule's at the target.  Carries its :class:`~redpar.control.ComponentLaw`, so that the loop runs
    on the whole batch at once."""

    def update(state: control.ControllerState, q: Any, qd: Any, q_des: Any, qd_des: Any = None,
               qdd_des: Any = None) -> tuple[Any, control.ControllerState]:
        ctrl = control.smc_controller(p, evaluate(schedule, q_des))
        return ctrl.update(state, q, qd, q_des, qd_des, qdd_des)

    return control.Controller(control.smc_controller(p, schedule.base).init, update,
                              control.ComponentLaw(_scheduled_law, p, schedule))


def task_domain(points: Any, region: Any, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (2,) m: a schedule's domain for a task — the bounding box of its reference's ``points``
    (n, 2) [m] grown by ``margin`` [m] (the task's path tolerance), then grown again to hold every cell of the
    ``cells`` ``region`` (:class:`redpar.deploy.region.Region`, the export's) that meets that box, so that the
    region clipped to the domain (:func:`redpar.envelope.clip_region`, which keeps the cells wholly inside)
    still holds every sample with its margin.  No sample of the task lies outside it."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if not (len(p) and np.all(np.isfinite(p)) and math.isfinite(margin) and margin >= 0):
        raise InvalidInputError("task_domain: need finite points and a margin >= 0")
    lo, hi = p.min(axis=0) - margin, p.max(axis=0) + margin
    if getattr(region, "shape", None) == "cells":
        c = np.asarray(region.params["cells_m"], dtype=np.float64)
        meets = (c[:, 0] <= hi[0]) & (c[:, 2] >= lo[0]) & (c[:, 1] <= hi[1]) & (c[:, 3] >= lo[1])
        if np.any(meets):
            lo = np.minimum(lo, c[meets, :2].min(axis=0))
            hi = np.maximum(hi, c[meets, 2:].max(axis=0))
    return lo, hi


# --------------------------------------------------------------------------- the chattering limit per target


def region_grid(robot: RobotParams, lo: Any, hi: Any, step: float = 0.005) -> np.ndarray:
    """(n, 2) m: the nodes of a grid of side ``step`` over the box [lo, hi] (its edges included) that lie in
    the certified region of ``robot`` (:func:`redpar.tuning.objective.certified_region`, the region the
    scenario targets are drawn from)."""
    from ..verify.singularity import region_contains

    lo_a, hi_a = (np.asarray(v, dtype=np.float64).reshape(2) for v in (lo, hi))
    if not (math.isfinite(step) and step > 0):
        raise InvalidInputError(f"region_grid: step must be > 0 m, got {step!r}")
    # nodes at most step apart (a span of a whole number of steps, to rounding, is not split further)
    xs, ys = (np.linspace(lo_a[i], hi_a[i], max(2, int(math.ceil((hi_a[i] - lo_a[i]) / step - 1e-9)) + 1))
              for i in range(2))
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    return pts[region_contains(obj.certified_region(robot), pts)]


class BetaLimitCheck(NamedTuple):
    """Result of :func:`beta_limit_check`: ``ok`` iff every ratio ≤ 1 − ``margin``.

    ``points`` (n, 2) m; ``ratio`` (n, 2) = β_a/β_max,a = 1/s* at each point and axis; ``beta`` (n, 2) s/m
    the schedule's β, ``beta_max`` (n, 2) s/m the limit there; ``worst`` the point (2,) of the largest ratio
    and ``worst_ratio`` that ratio."""

    ok: bool
    margin: float
    points: np.ndarray
    ratio: np.ndarray
    beta: np.ndarray
    beta_max: np.ndarray
    worst: np.ndarray
    worst_ratio: float


def beta_limit_check(
    schedule: GainSchedule,
    model: RobotParams,
    points: Any,
    velocity_cutoff_hz: float,
    sample_period: float = 1e-3,
) -> BetaLimitCheck:
    """The sampled loop's chattering limit at every one of ``points`` (n, 2) m (e.g. :func:`region_grid`):
    β_a(q) ≤ (1 − :data:`~redpar.envelope.BETA_MARGIN`)·β_max,a(q), β_max,a(q) = s*(q)·β_a(q) the envelope's
    exact limit for the gains at q (the controller's ``model`` as the plant, no delay, the filtered velocity
    at ``velocity_cutoff_hz``, period ``sample_period`` T [s]; :func:`redpar.envelope.scale_at`)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] == 0:
        raise InvalidInputError("beta_limit_check: no points to check (does the grid meet the certified "
                                "region?)")
    g = evaluate_many(schedule, pts)
    loop = env.loop_at_points(model, pts, sample_period)
    s = env.scale_at(loop, g["lam"], g["k"] * g["beta"], velocity_cutoff_hz)
    ratio = np.repeat((1.0 / s)[:, None], 2, axis=1)
    beta_max = s[:, None] * g["beta"]
    i = int(np.argmax(ratio[:, 0]))
    worst = float(ratio[i, 0])
    margin = env.BETA_MARGIN
    return BetaLimitCheck(ok=bool(worst <= 1.0 - margin), margin=margin, points=pts, ratio=ratio,
                          beta=g["beta"], beta_max=beta_max, worst=pts[i], worst_ratio=worst)


# --------------------------------------------------------------------------- document


def schedule_to_dict(schedule: GainSchedule) -> dict[str, Any]:
    """The ``schedule`` document of ``tuned.json`` (:func:`redpar.schedule_format.schedule_document`, the one
    writer; :mod:`redpar.deploy.schedule_np` reads it)."""
    b = schedule.base
    base = {n: np.broadcast_to(np.asarray(getattr(b, n), float), (2,)).tolist() for n in FIELDS}
    return schedule_document(base, np.asarray(schedule.log_scale, dtype=np.float64).tolist(),
                             np.asarray(schedule.lo, float).tolist(), np.asarray(schedule.hi, float).tolist())


def from_table(table: Any) -> GainSchedule:
    """A :class:`GainSchedule` from a validated :class:`redpar.deploy.schedule_np.ScheduleTable` (anything
    with its ``base`` (lam, k, beta pairs), ``log_scale``, ``lo`` and ``hi``)."""
    b = table.base
    return GainSchedule(base=SMCGains(lam=list(b.lam), k=list(b.k), beta=list(b.beta)),
                        log_scale=np.asarray(table.log_scale, dtype=np.float64), lo=table.lo, hi=table.hi)
