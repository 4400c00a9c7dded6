"""Real-time runs on SimBoard (behaviour, not timing) and fault injection: stall beyond the watchdog, SIGINT,
SIGTERM mid-run in a subprocess.  Each shows the outputs zeroed and the log complete up to the fault."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import redpar  # noqa: F401
from redpar import _signals
from redpar.deploy import (
    SHUTDOWN,
    LoopConfig,
    SimBoard,
    TickLog,
    VirtualClock,
    build_artifact,
    deploy,
    read_log,
    run_loop,
    save_artifact,
)
from redpar.deploy.safety import SIGNAL, WATCHDOG
from tests.deploy_helpers import CENTROID, LOOSE_LIMITS, LOOSE_UNSAFE, TEST_DISC, fifo_permitted
from tests.figure_checks import assert_figures_checked

#: wall-clock runs (real time, stalls, signals between ticks): alone, after the parallel pass (the Makefile)
pytestmark = pytest.mark.timing

TARGET = (0.3, 0.1)


WATCHDOG_S = LOOSE_LIMITS.watchdog_s
LIMITS, UNSAFE = LOOSE_LIMITS, LOOSE_UNSAFE


@pytest.fixture(scope="module")
def art():
    region = TEST_DISC
    return build_artifact(region=region, limits=LIMITS, created_utc="2026-01-01T00:00:00Z",
                          allow_unsafe=UNSAFE)


def _assert_log_complete(data, ticks):
    assert data["n"] == ticks + 1
    np.testing.assert_array_equal(data["seq"], np.arange(1, ticks + 2))
    assert int(data["flags"][-1]) & SHUTDOWN
    assert [data[f"code{i}"][-1] for i in (1, 2, 3)] == [8192.0] * 3


def test_realtime_run_reaches_target_and_stops_at_zero(art, tmp_path):
    """4 s against the wall clock, from the centroid (97 mm off) to the target.

    On this shared 2-core machine the process is sometimes descheduled for ~100 ms; the simulated plant
    then really coasts with the held torque and the safety layer may (rightly) stop the run.  Every attempt
    must end with zero torque and a complete log; at least one of three attempts must run to the end and
    reach the target (on time, the error is sub-millimetre).  The runs ask for real time (SCHED_FIFO,
    mlockall, affinity — granted to root, as in CI), as the lab PC does; where it is refused they run at
    normal priority and the retries absorb the machine's load."""
    start_err = math.hypot(CENTROID[0] - TARGET[0], CENTROID[1] - TARGET[1])
    attempts = []
    for attempt in range(3):
        out = tmp_path / f"run{attempt}"
        board = SimBoard()
        s = deploy(art, board, LoopConfig(duration_s=4.0, handle_signals=False, realtime=True), out_dir=out)
        keys = ("stop_reason", "ticks", "overruns", "safety_events", "final_error_m")
        attempts.append({k: s[k] for k in keys})
        # on every exit path: zero torque at the plant, latched, and the log complete with its SHUTDOWN record
        assert s["sim_final_torque_nm"] == [0.0, 0.0, 0.0] and board.latched
        assert board.torque_events[-1][1] == (0.0, 0.0, 0.0)
        _assert_log_complete(read_log(out), s["ticks"])
        assert s["stop_reason"] in ("completed", "safety", "watchdog"), attempts
        if s["stop_reason"] == "completed":
            break
    assert s["stop_reason"] == "completed" and s["ticks"] >= 1000, attempts
    assert s["sim_true_final_error_m"] < 5e-3 < start_err and s["final_error_m"] < 5e-3, attempts
    assert s["safety_events"] == []
    for key in ("lateness_us", "compute_us"):
        assert set(s[key]) == {"p50", "p99", "p999", "max"} and s[key]["max"] >= s[key]["p50"] >= 0.0
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["ticks"] == s["ticks"] and (out / "timing.png").stat().st_size > 1000
    assert (out / "tracking.png").stat().st_size > 1000
    assert_figures_checked(out, ["timing.png", "tracking.png"])


