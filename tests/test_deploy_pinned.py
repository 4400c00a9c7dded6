"""Deploy behaviours pinned against hand-made and mutmut mutations: each test fails on a one-token change of
the code it names (see docs/mutation.md).

- every joint's DAC code uses its own amplifier calibration (torque_per_volt differs per joint);
- the speed guard compares a speed with a speed (a steady 1.3 m/s under a 1.5 m/s limit runs, 1.6 trips);
- the singularity flag trips: zero codes on that tick and the loop stops;
- the content hash does not depend on key order (canonical JSON, known answer);
- a hardware profile that differs in any one calibration field is refused, naming it;
- a Comedi write still in the driver when the outputs are latched is undone with zero on that channel;
- the scalar mirror's in-plane gravity matches the JAX model's (both components);
- a watchdog that never fired reports no stall age; a log flushed every tick is a valid setting; the
  Comedi board's default device is ``/dev/comedi0``.

Everything goes through the public deploy API (artifact → board protocol → run_loop → log), on the virtual
clock with a kinematic board, so the tests are exact and fast.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import redpar  # noqa: F401
from redpar import control
from redpar import model_jax as mj
from redpar.deploy import (
    ComediBoard,
    HardwareProfile,
    LoopConfig,
    SimBoard,
    TickController,
    TickLog,
    VirtualClock,
    Watchdog,
    build_artifact,
    content_hash,
    default_region,
    load_artifact,
    read_log,
    run_loop,
    save_artifact,
)
from redpar.deploy.artifact import canonical_json
from redpar.deploy.estimator import EncoderDecoder
from redpar.deploy.log import COLUMNS as LOG_COLUMNS
from redpar.deploy.loop import RealtimeSettings
from redpar.deploy.model_np import ScalarModel, TickGains, TickTarget
from redpar.deploy.runlock import LOCK_NAME, RunLock, RunLocked
from redpar.deploy.runner import deploy, summarize
from redpar.deploy.safety import CLOSURE, SHUTDOWN, SINGULAR, TRIP_MASK, VELOCITY, SafetyLimits
from redpar.errors import ArtifactError, BoardError, InvalidInputError
from redpar.params import DriveParams, RobotParams, SMCGains
from tests.deploy_helpers import CENTROID, TEST_CREATED_UTC, TEST_DISC
from tests.fake_comedi import FakeComedi

ZERO = [8192, 8192, 8192]
PAPER = RobotParams.paper()


class KinematicBoard:
    """The encoders of the pose ``pose(t)`` (exact IK, mid-count rounding); records every write.  The
    loop's warm-up write before the first deadline is not recorded: ``writes[i]`` is tick ``i``'s."""

    def __init__(self, art, clock, pose):
        self.name = "kinematic"
        self.clock = clock
        self.pose = pose
        self.counts = [0, 0, 0]
        self.configured = False
        self.latched = True
        self.warm = True
        self.writes: list[list[int]] = []
        self.model = ScalarModel(art.robot)
        self.encoder = EncoderDecoder(art.drive, bits=art.counter_bits)

    def configure(self, art):
        self.configured = True

    def activate(self):
        self.latched = False

    def read(self, now):
        t = self.clock.now()
        self.counts[:] = self.encoder.counts_for_angles(self.model.inverse_kinematics(*self.pose(t)))
        self.clock.advance(1e-4)
        return t

    def write(self, codes):
        out = list(ZERO) if self.latched else list(codes)
        if self.warm:
            self.warm = False
        else:
            self.writes.append(out)
        return out

    def zero_outputs(self):
        self.latched = True

    def deactivate(self):
        self.latched = True


def _run(art, tmp_path, pose, duration):
    clock = VirtualClock(10.0)
    board = KinematicBoard(art, clock, pose)
    log = TickLog(tmp_path, capacity=int(duration * 1000) + 16)
    res = run_loop(art, board, LoopConfig(duration_s=duration, handle_signals=False, watchdog=False),
                   clock=clock, log=log)
    return res, board, read_log(tmp_path)


# --------------------------------------------------------------------------- DAC codes per joint

TPV = (0.2, 0.1, 0.2)  # N·m/V: joint 2's amplifier has half the gain of the others


@pytest.fixture(scope="module")
def art_tpv():
    # K = 4 N: with joint 2's full scale 10 V × 0.1 N·m/V = 1 N·m the torque reserve of the region is halved
    return build_artifact(drive=DriveParams(torque_per_volt=TPV), gains=SMCGains(lam=7.5, k=4.0, beta=40.0),
                          region=TEST_DISC, created_utc=TEST_CREATED_UTC)


def test_each_joint_code_uses_its_own_torque_per_volt(art_tpv, tmp_path):
    res, board, log = _run(art_tpv, tmp_path, lambda t: (0.25, 0.12), 0.03)
    assert res.stop_reason == "completed" and len(board.writes) == 30
    half, vrange = 8192, 10.0
    full_scale = [vrange * t for t in TPV]  # the torque each amplifier reaches at ±10 V [N·m]
    tau_max = [min(2.0, f) for f in full_scale]
    moved = 0
    for k, written in enumerate(board.writes):
        for i in range(3):
            tau = float(np.clip(log[f"tau_cmd{i + 1}"][k], -tau_max[i], tau_max[i]))
            want = half + round(tau * half / (vrange * TPV[i]))
            assert written[i] == want, (k, i, written, tau)
            # the voltage the amplifier sees produces the commanded torque to within one code (1.22 mV)
            volts = (written[i] - half) * vrange / half
            assert abs(volts * TPV[i] - tau) <= 0.5 * vrange / half * TPV[i] + 1e-12
            assert log[f"code{i + 1}"][k] == written[i]  # the log holds what was written
            # ... and the torque those codes stand for (quantised), float32 in the log
            assert log[f"tau{i + 1}"][k] == pytest.approx(volts * TPV[i], rel=1e-6, abs=1e-9)
            moved += abs(written[i] - half) > 50
    assert moved >= 30  # the commands are far from zero on most ticks and joints: the check has teeth


# --------------------------------------------------------------------------- the speed guard


@pytest.fixture(scope="module")
def art_speed():
    limits = SafetyLimits(torque_nm=(2.0, 2.0, 2.0), task_speed_m_s=1.5, min_sin_alpha=0.3)
    return build_artifact(region=TEST_DISC, limits=limits, created_utc=TEST_CREATED_UTC)


@pytest.mark.parametrize("speed, trips", [(1.3, False), (1.6, True)])
def test_speed_guard_compares_speeds(art_speed, tmp_path, speed, trips):
    """A steady straight motion along x through the centroid at ``speed`` m/s for 60 ms (from 48 mm left
    of it): the filtered velocity settles within ~10 ticks (a = 0.53 per tick at 100 Hz) to ``speed`` ±
    0.03 m/s (one count ≈ 45 µm per 1 ms tick, filtered), so 1.3 stays 0.2 m/s under the 1.5 m/s limit
    and 1.6 crosses it."""
    x0 = CENTROID[0] - 0.048

    def pose(t):
        return (x0 + speed * (t - 10.0), CENTROID[1])

    res, board, log = _run(art_speed, tmp_path, pose, 0.06)
    flags = log["flags"].astype(int)[:-1]  # without the final SHUTDOWN record
    if trips:
        assert res.stop_reason == "safety" and res.safety_events[-1]["kind"] == "velocity"
        first = int(np.argmax(flags & VELOCITY != 0))
        assert flags[first] & VELOCITY and 3 <= first <= 15  # after the filter's rise, not at once
        assert board.writes[first] == ZERO and len(board.writes) == first + 1
    else:
        assert res.stop_reason == "completed" and res.ticks == 60
        assert not np.any(flags & TRIP_MASK)
        v = np.hypot(log["vx"][30:60], log["vy"][30:60])
        np.testing.assert_allclose(v, speed, atol=0.03)  # really at 1.3 m/s, not standing still


# --------------------------------------------------------------------------- the closure guard, per arm


@pytest.mark.parametrize("joint", [0, 1, 2])
def test_an_encoder_slip_on_any_joint_trips_the_closure_guard(art_speed, tmp_path, joint):
    """From tick 20 one joint's counter reads 120 counts high (a slip: 120 × 0.25 mrad at the joint moves
    that arm's elbow by ≈ 6 mm; the forward kinematics spreads it over the three closures, whose largest
    residual goes from 8 µm to 1.4–2.3 mm, above the 1 mm limit): the loop trips on that tick with zero
    codes, whichever arm it is."""
    clock = VirtualClock(10.0)
    board = KinematicBoard(art_speed, clock, lambda t: (0.25, 0.12))
    read = board.read

    def slipped(now):
        t = read(now)
        if len(board.writes) >= 20:
            board.counts[joint] = (board.counts[joint] + 120) & 0xFFFFFF
        return t

    board.read = slipped
    log = TickLog(tmp_path, capacity=100)
    res = run_loop(art_speed, board, LoopConfig(duration_s=0.05, handle_signals=False, watchdog=False),
                   clock=clock, log=log)
    data = read_log(tmp_path)
    assert res.stop_reason == "safety" and res.ticks == 21
    assert "encoder_closure" in res.safety_events[-1]["kind"].split("+")  # (the jump is fast, too)
    assert int(data["flags"][20]) & CLOSURE and not int(data["flags"][19]) & CLOSURE
    assert board.writes[20] == ZERO and board.writes[19] != ZERO
    assert data["residual_m"][20] > 1e-3 > data["residual_m"][19]


# --------------------------------------------------------------------------- the singularity trip


def test_singular_flag_trips_with_zero_codes(tmp_path):
    # min|sin α| 0.95 (allowed by the envelope: above the region's certified 0.3) is above every pose's
    # margin near the centroid, so the guard fires on the first tick while every other guard is quiet
    limits = SafetyLimits(torque_nm=(2.0, 2.0, 2.0), min_sin_alpha=0.95)
    art = build_artifact(region=TEST_DISC, limits=limits, created_utc=TEST_CREATED_UTC)
    res, board, log = _run(art, tmp_path, lambda t: (0.25, 0.12), 0.05)
    assert res.stop_reason == "safety" and res.ticks == 1
    assert res.safety_events[-1]["kind"] == "singular"
    assert board.writes == [ZERO]
    flags = int(log["flags"][0])
    assert flags & SINGULAR and [log[f"code{i}"][0] for i in (1, 2, 3)] == ZERO
    assert 0.3 < log["min_sin_alpha"][0] < 0.95  # the pose itself is regular: only the guard acted


# --------------------------------------------------------------------------- the hash


def test_canonical_json_known_answer():
    doc = {"b": 1, "a": [1.5, {"d": None, "c": "é"}], "e": 1e-3}
    text = '{"a":[1.5,{"c":"\\u00e9","d":null}],"b":1,"e":0.001}'
    assert canonical_json(doc) == text
    assert content_hash({**doc, "content_hash": {"value": "x"}}) == hashlib.sha256(text.encode()).hexdigest()
    with pytest.raises(ValueError):
        canonical_json({"x": math.nan})


def _reorder(obj):
    """The same JSON value with every object's keys in reverse order."""
    if isinstance(obj, dict):
        return {k: _reorder(obj[k]) for k in reversed(list(obj))}
    if isinstance(obj, list):
        return [_reorder(v) for v in obj]
    return obj


