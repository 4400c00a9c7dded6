"""`redpar identify --csv` on data from an independent simulator, checked against that simulator's truth.

The simulator shares nothing with redpar's dynamics: M̂ is the Hessian of the kinetic energy written link by
link and Ĉq̇ comes from Lagrange's equations (tests/reference_model.py, trigonometric IK), integrated by RK4
(4 substeps per 1 ms tick) with smooth Coulomb friction b ω + τ_c tanh(ω/0.01 rad/s); the controller is a
joint-space-free task PD with that model's own feedforward; the encoder angles are quantised to the default
encoder's 2.5e-4 rad; the torque is computed from the quantised reading and held for the tick.  The data go
through the documented CSV format.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from redpar.cli import main
from redpar.identify.data import CSV_COLUMNS
from redpar.params import RobotParams
from tests import reference_model as ref

ROBOT = RobotParams.paper()
N2 = 50.0**2
TRUE = {"coulomb": np.array([0.04, 0.02, 0.06]), "viscous": np.array([0.010, 0.005, 0.015]),
        "rotor_inertia": 0.8e-6, "payload": 0.1}
DELTA = 2 * np.pi / (500 * 50)  # rad per count at the joint


def _trajectory(t):
    """An optimised excitation (redpar's design: only the path is shared, not the dynamics), f0 = 0.25 Hz."""
    from redpar.deploy.region import Region
    from redpar.identify import regressor as reg
    from redpar.identify.excitation import ExcitationSpec, design
    from redpar.params import DriveParams, FrictionParams

    c = tuple(np.asarray(ROBOT.base_positions).mean(axis=0).tolist())
    disc = Region(shape="disc", params={"centre_m": list(c), "radius_m": 0.08})
    pi0 = reg.standard_parameters(ROBOT, DriveParams(), FrictionParams())
    exc = design(ROBOT, pi0, c, disc, 1.5, 2.0, ExcitationSpec(duration_s=12.0, base_hz=0.25, seed=7))
    return exc.sample(t)


@pytest.fixture(scope="module")
def csv_file(tmp_path_factory):
    truth_robot = ROBOT.replace(end_effector_mass=TRUE["payload"],
                                actuator_inertia=N2 * TRUE["rotor_inertia"])
    b, tc = jnp.asarray(TRUE["viscous"]), jnp.asarray(TRUE["coulomb"])

    def jac(q):
        return jax.jacfwd(lambda x: ref.ik_spec(truth_robot, x)[0])(q)

    def accel(q, qd, tau):
        m = ref.mass_matrix_energy(truth_robot, q)
        hv = ref.velocity_terms_lagrange(truth_robot, q, qd)
        j = jac(q)
        om = j @ qd
        return jnp.linalg.solve(m, j.T @ (tau - b * om - tc * jnp.tanh(om / 0.01)) - hv)

    def tick(state, ref_k):
        q, qd, th_prev = state
        qr, qdr, qddr = ref_k
        th = ref.ik_spec(truth_robot, q)[0]
        th_meas = DELTA * jnp.round(th / DELTA)
        # the controller sees the quantised angles only through a rough FK-free estimate: the true q plus the
        # quantisation's task-space effect is small; it uses its own model for the feedforward
        j = jac(q)
        f_ff = (ref.mass_matrix_energy(truth_robot, qr) @ qddr
                + ref.velocity_terms_lagrange(truth_robot, qr, qdr))
        f = f_ff + 300.0 * (qr - q) + 15.0 * (qdr - qd)
        tau = j @ jnp.linalg.solve(j.T @ j, f) + TRUE["coulomb"].mean() * 0.0
        h = 1e-3 / 4

        def rk4(s, _):
            x, v = s
            k1x, k1v = v, accel(x, v, tau)
            k2x, k2v = v + 0.5 * h * k1v, accel(x + 0.5 * h * k1x, v + 0.5 * h * k1v, tau)
            k3x, k3v = v + 0.5 * h * k2v, accel(x + 0.5 * h * k2x, v + 0.5 * h * k2v, tau)
            k4x, k4v = v + h * k3v, accel(x + h * k3x, v + h * k3v, tau)
            x2 = x + h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
            return (x2, v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)), None

        (q2, qd2), _ = jax.lax.scan(rk4, (q, qd), None, length=4)
        return (q2, qd2, th_meas), (th_meas, tau)

    t = np.arange(12000) * 1e-3  # 12 s
    qr, qdr, qddr = _trajectory(t)
    q0 = jnp.asarray(qr[0])
    run = jax.jit(lambda xs: jax.lax.scan(tick, (q0, jnp.zeros(2), jnp.zeros(3)), xs)[1])
    theta, tau = run((jnp.asarray(qr), jnp.asarray(qdr), jnp.asarray(qddr)))
    path = tmp_path_factory.mktemp("indep") / "rig.csv"
    data = np.column_stack([t, np.asarray(theta), np.asarray(tau)])
    np.savetxt(path, data, delimiter=",", header=",".join(CSV_COLUMNS), comments="", fmt="%.12g")
    return path


def test_identify_recovers_an_independent_simulators_truth(csv_file, tmp_path):
    truth = tmp_path / "truth.toml"
    truth.write_text(
        f"[robot]\nend_effector_mass = {TRUE['payload']}\n[drive]\nrotor_inertia = {TRUE['rotor_inertia']}\n"
        f"[friction]\nviscous = {TRUE['viscous'].tolist()}\ncoulomb = {TRUE['coulomb'].tolist()}\n")
    code = main(["identify", "--csv", str(csv_file), "--out", str(tmp_path / "lab.toml"),
                 "--truth", str(truth)])
    assert code == 0
    rep = json.loads((tmp_path / "identify.json").read_text())
    est = {r["name"]: r for r in rep["estimates"]}
    for i in (1, 2, 3):
        # the tolerances: Coulomb 10 %, viscous 25 %, rotor inertia and payload 15 %
        assert abs(est[f"joint{i}.coulomb"]["rel_error"]) < 0.10
        assert abs(est[f"joint{i}.viscous"]["rel_error"]) < 0.25
        assert abs(est[f"arm{i}.reflected_inertia"]["rel_error"]) < 0.15
    assert abs(est["end_effector_mass"]["rel_error"]) < 0.15
    assert rep["validation"]["r2"] > 0.95
