"""The controller artifact: schema, hash, refusal of malformed / tampered / incompatible files; regions;
export."""

from __future__ import annotations

import json
import math
import re

import jax.numpy as jnp
import numpy as np
import pytest

import redpar  # noqa: F401
from redpar import envelope as env_mod
from redpar import model_jax as mj
from redpar.cli import main
from redpar.deploy import (
    SCHEMA_VERSION,
    HardwareProfile,
    Region,
    SafetyLimits,
    build_artifact,
    certified_cells,
    conservative_disc,
    content_hash,
    gains_from_file,
    load_artifact,
    read_log,
    save_artifact,
)
from redpar.envelope import BETA_MARGIN, UNSAFE_FIELDS
from redpar.errors import EXIT_CODES, ArtifactError, InvalidInputError
from redpar.params import DriveParams, RobotParams, SMCGains
from tests.deploy_helpers import CENTROID, TEST_DISC

PAPER = RobotParams.paper()
DISC = TEST_DISC


@pytest.fixture(scope="module")
def art():
    return build_artifact(
        gains=SMCGains(lam=(7.0, 8.0), k=(8.0, 9.0), beta=(40.0, 30.0)),
        region=DISC,
        created_utc="2026-01-01T00:00:00Z",
        gains_source="test",
    )


@pytest.fixture()
def path(art, tmp_path):
    return save_artifact(art, tmp_path / "controller.json")


def _rewrite(path, fn, rehash=False):
    doc = json.loads(path.read_text())
    fn(doc)
    if rehash:
        doc["content_hash"]["value"] = content_hash(doc)
    path.write_text(json.dumps(doc))
    return path


def test_round_trip_is_exact(art, path):
    back = load_artifact(path, HardwareProfile.default())
    assert back.content_hash == art.content_hash == content_hash(json.loads(path.read_text()))
    assert back.doc == json.loads(json.dumps(art.doc))
    np.testing.assert_array_equal(np.asarray(back.gains.beta), [40.0, 30.0])
    assert back.target == (0.3, 0.1) and back.region.contains(0.3, 0.1)
    assert back.drive.encoder_cpr == 500.0 and back.sample_period == 1e-3
    assert back.doc["schema_version"] == SCHEMA_VERSION and back.doc["redpar_version"] == redpar.__version__
    # the hash covers the content, not the layout
    path.write_text(json.dumps(art.doc, indent=None, sort_keys=False))
    assert load_artifact(path).content_hash == art.content_hash


def test_tampered_artifact_is_refused(path):
    _rewrite(path, lambda d: d["controller"]["gains"]["k"].__setitem__(0, 80.0))
    with pytest.raises(ArtifactError, match="content hash mismatch"):
        load_artifact(path)


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d["rig"].pop("limits"), "malformed.*limits"),
        (lambda d: d["controller"]["gains"].__setitem__("beta", [40.0]), "malformed.*beta"),
        (lambda d: d["rig"]["robot"].__setitem__("working_mode", [1.0, 0.0, 1.0]), "malformed.*working_mode"),
        (lambda d: d.__setitem__("extra", 1), "malformed"),
        (lambda d: d["rig"]["limits"].__setitem__("torque_nm", [2.0, -1.0, 2.0]), "malformed.*torque_nm"),
        (lambda d: d["rig"]["robot"].__setitem__("proximal_mass", [0.1, 0.1, "heavy"]),
         "malformed.*proximal_mass"),
        (lambda d: d["controller"].pop("model"), "malformed.*model"),
        (lambda d: d["controller"]["model"].__setitem__("proximal_length", 0.25),
            "model differs from rig.robot"),
    ],
)
def test_malformed_artifacts_are_refused(path, edit, match):
    _rewrite(path, edit, rehash=True)
    with pytest.raises(ArtifactError, match=match):
        load_artifact(path)


def test_incompatible_schema_version_is_refused(path):
    _rewrite(path, lambda d: d.__setitem__("schema_version", SCHEMA_VERSION + 1), rehash=True)
    with pytest.raises(ArtifactError, match="incompatible schema_version"):
        load_artifact(path)


def test_not_json_nan_and_missing_are_refused(tmp_path, path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ArtifactError, match="not valid JSON"):
        load_artifact(bad)
    bad.write_text(path.read_text().replace('"dac_range_v": 10.0', '"dac_range_v": NaN'))
    with pytest.raises(ArtifactError, match="not valid JSON"):
        load_artifact(bad)
    with pytest.raises(InvalidInputError, match="no such artifact"):  # a missing file is bad input (exit 3)
        load_artifact(tmp_path / "missing.json")


def test_geometry_or_calibration_mismatch_is_refused(path):
    moved = PAPER.replace(
        base_positions=np.asarray(PAPER.base_positions) + np.array([[0, 0], [0.01, 0], [0, 0]])
    )
    with pytest.raises(ArtifactError, match="hardware profile.*base_positions"):
        load_artifact(path, HardwareProfile(moved, DriveParams()))
    with pytest.raises(ArtifactError, match="encoder_cpr"):
        load_artifact(path, HardwareProfile(PAPER, DriveParams(encoder_cpr=1000.0)))
    with pytest.raises(ArtifactError, match="working_mode"):
        load_artifact(path, HardwareProfile(RobotParams.paper((1, 1, -1)), DriveParams()))
    with pytest.raises(ArtifactError, match="exceed the hardware's torque limits"):
        load_artifact(path, HardwareProfile(PAPER, DriveParams(torque_limit=1.0)))


