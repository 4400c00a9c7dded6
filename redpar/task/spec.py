"""The task record: what the robot is asked to do, declared once in a TOML file (docs/tasks.md).

A task file holds one ``[task]`` table with exactly one of

- ``[[task.targets]]``: set-points visited in order (``at`` [m], ``dwell_s``, and the move to each either
  ``move_s`` or ``peak_speed_m_s``; minimum-jerk moves, the first from ``start``);
- ``[task.path]``: a periodic path (``kind`` = ``"circle"`` | ``"line"`` | ``"figure8"``, ``centre``,
  ``radius``, ``period_s``, ``repetitions``, …), approached from ``start`` by a minimum-jerk move;
- ``[task.csv]``: a sampled trajectory ``t,x,y`` (optionally ``vx,vy,ax,ay``) in a CSV file beside the task
  file (``file``) or inline (``samples``);

and the start pose, the region the task must stay in (``[task.region]``), the path and goal tolerances and
the limits :func:`redpar.task.check.check_task` holds it to.  :func:`load_task` reads a file,
:func:`task_from_dict` the JSON document :func:`task_to_dict` writes (the form an artifact carries: every
default explicit, a CSV's samples embedded), and :data:`TASK_SCHEMA` is that document's JSON Schema.

Every fault is an :class:`~redpar.errors.InvalidInputError` (CLI exit 3) naming the file, the table and the
key; an unknown key is refused with the nearest valid one (``difflib``).  This module imports neither JAX nor
redpar's parameters: a task file is parsed and checked before the command starts JAX.

Units: SI (m, s, m/s, m/s²), world frame (docs/model.md §1); angles in degrees where the key says ``_deg``.
"""

from __future__ import annotations

import csv
import io
import math
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InvalidInputError, closest_name
from .profiles import PATH_KINDS

if TYPE_CHECKING:  # the parameters import JAX; a task is parsed without it
    from ..params import RobotParams

__all__ = [
    "CSV_COLUMNS",
    "CSV_REST_ACCEL_M_S2",
    "CSV_REST_SPEED_M_S",
    "DEFAULTS",
    "MAX_TASK_DURATION_S",
    "MIN_CSV_ROWS",
    "TASK_FORMAT_VERSION",
    "TASK_KINDS",
    "TASK_SCHEMA",
    "TASK_TABLE_SCHEMA",
    "Approach",
    "CsvSpec",
    "DiscSpec",
    "PathSpec",
    "RegionSpec",
    "Target",
    "Task",
    "default_task",
    "load_task",
    "nearest_key",
    "parse_task",
    "read_csv_samples",
    "task_from_dict",
    "task_to_dict",
]

#: Version of the task document (:func:`task_to_dict`).
TASK_FORMAT_VERSION = 1
#: What a task is made of (``disc`` is internal: :func:`default_task`, never in a task file).
TASK_KINDS = ("targets", "path", "csv", "disc")
#: The longest task [s] (its reference is precomputed: 1 h at 1 kHz is 3.6 million rows).
MAX_TASK_DURATION_S = 3600.0
#: A CSV trajectory needs at least this many rows (the smoothing spline needs five).
MIN_CSV_ROWS = 5
#: The columns a CSV trajectory may have: ``t,x,y`` and optionally all four of ``vx,vy,ax,ay``.
CSV_COLUMNS = ("t", "x", "y", "vx", "vy", "ax", "ay")
#: A CSV trajectory must start and end at rest within these bounds (speed [m/s], acceleration [m/s²]) of its
#: first and last rows (given, or the smoothing spline's); the reference then sets them to exactly zero.
CSV_REST_SPEED_M_S = 0.01
CSV_REST_ACCEL_M_S2 = 0.1
#: The most targets or rows a task may hold.
MAX_TARGETS = 10_000
MAX_CSV_ROWS = 4_000_000

#: Defaults of the optional keys (docs/tasks.md says why each).
DEFAULTS: dict[str, float] = {
    "path_tolerance_m": 0.01,
    "goal_tolerance_m": 0.001,
    "max_speed_m_s": 0.5,
    "max_accel_m_s2": 5.0,
    "torque_fraction": 0.5,
    "move_s": 1.0,
    "target_dwell_s": 1.0,
    "approach_s": 1.0,
    "final_dwell_s": 0.0,
    "csv_cutoff_hz": 20.0,
    "min_sin_alpha": 0.3,
    "min_sigma_min_u": 0.3,
    "repetitions": 1,
    "direction_deg": 0.0,
}


# --------------------------------------------------------------------------- the record


@dataclass(frozen=True)
class Target:
    """One set-point of a ``targets`` task: ``at`` (2,) [m], the move to it (``move_s`` [s] or
    ``peak_speed_m_s`` [m/s]: exactly one is set) and ``dwell_s`` [s] at it (0: no stop)."""

    at: tuple[float, float]
    dwell_s: float
    move_s: float | None = None
    peak_speed_m_s: float | None = None


@dataclass(frozen=True)
class Approach:
    """The minimum-jerk move from ``start`` to a path's or a trajectory's first point: ``move_s`` [s] or
    ``peak_speed_m_s`` [m/s] (exactly one is set), and the final dwell ``dwell_s`` [s] at its end point."""

    move_s: float | None
    peak_speed_m_s: float | None
    dwell_s: float


