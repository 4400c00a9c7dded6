"""Soak benchmark: a long 1 kHz deploy run on the simulated board, through the real deploy path.

The path is the one ``redpar deploy --board sim`` takes: an artifact built and saved by the export code and
read back by :func:`redpar.deploy.load_artifact` (schema, hash, safe envelope, hardware profile) →
:class:`~redpar.deploy.SimBoard` (the plant advanced by the wall clock) → :func:`redpar.deploy.run_loop`
with the :class:`~redpar.deploy.RealClock` (absolute deadlines, sleep-then-spin) → :class:`~redpar.deploy.
TickLog` in a temporary folder, read back with :func:`redpar.deploy.read_log` at the end.

Reported (JSON, ``--out``, default ``out/bench_soak.json``):

- ``ticks``, ``overruns``, ``missed_deadlines``, ``stop_reason``, ``safety_events``, ``completed`` (the run
  reached its end without a trip: stop reason ``completed``);
- ``lateness_us`` p50 / p99 / p99.9 / max over every tick, from the log's own per-tick record (so the
  figures cover the whole run), and ``compute_us`` / ``cycle_us`` likewise;
- ``records_lost``: ticks the loop ran + 1 (the final ``SHUTDOWN`` record) − records read back, and
  ``seq_contiguous`` (the records' sequence numbers are 1, 2, …, n): must be 0 and true;
- ``sim_plant``: the simulated board's reads (plant integration included): ``plant`` (``numpy``, the
  plain-Python plant, or ``jax`` with ``--plant jax``), ``reads``, ``read_us_mean``, ``read_us_max``;
- ``rss_mib``: the process's resident memory before the start-up, after the loop's first tick
  (``start``), sampled every ``--rss-every`` s of ticks on the loop's thread (``mid`` is the middle sample)
  and at the end — split
  into anonymous memory (``anon``: the heap; growth here is a leak) and file-backed pages (``file``:
  mostly the memory-mapped log, which grows by design with the ticks written).

The simulated robot starts 5 mm from the target (the soak is about the steady state).  The limits are the
safe envelope's loosest timing guards (watchdog 200 ms, staleness up to the watchdog), so that a shared,
loaded machine measures its timing instead of stopping at the first descheduling; the run still stops
(and says so) if a guard trips.

Run: ``python -m benchmarks soak [--duration 600] [--realtime] [--out FILE.json]`` or
``python -m benchmarks.bench_soak [--duration S] [--rss-every S] [--realtime] [--spin-us US] [--plant
numpy|jax] [--out F]``.  Exit status 1 when a record was lost, the log is not contiguous, or the run did not
complete (a trip, a fault).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import _record

#: The simulated robot starts this far from the target along x [m].
START_OFFSET_M = 5e-3


def rss_mib() -> dict[str, float]:
    """Resident memory of this process [MiB] from ``/proc/self/status``: ``total`` (VmRSS), ``anon``
    (RssAnon) and ``file`` (RssFile); NaN where the kernel does not report it."""
    keys = {"VmRSS:": "total", "RssAnon:": "anon", "RssFile:": "file"}
    out = {v: float("nan") for v in keys.values()}
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                name, *rest = line.split()
                if name in keys and rest:
                    out[keys[name]] = int(rest[0]) / 1024.0  # kB → MiB
    except OSError:
        pass
    return out


class RssSampler:
    """Records :func:`rss_mib` from the loop's ``on_tick`` hook: after tick 0 (the start-up's compilation is
    behind it) and then every ``every_s`` seconds of ticks, with the time since the first sample.  On the
    loop's own thread, with no thread of its own: a sampler thread at normal priority would hold the GIL for
    a moment every ``every_s`` and, descheduled then on a busy machine, keep a SCHED_FIFO loop waiting for
    it.  One comparison per tick; a sample reads a small /proc file (tens of µs)."""

    def __init__(self, every_s: float, period_s: float = 1e-3) -> None:
        self.every = max(1, int(round(float(every_s) / period_s)))
        self.samples: list[dict[str, float]] = []
        self._t0 = 0.0

    def on_tick(self, i: int) -> None:
        """The loop's ``on_tick`` hook."""
        if i % self.every == 0:
            now = time.perf_counter()
            if i == 0:
                self._t0 = now
            self.samples.append({"t_s": now - self._t0, **rss_mib()})