def test_hash_survives_reordered_keys(tmp_path):
    art = build_artifact(region=TEST_DISC, created_utc=TEST_CREATED_UTC)
    path = tmp_path / "controller.json"
    text = json.dumps(_reorder(dict(art.doc)), indent=1)
    assert text.index('"content_hash"') < text.index('"schema_version"')  # really reordered
    path.write_text(text)
    assert load_artifact(path).content_hash == art.content_hash


# --------------------------------------------------------------------------- the hardware profile


@pytest.fixture(scope="module")
def paper_path(tmp_path_factory):
    art = build_artifact(region=TEST_DISC, created_utc=TEST_CREATED_UTC)
    return save_artifact(art, tmp_path_factory.mktemp("hw") / "controller.json")


@pytest.mark.parametrize(
    "field, value",
    [
        ("torque_per_volt", (0.2, 0.1, 0.2)),
        ("gear_ratio", 51.0),
        ("encoder_cpr", 1000.0),
        ("home_offset", (0.0, 0.01, 0.0)),
        ("encoder_sign", (1.0, -1.0, 1.0)),
        ("dac_range_v", 5.0),
        ("dac_bits", 16.0),
        ("sample_period", 2e-3),
    ],
)
def test_profile_differing_in_one_calibration_field_is_refused(paper_path, field, value):
    load_artifact(paper_path, HardwareProfile(PAPER, DriveParams()))  # the matching profile loads
    with pytest.raises(ArtifactError, match=rf"hardware profile: drive\.{field}:"):
        load_artifact(paper_path, HardwareProfile(PAPER, DriveParams(**{field: value})))