def test_target_outside_the_region_is_refused():
    with pytest.raises(ArtifactError, match="outside the artifact's region"):
        build_artifact(region=DISC, target=(0.05, 0.3))


def test_gains_file_shapes(tmp_path):
    f = tmp_path / "tuned.json"
    f.write_text(
        json.dumps({"gains": {"lam": [6.0, 7.0], "k": [9.0, 10.0], "beta": [35.0, 45.0]}, "objective": 0.1})
    )
    g = gains_from_file(f)  # the one reader of tuned.json (redpar.tuned), errors exit 3
    np.testing.assert_array_equal(np.asarray(g.k), [9.0, 10.0])
    f.write_text(json.dumps({"gains": {"lam": [6.0, 7.0], "k": [9.0, -1.0], "beta": [35.0, 45.0]}}))
    with pytest.raises(InvalidInputError, match="gains/k"):
        gains_from_file(f)
    f.write_text(json.dumps({"gains": {"lam": [6.0, 7.0]}}))
    with pytest.raises(InvalidInputError, match="'k' is a required property"):
        gains_from_file(f)


def test_regions_contain():
    box = Region(shape="box", params={"lo_m": [0.0, 0.0], "hi_m": [1.0, 2.0]})
    assert box.contains(0.5, 1.9) and not box.contains(1.1, 0.5)
    tri = Region(shape="polygon", params={"vertices_m": [[0, 0], [1, 0], [0, 1]]})
    assert tri.contains(0.2, 0.2) and not tri.contains(0.6, 0.6)
    cells = Region(
        shape="cells", params={"cells_m": [[0, 0, 0.002, 0.001], [0.002, 0, 0.003, 0.003]], "grid_m": 0.001}
    )
    assert cells.contains(0.0015, 0.0005) and cells.contains(0.0025, 0.0025)
    assert not cells.contains(0.0015, 0.0015) and not cells.contains(-1e-4, 0.0)
    with pytest.raises(ArtifactError, match="invalid parameters"):
        Region(shape="disc", params={"centre_m": [0, 0], "radius_m": -1.0})
    with pytest.raises(ArtifactError, match="not one of"):
        Region(shape="ellipse", params={})
    # an inverted cell in x, in y, and a cell off the grid
    for bad in ([[0.002, 0, 0.001, 0.001]], [[0, 0.001, 0.001, 0.0]], [[0, 0, 0.0015, 0.001]]):
        with pytest.raises(ArtifactError, match="invalid parameters"):
            Region(shape="cells", params={"cells_m": bad, "grid_m": 0.001})


def test_conservative_disc_margins_hold_inside():
    reg = conservative_disc(PAPER, 0.3, 0.3, n_radii=80, n_angles=90)
    r = reg.params["radius_m"]
    assert 0.1 < r < 0.2
    # the radius lies on the polar grid: a whole number of radial steps (l1 + l2)/n_radii = 5 mm
    step = (PAPER.proximal_length + PAPER.distal_length) / 80
    assert abs(r / step - round(r / step)) < 1e-9
    assert reg.params["centre_m"] == pytest.approx(list(CENTROID), abs=1e-15)
    # provenance recorded in every artifact: the function that produced the region
    assert reg.source.split(" ")[0] == "redpar.deploy.region.conservative_disc"
    assert reg.margins == {"min_sin_alpha": 0.3, "min_sigma_min_u": 0.3}
    # about another centre: centred there, and smaller (the centroid is the best-conditioned pose)
    off = conservative_disc(PAPER, 0.3, 0.3, centre=(CENTROID[0] + 0.02, CENTROID[1]), n_radii=80,
                            n_angles=90)
    assert off.params["centre_m"] == [CENTROID[0] + 0.02, CENTROID[1]]
    assert off.params["radius_m"] < r
    rng = np.random.default_rng(1)
    for _ in range(200):
        a, rr = rng.uniform(0, 2 * math.pi), r * math.sqrt(rng.uniform())
        q = jnp.asarray([CENTROID[0] + rr * math.cos(a), CENTROID[1] + rr * math.sin(a)])
        m = mj.singularity_margins(PAPER, q)
        assert float(jnp.min(m.sin_alpha)) >= 0.3 and float(m.sigma_min_u) >= 0.3


def test_certified_cells_agree_with_verify():
    from redpar.verify.singularity import certify_region, region_contains

    reg = certified_cells(PAPER, 0.3, 0.3)
    ref = certify_region(PAPER, 0.3, 0.3)
    pts = np.random.default_rng(0).uniform([0.0, -0.05], [0.41, 0.36], size=(4000, 2))
    mine = np.array([reg.contains(*p) for p in pts])
    np.testing.assert_array_equal(mine, region_contains(ref, pts))
    assert reg.margins["min_sin_alpha"] == 0.3 and reg.source.endswith("certify_region")


