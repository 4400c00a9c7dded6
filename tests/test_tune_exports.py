"""Every tuned.json exports: ``redpar tune`` ends inside the safe envelope (redpar.envelope.project), so
``redpar export --gains tuned.json --params lab.toml`` never refuses it (exit 4), on random identified plants.

Hypothesis draws 20 plants in the ranges identification produces — per-joint Coulomb friction 0–0.15 N·m and
viscous friction 0–0.03 N·m·s/rad (0–3× the nominal), a payload of 0–0.5 kg, the rotor inertia 0.5–2× the
nominal — and a tuning seed, and starts the optimiser from random gains anywhere in its box (the
projection has to move them: starting from the paper's gains a two-step run rarely leaves the envelope).
Affordable: two scenarios of 50 ms, two steps, one compiled objective shared by every example (same shapes),
and the region's certificate and containment cached per geometry.
"""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from redpar import sim
from redpar.cli import main
from redpar.params import DriveParams, FrictionParams, PlantParams, RobotParams, save_toml
from redpar.tuning import ScenarioSpec, TuneConfig, make_problem, tune
from redpar.tuning import objective as obj

TRAIN = sim.SimConfig(duration=0.05, substeps=2, friction="smooth", quantizer="uniform")
EVAL = sim.SimConfig(duration=0.1, substeps=2, friction="stick_slip")

plants = st.fixed_dictionaries(
    {
        "coulomb": st.lists(st.floats(0.0, 0.15), min_size=3, max_size=3),
        "viscous": st.lists(st.floats(0.0, 0.03), min_size=3, max_size=3),
        "payload": st.floats(0.0, 0.5),
        "rotor": st.floats(0.5, 2.0),
        "seed": st.integers(0, 2**16),
        "u": st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7),  # the start in the box, per coordinate
    }
)


def _tuned_json(result, path) -> None:
    """The fields of tuned.json that export reads (redpar.tuning.report.tuned_document writes them too)."""
    from redpar.tuned import provenance

    g = result.gains
    doc = {
        "schema_version": 2,
        "gains": {
            k: np.broadcast_to(np.asarray(getattr(g, k), float), (2,)).tolist() for k in ("lam", "k", "beta")
        },
        "velocity_cutoff_hz": float(result.cutoff_hz),
        "adjustments": list(result.adjustments),
        "beta_limit": result.beta_limit.to_dict(),
        "provenance": provenance("full", "adam", 0, 2, "lab.toml"),
    }
    path.write_text(json.dumps(doc))


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(p=plants)
def test_tune_then_export_never_refuses(p, tmp_path_factory):
    robot = RobotParams.paper().replace(end_effector_mass=p["payload"])
    drive = DriveParams(rotor_inertia=1.0e-6 * p["rotor"])
    friction = FrictionParams(viscous=p["viscous"], coulomb=p["coulomb"])
    problem = make_problem(
        ScenarioSpec(n_train=2, n_heldout=1, seed=p["seed"]),
        space="full",
        train_config=TRAIN,
        eval_config=EVAL,
        robot=robot,
        plant=PlantParams(drive=drive, friction=friction),
    )
    lo, hi = obj.theta_bounds(problem.space)
    theta0 = lo + np.asarray(p["u"]) * (hi - lo)
    result = tune(problem, TuneConfig(budget=2, progress=False), theta0=theta0)
    work = tmp_path_factory.mktemp("tx")
    lab = work / "lab.toml"
    save_toml(lab, robot=robot, drive=drive, friction=friction)
    tuned = work / "tuned.json"
    _tuned_json(result, tuned)
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["export", "--gains", str(tuned), "--params", str(lab), "--out", str(work / "c.json")])
    assert code == 0, err.getvalue()
    assert "unsafe" not in err.getvalue()  # inside the envelope without any --allow-unsafe
    art = json.loads((work / "c.json").read_text())
    np.testing.assert_allclose(art["controller"]["gains"]["beta"], result.gains.beta, rtol=0)
    # the β limit the tuner reported is the one the export computed (same robot, drives, region, target)
    from redpar.deploy import load_artifact

    lim = load_artifact(work / "c.json").beta_limit
    np.testing.assert_allclose(lim.beta_max, result.beta_limit.beta_max, rtol=1e-9)


def test_projection_moves_gains_beyond_every_bound_just_inside():
    """Gains far beyond every gain row (Λ, K, β and f_c above Nyquist) are projected to just inside each
    (PROJECT_KEEP of its bound), with one sentence per change, and then pass the envelope."""
    from redpar import envelope as env
    from redpar.params import SMCGains
    from redpar.spec import ControllerSpec, Rig, default_limits

    robot, drive = RobotParams.paper(), DriveParams()
    region = env.default_region(robot)
    rig = Rig(robot=robot, drive=drive, limits=default_limits(drive, region), region=region)
    spec = ControllerSpec.build(rig, SMCGains(lam=300.0, k=40.0, beta=900.0), (0.3, 0.1), 700.0, "test")
    assert {v.field for v in env.violations(rig, spec)} == {"lam", "k", "beta", "estimator.cutoff_hz"}
    moved, notes = env.project(rig, spec)
    assert len(notes) == 4 and [n.split(" ")[0] for n in notes] == ["f_c", "Λ", "K", "β"]
    assert env.violations(rig, moved) == []
    b = env.bounds(rig, moved)
    assert moved.velocity_cutoff_hz == pytest.approx(env.PROJECT_KEEP * 500.0)
    np.testing.assert_allclose(moved.gains.lam, env.PROJECT_KEEP * b["lam"][1], rtol=1e-12)
    np.testing.assert_allclose(moved.gains.k, env.PROJECT_KEEP * b["k"][1], rtol=1e-12)
    np.testing.assert_allclose(moved.gains.beta, env.PROJECT_KEEP * b["beta"][1], rtol=1e-6)  # bisection
    again, none = env.project(rig, moved)
    assert none == () and again is moved  # inside already: nothing changes