# --------------------------------------------------------------------------- Comedi: a write at the latch


@pytest.fixture(scope="module")
def art_plain():
    return build_artifact(region=TEST_DISC, created_utc=TEST_CREATED_UTC)


def _comedi_write_during_latch(art, tmp_path, fake):
    """Start ``write([9000, 100, 16383])`` on an active board whose channel-0 call blocks 150 ms inside the
    driver, latch the outputs (``zero_outputs``) during the block, and return what the write returned or
    raised, with the board."""
    path = tmp_path / "comedi0"
    path.write_text("")
    board = ComediBoard(device=str(path), comedi_module=fake)
    board.configure(art)
    board.activate()
    blk = fake.block_writes(150.0)  # the next write on the loop's handle: channel 0 of this call
    out: dict = {}

    def tick():
        try:
            out["codes"] = list(board.write([9000, 100, 16383]))
        except Exception as exc:  # reported to the test thread
            out["error"] = exc

    t = threading.Thread(target=tick)
    t.start()
    give_up = time.monotonic() + 10.0
    while not blk.started and time.monotonic() < give_up:
        time.sleep(1e-3)
    assert blk.started, "the write never reached the driver"
    board.zero_outputs()  # the latch, while channel 0's call is still inside the driver
    t.join(10.0)
    assert not t.is_alive()
    return out, board


