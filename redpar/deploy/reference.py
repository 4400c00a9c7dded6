"""The reference the deploy tick follows: a table made before the first deadline, one row per loop period.

:class:`ReferenceTable` holds the reference q_d(t_k), q̇_d(t_k), q̈_d(t_k) at t_k = k·T, k = 0 … N − 1 (T the
loop's period) as contiguous float64 columns ``x, y`` [m], ``vx, vy`` [m/s], ``ax, ay`` [m/s²] (world frame),
and optionally the gains along it — ``lam1, lam2`` [1/s], ``k1, k2`` [N], ``beta1, beta2`` [s/m] per row, a
gain schedule evaluated along the task before the run (:meth:`ReferenceTable.with_gains_from`), never per
tick.
The reference ends at rest: its last row has q̇_d = q̈_d = 0, and the tick holds that row once the table is
exhausted (tick k uses row min(k, N − 1)).

The table is built from a sampled task directly (:meth:`ReferenceTable.from_samples`: ``q``, ``qd``, ``qdd``
of shape (N, 2), with the sample times ``t`` checked against the period); a set point is the one-row table
at rest (:meth:`ReferenceTable.at_rest`).  :class:`~redpar.deploy.controller.TickController` checks a table
against its artifact (period, region, speed limit) and lays it out once as the tick's rows
(:meth:`ReferenceTable.rows`: one contiguous row of 12 floats per tick), so that advancing the reference is
an index increment.

Values are validated on construction (shapes, finiteness, positive gains, the final rest); a bad table raises
:class:`~redpar.errors.InvalidInputError` naming the column and the first offending row.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InvalidInputError

__all__ = ["GAIN_COLUMNS", "MOTION_COLUMNS", "ROW_COLUMNS", "ReferenceTable"]

#: The reference's motion columns, in the tick's row order.
MOTION_COLUMNS: tuple[str, ...] = ("x", "y", "vx", "vy", "ax", "ay")
#: The optional gain columns (a schedule along the task), in the tick's row order.
GAIN_COLUMNS: tuple[str, ...] = ("lam1", "lam2", "k1", "k2", "beta1", "beta2")
#: The columns of one tick row (:meth:`ReferenceTable.rows`).
ROW_COLUMNS: tuple[str, ...] = MOTION_COLUMNS + GAIN_COLUMNS
#: The last row must be at rest to within these (a differentiated or resampled reference may leave rounding
#: residue): |q̇_d| ≤ 1e-9 m/s and |q̈_d| ≤ 1e-6 m/s², far below one encoder count per run.
REST_SPEED_M_S = 1e-9
REST_ACCEL_M_S2 = 1e-6
#: The sample times of :meth:`ReferenceTable.from_samples` must be k·T to this fraction of T.
TIME_TOLERANCE = 1e-6


def _column(name: str, value: Any, n: int | None) -> np.ndarray:
    """``value`` as a read-only contiguous float64 copy of shape (n,) (n = its own length when None)."""
    try:
        a = np.array(value, dtype=np.float64, copy=True).reshape(-1) if np.ndim(value) <= 1 else None
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"reference column {name!r}: not an array of numbers ({exc})") from exc
    if a is None:
        raise InvalidInputError(f"reference column {name!r}: expected a 1-d array, got shape "
                                f"{np.shape(value)}")
    if n is not None and a.shape[0] != n:
        raise InvalidInputError(f"reference column {name!r}: {a.shape[0]} rows, expected {n}")
    if not np.isfinite(a).all():
        i = int(np.flatnonzero(~np.isfinite(a))[0])
        raise InvalidInputError(f"reference column {name!r}: row {i} is not finite ({float(a[i])!r})")
    a.setflags(write=False)
    return a


def _pairs(name: str, value: Any, n: int) -> np.ndarray:
    """An (n, 2) float array (a per-row pair of per-axis values)."""
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (n, 2):
        raise InvalidInputError(f"reference {name}: expected shape ({n}, 2), got {a.shape}")
    return a


@dataclass(frozen=True, eq=False)
class ReferenceTable:
    """The tick's reference, one row per loop period (module docstring); immutable, validated.

    Attributes:
        period_s: the period T the rows are sampled at [s] (the loop's).
        x, y: q_d [m]; vx, vy: q̇_d [m/s]; ax, ay: q̈_d [m/s²]; each (N,) float64, contiguous, read-only.
        lam1, lam2, k1, k2, beta1, beta2: the gains per row (Λ [1/s], K [N], β [s/m]), all six or none
            (``None``: the controller's own gains, constant or its schedule's along the table).
        path_tolerance_m: the largest tracking error ‖q̂ − q_d‖ [m] the tick accepts at any row (a task's
            ``path_tolerance_m``): beyond it the tick trips (``TRACKING``: zero outputs, the run stops);
            ``None``: no such guard (a set point, which starts far from its target).
        start_tolerance_m: how far [m] the measured pose may be from the first row when the run starts (a
            task's ``goal_tolerance_m``): the loop refuses to start farther away; ``None``: anywhere.
    """

    period_s: float
    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    lam1: np.ndarray | None = None
    lam2: np.ndarray | None = None
    k1: np.ndarray | None = None
    k2: np.ndarray | None = None
    beta1: np.ndarray | None = None
    beta2: np.ndarray | None = None
    path_tolerance_m: float | None = None
    start_tolerance_m: float | None = None

    def __post_init__(self) -> None:
        try:
            period = float(self.period_s)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"reference period_s: expected a number, got {self.period_s!r}") from exc
        if not (math.isfinite(period) and period > 0.0):
            raise InvalidInputError(f"reference period_s must be a finite positive number, got {period!r}")
        object.__setattr__(self, "period_s", period)
        n = None
        for name in MOTION_COLUMNS:
            col = _column(name, getattr(self, name), n)
            n = col.shape[0]
            object.__setattr__(self, name, col)
        if n == 0:
            raise InvalidInputError("reference: no rows (a reference has at least its final rest)")
        given = [name for name in GAIN_COLUMNS if getattr(self, name) is not None]
        if given and len(given) != len(GAIN_COLUMNS):
            missing = [name for name in GAIN_COLUMNS if name not in given]
            raise InvalidInputError(f"reference gains: give all of {list(GAIN_COLUMNS)} or none "
                                    f"(missing {missing})")
        for name in given:
            col = _column(name, getattr(self, name), n)
            if not (col > 0.0).all():
                i = int(np.flatnonzero(~(col > 0.0))[0])
                raise InvalidInputError(f"reference gain {name!r}: row {i} is {float(col[i])!r}, "
                                        "expected > 0")
            object.__setattr__(self, name, col)
        for name in ("path_tolerance_m", "start_tolerance_m"):
            tol = getattr(self, name)
            if tol is not None:
                number = isinstance(tol, int | float) and not isinstance(tol, bool)
                if not (number and math.isfinite(tol) and tol > 0):
                    raise InvalidInputError(f"reference {name} must be a finite positive number [m] or None, "
                                            f"got {tol!r}")
                object.__setattr__(self, name, float(tol))
        last = n - 1
        speed = math.hypot(self.vx[last], self.vy[last])
        accel = math.hypot(self.ax[last], self.ay[last])
        if speed > REST_SPEED_M_S or accel > REST_ACCEL_M_S2:
            raise InvalidInputError(
                f"reference: the last row (row {last}, t = {last * period:g} s) is not at rest "
                f"(|q̇_d| = {speed:.3g} m/s, |q̈_d| = {accel:.3g} m/s²): a reference ends at rest")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_samples(cls, q: Any, qd: Any, qdd: Any, period_s: float, t: Any = None,
                     lam: Any = None, k: Any = None, beta: Any = None) -> ReferenceTable:
        """From a sampled task: ``q`` (N, 2) [m], ``qd`` (N, 2) [m/s], ``qdd`` (N, 2) [m/s²] at t_k = k·T.

        ``t`` (N,) [s], if given, must be those times (to :data:`TIME_TOLERANCE`·T): the table has no time
        column, row k *is* tick k.  ``lam``, ``k``, ``beta`` (each (N, 2), or all ``None``): gains per row."""
        arrs = {}
        for name, v in (("q", q), ("qd", qd), ("qdd", qdd)):
            a = np.asarray(v, dtype=np.float64) if v is not None else None
            if a is None or a.ndim != 2 or a.shape[1] != 2:
                raise InvalidInputError(f"reference {name}: expected shape (N, 2), got "
                                        f"{None if a is None else a.shape}")
            arrs[name] = a
        n = arrs["q"].shape[0]
        for name in ("qd", "qdd"):
            if arrs[name].shape[0] != n:
                raise InvalidInputError(f"reference {name}: {arrs[name].shape[0]} rows, q has {n}")
        if t is not None:
            tt = _column("t", t, n)
            want = np.arange(n) * float(period_s)
            bad = np.flatnonzero(np.abs(tt - want) > TIME_TOLERANCE * float(period_s))
            if bad.size:
                i = int(bad[0])
                raise InvalidInputError(f"reference t: row {i} is {float(tt[i])!r} s, expected "
                                        f"{float(want[i])!r} s (one row per period of {float(period_s):g} s "
                                        "from t = 0)")
        gains: dict[str, Any] = {}
        if not (lam is None and k is None and beta is None):
            if lam is None or k is None or beta is None:
                raise InvalidInputError("reference gains: give lam, k and beta together, or none")
            cols = [_pairs(name, v, n) for name, v in (("lam", lam), ("k", k), ("beta", beta))]
            gains = {name: cols[i // 2][:, i % 2] for i, name in enumerate(GAIN_COLUMNS)}
        q, qd, qdd = arrs["q"], arrs["qd"], arrs["qdd"]
        return cls(period_s, q[:, 0], q[:, 1], qd[:, 0], qd[:, 1], qdd[:, 0], qdd[:, 1], **gains)

    @classmethod
    def from_task(cls, reference: Any, path_tolerance_m: float | None = None,
                  start_tolerance_m: float | None = None) -> ReferenceTable:
        """The table of a task's sampled reference (:func:`redpar.task.sample`: ``t``, ``q``, ``qd``, ``qdd``,
        ``period``), with the task's tolerances (``path_tolerance_m``, and its ``goal_tolerance_m`` as
        ``start_tolerance_m``)."""
        table = cls.from_samples(reference.q, reference.qd, reference.qdd, reference.period, t=reference.t)
        return dataclasses.replace(table, path_tolerance_m=path_tolerance_m,
                                   start_tolerance_m=start_tolerance_m)

    @classmethod
    def at_rest(cls, x: float, y: float, period_s: float) -> ReferenceTable:
        """The set point (x, y) [m]: one row at rest."""
        return cls(period_s, [x], [y], [0.0], [0.0], [0.0], [0.0])

    # ------------------------------------------------------------------ views
    def __len__(self) -> int:
        return int(self.x.shape[0])

    @property
    def has_gains(self) -> bool:
        """Whether the table carries its own gains per row."""
        return self.lam1 is not None

    def times(self) -> np.ndarray:
        """t_k = k·T (N,) [s]."""
        return np.arange(len(self)) * self.period_s

    def with_gains(self, lam: Any, k: Any, beta: Any) -> ReferenceTable:
        """This reference with the gains per row ``lam``, ``k``, ``beta`` (each (N, 2))."""
        n = len(self)
        cols = [_pairs(name, v, n) for name, v in (("lam", lam), ("k", k), ("beta", beta))]
        kw = {name: cols[i // 2][:, i % 2] for i, name in enumerate(GAIN_COLUMNS)}
        return ReferenceTable(self.period_s, *(getattr(self, c) for c in MOTION_COLUMNS), **kw,
                              path_tolerance_m=self.path_tolerance_m,
                              start_tolerance_m=self.start_tolerance_m)

    def with_gains_from(self, source: Any) -> ReferenceTable:
        """This reference with the gains of ``source`` at each row's position, evaluated here once per table
        (the tick only reads them): a gain schedule (anything with ``gains_many(x, y)`` → (N, 3, 2), e.g.
        :meth:`~redpar.deploy.schedule_np.ScheduleTable.gains_many`: every row at once, vectorised) or a
        function ``gains_at(x, y)`` returning ``lam``, ``k``, ``beta`` pairs (called once per row)."""
        many = getattr(source, "gains_many", None)
        if many is not None:
            out = np.asarray(many(self.x, self.y), dtype=np.float64)
        else:
            out = np.empty((len(self), 3, 2))
            for i, (x, y) in enumerate(zip(self.x.tolist(), self.y.tolist(), strict=True)):
                g = source(x, y)
                out[i] = (g.lam, g.k, g.beta)
        return self.with_gains(out[:, 0], out[:, 1], out[:, 2])

    def rows(self, gains: tuple[float, float, float, float, float, float] | None = None) -> np.ndarray:
        """The tick's layout: (N, 12) C-contiguous float64, row k = (x, y, vx, vy, ax, ay, λ1, λ2, K1, K2,
        β1, β2) of tick k (:data:`ROW_COLUMNS`) — one contiguous 96-byte read per tick.  ``gains``: the six
        gains for every row of a table without its own (``TickGains`` order); ignored when it has them."""
        out = np.empty((len(self), len(ROW_COLUMNS)), dtype=np.float64)
        for j, name in enumerate(MOTION_COLUMNS):
            out[:, j] = getattr(self, name)
        if self.has_gains:
            for j, name in enumerate(GAIN_COLUMNS):
                out[:, 6 + j] = getattr(self, name)
        elif gains is None:
            raise InvalidInputError("reference rows: the table has no gains and none were given")
        else:
            out[:, 6:] = np.asarray(gains, dtype=np.float64)
        return out

    def __repr__(self) -> str:
        extent = (f"x [{self.x.min():.4g}, {self.x.max():.4g}] m, "
                  f"y [{self.y.min():.4g}, {self.y.max():.4g}] m")
        tol = "" if self.path_tolerance_m is None else f", path tolerance {self.path_tolerance_m:g} m"
        return (f"ReferenceTable({len(self)} rows at {self.period_s:g} s, {extent}"
                f"{', with gains' if self.has_gains else ''}{tol})")

