"""Deploy timing benchmark: the controller tick, the real-time loop, and the OS floor.

1. ``tick``: ≥ 100,000 calls of :meth:`redpar.deploy.TickController.step` per case (counts → angles → FK →
   velocity → guards → SMC → min-norm → limits → DAC codes) on encoder readings of a moving pose, each timed
   with ``perf_counter``: p50 / p99 / p99.9 / max [µs].  Cases (:data:`TICK_CASES`): ``constant`` (a set
   point, constant gains), ``schedule`` (a set point, an artifact with a 4 × 4 gain schedule),
   ``reference`` (following a reference table of one row per tick along the readings' circle) and
   ``reference_schedule`` (the same table with the schedule's gains along it).  The cases are timed in
   rounds of ``--round-ticks``, interleaved, so that the machine's load falls on all alike.  Targets: p50 ≤
   5 µs and p99 ≤ 10 µs for every case.  With ``--baseline REV`` the same cases also run on that revision
   (a ``git worktree`` under the temporary directory, imported by a worker process of its own), round by
   round interleaved with the working tree's in one run (REV, this, this, REV, ...); a case REV cannot run
   (no reference tables before they existed) is timed there as its ``constant`` case, the tick it replaces.
   Also timed (``tick.setup``): ``set_target`` and ``set_reference`` of a 10 s table, off the tick.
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

Run: ``python -m benchmarks.bench_deploy [--ticks N] [--round-ticks N] [--baseline REV] [--tick-only]
[--duration S] [--sim-duration S] [--realtime] [--out FILE.json]``.
"""

from __future__ import annotations

import argparse
import base64
import gc
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

#: The tick's cases (module docstring), in the order each round times them.
TICK_CASES: tuple[str, ...] = ("constant", "schedule", "reference", "reference_schedule")
#: The targets of the tick [µs].
TICK_TARGETS = {"p50": 5.0, "p99": 10.0}
#: The readings' path: a 1.5 cm circle about (0.28, 0.11) m at 0.5 Hz, 2000 ticks per lap.
CIRCLE = (0.28, 0.11, 0.015, 2000)
#: the worker's protocol lines on its stdout start with this (benchmarks/compare.py's tag: its worker
#: plumbing reads them)
_TAG = "@@compare "


def _pct(x: np.ndarray) -> dict[str, float]:
    p = np.percentile(x, [50, 99, 99.9])
    return {"p50": float(p[0]), "p99": float(p[1]), "p999": float(p[2]), "max": float(np.max(x))}


def _region():
    from redpar.deploy import Region
    from redpar.params import RobotParams

    c = np.asarray(RobotParams.paper().base_positions).mean(axis=0)
    return Region(shape="disc", params={"centre_m": c.tolist(), "radius_m": 0.15},
                  margins={"min_sin_alpha": 0.3}, description="benchmark disc", source="bench_deploy")


def _schedule_doc() -> dict:
    """A 4 × 4 gain schedule over the region's bounding box, every gain varying across it (Λ within e^±0.1 of
    7.5, K lowered by up to e^−0.15, β by e^−0.05 … e^−0.3: inside the envelope everywhere)."""
    from redpar.params import SMCGains
    from redpar.tuning import schedule as sch

    c = np.asarray(_region().params["centre_m"])
    i = np.arange(4)[:, None] * np.ones((1, 4))
    j = i.T
    ls = np.zeros((3, 2, 4, 4))
    ls[0, 0], ls[0, 1] = 0.2 * i / 3 - 0.1, 0.1 - 0.2 * j / 3
    ls[1, 0], ls[1, 1] = -0.15 * j / 3, -0.15 * i / 3
    ls[2, 0], ls[2, 1] = -0.3 + 0.25 * (i + j) / 6, -0.05 - 0.25 * (i + j) / 6
    gains = SMCGains(lam=[7.5, 7.5], k=[8.0, 8.0], beta=[40.0, 40.0])
    return sch.schedule_to_dict(sch.GainSchedule.constant(gains, c - 0.16, c + 0.16).with_log_scale(ls))


def _artifact(schedule: bool = False):
    """The paper's SMC with a disc region (and optionally a gain schedule), and timing guards relaxed
    (watchdog 1 s, staleness 0.5 s) so that a benchmark on a shared machine measures the timing instead of
    stopping at the first descheduling."""
    from redpar.deploy import SafetyLimits, build_artifact

    limits = SafetyLimits(torque_nm=(2.0, 2.0, 2.0), watchdog_s=1.0, stale_after_s=0.5, max_stale_reads=1000)
    # the relaxed watchdog and staleness limits and SafetyLimits' default min|sin α| (0.2 < the disc's 0.3)
    # are outside the safe envelope: allowed explicitly
    unsafe = ("limits.watchdog_s", "limits.stale_after_s", "limits.min_sin_alpha")
    return build_artifact(region=_region(), limits=limits, allow_unsafe=unsafe,
                          schedule=_schedule_doc() if schedule else None)


