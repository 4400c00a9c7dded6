"""A deploy or excite log for a person: its summary, a CSV export, the deploy figures and an animation.

What ``redpar log DIR`` runs (:mod:`redpar.log_cli`).  Everything comes from the log folder alone: the records
(:func:`~redpar.deploy.log.read_log`), the header's artifact (every gain, the robot's geometry; a version-1
log does not carry it: give the artifact file), and ``summary.json`` when the run wrote one.  No JAX: this
module imports NumPy, and matplotlib only to draw.

- :func:`load` — a :class:`RunLog` (the records, the header, the artifact document, the summary if any).
- :func:`summarize` — the one-screen summary as a dictionary (the keys of ``redpar log --json``):

  ``log``, ``version``, ``board``, ``artifact_hash``, ``started_utc``, ``dry_run``, ``sample_period_s``;
  ``records``, ``ticks`` (records but the final ``SHUTDOWN`` one), ``duration_s`` (first deadline → last
  tick); ``overruns`` (ticks flagged ``overrun``), ``missed_deadlines`` (periods skipped on the deadline
  grid); ``lateness_us``, ``compute_us``, ``cycle_us`` (``{p50, p99, p999, max}``); ``flag_ticks`` (ticks
  carrying each flag); ``stop`` (``reason``, from ``summary.json`` or, without one, read off the last
  records; ``flags`` of the last tick; ``shutdown_record``: whether the run reached its stop phase — a
  killed process leaves none; ``detail``, the stopping event's); ``gains`` (Λ, K, β of the artifact, per
  axis; null without it); ``reference`` (``"task"`` when the artifact carries one, else ``"set point"`` or
  ``"path"``: whether the logged reference ``x_d, y_d`` moved); ``task`` (its ``name``, ``kind``,
  ``description``; null without one); ``tracking`` and ``stops``: for a task, the tracking error per segment
  and the steady-state error at each stop — :func:`redpar.deploy.tracking.log_tracking`, the computation
  behind ``summary.json``'s keys of the same names (null and an empty list without a task); ``errors``:
  ``final_m`` (‖q̂ − q_d‖ at the last tick), ``settled_1mm_s`` (the time from which the error stayed under
  1 mm to the last tick; null if it never did) and, for a log without a task, ``stops`` (every stretch of at
  least :data:`STOP_MIN_S` with the reference at rest: its reference, start and end, and the error at its
  end [m]) and ``path`` (``rms_m``, ``max_m`` of ‖q̂ − q_d‖ over the ticks outside the stops, ``ticks``;
  null for a set point) — a task's own segments and stops replace them.  The errors are those of the
  controller's estimate q̂ (the log's ``x``, ``y``).

- :func:`format_summary` — that summary as text; :func:`write_csv` — one row per tick, every column
  named with its unit (:data:`~redpar.deploy.log.UNITS`) plus ``flag_names``; :func:`plot` — the figures
  ``redpar deploy`` draws (:mod:`redpar.deploy.plots`), from the log; :func:`animate` — the mechanism
  moving through the run (GIF, or MP4 where ffmpeg is installed).
"""

from __future__ import annotations

import csv
import json
import math
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidInputError
from .log import COLUMNS, UNITS, read_log
from .safety import (
    FAULT,
    FLAG_NAMES,
    OVERRUN,
    SATURATED,
    SHUTDOWN,
    SIGNAL,
    STALE,
    TRIP_MASK,
    WATCHDOG,
    flag_names,
)
from .tracking import log_tracking, task_of

__all__ = ["ANIMATION_FORMATS", "STOP_MIN_S", "RunLog", "animate", "animation_frames", "format_summary",
           "load", "plot", "robot_of", "summarize", "write_csv"]

#: A stretch of the run with the reference at rest this long or longer is a stop [s].
STOP_MIN_S = 0.1
#: The error under which the end point counts as settled [m].
SETTLED_M = 1e-3
#: The animation's file types: suffix -> matplotlib writer.
ANIMATION_FORMATS = {".gif": "pillow", ".mp4": "ffmpeg"}
#: The animation's default frame rate [1/s], and the most frames it draws (a longer run plays faster).
ANIMATION_FPS = 20
ANIMATION_MAX_FRAMES = 600


