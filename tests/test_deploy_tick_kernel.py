"""The compiled deploy tick (redpar/deploy/_tick.c) against its Python mirror (PyTickKernel), bit for bit.

The C kernel performs the mirror's operations in the same order, without contraction, with the same libm
calls and rounding, so every value it produces must be the mirror's exactly (NaN-for-NaN where a stage
propagates one).  The sequences below drive both through every branch of the tick: consistent readings along
a random walk, a reference table (with and without its own gains), counter glitches (closure), readings
outside the region, velocity spikes, counter wrap-around, late, repeated and non-positive sample intervals,
saturation, and the law at singular and unreachable poses (the torque guards).
"""

from __future__ import annotations

import dataclasses
import gc
import json
import math
import pickle
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import redpar  # noqa: F401  (x64)
from redpar.deploy import build_artifact
from redpar.deploy import controller as ctl
from redpar.deploy.controller import PyTickController, TickController
from redpar.deploy.reference import ReferenceTable
from redpar.deploy.safety import TRIP_MASK
from redpar.params import DriveParams, RobotParams
from tests.deploy_helpers import CENTROID, TEST_CREATED_UTC, TEST_DISC

#: the tick's values both implementations expose (ints and floats)
ATTRS = ("theta1", "theta2", "theta3", "x", "y", "vx", "vy", "residual", "s1", "s2", "tau_cmd1", "tau_cmd2",
         "tau_cmd3", "tau1", "tau2", "tau3", "min_sin", "xd", "yd", "vxd", "vyd", "axd", "ayd", "ref_index",
         "tick_index", "flags", "saturation_count")


def test_the_compiled_kernel_is_built():
    """`pip install -e .` (make's venv stamp) builds redpar.deploy._tick; CI runs on it.  Without a C compiler
    the install still succeeds and the tick runs on the Python mirror — this test then fails, on purpose."""
    assert ctl.TICK_KERNEL == "c", "redpar.deploy._tick is not built: run `pip install -e .` with gcc present"
    assert issubclass(TickController, ctl._CompiledKernel)