def _circle_point(i: int) -> tuple[float, float]:
    cx, cy, r, n = CIRCLE
    a = 2 * math.pi * i / n
    return cx + r * math.cos(a), cy + r * math.sin(a)


def _circle_reference(period: float, n_rows: int):
    """The readings' circle as a reference table of ``n_rows`` moving rows, then one at rest (needs the
    reference tables: :mod:`redpar.deploy.reference`)."""
    from redpar.deploy.reference import ReferenceTable

    cx, cy, r, n = CIRCLE
    w = 2 * math.pi / (n * period)
    a = w * np.arange(n_rows) * period
    c, s = np.cos(a), np.sin(a)
    q = np.column_stack([cx + r * c, cy + r * s])
    qd = r * w * np.column_stack([-s, c])
    qdd = -(w * w) * (q - np.array([cx, cy]))
    return ReferenceTable.from_samples(np.vstack([q, q[-1:]]), np.vstack([qd, [[0.0, 0.0]]]),
                                       np.vstack([qdd, [[0.0, 0.0]]]), period)


class TickBench:
    """The tick's cases on this process's ``redpar``: a controller per case and the readings it steps on."""

    def __init__(self, n_ticks: int) -> None:
        from redpar.deploy import TickController

        arts = {"constant": _artifact(), "schedule": _artifact(schedule=True)}
        self.ctrls: dict[str, Any] = {}
        self.stands_in: dict[str, str] = {}
        for case in TICK_CASES:
            art = arts["schedule" if case.endswith("schedule") else "constant"]
            if case.startswith("reference"):
                try:
                    ref = _circle_reference(art.sample_period, n_ticks + 1)
                except ImportError:  # a revision without reference tables: its set-point tick stands in
                    self.stands_in[case] = case.replace("reference_", "").replace("reference", "constant")
                    continue
                self.ctrls[case] = TickController(art, reference=ref)
            else:
                self.ctrls[case] = TickController(art)
        c = self.ctrls["constant"]
        self.raws = [c.decoder.counts_for_angles(c.model.inverse_kinematics(*_circle_point(i)))
                     for i in range(CIRCLE[3])]
        for ctrl in self.ctrls.values():
            ctrl.reset()
        self.done = dict.fromkeys(self.ctrls, 0)
        self.flags = dict.fromkeys(self.ctrls, 0)

    def time(self, case: str, n: int) -> np.ndarray:
        """The next ``n`` ticks of ``case`` (continuing its sequence), each timed [µs]."""
        case = self.stands_in.get(case, case)
        ctrl, raws, period = self.ctrls[case], self.raws, CIRCLE[3]
        ts = np.empty(n)
        step = ctrl.step
        pc = time.perf_counter
        flags = 0
        k0 = self.done[case]
        gc.collect()
        gc.disable()
        try:
            for k in range(n):
                r = raws[(k0 + k) % period]
                t0 = pc()
                flags |= step(r[0], r[1], r[2], 1e-3)
                ts[k] = pc() - t0
        finally:
            gc.enable()
        self.done[case] = k0 + n
        self.flags[case] |= flags
        return ts * 1e6


def bench_setup(repeats: int = 5) -> dict[str, float]:
    """What setting a reference costs, off the tick (best of ``repeats``) [s]: ``set_target`` (a one-row
    table) and ``set_reference`` of a 10 s table along the circle, with constant and with scheduled gains."""
    import timeit

    from redpar.deploy import TickController

    out = {}
    ref = _circle_reference(1e-3, 10_000)
    for name, schedule in (("constant", False), ("schedule", True)):
        ctrl = TickController(_artifact(schedule=schedule))
        out[f"set_target_{name}_s"] = min(timeit.repeat(lambda c=ctrl: c.set_target(0.27, 0.11), number=100,
                                                        repeat=repeats)) / 100
        out[f"set_reference_10s_{name}_s"] = min(timeit.repeat(lambda c=ctrl: c.set_reference(ref), number=1,
                                                               repeat=repeats))
    return out