def test_comedi_write_in_flight_at_the_latch_is_undone_with_zero(art_plain, tmp_path):
    """The stale call stores 9000 on channel 0 *after* the zero handle wrote 0 V; the board sees the latch
    when the call returns, writes zero on that channel through the loop's handle at once, reports zero for
    every channel and leaves every output at 0 V."""
    fake = FakeComedi()
    out, board = _comedi_write_during_latch(art_plain, tmp_path, fake)
    assert "error" not in out, out.get("error")
    assert out["codes"] == ZERO  # what the log will say was written
    assert fake.ao[:3] == ZERO
    loop_writes = [(ch, code) for _, h, ch, code in fake.ao_history if h == 0]
    assert loop_writes[-4:] == [(0, 9000), (0, 8192), (1, 8192), (2, 8192)]
    board.deactivate()
    assert fake.ao[:3] == ZERO and not fake.is_open


def test_comedi_undo_write_refused_is_a_board_error(art_plain, tmp_path):
    """If the driver refuses the undoing zero write, the channel may still hold the stale code: that is a
    BoardError naming the channel, not a write reported as zero."""
    fake = FakeComedi()
    real = fake.data_write

    def refuse_undo(dev, sub, chan, rng, aref, data):
        if dev.index == 0 and data == ZERO[0] and fake.ao[chan] != ZERO[0]:
            return -1  # the loop's handle writing zero over a stale non-zero code
        return real(dev, sub, chan, rng, aref, data)

    fake.data_write = refuse_undo
    out, board = _comedi_write_during_latch(art_plain, tmp_path, fake)
    assert isinstance(out.get("error"), BoardError), out
    assert "AO channel 0" in str(out["error"])
    board.deactivate()


@pytest.mark.parametrize("code", [None, 8192.0, True, -1, 16384])
def test_fake_comedi_refuses_what_the_bindings_refuse(code):
    """The fake's data_write is as strict as comedilib's: a non-int is a TypeError, a negative an
    OverflowError (SWIG's unsigned conversion), a code above maxdata -1 (EINVAL); the output is untouched."""
    fake = FakeComedi()
    dev = fake.open("/dev/comedi0")
    if code is None or isinstance(code, float | bool):
        with pytest.raises(TypeError):
            fake.data_write(dev, 1, 0, 0, fake.AREF_GROUND, code)
    elif code < 0:
        with pytest.raises(OverflowError):
            fake.data_write(dev, 1, 0, 0, fake.AREF_GROUND, code)
    else:
        assert fake.data_write(dev, 1, 0, 0, fake.AREF_GROUND, code) == -1
    assert fake.ao[0] is None
    assert fake.data_write(dev, 1, 0, 0, fake.AREF_GROUND, 16383) == 1 and fake.ao[0] == 16383


def test_comedi_board_default_device(art_plain):
    """Without ``device`` the board is /dev/comedi0 (Comedi's first device file)."""
    board = ComediBoard(comedi_module=FakeComedi())
    assert board.device == "/dev/comedi0" and board.name == "comedi:/dev/comedi0"
    if not os.path.exists("/dev/comedi0"):
        with pytest.raises(BoardError, match="/dev/comedi0 does not exist"):
            board.configure(art_plain)


# --------------------------------------------------------------------------- gravity in the scalar mirror


def _smc_tau_jax(p, gains, q, qd, q_des):
    dyn = mj.task_dynamics(p, q, qd)
    force = control.smc_force(p, gains, q, qd, q_des, dyn=dyn)
    return mj.min_norm_distribution(dyn.jacobian, force)


_SMC_JAX = jax.jit(_smc_tau_jax)  # one trace for every gravity below (the parameters are traced leaves)


@pytest.mark.parametrize("gravity", [(2.0, 0.0), (0.0, -9.81), (0.3, -9.81)])
def test_scalar_mirror_gravity_matches_jax(gravity):
    """Held at rest on target (s = 0) the SMC torque is the gravity load alone: the scalar mirror built
    here (its constructor reads ``robot.gravity``) agrees with the JAX model to 1e-9 N·m for gravity along
    x, along y and oblique — and the load is not negligible (> 1e-3 N·m on some joint)."""
    p = PAPER.replace(end_effector_mass=0.05, gravity=gravity)
    gains = SMCGains.paper()
    q = (0.26, 0.14)
    tau_j = np.asarray(_SMC_JAX(p, gains, jnp.asarray(q), jnp.zeros(2), jnp.asarray(q)))
    out = ScalarModel(p).smc_torque(q[0], q[1], 0.0, 0.0, TickGains.from_gains(gains), TickTarget(*q))
    np.testing.assert_allclose([out.tau1, out.tau2, out.tau3], tau_j, rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(tau_j)) > 1e-3


# --------------------------------------------------------------------------- watchdog and loop settings


