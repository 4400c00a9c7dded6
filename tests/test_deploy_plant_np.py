"""The simulated board's plain-Python plant (redpar.deploy.plant_np) against the JAX plant it mirrors.

An independent implementation of the same algebra: :class:`ScalarPlant` is compared with
:func:`redpar.sim.plant_step` (the closed-loop simulation's plant, compiled) over seeded trajectories in every
friction mode and on robots with gravity, an end-effector mass and actuator inertia, and one step at a time by
hypothesis.  The tolerance 1e-9 (m, m/s) is the brief's: both evaluate the same operations in the same order
in float64, so they agree to rounding (about 1e-16 per step); the margin covers the rounding's growth over a
trajectory and a stick–slip decision taken within rounding of its boundary on one side and not the other,
which the seeded trajectories do not meet.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import redpar  # noqa: F401  (float64)
from redpar import sim
from redpar.deploy.model_np import ScalarModel
from redpar.deploy.plant_np import ScalarPlant
from redpar.errors import InvalidInputError
from redpar.params import DriveParams, FrictionParams, PlantParams, RobotParams

PAPER = RobotParams.paper()
#: gravity in the plane, a 50 g end effector and a motor-side inertia in the robot itself: every term of the
#: model that the paper robot leaves at zero
HEAVY = PAPER.replace(gravity=[0.4, -2.0], end_effector_mass=0.05, actuator_inertia=[1e-4, 2e-4, 1.5e-4])
PLANT = PlantParams(drive=DriveParams(), friction=FrictionParams())
CENTRE = tuple(float(v) for v in np.asarray(PAPER.base_positions).mean(axis=0))
TOL = 1e-9


_COMPILED: dict = {}


def _jax_plant(robot: RobotParams, mode: str, substeps: int):
    """``f(state (4,), tau (3,), dt) -> state (4,)``: :func:`redpar.sim.plant_step`, compiled once a case."""
    key = (id(robot), mode, substeps)
    if key not in _COMPILED:

        def step(s, tau, dt):
            new = sim.plant_step(robot, PLANT, sim.PlantState(s[:2], s[2:]), tau, dt, friction_mode=mode,
                                 substeps=substeps)
            return jnp.concatenate([new.q, new.qd])

        _COMPILED[key] = jax.jit(step)
    return _COMPILED[key]


def _feedback(model: ScalarModel, theta_c, x, y, vx, vy):
    """A joint-space PD torque (N·m) about the centre's angles that keeps a trajectory inside the workspace;
    computed on the JAX trajectory and replayed open-loop into the plain-Python plant."""
    th = model.inverse_kinematics(x, y)
    return [-0.8 * (th[i] - theta_c[i]) - 0.02 * (vx + vy) for i in range(3)]


@pytest.mark.parametrize("robot_name", ["paper", "heavy"])
@pytest.mark.parametrize("mode", ["stick_slip", "smooth", "none"])
def test_trajectory_matches_the_jax_plant(mode, robot_name):
    """1500 ZOH intervals (1 ms, 2 substeps; every 97th interval 5 ms with 16 substeps, as the board
    integrates a late tick) from a moving start, under a torque that switches every 40 ms between a seeded
    random push and the PD back towards the centre: the plants stay within 1e-9 m, m/s of each other all
    along (measured: at most 1.7e-16), and the stick–slip runs stick on hundreds of intervals."""
    robot = PAPER if robot_name == "paper" else HEAVY
    rng = np.random.default_rng(7)
    sp = ScalarPlant(robot, PLANT, mode)
    model = ScalarModel(robot)
    theta_c = model.inverse_kinematics(*CENTRE)
    s_j = np.array([CENTRE[0] + 0.01, CENTRE[1] - 0.005, 0.02, -0.01])
    s_n = tuple(float(v) for v in s_j)
    worst = 0.0
    stuck = moving = 0
    push = np.zeros(3)
    for k in range(1500):
        if k % 40 == 0:
            push = rng.uniform(-0.25, 0.25, 3) if rng.random() < 0.5 else np.zeros(3)
        tau = np.asarray(_feedback(model, theta_c, *s_j)) + push
        dt, n = (5e-3, 16) if k % 97 == 96 else (1e-3, 2)
        s_j = np.asarray(_jax_plant(robot, mode, n)(s_j, tau, dt))
        s_n = sp.step(*s_n, float(tau[0]), float(tau[1]), float(tau[2]), dt, n)
        worst = max(worst, float(np.max(np.abs(s_j - np.asarray(s_n)))))
        if s_j[2] == 0.0 and s_j[3] == 0.0:
            stuck += 1
        else:
            moving += 1
        assert model.reachable(float(s_j[0]), float(s_j[1]), margin=0.02)
    assert worst < TOL, worst
    assert moving > 100  # the trajectory moves (a resting one would compare nothing)
    if mode == "stick_slip":
        assert stuck > 20  # ... and sticks: the stick test is exercised, in both plants alike


@given(
    dx=st.floats(-0.05, 0.05),
    dy=st.floats(-0.05, 0.05),
    vx=st.floats(-0.3, 0.3),
    vy=st.floats(-0.3, 0.3),
    tau=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
    at_rest=st.booleans(),
    mode=st.sampled_from(["stick_slip", "smooth", "none"]),
    heavy=st.booleans(),
)
def test_one_step_matches_the_jax_plant(dx, dy, vx, vy, tau, at_rest, mode, heavy):
    """One 1 ms step of 2 substeps from a random state (at rest or moving) under a random held torque."""
    robot = HEAVY if heavy else PAPER
    s0 = np.array([CENTRE[0] + dx, CENTRE[1] + dy, 0.0 if at_rest else vx, 0.0 if at_rest else vy])
    want = np.asarray(_jax_plant(robot, mode, 2)(s0, np.asarray(tau), 1e-3))
    got = ScalarPlant(robot, PLANT, mode).step(*(float(v) for v in s0), *tau, 1e-3, 2)
    np.testing.assert_allclose(got, want, rtol=0, atol=TOL)


def test_dynamics_equal_the_jax_model():
    """M̂ and h = Ĉq̇ + N̂ of the mirror against redpar.model_jax's task dynamics at a pose with gravity, an
    end-effector mass and actuator inertia (the rotor-loaded robot of the plant), to rounding (1e-12
    relative to the entries' scale, ~1 kg and ~1 N)."""
    from redpar import model_jax as mj

    sp = ScalarPlant(HEAVY, PLANT, "none")
    rob = PLANT.robot(HEAVY)
    q, qd = jnp.array([0.22, 0.10]), jnp.array([0.3, -0.2])
    td = mj.task_dynamics(rob, q, qd)
    mxx, mxy, myy, hx, hy = sp.dynamics(0.22, 0.10, 0.3, -0.2)
    np.testing.assert_allclose([[mxx, mxy], [mxy, myy]], np.asarray(td.mass), rtol=1e-12, atol=1e-12)
    h = np.asarray(td.coriolis) @ np.asarray(qd) + np.asarray(td.gravity)
    np.testing.assert_allclose([hx, hy], h, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.stack([sp._jx, sp._jy], axis=1), np.asarray(td.jacobian), rtol=1e-12)


def test_sticks_exactly_under_a_torque_friction_holds():
    """At rest under a torque inside the static friction's reach, the plant stays exactly where it is (q̇ = 0,
    q bit-identical), as the JAX plant does; a torque beyond it moves the plant."""
    sp = ScalarPlant(PAPER, PLANT, "stick_slip")
    x, y = CENTRE
    assert sp.step(x, y, 0.0, 0.0, 0.01, -0.01, 0.0, 1e-3, 2) == (x, y, 0.0, 0.0)
    moved = sp.step(x, y, 0.0, 0.0, 0.5, -0.5, 0.2, 1e-3, 2)
    assert math.hypot(moved[2], moved[3]) > 1e-3


def test_refuses_an_unknown_friction_mode():
    with pytest.raises(InvalidInputError, match="friction_mode"):
        ScalarPlant(PAPER, PLANT, "dry")
