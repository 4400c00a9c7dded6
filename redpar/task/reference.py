"""A task's reference: the desired end-point trajectory sampled once per control tick.

:func:`sample` turns a :class:`~redpar.task.spec.Task` into a :class:`Reference`: ``t`` (N,) [s] from 0 in
steps of the period, and ``q`` (N, 2) [m], ``qd`` (N, 2) [m/s], ``qdd`` (N, 2) [m/s²] in the world frame —
the q_d, q̇_d, q̈_d of the SMC law (26) — starting and ending at rest, with the ``segments`` it is made of.
Everything downstream reads these arrays: the envelope check, tuning, the deploy tick's precomputed table and
the run's log and summary.  Vectorised NumPy: a 60 s task at 1 kHz samples in milliseconds.

The pieces (:func:`timeline`), each a function of the time since its start:

- ``targets``: for each target a minimum-jerk ``move`` from where the robot is (``start`` for the first;
  none when ``start`` is not given: the reference then begins at the first target) and a ``dwell`` of
  ``dwell_s`` at it (a stop);
- ``path``: a ``move`` from ``start`` to the path's first point (when they differ), the ``path`` with its
  speed ramps (:mod:`redpar.task.profiles`), and a final ``dwell`` when ``dwell_s`` > 0;
- ``csv``: likewise with a ``csv`` piece: the samples' trajectory, shifted to start at the piece's start
  (:func:`csv_interpolant`).

Sample k is at t_k = k·period and belongs to the piece whose interval [start, end) holds it; the last piece
also takes the samples past the task's end (at most one period), which hold its end pose at rest, so the last
row is at rest.  A piece shorter than one period may hold no sample and is then left out of ``segments``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InvalidInputError
from .profiles import hold, min_jerk, move_duration, path_motion, path_point
from .spec import MAX_TASK_DURATION_S, Approach, CsvSpec, Task

__all__ = [
    "MAX_SAMPLES",
    "SEGMENT_KINDS",
    "Piece",
    "Reference",
    "Segment",
    "csv_interpolant",
    "quintic_hermite",
    "sample",
    "task_duration",
    "timeline",
]

#: The kinds of segment a reference is made of.
SEGMENT_KINDS = ("move", "dwell", "path", "csv")
#: The most samples a reference may have (an hour at 1 kHz, with room).
MAX_SAMPLES = 4_000_000

Triple = tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class Segment:
    """One piece of a reference: ``kind`` (:data:`SEGMENT_KINDS`), its samples ``start_index`` ≤ k <
    ``stop_index`` (a slice), and ``target_m`` (2,) [m]: where a ``move`` ends, where a ``dwell`` holds (the
    stop's target); ``None`` for ``path`` and ``csv``."""

    kind: str
    start_index: int
    stop_index: int
    target_m: tuple[float, float] | None = None

    @property
    def slice(self) -> slice:
        return slice(self.start_index, self.stop_index)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "start_index": self.start_index, "stop_index": self.stop_index,
                "target_m": None if self.target_m is None else list(self.target_m)}


@dataclass(frozen=True, eq=False)
class Reference:
    """The sampled reference (module docstring).  Arrays are float64, C-contiguous and read-only.

    ``t`` (N,) [s], ``q`` (N, 2) [m], ``qd`` (N, 2) [m/s], ``qdd`` (N, 2) [m/s²]; ``period`` [s];
    ``segments``: the pieces in order, covering 0..N without gaps; ``start`` (2,) [m]: where the robot starts
    (the task's ``start``, else ``q[0]``)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    period: float
    segments: tuple[Segment, ...]
    start: tuple[float, float]

    def __len__(self) -> int:
        return len(self.t)

    @property
    def stops(self) -> tuple[Segment, ...]:
        """The ``dwell`` segments: where the steady-state error is measured (each ``target_m`` set)."""
        return tuple(s for s in self.segments if s.kind == "dwell")

    @property
    def duration_s(self) -> float:
        """t of the last sample [s]."""
        return float(self.t[-1])

    def segment_ids(self) -> np.ndarray:
        """(N,) int: the index in ``segments`` of each sample's segment."""
        ids = np.empty(len(self.t), dtype=np.int64)
        for i, s in enumerate(self.segments):
            ids[s.slice] = i
        return ids