@dataclass(frozen=True)
class RunLog:
    """One log folder: ``data`` (:func:`~redpar.deploy.log.read_log`'s dictionary), ``artifact`` (the
    artifact's document: the header's, or the file given; ``None`` for a version-1 log without one) and
    ``summary`` (``summary.json``, ``None`` when the run wrote none or it cannot be read)."""

    dir: Path
    data: dict[str, Any]
    artifact: dict[str, Any] | None
    summary: dict[str, Any] | None

    @property
    def meta(self) -> dict[str, Any]:
        return self.data["meta"]  # type: ignore[no-any-return]

    @property
    def ticks(self) -> np.ndarray:
        """The tick records' mask (every record but the final ``SHUTDOWN`` one)."""
        return (self.data["flags"].astype(np.int64) & SHUTDOWN) == 0

    def column(self, name: str) -> np.ndarray:
        """A column over the tick records."""
        return np.asarray(self.data[name])[self.ticks]

    def target(self) -> tuple[float, float]:
        t = self.meta.get("target_m") or (math.nan, math.nan)
        return float(t[0]), float(t[1])


def load(directory: str | Path, artifact: str | Path | None = None) -> RunLog:
    """Read a log folder (see :class:`RunLog`).  ``artifact``: an artifact file for a log whose header does
    not carry one (version 1).  Raises :class:`~redpar.errors.InvalidInputError` (exit code 3) for a
    missing folder, a missing or unreadable log, or an unreadable artifact file."""
    d = Path(directory)
    if not d.exists():
        raise InvalidInputError(f"{d}: no such folder")
    if not d.is_dir():
        raise InvalidInputError(f"{d}: not a folder (give the run's folder, the one holding log.json)")
    data = read_log(d)
    doc = data["meta"].get("artifact")
    if artifact is not None:
        doc = _read_json(Path(artifact), "artifact")
    if doc is not None and not isinstance(doc, dict):
        raise InvalidInputError(f"{d}/log.json: its 'artifact' is not an artifact document")
    summary = None
    if (d / "summary.json").is_file():
        try:
            summary = _read_json(d / "summary.json", "summary")
        except InvalidInputError:
            summary = None  # a damaged summary: the log alone still tells the run
    return RunLog(d, data, doc, summary if isinstance(summary, dict) else None)


def _read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InvalidInputError(f"{path}: no such {what} file") from None
    except (OSError, ValueError, RecursionError) as exc:
        raise InvalidInputError(f"{path}: unreadable {what} file: {exc}") from None


# ---------------------------------------------------------------------------------------------- summary


def _pct(x: np.ndarray) -> dict[str, float]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"p50": 0.0, "p99": 0.0, "p999": 0.0, "max": 0.0}
    p = np.percentile(x, [50, 99, 99.9])
    return {"p50": float(p[0]), "p99": float(p[1]), "p999": float(p[2]), "max": float(np.max(x))}


def _robot_doc(doc: Mapping[str, Any] | None) -> Any:
    """The robot table of an artifact document: ``rig.robot`` (versions 3 and 4) or ``robot`` (1 and 2)."""
    if not isinstance(doc, Mapping):
        return None
    rig = doc.get("rig")
    return rig.get("robot") if isinstance(rig, Mapping) else doc.get("robot")


def _gains(doc: Mapping[str, Any] | None) -> dict[str, list[float]] | None:
    """Λ, K, β of an artifact document (``controller.gains``), or ``None``."""
    try:
        g = doc["controller"]["gains"]  # type: ignore[index]
        return {k: [float(v) for v in g[k]] for k in ("lam", "k", "beta")}
    except (KeyError, TypeError, ValueError):
        return None


def _stops(t: np.ndarray, xd: np.ndarray, yd: np.ndarray, err: np.ndarray) -> tuple[list[dict[str, float]],
                                                                                   np.ndarray]:
    """The stops — runs of ticks with the same reference lasting at least STOP_MIN_S — each with the error
    at its last tick, and the mask of the ticks in them."""
    in_stop = np.zeros(t.size, dtype=bool)
    if t.size == 0:
        return [], in_stop
    moved = np.flatnonzero((np.diff(xd) != 0.0) | (np.diff(yd) != 0.0)) + 1  # a new reference from here
    bounds = np.concatenate([[0], moved, [t.size]])
    out = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        last = b - 1
        if t[last] - t[a] >= STOP_MIN_S - 1e-9:
            in_stop[a:b] = True
            out.append({"t_start_s": float(t[a]), "t_end_s": float(t[last]), "x_d_m": float(xd[a]),
                        "y_d_m": float(yd[a]), "error_end_m": float(err[last])})
    return out, in_stop


