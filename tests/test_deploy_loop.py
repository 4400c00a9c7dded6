"""The deploy loop's logic on the virtual clock: deadlines, overruns, stale reads, trips, faults, logging.

The board here is a kinematic fake (the encoders of a pose that moves as the test says) so that each test
controls exactly what the loop sees; the closed loop with the real simulated plant is in
test_deploy_realtime.py.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

import redpar  # noqa: F401
from redpar.deploy import (
    SHUTDOWN,
    LoopConfig,
    SimBoard,
    TickController,
    TickLog,
    VirtualClock,
    build_artifact,
    read_log,
    run_loop,
)
from redpar.deploy.loop import RealtimeSettings, percentiles
from redpar.deploy.safety import CLOSURE, DRY_RUN, OVERRUN, STALE
from redpar.errors import BoardError
from tests.deploy_helpers import TEST_DISC

ZERO = [8192, 8192, 8192]


@pytest.fixture(scope="module")
def art():
    region = TEST_DISC
    return build_artifact(region=region, created_utc="2026-01-01T00:00:00Z")


class FakeBoard:
    """Encoders of the pose ``pose(t)``; records every write; optional read cost, glitch, exception,
    staleness."""

    def __init__(self, art, clock, pose=lambda t: (0.25, 0.12), read_cost=2e-4, slow=None, glitch_at=None,
                 raise_at=None, stale_from=None):
        self.name = "fake"
        self.clock = clock
        self.pose = pose
        self.read_cost = read_cost
        self.slow = slow or {}
        self.glitch_at = glitch_at
        self.raise_at = raise_at
        self.stale_from = stale_from
        self.counts = [0, 0, 0]
        self.configured = False
        self.active = False
        self.latched = True
        self.reads = 0
        self.writes: list[list[int]] = []
        self.zeroed = 0
        self.calls: list[str] = []
        self.ctrl = TickController(art)  # only for its encoder model

    def configure(self, art):
        self.calls.append("configure")
        self.configured = True

    def activate(self):
        self.calls.append("activate")
        self.active = True
        self.latched = False

    def read(self, now):
        i = self.reads
        self.reads += 1
        if self.raise_at is not None and i == self.raise_at:
            raise BoardError("injected board failure")
        t = self.clock.now()
        x, y = self.pose(t)
        r = list(self.ctrl.decoder.counts_for_angles(self.ctrl.model.inverse_kinematics(x, y)))
        if self.glitch_at is not None and i >= self.glitch_at:
            r[1] = (r[1] + 5000) & 0xFFFFFF  # one encoder jumps (a slip or a glitch)
        self.counts[:] = r
        self.clock.advance(self.read_cost + self.slow.get(i, 0.0))
        if self.stale_from is not None and i >= self.stale_from:
            return t - 0.01  # a sample from 10 ms ago
        return t

    def write(self, codes):
        self.writes.append(list(ZERO) if self.latched else list(codes))

    def zero_outputs(self):
        self.calls.append("zero")
        self.latched = True
        self.zeroed += 1

    def deactivate(self):
        self.calls.append("deactivate")
        self.active = False


def _run(art, tmp_path, duration=0.2, **kw):
    clock = VirtualClock(100.0)
    board = FakeBoard(art, clock, **kw)
    log = TickLog(tmp_path, capacity=1000)
    res = run_loop(art, board, LoopConfig(duration_s=duration, handle_signals=False), clock=clock, log=log)
    return res, board, read_log(tmp_path)


def test_absolute_deadlines_no_drift_and_overrun_skips(art, tmp_path):
    """Deadlines stay on the grid t0 + kT; a 2.5 ms read is an overrun that skips 2 periods."""
    res, board, log = _run(art, tmp_path, slow={50: 2.5e-3})
    ticks = log["flags"].astype(int) & SHUTDOWN == 0
    dl = log["deadline_s"][ticks]
    k = np.rint(dl / 1e-3)
    np.testing.assert_allclose(dl, k * 1e-3, atol=1e-9)  # on the grid (virtual clock: no jitter)
    assert res.overruns == 1 and res.missed == 2
    assert res.ticks == 200 - 2
    assert np.all(np.diff(k)[:49] == 1) and np.diff(k)[50] == 3
    assert log["flags"][51].astype(int) & OVERRUN
    np.testing.assert_allclose(log["lateness_us"][ticks], 0.0, atol=1e-6)
    assert res.stop_reason == "completed"
    assert board.calls[:2] == ["configure", "activate"] and board.calls[-2:] == ["zero", "deactivate"]


def test_log_complete_and_final_zero(art, tmp_path):
    res, board, log = _run(art, tmp_path, duration=0.05)
    assert log["n"] == res.ticks + 1 == 51
    np.testing.assert_array_equal(log["seq"], np.arange(1, 52))
    last = log["flags"][-1].astype(int)
    assert last & SHUTDOWN and [log[f"code{i}"][-1] for i in (1, 2, 3)] == ZERO
    assert [log[f"tau{i}"][-1] for i in (1, 2, 3)] == [0.0, 0.0, 0.0]
    # the loop really commanded torque before the end (the pose is 5 cm off target)
    assert any(w != ZERO for w in board.writes)
    assert board.zeroed >= 1 and board.latched


def test_encoder_glitch_trips_on_that_tick(art, tmp_path):
    res, board, log = _run(art, tmp_path, glitch_at=30)
    assert res.stop_reason == "safety" and res.ticks == 31
    assert "encoder_closure" in res.safety_events[-1]["kind"] and res.safety_events[-1]["tick"] == 30
    assert board.writes[30] == ZERO and board.writes[29] != ZERO
    assert log["flags"][30].astype(int) & CLOSURE
    assert log["n"] == 32 and log["flags"][-1].astype(int) & SHUTDOWN  # complete up to the fault


def test_board_exception_is_a_fault_with_zero_outputs(art, tmp_path):
    res, board, log = _run(art, tmp_path, raise_at=40)
    assert res.stop_reason == "fault" and isinstance(res.error, BoardError)
    assert res.ticks == 40 and log["n"] == 41
    assert "injected board failure" in res.safety_events[-1]["detail"]
    assert board.calls[-2:] == ["zero", "deactivate"]
    np.testing.assert_array_equal(log["seq"][:40], np.arange(1, 41))


def test_stale_reads_trip_after_the_limit(art, tmp_path):
    res, board, log = _run(art, tmp_path, stale_from=20)
    n_stale = art.limits.max_stale_reads
    assert res.stop_reason == "safety" and res.ticks == 20 + n_stale
    assert res.safety_events[-1]["kind"] == "stale_read"
    flags = log["flags"].astype(int)
    assert all(flags[20 + j] & STALE for j in range(n_stale)) and not flags[19] & STALE
    assert board.writes[-1] == ZERO


def test_dry_run_writes_zero_but_logs_the_command(art, tmp_path):
    clock = VirtualClock()
    board = FakeBoard(art, clock)
    log = TickLog(tmp_path, capacity=100)
    res = run_loop(art, board, LoopConfig(duration_s=0.02, dry_run=True, handle_signals=False), clock=clock,
                   log=log)
    data = read_log(tmp_path)
    assert res.ticks == 20 and all(w == ZERO for w in board.writes)
    assert np.all(data["flags"][:20].astype(int) & DRY_RUN)
    assert np.any(data["code1"][:20] != 8192)  # the computed (not written) codes


def test_closed_loop_on_simboard_virtual_clock(art, tmp_path):
    """SimBoard on the virtual clock: 2 s of closed loop, faster than real time; the SMC reaches the
    target."""
    clock = VirtualClock()
    board = SimBoard(clock=clock)
    log = TickLog(tmp_path, capacity=2100)
    res = run_loop(art, board, LoopConfig(duration_s=2.0, handle_signals=False), clock=clock, log=log)
    assert res.stop_reason == "completed" and res.ticks == 2000
    err = math.hypot(board.q[0] - 0.3, board.q[1] - 0.1)
    # within the friction band: error ≈ friction / (KβΛ) is sub-millimetre (SPEC.md §8)
    assert err < 1e-3
    assert board.applied_torque == (0.0, 0.0, 0.0) and board.latched
    data = read_log(tmp_path)
    assert abs(data["x"][-2] - 0.3) < 1e-3 and abs(data["y"][-2] - 0.1) < 1e-3


def test_percentiles_and_realtime_settings():
    p = percentiles(np.arange(1001.0))
    assert p == pytest.approx({"p50": 500.0, "p99": 990.0, "p999": 999.0, "max": 1000.0}, abs=1e-9)
    assert percentiles(np.zeros(0))["max"] == 0.0
    before = os.sched_getaffinity(0)
    rt = RealtimeSettings(priority=1, cpu=min(before), lock_memory=False)
    msgs = rt.apply()
    try:
        assert any(m.startswith("affinity") for m in msgs) and any(m.startswith("scheduler") for m in msgs)
    finally:
        rt.undo()
    assert os.sched_getaffinity(0) == before
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
