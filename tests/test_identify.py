"""Identification: the regressor, the base parameters, the excitation, the data path and the acceptance run.

One 20 s excitation and one 5 s validation excitation (another seed) of the simulated plant with a known,
non-nominal truth run once per module (a VirtualClock makes them faster than real time), through the deploy
runner with the tracking controller; the tests below share them.
"""

from __future__ import annotations

import math
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from redpar import model_jax as mj
from redpar.cli import main
from redpar.deploy import VirtualClock, read_log
from redpar.errors import InvalidInputError
from redpar.identify import data as dat
from redpar.identify import estimate as est
from redpar.identify import regressor as reg
from redpar.identify.excitation import ExcitationSpec, design
from redpar.identify.pipeline import Prior, excite, identify
from redpar.identify.report import write_outputs
from redpar.params import DriveParams, FrictionParams, PlantParams, RobotParams, load_toml
from tests.figure_checks import assert_figures_checked

ROBOT = RobotParams.paper()
CENTRE = tuple(np.asarray(ROBOT.base_positions).mean(axis=0).tolist())
PRIOR = Prior(ROBOT, DriveParams(), FrictionParams())
#: The acceptance truth: per-joint friction, rotor inertia 1.3× nominal, a 0.2 kg payload.
TRUTH = Prior(ROBOT.replace(end_effector_mass=0.2), DriveParams(rotor_inertia=1.3e-6),
              FrictionParams(viscous=(0.006, 0.012, 0.009), coulomb=(0.03, 0.05, 0.08)))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The identification run (20 s, seed 0, f0 = 0.2 Hz) and the validation run (5 s, seed 1)."""
    base = tmp_path_factory.mktemp("identify")
    out = {}
    for name, spec in (("fit", ExcitationSpec(duration_s=20.0, seed=0)),
                       ("val", ExcitationSpec(duration_s=5.0, seed=1))):
        out[name] = excite(PRIOR, base / name, spec, clock=VirtualClock(), plots=False, truth=TRUTH)
        out[name + "_dir"] = base / name
    return out


@pytest.fixture(scope="module")
def result(runs):
    return identify([runs["fit_dir"]], PRIOR, validate=[runs["val_dir"]])


# --------------------------------------------------------------------------- the model


def _states(n, seed=0):
    rng = np.random.default_rng(seed)
    q = np.asarray(CENTRE) + 0.04 * rng.uniform(-1, 1, (n, 2))
    return q, 0.2 * rng.standard_normal((n, 2)), 2.0 * rng.standard_normal((n, 2))


def test_regressor_is_the_jacobian_of_the_force_and_matches_finite_differences():
    q, qd, qdd = _states(20)
    pi = TRUTH.pi
    y = reg.regressor_batch(ROBOT, q, qd, qdd)
    f = reg.task_force_batch(ROBOT, pi, q, qd, qdd)
    # linear: F = Y π to rounding (forces are O(1) N)
    np.testing.assert_allclose(np.einsum("nij,j->ni", y, pi), f, rtol=0, atol=1e-12)
    # central differences in every parameter (exact for a linear map up to rounding: step 1e-3 of unit size)
    h = 1e-3
    for j in range(reg.N_PARAMS):
        e = np.zeros(reg.N_PARAMS)
        e[j] = h
        fd = reg.task_force_batch(ROBOT, pi + e, q, qd, qdd) - reg.task_force_batch(ROBOT, pi - e, q, qd, qdd)
        np.testing.assert_allclose(fd / (2 * h), y[:, :, j], rtol=1e-7, atol=1e-9, err_msg=reg.PARAM_NAMES[j])


def test_task_force_is_the_models_inverse_dynamics_with_friction():
    """Y π equals M̂q̈ + Ĉq̇ + Jᵀf from redpar.model_jax's public functions for the plant's robot."""
    q, qd, qdd = _states(5, seed=1)
    rp = PlantParams(TRUTH.drive, TRUTH.friction).robot(TRUTH.robot)
    f = reg.task_force_batch(ROBOT, TRUTH.pi, q, qd, qdd)
    b, c = np.asarray(TRUTH.friction.viscous), np.asarray(TRUTH.friction.coulomb)
    for k in range(5):
        td = mj.task_dynamics(rp, jnp.asarray(q[k]), jnp.asarray(qd[k]))
        jac = np.asarray(td.jacobian)
        om = jac @ qd[k]
        fr = b * om + c * np.sign(om)
        ref = np.asarray(td.mass) @ qdd[k] + np.asarray(td.coriolis) @ qd[k] + jac.T @ fr
        np.testing.assert_allclose(f[k], ref, rtol=1e-12, atol=1e-13)


def test_standard_parameters_round_trip_through_the_parameter_objects():
    robot, drive, fr = reg.to_params(TRUTH.pi, ROBOT, DriveParams(), FrictionParams())
    np.testing.assert_allclose(reg.standard_parameters(robot, drive, fr), TRUTH.pi, rtol=1e-12, atol=1e-15)
    assert float(drive.rotor_inertia) == pytest.approx(1.3e-6, rel=1e-12)
    assert float(robot.end_effector_mass) == pytest.approx(0.2)


def test_base_parameters_name_what_the_data_cannot_separate():
    q, qd, qdd = _states(400, seed=2)
    y = reg.regressor_batch(ROBOT, q, qd, qdd).reshape(-1, reg.N_PARAMS)
    bp = reg.base_parameters(y, scale=est._scales(TRUTH.pi, list(range(reg.N_PARAMS))))
    # 6 friction + 7 inertial: a1_i, b_i, a2_i per arm less the 3 identities
    # |Ċ|² = l1²θ̇² + 2 l1 l2 cos α θ̇ψ̇ + l2²ψ̇² (one per arm)
    assert bp.rank == 13
    gravity_only = {f"arm{i}.proximal_{f}" for i in (1, 2, 3) for f in ("mass", "first_moment")}
    assert set(bp.unidentifiable) == gravity_only
    me = bp.combinations["end_effector_mass"]
    l2 = float(ROBOT.distal_length)
    for i in (1, 2, 3):  # m_e acts like l2² on each arm's a2 = J2: base m_e + Σ J2_i / l2²
        assert me[f"arm{i}.distal_inertia_joint"] == pytest.approx(1.0 / l2**2, rel=1e-6)
        rot = bp.combinations[f"arm{i}.reflected_inertia"]
        # a1 = J1 + l1² m2 + I_act
        assert rot[f"arm{i}.proximal_inertia_joint"] == pytest.approx(1.0, rel=1e-6)
        assert rot[f"arm{i}.distal_mass"] == pytest.approx(float(ROBOT.proximal_length) ** 2, rel=1e-6)
    for j in range(1, 4):
        assert bp.combinations[f"joint{j}.coulomb"] == {f"joint{j}.coulomb": 1.0}


# --------------------------------------------------------------------------- the excitation


def test_excitation_starts_and_ends_at_rest_within_its_limits(runs):
    from redpar.identify.excitation import Excitation

    exc = Excitation.from_dict(runs["fit"]["excitation"]["excitation"])
    q, qd, qdd = exc.sample(np.array([0.0, 5.0, 10.0, exc.duration_s]))
    np.testing.assert_allclose(q, np.tile(CENTRE, (4, 1)), atol=1e-12)  # every period ends at the start pose
    np.testing.assert_allclose(qd, 0.0, atol=1e-12)
    np.testing.assert_allclose(qdd, 0.0, atol=1e-12)
    m = exc.metrics
    assert m["max_excursion_m"] <= 1.02 * m["radius_limit_m"]
    assert m["max_speed_m_s"] <= 1.02 * m["speed_limit_m_s"]
    assert m["max_torque_nm"] <= 1.02 * m["torque_limit_nm"]
    # optimised: the random starting coefficients give 117–4158 (20 draws, seed 0), the optimum about 20
    assert m["condition_number"] < 50


def test_excitation_design_is_deterministic_for_a_seed(runs):
    from redpar.deploy.region import Region
    from redpar.identify.excitation import Excitation

    disc = Region(shape="disc", params={"centre_m": list(CENTRE), "radius_m": 0.08})
    spec = ExcitationSpec(duration_s=5.0, restarts=1, seed=3)  # the fixture's shapes: compiled once
    a = design(ROBOT, PRIOR.pi, CENTRE, disc, 1.5, 2.0, spec)
    b = design(ROBOT, PRIOR.pi, CENTRE, disc, 1.5, 2.0, spec)
    np.testing.assert_array_equal(a.a, b.a)
    np.testing.assert_array_equal(a.b, b.b)
    seed0 = Excitation.from_dict(runs["fit"]["excitation"]["excitation"])
    assert not np.allclose(a.a, seed0.a)  # another seed, another design


def test_excitation_spec_rejects_a_duration_that_is_not_whole_periods():
    with pytest.raises(InvalidInputError, match="whole number of periods"):
        ExcitationSpec(duration_s=7.0, base_hz=0.2)


def test_excitation_run_tracks_the_reference_and_ends_at_rest(runs):
    s = runs["fit"]
    assert s["stop_reason"] == "completed" and s["saturated_ticks"] == 0
    # PD + feedforward with the prior friction 40–60 % off per joint: measured 1.3–1.5 mm
    assert s["excitation"]["max_tracking_error_m"] < 2e-3
    log = read_log(runs["fit_dir"])
    assert math.hypot(log["x"][-2] - CENTRE[0], log["y"][-2] - CENTRE[1]) < 2e-3


# --------------------------------------------------------------------------- acceptance


def test_acceptance_estimates_against_the_truth(result):
    """τ_c within 10 %, b within 25 %, payload within 15 %, rotor inertia within 15 % (issue's acceptance)."""
    est_ = {n: v for n, v in zip(result.chosen.names, result.chosen.values, strict=True)}
    tpi = TRUTH.pi
    for i in (1, 2, 3):
        t_c = tpi[reg.param_index(f"joint{i}.coulomb")]
        assert est_[f"joint{i}.coulomb"] == pytest.approx(t_c, rel=0.10)
        assert est_[f"joint{i}.viscous"] == pytest.approx(tpi[reg.param_index(f"joint{i}.viscous")], rel=0.25)
        assert est_[f"arm{i}.reflected_inertia"] == pytest.approx(1.3 * 2500 * 1e-6, rel=0.15)
    assert est_["end_effector_mass"] == pytest.approx(0.2, rel=0.15)


def test_acceptance_validation_r2(result):
    assert result.validation["on"] == "validation data"
    assert result.validation["r2"] >= 0.95
    assert result.validation["prior_r2"] < result.validation["r2"]  # the nominal model predicts worse


def test_constrained_and_least_squares_agree_when_no_constraint_is_active(result):
    # the truth is well inside the constraints: the two solutions coincide to the solver's tolerance
    np.testing.assert_allclose(result.constrained.values, result.wls.values, rtol=1e-4)


def test_identification_writes_a_parameter_file_every_command_reads(result, tmp_path):
    from redpar.params import SMCGains, save_toml

    base = tmp_path / "base.toml"
    save_toml(base, drive=DriveParams(torque_limit=1.5), smc=SMCGains(lam=6.0, k=7.0, beta=30.0))
    sections = load_toml(base)
    paths = write_outputs(result, tmp_path / "lab.toml", tmp_path / "rep", sections, TRUTH)
    assert_figures_checked(tmp_path / "rep", ["identify_validation.png"])
    lab = load_toml(paths["params"])
    assert float(lab["drive"].rotor_inertia) * 2500 == pytest.approx(
        float(np.min(result.chosen.values[:3])), rel=1e-12)
    np.testing.assert_allclose(lab["drive"].torque_limit, 1.5)  # kept from the base file
    np.testing.assert_allclose(lab["smc"].lam, 6.0)  # kept
    np.testing.assert_allclose(lab["robot"].distal_mass, ROBOT.distal_mass)  # links from the prior
    assert lab["robot"].end_effector_mass == pytest.approx(0.2, rel=0.15)
    text = paths["params"].read_text()
    assert text.startswith("# Identified by redpar")
    rep = __import__("json").loads(paths["json"].read_text())
    assert rep["validation"]["r2"] == pytest.approx(result.validation["r2"])
    assert rep["base_parameters"]["rank"] == 13
    assert "end_effector_mass" in rep["base_parameters"]["combinations"]
    assert paths["plot"].stat().st_size > 10_000
    tomllib.loads(text)  # plain TOML


# --------------------------------------------------------------------------- data


def test_csv_round_trip_and_cli(runs, tmp_path):
    rec = dat.load_log(runs["fit_dir"])
    path = dat.write_csv(tmp_path / "fit.csv", rec)
    back = dat.load_csv(path)
    np.testing.assert_allclose(back.theta, rec.theta, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(back.tau, rec.tau, rtol=1e-9, atol=1e-12)
    assert path.read_text().splitlines()[0] == "t,theta1,theta2,theta3,tau1,tau2,tau3"
    code = main(["identify", "--csv", str(path), "--validate", str(runs["val_dir"]), "--out",
                 str(tmp_path / "lab.toml")])
    assert code == 0
    assert (tmp_path / "report.md").exists() and (tmp_path / "identify.json").exists()


def _record(theta, tau=None, sat=None):
    n = theta.shape[0]
    return dat.Record(np.arange(n) * 1e-3, theta, np.zeros((n, 3)) if tau is None else tau,
                      np.zeros(n, bool) if sat is None else sat, "test")


def test_unusable_data_get_a_clear_error(runs, tmp_path):
    theta0 = np.asarray(mj.inverse_kinematics(ROBOT, jnp.asarray(CENTRE))[0])
    at_rest = _record(np.tile(theta0, (5000, 1)))
    with pytest.raises(dat.IdentificationError, match="too few usable samples"):
        identify([at_rest], PRIOR)
    with pytest.raises(dat.IdentificationError, match="too short"):
        identify([_record(np.tile(theta0, (1500, 1)))], PRIOR)
    rec = dat.load_log(runs["fit_dir"])
    sat = rec._replace(saturated=np.ones(rec.t.size, bool))
    with pytest.raises(dat.IdentificationError, match="saturated"):
        identify([sat], PRIOR)
    # near a serial singularity (arm 1 almost stretched): out of the region
    q_edge = jnp.asarray([0.3998 * math.cos(0.5), 0.3998 * math.sin(0.5)])  # |sin α1| ≈ 0.06
    th = np.asarray(mj.inverse_kinematics(ROBOT, q_edge)[0])
    with pytest.raises(dat.IdentificationError, match="out of the region"):
        identify([_record(np.tile(th, (5000, 1)))], PRIOR)
    bad = tmp_path / "bad.csv"
    bad.write_text("time,theta1,theta2,theta3,tau1,tau2,tau3\n0,0,0,0,0,0,0\n")
    with pytest.raises(dat.IdentificationError, match="header must be exactly"):
        dat.load_csv(bad)
    slow = tmp_path / "slow.csv"
    dat.write_csv(slow, rec._replace(t=rec.t * 2))
    with pytest.raises(dat.IdentificationError, match="must be at 1000 Hz"):
        dat.load_csv(slow)
    assert main(["identify", "--csv", str(bad), "--out", str(tmp_path / "x.toml")]) == 3


def test_a_joint_that_never_moves_is_named(runs):
    """Joint 3 held still (θ₃ replaced by its mean) would need arm 3's rotor inertia: the error names it."""
    rec = dat.load_log(runs["fit_dir"])
    y, force = est.stack(dat.prepare([rec], ROBOT), ROBOT)
    y[:, :, reg.param_index("arm3.reflected_inertia")] = 0.0  # no θ̈₃ in the data
    with pytest.raises(dat.IdentificationError, match="arm3.reflected_inertia"):
        est.least_squares(y, force, PRIOR.pi)


def test_excite_cli_refuses_plant_params_on_the_real_board(tmp_path):
    truth = tmp_path / "truth.toml"
    truth.write_text("[friction]\ncoulomb = 0.03\n")
    code = main(["excite", "--out", str(tmp_path / "e"), "--board", "comedi", "--plant-params", str(truth)])
    assert code == 3


def test_tracking_controller_tick_calls_no_jax(runs, monkeypatch):
    """The per-tick path is plain Python: stepping with JAX's dispatch disabled still works."""
    from redpar.deploy.artifact import build_artifact
    from redpar.identify.excitation import Excitation
    from redpar.identify.tracking import TrackingController
    from tests.deploy_helpers import TEST_DISC

    exc = Excitation.from_dict(runs["fit"]["excitation"]["excitation"])
    art = build_artifact(ROBOT, DriveParams(), target=CENTRE, region=TEST_DISC)
    ctrl = TrackingController(art, exc)
    ctrl.reset()
    from redpar.deploy.estimator import EncoderDecoder

    counts = EncoderDecoder(art.drive).counts_for_angles(
        tuple(float(v) for v in np.asarray(mj.inverse_kinematics(ROBOT, jnp.asarray(CENTRE))[0])))

    def boom(*a, **k):
        raise AssertionError("JAX called on the tick")

    monkeypatch.setattr(jax.numpy, "asarray", boom)
    monkeypatch.setattr(jax, "jit", boom)
    for _ in range(5):
        flags = ctrl.step(*counts, 1e-3)
    assert flags == 0 and abs(ctrl.s1) < 1e-4 and ctrl.codes != [None] * 3


def test_tuning_scenarios_perturb_the_identified_plant():
    """`redpar tune --params lab.toml`: the scenarios draw about the file's plant (payload added to the
    identified one, friction and rotor inertia scaled from the identified values), and the controller model
    carries the identified payload and rotor inertia."""
    from redpar.tuning import objective as obj

    lab_robot, lab_drive, lab_fr = reg.to_params(TRUTH.pi, ROBOT, DriveParams(), FrictionParams())
    plant = PlantParams(drive=lab_drive, friction=lab_fr)
    spec = obj.ScenarioSpec(n_train=3, n_heldout=1, seed=0)
    scen = obj.make_scenarios(spec, robot=lab_robot, plant=plant)
    me = np.asarray(scen.train.robot.end_effector_mass)
    np.testing.assert_allclose(me, 0.2 + scen.draws["end_effector_mass"][:3], rtol=1e-12)
    fs = scen.draws["friction_scale"][:3]
    coulomb = np.asarray(scen.train.plant.friction.coulomb)
    np.testing.assert_allclose(coulomb, np.outer(fs, (0.03, 0.05, 0.08)), rtol=1e-12)
    js = scen.draws["rotor_inertia_scale"][:3]
    np.testing.assert_allclose(np.asarray(scen.train.plant.drive.rotor_inertia), 1.3e-6 * js, rtol=1e-12)
    model = obj.controller_model(lab_robot, lab_drive)
    assert float(model.end_effector_mass) == pytest.approx(0.2)
    np.testing.assert_allclose(model.actuator_inertia, 2500 * 1.3e-6, rtol=1e-12)