def _stop_from_log(run: RunLog) -> dict[str, Any]:
    flags = run.data["flags"].astype(np.int64)
    shutdown = bool(flags.size and flags[-1] & SHUTDOWN)
    tick_flags = flags[run.ticks]
    last = int(tick_flags[-1]) if tick_flags.size else 0
    if not shutdown:
        reason = "no stop record: the process ended without its stop phase (killed, or the machine stopped)"
    elif last & WATCHDOG:
        reason = "watchdog"
    elif last & TRIP_MASK or last & STALE:
        reason = "safety"
    elif (last | int(flags[-1])) & SIGNAL:
        reason = "signal"
    elif int(flags[-1]) & FAULT:
        reason = "fault"
    else:
        reason = "completed"
    return {"reason": reason, "source": "log", "flags": flag_names(last), "shutdown_record": shutdown,
            "detail": None}


def summarize(run: RunLog) -> dict[str, Any]:
    """The summary of :func:`format_summary` and ``redpar log --json`` (keys: the module docstring)."""
    meta, m = run.meta, run.ticks
    t = run.column("t_s")
    period = float(meta.get("sample_period_s") or 1e-3)
    flags = run.data["flags"].astype(np.int64)
    tick_flags = flags[m]
    dl = run.column("deadline_s")
    k = np.rint(dl[np.isfinite(dl)] / period).astype(np.int64)
    missed = int(np.sum(np.maximum(np.diff(k) - 1, 0))) if k.size > 1 else 0
    x, y, xd, yd = run.column("x"), run.column("y"), run.column("x_d"), run.column("y_d")
    err = np.hypot(x - xd, y - yd)
    task = task_of(run.artifact)
    found = log_tracking(run.data, run.artifact) if task is not None else None
    stops, in_stop = _stops(t, xd, yd, err) if found is None else ([], np.zeros(t.size, dtype=bool))
    varies = bool(t.size > 1 and (np.any(xd != xd[0]) or np.any(yd != yd[0])))
    moving = ~in_stop if varies and found is None else np.zeros(t.size, dtype=bool)  # outside the stops
    stop = _stop_from_log(run)
    if run.summary is not None and isinstance(run.summary.get("stop_reason"), str):
        stop["reason"], stop["source"] = run.summary["stop_reason"], "summary.json"
        events = run.summary.get("safety_events") or []
        if events and isinstance(events[-1], dict):
            stop["detail"] = f"{events[-1].get('kind')}: {events[-1].get('detail')}"
    settled = None
    if err.size and np.all(np.isfinite(err)):
        above = np.flatnonzero(err >= SETTLED_M)
        if above.size == 0:
            settled = float(t[0])
        elif above[-1] + 1 < err.size:
            settled = float(t[above[-1] + 1])
    return {
        "log": str(run.dir),
        "version": meta.get("version"),
        "board": meta.get("board"),
        "artifact_hash": meta.get("artifact_hash"),
        "started_utc": meta.get("started_utc"),
        "dry_run": meta.get("dry_run"),
        "sample_period_s": period,
        "records": int(run.data["n"]),
        "ticks": int(np.sum(m)),
        "duration_s": float(t[-1]) if t.size else 0.0,
        "overruns": int(np.sum((tick_flags & OVERRUN) != 0)),
        "missed_deadlines": missed,
        "lateness_us": _pct(run.column("lateness_us")),
        "compute_us": _pct(run.column("compute_us")),
        "cycle_us": _pct(run.column("cycle_us")),
        "flag_ticks": {name: int(np.sum((tick_flags & bit) != 0)) for bit, name in FLAG_NAMES.items()
                       if bit != SHUTDOWN and np.any(tick_flags & bit)},
        "saturated_ticks": int(np.sum((tick_flags & SATURATED) != 0)),
        "stale_reads": int(np.sum((tick_flags & STALE) != 0)),
        "stop": stop,
        "gains": _gains(run.artifact),
        "target_m": list(run.target()),
        "reference": "task" if found is not None else "path" if varies else "set point",
        "task": None if task is None else {"name": task.name, "kind": task.kind,
                                           "description": task.description},
        "tracking": None if found is None else found["tracking"],
        "stops": [] if found is None else found["stops"],
        "errors": {
            "final_m": float(err[-1]) if err.size else None,
            "stops": stops,
            "path": ({"rms_m": float(np.sqrt(np.mean(err[moving] ** 2))), "max_m": float(np.max(err[moving])),
                      "ticks": int(np.sum(moving))} if np.any(moving) else None),
            "settled_1mm_s": settled,
        },
    }


