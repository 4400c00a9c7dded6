"""Gain schedules: the B-spline field (analytic cases), the JAX evaluator against the deploy side's
plain-Python one, gradients in the coefficients, the document round trip and the β limit per target."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from redpar.deploy import schedule_np as snp
from redpar.errors import InvalidInputError
from redpar.params import RobotParams, SMCGains
from redpar.tuning import objective as obj
from redpar.tuning import schedule as sch

ROBOT = RobotParams.paper()
CENTRE = np.asarray(ROBOT.base_positions).mean(axis=0)
LO, HI = sch.default_domain(CENTRE, 0.06)
GAINS = SMCGains(lam=[7.5, 9.0], k=[8.0, 6.5], beta=[40.0, 30.0])


def _random_schedule(seed: int, shape: tuple[int, int] = (4, 4), scale: float = 0.3) -> sch.GainSchedule:
    rng = np.random.default_rng(seed)
    c = rng.normal(0, scale, (3, 2, *shape))
    return sch.GainSchedule.constant(GAINS, LO, HI, shape).with_log_scale(c)


def _gains_array(g) -> np.ndarray:
    return np.stack([np.asarray(getattr(g, n), float) for n in ("lam", "k", "beta")])


# --------------------------------------------------------------------------- analytic cases


def test_constant_schedule_is_the_constant_gains_exactly():
    s = sch.GainSchedule.constant(GAINS, LO, HI)
    assert s.n_params == 96 and s.shape == (4, 4)
    pts = np.vstack([LO, HI, CENTRE, [LO[0], HI[1]], LO + np.array([0.013, 0.1])])
    for q in pts:
        # c ≡ 0: exp(0) = 1 exactly, so equality holds bit for bit (JAX and the deploy evaluator)
        np.testing.assert_array_equal(_gains_array(sch.evaluate(s, q)), _gains_array(GAINS))
        g = snp.schedule_from_dict(sch.schedule_to_dict(s)).gains_at(*q)
        np.testing.assert_array_equal(np.array([g.lam, g.k, g.beta]), _gains_array(GAINS))


def test_constant_log_offset_scales_every_gain():
    # the B-splines sum to one: c ≡ κ multiplies every gain by e^κ (to rounding, 1e-14 relative)
    s = sch.GainSchedule.constant(GAINS, LO, HI, (5, 6)).with_log_scale(np.full((3, 2, 5, 6), 0.4))
    for q in (LO, HI, CENTRE, LO + 0.37 * (HI - LO)):
        np.testing.assert_allclose(_gains_array(sch.evaluate(s, q)), _gains_array(GAINS) * np.exp(0.4),
                                   rtol=1e-14)


def test_corner_and_interior_knot_values():
    # clamped cubic B-spline: the field equals the corner coefficients at the corners; at the middle knot
    # u = 1/2 of 7 control points (knots 0,0,0,0,¼,½,¾,1,1,1,1) it is (c₂ + 4c₃ + c₄)/6 exactly
    a = np.array([0.1, -0.2, 0.3, -0.4, 0.25, 0.05, -0.15])
    c = np.zeros((3, 2, 7, 4))
    c[1, 0] = a[:, None]  # K_x varies along x only
    s = sch.GainSchedule.constant(GAINS, LO, HI, (7, 4)).with_log_scale(c)
    mid_y = 0.5 * (LO[1] + HI[1])
    for u, expected in ((0.0, a[0]), (1.0, a[6]), (0.5, (a[2] + 4 * a[3] + a[4]) / 6)):
        q = np.array([LO[0] + u * (HI[0] - LO[0]), mid_y])
        k_x = float(sch.evaluate(s, q).k[0])
        assert np.log(k_x / 8.0) == pytest.approx(expected, abs=1e-14)


def test_log_linear_fields_are_reproduced_exactly():
    # coefficients at the Greville abscissae ξ_i = (t_{i+1} + t_{i+2} + t_{i+3})/3 reproduce linear functions:
    # c_ij = α ξ_i + γ η_j gives log(g/base) = α u + γ v everywhere (to rounding)
    nx, ny = 5, 6
    knots = [np.concatenate([np.zeros(3), np.linspace(0, 1, n - 2), np.ones(3)]) for n in (nx, ny)]
    xi, eta = ((t[1:-3] + t[2:-2] + t[3:-1]) / 3 for t in knots)
    c = np.zeros((3, 2, nx, ny))
    c[2, 1] = 0.7 * xi[:, None] - 0.3 * eta[None, :]
    s = sch.GainSchedule.constant(GAINS, LO, HI, (nx, ny)).with_log_scale(c)
    rng = np.random.default_rng(3)
    for uv in rng.uniform(size=(20, 2)):
        q = LO + uv * (HI - LO)
        got = np.log(float(sch.evaluate(s, q).beta[1]) / 30.0)
        assert got == pytest.approx(0.7 * uv[0] - 0.3 * uv[1], abs=1e-13)


def test_basis_is_a_partition_of_unity_with_local_support():
    u = np.linspace(0.0, 1.0, 101)
    b = np.asarray(sch.basis_matrix(6, u))
    np.testing.assert_allclose(b.sum(axis=1), 1.0, atol=1e-15)
    assert b.min() >= 0.0
    assert np.all(np.sum(b > 0, axis=1) <= 4)  # at most degree + 1 = 4 functions at any u


# --------------------------------------------------------------------------- JAX against the deploy side


@given(
    nx=st.integers(4, 7),
    ny=st.integers(4, 7),
    seed=st.integers(0, 2**31 - 1),
    uv=st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0)),
)
def test_jax_and_plain_python_evaluators_agree(nx, ny, seed, uv):
    s = _random_schedule(seed, (nx, ny), scale=0.5)
    q = LO + np.asarray(uv) * (HI - LO)
    table = snp.schedule_from_dict(sch.schedule_to_dict(s))
    g = table.gains_at(*q)
    # two implementations of the basis (dense Cox–de Boor in JAX, local Piegl–Tiller in floats): they differ
    # only by rounding, a few ulp of exp of a sum of 16 terms
    np.testing.assert_allclose(np.array([g.lam, g.k, g.beta]), _gains_array(sch.evaluate(s, q)), rtol=1e-13)


def test_document_round_trip():
    s = _random_schedule(7, (5, 4))
    back = sch.from_table(snp.schedule_from_dict(sch.schedule_to_dict(s)))
    np.testing.assert_array_equal(np.asarray(back.log_scale), np.asarray(s.log_scale))
    np.testing.assert_array_equal(np.asarray(back.lo), LO)
    np.testing.assert_array_equal(_gains_array(back.base), _gains_array(GAINS))


def test_vmap_jit_over_targets_and_schedules():
    s = _random_schedule(11)
    pts = LO + np.random.default_rng(0).uniform(size=(9, 2)) * (HI - LO)
    batched = jax.jit(jax.vmap(sch.evaluate, in_axes=(None, 0)))(s, jnp.asarray(pts))
    for i, q in enumerate(pts):
        np.testing.assert_allclose(np.asarray(batched.k)[i], np.asarray(sch.evaluate(s, q).k), rtol=1e-15)
    many = sch.evaluate_many(s, pts)
    np.testing.assert_allclose(many["beta"], np.asarray(batched.beta), rtol=1e-15)
    # a batch of schedules (stacked coefficients) at one target
    cs = jnp.stack([_random_schedule(i).log_scale for i in range(3)])
    over = jax.vmap(lambda c: sch.evaluate(s.with_log_scale(c), jnp.asarray(CENTRE)).lam)(cs)
    for i in range(3):
        expected = np.asarray(sch.evaluate(_random_schedule(i), CENTRE).lam)
        np.testing.assert_allclose(np.asarray(over[i]), expected, rtol=1e-15)


# --------------------------------------------------------------------------- gradients


def test_gradient_in_the_coefficients():
    s = _random_schedule(5)
    q = jnp.asarray(LO + np.array([0.3, 0.8]) * (HI - LO))
    w = jnp.asarray(np.random.default_rng(1).normal(size=(3, 2)))

    def scalar(c):
        g = sch.evaluate(s.with_log_scale(c), q)
        return jnp.sum(w * jnp.stack([g.lam, g.k, g.beta]))

    c0 = jnp.asarray(s.log_scale)
    grad = np.asarray(jax.grad(scalar)(c0))
    # closed form: ∂g_fa/∂c_faij = g_fa B_i(u) B_j(v), so the gradient is w_fa g_fa B_i B_j
    bu = np.asarray(sch.basis_matrix(4, 0.3))
    bv = np.asarray(sch.basis_matrix(4, 0.8))
    g = _gains_array(sch.evaluate(s, q))
    closed = (np.asarray(w) * g)[:, :, None, None] * np.outer(bu, bv)[None, None]
    np.testing.assert_allclose(grad, closed, rtol=1e-12, atol=1e-14)
    # central differences, h = 1e-6: truncation O(h²·g) ≈ 1e-11, rounding ≈ 1e-16·40/1e-6 ≈ 4e-9
    rng = np.random.default_rng(2)
    for idx in [tuple(rng.integers(0, d) for d in c0.shape) for _ in range(8)]:
        e = np.zeros(c0.shape)
        e[idx] = 1e-6
        fd = (float(scalar(c0 + e)) - float(scalar(c0 - e))) / 2e-6
        assert grad[idx] == pytest.approx(fd, rel=1e-6, abs=1e-7)


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "kwargs",
    [
        {"log_scale": np.zeros((3, 2, 3, 4))},  # too few control points
        {"log_scale": np.zeros((2, 2, 4, 4))},  # not three gains
        {"log_scale": np.full((3, 2, 4, 4), np.nan)},
        {"lo": HI, "hi": LO},
        {"lo": [np.inf, 0.0]},
    ],
)
def test_invalid_schedules_are_refused(kwargs):
    args = {"base": GAINS, "log_scale": np.zeros((3, 2, 4, 4)), "lo": LO, "hi": HI, **kwargs}
    with pytest.raises(InvalidInputError):
        sch.GainSchedule(**args)


def test_targets_outside_the_domain_or_non_finite_are_refused():
    s = sch.GainSchedule.constant(GAINS, LO, HI)
    table = snp.schedule_from_dict(sch.schedule_to_dict(s))
    for q in ([LO[0] - 1e-3, CENTRE[1]], [CENTRE[0], HI[1] + 1e-3], [np.nan, CENTRE[1]]):
        with pytest.raises(InvalidInputError):
            sch.evaluate(s, np.asarray(q))
        with pytest.raises(InvalidInputError):
            table.gains_at(*q)


@pytest.mark.parametrize(
    "mutate",
    [
        lambda d: d.update(basis="rbf"),
        lambda d: d.pop("domain_m"),
        lambda d: d["base"].update(k=[8.0, -1.0]),
        lambda d: d["base"].update(beta=[float("nan"), 40.0]),
        lambda d: d["log_scale"]["lam"][0][1].__setitem__(2, float("inf")),
        lambda d: d["log_scale"]["k"][1].pop(),  # a grid of another shape
        lambda d: d["log_scale"]["beta"][0][0].__setitem__(0, True),
        lambda d: d["log_scale"]["beta"][0][0].__setitem__(0, 800.0),  # e^800 overflows
        lambda d: d.update(extra=1),
        lambda d: d["domain_m"].update(lo=[0.3, 0.0], hi=[0.2, 0.2]),
    ],
)
def test_malformed_documents_are_refused(mutate):
    doc = sch.schedule_to_dict(_random_schedule(1))
    mutate(doc)
    with pytest.raises(InvalidInputError):
        snp.schedule_from_dict(doc)


# --------------------------------------------------------------------------- the β limit per target

_SMALL_LO, _SMALL_HI = sch.default_domain(CENTRE, 0.04)


@pytest.fixture(scope="module")
def beta_grid():
    """A 5 × 5 grid of the small domain in the certified region, the controller's model and the envelope's
    scale s* there for slopes β = (1, 1) (the limit of slopes c·(1, 1) is then s*/c: it scales exactly)."""
    from redpar import envelope as env

    pts = sch.region_grid(ROBOT, _SMALL_LO, _SMALL_HI, step=0.02)
    model = obj.controller_model(ROBOT)
    s1 = env.beta_scale(model, SMCGains(lam=(7.5, 9.0), k=(8.0, 6.5), beta=1.0), pts, sample_period=1e-3,
                        velocity_cutoff_hz=100.0)
    return pts, model, s1


def test_beta_limit_check_rejects_one_grid_point_above_the_limit(beta_grid):
    from redpar import envelope as env

    pts, model, s1 = beta_grid
    assert len(pts) == 25  # the whole small box lies in the certified region
    corner = np.asarray(_SMALL_LO)
    i_corner = int(np.argmin(np.linalg.norm(pts - corner, axis=1)))
    assert np.allclose(pts[i_corner], corner)
    c = 0.5 * float(np.min(s1))  # slopes c·(1, 1): every ratio c/s*(p) <= 0.5
    s = sch.GainSchedule.constant(SMCGains(lam=(7.5, 9.0), k=(8.0, 6.5), beta=c), _SMALL_LO, _SMALL_HI)
    ok = sch.beta_limit_check(s, model, pts, velocity_cutoff_hz=100.0)
    assert ok.ok and ok.margin == env.BETA_MARGIN == pytest.approx(0.1)
    np.testing.assert_allclose(ok.ratio[:, 0], c / s1, rtol=1e-6)  # the bisection's tolerance
    assert ok.worst_ratio == pytest.approx(0.5, rel=1e-6)
    # raise both slopes at the corner control point so that the corner's ratio is 0.95 > 1 − 0.1; one grid
    # step (u = 1/4) away the bump is at most (3/4)³·κ, so every other ratio stays below 0.9
    kappa = float(np.log(0.95 / ok.ratio[i_corner, 0]))
    bump = np.zeros((3, 2, 4, 4))
    bump[2, :, 0, 0] = kappa
    bad = sch.beta_limit_check(s.with_log_scale(bump), model, pts, velocity_cutoff_hz=100.0)
    assert not bad.ok
    assert bad.ratio[i_corner, 0] == pytest.approx(0.95, rel=1e-6)
    assert np.argwhere(bad.ratio[:, 0] > 0.9).ravel().tolist() == [i_corner]
    np.testing.assert_allclose(bad.worst, corner)
    np.testing.assert_allclose(bad.beta_max, bad.beta / bad.ratio, rtol=1e-12)


def test_beta_limit_check_input_errors(beta_grid):
    pts, model, _ = beta_grid
    s = sch.GainSchedule.constant(GAINS, _SMALL_LO, _SMALL_HI)
    with pytest.raises(InvalidInputError):
        sch.beta_limit_check(s, model, np.zeros((0, 2)), velocity_cutoff_hz=100.0)
    with pytest.raises(InvalidInputError):
        sch.beta_limit_check(s, model, pts, velocity_cutoff_hz=-1.0)