def _artifact(folder: Path) -> Any:
    """The paper's SMC on the test disc about the centroid, loosest in-envelope timing guards; saved and read
    back through :func:`~redpar.deploy.load_artifact` with the default hardware profile."""
    from redpar.deploy import (
        HardwareProfile,
        Region,
        SafetyLimits,
        build_artifact,
        load_artifact,
        save_artifact,
    )
    from redpar.params import RobotParams

    c = np.asarray(RobotParams.paper().base_positions).mean(axis=0)
    region = Region(shape="disc", params={"centre_m": c.tolist(), "radius_m": 0.15},
                    margins={"min_sin_alpha": 0.3}, description="soak disc", source="bench_soak")
    limits = SafetyLimits(torque_nm=(2.0, 2.0, 2.0), min_sin_alpha=0.3, stale_after_s=0.2,
                          max_stale_reads=200, watchdog_s=0.2)
    path = save_artifact(build_artifact(region=region, limits=limits), folder / "controller.json")
    return load_artifact(path, HardwareProfile.default())


def run(duration_s: float, rss_every_s: float, realtime: bool, spin_s: float,
        plant: str = "numpy") -> dict[str, Any]:
    """One soak run of ``duration_s`` seconds; returns the record (see the module docstring)."""
    import redpar  # noqa: F401  (x64)
    from redpar.deploy import LoopConfig, RealClock, SimBoard, TickLog, read_log, run_loop
    from redpar.deploy.loop import percentiles

    with tempfile.TemporaryDirectory(prefix="redpar-soak-") as tmp:
        folder = Path(tmp)
        art = _artifact(folder)
        n_max = int(round(duration_s / art.sample_period)) + 16
        log = TickLog(folder / "run", capacity=n_max)
        # start 5 mm from the target: the soak measures the steady state, not the approach transient
        board = SimBoard(q0=(art.target[0] - START_OFFSET_M, art.target[1]), plant=plant)
        sampler = RssSampler(rss_every_s, art.sample_period)
        rss_before = rss_mib()
        t0 = time.perf_counter()
        res = run_loop(art, board, LoopConfig(duration_s=duration_s, realtime=realtime, spin_s=spin_s),
                       clock=RealClock(spin_s), log=log, on_tick=sampler.on_tick)
        wall = time.perf_counter() - t0
        rss_end = rss_mib()
        data = read_log(folder / "run")
        n = int(data["n"])
        seq = np.asarray(data["seq"][:n], dtype=np.int64)
        ticks = slice(0, max(n - 1, 0))  # every record but the final SHUTDOWN one
        q = board.q
    rss_start = sampler.samples[0] if sampler.samples else rss_before
    mid = sampler.samples[len(sampler.samples) // 2] if sampler.samples else None
    anon = [s["anon"] for s in sampler.samples]
    return {
        "duration_s": duration_s,
        "wall_s": wall,
        "loop_wall_s": res.wall_s,
        "startup_s": res.startup_s,
        "sample_period_s": art.sample_period,
        "realtime": realtime,
        "realtime_messages": res.realtime_messages,
        "ticks": res.ticks,
        "overruns": res.overruns,
        "missed_deadlines": res.missed,
        "stop_reason": res.stop_reason,
        "completed": res.stop_reason == "completed",
        "safety_events": res.safety_events,
        "error": None if res.error is None else f"{type(res.error).__name__}: {res.error}",
        "lateness_us": percentiles(np.asarray(data["lateness_us"][ticks], float)),
        "compute_us": percentiles(np.asarray(data["compute_us"][ticks], float)),
        "cycle_us": percentiles(np.asarray(data["cycle_us"][ticks], float)),
        "log_records": n,
        "records_lost": res.ticks + 1 - n,
        "seq_contiguous": bool(n > 0 and np.array_equal(seq, np.arange(1, n + 1))),
        "final_error_m": float(np.hypot(q[0] - art.target[0], q[1] - art.target[1])),
        "sim_plant": {"plant": plant, "reads": board.reads,
                      "read_us_mean": 1e6 * board.read_s_total / max(board.reads, 1),
                      "read_us_max": 1e6 * board.max_read_s},
        "rss_mib": {
            "before_startup": rss_before,
            "start": rss_start,
            "mid": mid,
            "end": rss_end,
            "anon_max": max(anon) if anon else None,
            "anon_growth_end_minus_start": rss_end["anon"] - rss_start["anon"],
            "samples": sampler.samples,
        },
    }


def main(argv: list[str] | None = None) -> int:
    """Command-line entry (``benchmarks/__main__.py`` protocol): prints a summary and writes the record.
    Returns 1 when a log record was lost, the log is not contiguous or the run did not complete, else 0."""
    ap = argparse.ArgumentParser(prog="bench_soak", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="run length [s] (default %(default)s)")
    ap.add_argument("--rss-every", type=float, default=10.0, help="RSS sampling interval [s]")
    ap.add_argument("--realtime", action="store_true", help="try SCHED_FIFO / mlockall / affinity")
    ap.add_argument("--spin-us", type=float, default=200.0, help="spin before each deadline [µs]")
    ap.add_argument("--plant", choices=("numpy", "jax"), default="numpy",
                    help="the simulated board's plant integrator (default %(default)s)")
    ap.add_argument("--out", default="out/bench_soak.json", help="JSON record (default %(default)s)")
    args = ap.parse_args([] if argv is None else argv)
    if not (0 < args.duration < 1e6 and 0 < args.rss_every and 0 <= args.spin_us <= 1000):
        ap.error("need 0 < --duration < 1e6, --rss-every > 0, 0 <= --spin-us <= 1000")
    r = run(args.duration, args.rss_every, args.realtime, args.spin_us * 1e-6, args.plant)
    lat = r["lateness_us"]
    rs = r["rss_mib"]
    print(f"soak: {r['ticks']} ticks in {r['loop_wall_s']:.1f} s on the sim board (start-up "
          f"{r['startup_s']:.1f} s), stop: {r['stop_reason']}; "
          f"overruns {r['overruns']} (missed {r['missed_deadlines']})")
    print(f"  lateness p50 {lat['p50']:.1f}  p99 {lat['p99']:.1f}  p99.9 {lat['p999']:.1f}  "
          f"max {lat['max']:.1f} µs")
    print(f"  log: {r['log_records']} records read back, lost {r['records_lost']}, contiguous "
          f"{r['seq_contiguous']}")
    sp = r["sim_plant"]
    print(f"  sim board ({sp['plant']} plant): {sp['reads']} reads, mean {sp['read_us_mean']:.1f} µs, max "
          f"{sp['read_us_max']:.1f} µs")
    for ev in r["safety_events"]:
        print(f"  stop: tick {ev['tick']} {ev['kind']}: {ev['detail']}")
    mid = rs["mid"] or {"anon": float("nan"), "total": float("nan")}
    print(f"  RSS total {rs['start']['total']:.1f} → {mid['total']:.1f} (mid) → {rs['end']['total']:.1f} "
          f"MiB; "
          f"anonymous {rs['start']['anon']:.1f} → {mid['anon']:.1f} → {rs['end']['anon']:.1f} MiB")
    out = _record.write(args.out, {**_record.stamp("soak"), **r})
    print(f"  written {out}")
    return 0 if r["records_lost"] == 0 and r["seq_contiguous"] and r["completed"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
