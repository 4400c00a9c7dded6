"""Gain schedules on the deploy side: the artifact carries ``controller.schedule`` (schema version 2 on), the
safe envelope checks it per pose of the region, ``redpar export --gains tuned.json`` puts it in, and the
deploy tick runs the schedule's gains at its target."""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import jsonschema
import numpy as np
import pytest

import redpar  # noqa: F401  (x64)
from redpar import control
from redpar import envelope as env
from redpar import model_jax as mj
from redpar.cli import main
from redpar.deploy import (
    LoopConfig,
    SimBoard,
    TickController,
    TickLog,
    VirtualClock,
    build_artifact,
    content_hash,
    load_artifact,
    read_log,
    run_loop,
    save_artifact,
)
from redpar.deploy import artifact as af
from redpar.deploy import schedule_np as snp
from redpar.deploy.model_np import TickGains, TickTarget
from redpar.errors import EXIT_CODES, ArtifactError, InvalidInputError
from redpar.params import RobotParams, SMCGains
from redpar.tuning import schedule as sch
from tests.deploy_helpers import CENTROID, TEST_CREATED_UTC, TEST_DISC

PAPER = RobotParams.paper()
GAINS = SMCGains(lam=[7.5, 7.5], k=[8.0, 8.0], beta=[40.0, 40.0])
TARGET = (0.3, 0.1)
#: A domain box 1 cm wider than the test disc (radius 0.15 m about the centroid) on every side.
LO = np.asarray(CENTROID) - 0.16
HI = np.asarray(CENTROID) + 0.16


def _smooth_log_scale() -> np.ndarray:
    """Log-multipliers (3, 2, 4, 4) that make every gain vary over the region and stay inside the envelope:
    Λ within e^±0.1 of 7.5 (bound ≈ 100 /s), K only lowered (to 8·e^−0.15 ≈ 6.9 N: the paper's 8 N is within
    the torque reserve), β lowered by e^−0.05 … e^−0.3 (the paper's 40 s/m passes the constant check, and a
    lower Kβ only raises the margin)."""
    i = np.arange(4)[:, None] * np.ones((1, 4))
    j = np.ones((4, 1)) * np.arange(4)[None, :]
    c = np.zeros((3, 2, 4, 4))
    c[0, 0], c[0, 1] = 0.2 * i / 3 - 0.1, 0.1 - 0.2 * j / 3
    c[1, 0], c[1, 1] = -0.15 * j / 3, -0.15 * i / 3
    c[2, 0], c[2, 1] = -0.3 + 0.25 * (i + j) / 6, -0.05 - 0.25 * (i + j) / 6
    return c


SMOOTH = sch.GainSchedule.constant(GAINS, LO, HI).with_log_scale(_smooth_log_scale())


def _spiked() -> sch.GainSchedule:
    """SMOOTH with β raised e^6 at control point (1, 1) on the x axis: up to e^(6·(4/9)²) ≈ 3.3× near
    (u, v) = (1/3, 1/3) — far above the chattering limit there — and only e^0.24 at the target (u ≈ 0.8,
    v ≈ 0.44), whose own gains stay inside the envelope."""
    c = _smooth_log_scale()
    c[2, 0, 1, 1] += 6.0
    return SMOOTH.with_log_scale(c)


def _build(schedule, **kw):
    kw.setdefault("region", TEST_DISC)
    kw.setdefault("created_utc", TEST_CREATED_UTC)
    return build_artifact(schedule=None if schedule is None else sch.schedule_to_dict(schedule), **kw)


def allowed_model() -> RobotParams:
    """The model the exported controller believes (the paper's robot with the default drives' N²J_m)."""
    from redpar.params import DriveParams
    from redpar.spec import controller_model

    return controller_model(PAPER, DriveParams())


def _jax_gains(schedule: sch.GainSchedule, q) -> np.ndarray:
    """(3, 2) Λ, K, β at q by the JAX evaluator."""
    g = sch.evaluate(schedule, jnp.asarray(q, dtype=jnp.float64))
    return np.stack([np.asarray(getattr(g, n), float) for n in ("lam", "k", "beta")])


def _rehash(doc):
    doc["content_hash"]["value"] = content_hash(doc)
    return doc


@pytest.fixture(scope="module")
def art():
    return _build(SMOOTH, gains_source="test schedule")


# --------------------------------------------------------------------------- the artifact