def test_watchdog_that_never_fires_reports_no_stall():
    """Beaten every 5 ms for 0.3 s with a 0.5 s timeout, the watchdog never calls on_stall and its stall
    figures stay NaN (not 0, not None: a stall of age 0 would be a real reading)."""
    stalls: list[float] = []
    wd = Watchdog(0.5, stalls.append)
    wd.start()
    now = time.perf_counter()
    wd.arm(now)
    end = now + 0.3
    while time.perf_counter() < end:
        wd.beat(time.perf_counter())
        time.sleep(5e-3)
    wd.stop()
    assert stalls == [] and wd.fired is False  # a bool, as after a stall (True)
    assert all(isinstance(v, float) and math.isnan(v) for v in (wd.fired_age_s, wd.fired_at, wd.done_at))


def test_log_flushed_every_tick(art_plain, tmp_path):
    """``flush_every=1`` (msync after every tick) is the smallest valid setting: the run completes and the
    log holds all 20 ticks; 0 is refused."""
    clock = VirtualClock(10.0)
    board = KinematicBoard(art_plain, clock, lambda t: CENTROID)
    log = TickLog(tmp_path, capacity=64)
    cfg = LoopConfig(duration_s=0.02, handle_signals=False, watchdog=False, flush_every=1)
    res = run_loop(art_plain, board, cfg, clock=clock, log=log)
    assert res.stop_reason == "completed" and res.ticks == 20
    assert res.realtime_messages == []  # realtime=False (the default): no affinity/scheduler change tried
    assert len(read_log(tmp_path)["code1"]) >= 20
    with pytest.raises(InvalidInputError, match="flush_every"):
        LoopConfig(flush_every=0)


# --------------------------------------------------------------------------- real-time settings (faked OS)


class _FakeSched:
    """``os``'s affinity and scheduler calls for RealtimeSettings, recording the calls; ``refuse_fifo``:
    SCHED_FIFO is not permitted; ``fail_restore``: every call made by ``undo`` fails with OSError."""

    def __init__(self, monkeypatch, refuse_fifo=False, fail_restore=False):
        self.calls: list[tuple] = []
        self.refuse_fifo = refuse_fifo
        self.fail_restore = fail_restore
        self.undoing = False
        monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
        monkeypatch.setattr(os, "sched_setaffinity", self.setaffinity)
        monkeypatch.setattr(os, "sched_getscheduler", lambda pid: 0)
        monkeypatch.setattr(os, "sched_getparam", lambda pid: os.sched_param(0))
        monkeypatch.setattr(os, "sched_setscheduler", self.setscheduler)

    def setaffinity(self, pid, cpus):
        self.calls.append(("affinity", set(cpus)))
        if self.undoing and self.fail_restore:
            raise OSError(22, "Invalid argument")

    def setscheduler(self, pid, policy, param):
        self.calls.append(("scheduler", policy, param.sched_priority))
        if self.undoing and self.fail_restore:
            raise OSError(1, "Operation not permitted")
        if not self.undoing and self.refuse_fifo:
            raise PermissionError(1, "Operation not permitted")


def test_realtime_settings_undo_restores_what_apply_changed(monkeypatch):
    fake = _FakeSched(monkeypatch)
    rt = RealtimeSettings(priority=70, cpu=None, lock_memory=False)
    msgs = rt.apply()
    assert fake.calls == [("affinity", {1}), ("scheduler", os.SCHED_FIFO, 70)]  # the last CPU by default
    assert msgs == ["affinity: pinned to CPU 1", "scheduler: SCHED_FIFO priority 70"]
    fake.undoing = True
    rt.undo()
    assert fake.calls[2:] == [("scheduler", 0, 0), ("affinity", {0, 1})]
    rt.undo()  # a second undo has nothing left to restore
    assert len(fake.calls) == 4


def test_realtime_settings_refused_fifo_is_not_restored(monkeypatch):
    """SCHED_FIFO refused: a message saying so, and undo restores only the affinity (there is no scheduler
    change to undo)."""
    fake = _FakeSched(monkeypatch, refuse_fifo=True)
    rt = RealtimeSettings(priority=70, cpu=0, lock_memory=False)
    msgs = rt.apply()
    assert msgs[0] == "affinity: pinned to CPU 0"
    assert msgs[1].startswith("scheduler: SCHED_FIFO not permitted")
    fake.undoing = True
    rt.undo()
    assert fake.calls[2:] == [("affinity", {0, 1})]


def test_realtime_settings_undo_survives_failing_restores(monkeypatch):
    """undo() runs in the loop's cleanup: a restore the OS refuses (OSError) is skipped, the next one is
    still tried, and nothing is raised."""
    fake = _FakeSched(monkeypatch, fail_restore=True)
    rt = RealtimeSettings(priority=70, cpu=1, lock_memory=False)
    rt.apply()
    fake.undoing = True
    rt.undo()
    assert fake.calls[2:] == [("scheduler", 0, 0), ("affinity", {0, 1})]


