"""The deploy tick following a reference table: the record, which row each tick uses, the gains along it,
the refusals, and a closed loop on the simulated board that follows a path within a derived bound."""

from __future__ import annotations

import math

import numpy as np
import pytest

import redpar  # noqa: F401  (x64)
from redpar.deploy import LoopConfig, SimBoard, TickController, VirtualClock, build_artifact, run_loop
from redpar.deploy.controller import PyTickController
from redpar.deploy.model_np import ScalarModel, TickGains, TickTarget
from redpar.deploy.reference import REST_SPEED_M_S, ROW_COLUMNS, ReferenceTable
from redpar.errors import InvalidInputError
from redpar.params import FrictionParams, SMCGains
from redpar.tuning import schedule as sch
from tests.deploy_helpers import CENTROID, TEST_CREATED_UTC, TEST_DISC

T = 1e-3
CENTRE = (0.25, 0.13)


def _min_jerk_circle(radius: float, duration: float, laps: float = 1.0, period: float = T):
    """q, q̇, q̈ (N, 2) of a circle about CENTRE traversed with the minimum-jerk angle profile φ(τ) = 2π·laps·
    (10τ³ − 15τ⁴ + 6τ⁵), τ = t/duration: it starts and ends at rest, at CENTRE + (radius, 0)."""
    t = np.arange(int(round(duration / period)) + 1) * period
    tau = t / duration
    span = 2 * math.pi * laps
    phi = span * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    dphi = span * (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration
    ddphi = span * (60 * tau - 180 * tau**2 + 120 * tau**3) / duration**2
    c, s = np.cos(phi), np.sin(phi)
    q = np.column_stack([CENTRE[0] + radius * c, CENTRE[1] + radius * s])
    qd = radius * dphi[:, None] * np.column_stack([-s, c])
    qdd = radius * (ddphi[:, None] * np.column_stack([-s, c]) - (dphi**2)[:, None] * np.column_stack([c, s]))
    qd[-1] = qdd[-1] = 0.0  # exactly at rest (the polynomial's end values are rounding residue)
    return t, q, qd, qdd


@pytest.fixture(scope="module")
def art():
    return build_artifact(region=TEST_DISC, created_utc=TEST_CREATED_UTC)


# --------------------------------------------------------------------------- the record


def test_table_from_a_sampled_task_has_contiguous_columns_and_the_ticks_rows():
    t, q, qd, qdd = _min_jerk_circle(0.02, 0.5)
    ref = ReferenceTable.from_samples(q, qd, qdd, T, t=t)
    assert len(ref) == len(t) == 501 and not ref.has_gains
    for name, col in zip(("x", "y", "vx", "vy", "ax", "ay"),
                         (q[:, 0], q[:, 1], qd[:, 0], qd[:, 1], qdd[:, 0], qdd[:, 1]), strict=True):
        a = getattr(ref, name)
        assert a.dtype == np.float64 and a.flags.c_contiguous and not a.flags.writeable
        np.testing.assert_array_equal(a, col)
    np.testing.assert_array_equal(ref.times(), np.arange(501) * T)
    rows = ref.rows((7.5, 7.0, 8.0, 6.0, 40.0, 30.0))
    assert rows.shape == (501, len(ROW_COLUMNS)) and rows.flags.c_contiguous
    np.testing.assert_array_equal(rows[:, :2], q)
    np.testing.assert_array_equal(rows[:, 6:], np.tile([7.5, 7.0, 8.0, 6.0, 40.0, 30.0], (501, 1)))
    with pytest.raises(InvalidInputError, match="no gains"):
        ref.rows()
    lam = np.column_stack([np.linspace(5, 9, 501), np.full(501, 7.0)])
    g = ref.with_gains(lam, np.full((501, 2), 8.0), np.full((501, 2), 35.0))
    assert g.has_gains
    np.testing.assert_array_equal(g.rows(None)[:, 6:8], lam)
    np.testing.assert_array_equal(g.rows((1.0,) * 6)[:, 8:], np.tile([8.0, 8.0, 35.0, 35.0], (501, 1)))


def test_bad_tables_are_refused_naming_the_column_and_row():
    t, q, qd, qdd = _min_jerk_circle(0.02, 0.2)
    n = len(t)
    cases = [
        (lambda: ReferenceTable.from_samples(q[:, :1], qd, qdd, T), r"reference q: expected shape \(N, 2\)"),
        (lambda: ReferenceTable.from_samples(q, qd[:-1], qdd, T), "reference qd: 200 rows, q has 201"),
        (lambda: ReferenceTable.from_samples(q, qd, qdd, T, t=t * 1.01), r"reference t: row 1 is"),
        (lambda: ReferenceTable.from_samples(q, qd, qdd, 0.0), "period_s must be a finite positive"),
        (lambda: ReferenceTable.from_samples(q, qd, qdd, T, lam=np.ones((n, 2))), "lam, k and beta together"),
        (lambda: ReferenceTable.from_samples(q, qd, qdd, T, lam=np.ones((n, 2)), k=np.ones((n, 2)),
                                             beta=-np.ones((n, 2))), "gain 'beta1': row 0 is -1.0"),
        (lambda: ReferenceTable(T, q[:, 0], q[:, 1], qd[:, 0], qd[:, 1], qdd[:, 0], qdd[:, 1],
                                lam1=np.ones(n)), "give all of"),
        (lambda: ReferenceTable(T, [], [], [], [], [], []), "no rows"),
        (lambda: ReferenceTable(T, [[0.2]], [0.1], [0.0], [0.0], [0.0], [0.0]), "expected a 1-d array"),
        (lambda: ReferenceTable(T, ["a"], [0.1], [0.0], [0.0], [0.0], [0.0]), "not an array of numbers"),
    ]
    for make, match in cases:
        with pytest.raises(InvalidInputError, match=match):
            make()
    bad = q.copy()
    bad[17, 1] = np.nan
    with pytest.raises(InvalidInputError, match="column 'y': row 17 is not finite"):
        ReferenceTable.from_samples(bad, qd, qdd, T)
    moving = qd.copy()
    moving[-1] = (2 * REST_SPEED_M_S, 0.0)  # a reference must end at rest: the tick holds its last row
    with pytest.raises(InvalidInputError, match=r"last row \(row 200, t = 0.2 s\) is not at rest"):
        ReferenceTable.from_samples(q, moving, qdd, T)
    moving[-1] = (0.5 * REST_SPEED_M_S, 0.0)  # rounding residue is at rest
    assert len(ReferenceTable.from_samples(q, moving, qdd, T)) == n


# --------------------------------------------------------------------------- which row each tick uses


def test_tick_k_uses_row_min_k_and_the_reference_restarts(art):
    """Tick k (since reset / set_reference) reads row min(k, N − 1): its q_d, q̇_d, q̈_d are the attributes
    for the log, with ref_index and tick_index; advance_reference skips rows; set_target is one row."""
    t, q, qd, qdd = _min_jerk_circle(0.001, 0.03)
    ref = ReferenceTable.from_samples(q, qd, qdd, T)
    n = len(ref)
    for cls in (TickController, PyTickController):
        ctrl = cls(art, reference=ref)
        assert ctrl.reference is ref and ctrl.target == TickTarget(*q[-1])
        assert ctrl.gains == TickGains.from_gains(art.gains)
        raw = ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(*q[0]))
        ctrl.reset()
        seen = []
        for _ in range(n + 4):
            ctrl.step(*raw, T)
            seen.append((ctrl.tick_index, ctrl.ref_index, ctrl.xd, ctrl.yd, ctrl.vxd, ctrl.vyd, ctrl.axd,
                         ctrl.ayd))
        want = [(k, min(k, n - 1), *q[min(k, n - 1)], *qd[min(k, n - 1)], *qdd[min(k, n - 1)])
                for k in range(n + 4)]
        assert seen == want
        ctrl.reset()  # the loop's reset after the warm-up: row 0 again
        ctrl.step(*raw, T)
        assert (ctrl.tick_index, ctrl.ref_index) == (0, 0)
        ctrl.advance_reference(5)  # five missed deadlines: the next tick is tick 6
        ctrl.step(*raw, T)
        assert (ctrl.tick_index, ctrl.ref_index, ctrl.xd) == (6, 6, q[6, 0])
        ctrl.set_reference(ref)  # restarts at row 0 on the next tick
        ctrl.step(*raw, T)
        assert (ctrl.tick_index, ctrl.ref_index) == (0, 0)
        ctrl.set_target(0.27, 0.11)  # the one-row table at rest
        ctrl.step(*raw, T)
        ctrl.step(*raw, T)
        assert (ctrl.tick_index, ctrl.ref_index, ctrl.xd, ctrl.yd, ctrl.vxd, ctrl.axd) == (1, 0, 0.27, 0.11,
                                                                                          0.0, 0.0)
        assert len(ctrl.reference) == 1 and ctrl.target == TickTarget(0.27, 0.11)