def test_round_trip_with_a_schedule(art, tmp_path):
    """Version 3, schema-valid, hashed over the schedule; the load gives back the same table and the gains at
    the target (by the JAX evaluator, to 1e-12 relative: both sum the same 16 terms in another order)."""
    doc = json.loads(json.dumps(art.doc))
    assert doc["schema_version"] == af.SCHEMA_VERSION == 4
    jsonschema.validate(doc, af.ARTIFACT_SCHEMA)
    assert doc["controller"]["schedule"] == sch.schedule_to_dict(SMOOTH)  # the tuning side's document
    path = save_artifact(art, tmp_path / "controller.json")
    back = load_artifact(path)
    assert back.content_hash == art.content_hash == content_hash(doc)
    assert back.schedule == snp.schedule_from_dict(sch.schedule_to_dict(SMOOTH))
    want = _jax_gains(SMOOTH, TARGET)
    got = np.stack([np.asarray(getattr(back.gains, n), float) for n in ("lam", "k", "beta")])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=0)
    assert not np.allclose(want, np.asarray([[7.5, 7.5], [8.0, 8.0], [40.0, 40.0]]), rtol=1e-3)  # scheduled
    # the hash covers the schedule: one coefficient changed without re-hashing is refused
    doc["controller"]["schedule"]["log_scale"]["k"][0][3][3] += 1e-9
    path.write_text(json.dumps(doc))
    with pytest.raises(ArtifactError, match="content hash mismatch"):
        load_artifact(path)


def test_schedule_document_has_one_writer_for_both_sides():
    """The tuning side's document and the deploy side's table write through the one writer
    (:func:`redpar.schedule_format.schedule_document`): the table read back writes the same document."""
    for s in (SMOOTH, _spiked(), sch.GainSchedule.constant(GAINS, LO, HI, (5, 7))):
        doc = sch.schedule_to_dict(s)
        assert snp.schedule_from_dict(doc).to_dict() == doc


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda s: s["log_scale"]["beta"][1].append([0.0] * 4), "same shape"),
        (lambda s: s["log_scale"]["lam"][0][0].append(0.0), "rows of different lengths"),
        (lambda s: s["log_scale"]["lam"][0].pop(), "malformed.*log_scale/lam/0"),
        (lambda s: s["log_scale"]["k"][0].__setitem__(2, [0.0, 0.0, 0.0]), "malformed.*log_scale"),
        (lambda s: s["domain_m"].__setitem__("hi", list(s["domain_m"]["lo"])), "lo < hi"),
        (lambda s: s["base"].__setitem__("beta", [40.0, -1.0]), "malformed.*base/beta"),
        (lambda s: s.__setitem__("basis", "rbf"), "malformed.*basis"),
        (lambda s: s["log_scale"]["k"][1][0].__setitem__(0, 1e999), "finite"),
    ],
)
def test_malformed_schedules_are_refused(art, tmp_path, edit, match):
    """Each is refused by the schema or the schedule's reader, re-hashed (only the content is wrong)."""
    doc = json.loads(json.dumps(art.doc))
    edit(doc["controller"]["schedule"])
    with contextlib.suppress(ValueError):  # a non-finite number has no canonical form: the old hash stays
        _rehash(doc)
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc).replace("Infinity", "1e999"))  # a number that overflows, not a constant
    with pytest.raises(ArtifactError, match=match):
        load_artifact(path)


def test_gains_beside_a_schedule_must_be_its_gains_at_the_target(art):
    doc = json.loads(json.dumps(art.doc))
    doc["controller"]["gains"]["beta"][0] *= 1.001
    with pytest.raises(ArtifactError, match=r"gains\.beta = .* differs from the schedule's"):
        af.artifact_from_doc(_rehash(doc))


DATA = Path(__file__).resolve().parent / "data"


def test_files_of_every_earlier_version_still_load():
    """Fixture files written by the earlier layouts (``tests/data``: version 1 with constant gains, version 2
    with a schedule) load: their controller believed the bare robot, which becomes its model, and the tick
    runs
    their gains."""
    v1 = load_artifact(DATA / "artifact_v1.json")
    assert v1.schema_version == 1 and v1.schedule is None
    # no reflected inertia in the law of a version-1 controller: its model is the bare robot
    assert v1.model.to_dict() == v1.robot.to_dict() == PAPER.to_dict()
    assert TickController(v1).gains == TickGains(7.0, 8.0, 8.0, 7.5, 40.0, 35.0)
    v2 = load_artifact(DATA / "artifact_v2_schedule.json")
    assert v2.schema_version == 2 and v2.schedule is not None and v2.velocity_cutoff_hz == 100.0
    g = v2.schedule.gains_at(*v2.target)
    assert TickController(v2).gains == TickGains.from_gains(g)


