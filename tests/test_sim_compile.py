"""The closed loop's compile choices (redpar.sim.CompileOptions) change no trajectory, in-process.

Every choice is a different traced program of one physics: hand-materialised intermediates or not,
unrolled RK4 substeps or a rolled loop, checkpointed ticks or not, the gravity terms computed or left
out (a horizontal robot), and the controller's torque as its component law on the whole batch
(batch-last) or, for a controller without one, the same loop per scenario vmapped over the batch.  The
four binary choices run as a covering array of strength 2 (every pair of values of every two choices
appears in some row) for the built-in SMC, and on three of the rows for the built-in PD and for a
user-built controller (the SMC without its component law), each against its first row.  (Compile time:
each row is a compilation of the loop.)
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from redpar import _cli_common, _xla, control, sim
from redpar.errors import InvalidInputError, ParameterError
from redpar.params import PDGains, RobotParams, SMCGains

ROBOT = RobotParams.paper()
#: Short and small (compile time dominates): 2 scenarios x 0.1 s, 2 RK4 substeps, stick–slip friction and
#: encoder quantisation (the evaluation plant: the most branches), one sample of delay.
BASE = sim.SimConfig(duration=0.1, substeps=2, friction="stick_slip")
SC = sim.stack_scenarios([sim.Scenario.make((0.3, 0.1), s) for s in [(0.25, 0.08), (0.33, 0.14)]])

#: (materialise, unroll, remat, gravity): a strength-2 covering array of the four binary choices.
ROWS = [(False, False, False, False), (False, True, True, True), (True, False, True, True),
        (True, True, False, True), (True, True, True, False)]


def user_smc(p: RobotParams, gains: SMCGains) -> control.Controller:
    """A user-built controller: the SMC's init and update without its component law."""
    c = control.smc_controller(p, gains)
    return control.Controller(c.init, c.update)


#: The rows each controller runs (indices into ROWS; the first is the reference).
PLAN = {"smc": (0, 1, 2, 3, 4), "pd": (0, 2, 4), "user": (0, 1, 3)}
CONTROLLERS = {"smc": (control.smc_controller, SMCGains.paper()),
               "pd": (control.pd_controller, PDGains.paper()), "user": (user_smc, SMCGains.paper())}
FIELDS = ("q", "qd", "q_est", "qd_est", "tau_cmd", "tau", "q_final", "qd_final")


def _run(name: str, row: tuple[bool, bool, bool, bool]) -> sim.Trajectory:
    factory, gains = CONTROLLERS[name]
    m, u, r, g = row
    cfg = dataclasses.replace(BASE, compile=sim.CompileOptions(materialise=m, unroll=u, remat=r, gravity=g))
    return sim.make_batch_simulator(factory, cfg)(ROBOT, gains, SC)


_REFERENCE: dict[str, sim.Trajectory] = {}


def _reference(name: str) -> sim.Trajectory:
    """The controller's run on the first row (kept: the other rows and tests compare with it)."""
    if name not in _REFERENCE:
        _REFERENCE[name] = _run(name, ROWS[0])
    return _REFERENCE[name]


def _assert_same(a: sim.Trajectory, b: sim.Trajectory) -> None:
    # Tolerance 1e-10 (m, m/s, N·m): the programs differ only in how XLA fuses and orders the same
    # float64 operations (and, for the user controller's update, in Ĉ q̇_r formed as a matrix product
    # instead of the matrix-free action), i.e. ~1e-16 relative per operation; the stable loop does not amplify
    # that by 10^6 in 100 ticks.  A real difference (a dropped term, a missed tick) is >= 1e-6 here:
    # the end points move by centimetres and the torques are O(1) N·m.
    for f in FIELDS:
        x, y = np.asarray(getattr(a, f)), np.asarray(getattr(b, f))
        assert x.shape == y.shape, f
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-10, err_msg=f)
    for f in ("saturated", "stuck", "diverged", "saturation_count"):
        np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)), err_msg=f)


CASES = [(name, ROWS[i]) for name, rows in PLAN.items() for i in rows[1:]]


@pytest.mark.parametrize(("name", "row"), CASES,
                         ids=[f"{n}-m{r[0]:d}u{r[1]:d}r{r[2]:d}g{r[3]:d}" for n, r in CASES])