def test_the_law_uses_each_rows_reference_and_gains(art):
    """At every tick, the commanded torque is the scalar law (26) with that row's q_d, q̇_d, q̈_d and gains —
    bit for bit, since the tick is that law (test_deploy_controller checks the law against JAX)."""
    t, q, qd, qdd = _min_jerk_circle(0.002, 0.04)
    n = len(t)
    rng = np.random.default_rng(2)
    lam, k, beta = rng.uniform(4, 10, (n, 2)), rng.uniform(3, 9, (n, 2)), rng.uniform(15, 45, (n, 2))
    ref = ReferenceTable.from_samples(q, qd, qdd, T, lam=lam, k=k, beta=beta)
    ctrl = TickController(art, reference=ref)
    path = [(0.26 + 1e-4 * i, 0.125 - 1e-4 * i) for i in range(n + 3)]
    raws = [ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(*p)) for p in path]
    ctrl.reset()
    for i, raw in enumerate(raws):
        ctrl.step(*raw, T)
        j = min(i, n - 1)
        gains = TickGains(lam[j, 0], lam[j, 1], k[j, 0], k[j, 1], beta[j, 0], beta[j, 1])
        row = TickTarget(*q[j], *qd[j], *qdd[j])
        want = ctrl.model.smc_torque(ctrl.x, ctrl.y, ctrl.vx, ctrl.vy, gains, row)
        assert (ctrl.tau_cmd1, ctrl.tau_cmd2, ctrl.tau_cmd3, ctrl.s1, ctrl.s2) == (
            want.tau1, want.tau2, want.tau3, want.s1, want.s2)


