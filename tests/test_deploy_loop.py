"""The deploy loop's logic on the virtual clock: deadlines, overruns, stale reads, trips, faults, logging.

The board here is a kinematic fake (the encoders of a pose that moves as the test says) so that each test
controls exactly what the loop sees; the closed loop with the real simulated plant is in
test_deploy_realtime.py.
"""

from __future__ import annotations

import math
import os
import signal

import numpy as np
import pytest

import redpar  # noqa: F401
from redpar import _signals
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
from redpar.deploy.safety import CLOSURE, DRY_RUN, OVERRUN, SIGNAL, STALE
from redpar.errors import BoardError, InvalidInputError
from redpar.params import DriveParams
from tests.deploy_helpers import TEST_DISC

ZERO = [8192, 8192, 8192]


@pytest.fixture(scope="module")
def art():
    region = TEST_DISC
    return build_artifact(region=region, created_utc="2026-01-01T00:00:00Z")


class FakeBoard:
    """Encoders of the pose ``pose(t)``; records every write; optional read cost, glitch, exception,
    staleness.  The loop's warm-up (one read, then one zero write, before the first deadline) is not
    counted: read ``i`` and ``writes[i]`` are tick ``i``'s."""

    def __init__(self, art, clock, pose=lambda t: (0.25, 0.12), read_cost=2e-4, slow=None, glitch_at=None,
                 raise_at=None, stale_from=None, on=None):
        self.name = "fake"
        self.clock = clock
        self.pose = pose
        self.read_cost = read_cost
        self.slow = slow or {}
        self.glitch_at = glitch_at
        self.raise_at = raise_at
        self.stale_from = stale_from
        self.on = on or {}  # phase ("configure", "activate", "warm-up", "tick", "deactivate") -> callable
        self.counts = [0, 0, 0]
        self.configured = False
        self.active = False
        self.latched = True
        self.reads = 0
        self.warm = True  # until the warm-up's write
        self.writes: list[list[int]] = []
        self.zeroed = 0
        self.calls: list[str] = []
        self.ctrl = TickController(art)  # only for its encoder model

    def _hook(self, phase):
        if phase in self.on:
            self.on[phase]()

    def configure(self, art):
        self.calls.append("configure")
        self._hook("configure")
        self.configured = True

    def activate(self):
        self.calls.append("activate")
        self.active = True
        self.latched = False
        self._hook("activate")

    def read(self, now):
        i = self.reads
        if not self.warm:
            self.reads += 1
        if self.raise_at is not None and i == self.raise_at and not self.warm:
            raise BoardError("injected board failure")
        if i == 10 and not self.warm:
            self._hook("tick")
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
        out = list(ZERO) if self.latched else list(codes)
        if self.warm:
            self.warm = False
            self._hook("warm-up")
        else:
            self.writes.append(out)
        return out

    def zero_outputs(self):
        self.calls.append("zero")
        self.latched = True
        self.zeroed += 1

    def deactivate(self):
        self.calls.append("deactivate")
        self.active = False
        self._hook("deactivate")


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
    assert res.stop_reason == "fault" and isinstance(res.error, BoardError) and res.fault_source == "board"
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
    assert res.stale_reads == n_stale  # the summary's count: every stale read, each once
    assert board.writes[-1] == ZERO


def test_dry_run_writes_zero_and_logs_what_was_written(art, tmp_path):
    """Dry run: zero reaches the board; the log's codes are those written (zero, flagged DRY_RUN) and the
    law's command is kept in tau_cmd1..3."""
    clock = VirtualClock()
    board = FakeBoard(art, clock)
    log = TickLog(tmp_path, capacity=100)
    res = run_loop(art, board, LoopConfig(duration_s=0.02, dry_run=True, handle_signals=False), clock=clock,
                   log=log)
    data = read_log(tmp_path)
    assert res.ticks == 20 and all(w == ZERO for w in board.writes)
    assert np.all(data["flags"][:20].astype(int) & DRY_RUN)
    for i in (1, 2, 3):
        np.testing.assert_array_equal(data[f"code{i}"], 8192.0)
        np.testing.assert_array_equal(data[f"tau{i}"], 0.0)
    # the pose is 5 cm off target: the law commands a torque of at least 0.01 N·m on some joint
    assert np.max(np.abs(data["tau_cmd1"][:20])) + np.max(np.abs(data["tau_cmd2"][:20])) > 0.01


