"""Whether a task may run on the robot: every sample of its reference against the region, the speed and
acceleration limits and the torque the drives can deliver (``redpar task check``).

The checks, each a function that returns the first offending sample (reused by the artifact's envelope):

- **region** (:func:`first_outside`): every sample lies in the region the deploy loop guards — the
  certified singularity-free region of the robot (:func:`certified_region_for`, at the task's margins) and,
  when the task declares one, its own box or disc (:func:`declared_region`) — at least ``margin_m`` inside
  (:func:`region_clearance`, the exact distance to the region's complement; ``margin_m`` defaults to the path
  tolerance, so a run that stays within its path tolerance never reaches the region's edge);
- **speed** and **acceleration**: ‖q̇_d‖ ≤ ``max_speed_m_s``, ‖q̈_d‖ ≤ ``max_accel_m_s2`` at every sample;
- **torque** (:func:`feedforward_torque`): the minimum-norm inverse dynamics (eqs. (15), (17)–(18),
  :func:`redpar.model_jax.inverse_dynamics`) of the model — the ``--params`` robot with the drives' reflected
  rotor inertia N²J_m (:meth:`redpar.params.PlantParams.robot`) — along (q_d, q̇_d, q̈_d) stays within
  ``torque_fraction`` of each joint's deliverable torque τ̄_i = min(torque limit, DAC range × torque per volt)
  (:func:`torque_capacity`), leaving the rest to the feedback.  This is the feed-forward part of the SMC law
  (26) on the reference (e = 0); friction is the feedback's to overcome.

:func:`check_task` runs them all and returns a :class:`TaskReport` (extent, peaks, closest approach to the
region's edge) or raises :class:`~redpar.errors.InvalidInputError` (CLI exit 3) for the earliest offending
sample, naming the check, the sample index, its time and the value against the limit.  JAX is imported here
only when the torque is computed, after the task file has been parsed and checked.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InvalidInputError
from .reference import Reference, sample
from .spec import Task

if TYPE_CHECKING:
    from ..deploy.region import Region
    from ..params import DriveParams, RobotParams

__all__ = [
    "CHECKS",
    "Peak",
    "TaskReport",
    "TaskViolation",
    "certified_region_for",
    "check_task",
    "declared_region",
    "feedforward_torque",
    "first_above",
    "first_outside",
    "region_clearance",
    "region_label",
    "task_regions",
    "task_violations",
    "torque_capacity",
]

#: The checks, in the order a tie on the sample index is reported.
CHECKS = ("region", "speed", "accel", "torque")
#: Samples per call of the jitted inverse dynamics (one compilation for every task length).
_CHUNK = 4096
#: Points per block in the exact clearance of a cells region (bounds the temporary arrays).
_BLOCK = 512


@dataclass(frozen=True)
class Peak:
    """The largest (or, for the clearance, smallest) value over the samples: ``value``, at sample ``index``,
    time ``time_s`` [s]."""

    value: float
    index: int
    time_s: float


@dataclass(frozen=True)
class TaskViolation:
    """The first sample that fails one check: ``check`` (:data:`CHECKS`), ``index``, ``time_s`` [s],
    ``value`` and ``limit`` (in the check's unit: m of clearance, m/s, m/s², fraction of τ̄), and a one-line
    ``message``."""

    check: str
    index: int
    time_s: float
    value: float
    limit: float
    message: str


@dataclass(frozen=True)
class TaskReport:
    """What ``redpar task check`` prints (:meth:`to_dict` for ``--json``).

    ``extent_m``: (x_min, y_min, x_max, y_max) of the reference [m]; ``speed`` [m/s], ``accel`` [m/s²]: the
    peaks; ``torque_nm`` (3,) the peak |τ_i| of the feed-forward torque per joint [N·m], ``torque_fraction``
    its peak of max_i |τ_i|/τ̄_i (both over the samples inside every region), ``capacity_nm`` (3,) τ̄;
    ``clearance``: the closest approach to the edge of the regions [m] (capped at ``clearance_cap_m``, −1 when
    a sample lies outside); ``regions``: the regions checked (descriptions);
    ``violations``: every check's first offending sample (empty when the task may run)."""

    source: str
    kind: str
    description: str
    period_s: float
    samples: int
    duration_s: float
    start_m: tuple[float, float]
    end_m: tuple[float, float]
    extent_m: tuple[float, float, float, float]
    speed: Peak
    accel: Peak
    torque_nm: tuple[float, float, float]
    torque_fraction: Peak
    capacity_nm: tuple[float, float, float]
    clearance: Peak
    clearance_cap_m: float
    margin_m: float
    regions: tuple[str, ...]
    limits: dict[str, float]
    segments: tuple[dict[str, Any], ...]
    stops: tuple[tuple[float, float], ...]
    violations: tuple[TaskViolation, ...] = field(default_factory=tuple)

    @property
    def ok(self) -> bool:
        return not self.violations

    def to_dict(self) -> dict[str, Any]:
        def peak(p: Peak) -> dict[str, float]:
            return {"value": p.value, "index": p.index, "time_s": p.time_s}

        return {
            "source": self.source, "kind": self.kind, "description": self.description, "ok": self.ok,
            "period_s": self.period_s, "samples": self.samples, "duration_s": self.duration_s,
            "start_m": list(self.start_m), "end_m": list(self.end_m), "extent_m": list(self.extent_m),
            "peak_speed_m_s": peak(self.speed), "peak_accel_m_s2": peak(self.accel),
            "peak_torque_nm": list(self.torque_nm), "peak_torque_fraction": peak(self.torque_fraction),
            "torque_capacity_nm": list(self.capacity_nm),
            "min_clearance_m": peak(self.clearance), "clearance_cap_m": self.clearance_cap_m,
            "margin_m": self.margin_m, "regions": list(self.regions), "limits": dict(self.limits),
            "segments": list(self.segments), "stops_m": [list(s) for s in self.stops],
            "violations": [{"check": v.check, "index": v.index, "time_s": v.time_s, "value": v.value,
                            "limit": v.limit, "message": v.message} for v in self.violations],
        }


# --------------------------------------------------------------------------- regions


def _region_key(robot: RobotParams) -> tuple[Any, ...]:
    import jax

    return tuple(np.asarray(leaf).tobytes() for leaf in jax.tree_util.tree_leaves(robot))


_CERTIFIED: dict[tuple[Any, ...], Region] = {}


def certified_region_for(task: Task, robot: RobotParams) -> Region:
    """The certified singularity-free region of ``robot`` at the task's margins (ε₁ = ``min_sin_alpha``,
    ε₂ = ``min_sigma_min_u`` of its region, 0.3 each by default) as the deploy loop's ``cells`` region
    (:func:`redpar.deploy.region.certified_cells`); computed once per robot and margins."""
    from ..deploy.region import certified_cells

    r = task.region
    key = (_region_key(robot), r.min_sin_alpha, r.min_sigma_min_u)
    if key not in _CERTIFIED:
        _CERTIFIED[key] = certified_cells(robot, r.min_sin_alpha, r.min_sigma_min_u)
    return _CERTIFIED[key]


def region_label(region: Region) -> str:
    """A short name of ``region`` for messages: the certified region by its margins, else its
    description."""
    m = region.margins
    if region.shape == "cells" and "min_sin_alpha" in m and "min_sigma_min_u" in m:
        return (f"the certified singularity-free region (|sin α_i| ≥ {m['min_sin_alpha']:g}, σ_min(U) ≥ "
                f"{m['min_sigma_min_u']:g})")
    return region.description or f"the {region.shape} region"


def declared_region(task: Task) -> Region | None:
    """The task's own region (``box`` or ``disc``) as a :class:`~redpar.deploy.region.Region`, or ``None``
    for ``certified``."""
    from ..deploy.region import Region

    r = task.region
    if r.kind == "box":
        assert r.lo is not None and r.hi is not None
        return Region("box", {"lo_m": list(r.lo), "hi_m": list(r.hi)},
                      f"the task's box {list(r.lo)}–{list(r.hi)} m", source=task.source)
    if r.kind == "disc":
        assert r.centre is not None and r.radius is not None
        return Region("disc", {"centre_m": list(r.centre), "radius_m": r.radius},
                      f"the task's disc of radius {r.radius:g} m about {list(r.centre)} m",
                      source=task.source)
    return None


def _cells_clearance(region: Region, pts: np.ndarray, inside: np.ndarray, cap: float) -> np.ndarray:
    """Exact distance [m] (capped at ``cap``) from each point inside a ``cells`` region to the nearest cell
    of the region's grid that is not in the region (outside the grid counts as not in it).

    A point p of cell c is farther than ``cap`` from every cell at grid offset (a, b) with
    (max(|a|, 1) − 1)·h ≥ cap, so the cells within k = ⌈cap/h⌉ + 1 of c decide.  Points whose cell's
    centre is more than cap + √2·h from every empty cell's centre (a Euclidean distance transform of the
    bitmap) are at least ``cap`` from every empty cell and skip the exact search."""
    from scipy.ndimage import distance_transform_edt

    h = float(region.params["grid_m"])
    x0, y0, x1, y1 = region.bounds()
    nx, ny = round((x1 - x0) / h), round((y1 - y0) / h)
    k = int(math.ceil(cap / h)) + 1
    gx, gy = np.meshgrid(x0 + h * (np.arange(nx) + 0.5), y0 + h * (np.arange(ny) + 0.5))
    bits = region.contains_many(np.stack([gx.ravel(), gy.ravel()], axis=-1)).reshape(ny, nx)
    padded = np.pad(bits, k, constant_values=False)
    deep_cells = (distance_transform_edt(padded) - math.sqrt(2.0)) * h >= cap
    i = np.clip(np.floor((pts[:, 0] - x0) / h).astype(np.int64), -1, nx) + k
    j = np.clip(np.floor((pts[:, 1] - y0) / h).astype(np.int64), -1, ny) + k
    out = np.zeros(len(pts))
    deep = inside & deep_cells[j, i]
    out[deep] = cap
    todo = np.flatnonzero(inside & ~deep)
    off = np.arange(-k, k + 1)
    oa, ob = (o.ravel() for o in np.meshgrid(off, off))
    for s in range(0, len(todo), _BLOCK):
        idx = todo[s:s + _BLOCK]
        ci = i[idx, None] + oa[None, :]
        cj = j[idx, None] + ob[None, :]
        cx0 = x0 + (ci - k) * h
        cy0 = y0 + (cj - k) * h
        px, py = pts[idx, 0, None], pts[idx, 1, None]
        dx = np.maximum(np.maximum(cx0 - px, px - (cx0 + h)), 0.0)
        dy = np.maximum(np.maximum(cy0 - py, py - (cy0 + h)), 0.0)
        d = np.where(padded[cj, ci], np.inf, np.hypot(dx, dy))
        out[idx] = np.minimum(d.min(axis=1), cap)
    return out


def _polygon_clearance(vertices: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Distance [m] from each point to the nearest edge of a polygon (n, 2)."""
    a = vertices
    b = np.roll(vertices, -1, axis=0)
    ab = b - a
    ll = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
    ap = pts[:, None, :] - a[None, :, :]
    u = np.clip(np.sum(ap * ab[None], axis=2) / ll[None], 0.0, 1.0)
    d = ap - u[..., None] * ab[None]
    return np.sqrt(np.min(np.sum(d * d, axis=2), axis=1))


def region_clearance(region: Region, points: Any, cap: float) -> np.ndarray:
    """(n,) the distance [m] from each of ``points`` (n, 2) [m] to the complement of ``region`` (how far
    the point may move in any direction and stay inside), capped at ``cap``; −1 for a point outside the
    region (:meth:`~redpar.deploy.region.Region.contains_many`).  Exact for each shape: disc and box in
    closed form, a polygon by its edges, a union of cells by the cells around each point."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    inside = region.contains_many(pts)
    if region.shape == "disc":
        c = np.asarray(region.params["centre_m"], dtype=np.float64)
        d = float(region.params["radius_m"]) - np.hypot(*(pts - c).T)
    elif region.shape == "box":
        lo = np.asarray(region.params["lo_m"], dtype=np.float64)
        hi = np.asarray(region.params["hi_m"], dtype=np.float64)
        d = np.minimum(np.min(pts - lo, axis=1), np.min(hi - pts, axis=1))
    elif region.shape == "polygon":
        d = _polygon_clearance(np.asarray(region.params["vertices_m"], dtype=np.float64), pts)
    else:
        d = _cells_clearance(region, pts, inside, cap)
    return np.where(inside, np.clip(d, 0.0, cap), -1.0)


def first_outside(region: Region, q: Any, margin: float, cap: float | None = None) -> int | None:
    """The first sample of ``q`` (N, 2) [m] that lies outside ``region`` or less than ``margin`` [m] inside
    it (:func:`region_clearance`), or ``None``."""
    clear = region_clearance(region, q, max(margin, 0.0) if cap is None else cap)
    bad = clear < margin  # outside is −1
    return int(np.argmax(bad)) if bad.any() else None


def first_above(values: Any, limit: float) -> int | None:
    """The first index where ``values`` (N,) exceeds ``limit``, or ``None``."""
    bad = np.asarray(values) > limit
    return int(np.argmax(bad)) if bad.any() else None


# --------------------------------------------------------------------------- torque


def torque_capacity(drive: DriveParams, torque_limit_nm: Sequence[float] | None = None) -> np.ndarray:
    """τ̄ (3,) [N·m]: the torque each joint can be commanded, min(``torque_limit_nm`` (default the drive's
    torque limit), DAC range × torque per volt)."""
    lim = np.asarray(drive.torque_limit if torque_limit_nm is None else torque_limit_nm, dtype=np.float64)
    return np.minimum(lim, float(drive.dac_range_v) * np.asarray(drive.torque_per_volt, dtype=np.float64))


@functools.lru_cache(maxsize=1)
def _inverse_dynamics_batch() -> Any:
    import jax

    from .. import model_jax as mj

    return jax.jit(jax.vmap(mj.inverse_dynamics, in_axes=(None, 0, 0, 0)))


def feedforward_torque(robot: RobotParams, drive: DriveParams, reference: Reference) -> np.ndarray:
    """(N, 3) [N·m]: the minimum-norm joint torques (eqs. (15), (17)–(18)) that move the model — ``robot``
    with ``drive``'s reflected rotor inertia — along ``reference`` (q_d, q̇_d, q̈_d), per sample.  Values at
    a pose outside the reachable, non-singular workspace are finite but meaningless (the region check refuses
    those samples first)."""
    from ..params import FrictionParams, PlantParams

    model = PlantParams(drive=drive, friction=FrictionParams()).robot(robot)
    fn = _inverse_dynamics_batch()
    n = len(reference)
    pad = (-n) % _CHUNK
    arrays = [np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) for a in (reference.q, reference.qd,
                                                                              reference.qdd)]
    out = np.empty((n + pad, 3))
    for s in range(0, n + pad, _CHUNK):
        out[s:s + _CHUNK] = np.asarray(fn(model, *(a[s:s + _CHUNK] for a in arrays)))
    return out[:n]


# --------------------------------------------------------------------------- the check


def task_regions(task: Task, robot: RobotParams, region: Region | None = None) -> list[Region]:
    """The regions ``task`` must stay in: ``region`` (default :func:`certified_region_for`) and the task's
    own box or disc (:func:`declared_region`) when it declares one."""
    regs = [certified_region_for(task, robot) if region is None else region]
    own = declared_region(task)
    return regs + ([own] if own is not None else [])


def task_violations(task: Task, reference: Reference, regions: Sequence[Region], torque: np.ndarray,
                    capacity: np.ndarray, clearances: Sequence[np.ndarray] | None = None
                    ) -> tuple[TaskViolation, ...]:
    """Each check's first offending sample (module docstring), earliest first (ties in :data:`CHECKS`
    order); ``torque`` (N, 3) is :func:`feedforward_torque`, ``capacity`` (3,) :func:`torque_capacity`,
    ``clearances`` the :func:`region_clearance` of each region (capped at the margin or more; computed when
    not given).  The torque is judged only at samples inside every region (elsewhere the model's torques mean
    nothing, and the region check has refused the sample)."""
    t = reference.t
    margin = task.region.margin_m
    if clearances is None:
        clearances = [region_clearance(r, reference.q, margin) for r in regions]
    found: list[tuple[int, int, TaskViolation]] = []

    def add(check: str, i: int, value: float, limit: float, what: str) -> None:
        msg = f"{task.source}: sample {i} (t = {t[i]:.3f} s) {what}"
        found.append((i, CHECKS.index(check), TaskViolation(check, i, float(t[i]), value, limit, msg)))

    inside = np.ones(len(t), dtype=bool)
    for reg, clear in zip(regions, clearances, strict=True):
        inside &= clear >= 0.0
        i = first_above(margin - clear, 0.0)  # the first with clear < margin (outside: −1)
        if i is not None:
            x, y = reference.q[i]
            c = float(clear[i])
            where = "outside it" if c < 0 else f"only {c * 1e3:.3f} mm from its edge"
            add("region", i, c, margin,
                f"leaves {region_label(reg)} with its margin of {margin * 1e3:g} mm: "
                f"({x:.4f}, {y:.4f}) m is {where}")
    speed = np.hypot(*reference.qd.T)
    i = first_above(speed, task.max_speed_m_s)
    if i is not None:
        add("speed", i, float(speed[i]), task.max_speed_m_s,
            f"exceeds the speed limit: ‖q̇‖ = {speed[i]:.4g} m/s > max_speed_m_s = {task.max_speed_m_s:g} m/s")
    accel = np.hypot(*reference.qdd.T)
    i = first_above(accel, task.max_accel_m_s2)
    if i is not None:
        add("accel", i, float(accel[i]), task.max_accel_m_s2,
            f"exceeds the acceleration bound: ‖q̈‖ = {accel[i]:.4g} m/s² > max_accel_m_s2 = "
            f"{task.max_accel_m_s2:g} m/s²")
    frac = np.where(inside, np.max(np.abs(torque) / capacity[None, :], axis=1), 0.0)
    i = first_above(frac, task.torque_fraction)
    if i is not None:
        j = int(np.argmax(np.abs(torque[i]) / capacity))
        add("torque", i, float(frac[i]), task.torque_fraction,
            f"needs more feed-forward torque than torque_fraction = {task.torque_fraction:g} of the limit: "
            f"|τ{j + 1}| = {abs(torque[i, j]):.4g} N·m is {frac[i]:.3g} of τ̄{j + 1} = {capacity[j]:.4g} N·m")
    return tuple(v for _, _, v in sorted(found, key=lambda f: (f[0], f[1])))


def _peak(values: np.ndarray, t: np.ndarray, smallest: bool = False) -> Peak:
    i = int(np.argmin(values) if smallest else np.argmax(values))
    return Peak(float(values[i]), i, float(t[i]))


def check_task(task: Task, robot: RobotParams | None = None, drive: DriveParams | None = None,
               region: Region | None = None, *, period: float | None = None,
               reference: Reference | None = None, torque_limit_nm: Sequence[float] | None = None,
               refuse: bool = True) -> TaskReport:
    """Check ``task`` on ``robot`` (default the paper's) with ``drive`` (default :class:`DriveParams`) at
    every sample of its reference (module docstring).

    ``region``: the region the deploy loop guards (default the certified region at the task's margins,
    :func:`certified_region_for`); a task's own box or disc is checked as well.  ``period`` [s] defaults to
    the drive's sample period; ``reference`` to :func:`~redpar.task.reference.sample` at that period;
    ``torque_limit_nm`` to the drive's torque limit.  Raises :class:`~redpar.errors.InvalidInputError`
    (exit 3) with the earliest violation's message unless ``refuse`` is False (then the report lists
    them)."""
    from ..params import DriveParams, RobotParams

    robot = RobotParams.paper() if robot is None else robot
    drive = DriveParams() if drive is None else drive
    if reference is None:
        reference = sample(task, float(drive.sample_period) if period is None else period)
    regions = task_regions(task, robot, region)
    capacity = torque_capacity(drive, torque_limit_nm)
    t = reference.t
    margin = task.region.margin_m
    cap = margin + 0.01
    clearances = [region_clearance(r, reference.q, cap) for r in regions]
    clear = np.min(np.stack(clearances), axis=0)
    torque = feedforward_torque(robot, drive, reference)
    found = task_violations(task, reference, regions, torque, capacity, clearances)
    inside = clear >= 0.0
    if found and refuse:
        raise InvalidInputError(found[0].message)
    lo, hi = reference.q.min(axis=0), reference.q.max(axis=0)
    return TaskReport(
        source=task.source, kind=task.kind, description=task.description, period_s=reference.period,
        samples=len(t), duration_s=reference.duration_s, start_m=reference.start,
        end_m=(float(reference.q[-1, 0]), float(reference.q[-1, 1])),
        extent_m=(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])),
        speed=_peak(np.hypot(*reference.qd.T), t), accel=_peak(np.hypot(*reference.qdd.T), t),
        torque_nm=tuple(float(v) for v in np.max(np.abs(torque[inside]), axis=0, initial=0.0)),  # type: ignore
        torque_fraction=_peak(np.where(inside, np.max(np.abs(torque) / capacity[None, :], axis=1), 0.0), t),
        capacity_nm=tuple(float(v) for v in capacity),  # type: ignore[arg-type]
        clearance=_peak(clear, t, smallest=True), clearance_cap_m=cap, margin_m=margin,
        regions=tuple(region_label(r) for r in regions),
        limits={"max_speed_m_s": task.max_speed_m_s, "max_accel_m_s2": task.max_accel_m_s2,
                "torque_fraction": task.torque_fraction, "path_tolerance_m": task.path_tolerance_m,
                "goal_tolerance_m": task.goal_tolerance_m},
        segments=tuple({**s.to_dict(), "t0_s": float(t[s.start_index]), "t1_s": float(t[s.stop_index - 1])}
                       for s in reference.segments),
        stops=tuple(s.target_m for s in reference.stops if s.target_m is not None),
        violations=found,
    )
