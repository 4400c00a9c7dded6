"""The deploy loop's start-up order, its watchdog against a blocked read or write, and the log's truth.

Real time, on the shared test machine: each fault case runs about half a second.  The watchdog bound
checked is the one docs/deploy.md states — the outputs are zero within ``watchdog_s`` + 2 ms of the last
heartbeat — measured from the end of the last write before the stall (no later than the heartbeat, so
the measured figure is an upper bound of the true one).
"""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

import redpar  # noqa: F401
from redpar import _signals
from redpar.deploy import (
    ComediBoard,
    LoopConfig,
    SafetyLimits,
    SimBoard,
    TickController,
    TickLog,
    build_artifact,
    read_log,
    run_loop,
)
from redpar.deploy.loop import RealtimeSettings
from redpar.deploy.safety import CLOSURE, SHUTDOWN, SIGNAL, TRIP_MASK, WATCHDOG
from redpar.errors import BoardError
from tests.deploy_helpers import TEST_CREATED_UTC, TEST_DISC
from tests.fake_comedi import FakeComedi

ZERO = 8192
#: Watchdog timeout of these runs: longer than the shared machine's usual scheduling hiccups (a few ms),
#: shorter than the 150 ms start-up and the 300 ms blocks below.
WATCHDOG_S = 0.1
#: The stated bound: zero within the timeout + 2 ms of the last heartbeat.
BOUND_S = WATCHDOG_S + 2e-3
BLOCK_MS = 300.0
LIMITS = SafetyLimits(torque_nm=(2.0, 2.0, 2.0), watchdog_s=WATCHDOG_S, stale_after_s=0.05,
                      max_stale_reads=20, min_sin_alpha=0.3)


@pytest.fixture(scope="module")
def art():
    return build_artifact(region=TEST_DISC, limits=LIMITS, created_utc=TEST_CREATED_UTC)


@pytest.fixture()
def dev(tmp_path):
    p = tmp_path / "comedi0"
    p.write_text("")
    return str(p)


class TimedSimBoard(SimBoard):
    """SimBoard noting when each write returned (never later than the loop's heartbeat after it)."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.write_done: list[float] = []

    def write(self, codes):
        out = super().write(codes)
        self.write_done.append(self.clock.now())
        return out


class _HoldLock(threading.Thread):
    """Holds ``lock`` for ``hold_s`` (a read or write of the board blocks meanwhile)."""

    def __init__(self, lock, hold_s):
        super().__init__(daemon=True)
        self.lock, self.hold_s, self.held = lock, hold_s, threading.Event()

    def run(self):
        with self.lock:
            self.held.set()
            time.sleep(self.hold_s)

    def begin(self):
        self.start()
        self.held.wait(1.0)


class _StallingController:
    """A TickController whose step ``at`` makes the board's lock busy for the write that follows."""

    def __init__(self, art, board, at):
        self.inner, self.board, self.at, self.k = TickController(art), board, at, 0
        self.zero_codes = self.inner.zero_codes

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self):
        self.inner.reset()
        self.k = 0

    def step(self, r1, r2, r3, dt):
        flags = self.inner.step(r1, r2, r3, dt)
        if self.k == self.at:
            _HoldLock(self.board._lock, BLOCK_MS * 1e-3).begin()
        self.k += 1
        return flags


def _attempts(run_once, tries=3):
    """``run_once() -> (injected, value)`` up to ``tries`` times, until the fault was injected: on this
    shared machine a run can stop on its own (a scheduling stall trips a guard) before the injection
    point; such a run must still end at zero, which ``run_once`` asserts, and is retried."""
    stops = []
    for _ in range(tries):
        injected, value = run_once()
        if injected:
            return value
        stops.append(getattr(value, "stop_reason", value))
    pytest.fail(f"the fault was never injected: every run stopped before it ({stops})")


def _cfg(**kw):
    """A real-time-clock run; the watchdog thread asks for SCHED_FIFO (granted to root, as in CI; else it
    runs at normal priority, whose wake-up on a loaded machine its 5 ms spin lead absorbs)."""
    return LoopConfig(duration_s=kw.pop("duration_s", 0.6), handle_signals=False, watchdog_priority=90, **kw)