def test_cli_export_and_refusal_exit_code(tmp_path):
    gains = tmp_path / "tuned.json"
    gains.write_text(json.dumps({"gains": {"lam": [7.5, 7.5], "k": [8.0, 8.0], "beta": [45.0, 45.0]}}))
    out = tmp_path / "controller.json"
    assert main(["export", "--gains", str(gains), "--region", "disc", "--out", str(out)]) == 0
    art = load_artifact(out)
    assert art.gains_source == "file:tuned.json" and np.asarray(art.gains.beta).tolist() == [45.0, 45.0]
    assert art.region.shape == "disc"
    _rewrite(out, lambda d: d["rig"]["limits"].__setitem__("task_speed_m_s", 100.0))
    code = main(["deploy", "--artifact", str(out), "--duration", "0.1", "--out", str(tmp_path / "run")])
    assert code == EXIT_CODES["artifact"] == 4
    assert not (tmp_path / "run" / "summary.json").exists()  # refused before anything ran


# --------------------------------------------------------------------------- the safe envelope

#: Gains well inside every gain bound on the test disc (β bound ≈ 75 s/m at K = 5 N, K bound ≈ 9.1 N, Λ bound
#: 100 /s), so that moving one field across its bound moves no other field across its own.
ENV_GAINS = SMCGains(lam=7.5, k=5.0, beta=20.0)


@pytest.fixture(scope="module")
def env():
    art = build_artifact(gains=ENV_GAINS, region=DISC, created_utc="2026-01-01T00:00:00Z",
                         gains_source="test")
    return json.loads(json.dumps(art.doc)), env_mod.bounds(art.rig, art.controller)


def _edited(base, edits, path):
    """``base`` with dotted-path ``edits`` applied, validly re-hashed, written to ``path``."""
    doc = json.loads(json.dumps(base))
    for dotted, value in edits.items():
        *head, last = dotted.split(".")
        node = doc
        for h in head:
            node = node[h]
        node[last] = value
    doc["content_hash"]["value"] = content_hash(doc)
    path.write_text(json.dumps(doc))
    return path


def _axes(v):
    return [float(x) for x in np.broadcast_to(np.asarray(v, float), (2,))]


def _certified_plus_one_cell():
    """The certified cells (margins 0.3) and the same cells with one 1 mm cell added just left of the
    leftmost one: inside, and outside by one finest cell."""
    reg = certified_cells(PAPER, 0.3, 0.3)
    cells = np.asarray(reg.params["cells_m"])
    h = reg.params["grid_m"]
    c = cells[np.argmin(cells[:, 0])]
    extra = [c[0] - h, c[1], c[0], c[1] + h]
    out = reg.to_dict()
    out["params"] = {"cells_m": cells.tolist() + [extra], "grid_m": h}
    return reg.to_dict(), out


_TARGET_EDGE = 0.15  # the test disc's radius


# (field, edits just outside the bound, edits just inside), edits computed from the base's bounds
ENVELOPE_CASES = {
    "beta": (
        lambda b: {"controller.gains.beta": _axes(b["beta"][1] * 1.001)},
        lambda b: {"controller.gains.beta": _axes(b["beta"][1] * 0.999)},
    ),
    "lam": (
        lambda b: {"controller.gains.lam": _axes(b["lam"][1] * 1.001)},
        lambda b: {"controller.gains.lam": _axes(b["lam"][1])},
    ),
    "k": (
        lambda b: {"controller.gains.k": _axes(b["k"][1] * 1.001)},
        lambda b: {"controller.gains.k": _axes(b["k"][1] * 0.999)},
    ),
    "estimator.cutoff_hz": (
        lambda b: {"controller.estimator.cutoff_hz": 500.5},
        lambda b: {"controller.estimator.cutoff_hz": 500.0},
    ),
    "limits.task_speed_m_s": (
        lambda b: {"rig.limits.task_speed_m_s": 2.002},
        lambda b: {"rig.limits.task_speed_m_s": 2.0},
    ),
    "limits.closure_residual_m/upper": (
        lambda b: {"rig.limits.closure_residual_m": 5.01e-3},
        lambda b: {"rig.limits.closure_residual_m": 5.0e-3},
    ),
    "limits.closure_residual_m/lower": (
        lambda b: {"rig.limits.closure_residual_m": b["limits.closure_residual_m"][0] * 0.99},
        lambda b: {"rig.limits.closure_residual_m": b["limits.closure_residual_m"][0] * 1.01},
    ),
    "limits.min_sin_alpha": (
        lambda b: {"rig.limits.min_sin_alpha": 0.299},
        lambda b: {"rig.limits.min_sin_alpha": 0.3},
    ),
    "limits.stale_after_s/lower": (
        lambda b: {"rig.limits.stale_after_s": 0.99e-3},
        lambda b: {"rig.limits.stale_after_s": 1.0e-3},
    ),
    "limits.stale_after_s/upper": (
        lambda b: {"rig.limits.stale_after_s": 0.0501},
        lambda b: {"rig.limits.stale_after_s": 0.05},
    ),
    "limits.max_stale_reads": (
        lambda b: {"rig.limits.max_stale_reads": 51},
        lambda b: {"rig.limits.max_stale_reads": 50},
    ),
    "limits.watchdog_s/upper": (
        lambda b: {"rig.limits.watchdog_s": 0.2002},
        lambda b: {"rig.limits.watchdog_s": 0.2},
    ),
    "limits.watchdog_s/lower": (  # 3 periods; staleness and stale reads moved inside the shorter timeout
        lambda b: {"rig.limits.watchdog_s": 2.99e-3, "rig.limits.stale_after_s": 1e-3,
            "rig.limits.max_stale_reads": 2},
        lambda b: {"rig.limits.watchdog_s": 3.0e-3, "rig.limits.stale_after_s": 1e-3,
            "rig.limits.max_stale_reads": 2},
    ),
    "region": (
        lambda b: {"rig.region": _certified_plus_one_cell()[1]},
        lambda b: {"rig.region": _certified_plus_one_cell()[0]},
    ),
    "target": (
        lambda b: {"controller.target_m": [CENTROID[0] + _TARGET_EDGE + 1e-6, CENTROID[1]]},
        lambda b: {"controller.target_m": [CENTROID[0] + _TARGET_EDGE - 1e-6, CENTROID[1]]},
    ),
}


