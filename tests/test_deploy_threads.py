"""Every thread of the loop reports its failure through the run's one-line error path.

The watchdog thread and the log's flusher thread are made to fail the way they can: an exception inside the
watchdog thread (its clock, its scheduler call — what a timer overflow did), an I/O error of the disk under
the flusher's ``fdatasync``.  Each run stops with zero outputs, the ``THREAD`` flag on the tick that stopped
it, ``thread_failure`` in the summary, exit 6 and one stderr line through the command — and nothing on stderr
from Python's thread machinery.
"""

from __future__ import annotations

import errno
import json
import os
import threading
import time

import pytest

import redpar  # noqa: F401
from redpar.cli import main as cli_main
from redpar.deploy import (
    LoopConfig,
    RealClock,
    SimBoard,
    TickLog,
    Watchdog,
    build_artifact,
    read_log,
    run_loop,
    safety,
    save_artifact,
)
from redpar.deploy import log as log_module
from redpar.deploy.safety import SHUTDOWN, THREAD, TRIP_MASK
from tests.deploy_helpers import LOOSE_LIMITS, LOOSE_UNSAFE, TEST_CREATED_UTC, TEST_DISC, fifo_permitted

ZERO = [8192.0] * 3
LIMITS, UNSAFE = LOOSE_LIMITS, LOOSE_UNSAFE  # these runs are about the threads, not the machine's timing


@pytest.fixture(scope="module")
def art():
    return build_artifact(region=TEST_DISC, limits=LIMITS, created_utc=TEST_CREATED_UTC, allow_unsafe=UNSAFE)


@pytest.fixture(scope="module")
def artifact_file(art, tmp_path_factory):
    return save_artifact(art, tmp_path_factory.mktemp("art") / "controller.json")


class _FailingInThread(RealClock):
    """The loop's clock, raising ``exc`` when the thread named ``thread`` reads it ``after_s`` after its
    first reading there."""

    def __init__(self, thread: str, exc: BaseException, after_s: float) -> None:
        super().__init__()
        self.thread, self.exc, self.after_s, self.first = thread, exc, after_s, None
        real = self.now

        def now() -> float:
            t = real()
            if threading.current_thread().name == self.thread:
                if self.first is None:
                    self.first = t
                elif t - self.first > self.after_s:
                    raise self.exc
            return t

        self.now = now  # type: ignore[method-assign]


def _assert_stopped_on_the_thread(res, data, thread, exc_type):
    assert res.stop_reason == "safety", res.safety_events
    assert res.thread_failure is not None and res.thread_failure.startswith(f"{thread}: {exc_type}")
    ev = res.safety_events[-1]
    assert "thread" in ev["kind"].split("+") and f"thread failed ({exc_type}" in ev["detail"], ev
    last_tick = data["flags"][-2].astype(int)  # the tick that saw it (the last record is SHUTDOWN)
    assert last_tick & THREAD and [data[f"code{i}"][-2] for i in (1, 2, 3)] == ZERO
    assert int(data["flags"][-1]) & (SHUTDOWN | THREAD) == SHUTDOWN | THREAD
    assert not int(data["flags"][0]) & TRIP_MASK  # the run was fine before


def test_a_failing_watchdog_thread_stops_the_run_at_zero(art, tmp_path, capfd):
    """An exception inside the watchdog thread 0.3 s into the run (its clock raising OverflowError, as a
    timer of 1e300 s once did): the thread zeroes the outputs itself, the loop trips on its next tick
    (THREAD, zero codes) and the run stops with the failure named — the run does not go on unwatched, and
    nothing is printed."""
    board = SimBoard(q0=(0.29, 0.1))
    clock = _FailingInThread("redpar-watchdog", OverflowError("timeout value is too large"), 0.3)
    log = TickLog(tmp_path, capacity=3000)
    res = run_loop(art, board, LoopConfig(duration_s=2.0, handle_signals=False), clock=clock, log=log)
    data = read_log(tmp_path)
    _assert_stopped_on_the_thread(res, data, "redpar-watchdog", "OverflowError")
    # stopped soon after the failure 0.3 s in, not at the end of the 2 s run: in run time (ticks, a loaded
    # machine skips deadlines); the allowance is the watchdog's own period of checks and a busy scheduler
    t_trip = float(data["t_s"][-2])
    assert 0.3 <= t_trip < 1.5, t_trip
    assert board.applied_torque == (0.0, 0.0, 0.0) and board.latched
    assert capfd.readouterr().err == ""  # no thread traceback (threading.excepthook never ran)