def _summary(us: np.ndarray, flags: int, stands_in: str | None = None) -> dict[str, Any]:
    out: dict[str, Any] = _pct(us)
    out["ticks"] = int(us.size)
    out["trip_flags_seen"] = int(flags & ~1)  # only saturation (bit 1) is expected on this path
    out["targets_met"] = bool(out["p50"] <= TICK_TARGETS["p50"] and out["p99"] <= TICK_TARGETS["p99"])
    if stands_in is not None:
        out["timed_as"] = stands_in
    return out


def _worker(args: argparse.Namespace) -> int:
    """The baseline's side (``--worker tick``): answer each ``CASE N`` line with the next N ticks' times."""
    bench = TickBench(args.ticks)
    import redpar

    def say(obj: dict) -> None:
        sys.stdout.write(_TAG + json.dumps(obj) + "\n")
        sys.stdout.flush()

    say({"ready": True, "redpar": str(Path(redpar.__file__).resolve().parent), "stands_in": bench.stands_in})
    for line in sys.stdin:
        parts = line.split()
        if len(parts) != 2:
            break
        us = bench.time(parts[0], int(parts[1]))
        say({"us": base64.b64encode(us.astype("<f8").tobytes()).decode("ascii"),
             "flags": bench.flags[bench.stands_in.get(parts[0], parts[0])]})
    return 0


class _Baseline:
    """A worker process timing the tick on another revision's tree (a temporary ``git worktree``), through
    :mod:`benchmarks.compare`'s worker plumbing (its process and its tagged lines)."""

    def __init__(self, rev: str, ticks: int) -> None:
        from benchmarks import compare

        assert compare._TAG == _TAG
        here = Path(__file__).resolve().parents[1]
        self.commit = compare._git("rev-parse", "--verify", f"{rev}^{{commit}}", cwd=here)
        self.here = here
        self.tmp = Path(tempfile.mkdtemp(prefix="redpar-bench-deploy-")).resolve()
        self.tree = self.tmp / "tree"
        self.worker: Any = None
        compare._git("worktree", "add", "--detach", str(self.tree), self.commit, cwd=here)
        try:
            script = self.tmp / "bench_deploy_worker.py"
            shutil.copy2(Path(__file__), script)  # run by path from outside both trees
            self.worker = compare._Worker(script, self.tree, "tick", ["--ticks", str(ticks)])
            ready = self.worker.read()
            if not str(ready.get("redpar", "")).startswith(str(self.tree)):
                raise RuntimeError(f"the baseline worker imported redpar from {ready.get('redpar')}")
            self.stands_in: dict[str, str] = ready["stands_in"]
        except BaseException:
            self.close()
            raise

    def time(self, case: str, n: int) -> tuple[np.ndarray, int]:
        stdin = self.worker.proc.stdin
        assert stdin is not None
        stdin.write(f"{case} {n}\n")
        stdin.flush()
        msg = self.worker.read()
        return np.frombuffer(base64.b64decode(msg["us"]), dtype="<f8"), int(msg["flags"])

    def close(self) -> None:
        if self.worker is not None:
            self.worker.close()
        subprocess.run(["git", "worktree", "remove", "--force", str(self.tree)], cwd=self.here, check=False,
                       capture_output=True)
        shutil.rmtree(self.tmp, ignore_errors=True)
        subprocess.run(["git", "worktree", "prune"], cwd=self.here, check=False, capture_output=True)


def bench_ticks(n_ticks: int, round_ticks: int, baseline: str | None = None) -> dict[str, Any]:
    """Every case of :data:`TICK_CASES` for ``n_ticks`` ticks in interleaved rounds of ``round_ticks``, on
    this tree and (``baseline``: a git revision) on that revision, side by side."""
    rounds = max(1, math.ceil(n_ticks / round_ticks))
    per = math.ceil(n_ticks / rounds)
    base = _Baseline(baseline, per * rounds) if baseline is not None else None  # first: a bad REV fails fast
    try:
        this = TickBench(per * rounds)
        runs: dict[str, dict[str, list[np.ndarray]]] = {"this": {c: [] for c in TICK_CASES},
                                                       "base": {c: [] for c in TICK_CASES}}
        base_flags = dict.fromkeys(TICK_CASES, 0)
        for r in range(rounds):
            for case in TICK_CASES:
                order = ("base", "this") if r % 2 == 0 else ("this", "base")
                for side in order:
                    if side == "this":
                        runs["this"][case].append(this.time(case, per))
                    elif base is not None:
                        us, fl = base.time(case, per)
                        runs["base"][case].append(us)
                        base_flags[case] |= fl
        out: dict[str, Any] = {
            "rounds": rounds, "round_ticks": per, "targets_us": TICK_TARGETS,
            "this": {c: _summary(np.concatenate(runs["this"][c]), this.flags[c]) for c in TICK_CASES}}
        if base is not None:
            out["baseline"] = {"rev": baseline, "commit": base.commit, **{
                c: _summary(np.concatenate(runs["base"][c]), base_flags[c], base.stands_in.get(c))
                for c in TICK_CASES}}
            out["ratio_p50_this_over_baseline"] = {
                c: out["this"][c]["p50"] / out["baseline"][c]["p50"] for c in TICK_CASES}
            out["ratio_p99_this_over_baseline"] = {
                c: out["this"][c]["p99"] / out["baseline"][c]["p99"] for c in TICK_CASES}
        out["targets_met"] = all(out["this"][c]["targets_met"] for c in TICK_CASES)
        return out
    finally:
        if base is not None:
            base.close()


