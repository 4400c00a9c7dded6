"""One deploy run end to end: run lock → board → loop → log → ``summary.json`` and plots (what ``redpar
deploy`` calls).

The output folder is locked for the run (:class:`~redpar.deploy.runlock.RunLock`: a second run into it is
refused with exit code 3) before any file is written there; an earlier run's files are moved aside into
``previous-<UTC stamp>/`` when the run starts (just before its log is created).  A run
that fails before its first tick (its board does not configure, activate or warm up) leaves the folder as it
found it — its own files removed, the earlier run's moved back, the lock's own file removed — and raises.

``summary.json`` keys: ``ticks``, ``overruns``, ``missed_deadlines``, ``lateness_us``, ``compute_us`` and
``cycle_us`` (each ``{p50, p99, p999, max}``), ``final_error_m`` (‖q̂ − q_d‖ of the last estimate against
the last tick's reference), ``reference_final_m`` (that reference),
``safety_events`` (list of ``{kind, tick, t_s, detail}``), ``stop_reason`` (``completed``, ``safety``,
``watchdog``, ``simulator_overrun``, ``fault``, ``SIGINT``, ``SIGTERM``), ``fault_source`` (``board``,
``controller``, ``internal`` or null), ``saturated_ticks``, ``stale_reads``, ``final_output_codes``,
``board``, ``dry_run``, ``duration_s``, ``wall_s`` (measured, first deadline → last tick), ``startup_s``,
``realtime_apply_s``, ``watchdog_zeroed_at_s`` (when the watchdog's zero write had returned, relative to
the first deadline), ``watchdog_stall_age_s``, ``watchdog_zero_after_beat_s`` (last heartbeat → zero
written; these three null unless the watchdog fired), ``sample_period_s``, ``artifact_hash``,
``target_m``, ``q_final_m``, ``realtime`` (messages), ``error``, ``thread_failure`` (null, or the loop's
thread that failed — ``redpar-watchdog``, ``redpar-log-flush`` — and its error: the run stopped on it),
``previous_run_moved_to`` (null, or where an earlier run's files went); for the simulated board also
``sim_true_final_error_m``, ``sim_final_torque_nm`` (the torque the plant feels after the stop: zero) and
``sim_plant`` (``plant``: ``numpy`` or ``jax``, ``reads``, ``read_us_mean``, ``read_us_max``: the board's
reads, plant integration included; ``plant_s_total``).

A run of an artifact with a task also has ``task`` (``name``, ``kind``, ``description``, ``samples``,
``duration_s`` of its reference, ``path_tolerance_m``, ``goal_tolerance_m``; null for a set point),
``tracking`` and ``stops`` (:mod:`redpar.deploy.tracking`, computed from the run's log as ``redpar log``
computes them: the tracking error along the task, per segment, and the steady-state error at each stop;
null and an empty list for a set point or a run without a log).
"""

from __future__ import annotations

import contextlib
import math
from pathlib import Path
from typing import Any

from .._cli_common import write_json
from ..errors import BoardError, RedparError, SafetyTrip
from .artifact import ControllerArtifact
from .board import Board
from .clock import Clock
from .controller import LoopController
from .log import TickLog, read_log
from .loop import LoopConfig, LoopResult, percentiles, run_loop
from .runlock import RUN_FILES, RunLock
from .tracking import log_tracking, task_info

#: Log records preallocated at most (the log grows by this many when a longer run fills it): 2 minutes at
#: 1 kHz, 29 MB — under ``mlockall(MCL_FUTURE)`` the whole mapping is resident.
LOG_SEGMENT_MAX = 120_000

__all__ = ["deploy", "summarize"]