def _us(p: Mapping[str, float]) -> str:
    return f"p50 {p['p50']:8.1f}  p99 {p['p99']:8.1f}  p99.9 {p['p999']:8.1f}  max {p['max']:9.1f} µs"


def _mm(v: float | None) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v * 1e3:.3f} mm"


def format_summary(s: Mapping[str, Any]) -> str:
    """The summary as one screen of text."""
    lines = [
        f"{s['log']}: {s['board']} log v{s['version']}, started {s['started_utc']}"
        + (" — DRY RUN" if s.get("dry_run") else ""),
        f"  artifact {str(s['artifact_hash'])[:16]}…"
        + ("" if s["gains"] is None else
           f"  Λ {s['gains']['lam']}  K {s['gains']['k']}  β {s['gains']['beta']}"),
        f"  {s['ticks']} ticks over {s['duration_s']:.3f} s at {1.0 / s['sample_period_s']:g} Hz; overruns "
        f"{s['overruns']} (missed deadlines {s['missed_deadlines']})",
    ]
    for key, label in (("lateness_us", "lateness"), ("compute_us", "compute"), ("cycle_us", "cycle")):
        lines.append(f"  {label:<9}{_us(s[key])}")
    stop = s["stop"]
    lines.append(f"  stop: {stop['reason']}" + (f" ({stop['source']})" if stop["source"] != "log" else "")
                 + (f" — {stop['detail']}" if stop.get("detail") else "")
                 + ("" if stop["shutdown_record"] else "  [no SHUTDOWN record]"))
    if s["flag_ticks"]:
        lines.append("  flags: " + ", ".join(f"{k} {v}" for k, v in s["flag_ticks"].items()))
    e = s["errors"]
    target = s["target_m"]
    lines.append(f"  reference: {s['reference']}" + (f" at ({target[0]:g}, {target[1]:g}) m"
                                                     if s["reference"] == "set point" else "")
                 + (f" — {s['task']['description']}" if s.get("task") else ""))
    lines.append(f"  error at the end {_mm(e['final_m'])}; settled under 1 mm from "
                 + ("never" if e["settled_1mm_s"] is None else f"t = {e['settled_1mm_s']:.3f} s"))
    if e["path"] is not None:
        lines.append(f"  along the path ({e['path']['ticks']} ticks): rms {_mm(e['path']['rms_m'])}, max "
                     f"{_mm(e['path']['max_m'])}")
    tr = s.get("tracking")
    if tr:
        lines.append(f"  tracking over {tr['ticks']} ticks: rms {_mm(tr['rms_m'])}, max {_mm(tr['max_m'])} "
                     f"(path tolerance {_mm(tr['path_tolerance_m'])}: "
                     f"{'within' if tr['within_path_tolerance'] else 'EXCEEDED'})")
        for seg in tr["segments"][:12]:
            lines.append(f"    {seg['kind']:<5} t {seg['start_s']:6.2f}–{seg['end_s']:6.2f} s: rms "
                         f"{_mm(seg['rms_m'])}, max {_mm(seg['max_m'])}")
        if len(tr["segments"]) > 12:
            lines.append(f"    … {len(tr['segments']) - 12} more segments (--json lists them all)")
        for st in s["stops"][:8]:
            tgt = st["target_m"]
            ok = {True: "within", False: "OUTSIDE", None: "not reached"}[st["within_goal_tolerance"]]
            lines.append(f"  stop at ({tgt[0]:.4f}, {tgt[1]:.4f}) m, end of its dwell t {st['end_s']:.2f} s: "
                         f"steady-state error {_mm(st['steady_state_error_m'])} ({ok} the goal tolerance "
                         f"{_mm(tr['goal_tolerance_m'])})")
    stops = e["stops"]
    for st in stops[:8]:
        lines.append(f"  stop at ({st['x_d_m']:.4f}, {st['y_d_m']:.4f}) m, t {st['t_start_s']:.2f}–"
                     f"{st['t_end_s']:.2f} s: error at its end {_mm(st['error_end_m'])}")
    if len(stops) > 8:
        lines.append(f"  … {len(stops) - 8} more stops (--json lists them all)")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- exports