def test_compile_choices_give_the_same_trajectory(name, row):
    got = _run(name, row)
    ref = _reference(name)
    _assert_same(got, ref)
    # the runs did something: the end points moved by millimetres at least, with torque
    assert float(np.max(np.abs(np.asarray(ref.q[:, -1] - ref.q[:, 0])))) > 1e-3
    assert float(np.max(np.abs(np.asarray(ref.tau_cmd)))) > 0.1


def test_component_law_equals_the_vmapped_update():
    """The SMC's component law on the whole batch against its own update, the loop vmapped (the user path)."""
    _assert_same(_reference("smc"), _reference("user"))


def test_single_scenario_is_a_batch_of_one():
    cfg = dataclasses.replace(BASE, compile=sim.CompileOptions(unroll=False, gravity=False))  # = ROWS[0]
    first = jax.tree_util.tree_map(lambda x: x[0], SC)
    one = sim.simulate(control.smc_controller(ROBOT, SMCGains.paper()), first, cfg)
    ref = _reference("smc")
    assert np.asarray(one.q).shape == (BASE.steps, 2) and np.asarray(one.t).shape == (BASE.steps,)
    np.testing.assert_allclose(np.asarray(one.q), np.asarray(ref.q[0]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(one.tau_cmd), np.asarray(ref.tau_cmd[0]), rtol=0, atol=1e-12)


def test_gravity_false_refused_for_a_robot_with_gravity():
    tilted = ROBOT.replace(gravity=(0.0, -9.81))
    sc = sim.stack_scenarios([sim.Scenario.make((0.3, 0.1), (0.28, 0.1), robot=tilted)])
    cfg = dataclasses.replace(BASE, compile=sim.CompileOptions(gravity=False))
    with pytest.raises(InvalidInputError, match="gravity"):
        sim.make_batch_simulator(control.smc_controller, cfg)(tilted, SMCGains.paper(), sc)
    with pytest.raises(InvalidInputError, match="gravity"):
        sim.make_batch_simulator(control.smc_controller, BASE, gravity=False)(tilted, SMCGains.paper(), sc)


def test_simconfig_holds_the_choices_and_remat_keyword():
    c = sim.SimConfig(remat=True)
    assert c.remat is True and c.compile.remat is True
    assert sim.SimConfig(compile=sim.CompileOptions(remat=True)).remat is True
    # the keyword overrides, and replace works both ways
    assert sim.SimConfig(remat=False, compile=sim.CompileOptions(remat=True)).remat is False
    assert dataclasses.replace(c, remat=False).remat is False
    assert dataclasses.replace(sim.SimConfig(), compile=sim.CompileOptions(remat=True)).remat is True
    # hashable and compared by value (the compiled program's cache key)
    assert hash(sim.SimConfig(remat=True)) == hash(c) and sim.SimConfig(remat=True) == c
    assert sim.SimConfig() != c
    assert {sim.CompileOptions(), sim.CompileOptions()} == {sim.CompileOptions()}
    with pytest.raises(ParameterError):
        sim.SimConfig(remat=1)
    with pytest.raises(ParameterError):
        sim.SimConfig(compile={"remat": True})
    with pytest.raises(ParameterError):
        sim.CompileOptions(materialise=None)
    with pytest.raises(ParameterError):
        sim.CompileOptions(gravity=0)


def test_options_for_the_xla_flags(monkeypatch):
    """compile_options/disagreement read XLA_FLAGS when asked (never while tracing)."""
    fused = "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion"
    monkeypatch.setenv("XLA_FLAGS", fused)
    assert _xla.compile_options() == sim.CompileOptions(materialise=False)
    assert _xla.compile_options(remat=True) == sim.CompileOptions(remat=True)
    assert _xla.disagreement(sim.CompileOptions()) is None
    assert "materialise=True" in _xla.disagreement(sim.CompileOptions(materialise=True))
    monkeypatch.setenv("XLA_FLAGS", "")
    assert _xla.compile_options() == sim.CompileOptions(materialise=True)
    assert _xla.disagreement(sim.CompileOptions(materialise=True)) is None
    assert "materialise=False" in _xla.disagreement(sim.CompileOptions())


def test_command_warns_once_when_a_given_choice_disagrees(monkeypatch, capsys):
    """The command's XLA set-up returns the choice that suits the flags; a given one that does not is kept,
    with one line on stderr."""
    monkeypatch.setenv("XLA_FLAGS", "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion")
    assert _cli_common.closed_loop_xla() == sim.CompileOptions()
    assert capsys.readouterr().err == ""
    given = sim.CompileOptions(materialise=True)
    assert _cli_common.closed_loop_xla(choice=given) == given
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "materialise=True" in err
