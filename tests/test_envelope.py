"""redpar.envelope: the β limit's assumptions checked (friction and extra inertia only raise it), the table of
bounds, the hard caps and physical ranges no flag passes, overflow named as overflow, and no NumPy warning."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from redpar import envelope as env
from redpar.deploy import Region, SafetyLimits
from redpar.errors import ArtifactError
from redpar.params import DriveParams, RobotParams, SMCGains
from redpar.spec import ControllerSpec, Rig, controller_model, default_limits
from redpar.verify import linear
from tests.deploy_helpers import TEST_DISC

PAPER = RobotParams.paper()
MODEL = controller_model(PAPER, DriveParams())
POSES = np.array([[0.3, 0.1], [0.205, 0.118], [0.15, 0.16], [0.26, 0.2]])


def _rig(robot=PAPER, drive=None, limits=None, region=TEST_DISC, bits=24):
    drive = DriveParams() if drive is None else drive
    return Rig(
        robot=robot,
        drive=drive,
        limits=default_limits(drive, region) if limits is None else limits,
        region=region,
        counter_bits=bits,
    )


@settings(max_examples=12, deadline=None)
@given(
    i=st.integers(0, len(POSES) - 1),
    lam=st.floats(2.0, 60.0),
    k=st.floats(2.0, 12.0),
    fc=st.floats(20.0, 400.0),
    b=st.floats(1e-3, 0.05),
    extra=st.floats(0.1, 1.0),
)
def test_friction_and_extra_inertia_only_raise_the_limit(i, lam, k, fc, b, extra):
    """The β limit assumes the plant is the controller's own model without friction.  A plant with viscous
    friction at the joints, or with more rotor inertia than the model holds (a heavier plant), is stable at
    least up to the same β: the assumption is conservative, not assumed."""
    q = POSES[i]
    g = SMCGains(lam=lam, k=k, beta=1.0)
    kw = {"velocity_cutoff_hz": fc, "rtol": 1e-8}
    base = linear.beta_max(MODEL, g, q, plant=MODEL, **kw)
    viscous = linear.beta_max(MODEL, g, q, plant=MODEL, viscous=b, **kw)
    heavier = MODEL.replace(actuator_inertia=np.asarray(MODEL.actuator_inertia) * (1.0 + extra))
    heavy = linear.beta_max(MODEL, g, q, plant=heavier, **kw)
    assert viscous >= base * (1 - 1e-7) and heavy >= base * (1 - 1e-7)
    assert heavy > base  # strictly: the lightest direction's mass grows
    # the envelope's coarser sweep (73 steps over 10⁶) finds the limit the fine one (161 over 10⁵) finds
    s = env.beta_scale(MODEL, g, q[None, :], sample_period=1e-3, velocity_cutoff_hz=fc)[0]
    assert s == pytest.approx(base, rel=1e-7)


def test_the_limit_is_the_linear_engine_with_the_assumptions_spelled_out():
    """beta_limit over points is the least verify.linear.beta_max_map with no delay, the estimator at f_c and
    plant = model; per-axis slopes scale with s*; the assumptions are reported beside the number."""
    g = SMCGains(lam=(7.5, 12.0), k=(8.0, 6.0), beta=(40.0, 30.0))
    lim = env.beta_limit(MODEL, g, POSES, sample_period=1e-3, velocity_cutoff_hz=80.0)
    same = SMCGains(lam=(7.5, 12.0), k=(8.0 * 40.0, 6.0 * 30.0), beta=1.0)
    direct = linear.beta_max_map(MODEL, same, POSES, plant=MODEL, velocity_cutoff_hz=80.0, rtol=1e-10)
    assert lim.scale == pytest.approx(direct.min(), rel=1e-8)
    np.testing.assert_allclose(lim.beta_max, lim.scale * np.array([40.0, 30.0]), rtol=1e-12)
    np.testing.assert_allclose(lim.worst_point, POSES[int(np.argmin(direct))])
    d = lim.to_dict()
    assert d["beta_limit_assumptions"]["computation_delay_samples"] == 0
    assert d["beta_limit_assumptions"]["velocity_cutoff_hz"] == 80.0
    assert env.BetaLimit.from_dict(d) == lim and "β limit" in lim.line()
    np.testing.assert_allclose(d["beta_bound_s_per_m"], 0.9 * np.asarray(lim.beta_max), rtol=1e-12)


def test_the_table_names_every_guarded_field_with_a_reason():
    assert env.UNSAFE_FIELDS == tuple(b.field for b in env.BOUNDS)
    assert len(set(env.UNSAFE_FIELDS)) == len(env.UNSAFE_FIELDS)
    assert all(b.bound and len(b.reason) > 20 for b in env.BOUNDS)
    assert not set(env.HARD_FIELDS) & {"beta", "lam", "k", "region", "target"}
    assert env.BETA_MARGIN == 0.1


@pytest.mark.parametrize(
    ("field", "limits"),
    [
        ("limits.watchdog_s", {"watchdog_s": 1e300, "stale_after_s": 3e-3}),
        ("limits.stale_after_s", {"stale_after_s": 5.0, "watchdog_s": 0.05}),
        ("limits.max_stale_reads", {"max_stale_reads": 10**6}),
        ("limits.task_speed_m_s", {"task_speed_m_s": 1e9}),
        ("limits.closure_residual_m", {"closure_residual_m": 1.0}),
        ("limits.min_sin_alpha", {"min_sin_alpha": 0.0}),
    ],
)
def test_hard_caps_are_refused_whatever_is_allowed(field, limits):
    """A mechanism's own limit — a watchdog that fires, a staleness trip that trips, trip limits that trip —
    is refused naming the field even with every --allow-unsafe field given."""
    base = {"torque_nm": (2.0, 2.0, 2.0), "min_sin_alpha": 0.3}
    rig = _rig(limits=SafetyLimits(**{**base, **limits}))
    found = [v for v in env.rig_violations(rig) if v.field == field]
    assert found and found[0].hard and "hard cap" in found[0].message
    with pytest.raises(ArtifactError, match=f"{field}: .*hard cap"):
        env.refuse(env.rig_violations(rig), env.UNSAFE_FIELDS, "test")


@pytest.mark.parametrize(
    ("field", "robot", "drive", "bits"),
    [
        ("robot.proximal_mass", PAPER.replace(proximal_mass=1e6), None, 24),
        ("robot.proximal_length", PAPER.replace(proximal_length=1e6), None, 24),
        ("calibration.encoder.counter_bits", PAPER, None, 8),
        ("drive.gear_ratio", PAPER, DriveParams(gear_ratio=1e5), 24),
        ("drive.torque_per_volt", PAPER, DriveParams(torque_per_volt=1e9), 24),
        ("robot.distal_inertia", PAPER.replace(distal_inertia=50.0), None, 24),
    ],
)
def test_absurd_models_are_refused_naming_the_field_and_silently(field, robot, drive, bits):
    """Physically absurd rigs are refused naming the field, before anything is computed for them, and no
    NumPy warning is raised on the way (errors are one line)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rig = _rig(robot=robot, drive=drive, bits=bits)
        found = env.rig_violations(rig)
    assert [v.field for v in found] == [field] and found[0].hard