def test_layout_versions_are_checked(tmp_path):
    """A schedule in a version-1 document is malformed; a version this redpar does not read is refused."""
    doc = json.loads((DATA / "artifact_v2_schedule.json").read_text())
    path = tmp_path / "v.json"
    path.write_text(json.dumps(_rehash({**doc, "schema_version": 1})))
    with pytest.raises(ArtifactError, match="needs schema_version 2 or later"):
        load_artifact(path)
    for bad in (0, 5, True, "2"):
        path.write_text(json.dumps(_rehash({**doc, "schema_version": bad})))
        with pytest.raises(ArtifactError, match="incompatible schema_version"):
            load_artifact(path)
    # the version-3 layout under an earlier version number fails that version's schema
    new = json.loads(json.dumps(_build(None, gains=GAINS).doc))
    path.write_text(json.dumps(_rehash({**new, "schema_version": 2})))
    with pytest.raises(ArtifactError, match="malformed artifact"):
        load_artifact(path)
    assert "schedule" not in new["controller"]  # constant gains: no schedule key at all


# --------------------------------------------------------------------------- the envelope


_POINT = re.compile(r"at q = \[([-0-9.e]+), ([-0-9.e]+)\] m")


def test_a_schedule_within_the_envelope_passes_every_row(art):
    assert art.allowed_unsafe == () and art.envelope_warnings == ()
    assert env.violations(art.rig, art.controller) == []
    bounds = env.bounds(art.rig, art.controller)
    # Λ, K of the schedule against the constant rows' bounds; no single β bound: it is per pose
    assert {"schedule.lam", "schedule.k"} <= set(bounds) and "beta" not in bounds
    np.testing.assert_array_equal(bounds["schedule.k"][1], bounds["k"][1])


def test_beta_above_the_limit_at_some_poses_is_refused_naming_the_worst():
    spiked = _spiked()
    with pytest.raises(ArtifactError, match=r"schedule\.beta: β\(q\) = .* > \(1 − 0\.1\)·β_max\(q\)") as ei:
        _build(spiked)
    msg = str(ei.value)
    assert "--allow-unsafe schedule.beta" in msg and "schedule.lam" not in msg and "schedule.k:" not in msg
    # the worst pose is a node of the region's grid near the spike, and the β printed is the schedule's there
    m = _POINT.search(msg.split("schedule.beta:")[1])
    assert m is not None, msg
    q = np.array([float(m.group(1)), float(m.group(2))])
    assert TEST_DISC.contains(*q)
    u = (q - LO) / (HI - LO)
    assert np.all(np.abs(u - 1 / 3) < 0.2), u  # the basis function of control point (1, 1) peaks at 1/3
    beta_q = _jax_gains(spiked, q)[2]
    printed = re.search(r"β\(q\) = \[([0-9.e+]+), ([0-9.e+]+)\]", msg).groups()
    np.testing.assert_allclose([float(v) for v in printed], beta_q, rtol=1e-3)  # printed to 4 digits
    # the target's own gains are within the limit there: only the other poses fail
    at = _jax_gains(spiked, TARGET)
    lim = env.beta_limit(allowed_model(), SMCGains(lam=at[0], k=at[1], beta=at[2]), np.array([TARGET]),
                         sample_period=1e-3, velocity_cutoff_hz=100.0)
    assert np.all(at[2] <= np.asarray(lim.bound))
    allowed = _build(spiked, allow_unsafe=["schedule.beta"])
    assert allowed.allowed_unsafe == ("schedule.beta",) and allowed.doc["allowed_unsafe"] == ["schedule.beta"]
    assert len(allowed.envelope_warnings) == 1
    assert allowed.envelope_warnings[0].startswith("export: unsafe (allowed): schedule.beta:")