@pytest.mark.parametrize("case", list(ENVELOPE_CASES))
def test_envelope_bound_refuses_outside_accepts_inside(env, tmp_path, case):
    """Just outside a bound: refused naming that field (and no other); allowed with ``allow_unsafe`` and
    recorded; just inside: accepted without warning."""
    field = case.split("/")[0]
    base, bounds = env
    outside, inside = ENVELOPE_CASES[case]
    bad = _edited(base, outside(bounds), tmp_path / "outside.json")
    with pytest.raises(ArtifactError, match="outside the safe envelope") as err:
        load_artifact(bad)
    assert re.findall(r"--allow-unsafe (\S+)", str(err.value)) == [field]
    assert f"; {field}: " in str(err.value) or f"envelope: {field}: " in str(err.value)
    allowed = load_artifact(bad, allow_unsafe=[field])
    assert allowed.allowed_unsafe == (field,)
    assert len(allowed.envelope_warnings) == 1
    assert f"unsafe (allowed): {field}: " in allowed.envelope_warnings[0]
    good = load_artifact(_edited(base, inside(bounds), tmp_path / "inside.json"))
    assert good.envelope_warnings == () and good.allowed_unsafe == ()


def test_every_guard_disabled_is_refused_naming_each(env, tmp_path):
    """The issue's case: speed and closure 1e100, min|sin α| 0, staleness and watchdog 1e100 s, a ±1e9 m
    region — validly re-hashed.  The limits are beyond their hard caps (named, with no --allow-unsafe hint:
    nothing passes them); the region is a soft bound (named with its --allow-unsafe hint)."""
    base, _ = env
    edits = {
        "rig.limits.task_speed_m_s": 1e100,
        "rig.limits.closure_residual_m": 1e100,
        "rig.limits.min_sin_alpha": 0.0,
        "rig.limits.stale_after_s": 1e100,
        "rig.limits.watchdog_s": 1e100,
        "rig.region": {"shape": "box", "description": "", "params": {"lo_m": [-1e9, -1e9], "hi_m": [1e9,
            1e9]},
                   "margins": {"min_sin_alpha": 0.3}, "source": ""},
    }
    path = _edited(base, edits, tmp_path / "open.json")
    with pytest.raises(ArtifactError) as err:
        load_artifact(path)
    named = set(re.findall(r"--allow-unsafe (\S+)", str(err.value)))
    assert named == {"region"}
    for hard in ("limits.task_speed_m_s", "limits.closure_residual_m", "limits.min_sin_alpha",
                 "limits.stale_after_s", "limits.watchdog_s"):
        assert f"{hard}: " in str(err.value) and "hard cap" in str(err.value)
    assert "beyond the certified region" in str(err.value)
    with pytest.raises(ArtifactError, match="limits.watchdog_s: 1e\\+100 s is beyond the hard cap"):
        load_artifact(path, allow_unsafe=UNSAFE_FIELDS)  # no flag passes a hard cap
    code = main(["deploy", "--artifact", str(path), "--duration", "0.1", "--out", str(tmp_path / "run")])
    assert code == EXIT_CODES["artifact"]
    assert not (tmp_path / "run" / "summary.json").exists()


@pytest.mark.parametrize("margin", [0.05, 1.0])
def test_region_claiming_margins_outside_verify_range_is_refused(env, tmp_path, margin):
    """A region may not claim margins below ``redpar verify``'s 0.1 (the certificate would mean little)
    nor of 1 or more (no pose has them): refused naming the region and the range."""
    base, _ = env
    region = dict(base["rig"]["region"], margins={"min_sin_alpha": margin})
    path = _edited(base, {"rig.region": region, "rig.limits.min_sin_alpha": max(margin,
        0.3) if margin < 1 else 0.3},
                   tmp_path / "m.json")
    with pytest.raises(ArtifactError, match=r"region: its margins .* outside \[0\.1, 1\)"):
        load_artifact(path)
    art = load_artifact(path, allow_unsafe=["region", "beta", "k", "limits.min_sin_alpha"])
    assert "region" in art.allowed_unsafe


def test_unknown_allow_unsafe_field_is_invalid_input(path):
    with pytest.raises(InvalidInputError, match="unknown field 'limits.bogus'"):
        load_artifact(path, allow_unsafe=["limits.bogus"])
    with pytest.raises(InvalidInputError, match="unknown field"):
        build_artifact(region=DISC, allow_unsafe=["betta"])
    assert set(UNSAFE_FIELDS) >= {"beta", "lam", "k", "region", "target", "limits.watchdog_s"}