def tick_table(rec: dict[str, Any]) -> str:
    """The tick's percentiles as a Markdown table (µs): this tree and, if timed, the baseline."""
    has_base = "baseline" in rec
    head = "| case | p50 | p99 | p99.9 | max |" + (" baseline p50 | baseline p99 |" if has_base else "")
    rows = [head, "|---" * (head.count("|") - 1) + "|"]
    for c in TICK_CASES:
        t = rec["this"][c]
        row = f"| {c} | {t['p50']:.2f} | {t['p99']:.2f} | {t['p999']:.2f} | {t['max']:.1f} |"
        if has_base:
            b = rec["baseline"][c]
            row += f" {b['p50']:.2f} | {b['p99']:.2f} |"
        rows.append(row)
    return "\n".join(rows)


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
        self._raws = [c.decoder.counts_for_angles(c.model.inverse_kinematics(*_circle_point(i)))
                      for i in range(CIRCLE[3])]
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
    """Run the parts and print a JSON report (also written to ``--out``); returns 0 (the exit code), 1 when
    the baseline cannot be run, 2 for bad options."""
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.bench_deploy", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--duration", type=float, default=60.0, help="real-time loop and floor duration [s]")
    ap.add_argument(
        "--sim-duration", type=float, default=20.0, help="duration of the closed loop on SimBoard [s]"
    )
    ap.add_argument("--ticks", type=int, default=200_000, help="controller ticks timed per case (>= 100000)")
    ap.add_argument("--round-ticks", type=int, default=20_000, help="ticks per interleaved round and case")
    ap.add_argument("--baseline", default=None, metavar="REV",
                    help="also time the tick on this git revision, interleaved (e.g. main)")
    ap.add_argument("--tick-only", action="store_true", help="only the tick (no loop, floor or sim)")
    ap.add_argument(
        "--realtime", action="store_true", help="try SCHED_FIFO / mlockall / affinity for the loop"
    )
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON report here")
    ap.add_argument("--worker", choices=["tick"], default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.ticks < 1 or args.round_ticks < 1:
        print("bench_deploy: --ticks and --round-ticks must be >= 1", file=sys.stderr)
        return 2
    import redpar  # noqa: F401  (x64)

    if args.worker is not None:
        return _worker(args)
    from benchmarks import _record

    report: dict = _record.stamp("deploy")
    try:
        report["tick"] = bench_ticks(args.ticks, args.round_ticks, args.baseline)
    except (subprocess.CalledProcessError, RuntimeError) as exc:
        detail = exc.stderr.strip() if isinstance(exc, subprocess.CalledProcessError) else str(exc)
        print(f"bench_deploy: the baseline {args.baseline!r} could not be run: {detail}", file=sys.stderr)
        return 1
    report["tick"]["table_markdown"] = tick_table(report["tick"])
    report["tick"]["setup"] = bench_setup()
    if not args.tick_only:
        art = _artifact()
        report["floor"] = floor_loop(args.duration)
        report["loop"] = bench_loop_replay(art, args.duration, args.realtime)
        report["loop_sim"] = bench_loop(art, args.sim_duration, args.realtime)
        lf = report["floor"]
        for name in ("loop", "loop_sim"):
            ll = report[name]["lateness_us"]
            report[f"lateness_ratio_{name}_over_floor"] = {
                k: (ll[k] / lf[k] if lf[k] > 0 else None) for k in ("p50", "p99", "p999", "max")
            }
    report["load_average_end"] = list(os.getloadavg())
    text = json.dumps(report, indent=2)
    print(text)
    print()
    print(report["tick"]["table_markdown"])
    if args.out is not None:
        _record.write(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
