"""The task's reference and its check: how long a 60 s task takes to sample at 1 kHz, and to check.

``python -m benchmarks task [-- --duration S --repeats R --out FILE.json]``.  Three tasks of ``--duration``
seconds (default 60) on the paper's robot: a circle (r = 5 cm at 0.5 Hz), set-points (a triangle with 15 cm
sides, 1.2 s moves, 1 s dwells, repeated) and a CSV trajectory (a circle sampled at 100 Hz, its rows
differentiated by the smoothing spline).  For each:

- ``parse``: the task document to a :class:`~redpar.task.Task` (for the CSV: validating the rows and fitting
  the smoothing spline);
- ``sample``: :func:`redpar.task.sample` at 1 ms — the reference the tuner, the envelope, the deploy tick's
  table and the log read (target: ≤ 10 ms for 60 000 rows of a path or set-points);
- ``check``: :func:`redpar.task.check_task` on a given reference, warm (the certified region computed and
  the inverse dynamics compiled once before): the region clearance, the limits and the feed-forward torque at
  every sample.

Medians of R repeats.  Output: a table on stdout and the JSON record in ``--out`` (default
``out/bench_task.json``).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from typing import Any

import numpy as np

from benchmarks import _record

#: Target for ``sample`` of a 60 s path or set-point task at 1 kHz [s].
TARGET_SAMPLE_S = 0.010
CENTRE = (0.205, 0.118)


def tasks(duration: float) -> dict[str, dict[str, Any]]:
    """The three task documents of about ``duration`` seconds (module docstring)."""
    reps = max(1, int(round((duration - 2.0) / 2.0)))
    corners = [[0.280, 0.075], [0.205, 0.205], [0.130, 0.075]]
    n_targets = max(1, int(round(duration / 2.2)))
    targets = [{"at": corners[i % 3], "move_s": 1.2, "dwell_s": 1.0} for i in range(n_targets)]
    t = np.arange(int(duration * 100) + 1) * 0.01
    u = t / t[-1]
    phi = 2 * math.pi * round(duration / 2.0) * u**3 * (10 - 15 * u + 6 * u * u)
    samples = {"t": t.tolist(), "x": (CENTRE[0] + 0.05 * np.cos(phi)).tolist(),
               "y": (CENTRE[1] + 0.05 * np.sin(phi)).tolist()}
    return {
        "circle": {"task": {"path": {"kind": "circle", "centre": list(CENTRE), "radius": 0.05,
                                     "period_s": 2.0, "repetitions": reps}}},
        "targets": {"task": {"start": [0.130, 0.075], "targets": targets}},
        "csv": {"task": {"csv": {"samples": samples}}},
    }


def _median_time(fn: Any, repeats: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks task", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="task length [s] (default %(default)s)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", default="out/bench_task.json", help="JSON record (default %(default)s)")
    args = ap.parse_args(argv)
    if not (math.isfinite(args.duration) and 2.0 <= args.duration <= 3600.0) or args.repeats < 1:
        print("--duration must be in [2, 3600] s and --repeats >= 1", file=sys.stderr)
        return 2

    from redpar import task as T
    from redpar.params import DriveParams, RobotParams

    robot, drive = RobotParams.paper(), DriveParams()
    results: dict[str, Any] = {}
    for name, doc in tasks(args.duration).items():
        parse_s, task = _median_time(lambda doc=doc: T.task_from_dict(doc), args.repeats)
        sample_s, ref = _median_time(lambda task=task: T.sample(task, 1e-3), args.repeats)
        T.check_task(task, robot, drive, reference=ref)  # warm: the region and the compiled inverse dynamics
        check_s, rep = _median_time(
            lambda task=task, ref=ref: T.check_task(task, robot, drive, reference=ref), args.repeats)
        results[name] = {"rows": len(ref), "duration_s": ref.duration_s, "parse_s": parse_s,
                         "sample_s": sample_s, "check_s": check_s, "ok": rep.ok}
        print(f"{name:<8} {len(ref):>8} rows  parse {parse_s * 1e3:8.2f} ms  "
              f"sample {sample_s * 1e3:7.2f} ms  check {check_s * 1e3:8.2f} ms", flush=True)
    met = all(results[k]["sample_s"] <= TARGET_SAMPLE_S * args.duration / 60.0 for k in ("circle", "targets"))
    record = {**_record.stamp("task"), "repeats": args.repeats, "task_duration_s": args.duration,
              "target_sample_s_per_60s": TARGET_SAMPLE_S, "target_met": met, "results": results}
    _record.write(args.out, record)
    print(f"sample target (≤ {TARGET_SAMPLE_S * 1e3:g} ms per 60 s of path or set-points): "
          f"{'met' if met else 'NOT met'}; record {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