def test_a_schedule_is_evaluated_along_the_reference_once():
    """An artifact with a gain schedule: a table without gains gets the schedule's at every row's position
    when it is set (the tick reads them), equal to the schedule's own evaluation there."""
    lo, hi = np.asarray(CENTROID) - 0.16, np.asarray(CENTROID) + 0.16
    i = np.arange(4)[:, None] * np.ones((1, 4))
    c = np.zeros((3, 2, 4, 4))
    c[0, 0], c[2, 1] = 0.2 * i / 3 - 0.1, -0.2 * i.T / 3  # Λ_x varies along x, β_y along y
    schedule = sch.GainSchedule.constant(SMCGains(lam=[7.5, 7.5], k=[8.0, 8.0], beta=[40.0, 40.0]),
                                         lo, hi).with_log_scale(c)
    art = build_artifact(region=TEST_DISC, created_utc=TEST_CREATED_UTC,
                         schedule=sch.schedule_to_dict(schedule))
    t, q, qd, qdd = _min_jerk_circle(0.05, 0.4)
    ctrl = TickController(art, reference=ReferenceTable.from_samples(q, qd, qdd, T))
    assert ctrl.reference.has_gains
    want = np.array([[v for pair in art.schedule.gains_at(x, y) for v in pair] for x, y in q])
    got = np.column_stack([getattr(ctrl.reference, c) for c in ROW_COLUMNS[6:]])
    np.testing.assert_array_equal(got, want)
    assert np.ptp(got[:, 0]) > 0.05 and np.ptp(got[:, 5]) > 0.5  # the gains really vary along the circle
    raw = ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(*q[0]))
    ctrl.reset()
    for _ in range(3):
        ctrl.step(*raw, T)
    assert ctrl.ref_index == 2
    g2 = TickGains(*want[2])
    assert ctrl.tau_cmd1 == ctrl.model.smc_torque(ctrl.x, ctrl.y, ctrl.vx, ctrl.vy, g2,
                                                  TickTarget(*q[2], *qd[2], *qdd[2])).tau1


def test_references_the_artifact_cannot_follow_are_refused(art):
    ctrl = TickController(art)
    before = ctrl.reference
    t, q, qd, qdd = _min_jerk_circle(0.02, 0.2)
    far = q + np.array([0.0, 0.17 - (CENTRE[1] - CENTROID[1])])  # above the 0.15 m test disc from row 0
    with pytest.raises(InvalidInputError, match=r"reference row 0 \(t = 0 s\) at .* outside the artifact's"):
        ctrl.set_reference(ReferenceTable.from_samples(far, qd, qdd, T))
    fast_t, fast_q, fast_qd, fast_qdd = _min_jerk_circle(0.05, 0.1)  # peak 5.9 m/s: above the limit
    with pytest.raises(InvalidInputError, match=r"reference row \d+ \(t = .* s\) moves at .* above the"):
        ctrl.set_reference(ReferenceTable.from_samples(fast_q, fast_qd, fast_qdd, T))
    with pytest.raises(InvalidInputError, match="sampled every 0.002 s, the loop's period is 0.001 s"):
        ctrl.set_reference(ReferenceTable.from_samples(q, qd, qdd, 2e-3))
    with pytest.raises(InvalidInputError, match="expected a ReferenceTable"):
        ctrl.set_reference(q)  # type: ignore[arg-type]
    assert ctrl.reference is before  # a refused table changes nothing
    with pytest.raises(InvalidInputError, match="outside the artifact's region"):
        TickController(art, reference=ReferenceTable.from_samples(far, qd, qdd, T))