def test_a_huge_watchdog_timeout_does_not_kill_the_thread():
    """The watchdog's sleep is bounded (MAX_WAIT_S): a 1e300 s timeout is a long wait, not an OverflowError
    in the thread; the thread stays alive, and stops within one bounded sleep."""
    fired = []
    wd = Watchdog(1e300, fired.append)
    wd.start()
    wd.arm(time.perf_counter())
    time.sleep(0.2)
    assert wd._thread.is_alive() and wd.error is None and not fired
    t = time.perf_counter()
    wd.stop()
    assert not wd._thread.is_alive() and time.perf_counter() - t < safety.MAX_WAIT_S + 0.5


def test_the_watchdog_reports_an_exception_in_its_thread():
    """Watchdog on its own: an exception in the thread ends it with ``error`` set and ``on_failure`` called
    with the thread's name and the exception."""
    seen = []

    def bad_clock():
        raise RuntimeError("clock gone")

    wd = Watchdog(0.05, lambda age: None, clock=bad_clock,
                  on_failure=lambda name, exc: seen.append((name, exc)))
    wd.start()
    wd.arm(0.0)
    wd._thread.join(2.0)
    assert not wd._thread.is_alive() and isinstance(wd.error, RuntimeError)
    assert seen == [("redpar-watchdog", wd.error)]


def test_a_failing_log_flusher_stops_the_run(art, tmp_path, monkeypatch, capfd):
    """The disk under the log fails: ``fdatasync`` raises EIO in the flusher thread at its first write-back
    (tick 250).  The run stops on the next tick with zero outputs, naming the flusher thread; the records
    written are all there (they are in the page cache), and the log's own close failure is recorded but
    does not hide the cause."""

    def eio(fd):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(log_module.os, "fdatasync", eio)
    board = SimBoard(q0=(0.29, 0.1))
    log = TickLog(tmp_path, capacity=3000)
    res = run_loop(art, board, LoopConfig(duration_s=2.0, handle_signals=False), log=log)
    data = read_log(tmp_path)
    _assert_stopped_on_the_thread(res, data, "redpar-log-flush", "OSError")
    assert 250 <= res.ticks < 1500 and data["n"] == res.ticks + 1
    assert any("closing the log failed" in e["detail"] for e in res.safety_events[:-1])
    assert board.applied_torque == (0.0, 0.0, 0.0)
    assert capfd.readouterr().err == ""


@pytest.mark.parametrize("thread", ["watchdog", "flusher"])
def test_a_failing_thread_is_exit_6_with_one_line_and_the_summary_says_so(artifact_file, tmp_path,
                                                                         monkeypatch, capsys, thread):
    """Through ``redpar deploy``: the watchdog thread's first call (its scheduler request) raising, or the
    flusher's fdatasync failing with EIO: exit 6, one stderr line naming the thread, and summary.json's
    ``thread_failure`` and stop reason."""
    if thread == "watchdog":
        def boom(self):
            raise OverflowError("timeout value is too large")

        monkeypatch.setattr(safety.Watchdog, "_set_priority", boom)
        name, words = "redpar-watchdog", "the watchdog thread failed (OverflowError"
    else:
        def eio(fd):
            raise OSError(errno.EIO, "Input/output error")

        monkeypatch.setattr(log_module.os, "fdatasync", eio)
        name, words = "redpar-log-flush", "flusher) thread failed (OSError"
    out = tmp_path / "run"
    code = cli_main(["deploy", "--artifact", str(artifact_file), "--duration", "2", "--out", str(out),
                     "--no-plots", *[a for f in UNSAFE for a in ("--allow-unsafe", f)]])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("redpar: ")]
    assert code == 6 and len(lines) == 1 and words in lines[0] and "Traceback" not in err, err
    s = json.loads((out / "summary.json").read_text())
    assert s["stop_reason"] == "safety" and s["thread_failure"].startswith(name)
    assert s["sim_final_torque_nm"] == [0.0, 0.0, 0.0] and s["ticks"] < 1500


@pytest.mark.skipif(not fifo_permitted(), reason="SCHED_FIFO not permitted (root or CAP_SYS_NICE)")
@pytest.mark.timing
def test_a_realtime_run_puts_the_log_flusher_just_below_the_loop(art, tmp_path):
    """With real time, the flusher thread runs SCHED_FIFO one below the loop (80 → 79): it holds the GIL
    around each fdatasync, and at normal priority a busy machine could deschedule it right then and keep the
    loop waiting for the GIL.  Seen from inside the run (its thread's own policy) and in the messages."""
    seen = {}
    log = TickLog(tmp_path, capacity=1000)

    def on_tick(k):
        if k == 300:
            tid = log._flusher.native_id
            seen["policy"] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)

    res = run_loop(art, SimBoard(q0=(0.29, 0.1)), LoopConfig(duration_s=0.5, handle_signals=False,
                                                          realtime=True), log=log, on_tick=on_tick)
    assert seen["policy"] == (os.SCHED_FIFO, 79), seen
    assert "log flusher: SCHED_FIFO priority 79" in res.realtime_messages, res.realtime_messages