@dataclass(frozen=True)
class PathSpec:
    """A periodic path (:mod:`redpar.task.profiles`): ``kind``, ``centre`` (2,) [m], ``radius`` [m]
    (circle: radius; line: half-length; figure8: half-length of the long axis), ``period_s``,
    ``repetitions``, ``direction_deg`` (circle: the angle of its first point from the centre; line and
    figure8: the direction of the long axis), ``clockwise`` (circle and figure8), ``ramp_s`` (the speed ramp
    at each end), and the approach and final dwell."""

    kind: str
    centre: tuple[float, float]
    radius: float
    period_s: float
    repetitions: int
    direction_deg: float
    clockwise: bool
    ramp_s: float
    approach: Approach


@dataclass(frozen=True, eq=False)
class CsvSpec:
    """A sampled trajectory: ``t`` (n,) [s] strictly increasing, ``q`` (n, 2) [m], and either both ``qd``
    (n, 2) [m/s] and ``qdd`` (n, 2) [m/s²] or neither (then a smoothing spline whose half-amplitude
    frequency is ``cutoff_hz`` differentiates ``q``, :attr:`rows`).  ``file`` is where the samples came from
    (informational once read).  Arrays are read-only."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray | None
    qdd: np.ndarray | None
    cutoff_hz: float
    approach: Approach
    file: str | None = None

    @cached_property
    def rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, q̇, q̈) (n, 2) each at the rows: as given, or from a cubic smoothing spline per axis: the
        spline's values and first two derivatives (computed once).

        The spline (:func:`scipy.interpolate.make_smoothing_spline`) minimises Σ_i (q_i − f(t_i))² +
        λ ∫ f''(t)² dt.  On rows a mean spacing Δ apart it acts as the low-pass filter
        H(f) = 1/(1 + λΔ(2πf)⁴) (from the Euler–Lagrange equation f − q + λΔ f⁗ = 0), so
        λ = 1/(Δ (2π f_c)⁴) with f_c = ``cutoff_hz`` the frequency it halves: content at f_c/2 keeps 94 % of
        its amplitude, at 2 f_c 6 %."""
        if self.qd is not None and self.qdd is not None:
            return self.q, self.qd, self.qdd
        from scipy.interpolate import make_smoothing_spline

        spacing = float(self.t[-1] - self.t[0]) / (len(self.t) - 1)
        lam = 1.0 / (spacing * (2.0 * math.pi * self.cutoff_hz) ** 4)
        out = np.empty((3, len(self.t), 2))
        for a in range(2):
            spl = make_smoothing_spline(self.t, self.q[:, a], lam=lam)
            for k in range(3):
                out[k, :, a] = spl(self.t, k)
        out.setflags(write=False)
        return out[0], out[1], out[2]