def test_realtime_settings_without_the_os_calls(monkeypatch):
    """On an OS without affinity or scheduler calls, apply() says so in one text line each and undo() is a
    no-op."""
    monkeypatch.delattr(os, "sched_setaffinity", raising=False)
    monkeypatch.delattr(os, "sched_setscheduler", raising=False)
    rt = RealtimeSettings(lock_memory=False)
    msgs = rt.apply()
    assert msgs == ["affinity: not available on this OS", "scheduler: SCHED_FIFO not available on this OS"]
    rt.undo()


# ------------------------------------------------------------------------- TickLog.append, the lock's holder


def test_ticklog_append_round_trips_through_read_log(tmp_path):
    """Records appended one by one (past the initial capacity: the file grows) into a folder that does not
    exist yet (created with its parents) read back exactly, in order; records are float64, so integers and
    binary fractions are exact."""
    ncol = len(LOG_COLUMNS)
    rows = [[float(k + 1)] + [k * 0.5 + j for j in range(1, ncol)] for k in range(3)]
    out = tmp_path / "runs" / "first"
    with TickLog(out, capacity=1) as log:
        for r in rows:
            log.append(*r)
        assert log.n == 3
    data = read_log(out)
    assert data["n"] == 3
    got = np.c_[tuple(data[c] for c in LOG_COLUMNS)]
    np.testing.assert_array_equal(got, np.asarray(rows))
    # the header states the layout the reader relies on; the log is data: readable by others, not executable
    assert data["meta"]["record_bytes"] == 8 * ncol and data["meta"]["dtype"] == "<f8"
    assert data["meta"]["columns"] == list(LOG_COLUMNS)
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(out / "log.bin").st_mode & 0o777 == 0o644 & ~umask


@pytest.mark.parametrize("edit, match", [
    ({"dtype": ">f8"}, "expected .* bytes of '<f8'"),
    ({"record_bytes": 8}, "records of 8 bytes"),
    ({"columns": []}, "'columns' must be a non-empty list"),
    ({"version": 99}, "not a redpar.ticklog"),
])
def test_read_log_refuses_a_header_whose_layout_it_cannot_read(tmp_path, edit, match):
    """A log whose header states another layout (byte order, record size, no columns, another version) is
    refused with InvalidInputError rather than read as garbage."""
    with TickLog(tmp_path, capacity=2) as log:
        log.append(*([1.0] * len(LOG_COLUMNS)))
    meta = json.loads((tmp_path / "log.json").read_text())
    meta.update(edit)
    (tmp_path / "log.json").write_text(json.dumps(meta))
    with pytest.raises(InvalidInputError, match=match):
        read_log(tmp_path)