def write_csv(run: RunLog, path: str | Path) -> Path:
    """One row per tick: every column of the log as ``name [unit]`` (counts, codes, indices and flags as
    integers), then ``flag_names`` (the flags' names joined by ``|``)."""
    path = Path(path)
    m = run.ticks
    cols = [c for c in run.data if c in UNITS]
    cols.sort(key=lambda c: COLUMNS.index(c) if c in COLUMNS else len(COLUMNS))
    ints = {"seq", "count1", "count2", "count3", "code1", "code2", "code3", "flags", "ref_index"}
    arrays = [np.asarray(run.data[c])[m] for c in cols]
    flag_col = run.data["flags"][m].astype(np.int64)
    names = {int(f): "|".join(flag_names(int(f))) for f in np.unique(flag_col)}
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow([f"{c} [{UNITS[c]}]" if UNITS[c] else c for c in cols] + ["flag_names"])
        fmt = [(lambda v: str(int(v))) if c in ints else (lambda v: f"{v:.10g}") for c in cols]
        for i in range(int(np.sum(m))):
            w.writerow([fn(a[i]) for fn, a in zip(fmt, arrays, strict=True)] + [names[int(flag_col[i])]])
    return path


def plot(run: RunLog, folder: str | Path) -> list[Path]:
    """The figures ``redpar deploy`` draws (``timing.png``, ``tracking.png``), from the log, into
    ``folder`` (created)."""
    from .plots import plot_timing, plot_tracking

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    robot = robot_of(run) if run.artifact is not None else None  # the mechanism at the run's end
    return [plot_timing(run.data, folder / "timing.png"),
            plot_tracking(run.data, run.target(), folder / "tracking.png", robot=robot,
                          tracking=log_tracking(run.data, run.artifact))]


# ---------------------------------------------------------------------------------------------- animation


def robot_of(run: RunLog) -> Any:
    """The artifact's robot (:class:`~redpar.params.RobotParams`; imports JAX), or raise
    :class:`~redpar.errors.InvalidInputError` for a log without its artifact (version 1: give
    ``--artifact``)."""
    from ..errors import RedparError
    from ..params import RobotParams

    try:
        doc = _robot_doc(run.artifact)
        if doc is None:
            raise KeyError("robot")
        return RobotParams.from_dict(doc)
    except (KeyError, TypeError, AttributeError):
        raise InvalidInputError(
            f"{run.dir}: the log does not carry the robot's geometry (a version-1 log has no artifact in its "
            f"header): give the artifact it ran, --artifact controller.json"
        ) from None
    except (RedparError, ValueError) as exc:
        raise InvalidInputError(f"{run.dir}: the artifact's robot is not usable: {exc}") from None


def animation_frames(t: np.ndarray, fps: int, max_frames: int = ANIMATION_MAX_FRAMES) -> tuple[np.ndarray,
                                                                                                 float]:
    """Indices of the ticks drawn (one per 1/fps s of the run; a run longer than ``max_frames`` frames
    plays faster) and the playback speed (run seconds per second of animation)."""
    if t.size == 0:
        return np.zeros(0, dtype=np.int64), 1.0
    span = float(t[-1] - t[0])
    speed = max(1.0, span * fps / max_frames) if max_frames > 0 else 1.0
    times = t[0] + np.arange(0.0, span + 1e-12, speed / fps)
    idx = np.unique(np.clip(np.searchsorted(t, times), 0, t.size - 1))
    if idx[-1] != t.size - 1:
        idx = np.append(idx, t.size - 1)  # the last tick always shown
    return idx, speed