def summarize(art: ControllerArtifact, board: Board, cfg: LoopConfig, res: LoopResult) -> dict[str, Any]:
    """The summary dictionary of a run (see the module docstring)."""
    xd, yd = art.target
    rx, ry = res.final_reference if math.isfinite(sum(res.final_reference)) else (xd, yd)
    qx, qy = res.final_q
    task = getattr(art, "task", None)
    ref = None if task is None else art.reference()
    summary: dict[str, Any] = {
        "ticks": res.ticks,
        "overruns": res.overruns,
        "missed_deadlines": res.missed,
        "lateness_us": percentiles(res.lateness_us),
        "compute_us": percentiles(res.compute_us),
        "cycle_us": percentiles(res.cycle_us),
        "final_error_m": math.hypot(qx - rx, qy - ry) if math.isfinite(qx + qy) else None,
        "reference_final_m": [rx, ry],
        "safety_events": res.safety_events,
        "stop_reason": res.stop_reason,
        "fault_source": res.fault_source,
        "saturated_ticks": res.saturated,
        "stale_reads": res.stale_reads,
        "final_output_codes": res.final_codes,
        "board": board.name,
        "dry_run": cfg.dry_run,
        "duration_s": cfg.duration_s,
        "wall_s": res.wall_s,
        "startup_s": res.startup_s,
        "realtime_apply_s": res.realtime_apply_s,
        "watchdog_zeroed_at_s": res.watchdog_zeroed_at_s,
        "watchdog_stall_age_s": res.watchdog_stall_age_s,
        "watchdog_zero_after_beat_s": res.watchdog_zero_after_beat_s,
        "sample_period_s": art.sample_period,
        "artifact_hash": art.content_hash,
        "allowed_unsafe": list(getattr(art, "allowed_unsafe", ())),
        "target_m": [xd, yd],
        "q_final_m": [qx, qy],
        "realtime": res.realtime_messages,
        "error": None if res.error is None else f"{type(res.error).__name__}: {res.error}",
        "thread_failure": res.thread_failure,
        "task": None if task is None or ref is None else task_info(task, ref),
        "tracking": None,
        "stops": [],
    }
    q_true = getattr(board, "q", None)
    if q_true is not None and hasattr(board, "applied_torque"):
        summary["sim_true_final_error_m"] = math.hypot(q_true[0] - rx, q_true[1] - ry)
        summary["sim_final_torque_nm"] = list(board.applied_torque)  # type: ignore[attr-defined]
    if getattr(board, "simulated", False) and hasattr(board, "reads"):
        reads = max(int(board.reads), 1)  # type: ignore[attr-defined]
        summary["sim_plant"] = {
            "plant": getattr(board, "plant_kind", None),
            "reads": int(board.reads),  # type: ignore[attr-defined]
            "read_us_mean": 1e6 * float(board.read_s_total) / reads,  # type: ignore[attr-defined]
            "read_us_max": 1e6 * float(board.max_read_s),  # type: ignore[attr-defined]
            "plant_s_total": float(board.plant_s_total),  # type: ignore[attr-defined]
        }
    return summary


def deploy(
    art: ControllerArtifact,
    board: Board,
    config: LoopConfig,
    out_dir: str | Path | None = None,
    clock: Clock | None = None,
    plots: bool = True,
    raise_on_stop: bool = False,
    lock: RunLock | None = None,
    controller: LoopController | None = None,
) -> dict[str, Any]:
    """Run the loop on ``board``; with ``out_dir`` write ``log.bin``/``log.json``, ``summary.json`` and the
    plots ``timing.png``/``tracking.png``.  Returns the summary.

    ``lock``: the folder's :class:`~redpar.deploy.runlock.RunLock` when the caller already holds it (the
    CLI takes it before configuring the board); otherwise it is taken here and released at the end.
    ``controller``: the per-tick controller (default: the artifact's SMC), e.g. the excitation's tracker.

    A run that does not reach its first tick (:func:`not_started`: configure, activate or the warm-up
    raised) writes nothing and raises, with ``out_dir`` as it was before the call: the error itself when it
    is a RedparError, a :class:`~redpar.errors.BoardError` for another board failure, else the original
    exception.

    With ``raise_on_stop``, after everything is written a safety, watchdog or simulator stop raises
    :class:`~redpar.errors.SafetyTrip` and a fault raises :class:`~redpar.errors.BoardError` (the original
    exception when it is a RedparError)."""
    if out_dir is None:
        res = run_loop(art, board, config, clock=clock, controller=controller)
        return _finish(art, board, config, res=res, out=None, plots=False, raise_on_stop=raise_on_stop,
                       moved=None)
    out = Path(out_dir)
    own = lock is None
    held = RunLock(out).acquire() if lock is None else lock.acquire()
    try:
        moved = held.begin()  # the run starts: an earlier run's files go aside now, not before
        try:
            log = TickLog(out, capacity=min(int(round((config.duration_s or 60.0) / art.sample_period)) + 16,
                                            LOG_SEGMENT_MAX), meta=log_meta(art, board, config))
        except BaseException:
            held.restore()
            raise
        res = run_loop(art, board, config, clock=clock, log=log, controller=controller)
        if not_started(res):
            _undo_run(out, held)
            raise _start_error(res)
        return _finish(art, board, config, res, out, plots, raise_on_stop, moved)
    finally:
        if own:
            held.release()