def test_build_artifact_checks_the_envelope_and_records_allowed():
    with pytest.raises(ArtifactError, match="envelope: beta: "):
        build_artifact(gains=SMCGains.paper(beta=1e6), region=DISC)
    art = build_artifact(gains=SMCGains.paper(beta=60.0), region=DISC, allow_unsafe=["beta", "beta"])
    assert art.allowed_unsafe == ("beta",) and art.doc["allowed_unsafe"] == ["beta"]
    assert "β = [60, 60] s/m > (1 − 0.1)·β_max" in art.envelope_warnings[0]
    # the record is part of the hashed content, but it grants nothing at load time
    assert content_hash(art.doc) == art.content_hash


def test_beta_bound_is_the_linear_beta_max_with_the_limits_assumptions(env):
    """With equal axes the bound is (1 − margin) × the least :func:`beta_max_map` over the region's 0.02 m
    grid and the target, computed here directly with the gains (not the K·β equivalence the envelope uses
    for unequal axes) and the β limit's assumptions spelled out: no delay, the filtered velocity at the
    artifact's 100 Hz, the controller's model (the robot with N²J_m) as the plant."""
    from redpar.spec import controller_model
    from redpar.verify.linear import beta_max, beta_max_map

    base, bounds = env
    model = controller_model(PAPER, DriveParams())
    assert np.allclose(model.actuator_inertia, 50.0**2 * 1e-6)  # N²J_m = 2.5e-3 kg·m²
    pts = np.concatenate([[[0.3, 0.1]], DISC.sample_points(0.02, boundary=False)])
    direct = beta_max_map(model, ENV_GAINS, pts, plant=model, delay_samples=0, velocity_cutoff_hz=100.0,
                          rtol=1e-7)
    np.testing.assert_allclose(bounds["beta"][1], (1 - BETA_MARGIN) * direct.min(), rtol=5e-6)  # both bisect
    at_target = beta_max(model, ENV_GAINS, (0.3, 0.1), plant=model, velocity_cutoff_hz=100.0)
    assert bounds["beta"][1][0] <= (1 - BETA_MARGIN) * at_target * (1 + 1e-6)
    # K·β_max is independent of K: the paper's K = 8 gives 5/8 of this K = 5 bound, still above β = 40
    assert 40.0 < bounds["beta"][1][0] * 5.0 / 8.0


def test_k_bound_is_the_torque_reserve_of_the_region(env):
    """At K = the bound, a task force of size K in any of 72 directions at any of 720 poses on the region's
    boundary (where the reserve is least) needs at most the torque limit through the minimum-norm law; 2 %
    more needs more on some pose and joint."""
    import jax

    _, bounds = env
    kmax = float(bounds["k"][1][0])
    ang = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    poses = np.array(CENTROID) + (0.15 - 1e-9) * np.stack([np.cos(ang), np.sin(ang)], -1)
    dirs = np.stack([np.cos(ang[::10]), np.sin(ang[::10])], -1)

    def worst(q):
        jac = mj.jacobian_active(PAPER, q)
        tau = jax.vmap(lambda f: mj.min_norm_distribution(jac, f))(jnp.asarray(dirs))
        return jnp.max(jnp.abs(tau))

    need = np.asarray(jax.jit(jax.vmap(worst))(jnp.asarray(poses)))  # N·m per N of task force
    assert kmax * need.max() <= 2.0 * (1 + 1e-6)  # 72 directions undersample the worst one slightly
    assert 1.02 * kmax * need.max() > 2.0
    assert 8.0 < kmax  # the paper's K = 8 N is inside