@pytest.mark.parametrize("content, shown", [("4242\n", "PID 4242"), ("garbage", "PID unknown")])
def test_locked_folder_names_the_holder_pid_or_unknown(tmp_path, content, shown):
    """A second run into a locked folder is refused naming the holder's PID as its lock file says, or
    ``unknown`` when the file holds no PID (a holder between creating and writing it)."""
    import fcntl

    lock_path = tmp_path / LOCK_NAME
    lock_path.write_text(content)
    fd = os.open(lock_path, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # another open file description: a separate holder
        with pytest.raises(RunLocked) as exc:
            RunLock(tmp_path).acquire()
        assert f"({shown})" in str(exc.value)
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- default region without verify


def test_default_region_without_the_verification_package_is_a_checked_disc(monkeypatch):
    """Without redpar.verify the default region is the conservative disc at the margins asked for: every
    sample point inside it (boundary included) is reachable with min|sin α| ≥ 0.3 and σ_min(U) ≥ 0.35 by
    model_jax, and the region records those margins."""
    monkeypatch.setitem(__import__("sys").modules, "redpar.verify.singularity", None)  # import fails
    region = default_region(PAPER, 0.3, 0.35)
    assert region.shape == "disc" and region.margins == {"min_sin_alpha": 0.3, "min_sigma_min_u": 0.35}
    assert 0.02 < region.params["radius_m"] < 0.5  # a usable disc, not a point (the links are 0.2 m)
    pts = region.sample_points(5e-3)
    m = jax.vmap(lambda q: mj.singularity_margins(PAPER, q))(jnp.asarray(pts))
    assert bool(jnp.all(jax.vmap(lambda q: mj.reachable(PAPER, q))(jnp.asarray(pts))))
    assert float(jnp.min(m.sin_alpha)) >= 0.3 and float(jnp.min(m.sigma_min_u)) >= 0.35


# --------------------------------------------------------------------------- run summary, sim plant override


def test_summary_final_error_is_null_without_a_final_pose(art_plain, tmp_path):
    """The summary's ``final_error_m`` is the distance to the target, and null (not NaN, which is not JSON)
    when the run has no final pose (no tick completed)."""
    res, board, _ = _run(art_plain, tmp_path, lambda t: (0.25, 0.12), 0.005)
    cfg = LoopConfig(duration_s=0.005)
    xd, yd = art_plain.target
    s = summarize(art_plain, board, cfg, res)
    err = math.hypot(res.final_q[0] - xd, res.final_q[1] - yd)
    assert s["final_error_m"] == pytest.approx(err, abs=1e-12)
    res.final_q = (math.nan, math.nan)
    s = summarize(art_plain, board, cfg, res)
    assert s["final_error_m"] is None
    json.dumps(s["final_error_m"], allow_nan=False)


def test_sim_board_plant_is_the_robot_it_was_given(art_plain):
    """SimBoard(robot=...) simulates that robot, not the artifact's: activated (zero torque, logged as a
    torque event) at rest at q0, its encoders read that robot's inverse kinematics of q0, which differ from
    the artifact robot's by far more than one count."""
    plant = PAPER.replace(distal_length=0.21)
    q0 = (0.21, 0.12)
    board = SimBoard(q0=q0, robot=plant, clock=VirtualClock(0.0))
    board.configure(art_plain)
    board.activate()
    assert board.torque_events == [(0.0, (0.0, 0.0, 0.0))]  # activated at t = 0 with zero torque
    board.read(0.0)
    dec = EncoderDecoder(art_plain.drive, bits=art_plain.counter_bits)
    want = dec.counts_for_angles(ScalarModel(plant).inverse_kinematics(*q0))
    other = dec.counts_for_angles(ScalarModel(art_plain.robot).inverse_kinematics(*q0))
    assert list(board.counts) == list(want)
    assert max(abs(a - b) for a, b in zip(want, other, strict=True)) > 100
    board.deactivate()


def test_deploy_without_an_output_folder_returns_the_summary(art_plain):
    """deploy(out_dir=None): the loop runs, nothing is written, and the summary says no earlier run was
    moved aside."""
    clock = VirtualClock(10.0)
    board = KinematicBoard(art_plain, clock, lambda t: (0.25, 0.12))
    cfg = LoopConfig(duration_s=0.01, handle_signals=False, watchdog=False)
    s = deploy(art_plain, board, cfg, out_dir=None, clock=clock)
    assert s["ticks"] == 10 and s["stop_reason"] == "completed"
    assert s["previous_run_moved_to"] is None


@pytest.mark.parametrize("bad", [0, 1, 2, 3])
def test_sim_board_refuses_a_non_finite_state_component(art_plain, bad):
    """The divergence guard looks at every state component (x, y, ẋ, ẏ): one non-finite value, the others
    finite, is a BoardError and the state is not taken over."""
    board = SimBoard(q0=(0.21, 0.12), clock=VirtualClock(0.0))
    board.configure(art_plain)
    board.activate()
    before = board.state.copy()
    st = np.array([0.21, 0.12, 0.0, 0.0])
    st[bad] = math.nan
    board._step = board._step_coarse = lambda *state_tau_h: tuple(st)  # an integrator returning that state
    board.clock.advance(1e-3)
    with pytest.raises(BoardError, match="diverged"):
        board.read(0.0)
    np.testing.assert_array_equal(board.state, before)


class _StallThenFailBoard(SimBoard):
    """A real-time SimBoard whose read number ``at`` stalls ``stall_s`` (past the watchdog), then fails."""

    def __init__(self, at, stall_s, **kw):
        super().__init__(**kw)
        self.at, self.stall_s, self.reads = at, stall_s, 0

    def read(self, now):
        self.reads += 1
        if self.reads == self.at:
            time.sleep(self.stall_s)
            raise BoardError("sim: encoder read failed after a stall")
        return super().read(now)


def test_a_stall_the_watchdog_caught_is_reported_as_watchdog_even_if_the_board_then_fails(art_plain):
    """The read of tick 20 stalls 0.3 s (watchdog 50 ms) and then raises: the watchdog zeroed the outputs
    first, so the run's stop reason is the watchdog (its account in the events), with the board's error
    kept as the fault."""
    board = _StallThenFailBoard(21, 0.3, q0=(0.21, 0.12))
    cfg = LoopConfig(duration_s=0.5, handle_signals=False)
    res = run_loop(art_plain, board, cfg)
    assert res.stop_reason == "watchdog", (res.stop_reason, res.safety_events)
    assert any("watchdog" in e["kind"].split("+") for e in res.safety_events)
    assert isinstance(res.error, BoardError)
    assert board.latched and res.final_codes == ZERO


@pytest.mark.parametrize("margin", [0.0, 0.005])
def test_scalar_reachable_matches_jax_near_the_workspace_edges(margin):
    """ScalarModel.reachable(x, y, margin) agrees with model_jax.reachable at points whose distance to base
    1 lies inside, between and beyond both margins.  Unequal links (0.2 m, 0.21 m) give an inner edge
    10 mm from the base, where the other two arms still reach: the inner bound is tested, not masked."""
    p = PAPER.replace(distal_length=0.21)
    model = ScalarModel(p)
    base = np.asarray(p.base_positions, float)[0]
    inner, outer = abs(p.proximal_length - p.distal_length), p.proximal_length + p.distal_length
    u = (np.asarray(CENTROID) - base) / np.linalg.norm(np.asarray(CENTROID) - base)
    answers = []
    for d in (inner - 1e-3, inner + 0.5 * margin + 1e-4, inner + margin + 1e-3, 0.1, outer - margin - 1e-3,
              outer - 0.5 * margin + 1e-4):
        x, y = (base + d * u).tolist()
        want = bool(mj.reachable(p, jnp.asarray([x, y]), margin))
        assert model.reachable(x, y, margin) == want, (d, margin, want)
        answers.append(want)
    assert answers[0] is False and answers[2] is True  # both sides of the inner edge occur
    assert answers[1] is (margin == 0.0)  # inside the margin band: reachable only without a margin


def test_compute_time_is_reported_in_microseconds_and_the_shutdown_record_is_clean(art_plain, tmp_path):
    """A controller whose step takes at least 2 ms: every tick's compute time, in the result and in the
    log, is ≥ 2000 µs (and below 1 s on any machine); a completed run's last record is the shutdown record
    with no other flag set."""

    class SlowController(TickController):
        def step(self, *a):
            time.sleep(2e-3)
            return super().step(*a)

    clock = VirtualClock(10.0)
    board = KinematicBoard(art_plain, clock, lambda t: (0.25, 0.12))
    log = TickLog(tmp_path, capacity=64)
    cfg = LoopConfig(duration_s=0.01, handle_signals=False, watchdog=False)
    res = run_loop(art_plain, board, cfg, clock=clock, log=log, controller=SlowController(art_plain))
    assert res.stop_reason == "completed" and res.ticks == 10
    assert np.all(res.compute_us[:10] >= 2000.0) and np.all(res.compute_us[:10] < 1e6)
    data = read_log(tmp_path)
    np.testing.assert_allclose(data["compute_us"][:10], res.compute_us[:10], rtol=1e-12)
    assert int(data["flags"][-1]) == SHUTDOWN


# --------------------------------------------------------------------------- the output stage's limits


class _FixedLaw:
    """A TickController whose law returns a prescribed torque (sensing, guards, limits, codes unchanged)."""

    @staticmethod
    def make(art, tau):
        from redpar.deploy.controller import TickController

        class Fixed(TickController):
            def command(self):
                self.min_sin = 1.0
                return tau

        return Fixed(art)


@pytest.mark.parametrize("joint", [0, 1, 2])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_output_clamps_each_joint_at_its_own_limit_and_flags_it(art_tpv, joint, sign):
    """τ beyond a joint's limit is clipped to exactly ±limit (code of ±limit) with SATURATED; exactly at the
    limit is not saturated; the other joints keep their own codes.  Limits: min(2 N·m, 10 V × tpv), i.e.
    (2, 1, 2) N·m with torque_per_volt (0.2, 0.1, 0.2)."""
    from redpar.deploy.controller import DacCodec
    from redpar.deploy.safety import SATURATED

    dac = DacCodec.from_drive(art_tpv.drive)
    limit = [2.0, 1.0, 2.0]
    x, y = 0.25, 0.12
    counts = EncoderDecoder(art_tpv.drive, bits=art_tpv.counter_bits).counts_for_angles(
        ScalarModel(art_tpv.robot).inverse_kinematics(x, y))
    inside = [0.3, -0.2, 0.1]
    for scale, saturated in ((1.5, True), (1.0, False), (0.5, False)):
        tau = list(inside)
        tau[joint] = sign * scale * limit[joint]
        ctrl = _FixedLaw.make(art_tpv, tuple(tau))
        flags = ctrl.step(*counts, 1e-3)
        assert bool(flags & SATURATED) is saturated, (scale, flags)
        assert ctrl.saturation_count == int(saturated)
        want = [dac.code(i, max(-limit[i], min(limit[i], tau[i]))) for i in range(3)]
        assert ctrl.codes == want, (scale, ctrl.codes, want)
        assert ctrl.codes[joint] == dac.code(joint, sign * min(scale, 1.0) * limit[joint])
        assert [ctrl.tau_cmd1, ctrl.tau_cmd2, ctrl.tau_cmd3] == tau  # the command before limits is logged