def test_without_the_extension_the_python_mirror_runs_the_tick(arts, tmp_path):
    """An install without a C compiler: `redpar.deploy._tick` fails to import, and TickController is the
    mirror (TICK_KERNEL "python"), with the same codes as PyTickController here."""
    art_file = tmp_path / "art.pkl"
    art_file.write_bytes(pickle.dumps(arts["paper"]))
    code = textwrap.dedent(f"""
        import json, pickle, sys
        sys.modules["redpar.deploy._tick"] = None  # the extension is missing: importing it fails
        from redpar.deploy import controller as ctl
        c = ctl.TickController(pickle.loads(open({str(art_file)!r}, "rb").read()))
        raw = c.decoder.counts_for_angles(c.model.inverse_kinematics(0.25, 0.12))
        flags = c.step(*raw, 1e-3)
        print(json.dumps([ctl.TICK_KERNEL, isinstance(c, ctl.PyTickKernel), flags, c.codes, c.tau_cmd1]))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 0, out.stderr[-2000:]
    kernel, is_mirror, flags, codes, tau1 = json.loads(out.stdout.strip().splitlines()[-1])
    p = PyTickController(arts["paper"])
    raw = p.decoder.counts_for_angles(p.model.inverse_kinematics(0.25, 0.12))
    want = p.step(*raw, 1e-3)
    assert (kernel, is_mirror, flags, codes, tau1) == ("python", True, want, p.codes, p.tau_cmd1)


#: the tests below need the compiled kernel (without it, the test above is the one that fails)
needs_c = pytest.mark.skipif(ctl._CompiledKernel is None, reason="the compiled kernel is not built")


@pytest.fixture(scope="module")
def arts():
    """The paper's artifact, and one whose model carries what identification puts in it (the reflected rotor
    inertia, a payload, in-plane gravity) with a velocity filter of its own; and that one with an 18-bit DAC
    (its codes made per tick rather than taken from the table of preallocated ones) and 20-bit counters."""
    paper = build_artifact(region=TEST_DISC, created_utc=TEST_CREATED_UTC)
    drive = DriveParams()
    robot = RobotParams.paper().replace(end_effector_mass=0.05, gravity=(0.3, -0.5),
                                        actuator_inertia=float(drive.reflected_inertia))
    loaded = build_artifact(robot=robot, region=TEST_DISC, created_utc=TEST_CREATED_UTC,
                            velocity_cutoff_hz=60.0)
    wide = dataclasses.replace(loaded, rig=dataclasses.replace(loaded.rig, drive=drive.replace(dac_bits=18.0),
                                                                counter_bits=20))
    return {"paper": paper, "loaded": loaded, "wide": wide}


def _same(a: object, b: object) -> bool:
    """Equal bit for bit (floats by their IEEE bytes, so −0.0 ≠ 0.0), NaN for NaN."""
    if isinstance(a, float) or isinstance(b, float):
        fa, fb = float(a), float(b)  # type: ignore[arg-type]
        if math.isnan(fa) or math.isnan(fb):
            return math.isnan(fa) and math.isnan(fb)
        return struct.pack("<d", fa) == struct.pack("<d", fb)
    return a == b


def _assert_same(c: TickController, p: PyTickController, where: str) -> None:
    diff = [(n, getattr(c, n), getattr(p, n)) for n in ATTRS if not _same(getattr(c, n), getattr(p, n))]
    assert not diff, f"{where}: compiled != mirror: {diff}"
    assert list(c.codes) == list(p.codes), f"{where}: codes {c.codes} != {p.codes}"


def _circle_table(period: float, n: int, radius: float, omega: float, with_gains: bool,
                  rng: np.random.Generator) -> ReferenceTable:
    t = np.arange(n) * period
    c, s = np.cos(omega * t), np.sin(omega * t)
    q = np.column_stack([0.26 + radius * c, 0.12 + radius * s])
    qd = np.column_stack([-radius * omega * s, radius * omega * c])
    qdd = -omega * omega * (q - np.array([0.26, 0.12]))
    q, qd, qdd = np.vstack([q, q[-1:]]), np.vstack([qd, [[0.0, 0.0]]]), np.vstack([qdd, [[0.0, 0.0]]])
    gains = {}
    if with_gains:
        m = n + 1
        gains = {"lam": rng.uniform(3, 12, (m, 2)), "k": rng.uniform(2, 10, (m, 2)),
                 "beta": rng.uniform(10, 60, (m, 2))}
    return ReferenceTable.from_samples(q, qd, qdd, period, **gains)


def _readings(ctrl: TickController, n: int, rng: np.random.Generator, bits: int,
              events: bool = True) -> list[tuple]:
    """(r1, r2, r3, dt) per tick: a random walk about the reference's centre, with every kind of event
    (or none: consistent readings 1 ms apart)."""
    mask = (1 << bits) - 1
    q = np.array([0.26, 0.12])
    out = []
    for _ in range(n):
        q = q + rng.normal(0.0, 2e-4, 2)
        event = rng.integers(0, 12) if events else -1
        pose = q
        if event == 0:  # a velocity spike: a consistent reading 5 mm away
            pose = q + np.array([5e-3, 0.0])
        elif event == 1:  # outside the test disc (radius 0.15 m), still reachable
            pose = np.asarray(CENTROID) + np.array([0.0, 0.16])
        r = list(ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(*pose)))
        if event == 2:  # a counter glitch: the closure residual trips
            r[int(rng.integers(0, 3))] += int(rng.integers(50, 5000))
        if event == 3:  # a large offset on every counter (wraps the counters around)
            off = int(rng.integers(0, mask))
            r = [v + off for v in r]
        r = [v & mask for v in r]
        dt = float(rng.choice([1e-3, 1e-3, 1e-3, 1e-3 + rng.normal(0, 5e-5), 2e-3, 0.0, -1e-3, 1e-3]))
        dt = dt if events else 1e-3
        out.append((r[0], r[1], r[2], dt))
    return out


@needs_c
@given(st.sampled_from(["paper", "loaded", "wide"]), st.integers(0, 2**32 - 1), st.integers(1, 80),
       st.sampled_from(["set point", "table", "table with gains"]), st.integers(1, 40))
def test_compiled_tick_equals_the_python_mirror(arts, name, seed, n_ticks, ref_kind, n_rows):
    """Every tick's flags, codes and logged values: the compiled kernel's are the mirror's bit for bit."""
    art = arts[name]
    rng = np.random.default_rng(seed)
    ref = None
    if ref_kind != "set point":
        ref = _circle_table(art.sample_period, n_rows, 0.01, 3.0, ref_kind == "table with gains", rng)
    c, p = TickController(art, reference=ref), PyTickController(art, reference=ref)
    _assert_same(c, p, "after construction")
    readings = _readings(c, n_ticks, rng, int(art.counter_bits))
    for k, (r1, r2, r3, dt) in enumerate(readings):
        fc = c.step(r1, r2, r3, dt)
        fp = p.step(r1, r2, r3, dt)
        assert fc == fp
        _assert_same(c, p, f"tick {k}")
        if k == n_ticks // 2:  # the reference restarts; a skip keeps it on the wall clock
            c.reset()
            p.reset()
            c.advance_reference(3)
            p.advance_reference(3)
            _assert_same(c, p, "after reset")