def test_k_and_lam_of_the_schedule_are_checked_per_pose():
    """Interior control points (the basis of (1, 2) and (2, 1) peaks at (4/9)² ≈ 0.2 inside the disc): Λ_x
    up to 7.5·e^(15·0.2) ≈ 150 /s > min(π·f_c, 0.1/T) = 100 /s; K_y up to about 8·e^0.4 ≈ 12 N, above the
    torque reserve (≈ 9 N)."""
    c = _smooth_log_scale()
    c[0, 0, 1, 2] = 15.0
    c[1, 1, 2, 1] = 2.0
    s = SMOOTH.with_log_scale(c)
    with pytest.raises(ArtifactError) as ei:
        _build(s)
    msg = str(ei.value)
    assert "schedule.k: K(q) =" in msg and "schedule.lam: Λ(q) =" in msg
    every = ["schedule.k", "schedule.lam", "schedule.beta"]
    ok = _build(s, allow_unsafe=every)
    assert {"schedule.k", "schedule.lam"} <= set(ok.allowed_unsafe)
    bounds = env.bounds(ok.rig, ok.controller)
    for name, row, axis in (("lam", 0, 0), ("k", 1, 1)):
        m = _POINT.search(msg.split(f"schedule.{name}:")[1])
        q = np.array([float(v) for v in m.groups()])
        assert TEST_DISC.contains(*q)
        assert _jax_gains(s, q)[row, axis] > bounds[f"schedule.{name}"][1][axis]


def test_a_domain_not_covering_the_region_is_refused():
    small = sch.GainSchedule.constant(GAINS, np.asarray(CENTROID) - 0.12, np.asarray(CENTROID) + 0.12)
    with pytest.raises(ArtifactError, match=r"schedule\.domain: the domain .* does not cover the") as ei:
        _build(small)
    # the disc reaches 0.15 m from the centroid, the box 0.12 m: 0.03 m short
    assert re.search(r"0\.03 m short", str(ei.value)), str(ei.value)
    allowed = _build(small, allow_unsafe=["schedule.domain"])
    assert allowed.allowed_unsafe == ("schedule.domain",)
    # a target outside the domain has no gains at all: refused whatever is allowed
    with pytest.raises(ArtifactError, match="outside the schedule's domain"):
        _build(small, target=(0.33, 0.1), allow_unsafe=["schedule.domain"])


def test_schedule_fields_are_allow_unsafe_names():
    assert {"schedule.beta", "schedule.k", "schedule.lam", "schedule.domain"} <= set(env.UNSAFE_FIELDS)
    with pytest.raises(InvalidInputError, match="unknown field"):
        env.check_allow_unsafe(["schedule.gamma"])
    with pytest.raises(InvalidInputError, match="gains or a schedule"):
        build_artifact(gains=GAINS, schedule=sch.schedule_to_dict(SMOOTH), region=TEST_DISC)


# --------------------------------------------------------------------------- the tick


def _smc_tau_jax(p, gains, q, qd, q_des):
    dyn = mj.task_dynamics(p, q, qd)
    return mj.min_norm_distribution(dyn.jacobian, control.smc_force(p, gains, q, qd, q_des, dyn=dyn))


_SMC_JAX = jax.jit(_smc_tau_jax)


def test_tick_uses_the_schedules_gains_at_the_target(art):
    """The tick's torque is the JAX law's with the JAX evaluator's gains at the target (1e-9 N·m: the scalar
    mirror's agreement with the JAX law, tests/test_deploy_controller.py); a target change re-evaluates."""
    ctrl = TickController(art)
    want = _jax_gains(SMOOTH, TARGET)
    np.testing.assert_allclose(np.asarray(ctrl.gains, float).reshape(3, 2), want, rtol=1e-12, atol=0)
    assert ctrl.target == TickTarget(*TARGET)
    g = SMCGains(lam=want[0], k=want[1], beta=want[2])
    path = [(0.25 + 2e-4 * k, 0.12 - 1.5e-4 * k) for k in range(6)]
    raws = [ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(*q)) for q in path]
    ctrl.reset()
    for raw in raws:
        ctrl.step(*raw, 1e-3)
        tau = np.asarray(_SMC_JAX(art.model, g, jnp.asarray([ctrl.x, ctrl.y]), jnp.asarray([ctrl.vx,
            ctrl.vy]),
                                  jnp.asarray(TARGET)))
        np.testing.assert_allclose([ctrl.tau_cmd1, ctrl.tau_cmd2, ctrl.tau_cmd3], tau, rtol=0, atol=1e-9)
    # a target change: the gains there, evaluated once (the tick reads the stored TickGains)
    new = (0.22, 0.15)
    ctrl.set_target(*new)
    want2 = _jax_gains(SMOOTH, new)
    assert not np.allclose(want2, want, rtol=1e-3)
    assert ctrl.target == TickTarget(*new)
    np.testing.assert_allclose(np.asarray(ctrl.gains, float).reshape(3, 2), want2, rtol=1e-12, atol=0)
    assert type(ctrl.gains) is TickGains
    for bad in ((math.nan, 0.1), (0.05, 0.3)):
        with pytest.raises(InvalidInputError):
            ctrl.set_target(*bad)
    assert ctrl.target == TickTarget(*new)  # a refused target changes nothing