# ---------------------------------------------------------------------- start-up order
@pytest.mark.timing
@pytest.mark.parametrize("mode", ["granted", "mocked-150ms"])
def test_realtime_start_then_all_ticks_without_a_watchdog_trip(art, mode, monkeypatch):
    """Real time requested on the SimBoard: the settings (here, as root, really applied — or mocked to take
    150 ms, longer than the 100 ms watchdog) come before the watchdog is armed, so the run completes."""
    if mode == "mocked-150ms":
        def slow_apply(self):
            time.sleep(0.15)
            self.messages.append("mocked: 150 ms")
            return self.messages

        monkeypatch.setattr(RealtimeSettings, "apply", slow_apply)
    elif os.geteuid() != 0:
        pytest.skip("SCHED_FIFO and mlockall need root or the rtprio/memlock limits")
    for _ in range(3):  # the old order tripped at tick 0, every time; a later stall of this shared machine
        res = run_loop(art, SimBoard(q0=(0.29, 0.1)), _cfg(duration_s=0.3, realtime=True))
        if res.stop_reason == "completed":
            break
        assert res.ticks > 1 and all(e["tick"] > 0 for e in res.safety_events), res.safety_events
    assert res.stop_reason == "completed", res.safety_events
    assert res.safety_events == [] and np.isnan(res.watchdog_zeroed_at_s)
    assert res.ticks + res.missed == 300  # every period was ticked or counted as missed
    assert res.realtime_apply_s >= (0.15 if mode == "mocked-150ms" else 0.0)
    assert res.startup_s >= res.realtime_apply_s
    assert abs(res.wall_s - 0.3) < 0.05  # measured: the 300th deadline is 0.299 s after the first
    if mode == "granted":
        msgs = " ".join(res.realtime_messages)
        assert "SCHED_FIFO priority 80" in msgs and "mlockall(MCL_CURRENT | MCL_FUTURE) done" in msgs, msgs
        print(f"realtime settings applied in {res.realtime_apply_s * 1e3:.1f} ms: {res.realtime_messages}")
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # undone


# ---------------------------------------------------------------------- watchdog: SimBoard

def _assert_one_watchdog_event(res):
    """One watchdog event whose detail is the watchdog's own account (how long without a tick, how zeroed)."""
    wd = [e for e in res.safety_events if "watchdog" in e["kind"].split("+")]
    assert len(wd) == 1, res.safety_events
    assert wd[0]["detail"].startswith("no tick for "), wd[0]
    assert "outputs zeroed by the watchdog thread" in wd[0]["detail"], wd[0]


def _assert_sim_zeroed_in_time(res, board, last_write):
    assert res.stop_reason == "watchdog", res.safety_events
    _assert_one_watchdog_event(res)
    zero = min(t for t in board.zero_times if t > last_write)
    assert WATCHDOG_S <= zero - last_write <= BOUND_S, (zero - last_write, res.watchdog_zero_after_beat_s)
    # the summary's time is measured after the zero write returned, never before
    assert WATCHDOG_S <= res.watchdog_zero_after_beat_s <= BOUND_S
    # nothing but zero reached the plant after the latch
    assert all(tau == (0.0, 0.0, 0.0) for t, tau in board.torque_events if t >= zero)
    assert board.applied_torque == (0.0, 0.0, 0.0)


def test_sim_read_blocked_300ms_is_zeroed_within_the_bound(art):
    def once():
        board = TimedSimBoard(q0=(0.29, 0.1))
        mark = {}

        def on_tick(k):
            if k == 100:
                mark["last_write"] = board.write_done[-1]
                _HoldLock(board._lock, BLOCK_MS * 1e-3).begin()  # the next read waits for the plant's lock

        res = run_loop(art, board, _cfg(), on_tick=on_tick)
        assert board.applied_torque == (0.0, 0.0, 0.0)
        return "last_write" in mark, (res, board, mark.get("last_write"))

    res, board, last_write = _attempts(once)
    _assert_sim_zeroed_in_time(res, board, last_write)
    # tick 101's read waited for the lock; it then runs and is logged with WATCHDOG (102 ticks) — unless
    # the robot, coasting 100 ms on the last torque, left the reachable workspace (a board fault: 101)
    assert res.ticks in (101, 102), res.safety_events