finite = st.floats(-1e3, 1e3)


@needs_c
@given(st.sampled_from(["paper", "loaded"]), st.floats(-0.3, 0.7), st.floats(-0.3, 0.7), finite, finite)
def test_compiled_law_equals_the_mirror_anywhere(arts, name, x, y, vx, vy):
    """The law alone at any estimate, reachable or not, singular or not (NaN and ±inf included): the same
    torques, sliding variables and margin; and the output stage then takes the same decision."""
    art = arts[name]
    c, p = TickController(art), PyTickController(art)
    for ctrl in (c, p):
        ctrl.x, ctrl.y, ctrl.vx, ctrl.vy = x, y, vx, vy
    tc, tp = c.command(), p.command()
    assert all(_same(a, b) for a, b in zip(tc, tp, strict=True)), (tc, tp)
    _assert_same(c, p, "law")
    assert c.output(*tc) == p.output(*tp)
    _assert_same(c, p, "output")


@needs_c
@given(st.sampled_from(["paper", "wide"]), st.floats(allow_nan=True, allow_infinity=True),
       st.floats(-10.0, 10.0), st.floats(-1e300, 1e300), st.floats(0.0, 1.0))
def test_compiled_output_stage_equals_the_mirror(arts, name, t1, t2, t3, msin):
    """Limits, saturation count, DAC rounding (half to even), the torque and singularity guards."""
    art = arts[name]
    c, p = TickController(art), PyTickController(art)
    c.min_sin = p.min_sin = msin
    assert c.output(t1, t2, t3) == p.output(t1, t2, t3)
    _assert_same(c, p, "output")
    half = c.dac.half  # a torque exactly half a code from a code: rounds to the even code in both
    tau = (3.5 / c.dac.k[0], -2.5 / c.dac.k[1], 0.5 / c.dac.k[2])
    c.min_sin = p.min_sin = 1.0
    assert c.output(*tau) == p.output(*tau)
    _assert_same(c, p, "half codes")
    assert [v - half for v in c.codes] == [round(t * k) for t, k in zip(tau, c.dac.k, strict=True)]


class _PD(TickController):
    """Another law in a subclass (as identify.tracking does): the compiled step calls its command()."""

    def command(self) -> tuple[float, float, float]:
        ex, ey = self.xd - self.x, self.yd - self.y
        self.s1, self.s2 = ex, ey
        self.min_sin = 0.5
        return 300.0 * ex - 10.0 * self.vx, 300.0 * ey - 10.0 * self.vy, 0.0


class _PyPD(PyTickController):
    command = _PD.command


@needs_c
def test_a_subclass_law_runs_inside_the_compiled_step(arts):
    art = arts["paper"]
    c, p = _PD(art), _PyPD(art)
    rng = np.random.default_rng(5)
    ran = 0
    for r1, r2, r3, dt in _readings(c, 40, rng, 24, events=False):
        flags = c.step(r1, r2, r3, dt)
        assert flags == p.step(r1, r2, r3, dt)
        _assert_same(c, p, "subclass")
        if not flags & TRIP_MASK:  # it really ran: s1, s2 hold the PD's error, min_sin its 0.5
            assert (c.s1, c.s2, c.min_sin) == (c.xd - c.x, c.yd - c.y, 0.5)
            ran += 1
    assert ran == 40


