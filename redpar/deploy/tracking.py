"""How well a run followed its task: the tracking error along the reference and the error at each stop.

One computation, from the log alone, shared by ``redpar deploy`` (its ``summary.json``) and ``redpar log``
(:mod:`redpar.deploy.logview`): the log's ticks (``t_s``, the estimate ``x, y`` and the reference the
controller followed, ``x_d, y_d, ref_index``) and the task of the artifact in the log's header
(``controller.task``, sampled again at the log's period by :func:`redpar.task.sample`, the reference the run
followed row for row).  NumPy only: no JAX.

The error is the estimate's, e_k = ‖q̂_k − q_d,k‖ [m] (the log's ``x, y`` against ``x_d, y_d``; on the real
robot the estimate is all there is).  Tick k belongs to the segment of the task that holds its reference row
``ref_index`` (the ticks past the task's end hold its last row and belong to its last segment).

:func:`task_tracking` returns

- ``tracking``: ``rms_m`` and ``max_m`` of e over every tick, ``ticks``, the task's ``path_tolerance_m`` and
  ``goal_tolerance_m``, ``within_path_tolerance`` (max_m ≤ the path tolerance), and ``segments``: per
  segment of the task its ``kind`` (``move``, ``dwell``, ``path``, ``csv``), ``start_s`` and ``end_s`` (the
  reference's times of its first and last row), ``target_m`` (a move's end, a dwell's point; null
  otherwise), ``ticks`` and ``rms_m``, ``max_m`` over its ticks (null when the run did not reach it);
- ``stops``: per dwell of the task, its ``target_m``, ``end_s`` (the reference's time at the end of the
  dwell), ``complete`` (whether the run reached the end of the dwell), ``steady_state_error_m`` (e at the
  last tick of the dwell, ``time_s`` that tick's time on the log's clock; null when not complete) and
  ``within_goal_tolerance`` (``steady_state_error_m`` ≤ the goal tolerance; null when not complete).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import InvalidInputError, RedparError

__all__ = ["log_tracking", "reference_of", "task_info", "task_of", "task_tracking"]


def task_of(artifact: Mapping[str, Any] | None) -> Any:
    """The :class:`~redpar.task.Task` of an artifact document's ``controller.task`` (any readable layout),
    or ``None`` (no artifact, no task, or one that does not parse: the log then reads as a set point)."""
    if not isinstance(artifact, Mapping):
        return None
    ctrl = artifact.get("controller")
    doc = ctrl.get("task") if isinstance(ctrl, Mapping) else None
    if not isinstance(doc, Mapping):
        return None
    from ..task import task_from_dict

    try:
        return task_from_dict({"task": dict(doc)}, "controller.task")
    except (RedparError, TypeError, ValueError):
        return None


def task_info(task: Any, reference: Any) -> dict[str, Any]:
    """What a command's JSON says of a task (``summary.json``'s and ``redpar export --json``'s ``task``): its
    ``name``, ``kind``, ``description``, the reference's ``samples`` and ``duration_s`` [s], and the
    ``path_tolerance_m`` and ``goal_tolerance_m`` [m]."""
    return {"name": task.name, "kind": task.kind, "description": task.description, "samples": len(reference),
            "duration_s": float(reference.duration_s), "path_tolerance_m": float(task.path_tolerance_m),
            "goal_tolerance_m": float(task.goal_tolerance_m)}


def reference_of(task: Any, period: float) -> Any:
    """The task's reference at ``period`` [s] (:func:`redpar.task.sample`), or ``None`` when it cannot be
    sampled."""
    from ..task import sample

    try:
        return sample(task, float(period))
    except InvalidInputError:
        return None


def _stats(e: np.ndarray) -> tuple[float | None, float | None]:
    if e.size == 0 or not np.all(np.isfinite(e)):
        return None, None
    return float(math.sqrt(float(np.mean(e * e)))), float(np.max(e))


def task_tracking(t: Any, x: Any, y: Any, xd: Any, yd: Any, ref_index: Any, task: Any,
                  reference: Any) -> dict[str, Any]:
    """``{"tracking": …, "stops": […]}`` (module docstring) of the ticks ``t`` [s], estimate ``x, y`` [m],
    reference ``xd, yd`` [m] and row ``ref_index`` (each (n,)) of a run that followed ``reference`` (the
    task's :class:`~redpar.task.Reference`) of ``task``."""
    t, x, y, xd, yd = (np.asarray(a, dtype=np.float64) for a in (t, x, y, xd, yd))
    rows = np.clip(np.rint(np.asarray(ref_index, dtype=np.float64)), 0, len(reference) - 1).astype(np.int64)
    err = np.hypot(x - xd, y - yd)
    seg_of = reference.segment_ids()[rows] if rows.size else np.zeros(0, dtype=np.int64)
    rt = reference.t
    rms, peak = _stats(err)
    segments = []
    stops = []
    for i, seg in enumerate(reference.segments):
        ticks = np.flatnonzero(seg_of == i)
        s_rms, s_max = _stats(err[ticks])
        target = None if seg.target_m is None else [float(seg.target_m[0]), float(seg.target_m[1])]
        segments.append({"kind": seg.kind, "start_s": float(rt[seg.start_index]),
                         "end_s": float(rt[seg.stop_index - 1]), "target_m": target, "ticks": int(ticks.size),
                         "rms_m": s_rms, "max_m": s_max})
        if seg.kind != "dwell":
            continue
        complete = bool(ticks.size and rows[ticks[-1]] >= seg.stop_index - 1)
        sse = float(err[ticks[-1]]) if complete and math.isfinite(err[ticks[-1]]) else None
        stops.append({"target_m": target, "end_s": float(rt[seg.stop_index - 1]), "complete": complete,
                      "steady_state_error_m": sse, "time_s": float(t[ticks[-1]]) if complete else None,
                      "within_goal_tolerance": None if sse is None else bool(sse <= task.goal_tolerance_m)})
    return {
        "tracking": {"rms_m": rms, "max_m": peak, "ticks": int(err.size),
                     "path_tolerance_m": float(task.path_tolerance_m),
                     "goal_tolerance_m": float(task.goal_tolerance_m),
                     "within_path_tolerance": None if peak is None else bool(peak <= task.path_tolerance_m),
                     "segments": segments},
        "stops": stops,
    }


def log_tracking(data: Mapping[str, Any], artifact: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """:func:`task_tracking` of a log (:func:`redpar.deploy.log.read_log`'s dictionary; its tick records,
    the final ``SHUTDOWN`` one left out) that ran the task of ``artifact`` (its document), or ``None`` when
    the artifact has no task (a set point)."""
    from .safety import SHUTDOWN

    task = task_of(artifact)
    if task is None:
        return None
    period = float(data["meta"].get("sample_period_s") or 1e-3)
    reference = reference_of(task, period)
    if reference is None:
        return None
    m = (np.asarray(data["flags"]).astype(np.int64) & SHUTDOWN) == 0
    cols = [np.asarray(data[c])[m] for c in ("t_s", "x", "y", "x_d", "y_d", "ref_index")]
    return task_tracking(*cols, task, reference)
