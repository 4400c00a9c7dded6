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
    TickLog,
    VirtualClock,
    Watchdog,
    build_artifact,
    content_hash,
    load_artifact,
    read_log,
    run_loop,
    save_artifact,
)
from redpar.deploy.artifact import canonical_json
from redpar.deploy.estimator import EncoderDecoder
from redpar.deploy.loop import RealtimeSettings
from redpar.deploy.model_np import ScalarModel
from redpar.deploy.safety import CLOSURE, SINGULAR, TRIP_MASK, VELOCITY, SafetyLimits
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


@pytest.mark.parametrize("gravity", [(2.0, 0.0), (0.0, -9.81), (0.3, -9.81)])
def test_scalar_mirror_gravity_matches_jax(gravity):
    """Held at rest on target (s = 0) the SMC torque is the gravity load alone: the scalar mirror built
    here (its constructor reads ``robot.gravity``) agrees with the JAX model to 1e-9 N·m for gravity along
    x, along y and oblique — and the load is not negligible (> 1e-3 N·m on some joint)."""
    p = PAPER.replace(end_effector_mass=0.05, gravity=gravity)
    gains = SMCGains.paper()
    q = (0.26, 0.14)
    tau_j = np.asarray(jax.jit(_smc_tau_jax)(p, gains, jnp.asarray(q), jnp.zeros(2), jnp.asarray(q)))
    out = ScalarModel(p).smc_torque(q[0], q[1], 0.0, 0.0, q[0], q[1], *gains.lam, *gains.k, *gains.beta)
    np.testing.assert_allclose(out[:3], tau_j, rtol=1e-9, atol=1e-9)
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
    assert stalls == [] and not wd.fired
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