@needs_c
def test_a_bad_command_result_is_a_type_error(arts):
    class Bad(TickController):
        def command(self):
            return (1.0, 2.0)

    ctrl = Bad(arts["paper"])
    raw = ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(0.25, 0.12))
    with pytest.raises(TypeError, match="3 torques"):
        ctrl.step(*raw, 1e-3)


@needs_c
def test_kernel_errors_are_exceptions_not_crashes(arts):
    ctrl = TickController(arts["paper"])
    raw = ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(0.25, 0.12))
    with pytest.raises(TypeError):
        ctrl.step(raw[0], raw[1], raw[2])  # no dt
    with pytest.raises(TypeError):
        ctrl.step(float(raw[0]), raw[1], raw[2], 1e-3)  # counts are ints
    with pytest.raises(TypeError):
        PyTickController(arts["paper"]).step(float(raw[0]) + 0.5, raw[1], raw[2], 1e-3)
    with pytest.raises(ValueError):
        ctrl._set_rows(np.zeros((3, 11)))
    with pytest.raises((ValueError, BufferError)):
        ctrl._set_rows(np.asfortranarray(np.ones((3, 12))))
    with pytest.raises(ValueError):
        ctrl.advance_reference(-1)
    with pytest.raises(RuntimeError, match="before _configure"):
        ctl._CompiledKernel().step(0, 0, 0, 1e-3)
    ctrl.step(*raw, 1e-3)  # the controller still works after refused calls
    assert ctrl.flags == 0

    def boom(x: float, y: float) -> bool:
        raise ZeroDivisionError("region test failed")

    ctrl._configure_kernel(boom, True)  # an exception in the region's test reaches the loop's fault path
    ctrl._set_rows(ctrl._row_array)
    with pytest.raises(ZeroDivisionError):
        ctrl.step(*raw, 1e-3)


@needs_c
def test_the_compiled_tick_leaks_nothing(arts):
    """No object outlives a tick (a reference-count slip in the C code would leave one per tick): the
    interpreter's count of allocated blocks is the same after 20 000 ticks as before, to a few blocks."""
    ctrl = TickController(arts["paper"], reference=_circle_table(1e-3, 500, 0.01, 3.0, True,
                                                                  np.random.default_rng(0)))
    raws = _readings(ctrl, 200, np.random.default_rng(1), 24)
    step = ctrl.step
    for r1, r2, r3, dt in raws:  # warm up (first-call caches)
        step(r1, r2, r3, dt)
    gc.collect()
    gc.disable()
    try:
        before = sys.getallocatedblocks()
        for _ in range(100):
            for r1, r2, r3, dt in raws:
                step(r1, r2, r3, dt)
                ctrl.x, ctrl.s1, ctrl.codes  # noqa: B018  (the loop's reads of the tick's values)
        after = sys.getallocatedblocks()
    finally:
        gc.enable()
    assert after - before < 50


def test_the_deploy_benchmarks_tick_part_at_a_small_size():
    """The benchmark's tick part (benchmarks/bench_deploy.py) at a tiny size, this tree only: every case
    timed for the ticks asked, in interleaved rounds, on the law's path (no trip: the readings follow the
    reference), percentiles ordered; the targets are the benchmark's to judge, not this test's."""
    from benchmarks.bench_deploy import TICK_CASES, TICK_TARGETS, bench_ticks, tick_table

    rec = bench_ticks(300, 100)
    assert (rec["rounds"], rec["round_ticks"]) == (3, 100) and "baseline" not in rec
    for case in TICK_CASES:
        r = rec["this"][case]
        assert r["ticks"] == 300 and r["trip_flags_seen"] == 0
        assert 0 < r["p50"] <= r["p99"] <= r["p999"] <= r["max"]
        assert r["targets_met"] == (r["p50"] <= TICK_TARGETS["p50"] and r["p99"] <= TICK_TARGETS["p99"])
    assert rec["targets_met"] == all(rec["this"][c]["targets_met"] for c in TICK_CASES)
    assert len(tick_table(rec).splitlines()) == 2 + len(TICK_CASES)