def test_closed_loop_on_simboard_virtual_clock(art, tmp_path):
    """SimBoard on the virtual clock: 2 s of closed loop, faster than real time; the SMC reaches the
    target."""
    clock = VirtualClock()
    board = SimBoard(clock=clock)
    log = TickLog(tmp_path, capacity=2100)
    res = run_loop(art, board, LoopConfig(duration_s=2.0, handle_signals=False), clock=clock, log=log)
    assert res.stop_reason == "completed" and res.ticks == 2000
    err = math.hypot(board.q[0] - 0.3, board.q[1] - 0.1)
    # within the friction band: error ≈ friction / (KβΛ) is sub-millimetre (docs/model.md §8)
    assert err < 1e-3
    assert board.applied_torque == (0.0, 0.0, 0.0) and board.latched
    data = read_log(tmp_path)
    assert abs(data["x"][-2] - 0.3) < 1e-3 and abs(data["y"][-2] - 0.1) < 1e-3


def test_percentiles_and_realtime_settings():
    p = percentiles(np.arange(1001.0))
    assert p == pytest.approx({"p50": 500.0, "p99": 990.0, "p999": 999.0, "max": 1000.0}, abs=1e-9)
    assert percentiles(np.zeros(0)) == {"p50": 0.0, "p99": 0.0, "p999": 0.0, "max": 0.0}
    before = os.sched_getaffinity(0)
    rt = RealtimeSettings(priority=1, cpu=min(before), lock_memory=False)
    msgs = rt.apply()
    try:
        assert any(m.startswith("affinity") for m in msgs) and any(m.startswith("scheduler") for m in msgs)
    finally:
        rt.undo()
    assert os.sched_getaffinity(0) == before
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


class _FailingLaw(TickController):
    """The SMC controller whose law raises at tick ``at``."""

    def __init__(self, art, at):
        super().__init__(art)
        self.at, self.k = at, 0

    def reset(self):
        super().reset()
        self.k = 0

    def step(self, r1, r2, r3, dt):
        self.k += 1
        if self.k == self.at + 1:
            raise ZeroDivisionError("injected law failure")
        return super().step(r1, r2, r3, dt)


def test_a_law_exception_is_a_controller_fault(art, tmp_path):
    clock = VirtualClock()
    board = FakeBoard(art, clock)
    log = TickLog(tmp_path, capacity=100)
    res = run_loop(art, board, LoopConfig(duration_s=0.05, handle_signals=False), clock=clock, log=log,
                   controller=_FailingLaw(art, at=20))
    assert res.stop_reason == "fault" and res.fault_source == "controller"
    assert isinstance(res.error, ZeroDivisionError) and res.ticks == 20
    assert board.latched and board.calls[-2:] == ["zero", "deactivate"]
    assert read_log(tmp_path)["n"] == 21


@pytest.mark.parametrize("phase, ticks", [("configure", 0), ("activate", 0), ("warm-up", 0), ("tick", 11),
                                          ("deactivate", 50)])
def test_a_signal_at_any_phase_ends_at_zero_with_its_name(art, tmp_path, phase, ticks):
    """SIGTERM (library mode: the run's handlers) during configure, activate, the warm-up, a tick's read or
    the teardown: the outputs are zeroed at once, the run ends there with stop reason SIGTERM and its final
    record flagged SIGNAL."""
    clock = VirtualClock()
    board = FakeBoard(art, clock, on={phase: lambda: signal.raise_signal(signal.SIGTERM)})
    log = TickLog(tmp_path, capacity=100)
    before = signal.getsignal(signal.SIGTERM)
    try:
        res = run_loop(art, board, LoopConfig(duration_s=0.05), clock=clock, log=log)
        assert _signals.requested() == signal.SIGTERM
    finally:
        _signals.clear()
    assert signal.getsignal(signal.SIGTERM) is before
    assert res.stop_reason == "SIGTERM" and res.ticks == ticks and res.error is None
    calls = board.calls
    assert board.latched and "deactivate" in calls and "zero" in calls
    if "activate" in calls:  # zeroed after the outputs went live
        assert len(calls) - 1 - calls[::-1].index("zero") > calls.index("activate")
    else:
        assert phase == "configure"  # a signal during configure: never activated
    data = read_log(tmp_path)
    assert data["n"] == ticks + 1
    assert int(data["flags"][-1]) & (SHUTDOWN | SIGNAL) == SHUTDOWN | SIGNAL
    if phase == "tick":  # the tick the signal arrived in wrote zero and says why
        assert int(data["flags"][10]) & SIGNAL and board.writes[10] == ZERO
        assert [data[f"code{i}"][10] for i in (1, 2, 3)] == ZERO and board.writes[9] != ZERO


@pytest.mark.parametrize("bad", [math.inf, math.nan, 1e308, -1.0, 0.0, True, "10"])
def test_loop_config_refuses_a_bad_duration(bad):
    with pytest.raises(InvalidInputError, match="duration_s"):
        LoopConfig(duration_s=bad)