def test_sim_write_blocked_300ms_is_zeroed_within_the_bound(art):
    def once():
        board = TimedSimBoard(q0=(0.29, 0.1))
        ctrl = _StallingController(art, board, at=100)
        res = run_loop(art, board, _cfg(), controller=ctrl)
        assert board.applied_torque == (0.0, 0.0, 0.0)
        return ctrl.k > 100, (res, board)

    res, board = _attempts(once)
    last_write = board.write_done[100]  # tick 99's write (write_done[0] is the warm-up's)
    _assert_sim_zeroed_in_time(res, board, last_write)
    assert board.written == [ZERO] * 3  # the blocked write found the latch and wrote zero
    assert res.ticks == 101


# ---------------------------------------------------------------------- watchdog: fake comedi
def _comedi(art, dev):
    fake = FakeComedi()
    c = TickController(art)
    preload = c.decoder.counts_for_angles(c.model.inverse_kinematics(0.29, 0.1))
    return fake, ComediBoard(device=dev, preload=preload, comedi_module=fake)


def _zero_after(fake, t):
    """The first all-channels zero written on the zero handle (index 1) after ``t``: when its last channel
    was stored."""
    zs = [(tt, ch) for tt, h, ch, code in fake.ao_history if h == 1 and tt > t and code == ZERO]
    return zs[2][0]


def _comedi_blocked(art, dev, what):
    def once():
        fake, board = _comedi(art, dev)
        # read 0 and the first write triple are the warm-up's: tick 100's read or channel-0 write blocks
        blk = fake.block_reads(BLOCK_MS, after=101) if what == "read" else fake.block_writes(BLOCK_MS,
                                                                                            after=3 * 101)
        res = run_loop(art, board, _cfg())
        assert fake.ao[:3] == [ZERO] * 3 and not fake.is_open
        return bool(blk.started), (res, fake, blk)

    res, fake, blk = _attempts(once)
    assert res.stop_reason == "watchdog", res.safety_events
    _assert_one_watchdog_event(res)
    last_write = max(t for t, h, _, _ in fake.ao_history if h == 0 and t < blk.started[0])
    zero = _zero_after(fake, last_write)
    assert WATCHDOG_S <= zero - last_write <= BOUND_S, zero - last_write
    assert zero < blk.ended[0]  # during the block
    return [(t, h, ch, code) for t, h, ch, code in fake.ao_history if t > zero]


def test_comedi_read_blocked_300ms_is_zeroed_within_the_bound(art, dev):
    after = _comedi_blocked(art, dev, "read")
    assert after and all(code == ZERO for _, _, _, code in after)  # nothing but zero after the zero


def test_comedi_write_blocked_300ms_is_zeroed_and_the_in_flight_code_undone(art, dev):
    """The write of channel 0 blocks inside the driver call with a non-zero code.  The watchdog writes zero
    on the zero handle during the block; when the stale call returns, the board writes zero on that
    channel at once, and every later write is zero."""
    after = _comedi_blocked(art, dev, "write")
    stale = [a for a in after if a[3] != ZERO]
    # only the call that was already in flight can land a non-zero code, once, on its channel, and the
    # board's very next AO write undoes it (same channel, zero) within 1 ms
    assert len(stale) <= 1, stale
    if stale:
        i = after.index(stale[0])
        assert after[i + 1][2:] == (stale[0][2], ZERO) and after[i + 1][0] - stale[0][0] < 1e-3, after[:4]
        assert all(code == ZERO for _, _, _, code in after[i + 1:])


# ---------------------------------------------------------------------- the log is the truth
def _tick_writes(fake):
    """The codes the loop's handle received, one triple per write call (the warm-up's first)."""
    w = [code for _, h, _, code in fake.ao_history if h == 0]
    triples = [w[i:i + 3] for i in range(0, len(w), 3)]
    return triples[1:]