def test_an_overflowing_switching_gain_is_reported_as_overflow(tmp_path):
    """K and β whose arithmetic would overflow float64 are refused as the overflow they are (not as a
    non-finite K), in one line and with no NumPy warning: by the gains' own validation when the artifact is
    read, and by the envelope for a product K·β that overflows."""
    import json

    from redpar.deploy import build_artifact, content_hash, load_artifact

    doc = json.loads(json.dumps(build_artifact(region=TEST_DISC).doc))
    doc["controller"]["gains"]["k"] = [1e200, 1e200]
    doc["controller"]["gains"]["beta"] = [1e200, 1e200]
    doc["content_hash"]["value"] = content_hash(doc)
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ArtifactError, match="overflow"):
            load_artifact(path)
    rig = _rig()
    spec = ControllerSpec.build(rig, SMCGains(lam=7.5, k=8.0, beta=40.0), (0.3, 0.1), 100.0)
    huge = SMCGains(lam=7.5, k=1e59, beta=1e59)
    object.__setattr__(huge, "k", np.full(2, 1e300))  # past the gains' own check: the envelope's
    object.__setattr__(huge, "beta", np.full(2, 1e300))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        found = env.violations(rig, replace(spec, gains=huge))
    beta = [v.message for v in found if v.field == "beta"]
    assert beta and "overflows" in beta[0] and "K·β" in beta[0]


def test_refuse_lists_the_soft_fields_to_allow_and_returns_warnings():
    rig = _rig()
    spec = ControllerSpec.build(rig, SMCGains(lam=7.5, k=8.0, beta=500.0), (0.3, 0.1), 100.0)
    found = env.violations(rig, spec)
    with pytest.raises(ArtifactError, match=r"--allow-unsafe beta overrides"):
        env.refuse(found, (), "x")
    warns = env.refuse(found, ("beta",), "x")
    assert len(warns) == 1 and warns[0].startswith("x: unsafe (allowed): beta: ")


def test_clip_region_keeps_the_cells_inside_a_box():
    reg = env.default_region(PAPER)
    lo, hi = (0.15, 0.07), (0.26, 0.17)
    clipped = env.clip_region(reg, lo, hi)
    c = np.asarray(clipped.params["cells_m"])
    assert len(c) < len(reg.params["cells_m"]) and np.all(c[:, :2] >= lo) and np.all(c[:, 2:] <= hi)
    assert env.clip_region(TEST_DISC, lo, hi) is TEST_DISC  # other shapes are kept
    assert isinstance(clipped, Region)
    # the coarse cells across the box's edge keep their part inside it: on a 0.5 mm grid of the box, every
    # point of the region more than one grid step (1 mm) inside the box's edge is in the clipped region
    xs, ys = np.meshgrid(np.arange(lo[0] + 1e-3, hi[0] - 1e-3, 5e-4),
                         np.arange(lo[1] + 1e-3, hi[1] - 1e-3, 5e-4))
    pts = np.stack([xs.ravel(), ys.ravel()], axis=1)
    np.testing.assert_array_equal(clipped.contains_many(pts), reg.contains_many(pts))