def test_simboard_true_plant_drive_keeps_the_artifacts_conversions(art):
    """SimBoard(drive=...): the plant's drive (here: a 1 N·m torque limit) for the dynamics, the artifact's
    DAC calibration for what a code means."""
    clock = VirtualClock()
    board = SimBoard(clock=clock, drive=DriveParams(torque_limit=1.0, rotor_inertia=2e-6))
    board.configure(art)
    assert float(board.plant.drive.rotor_inertia) == 2e-6 and board.tau_limit == (1.0, 1.0, 1.0)
    assert board.dac.tpv == TickController(art).dac.tpv == (0.2, 0.2, 0.2)
    board.activate()
    # 16383 is +10 V: 2 N·m by the artifact's calibration, clipped at the plant's 1 N·m
    assert board.write([16383, 8192 + 4096, 8192]) == [16383, 12288, 8192]
    assert board.applied_torque == pytest.approx((1.0, 0.2 * 5.0, 0.0), abs=1e-12)
    board.zero_outputs()
    assert board.applied_torque == (0.0, 0.0, 0.0) and board.write([16383] * 3) == ZERO
    board.deactivate()


class _LeanBoard:
    """A board that allocates nothing per call: the counts of one pose, a fixed reply to writes."""

    name = "lean"

    def __init__(self, art, clock):
        c = TickController(art)
        self.raw = list(c.decoder.counts_for_angles(c.model.inverse_kinematics(0.29, 0.1)))
        self.counts = list(self.raw)
        self.clock, self.configured, self.latched = clock, False, True
        self.out = list(ZERO)

    def configure(self, art):
        self.configured = True

    def activate(self):
        self.latched = False

    def read(self, now):
        self.clock.advance(1e-4)
        return self.clock.now()

    def write(self, codes):
        self.out[0], self.out[1], self.out[2] = codes[0], codes[1], codes[2]
        return self.out

    def zero_outputs(self):
        self.latched = True

    def deactivate(self):
        self.latched = True


def test_no_memory_growth_per_tick(art, tmp_path):
    """Traced Python memory after tick 5000 is within 2 KiB of that after tick 500 (the timing arrays and
    the log are preallocated; a per-tick allocation that is kept would add ≥ 4500 objects)."""
    import tracemalloc

    clock = VirtualClock()
    board = _LeanBoard(art, clock)
    seen = {}

    def on_tick(k):
        if k in (500, 5000):
            seen[k] = tracemalloc.get_traced_memory()[0]

    log = TickLog(tmp_path, capacity=6000)
    tracemalloc.start()
    try:
        res = run_loop(art, board, LoopConfig(duration_s=5.01, handle_signals=False), clock=clock, log=log,
                       on_tick=on_tick)
    finally:
        tracemalloc.stop()
    assert res.stop_reason == "completed", res.safety_events
    assert abs(seen[5000] - seen[500]) < 2048, seen


def test_log_flush_is_asynchronous_and_close_writes_everything(tmp_path):
    """``flush()`` only wakes the log's flusher thread (fdatasync there, GIL released): it returns within
    microseconds however slow the disk; close() joins the thread, syncs and trims, and every record reads
    back in order."""
    import time

    from redpar.deploy.log import COLUMNS, TickLog, read_log

    log = TickLog(tmp_path, capacity=64)
    vals = [0.0] * len(COLUMNS)
    worst = 0.0
    for n in range(200):  # grows past the capacity three times
        vals[0], vals[1] = n + 1, 1e-3 * n
        log.append(*vals)
        if n % 50 == 49:
            t = time.perf_counter()
            log.flush()
            worst = max(worst, time.perf_counter() - t)
    time.sleep(0.05)  # let the flusher run once
    assert log._flusher.is_alive() and log.flush_error is None
    log.close()
    assert not log._flusher.is_alive()
    # 5 ms: two orders above an Event.set, far below one fdatasync on a loaded disk (measured 0.4–8 ms)
    assert worst < 5e-3
    data = read_log(tmp_path)
    assert data["n"] == 200 and list(data["seq"]) == [float(i + 1) for i in range(200)]
    assert (tmp_path / "log.bin").stat().st_size == 200 * 8 * len(COLUMNS)