def test_cli_export_refuses_unsafe_beta_and_allow_unsafe_records_it(tmp_path, capsys):
    gains = tmp_path / "g.json"
    gains.write_text(json.dumps({"gains": {"lam": [7.5, 7.5], "k": [8.0, 8.0], "beta": [1e9, 1e9]}}))
    out = tmp_path / "c.json"
    code = main(["export", "--gains", str(gains), "--region", "disc", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == EXIT_CODES["artifact"] and "envelope: beta: β = [1e+09, 1e+09] s/m" in err
    assert not out.exists()
    code = main(["export", "--gains", str(gains), "--region", "disc", "--out", str(out),
                 "--allow-unsafe", "bogus"])
    assert code == EXIT_CODES["invalid_input"] and "unknown field 'bogus'" in capsys.readouterr().err
    # β = 60 s/m: outside the envelope (bound ≈ 57 s/m at K = 8 N on the disc) but inside the limit at the
    # target
    gains.write_text(json.dumps({"gains": {"lam": [7.5, 7.5], "k": [8.0, 8.0], "beta": [60.0, 60.0]}}))
    assert main(["export", "--gains", str(gains), "--region", "disc", "--out", str(out), "--allow-unsafe",
                 "beta"]) == 0
    assert "warning: export: unsafe (allowed): beta: " in capsys.readouterr().err
    assert json.loads(out.read_text())["allowed_unsafe"] == ["beta"]
    run = tmp_path / "run"
    assert main(["deploy", "--artifact", str(out), "--duration", "0.1", "--out", str(run)]) == 4
    assert "--allow-unsafe beta overrides" in capsys.readouterr().err


def _timing_trip_only(code, summary):
    """Exit 0, or a stop by a timing guard only (stale reads, watchdog: a loaded test machine descheduling
    the loop), never by the controller's own guards."""
    if code == 0:
        return summary["stop_reason"] == "completed"
    kinds = {e["kind"] for e in summary["safety_events"]}
    return code == EXIT_CODES["safety"] and kinds <= {"stale_read", "watchdog"}


def test_cli_deploy_allow_unsafe_is_recorded_in_the_summary(tmp_path, capsys):
    # a 250 ms watchdog (outside the envelope's 200 ms) and loose staleness: robust on a loaded machine
    limits = SafetyLimits(torque_nm=(2.0, 2.0, 2.0), min_sin_alpha=0.3, stale_after_s=0.2, max_stale_reads=50,
                          watchdog_s=0.25)
    art = build_artifact(region=DISC, limits=limits, allow_unsafe=["limits.watchdog_s"])
    out = save_artifact(art, tmp_path / "c.json")
    run = tmp_path / "run"
    assert main(["deploy", "--artifact", str(out), "--duration", "0.1", "--out", str(run)]) == 4
    assert "envelope: limits.watchdog_s: 0.25 s is outside [0.003, 0.2] s" in capsys.readouterr().err
    assert not run.exists() or not any(run.iterdir())  # refused before anything was written
    code = main(["deploy", "--artifact", str(out), "--duration", "0.1", "--out", str(run), "--no-plots",
                 "--allow-unsafe", "limits.watchdog_s"])
    assert "warning: " in capsys.readouterr().err
    summary = json.loads((run / "summary.json").read_text())
    assert summary["allowed_unsafe"] == ["limits.watchdog_s"] and summary["ticks"] > 0
    assert _timing_trip_only(code, summary)
    assert read_log(run)["n"] == summary["ticks"] + 1  # the run was logged: every tick and the shutdown


def test_paper_and_tuned_gains_export_and_deploy(tmp_path):
    """The paper's gains on the default certified region, and the tuner's documented results (Λ, K, β, f_c
    of the README's two runs), export without --allow-unsafe; the tuned one deploys."""
    out = tmp_path / "paper.json"
    assert main(["export", "--out", str(out)]) == 0
    assert load_artifact(out).envelope_warnings == ()
    for i, (lam, k, beta, fc) in enumerate([((56, 59), (4.8, 5.2), (41, 36), 31.0),
                                            ((62, 54), (5.6, 5.6), (39, 38), 68.0)]):
        g = tmp_path / f"tuned{i}.json"
        g.write_text(json.dumps({"gains": {"lam": lam, "k": k, "beta": beta}}))
        out = tmp_path / f"tuned{i}_controller.json"
        assert main(["export", "--gains", str(g), "--velocity-cutoff-hz", str(fc), "--out", str(out)]) == 0
    run = tmp_path / "run"
    code = main(["deploy", "--artifact", str(out), "--duration", "0.1", "--out", str(run), "--no-plots"])
    summary = json.loads((run / "summary.json").read_text())
    assert summary["allowed_unsafe"] == [] and _timing_trip_only(code, summary)


# ------------------------------------------------------------------- region sampling (export/load time)

_SHAPES = {
    "disc": (Region(shape="disc", params={"centre_m": [0.2, 0.1], "radius_m": 0.05}), 2e-3),
    "box": (Region(shape="box", params={"lo_m": [0.1, 0.05], "hi_m": [0.2, 0.12]}), 2e-3),
    "polygon": (Region(shape="polygon", params={"vertices_m": [[0, 0], [0.1, 0], [0.1, 0.04], [0.04, 0.04],
                                                               [0.04, 0.1], [0, 0.1]]}), 2e-3),  # an L
    # slanted edges: the crossing abscissa x0 + (y − y0)(x1 − x0)/(y1 − y0) matters (an axis-aligned polygon
    # has x1 = x0 on every edge it can cross, which hides a wrong formula)
    "triangle": (Region(shape="polygon", params={"vertices_m": [[0, 0], [0.1, 0.02], [0.03, 0.09]]}), 2e-3),
    "cells": (Region(shape="cells", params={"cells_m": [[0, 0, 0.002, 0.001], [0.002, 0, 0.003, 0.003]],
                                            "grid_m": 0.001}), 2.5e-4),
}


@pytest.mark.parametrize("name", list(_SHAPES))
def test_contains_many_bounds_and_samples_agree_with_contains(name):
    region, step = _SHAPES[name]
    x0, y0, x1, y1 = region.bounds()
    pad = 0.1 * (x1 - x0)
    pts = np.random.default_rng(3).uniform([x0 - pad, y0 - pad], [x1 + pad, y1 + pad], size=(3000, 2))
    many = region.contains_many(pts)
    np.testing.assert_array_equal(many, [region.contains(*p) for p in pts])
    assert 0.1 < many.mean() < 0.9  # both answers are exercised
    inside = pts[many]
    assert np.all((inside >= [x0, y0]) & (inside <= [x1, y1]))  # the bounds hold every inside point
    samples = region.sample_points(step)
    assert region.contains_many(samples).all()  # boundary samples are moved inside the closed region
    # the bounds are tight to one step, and the samples cover the region: every inside point has a
    # sample within 1.5 steps (a grid cell's half-diagonal is 0.71 steps; next to the boundary the
    # boundary samples, one step apart, are the nearest)
    np.testing.assert_allclose([*samples.min(axis=0), *samples.max(axis=0)], [x0, y0, x1, y1], atol=step)
    d = np.sqrt(((inside[:, None, :] - samples[None, :, :]) ** 2).sum(-1)).min(axis=1)
    assert d.max() <= 1.5 * step
    grid_only = region.sample_points(step, boundary=False)
    assert len(grid_only) < len(samples) and region.contains_many(grid_only).all()
    if name != "cells":  # the boundary samples lie on the boundary (1 nm inside), about one step apart
        edge = samples[len(grid_only):]
        dist = _distance_to_boundary(region, edge)
        assert np.all(dist < 1e-8)
        assert len(edge) >= 0.9 * _perimeter(region) / step


def _polygon_vertices(region):
    if region.shape == "box":
        (x0, y0), (x1, y1) = region.params["lo_m"], region.params["hi_m"]
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)
    return np.asarray(region.params["vertices_m"], float)


def _distance_to_boundary(region, pts):
    if region.shape == "disc":
        c, r = np.asarray(region.params["centre_m"]), region.params["radius_m"]
        return np.abs(np.hypot(*(pts - c).T) - r)
    v = _polygon_vertices(region)
    a, b = v, np.roll(v, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("nkc,kc->nk", pts[:, None, :] - a[None], ab) / np.sum(ab * ab, axis=1), 0.0, 1.0)
    near = a[None] + t[..., None] * ab[None]
    return np.min(np.hypot(*(pts[:, None, :] - near).transpose(2, 0, 1)), axis=1)


def _perimeter(region):
    if region.shape == "disc":
        return 2 * math.pi * region.params["radius_m"]
    v = _polygon_vertices(region)
    return float(np.sum(np.hypot(*(np.roll(v, -1, axis=0) - v).T)))


def test_sample_points_refuses_bad_steps_and_huge_regions():
    region, _ = _SHAPES["disc"]
    for bad in (0.0, -1e-3, math.inf, math.nan):
        with pytest.raises(InvalidInputError, match="sample step"):
            region.sample_points(bad)
    huge = Region(shape="box", params={"lo_m": [-1e9, -1e9], "hi_m": [1e9, 1e9]})
    with pytest.raises(InvalidInputError, match="too large to sample"):
        huge.sample_points(1e-3)
    assert huge.bounds() == (-1e9, -1e9, 1e9, 1e9)


@pytest.mark.parametrize("side", ["x_lo", "x_hi", "y_lo", "y_hi"])
def test_box_region_out_of_the_certified_region_on_one_side_only_is_refused(env, tmp_path, side):
    """A box inside the certified cells but for one side pushed 5 cm out is refused naming ``region``
    (each side alone: the containment must check every side, not any)."""
    base, _ = env
    cert = certified_cells(PAPER, 0.3, 0.3)
    x0, y0, x1, y1 = cert.bounds()
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    lo, hi = [cx - 0.01, cy - 0.01], [cx + 0.01, cy + 0.01]
    assert cert.contains_many(np.asarray([lo, hi, [lo[0], hi[1]], [hi[0], lo[1]]])).all()
    axis, end = {"x_lo": (0, "lo"), "x_hi": (0, "hi"), "y_lo": (1, "lo"), "y_hi": (1, "hi")}[side]
    if end == "lo":
        lo[axis] = (x0, y0)[axis] - 0.05
    else:
        hi[axis] = (x1, y1)[axis] + 0.05
    box = {"shape": "box", "description": "test box", "params": {"lo_m": lo, "hi_m": hi},
           "margins": base["rig"]["region"]["margins"], "source": "test"}
    bad = _edited(base, {"rig.region": box, "controller.target_m": [cx, cy]}, tmp_path / "box.json")
    with pytest.raises(ArtifactError, match="outside the safe envelope") as err:
        load_artifact(bad)
    assert re.findall(r"--allow-unsafe (\S+)", str(err.value)) == ["region"]


def test_envelope_bounds_name_every_bounded_field_with_its_closed_form(env):
    """The bounds :func:`redpar.envelope.bounds` reports are keyed by the ``--allow-unsafe`` field names (the
    same names the refusals use) and, where the bound is closed form, equal it: T = 1 ms on the test
    artifact."""
    am = env_mod
    base, bounds = env
    period = base["rig"]["sample_period_s"]
    assert set(bounds) == {"beta", "lam", "k", "estimator.cutoff_hz", "limits.task_speed_m_s",
                           "limits.closure_residual_m", "limits.min_sin_alpha", "limits.stale_after_s",
                           "limits.watchdog_s", "limits.max_stale_reads"}
    assert set(bounds) <= set(UNSAFE_FIELDS)
    assert bounds["limits.task_speed_m_s"] == (None, pytest.approx(am.SPEED_STEP_MAX_M / period, rel=1e-12))
    assert bounds["estimator.cutoff_hz"] == (None, pytest.approx(0.5 / period, rel=1e-12))
    wd_lo = max(am.WATCHDOG_MIN_S, am.WATCHDOG_MIN_PERIODS * period)
    assert bounds["limits.watchdog_s"] == (pytest.approx(wd_lo), am.WATCHDOG_MAX_S)


def test_beta_bound_is_taken_over_the_target_and_the_regions_inner_grid_nodes(env, monkeypatch):
    """β_max is evaluated at the target and on the nodes of the region's ``BETA_GRID_M`` grid that lie
    strictly inside (the grid ``redpar verify`` maps), nothing else: the points reaching the β limit are
    recorded and compared with that set."""
    from redpar.deploy import load_artifact as _load

    base, _ = env
    seen = []
    real = env_mod.beta_limit

    def spy(model, gains, pts, **kw):
        seen.append(np.array(pts))
        return real(model, gains, pts, **kw)

    monkeypatch.setattr(env_mod, "beta_limit", spy)
    monkeypatch.setattr(env_mod, "_CACHE", {})
    art = build_artifact(gains=ENV_GAINS, region=DISC, created_utc="2026-01-01T00:00:00Z",
        gains_source="test")
    del _load
    (pts,) = seen
    target = np.array([base["controller"]["target_m"]])
    expected = np.concatenate([target, DISC.sample_points(env_mod.BETA_GRID_M, boundary=False)])
    np.testing.assert_array_equal(pts, expected)
    assert art.beta_limit.points == len(expected)


def test_region_whose_margins_certify_nothing_is_refused_naming_the_region(env, tmp_path):
    """Margins inside ``redpar verify``'s range that no cell of the workspace meets (min|sin α| ≥ 0.99):
    there is no certified region to compare with, refused naming ``region`` (and the gains, whose bounds are
    then undefined)."""
    base, _ = env
    region = dict(base["rig"]["region"], margins={"min_sin_alpha": 0.99, "min_sigma_min_u": 0.3})
    path = _edited(base, {"rig.region": region, "rig.limits.min_sin_alpha": 0.99}, tmp_path / "m99.json")
    with pytest.raises(ArtifactError, match=r"region: no certified region at its margins") as err:
        load_artifact(path)
    assert re.findall(r"--allow-unsafe (\S+)", str(err.value)) == ["region", "beta", "k"]
    msg = str(err.value)
    assert "k: no pose of the region lies in the certified region: the torque reserve is undefined" in msg
    assert "beta: no pose of the region lies in the certified region: the chattering limit is undefined" \
        in msg
    art = load_artifact(path, allow_unsafe=["region", "beta", "k"])
    assert set(art.allowed_unsafe) == {"region", "beta", "k"}


def test_region_from_a_minimal_dict_has_empty_text_fields_and_round_trips():
    """A region written by hand with only ``shape`` and ``params``: description and source are empty strings
    (what the schema requires), margins empty, and ``to_dict`` → ``from_dict`` gives the same region."""
    reg = Region.from_dict({"shape": "disc", "params": {"centre_m": list(CENTROID), "radius_m": 0.1}})
    assert reg.description == "" and reg.source == "" and reg.margins == {}
    again = Region.from_dict(json.loads(json.dumps(reg.to_dict())))
    assert again == reg and again.contains(*CENTROID)


def test_disc_and_box_regions_are_closed_sets_on_their_exact_boundary():
    """Points exactly on a disc's circle or a box's sides (binary fractions: no rounding) are inside, for
    ``contains`` and ``contains_many`` alike; a point one ulp outward is outside."""
    disc = Region(shape="disc", params={"centre_m": [0.25, 0.125], "radius_m": 0.0625})
    on_disc = np.array([[0.3125, 0.125], [0.25, 0.0625], [0.1875, 0.125], [0.25, 0.1875]])
    box = Region(shape="box", params={"lo_m": [0.25, 0.0625], "hi_m": [0.3125, 0.125]})
    on_box = np.array([[0.25, 0.0625], [0.3125, 0.125], [0.25, 0.1], [0.3, 0.125]])
    for reg, pts in ((disc, on_disc), (box, on_box)):
        assert reg.contains_many(pts).all() and all(reg.contains(*p) for p in pts)
    beyond = np.nextafter(0.3125, 1.0)
    assert not disc.contains_many(np.array([[beyond, 0.125]]))[0] and not disc.contains(beyond, 0.125)
    assert not box.contains_many(np.array([[beyond, 0.1]]))[0] and not box.contains(beyond, 0.1)


@pytest.mark.parametrize(("edit", "field"), [
    ({"rig.limits.watchdog_s": 1e300}, "limits.watchdog_s"),
    ({"rig.robot.proximal_mass": [1e6, 1e6, 1e6]}, "robot.proximal_mass"),
    ({"rig.calibration.encoder.counter_bits": 8}, "calibration.encoder.counter_bits"),
])
def test_absurd_rehashed_artifacts_are_refused_whatever_is_allowed(env, tmp_path, capsys, edit, field):
    """The cases that used to deploy (or disable the watchdog with a traceback): re-hashed, with every
    --allow-unsafe field given, deploy exits 4 with one line naming the field, and nothing runs."""
    base, _ = env
    path = _edited(base, edit, tmp_path / "absurd.json")
    allow = [w for f in UNSAFE_FIELDS for w in ("--allow-unsafe", f)]
    run = tmp_path / "run"
    code = main(["deploy", "--artifact", str(path), "--duration", "0.1", "--out", str(run), *allow])
    err = capsys.readouterr().err
    assert code == EXIT_CODES["artifact"] and f"{field}: " in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and "Warning" not in err
    assert not (run / "summary.json").exists()


def test_missing_artifact_file_is_exit_3(tmp_path, capsys):
    code = main(["deploy", "--artifact", str(tmp_path / "controler.json"), "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == EXIT_CODES["invalid_input"] == 3 and "no such artifact file" in err