def _check_log_matches_hardware(data, fake, stop_flag):
    ticks = (data["flags"].astype(int) & SHUTDOWN) == 0
    logged = np.c_[data["code1"], data["code2"], data["code3"]][ticks].astype(int).tolist()
    received = _tick_writes(fake)
    assert logged == received[: len(logged)], "log codes differ from the fake board's"
    flags = data["flags"][ticks].astype(int)
    last = int(flags[-1])
    assert last & stop_flag and logged[-1] == [ZERO] * 3
    # a record whose codes are zero while the law asked for torque says why
    cmd = np.abs(np.c_[data["tau_cmd1"], data["tau_cmd2"], data["tau_cmd3"]][ticks]).max(axis=1)
    zero_rows = np.all(np.asarray(logged) == ZERO, axis=1) & (cmd > 1e-3)
    assert np.all(flags[zero_rows] & (TRIP_MASK | SIGNAL)), flags[zero_rows]
    assert any(row != [ZERO] * 3 for row in logged[:-1])  # torque was commanded before the stop
    # the final (shutdown) record: zero codes, flagged SHUTDOWN and, for a latch or a signal, what stopped it
    shutdown = int(data["flags"][-1])
    assert shutdown == SHUTDOWN | (stop_flag if stop_flag in (WATCHDOG, SIGNAL) else 0), (shutdown, stop_flag)
    assert [int(data[f"code{i}"][-1]) for i in (1, 2, 3)] == [ZERO] * 3


def test_log_codes_are_what_the_board_received_signal_watchdog_trip(art, dev, tmp_path):
    runs = iter(range(100))

    def once(inject, cfg, stop_flag):
        fake, board = _comedi(art, dev)
        out = tmp_path / f"run{next(runs)}"
        mark = {}

        def on_tick(k):
            if k == 40:
                mark["k"] = k
                inject(fake)

        try:
            res = run_loop(art, board, cfg, log=TickLog(out, 1000), on_tick=on_tick)
        finally:
            _signals.clear()
        assert fake.ao[:3] == [ZERO] * 3
        if "k" in mark:
            _check_log_matches_hardware(read_log(out), fake, stop_flag)
        return "k" in mark, res

    # a signal (library mode): the handler zeroes at once; the next tick is logged SIGNAL with zeros
    res = _attempts(lambda: once(lambda f: signal.raise_signal(signal.SIGINT),
                                 LoopConfig(duration_s=0.3, watchdog_priority=90), SIGNAL))
    assert res.stop_reason == "SIGINT" and res.ticks == 42
    # a watchdog latch during a blocked read (tick 41's): that tick is logged WATCHDOG with zeros
    res = _attempts(lambda: once(lambda f: f.block_reads(BLOCK_MS), _cfg(), WATCHDOG))
    assert res.stop_reason == "watchdog" and res.ticks == 42
    # a trip: an encoder jumps, the closure guard trips, zero is written that tick
    res = _attempts(lambda: once(lambda f: f.counter.__setitem__(1, f.counter[1] + 5000), _cfg(), CLOSURE))
    assert res.stop_reason == "safety" and res.ticks == 42


class _ReadHangsThenFails(TimedSimBoard):
    """A read that hangs ``BLOCK_MS`` inside the driver and then fails (a board that dies mid-read): no tick
    completes after the hang, so only the watchdog thread saw it."""

    def __init__(self, at, **kw):
        super().__init__(**kw)
        self.at, self.reads = at, 0

    def read(self, now):
        self.reads += 1
        if self.reads == self.at:
            time.sleep(BLOCK_MS * 1e-3)
            raise BoardError("injected: the board died during a hung read")
        return super().read(now)


def test_a_hung_read_that_then_fails_is_reported_by_the_watchdog_and_as_the_fault(art):
    """The watchdog zeroes during the hang and its account is the run's watchdog event (no tick saw the
    latch); the read's failure is recorded as the fault; the stop reason is the watchdog."""

    def once():
        board = _ReadHangsThenFails(at=101, q0=(0.29, 0.1))
        res = run_loop(art, board, _cfg())
        assert board.applied_torque == (0.0, 0.0, 0.0)
        return board.reads >= 101, (res, board)

    res, board = _attempts(once)
    assert res.stop_reason == "watchdog" and isinstance(res.error, BoardError), res.safety_events
    kinds = [e["kind"] for e in res.safety_events]
    assert kinds == ["fault", "watchdog"], res.safety_events
    assert "injected: the board died during a hung read" in res.safety_events[0]["detail"]
    _assert_one_watchdog_event(res)
    assert WATCHDOG_S <= res.watchdog_zero_after_beat_s <= BOUND_S