def animate(run: RunLog, path: str | Path, fps: int = ANIMATION_FPS) -> Path:
    """The mechanism through the run — the bases, the three arms (measured joint angles θ_i, the estimated
    end point), the end point's trail and the reference (or target) — as a GIF (``.gif``, matplotlib's
    PillowWriter) or an MP4 (``.mp4``, FFMpegWriter, where ffmpeg is installed), one frame per 1/fps s of
    the run (faster for a run of more than :data:`ANIMATION_MAX_FRAMES` frames: the title says at what
    speed)."""
    path = Path(path)
    kind = ANIMATION_FORMATS.get(path.suffix.lower())
    if kind is None:
        raise InvalidInputError(f"--animate {path}: the file must end in {' or '.join(ANIMATION_FORMATS)}")
    if kind == "ffmpeg" and shutil.which("ffmpeg") is None:
        raise InvalidInputError(f"--animate {path}: MP4 needs ffmpeg, which is not installed; write a .gif")
    if not (isinstance(fps, int) and 1 <= fps <= 60):
        raise InvalidInputError(f"--fps must be an integer in 1..60, got {fps!r}")
    t = run.column("t_s")
    if t.size == 0:
        raise InvalidInputError(f"{run.dir}: the log has no tick to animate")
    robot = robot_of(run)
    idx, speed = animation_frames(t, fps)
    th = np.stack([run.column(f"theta{i}") for i in (1, 2, 3)], axis=1)[idx]
    cx, cy = run.column("x")[idx], run.column("y")[idx]
    xd, yd = run.column("x_d")[idx], run.column("y_d")[idx]
    flags = run.column("flags").astype(np.int64)[idx]

    from matplotlib import animation

    from .._plotting import draw_mechanism, legend_outside, mechanism_path, mechanism_points, subplots

    # the mechanism of every frame: bases, elbows from the measured joint angles, the estimated end point
    frames = [mechanism_path(mechanism_points(robot, (cx[j], cy[j]), th[j])) for j in range(len(idx))]
    fig, ax = subplots(figsize=(8.0, 5.6))
    xs = np.concatenate([np.concatenate([f[0] for f in frames]), xd])
    ys = np.concatenate([np.concatenate([f[1] for f in frames]), yd])
    ax.set_xlim(np.nanmin(xs) - 0.03, np.nanmax(xs) + 0.03)
    ax.set_ylim(np.nanmin(ys) - 0.03, np.nanmax(ys) + 0.03)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    mech = draw_mechanism(ax, robot, (cx[0], cy[0]), theta=th[0], label="mechanism (measured θ)")
    trail, = ax.plot([], [], "-", color="C2", lw=0.9, label="end-point path")
    end, = ax.plot([], [], "o", color="C3", ms=6, zorder=6, label="end point (estimate)")
    path_ref = bool(np.any(np.diff(run.column("x_d")) != 0) or np.any(np.diff(run.column("y_d")) != 0))
    ref, = ax.plot([], [], "*", color="k", mfc="none", ms=14, zorder=5,
                   label="reference" if path_ref else "target")
    legend_outside(ax, "right")
    title = ax.set_title("")

    def draw(j: int) -> list[Any]:
        mech.set_data(*frames[j])
        trail.set_data(cx[: j + 1], cy[: j + 1])
        end.set_data([cx[j]], [cy[j]])
        ref.set_data([xd[j]], [yd[j]])
        names = [n for n in flag_names(int(flags[j])) if n not in ("saturated", "overrun")]
        title.set_text(f"the mechanism through the run: t = {t[idx[j]]:.2f} s"
                       + (f" (×{speed:.3g})" if speed > 1.0 else "")
                       + (f"  [{', '.join(names)}]" if names else ""))
        return [mech, trail, end, ref, title]

    anim = animation.FuncAnimation(fig, draw, frames=len(idx), blit=False)
    writer = animation.PillowWriter(fps=fps) if kind == "pillow" else animation.FFMpegWriter(fps=fps)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(str(path), writer=writer)
    return path
