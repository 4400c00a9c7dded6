"""Deploy timing benchmark: the controller tick, the real-time loop, and the OS floor.

1. ``tick``: ≥ 100,000 calls of :meth:`redpar.deploy.TickController.step` (counts → angles → FK → velocity
   → SMC → min-norm → limits → DAC codes) on encoder readings of a moving pose, each timed with
   ``perf_counter``: p50 / p99 / p99.9 / max [µs].  Targets: p50 ≤ 10 µs, p99 ≤ 25 µs.
2. ``loop``: a real-time run of ``--duration`` seconds (default 60) of the deploy loop on a plant-free board
   replaying encoder readings of a moving pose (the loop's own cost, as with the lab PC's board: no JAX plant
   step between ticks): lateness (wake − deadline), compute (the tick) and cycle (wake → write done)
   percentiles, overruns.
3. ``loop_sim``: the closed loop on the simulated board for ``--sim-duration`` s (default 20): the same
   percentiles with the plant's compiled step on the loop's thread, the stop reason and the final error (on
   a loaded machine, late ticks lower the effective sampling rate, and the SMC with β beyond the sampled-loop
   limit at that rate can chatter out of the region: the safety layer then stops the run — reported).
4. ``floor``: in the same run, a minimal loop with the *same* sleep strategy (the RealClock's
   sleep-then-spin on absolute deadlines, the same overrun policy, nothing else per tick) for the same
   duration: the operating system's floor.  The loop's own overhead is reported as the ratio of lateness
   percentiles loop / floor.

Run: ``python -m benchmarks.bench_deploy [--duration S] [--sim-duration S] [--ticks N] [--realtime]
[--out FILE.json]``.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import sys
import time
from pathlib import Path

import numpy as np


def _pct(x: np.ndarray) -> dict[str, float]:
    p = np.percentile(x, [50, 99, 99.9])
    return {"p50": float(p[0]), "p99": float(p[1]), "p999": float(p[2]), "max": float(np.max(x))}


def _artifact():
    """The paper's SMC with a disc region, and timing guards relaxed (watchdog 1 s, staleness 0.5 s) so that a
    benchmark on a shared machine measures the timing instead of stopping at the first descheduling."""
    from redpar.deploy import Region, SafetyLimits, build_artifact
    from redpar.params import RobotParams

    c = np.asarray(RobotParams.paper().base_positions).mean(axis=0)
    region = Region(
        shape="disc",
        params={"centre_m": c.tolist(), "radius_m": 0.15},
        margins={"min_sin_alpha": 0.3},
        description="benchmark disc",
        source="bench_deploy",
    )
    limits = SafetyLimits(torque_nm=(2.0, 2.0, 2.0), watchdog_s=1.0, stale_after_s=0.5, max_stale_reads=1000)
    # the relaxed watchdog and staleness limits and SafetyLimits' default min|sin α| (0.2 < the disc's 0.3)
    # are outside the safe envelope: allowed explicitly
    unsafe = ("limits.watchdog_s", "limits.stale_after_s", "limits.min_sin_alpha")
    return build_artifact(region=region, limits=limits, allow_unsafe=unsafe)


def bench_tick(art, n_ticks: int) -> dict[str, float]:
    """Per-tick compute of the controller over ``n_ticks`` ticks on a circle around the target."""
    from redpar.deploy import TickController

    ctrl = TickController(art)
    period = 2000
    raws = []
    for i in range(period):  # a 1.5 cm circle at 0.5 Hz about (0.28, 0.11): the controller works every tick
        a = 2 * math.pi * i / period
        raws.append(
            ctrl.decoder.counts_for_angles(
                ctrl.model.inverse_kinematics(0.28 + 0.015 * math.cos(a), 0.11 + 0.015 * math.sin(a))
            )
        )
    ctrl.reset()
    ts = np.empty(n_ticks)
    step = ctrl.step
    pc = time.perf_counter
    flags = 0
    gc.collect()
    gc.disable()
    try:
        for k in range(n_ticks):
            r = raws[k % period]
            t0 = pc()
            flags |= step(r[0], r[1], r[2], 1e-3)
            ts[k] = pc() - t0
    finally:
        gc.enable()
    out = _pct(ts * 1e6)
    out["ticks"] = n_ticks
    out["trip_flags_seen"] = int(flags & ~1)  # only saturation (bit 1) is expected on this path
    return out


def floor_loop(duration_s: float, period: float = 1e-3, spin_s: float = 2e-4) -> dict[str, float]:
    """The loop's timing skeleton with nothing else per tick: the same absolute deadlines, the same
    sleep-then-spin wait and the same overrun policy (resume on the next future grid point), so its
    lateness is the operating system's floor for the deploy loop's."""
    from redpar.deploy import RealClock

    clock = RealClock(spin_s)
    n = int(round(duration_s / period))
    lat = np.empty(n)
    now = clock.now
    overruns = 0
    m = 0
    gc.collect()
    gc.disable()
    try:
        t0 = now() + period
        k = 0
        while k < n:
            d = t0 + k * period
            clock.sleep_until(d)
            lat[m] = now() - d
            m += 1
            k += 1
            end = now()
            if end > t0 + k * period:
                overruns += 1
                k = int(math.floor((end - t0) / period)) + 1
    finally:
        gc.enable()
    out = _pct(lat[:m] * 1e6)
    out["ticks"] = m
    out["overruns"] = overruns
    return out


class ReplayBoard:
    """A board without a plant: the encoder readings of a 1.5 cm circle about (0.28, 0.11) m at 0.5 Hz as a
    function of the wall clock, writes discarded.  It shows the loop's own cost as on the lab PC's board (no
    JAX plant step between ticks)."""

    name = "replay"

    def __init__(self, art) -> None:
        from redpar.deploy import TickController

        c = TickController(art)
        self._raws = [
            c.decoder.counts_for_angles(
                c.model.inverse_kinematics(
                    0.28 + 0.015 * math.cos(2 * math.pi * i / 2000),
                    0.11 + 0.015 * math.sin(2 * math.pi * i / 2000),
                )
            )
            for i in range(2000)
        ]
        self.counts = [0, 0, 0]
        self.configured = False
        self.writes = 0

    def configure(self, art) -> None:
        self.configured = True

    def activate(self) -> None:
        self.t0 = time.perf_counter()

    def read(self, now: float) -> float:
        t = time.perf_counter()
        self.counts[:] = self._raws[int((t - self.t0) * 1000.0) % 2000]
        return t

    def write(self, codes) -> list[int]:
        self.writes += 1
        return codes

    def zero_outputs(self) -> None:
        self.writes += 1

    def deactivate(self) -> None:
        pass


def _loop_stats(res) -> dict:
    """Counts and timing percentiles of a :class:`~redpar.deploy.LoopResult`."""
    from redpar.deploy.loop import percentiles

    return {
        "ticks": res.ticks,
        "overruns": res.overruns,
        "missed_deadlines": res.missed,
        "stop_reason": res.stop_reason,
        "lateness_us": percentiles(res.lateness_us),
        "compute_us": percentiles(res.compute_us),
        "cycle_us": percentiles(res.cycle_us),
    }


def bench_loop_replay(art, duration_s: float, realtime: bool) -> dict:
    from redpar.deploy import LoopConfig, run_loop

    res = run_loop(
        art, ReplayBoard(art), LoopConfig(duration_s=duration_s, realtime=realtime, handle_signals=False)
    )
    return {**_loop_stats(res), "realtime": res.realtime_messages}


def bench_loop(art, duration_s: float, realtime: bool) -> dict:
    from redpar.deploy import LoopConfig, SimBoard, run_loop

    board = SimBoard()
    res = run_loop(art, board, LoopConfig(duration_s=duration_s, realtime=realtime, handle_signals=False))
    c = board.q
    return {
        **_loop_stats(res),
        "final_error_m": math.hypot(c[0] - art.target[0], c[1] - art.target[1]),
        "safety_events": res.safety_events,
        "error": None if res.error is None else f"{type(res.error).__name__}: {res.error}",
        "realtime": res.realtime_messages,
    }


def main(argv: list[str] | None = None) -> int:
    """Run the four parts and print a JSON report (also written to ``--out``); returns 0 (the exit code)."""
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.bench_deploy", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--duration", type=float, default=60.0, help="real-time loop and floor duration [s]")
    ap.add_argument(
        "--sim-duration", type=float, default=20.0, help="duration of the closed loop on SimBoard [s]"
    )
    ap.add_argument("--ticks", type=int, default=200_000, help="controller ticks timed (>= 100000)")
    ap.add_argument(
        "--realtime", action="store_true", help="try SCHED_FIFO / mlockall / affinity for the loop"
    )
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON report here")
    args = ap.parse_args(argv)
    import redpar  # noqa: F401  (x64)

    art = _artifact()
    report: dict = {"machine": {"cpus": __import__("os").cpu_count(), "python": sys.version.split()[0]}}
    report["tick"] = bench_tick(art, max(args.ticks, 1))
    report["tick"]["targets"] = {
        "p50": 10.0,
        "p99": 25.0,
        "met": bool(report["tick"]["p50"] <= 10.0 and report["tick"]["p99"] <= 25.0),
    }
    report["floor"] = floor_loop(args.duration)
    report["loop"] = bench_loop_replay(art, args.duration, args.realtime)
    report["loop_sim"] = bench_loop(art, args.sim_duration, args.realtime)
    lf = report["floor"]
    for name in ("loop", "loop_sim"):
        ll = report[name]["lateness_us"]
        report[f"lateness_ratio_{name}_over_floor"] = {
            k: (ll[k] / lf[k] if lf[k] > 0 else None) for k in ("p50", "p99", "p999", "max")
        }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