@dataclass(frozen=True)
class Piece:
    """One piece of the timeline: ``kind``, ``duration`` [s], ``evaluate(tau)`` → (q, q̇, q̈) at local times
    ``tau`` (n,) [s] (clamped into [0, duration]), ``target_m`` as in :class:`Segment`, and ``end`` (2,) [m]
    the pose it ends at (the next piece's start)."""

    kind: str
    duration: float
    evaluate: Callable[[np.ndarray], Triple]
    end: np.ndarray
    target_m: tuple[float, float] | None = None


def _move_piece(p0: np.ndarray, p1: np.ndarray, move_s: float | None, speed: float | None) -> Piece | None:
    d = float(np.hypot(*(p1 - p0)))
    if d == 0.0:
        return None
    duration = move_s if move_s is not None else move_duration(d, speed)  # type: ignore[arg-type]
    return Piece("move", duration, lambda tau: min_jerk(p0, p1, duration, tau), p1,
                 (float(p1[0]), float(p1[1])))


def _dwell_piece(p: np.ndarray, dwell_s: float) -> Piece | None:
    if dwell_s <= 0.0:
        return None
    return Piece("dwell", dwell_s, lambda tau: hold(p, len(tau)), p, (float(p[0]), float(p[1])))


#: Power-basis coefficients (rows: s⁰ … s⁵) of the quintic Hermite basis on s ∈ [0, 1], columns for
#: (p0, h·v0, h²·a0, p1, h·v1, h²·a1): the quintic with those values and first two derivatives at both ends.
_QUINTIC_HERMITE = np.array([
    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
    [0.0, 0.0, 0.5, 0.0, 0.0, 0.0],
    [-10.0, -6.0, -1.5, 10.0, -4.0, 0.5],
    [15.0, 8.0, 1.5, -15.0, 7.0, -1.0],
    [-6.0, -3.0, -0.5, 6.0, -3.0, 0.5],
])