@dataclass(frozen=True)
class DiscSpec:
    """The internal ``disc`` kind: set-point steps to a target drawn uniformly in the disc of ``radius_m``
    about ``centre_m``, from a start ``start_offset_m`` = (min, max) [m] away in a uniform direction — what
    ``redpar tune`` trains on without a task (:func:`default_task`).  :meth:`draw` is the one definition of
    the draw."""

    centre_m: tuple[float, float]
    radius_m: float
    start_offset_m: tuple[float, float]

    def draw(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One (target (2,), start (2,)) [m] from ``rng``: r = radius·√U, φ ~ U(0, 2π) for the target, then
        the offset ~ U(start_offset_m) and its direction ~ U(0, 2π) — four draws, in this order."""
        r = self.radius_m * math.sqrt(rng.uniform())
        phi = rng.uniform(0, 2 * math.pi)
        target = np.asarray(self.centre_m) + r * np.array([math.cos(phi), math.sin(phi)])
        off = rng.uniform(*self.start_offset_m)
        phi0 = rng.uniform(0, 2 * math.pi)
        return target, target + off * np.array([math.cos(phi0), math.sin(phi0)])


@dataclass(frozen=True)
class RegionSpec:
    """Where the task must stay, with ``margin_m`` [m] to spare at every sample.

    ``kind`` ``"certified"``: the certified singularity-free region of the robot at margins
    ``min_sin_alpha`` (ε₁) and ``min_sigma_min_u`` (ε₂) (:func:`redpar.deploy.region.certified_cells`, the
    region the deploy loop guards); ``"box"`` (``lo``, ``hi`` (2,) [m]) or ``"disc"`` (``centre`` (2,),
    ``radius`` [m]): a region declared by the task, required *in addition to* the certified one (it narrows
    it, never widens it)."""

    kind: str = "certified"
    margin_m: float = DEFAULTS["path_tolerance_m"]
    min_sin_alpha: float = DEFAULTS["min_sin_alpha"]
    min_sigma_min_u: float = DEFAULTS["min_sigma_min_u"]
    lo: tuple[float, float] | None = None
    hi: tuple[float, float] | None = None
    centre: tuple[float, float] | None = None
    radius: float | None = None


@dataclass(frozen=True)
class Task:
    """A declared task (module docstring).  Exactly one of ``targets``, ``path``, ``csv``, ``disc`` is set,
    as ``kind`` says.  ``start`` (2,) [m] is where the robot starts (``None``: the reference's first point).
    ``path_tolerance_m``: the largest tracking error a run may have anywhere (leaving it stops the run);
    ``goal_tolerance_m``: the largest error at the end of each stop's dwell (reported).  ``max_speed_m_s``,
    ``max_accel_m_s2`` and ``torque_fraction`` (of the joints' deliverable torque, for the feed-forward
    torque) are the limits of :func:`redpar.task.check.check_task`."""

    kind: str
    region: RegionSpec = field(default_factory=RegionSpec)
    start: tuple[float, float] | None = None
    targets: tuple[Target, ...] | None = None
    path: PathSpec | None = None
    csv: CsvSpec | None = None
    disc: DiscSpec | None = None
    name: str = ""
    path_tolerance_m: float = DEFAULTS["path_tolerance_m"]
    goal_tolerance_m: float = DEFAULTS["goal_tolerance_m"]
    max_speed_m_s: float = DEFAULTS["max_speed_m_s"]
    max_accel_m_s2: float = DEFAULTS["max_accel_m_s2"]
    torque_fraction: float = DEFAULTS["torque_fraction"]
    source: str = "task"

    @property
    def description(self) -> str:
        """One line for people: the kind and its shape."""
        if self.path is not None:
            p = self.path
            return (f"path: {p.kind}, centre ({p.centre[0]:g}, {p.centre[1]:g}) m, radius {p.radius:g} m, "
                    f"period {p.period_s:g} s × {p.repetitions}")
        if self.targets is not None:
            return f"targets: {len(self.targets)} set-points"
        if self.csv is not None:
            return f"csv: {len(self.csv.t)} samples over {self.csv.t[-1] - self.csv.t[0]:g} s"
        assert self.disc is not None
        return f"disc: set-points within {self.disc.radius_m:g} m of ({self.disc.centre_m[0]:g}, " \
               f"{self.disc.centre_m[1]:g}) m"


# --------------------------------------------------------------------------- value checks


def nearest_key(name: str, allowed: Sequence[str]) -> str:
    """`` (did you mean 'x'?)`` for the allowed key closest to ``name`` (:func:`redpar.errors.closest_name`),
    or ``""``."""
    near = closest_name(name, allowed)
    return f" (did you mean {near!r}?)" if near is not None else ""


def _show(value: Any) -> str:
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**30:
        return f"an integer of about {int(value.bit_length() * 0.30103)} digits"
    return f"{value!r:.60}"


class _Where:
    """Where a value sits (``file: [task.path] radius``), for messages."""

    def __init__(self, source: str, table: str) -> None:
        self.source, self.table = source, table

    def sub(self, table: str) -> _Where:
        return _Where(self.source, table)

    def err(self, key: str | None, msg: str) -> InvalidInputError:
        at = f"[{self.table}]" + (f" {key}" if key else "")
        return InvalidInputError(f"{self.source}: {at}: {msg}")

    def table_of(self, value: Any, key: str | None = None) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.err(key, f"expected a table, got {type(value).__name__} {_show(value)}")
        return value

    def keys(self, table: Mapping[str, Any], allowed: Sequence[str], required: Sequence[str] = ()) -> None:
        for k in table:
            if k not in allowed:
                raise self.err(None, f"unknown key {k!r}{nearest_key(k, allowed)}; allowed: "
                                     f"{', '.join(allowed)}")
        for k in required:
            if k not in table:
                raise self.err(k, "missing (required)")

    def number(self, table: Mapping[str, Any], key: str, default: Any = None, *, lo: float | None = None,
               hi: float | None = None, lo_open: bool = False, unit: str = "") -> float:
        value = table.get(key, default)
        if value is None:
            raise self.err(key, "missing (required)")
        return self.value(key, value, lo=lo, hi=hi, lo_open=lo_open, unit=unit)

    def value(self, key: str, value: Any, *, lo: float | None = None, hi: float | None = None,
              lo_open: bool = False, unit: str = "") -> float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if ok:
            try:
                v = float(value)
            except OverflowError:
                ok = False
            else:
                ok = math.isfinite(v) and (lo is None or (v > lo if lo_open else v >= lo)) \
                    and (hi is None or v <= hi)
        if not ok:
            left = "(" if lo_open or lo is None else "["
            rng = f"{left}{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}]"
            raise self.err(key, f"must be a finite number in {rng}{' ' + unit if unit else ''}, got "
                                f"{_show(value)}")
        return v

    def integer(self, table: Mapping[str, Any], key: str, default: int, lo: int, hi: int) -> int:
        value = table.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise self.err(key, f"must be an integer in [{lo}, {hi}], got {_show(value)}")
        return int(value)

    def point(self, table: Mapping[str, Any], key: str, default: Any = None) -> tuple[float, float]:
        value = table.get(key, default)
        if value is None:
            raise self.err(key, "missing (required)")
        if not isinstance(value, list | tuple) or len(value) != 2:
            raise self.err(key, f"expected [x, y] in metres, got {_show(value)}")
        x, y = (self.value(key, v, unit="m") for v in value)
        return (x, y)

    def boolean(self, table: Mapping[str, Any], key: str, default: bool) -> bool:
        value = table.get(key, default)
        if not isinstance(value, bool):
            raise self.err(key, f"must be true or false, got {_show(value)}")
        return value

    def choice(self, table: Mapping[str, Any], key: str, choices: Sequence[str], default: str | None = None
               ) -> str:
        value = table.get(key, default)
        if value is None:
            raise self.err(key, f"missing (required): one of {', '.join(map(repr, choices))}")
        if not isinstance(value, str) or value not in choices:
            hint = nearest_key(value, choices) if isinstance(value, str) else ""
            raise self.err(key, f"must be one of {', '.join(map(repr, choices))}, got {_show(value)}{hint}")
        return value


# --------------------------------------------------------------------------- parsing

_TASK_KEYS = ("version", "name", "start", "region", "targets", "path", "csv", "path_tolerance_m",
              "goal_tolerance_m", "max_speed_m_s", "max_accel_m_s2", "torque_fraction")
_REGION_KEYS = {"certified": ("kind", "margin_m", "min_sin_alpha", "min_sigma_min_u"),
                "box": ("kind", "margin_m", "lo", "hi"),
                "disc": ("kind", "margin_m", "centre", "radius")}
_MOVE_KEYS = ("move_s", "peak_speed_m_s")
_TARGET_KEYS = ("at", "dwell_s", *_MOVE_KEYS)
_APPROACH_KEYS = ("approach_s", "approach_speed_m_s", "dwell_s")
_PATH_KEYS = ("kind", "centre", "radius", "period_s", "repetitions", "direction_deg", "clockwise", "ramp_s",
              *_APPROACH_KEYS)
_CSV_KEYS = ("file", "samples", "cutoff_hz", *_APPROACH_KEYS)
_DISC_KEYS = ("centre", "radius", "start_offset")


def _move(w: _Where, table: Mapping[str, Any], time_key: str, speed_key: str, default_s: float
          ) -> tuple[float | None, float | None]:
    if time_key in table and speed_key in table:
        raise w.err(None, f"give {time_key} or {speed_key}, not both")
    if speed_key in table:
        return None, w.number(table, speed_key, lo=0.0, lo_open=True, unit="m/s")
    return w.number(table, time_key, default_s, lo=0.0, lo_open=True, hi=MAX_TASK_DURATION_S, unit="s"), None


def _approach(w: _Where, table: Mapping[str, Any]) -> Approach:
    move_s, speed = _move(w, table, "approach_s", "approach_speed_m_s", DEFAULTS["approach_s"])
    dwell = w.number(table, "dwell_s", DEFAULTS["final_dwell_s"], lo=0.0, hi=MAX_TASK_DURATION_S, unit="s")
    return Approach(move_s, speed, dwell)


def _targets(w: _Where, value: Any) -> tuple[Target, ...]:
    if not isinstance(value, list | tuple) or not value:
        raise w.err("targets", "expected one or more [[task.targets]] tables")
    if len(value) > MAX_TARGETS:
        raise w.err("targets", f"{len(value)} targets; at most {MAX_TARGETS}")
    out = []
    for i, raw in enumerate(value):
        tw = w.sub(f"task.targets {i + 1}")
        t = tw.table_of(raw)
        tw.keys(t, _TARGET_KEYS, required=("at",))
        move_s, speed = _move(tw, t, "move_s", "peak_speed_m_s", DEFAULTS["move_s"])
        dwell = tw.number(t, "dwell_s", DEFAULTS["target_dwell_s"], lo=0.0, hi=MAX_TASK_DURATION_S, unit="s")
        out.append(Target(tw.point(t, "at"), dwell, move_s, speed))
    return tuple(out)


def _path(w: _Where, value: Any) -> PathSpec:
    t = w.table_of(value)
    kind = w.choice(t, "kind", PATH_KINDS)
    if kind == "line" and "clockwise" in t:
        raise w.err("clockwise", "applies to a circle or a figure8, not to a line (it runs back and forth)")
    w.keys(t, _PATH_KEYS, required=("centre", "radius", "period_s"))
    period = w.number(t, "period_s", lo=0.0, lo_open=True, hi=MAX_TASK_DURATION_S, unit="s")
    reps = w.integer(t, "repetitions", int(DEFAULTS["repetitions"]), 1, 1_000_000)
    ramp = w.number(t, "ramp_s", period, lo=0.0, lo_open=True, unit="s")
    if ramp > reps * period:
        raise w.err("ramp_s", f"{ramp:g} s is longer than the {reps} repetition(s) of {period:g} s: the "
                              f"speed ramps in and out would overlap")
    return PathSpec(kind, w.point(t, "centre"),
                    w.number(t, "radius", lo=0.0, lo_open=True, hi=1.0, unit="m"), period, reps,
                    w.number(t, "direction_deg", DEFAULTS["direction_deg"], lo=-360.0, hi=360.0, unit="deg"),
                    w.boolean(t, "clockwise", False), ramp, _approach(w, t))


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    a.setflags(write=False)
    return a


_Columns = tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]


def _columns_to_csv(w: _Where, columns: Mapping[str, Sequence[Any]], what: str,
                    row: Callable[[int], str]) -> _Columns:
    """Validate named columns (t, x, y[, vx, vy, ax, ay]) of equal length; ``row(i)`` names row i in
    messages."""
    for k in columns:
        if k not in CSV_COLUMNS:
            raise w.err(None, f"{what}: unknown column {k!r}{nearest_key(k, CSV_COLUMNS)}; allowed: "
                              f"{', '.join(CSV_COLUMNS)}")
    for k in ("t", "x", "y"):
        if k not in columns:
            raise w.err(None, f"{what}: column {k!r} is missing (need t, x, y)")
    derivs = [k for k in CSV_COLUMNS[3:] if k in columns]
    if derivs and len(derivs) != 4:
        raise w.err(None, f"{what}: give all of vx, vy, ax, ay or none (got {', '.join(derivs)})")
    names = [k for k in CSV_COLUMNS if k in columns]
    n = len(columns["t"])
    for k in names:
        if len(columns[k]) != n:
            raise w.err(None, f"{what}: column {k!r} has {len(columns[k])} values, column 't' has {n}")
    if n < MIN_CSV_ROWS:
        raise w.err(None, f"{what}: {n} row(s); a trajectory needs at least {MIN_CSV_ROWS}")
    if n > MAX_CSV_ROWS:
        raise w.err(None, f"{what}: {n} rows; at most {MAX_CSV_ROWS}")
    data = np.empty((n, len(names)))
    for j, k in enumerate(names):
        col = columns[k]
        if not all(type(v) is float for v in col):  # a float column (what a CSV file gives) needs no look
            for i, v in enumerate(col):
                if isinstance(v, bool) or not isinstance(v, int | float) or abs(v) > 1e300:
                    raise w.err(None, f"{what}: {row(i)}: {k} = {_show(v)} is not a finite number")
        data[:, j] = col
        if not np.all(np.isfinite(data[:, j])):
            i = int(np.argmin(np.isfinite(data[:, j])))
            raise w.err(None, f"{what}: {row(i)}: {k} = {col[i]!r} is not a finite number")
    t = data[:, 0]
    step = np.diff(t)
    if np.any(step <= 0):
        i = int(np.argmax(step <= 0)) + 1
        raise w.err(None, f"{what}: {row(i)}: t = {float(t[i])!r} s does not increase (the row before has "
                          f"t = {float(t[i - 1])!r} s); t must be strictly increasing")
    if t[-1] - t[0] > MAX_TASK_DURATION_S:
        raise w.err(None, f"{what}: lasts {t[-1] - t[0]:g} s; at most {MAX_TASK_DURATION_S:g} s")
    q = data[:, 1:3]
    if derivs:
        return t, q, data[:, 3:5], data[:, 5:7]
    return t, q, None, None


def read_csv_samples(path: Path, w: _Where | None = None) -> tuple[dict[str, list[float]], list[int]]:
    """The columns of a CSV trajectory file and the file line of each row: a header row naming the columns
    (:data:`CSV_COLUMNS`), then one row of numbers per sample; blank lines and lines starting with ``#``
    are skipped.  Raises :class:`~redpar.errors.InvalidInputError` naming the file and line."""
    w = w or _Where(str(path), "task.csv")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise w.err("file", f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise w.err("file", f"{path}: cannot read: {exc}") from None
    header: list[str] | None = None
    cols: dict[str, list[float]] = {}
    lines: list[int] = []
    for lineno, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
            continue
        cells = [c.strip() for c in row]
        if header is None:
            header = cells
            if len(set(header)) != len(header):
                raise w.err("file", f"{path} line {lineno}: repeated column name in the header {header}")
            for k in header:
                if k not in CSV_COLUMNS:
                    raise w.err("file", f"{path} line {lineno}: unknown column {k!r}"
                                        f"{nearest_key(k, CSV_COLUMNS)} in the header; allowed: "
                                        f"{', '.join(CSV_COLUMNS)} (the first row names the columns)")
            cols = {k: [] for k in header}
            continue
        if len(cells) != len(header):
            raise w.err("file", f"{path} line {lineno}: {len(cells)} values, the header names {len(header)}")
        for k, c in zip(header, cells, strict=True):
            try:
                v = float(c)
            except ValueError:
                raise w.err("file", f"{path} line {lineno}: {k} = {c!r:.40} is not a number") from None
            if not math.isfinite(v):
                raise w.err("file", f"{path} line {lineno}: {k} = {c!r:.40} is not a finite number") from None
            cols[k].append(v)
        lines.append(lineno)
        if len(lines) > MAX_CSV_ROWS:
            raise w.err("file", f"{path}: more than {MAX_CSV_ROWS} rows")
    if header is None:
        raise w.err("file", f"{path}: empty (expected a header row t,x,y and at least {MIN_CSV_ROWS} rows)")
    return cols, lines


def _csv(w: _Where, value: Any, base_dir: Path | None) -> CsvSpec:
    t = w.table_of(value)
    w.keys(t, _CSV_KEYS)
    file = t.get("file")
    if file is not None and not isinstance(file, str):
        raise w.err("file", f"expected a file name, got {_show(file)}")
    cutoff = w.number(t, "cutoff_hz", DEFAULTS["csv_cutoff_hz"], lo=0.0, lo_open=True, hi=1e6, unit="Hz")
    approach = _approach(w, t)
    if "samples" in t:
        cols = w.table_of(t["samples"], "samples")
        for k, v in cols.items():
            if not isinstance(v, list | tuple):
                raise w.err("samples", f"column {k!r} must be an array of numbers, got {_show(v)}")
        tt, q, qd, qdd = _columns_to_csv(w, cols, "samples", lambda i: f"sample {i + 1}")
    elif file is not None:
        path = Path(file)
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        cols, lines = read_csv_samples(path, w)
        tt, q, qd, qdd = _columns_to_csv(w, cols, str(path), lambda i: f"line {lines[i]}")
    else:
        raise w.err(None, "give file = \"trajectory.csv\" (relative to the task file) or samples = "
                          "{t = [...], x = [...], y = [...]}")
    spec = CsvSpec(_frozen(tt), _frozen(q), None if qd is None else _frozen(qd),
                   None if qdd is None else _frozen(qdd), cutoff, approach, file)
    _csv_rest_check(w, spec)
    return spec


def _csv_rest_check(w: _Where, spec: CsvSpec) -> None:
    """Refuse a trajectory whose first or last row is not at rest (:data:`CSV_REST_SPEED_M_S`,
    :data:`CSV_REST_ACCEL_M_S2`), by its given or its smoothed derivatives."""
    _, qd, qdd = spec.rows
    n = len(spec.t)
    for i, which in ((0, "first"), (n - 1, "last")):
        v, a = float(np.hypot(*qd[i])), float(np.hypot(*qdd[i]))
        if v > CSV_REST_SPEED_M_S or a > CSV_REST_ACCEL_M_S2:
            how = "given" if spec.qd is not None else "of the smoothing spline"
            raise w.err(None, f"the trajectory must start and end at rest: its {which} sample (t = "
                              f"{spec.t[i]:g} s) has speed {v:.3g} m/s and acceleration {a:.3g} m/s² "
                              f"({how}); at most {CSV_REST_SPEED_M_S:g} m/s and {CSV_REST_ACCEL_M_S2:g} m/s²")


def _region(w: _Where, value: Any, path_tolerance: float) -> RegionSpec:
    t = w.table_of(value)
    kind = w.choice(t, "kind", tuple(_REGION_KEYS), "certified")
    w.keys(t, _REGION_KEYS[kind])
    margin = w.number(t, "margin_m", path_tolerance, lo=0.0, hi=0.2, unit="m")
    if kind == "certified":
        return RegionSpec(kind, margin,
                          w.number(t, "min_sin_alpha", DEFAULTS["min_sin_alpha"], lo=0.0, lo_open=True,
                                   hi=0.99),
                          w.number(t, "min_sigma_min_u", DEFAULTS["min_sigma_min_u"], lo=0.0, lo_open=True,
                                   hi=1.2))
    if kind == "box":
        lo, hi = w.point(t, "lo"), w.point(t, "hi")
        if not (lo[0] < hi[0] and lo[1] < hi[1]):
            raise w.err("hi", f"the box must have lo < hi on both axes, got lo = {list(lo)}, hi = {list(hi)}")
        return RegionSpec(kind, margin, lo=lo, hi=hi)
    return RegionSpec(kind, margin, centre=w.point(t, "centre"),
                      radius=w.number(t, "radius", lo=0.0, lo_open=True, hi=1.0, unit="m"))


def _disc(w: _Where, value: Any) -> DiscSpec:
    t = w.table_of(value)
    w.keys(t, _DISC_KEYS, required=_DISC_KEYS)
    off = w.point(t, "start_offset")
    if not 0.0 <= off[0] <= off[1]:
        raise w.err("start_offset", f"expected [min, max] with 0 <= min <= max, got {list(off)}")
    return DiscSpec(w.point(t, "centre"), w.number(t, "radius", lo=0.0, lo_open=True, hi=1.0, unit="m"), off)


def parse_task(doc: Mapping[str, Any], source: str = "task", base_dir: Path | None = None, *,
               internal: bool = False) -> Task:
    """The :class:`Task` of a parsed task document: ``{"task": {...}}`` as a task file holds it.

    ``source`` names the document in messages; ``base_dir`` is where a CSV ``file`` is looked for (the task
    file's folder).  ``internal`` also accepts the ``disc`` kind (the document of :func:`default_task`).
    Raises :class:`~redpar.errors.InvalidInputError` (exit 3) naming the table and key at fault."""
    top = _Where(source, "task")
    if not isinstance(doc, Mapping):
        raise InvalidInputError(f"{source}: expected a table [task], got {type(doc).__name__}")
    for k in doc:
        if k != "task":
            raise InvalidInputError(f"{source}: unknown table [{k}]{nearest_key(k, ['task'])}: a task file "
                                    f"holds one table [task] (robot parameters go in --params)")
    if "task" not in doc:
        raise InvalidInputError(f"{source}: no [task] table")
    t = top.table_of(doc["task"])
    allowed = _TASK_KEYS + (("disc",) if internal else ())
    top.keys(t, allowed)
    version = t.get("version", TASK_FORMAT_VERSION)
    if isinstance(version, bool) or version != TASK_FORMAT_VERSION:
        raise top.err("version", f"this redpar reads task version {TASK_FORMAT_VERSION}, got "
                                 f"{_show(version)}")
    kinds = [k for k in ("targets", "path", "csv", "disc") if k in t]
    if len(kinds) != 1:
        what = "none" if not kinds else " and ".join(kinds)
        raise top.err(None, f"give exactly one of [[task.targets]], [task.path], [task.csv] (got {what})")
    kind = kinds[0]
    name = t.get("name", "")
    if not isinstance(name, str) or len(name) > 200:
        raise top.err("name", f"expected a string of at most 200 characters, got {_show(name)}")
    path_tol = top.number(t, "path_tolerance_m", DEFAULTS["path_tolerance_m"], lo=0.0, lo_open=True, hi=0.2,
                          unit="m")
    task = Task(
        kind=kind,
        region=_region(top.sub("task.region"), t.get("region", {}), path_tol),
        start=top.point(t, "start") if "start" in t else None,
        targets=_targets(top, t["targets"]) if kind == "targets" else None,
        path=_path(top.sub("task.path"), t["path"]) if kind == "path" else None,
        csv=_csv(top.sub("task.csv"), t["csv"], base_dir) if kind == "csv" else None,
        disc=_disc(top.sub("task.disc"), t["disc"]) if kind == "disc" else None,
        name=name,
        path_tolerance_m=path_tol,
        goal_tolerance_m=top.number(t, "goal_tolerance_m", DEFAULTS["goal_tolerance_m"], lo=0.0, lo_open=True,
                                    hi=0.2, unit="m"),
        max_speed_m_s=top.number(t, "max_speed_m_s", DEFAULTS["max_speed_m_s"], lo=0.0, lo_open=True,
                                 unit="m/s"),
        max_accel_m_s2=top.number(t, "max_accel_m_s2", DEFAULTS["max_accel_m_s2"], lo=0.0, lo_open=True,
                                  unit="m/s²"),
        torque_fraction=top.number(t, "torque_fraction", DEFAULTS["torque_fraction"], lo=0.0, lo_open=True,
                                   hi=1.0),
        source=source,
    )
    return task


def load_task(path: str | Path) -> Task:
    """Read and validate a task file (TOML, module docstring); a CSV ``file`` is read relative to it."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InvalidInputError(f"{path}: no such task file") from None
    except IsADirectoryError:
        raise InvalidInputError(f"{path}: is a directory, not a task file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidInputError(f"{path}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInputError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise InvalidInputError(f"{path}: not a task file: arrays or tables nested too deeply") from None
    except ValueError as exc:
        raise InvalidInputError(f"{path}: not a usable TOML file: {exc}") from None
    return parse_task(raw, str(path), path.parent)


# --------------------------------------------------------------------------- the document


def _approach_doc(a: Approach) -> dict[str, Any]:
    d: dict[str, Any] = ({"approach_s": a.move_s} if a.move_s is not None
                         else {"approach_speed_m_s": a.peak_speed_m_s})
    d["dwell_s"] = a.dwell_s
    return d


def task_to_dict(task: Task) -> dict[str, Any]:
    """The task as a JSON-able document ``{"task": {...}}``: a task file's table with every default
    explicit and a CSV trajectory's samples embedded (``samples``), so that it depends on no file beside it.
    :func:`task_from_dict` reads it back to a task whose reference is the same bit for bit."""
    t: dict[str, Any] = {"version": TASK_FORMAT_VERSION}
    if task.name:
        t["name"] = task.name
    if task.start is not None:
        t["start"] = list(task.start)
    for key in ("path_tolerance_m", "goal_tolerance_m", "max_speed_m_s", "max_accel_m_s2", "torque_fraction"):
        t[key] = float(getattr(task, key))
    r = task.region
    reg: dict[str, Any] = {"kind": r.kind, "margin_m": r.margin_m}
    if r.kind == "certified":
        reg.update(min_sin_alpha=r.min_sin_alpha, min_sigma_min_u=r.min_sigma_min_u)
    elif r.kind == "box":
        reg.update(lo=list(r.lo or ()), hi=list(r.hi or ()))
    else:
        reg.update(centre=list(r.centre or ()), radius=r.radius)
    t["region"] = reg
    if task.targets is not None:
        t["targets"] = [{"at": list(g.at), "dwell_s": g.dwell_s,
                         **({"move_s": g.move_s} if g.move_s is not None
                            else {"peak_speed_m_s": g.peak_speed_m_s})}
                        for g in task.targets]
    elif task.path is not None:
        p = task.path
        d: dict[str, Any] = {"kind": p.kind, "centre": list(p.centre), "radius": p.radius,
                             "period_s": p.period_s, "repetitions": p.repetitions,
                             "direction_deg": p.direction_deg}
        if p.kind != "line":
            d["clockwise"] = p.clockwise
        d["ramp_s"] = p.ramp_s
        d.update(_approach_doc(p.approach))
        t["path"] = d
    elif task.csv is not None:
        c = task.csv
        cols: dict[str, list[float]] = {"t": c.t.tolist(), "x": c.q[:, 0].tolist(), "y": c.q[:, 1].tolist()}
        if c.qd is not None and c.qdd is not None:
            cols.update(vx=c.qd[:, 0].tolist(), vy=c.qd[:, 1].tolist(), ax=c.qdd[:, 0].tolist(),
                        ay=c.qdd[:, 1].tolist())
        d = {"samples": cols}
        if c.file is not None:
            d["file"] = c.file
        d["cutoff_hz"] = c.cutoff_hz
        d.update(_approach_doc(c.approach))
        t["csv"] = d
    else:
        assert task.disc is not None
        t["disc"] = {"centre": list(task.disc.centre_m), "radius": task.disc.radius_m,
                     "start_offset": list(task.disc.start_offset_m)}
    return {"task": t}


def task_from_dict(doc: Mapping[str, Any], source: str = "task") -> Task:
    """The task of a document written by :func:`task_to_dict` (the internal ``disc`` kind included);
    :class:`~redpar.errors.InvalidInputError` naming the key for anything else."""
    return parse_task(doc, source, None, internal=True)


def default_task(robot: RobotParams, radius_m: float = 0.06,
                 start_offset_m: tuple[float, float] = (0.005, 0.02)) -> Task:
    """What tuning means by "no task": set-point steps to targets drawn uniformly in a disc of
    ``radius_m`` (6 cm) about the base centroid, each from a start ``start_offset_m`` (5–20 mm) away — the
    scenario draw of :func:`redpar.tuning.objective.make_scenarios` (:meth:`DiscSpec.draw`).  The ``disc``
    kind is a distribution of tasks, not one: it has no reference (:func:`redpar.task.sample` refuses it)."""
    centre = np.asarray(robot.base_positions, dtype=np.float64).mean(axis=0)
    return Task(kind="disc", disc=DiscSpec((float(centre[0]), float(centre[1])), float(radius_m),
                                           (float(start_offset_m[0]), float(start_offset_m[1]))),
                name="default: set-points in a disc about the base centroid", source="default_task")


# --------------------------------------------------------------------------- JSON Schema


def _num(**kw: Any) -> dict[str, Any]:
    return {"type": "number", **kw}


_POINT = {"type": "array", "items": _num(), "minItems": 2, "maxItems": 2}
_POS = _num(exclusiveMinimum=0)
_NONNEG = _num(minimum=0)
_COLUMN = {"type": "array", "items": _num(), "minItems": MIN_CSV_ROWS}


def _obj(props: dict[str, Any], required: Sequence[str] = ()) -> dict[str, Any]:
    return {"type": "object", "properties": props, "required": list(required), "additionalProperties": False}


_APPROACH_PROPS = {"approach_s": _POS, "approach_speed_m_s": _POS, "dwell_s": _NONNEG}

#: JSON Schema (draft 2020-12) of the document :func:`task_to_dict` writes (the artifact's ``task``).
TASK_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "redpar task",
    **_obj({"task": {
        **_obj({
            "version": {"const": TASK_FORMAT_VERSION},
            "name": {"type": "string", "maxLength": 200},
            "start": _POINT,
            "path_tolerance_m": _POS, "goal_tolerance_m": _POS, "max_speed_m_s": _POS,
            "max_accel_m_s2": _POS, "torque_fraction": _num(exclusiveMinimum=0, maximum=1),
            "region": {"type": "object", "properties": {
                "kind": {"enum": list(_REGION_KEYS)}, "margin_m": _NONNEG, "min_sin_alpha": _POS,
                "min_sigma_min_u": _POS, "lo": _POINT, "hi": _POINT, "centre": _POINT, "radius": _POS},
                "required": ["kind", "margin_m"], "additionalProperties": False},
            "targets": {"type": "array", "minItems": 1, "items": {
                **_obj({"at": _POINT, "dwell_s": _NONNEG, "move_s": _POS, "peak_speed_m_s": _POS}, ["at"]),
                "not": {"required": ["move_s", "peak_speed_m_s"]}}},
            "path": {**_obj({"kind": {"enum": list(PATH_KINDS)}, "centre": _POINT, "radius": _POS,
                             "period_s": _POS, "repetitions": {"type": "integer", "minimum": 1},
                             "direction_deg": _num(), "clockwise": {"type": "boolean"}, "ramp_s": _POS,
                             **_APPROACH_PROPS}, ["kind", "centre", "radius", "period_s"]),
                     "not": {"required": ["approach_s", "approach_speed_m_s"]}},
            "csv": {**_obj({"file": {"type": "string"}, "cutoff_hz": _POS, **_APPROACH_PROPS,
                            "samples": _obj({k: _COLUMN for k in CSV_COLUMNS}, ["t", "x", "y"])}),
                    "anyOf": [{"required": ["samples"]}, {"required": ["file"]}],
                    "not": {"required": ["approach_s", "approach_speed_m_s"]}},
            "disc": _obj({"centre": _POINT, "radius": _POS,
                          "start_offset": {**_POINT, "items": _NONNEG}}, list(_DISC_KEYS)),
        }),
        "oneOf": [{"required": [k]} for k in ("targets", "path", "csv", "disc")],
    }}, ["task"]),
}
#: The schema of the ``[task]`` table alone (``TASK_SCHEMA["properties"]["task"]``): what an artifact's
#: ``task`` section holds when it stores ``task_to_dict(t)["task"]``.
TASK_TABLE_SCHEMA: dict[str, Any] = TASK_SCHEMA["properties"]["task"]