def log_meta(art: ControllerArtifact, board: Board, config: LoopConfig) -> dict[str, Any]:
    """The log header's run fields (:mod:`redpar.deploy.log`): period, the artifact (its hash and its whole
    document: every gain, the robot, the limits — what ``redpar log`` and notebook 04 read), the board, the
    target, dry run."""
    return {
        "sample_period_s": art.sample_period,
        "artifact_hash": art.content_hash,
        "board": board.name,
        "target_m": list(art.target),
        "dry_run": config.dry_run,
        "artifact": getattr(art, "doc", None),  # last: the long one
    }


def not_started(res: LoopResult) -> bool:
    """A run that failed before its first tick (configure, activate or the warm-up raised): it leaves the
    output folder as it found it."""
    return res.ticks == 0 and res.stop_reason == "fault"


def _undo_run(out: Path, lock: RunLock) -> None:
    """A run that did not start (:func:`not_started`): its files removed, the earlier run's moved back, and
    the lock given up as :meth:`~redpar.deploy.runlock.RunLock.discard` does (what the lock created
    removed), so that the folder is as the run found it."""
    for name in RUN_FILES:
        with contextlib.suppress(OSError):
            (out / name).unlink(missing_ok=True)
    lock.discard()


def _start_error(res: LoopResult) -> BaseException:
    """The exception a run that did not start raises: its own when it is a RedparError, a
    :class:`~redpar.errors.BoardError` for another board failure, else the original (an internal error)."""
    err = res.error
    if isinstance(err, RedparError):
        return err
    what = f"{type(err).__name__}: {err}"
    if res.fault_source == "board":
        return BoardError(f"the board failed before the first tick: {what}")
    return err if err is not None else BoardError("the run failed before the first tick")


def _finish(
    art: ControllerArtifact,
    board: Board,
    config: LoopConfig,
    res: LoopResult,
    out: Path | None,
    plots: bool,
    raise_on_stop: bool,
    moved: Path | None,
) -> dict[str, Any]:
    """The summary (written with the plots into ``out``), then the exception of ``raise_on_stop``."""
    summary = summarize(art, board, config, res)
    summary["previous_run_moved_to"] = None if moved is None else str(moved)
    if out is not None:
        data = read_log(out)
        found = log_tracking(data, art.doc)  # the computation `redpar log` makes of the same log
        if found is not None:
            summary.update(found)
        write_json(out / "summary.json", summary)
        if plots:
            from .plots import plot_timing, plot_tracking

            plot_timing(data, out / "timing.png")
            plot_tracking(data, art.target, out / "tracking.png", robot=art.robot, tracking=found)
    if raise_on_stop:
        if res.stop_reason == "simulator_overrun":
            ev = res.safety_events[-1]
            raise BoardError(f"the simulated board could not keep up at tick {ev.get('tick', '?')}: "
                             f"{ev['kind']}: {ev['detail']} (outputs zeroed; see summary.json)")
        if res.stop_reason == "fault":
            err = res.error
            if isinstance(err, RedparError):
                raise err
            raise BoardError(f"the run stopped on a fault: {summary['error']}")
        if res.stop_reason in ("safety", "watchdog"):
            ev = res.safety_events[-1]  # the loop records the event before it stops for it
            raise SafetyTrip(
                f"safety stop at tick {ev.get('tick', '?')}: {ev['kind']}: {ev['detail']} "
                f"(outputs zeroed; see summary.json)"
            )
    return summary