def quintic_hermite(t: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> Any:
    """The C² piecewise quintic through (q, q̇, q̈) (n, 2) each at the knots ``t`` (n,) [s], as a
    :class:`scipy.interpolate.PPoly` of (2,)-valued pieces (built in one vectorised step; the values and the
    first two derivatives match at every knot)."""
    from scipy.interpolate import PPoly

    h = np.diff(t)[:, None]  # (n − 1, 1)
    data = np.stack([q[:-1], h * qd[:-1], h**2 * qdd[:-1], q[1:], h * qd[1:], h**2 * qdd[1:]])  # (6, n−1, 2)
    a = np.einsum("jb,bmc->jmc", _QUINTIC_HERMITE, data)  # coefficient of s^j
    scale = h[None, :, :] ** -np.arange(6)[:, None, None]  # s^j = (x − t_i)^j / h^j
    return PPoly((a * scale)[::-1], t)  # PPoly: highest power first


def csv_interpolant(spec: CsvSpec) -> Callable[[np.ndarray], Triple]:
    """The trajectory of a CSV task as a function of the time since its first row: the quintic Hermite
    interpolant (:func:`quintic_hermite`) of (q, q̇, q̈) at the rows (:attr:`~redpar.task.spec.CsvSpec.rows`)
    with q̇ = q̈ = 0 at the first and last row (the file was checked to be at rest there,
    :data:`~redpar.task.spec.CSV_REST_SPEED_M_S`).  Between two rows of a smoothing spline it is that spline
    (a cubic is its own quintic Hermite interpolant), except on the first and last interval, where it comes
    to rest; its q̇ and q̈ are the derivatives of its q."""
    q, qd, qdd = (np.array(a, dtype=np.float64) for a in spec.rows)
    for i in (0, -1):
        qd[i] = 0.0
        qdd[i] = 0.0
    t = np.asarray(spec.t)
    pp = quintic_hermite(t, q, qd, qdd)
    derivs = (pp, pp.derivative(1), pp.derivative(2))
    t0, t1 = float(t[0]), float(t[-1])

    def evaluate(tau: np.ndarray) -> Triple:
        tt = np.clip(t0 + np.asarray(tau, dtype=np.float64), t0, t1)
        res = [d(tt) for d in derivs]
        ends = (tt <= t0) | (tt >= t1)  # exactly at rest (the Hermite data are 0 there; no rounding)
        res[1][ends] = 0.0
        res[2][ends] = 0.0
        return res[0], res[1], res[2]

    return evaluate


def _approach_pieces(start: np.ndarray | None, first: np.ndarray, a: Approach) -> list[Piece]:
    if start is None:
        return []
    p = _move_piece(start, first, a.move_s, a.peak_speed_m_s)
    return [] if p is None else [p]


def timeline(task: Task) -> list[Piece]:
    """The pieces of ``task`` in order (module docstring).  The ``disc`` kind has none: it is a
    distribution of set-point tasks (:func:`redpar.task.spec.default_task`)."""
    if task.kind == "disc":
        raise InvalidInputError(f"{task.source}: the disc task is a distribution of set-points (tuning's "
                                "default), not one trajectory: it has no reference")
    start = None if task.start is None else np.asarray(task.start, dtype=np.float64)
    pieces: list[Piece | None] = []
    if task.targets is not None:
        pos = start
        for g in task.targets:
            at = np.asarray(g.at, dtype=np.float64)
            if pos is not None:
                pieces.append(_move_piece(pos, at, g.move_s, g.peak_speed_m_s))
            pieces.append(_dwell_piece(at, g.dwell_s))
            pos = at
        if not any(pieces):  # one target, no start, no dwell: a reference of one sample at rest there
            at = np.asarray(task.targets[-1].at, dtype=np.float64)
            pieces.append(Piece("dwell", 0.0, lambda tau: hold(at, len(tau)), at,
                                (float(at[0]), float(at[1]))))
    elif task.path is not None:
        p = task.path
        args = (p.kind, p.centre, p.radius, p.direction_deg, p.clockwise)
        first = path_point(*args, np.zeros(1))[0][0]
        duration = p.repetitions * p.period_s + p.ramp_s

        def run(tau: np.ndarray) -> Triple:
            return path_motion(*args, p.period_s, p.repetitions, p.ramp_s, tau)

        end = run(np.array([duration]))[0][0]
        pieces += _approach_pieces(start, first, p.approach)
        pieces += [Piece("path", duration, run, end), _dwell_piece(end, p.approach.dwell_s)]
    else:
        assert task.csv is not None
        c = task.csv
        run_csv = csv_interpolant(c)
        duration = float(c.t[-1] - c.t[0])
        first = run_csv(np.zeros(1))[0][0]
        end = run_csv(np.array([duration]))[0][0]
        pieces += _approach_pieces(start, first, c.approach)
        pieces += [Piece("csv", duration, run_csv, end), _dwell_piece(end, c.approach.dwell_s)]
    return [p for p in pieces if p is not None]


def task_duration(task: Task) -> float:
    """How long ``task`` lasts [s]: the sum of its pieces' durations."""
    return float(sum(p.duration for p in timeline(task)))


def sample(task: Task, period: float = 1e-3) -> Reference:
    """The reference of ``task`` at ``period`` [s] per sample (module docstring)."""
    if isinstance(period, bool) or not isinstance(period, int | float) or not (
            math.isfinite(period) and 0.0 < period <= 1.0):
        raise InvalidInputError(f"the sample period must be a finite number in (0, 1] s, got {period!r:.40}")
    period = float(period)
    pieces = timeline(task)
    starts = np.concatenate([[0.0], np.cumsum([p.duration for p in pieces])])
    total = float(starts[-1])
    if total > MAX_TASK_DURATION_S:
        raise InvalidInputError(f"{task.source}: the task lasts {total:g} s; at most "
                                f"{MAX_TASK_DURATION_S:g} s")
    n = int(math.ceil(total / period - 1e-9)) + 1
    if n > MAX_SAMPLES:
        raise InvalidInputError(f"{task.source}: {total:g} s at {period:g} s per sample is {n} samples; at "
                                f"most {MAX_SAMPLES}")
    t = np.arange(n, dtype=np.float64) * period
    first = np.searchsorted(t, starts[:-1] - 1e-9 * period, side="left")
    last = np.append(first[1:], n)
    q = np.empty((n, 2))
    qd = np.empty((n, 2))
    qdd = np.empty((n, 2))
    segments: list[Segment] = []
    for piece, s0, a, b in zip(pieces, starts[:-1], first, last, strict=True):
        if b <= a:
            continue
        q[a:b], qd[a:b], qdd[a:b] = piece.evaluate(np.clip(t[a:b] - s0, 0.0, piece.duration))
        segments.append(Segment(piece.kind, int(a), int(b), piece.target_m))
    ro = []
    for arr in (t, q, qd, qdd):
        arr.setflags(write=False)
        ro.append(arr)
    begin = (float(q[0, 0]), float(q[0, 1])) if task.start is None else task.start
    return Reference(ro[0], ro[1], ro[2], ro[3], period, tuple(segments), begin)