# --------------------------------------------------------------------------- closed loop


def _follow(art, ref: ReferenceTable, friction: FrictionParams) -> tuple[np.ndarray, list[int]]:
    """Run the loop on the simulated board (virtual clock) from the reference's start at rest; the error
    ‖q̂ − q_d‖ [m] and the row of every tick."""
    ctrl = TickController(art, reference=ref)
    board = SimBoard(clock=VirtualClock(), q0=(float(ref.x[0]), float(ref.y[0])), friction=friction)
    err, rows = [], []

    def record(_k: int) -> None:
        err.append(math.hypot(ctrl.x - ctrl.xd, ctrl.y - ctrl.yd))
        rows.append(ctrl.ref_index)

    res = run_loop(art, board, LoopConfig(duration_s=2.0, handle_signals=False), clock=board.clock,
                   controller=ctrl, on_tick=record)
    assert res.stop_reason == "completed" and res.ticks == 2000
    return np.asarray(err), rows


def test_closed_loop_follows_a_circle_within_the_derived_bound(art):
    """Two seconds on the simulated board (virtual clock, stick–slip friction, the drive's rotor inertia,
    encoder quantisation): the end point follows a 2 cm circle traversed in 1.5 s within the SMC's bound.

    Bound: inside the boundary layer the law's K tanh(βs) ≈ Kβs balances what the model lacks — the joint
    friction τ_c + b|θ̇| and the reflected rotor inertia N²J_m θ̈ (the artifact's model has none), mapped to
    the task by Jᵀ: |d| ≤ ‖Jᵀ‖ (τ_c + b θ̇_max + N²J_m θ̈_max).  Then |s| ≤ |d|/(Kβ), and the error,
    ė = −Λe + s, stays within |s|/Λ once the start transient has decayed (e^(−Λt): after 0.5 s, 2e-2).
    (Measured: 0.34 mm at worst against the bound's 0.37 mm, RMS 0.23 mm; the error left at the final rest
    is the friction band's.)  Without the law's q̇_d, q̈_d terms (the same positions as a moving set point)
    the error is the lag ≈ |q̇_d|/Λ, 15 mm here: the tracking terms are what follows the path."""
    t, q, qd, qdd = _min_jerk_circle(0.02, 1.5)
    ref = ReferenceTable.from_samples(q, qd, qdd, T, t=t)
    friction = FrictionParams()
    err, rows = _follow(art, ref, friction)
    assert rows[:3] == [0, 1, 2] and rows[-1] == len(ref) - 1  # one row per tick, then the final rest
    model = TickController(art).model
    theta = np.array([model.inverse_kinematics(*p) for p in q])
    th_d = np.abs(np.gradient(theta, T, axis=0)).max()
    th_dd = np.abs(np.gradient(np.gradient(theta, T, axis=0), T, axis=0)).max()
    jnorm = max(_jacobian_norm(model, *p) for p in q[::10])
    tau_c, visc = float(np.max(friction.coulomb)), float(np.max(friction.viscous))
    d = jnorm * (tau_c + visc * th_d + float(art.drive.reflected_inertia) * th_dd)
    g = art.gains
    bound = d / (float(np.min(g.k)) * float(np.min(g.beta)) * float(np.min(g.lam)))
    assert 1e-5 < bound < 2e-3  # a bound that means something for a 2 cm circle
    settled = err[500:]
    assert settled.max() <= bound, (settled.max(), bound)
    # the same path as a moving set point: no feedforward of the reference's motion
    still = ReferenceTable.from_samples(q, np.zeros_like(qd), np.zeros_like(qdd), T)
    lag, _ = _follow(art, still, friction)
    assert lag[500:1500].max() > 10 * settled.max()


def _jacobian_norm(m: ScalarModel, x: float, y: float) -> float:
    """‖Jᵀ‖ as a map from joint torques (∞-norm) to task force: max over the task axes of Σ_i |∂θ_i/∂q_axis|,
    J = ∂θ/∂q by central differences of the scalar IK (h = 1e-7 m: a relative error ≈ 1e-7, nothing beside
    the bound's margins)."""
    h = 1e-7
    rows = []
    for axis in range(2):
        p = [x, y]
        p[axis] += h
        plus = m.inverse_kinematics(*p)
        p[axis] -= 2 * h
        minus = m.inverse_kinematics(*p)
        rows.append([(a - b) / (2 * h) for a, b in zip(plus, minus, strict=True)])
    return max(sum(abs(v) for v in r) for r in rows)