def test_simboard_integrates_with_its_own_substeps_and_coarse_calls_for_a_stall(art):
    """The board's plant is :func:`redpar.sim.plant_step` with the board's ``substeps``: under a held torque
    of (0.3, −0.2, 0.1) N·m, a 2 ms interval (one nominal call) equals one plant step of 1 substep (to
    rounding, 1e-13) and differs from the same step with 4 substeps by far more (RK4's local error at
    h = 2 ms vs 0.5 ms); a 50 ms stall is then integrated in 7 calls (6 coarse calls of COARSE_FACTOR = 8
    periods, then 2 ms in one nominal call), not 25 or 50."""
    import jax.numpy as jnp

    from redpar import sim
    from redpar.deploy import sim_board as sb
    from redpar.params import PlantParams

    clock = VirtualClock(0.0)
    board = SimBoard(q0=(0.29, 0.1), qd0=(0.05, -0.03), friction_mode="none", substeps=1, clock=clock)
    board.configure(art)
    board.activate()
    tau = (0.3, -0.2, 0.1)
    board.write([board.dac.code(i, tau[i]) for i in range(3)])
    tau_held = np.array(board.applied_torque)  # the torque of the written codes (one code is ~0.3 mN·m)
    np.testing.assert_allclose(tau_held, tau, atol=1e-3)
    s0 = board.state.copy()
    clock.sleep_until(2e-3)
    board.read(clock.now())
    assert board.steps == 1
    plant = PlantParams(drive=art.drive, friction=board.friction)

    def ref(substeps):
        new = sim.plant_step(art.robot, plant, sim.PlantState(jnp.asarray(s0[:2]), jnp.asarray(s0[2:])),
                             jnp.asarray(tau_held), 2e-3, friction_mode="none", substeps=substeps)
        return np.concatenate([np.asarray(new.q), np.asarray(new.qd)])

    one, four = ref(1), ref(4)
    np.testing.assert_allclose(board.state, one, rtol=0, atol=1e-13)
    assert np.max(np.abs(one - four)) > 1e3 * np.max(np.abs(board.state - one)) + 1e-12
    clock.sleep_until(52e-3)
    board.read(clock.now())
    assert board.steps == 1 + 7 and sb.COARSE_FACTOR == 8
    board.deactivate()


def test_a_failing_deactivate_is_a_board_fault_after_zero_was_written(art, tmp_path):
    """``deactivate`` raising at the end of a completed run: the outputs were zeroed first, the run ends as
    a board fault naming the step that failed, and the log is complete."""

    def boom():
        raise BoardError("injected deactivate failure")

    res, board, log = _run(art, tmp_path, duration=0.03, on={"deactivate": boom})
    assert board.calls[-2:] == ["zero", "deactivate"] and board.latched
    assert res.stop_reason == "fault" and res.fault_source == "board" and isinstance(res.error, BoardError)
    assert res.safety_events[-1]["kind"] == "fault"
    assert res.safety_events[-1]["detail"] == "deactivate failed: injected deactivate failure"
    assert log["n"] == res.ticks + 1 == 31


def test_reset_makes_a_used_tick_controller_equal_to_a_fresh_one(art):
    """After ticks that moved every piece of state (counters, filter, pose, s, residual, torques, codes,
    flags), ``reset`` gives back exactly a new controller's observable state (the loop resets after its
    warm-up; a trip on the first tick then logs a fresh state, not the warm-up's)."""
    fresh = TickController(art)
    used = TickController(art)
    q = used.decoder.counts_for_angles(used.model.inverse_kinematics(0.26, 0.13))
    for k in range(5):
        used.step(q[0] + 3 * k, q[1] - 2 * k, q[2] + k, 1e-3)
    assert used.s1 != 0.0 and used.codes != fresh.codes and used.x != 0.0

    def state(c):
        return {k: v for k, v in vars(c).items()
                if isinstance(v, int | float | list | tuple) and k != "saturation_count"}

    used.reset()
    assert state(used) == state(fresh)
    # and that state is the documented one: zero codes, pose, velocity, s, residual and torques; no flags
    zero = [fresh.dac.zero_code] * 3
    assert used.codes == zero and used.flags == 0 and used.min_sin == 1.0
    names = ("x", "y", "vx", "vy", "s1", "s2", "residual", "tau_cmd1", "tau_cmd2", "tau_cmd3", "tau1", "tau2",
             "tau3", "theta1", "theta2", "theta3")
    assert {k: getattr(used, k) for k in names} == dict.fromkeys(names, 0.0)
    assert vars(used.filter) == vars(fresh.filter) and vars(used.decoder) == vars(fresh.decoder)


def test_velocity_filter_with_infinite_cutoff_is_the_backward_difference():
    from redpar.deploy.estimator import VelocityFilter

    f = VelocityFilter(math.inf)
    f.update(0.25, 0.125, 1e-3)  # primes
    assert f.update(0.25 + 2e-6, 0.125 - 1e-6, 1e-3) == pytest.approx((2e-3, -1e-3), rel=1e-9)
    assert f.update(0.25 + 2e-6, 0.125 - 1e-6, 2e-3) == (0.0, 0.0)  # no memory of the previous velocity
