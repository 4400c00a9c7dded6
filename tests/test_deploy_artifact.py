"""The controller artifact: schema, hash, refusal of malformed / tampered / incompatible files; regions;
export."""

from __future__ import annotations

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

import redpar  # noqa: F401
from redpar import model_jax as mj
from redpar.cli import main
from redpar.deploy import (
    SCHEMA_VERSION,
    HardwareProfile,
    Region,
    build_artifact,
    certified_cells,
    conservative_disc,
    content_hash,
    gains_from_file,
    load_artifact,
    save_artifact,
)
from redpar.errors import EXIT_CODES, ArtifactError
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
        (lambda d: d.pop("limits"), "malformed.*limits"),
        (lambda d: d["controller"]["gains"].__setitem__("beta", [40.0]), "malformed.*beta"),
        (lambda d: d["robot"].__setitem__("working_mode", [1.0, 0.0, 1.0]), "malformed.*working_mode"),
        (lambda d: d.__setitem__("extra", 1), "malformed"),
        (lambda d: d["limits"].__setitem__("torque_nm", [2.0, -1.0, 2.0]), "malformed.*torque_nm"),
        (lambda d: d["robot"].__setitem__("proximal_mass", [0.1, 0.1, "heavy"]), "malformed.*proximal_mass"),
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
    with pytest.raises(ArtifactError, match="no such artifact"):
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
    g = gains_from_file(f)
    np.testing.assert_array_equal(np.asarray(g.k), [9.0, 10.0])
    f.write_text(json.dumps({"gains": {"lam": [6.0, 7.0], "k": [9.0, -1.0], "beta": [35.0, 45.0]}}))
    with pytest.raises(ArtifactError, match="k must be > 0"):
        gains_from_file(f)
    f.write_text(json.dumps({"gains": {"lam": [6.0, 7.0]}}))
    with pytest.raises(ArtifactError, match="lam, k, beta"):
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


def test_conservative_disc_margins_hold_inside():
    reg = conservative_disc(PAPER, 0.3, 0.3, n_radii=80, n_angles=90)
    r = reg.params["radius_m"]
    assert 0.1 < r < 0.2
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
    gains.write_text(json.dumps({"gains": {"lam": [7.5, 7.5], "k": [8.0, 8.0], "beta": [50.0, 50.0]}}))
    out = tmp_path / "controller.json"
    assert main(["export", "--gains", str(gains), "--region", "disc", "--out", str(out)]) == 0
    art = load_artifact(out)
    assert art.gains_source == "file:tuned.json" and np.asarray(art.gains.beta).tolist() == [50.0, 50.0]
    assert art.region.shape == "disc"
    _rewrite(out, lambda d: d["limits"].__setitem__("task_speed_m_s", 100.0))
    code = main(["deploy", "--artifact", str(out), "--duration", "0.1", "--out", str(tmp_path / "run")])
    assert code == EXIT_CODES["artifact"] == 4
    assert not (tmp_path / "run" / "summary.json").exists()  # refused before anything ran