def test_closed_loop_with_a_schedule_reaches_the_target(art, tmp_path):
    """2 s on the simulated board (virtual clock) from the centroid, with the scheduled gains: within the
    friction band of the target (sub-millimetre, as the constant-gain loop test)."""
    clock = VirtualClock()
    board = SimBoard(clock=clock)
    log = TickLog(tmp_path, capacity=2100)
    res = run_loop(art, board, LoopConfig(duration_s=2.0, handle_signals=False), clock=clock, log=log)
    assert res.stop_reason == "completed" and res.ticks == 2000
    assert math.hypot(board.q[0] - TARGET[0], board.q[1] - TARGET[1]) < 1e-3
    data = read_log(tmp_path)
    assert abs(data["x"][-2] - TARGET[0]) < 1e-3 and abs(data["y"][-2] - TARGET[1]) < 1e-3


# --------------------------------------------------------------------------- redpar export --gains


def _cli(args):
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        code = main(args)
    return code, out.getvalue(), err.getvalue()


def test_export_reads_a_tuned_schedule(tmp_path):
    """``--gains tuned.json`` with a schedule: carried in the artifact, constant gains = the schedule's at the
    target, the file's velocity_cutoff_hz; a domain short of the region is exit 4 unless allowed."""
    from redpar.deploy import conservative_disc

    disc = conservative_disc(PAPER)
    x0, y0, x1, y1 = disc.bounds()
    lo, hi = np.array([x0, y0]) - 0.005, np.array([x1, y1]) + 0.005
    s = sch.GainSchedule.constant(GAINS, lo, hi).with_log_scale(_smooth_log_scale())
    tuned = tmp_path / "tuned.json"
    tuned.write_text(json.dumps({"gains": {"lam": [7.5, 7.5], "k": [8.0, 8.0], "beta": [40.0, 40.0]},
                                 "schedule": sch.schedule_to_dict(s), "velocity_cutoff_hz": 80.0}))
    out = tmp_path / "c.json"
    target = (float(disc.params["centre_m"][0]) + 0.02, float(disc.params["centre_m"][1]) - 0.01)
    code, text, err = _cli(["export", "--gains", str(tuned), "--region", "disc", "--target",
                            f"{target[0]!r},{target[1]!r}", "--out", str(out), "--json"])
    assert code == 0, err
    info = json.loads(text)
    assert info["schedule"] is True
    back = load_artifact(out)
    assert back.schedule == snp.schedule_from_dict(sch.schedule_to_dict(s))
    assert back.velocity_cutoff_hz == 80.0
    np.testing.assert_allclose(np.asarray([info["gains"][n] for n in ("lam", "k", "beta")]),
                               _jax_gains(s, target), rtol=1e-12, atol=0)
    short = sch.GainSchedule.constant(GAINS, lo + 0.02, hi)
    tuned.write_text(json.dumps({"schedule": sch.schedule_to_dict(short)}))
    out.unlink()
    code, _, err = _cli(["export", "--gains", str(tuned), "--region", "disc", "--target",
                         f"{target[0]!r},{target[1]!r}", "--out", str(out)])
    assert code == EXIT_CODES["artifact"] and "schedule.domain" in err and not out.exists(), err
    assert len(err.strip().splitlines()) == 1
    code, _, err = _cli(["export", "--gains", str(tuned), "--region", "disc", "--target",
                         f"{target[0]!r},{target[1]!r}", "--out", str(out),
                         "--allow-unsafe", "schedule.domain"])
    assert code == 0 and "unsafe (allowed): schedule.domain" in err, err
    # a bad schedule in the file is exit 3 naming the field
    doc = sch.schedule_to_dict(s)
    doc["log_scale"]["beta"][0][0][0] = "x"
    tuned.write_text(json.dumps({"schedule": doc}))
    code, _, err = _cli(["export", "--gains", str(tuned), "--region", "disc",
                         "--out", str(tmp_path / "d.json")])
    assert code == EXIT_CODES["invalid_input"] and "schedule/log_scale/beta/0/0/0" in err, err
