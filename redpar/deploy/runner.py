"""One deploy run end to end: board → loop → log → ``summary.json`` and plots (what ``redpar deploy`` calls).

``summary.json`` keys: ``ticks``, ``overruns``, ``missed_deadlines``, ``lateness_us``, ``compute_us`` and
``cycle_us`` (each ``{p50, p99, p999, max}``), ``final_error_m`` (‖q̂ − q_d‖ of the last estimate),
``safety_events`` (list of ``{kind, tick, t_s, detail}``), ``stop_reason`` (``completed``, ``safety``,
``watchdog``, ``fault``, ``SIGINT``, ``SIGTERM``), ``saturated_ticks``, ``stale_reads``,
``final_output_codes``, ``board``, ``dry_run``, ``duration_s``, ``sample_period_s``, ``artifact_hash``,
``target_m``, ``q_final_m``, ``realtime`` (messages), ``error``; for the simulated board also
``sim_true_final_error_m`` and ``sim_final_torque_nm`` (the torque the plant feels after the stop: zero).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from .._cli_common import write_json
from ..errors import BoardError, SafetyTrip
from .artifact import ControllerArtifact
from .board import Board
from .clock import Clock
from .log import TickLog, read_log
from .loop import LoopConfig, LoopResult, percentiles, run_loop

__all__ = ["deploy", "summarize"]


def summarize(art: ControllerArtifact, board: Board, cfg: LoopConfig, res: LoopResult) -> dict[str, Any]:
    """The summary dictionary of a run (see the module docstring)."""
    xd, yd = art.target
    qx, qy = res.final_q
    summary: dict[str, Any] = {
        "ticks": res.ticks,
        "overruns": res.overruns,
        "missed_deadlines": res.missed,
        "lateness_us": percentiles(res.lateness_us),
        "compute_us": percentiles(res.compute_us),
        "cycle_us": percentiles(res.cycle_us),
        "final_error_m": math.hypot(qx - xd, qy - yd) if math.isfinite(qx + qy) else None,
        "safety_events": res.safety_events,
        "stop_reason": res.stop_reason,
        "saturated_ticks": res.saturated,
        "stale_reads": res.stale_reads,
        "final_output_codes": res.final_codes,
        "board": board.name,
        "dry_run": cfg.dry_run,
        "duration_s": cfg.duration_s,
        "sample_period_s": art.sample_period,
        "artifact_hash": art.content_hash,
        "target_m": [xd, yd],
        "q_final_m": [qx, qy],
        "realtime": res.realtime_messages,
        "error": None if res.error is None else f"{type(res.error).__name__}: {res.error}",
    }
    q_true = getattr(board, "q", None)
    if q_true is not None and hasattr(board, "applied_torque"):
        summary["sim_true_final_error_m"] = math.hypot(q_true[0] - xd, q_true[1] - yd)
        summary["sim_final_torque_nm"] = list(board.applied_torque)  # type: ignore[attr-defined]
    return summary


def deploy(
    art: ControllerArtifact,
    board: Board,
    config: LoopConfig,
    out_dir: str | Path | None = None,
    clock: Clock | None = None,
    plots: bool = True,
    raise_on_stop: bool = False,
) -> dict[str, Any]:
    """Run the loop on ``board``; with ``out_dir`` write ``log.bin``/``log.json``, ``summary.json`` and the
    plots ``timing.png``/``tracking.png``.  Returns the summary.

    With ``raise_on_stop`` (the CLI), after everything is written a safety or watchdog stop raises
    :class:`~redpar.errors.SafetyTrip` and a fault raises :class:`~redpar.errors.BoardError` (the original
    exception when it is a RedparError)."""
    log = None
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        n = int(round((config.duration_s or 60.0) / art.sample_period)) + 16
        log = TickLog(
            out,
            capacity=n,
            meta={
                "sample_period_s": art.sample_period,
                "artifact_hash": art.content_hash,
                "board": board.name,
                "target_m": list(art.target),
                "dry_run": config.dry_run,
            },
        )
    res = run_loop(art, board, config, clock=clock, log=log)
    summary = summarize(art, board, config, res)
    if out_dir is not None:
        out = Path(out_dir)
        write_json(out / "summary.json", summary)
        if plots:
            from .plots import plot_timing, plot_tracking

            data = read_log(out)
            plot_timing(data, out / "timing.png")
            plot_tracking(data, art.target, out / "tracking.png")
    if raise_on_stop:
        if res.stop_reason == "fault":
            err = res.error
            from ..errors import RedparError

            if isinstance(err, RedparError):
                raise err
            raise BoardError(f"the run stopped on a fault: {summary['error']}")
        if res.stop_reason in ("safety", "watchdog"):
            ev = res.safety_events[-1] if res.safety_events else {"kind": res.stop_reason, "detail": ""}
            raise SafetyTrip(
                f"safety stop at tick {ev.get('tick', '?')}: {ev['kind']}: {ev['detail']} "
                f"(outputs zeroed; see summary.json)"
            )
    return summary