def test_stall_beyond_the_watchdog_zeroes_outputs_during_the_stall(art, tmp_path):
    """The loop thread hangs 0.8 s after tick 300 (limit 0.2 s): the watchdog thread zeroes the outputs
    during the hang; the tick that follows is logged with the zero codes and WATCHDOG.  (Up to three
    attempts: an attempt that the shared machine itself stalls before tick 300 is retried, after checking
    that it too ended at zero torque with a complete log.)"""
    for attempt in range(3):
        board = SimBoard(q0=(0.28, 0.1))  # 2 cm from the target: a small move, then holding
        stall: dict[str, float] = {}

        def on_tick(k, board=board, stall=stall):
            if k == 300:
                stall["t0"] = board.clock.now()
                time.sleep(4 * WATCHDOG_S)
                stall["t1"] = board.clock.now()

        out = tmp_path / f"run{attempt}"
        log = TickLog(out, capacity=2000)
        res = run_loop(art, board, LoopConfig(duration_s=1.5, handle_signals=False), log=log, on_tick=on_tick)
        assert board.applied_torque == (0.0, 0.0, 0.0) and board.latched
        _assert_log_complete(read_log(out), res.ticks)
        if "t0" in stall:
            break
    assert res.stop_reason == "watchdog", res.safety_events
    # the stall holds the last torque for 0.2 s, so the coasting robot may leave the reachable workspace
    # and the read after the stall fail (ticks == 301); otherwise tick 301 runs and is logged (302)
    assert res.ticks in (301, 302), res.safety_events
    assert sum("watchdog" in e["kind"] for e in res.safety_events) == 1, res.safety_events
    # zeroed *during* the stall, by the watchdog thread, one timeout after the last tick (+ its latency)
    during = [t for t in board.zero_times if stall["t0"] < t < stall["t1"]]
    assert during and WATCHDOG_S - 0.01 <= during[0] - stall["t0"] < WATCHDOG_S + 0.2
    assert WATCHDOG_S <= res.watchdog_stall_age_s < res.watchdog_zero_after_beat_s < WATCHDOG_S + 0.2
    data = read_log(out)
    if res.ticks == 302:
        assert int(data["flags"][301]) & WATCHDOG
        assert [data[f"code{i}"][301] for i in (1, 2, 3)] == [8192.0] * 3


def test_sigint_stops_between_ticks(art, tmp_path):
    """SIGINT after tick 100 (library mode: the run's own handler): zero at once, and tick 101 is logged
    with the zero codes it wrote and the SIGNAL flag."""
    clock = VirtualClock()
    board = SimBoard(clock=clock)

    def on_tick(k):
        if k == 100:
            signal.raise_signal(signal.SIGINT)
            assert board.latched  # the handler zeroed the outputs before the loop saw the request

    log = TickLog(tmp_path, capacity=1000)
    # Python's own handler, or SIG_IGN where the test runs as a background job of a shell
    before = signal.getsignal(signal.SIGINT)
    try:
        res = run_loop(art, board, LoopConfig(duration_s=0.5), clock=clock, log=log, on_tick=on_tick)
    finally:
        _signals.clear()
    assert res.stop_reason == "SIGINT" and res.ticks == 102
    assert board.applied_torque == (0.0, 0.0, 0.0)
    assert signal.getsignal(signal.SIGINT) is before  # restored
    data = read_log(tmp_path)
    _assert_log_complete(data, 102)
    assert int(data["flags"][101]) & SIGNAL and not int(data["flags"][100]) & SIGNAL
    assert [data[f"code{i}"][101] for i in (1, 2, 3)] == [8192.0] * 3
    assert any(data[f"code{i}"][100] != 8192.0 for i in (1, 2, 3))  # the law was pushing before


def test_sigterm_mid_run_in_a_subprocess(art, tmp_path):
    path = save_artifact(art, tmp_path / "controller.json")
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "redpar.cli", "deploy", "--artifact", str(path),
                             "--duration", "60", "--out", str(out), "--no-plots", "--start", "0.29,0.1",
                             *[a for f in UNSAFE for a in ("--allow-unsafe", f)]],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        n = 0
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            if (out / "log.json").exists():
                n = read_log(out)["n"]
                if n > 300:
                    break
        assert n > 300, proc.communicate(timeout=5)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, stderr
    assert "Traceback" not in stderr and "SIGTERM" in stderr.strip().splitlines()[-1]  # one line says why
    s = json.loads((out / "summary.json").read_text())
    assert s["stop_reason"] == "SIGTERM" and s["sim_final_torque_nm"] == [0.0, 0.0, 0.0]
    assert s["ticks"] > 300
    _assert_log_complete(read_log(out), s["ticks"])


@pytest.mark.skipif(not fifo_permitted(), reason="SCHED_FIFO not permitted (root or CAP_SYS_NICE)")
def test_undo_restores_the_calling_threads_own_scheduler_and_priority():
    """A loop thread that already runs SCHED_FIFO 7 (a lab PC's RT service) goes to the loop's priority and
    back to FIFO 7 — its own previous policy and priority, not another process's.  Run in a throw-away
    thread: sched_setscheduler(0) acts on the calling thread only."""
    import os
    import threading

    from redpar.deploy.loop import RealtimeSettings

    seen = {}

    def body() -> None:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(7))
        rt = RealtimeSettings(priority=20, lock_memory=False)
        rt.apply()
        seen["during"] = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        rt.undo()
        seen["after"] = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)

    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert seen["during"] == (os.SCHED_FIFO, 20)
    assert seen["after"] == (os.SCHED_FIFO, 7)
