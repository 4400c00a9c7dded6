"""Linear analysis of the sampled loops and the chattering limit β_max (docs/model.md §6)."""

from __future__ import annotations

import numpy as np
import pytest

from redpar import model_jax as mj
from redpar.errors import InvalidInputError
from redpar.params import PDGains, PlantParams, RobotParams, SMCGains
from redpar.verify import linear

P = RobotParams.paper()
G = SMCGains.paper()
TARGET = (0.3, 0.1)
T = 1e-3


def _m_min(p: RobotParams, q) -> float:
    return float(np.linalg.eigvalsh(np.asarray(mj.mass_matrix_task(p, np.asarray(q))))[0])


def test_beta_max_at_paper_target_matches_the_boundary_layer_estimate():
    """Inside the layer M̂ṡ = −Kβs; sampled with ZOH: s⁺ = (1 − a)s (no delay, a < 2) or
    s⁺ = s − a s⁻ (one sample of delay, z² − z + a = 0, a < 1), a = KβT/m̂ along M̂'s lightest
    direction.  The exact loop (with the Λ terms) lands within 2 % of these estimates."""
    m = _m_min(P, TARGET)
    est_delay, est_none = m / (8.0 * T), 2.0 * m / (8.0 * T)
    b1 = linear.beta_max(P, G, TARGET, delay_samples=1)
    b0 = linear.beta_max(P, G, TARGET)  # the default: no delay
    assert b1 == pytest.approx(est_delay, rel=0.02)
    assert b0 == pytest.approx(est_none, rel=0.02)
    assert 30.0 < b1 < 32.0 and 61.5 < b0 < 63.5  # 31.0 and 62.5 (module docstring)
    # the reported value is a stability boundary: spectral radius crosses 1 there
    for b, d in ((b1, 1), (b0, 0)):
        inside = linear.analyse_loop(P, G.replace(beta=b * (1 - 1e-4)), TARGET, delay_samples=d)
        outside = linear.analyse_loop(P, G.replace(beta=b * (1 + 1e-4)), TARGET, delay_samples=d)
        assert inside.stable and not outside.stable
        # near the boundary ρ changes by about twice the relative change of β (z = −1 + 2a·… for
        # the no-delay loop), so a 1e-4 step in β moves ρ by ~2e-4
        assert abs(inside.spectral_radius - 1.0) < 3e-4


def test_beta_max_scales_with_plant_inertia_and_gain():
    b = linear.beta_max(P, G, TARGET, delay_samples=1)
    heavy = PlantParams.default().robot(P)  # rotor inertia N²J_m at the joints
    bh = linear.beta_max(P, G, TARGET, plant=heavy, delay_samples=1)
    ratio = _m_min(heavy, TARGET) / _m_min(P, TARGET)
    assert bh > b
    assert bh / b == pytest.approx(ratio, rel=0.05)
    # β_max ∝ 1/K (a = KβT/m̂)
    assert linear.beta_max(P, G.replace(k=16.0), TARGET, delay_samples=1) == pytest.approx(b / 2, rel=0.02)


def test_linearisation_matches_closed_form():
    lm = linear.linearise_loop(P, G, np.array([TARGET, (0.2, 0.12)]))
    for i, q in enumerate((TARGET, (0.2, 0.12))):
        m = np.asarray(mj.mass_matrix_task(P, np.asarray(q)))
        a = np.zeros((4, 4))
        a[:2, 2:] = np.eye(2)
        np.testing.assert_allclose(lm.a[i], a, atol=1e-12)
        np.testing.assert_allclose(lm.b[i][2:], np.linalg.inv(m), rtol=1e-10)
        lam, k = 7.5, 8.0
        # F ≈ −M̂Λq̇ − Kβ(Λe + q̇): G0 = [0, −M̂Λ], G1 = −K[Λ I, I]
        np.testing.assert_allclose(lm.g0[i], np.hstack([np.zeros((2, 2)), -lam * m]), atol=1e-12)
        np.testing.assert_allclose(lm.g1[i], -k * np.hstack([lam * np.eye(2), np.eye(2)]), atol=1e-12)
    pd = linear.linearise_loop(P, PDGains.paper(), np.array([TARGET]))
    np.testing.assert_allclose(pd.g0[0], -np.hstack([110 * np.eye(2), 5 * np.eye(2)]), atol=1e-12)


def test_closed_form_linearisation_equals_autodiff_of_the_laws():
    """The closed form used by default equals jax.jacfwd of forward_dynamics, smc_force and
    pd_force, also with rotor inertia in the plant, viscous friction, and in-plane gravity."""
    pts = np.array([TARGET, (0.2, 0.12), (0.15, 0.2)])
    grav = P.replace(gravity=(0.0, -9.81), end_effector_mass=0.2)
    cases = [(P, None, 0.0), (P, PlantParams.default().robot(P), 0.01), (grav, grav, (0.01, 0.02, 0.03))]
    for p, plant, b in cases:
        for gains in (SMCGains(lam=(7.5, 5.0), k=(8.0, 3.0), beta=1.0), PDGains.paper()):
            c = linear.linearise_loop(p, gains, pts, plant=plant, viscous=b)
            a = linear.linearise_loop(p, gains, pts, plant=plant, viscous=b, method="autodiff")
            for fc, fa in zip(c, a, strict=True):
                np.testing.assert_allclose(fc, fa, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(fa).max()))


def test_python_control_poles_match_the_state_matrix():
    lm1 = linear.linearise_loop(P, G, np.array([TARGET]))
    lm = linear.LoopMatrices(*(np.asarray(f)[0] for f in lm1))
    import control

    ad, bd = linear._discretise(lm.a, lm.b, T)
    for d, fc in ((0, None), (1, None), (2, None), (0, 100.0), (1, 30.0)):
        closed, _ = linear.discrete_loop(lm, 20.0, T, d, velocity_cutoff_hz=fc)
        poles = np.sort_complex(np.asarray(control.poles(closed)))
        est = None if fc is None else (linear.filter_coefficient(fc, T), T)
        mine = np.sort_complex(np.linalg.eigvals(linear.closed_loop_matrix(ad, bd, lm.g0 + 20.0 * lm.g1, d,
            est)))
        np.testing.assert_allclose(poles, mine, atol=1e-9)


def test_pd_loop_at_paper_gains_is_stable_with_margins():
    a = linear.analyse_loop(P, PDGains.paper(), (0.3, 0.15))
    assert a.stable and a.spectral_radius < 0.999
    assert np.all(a.gain_margin > 10.0)  # K_p T²/m̂ ≪ 1: a wide gain margin
    assert np.all((a.phase_margin > 20.0) & (a.phase_margin < 90.0))
    assert np.all(a.damping > 0)


def test_smc_inside_limit_has_positive_margins():
    a = linear.analyse_loop(P, G.replace(beta=20.0), TARGET, delay_samples=1)
    assert a.stable
    assert np.all(a.gain_margin > 1.0) and np.all(a.phase_margin > 0.0)
    # SMCGains' default β = 40 is beyond the one-sample-delay limit (31) but inside the no-delay one (62.5)
    assert not linear.analyse_loop(P, G.replace(beta=40.0), TARGET, delay_samples=1).stable
    assert linear.analyse_loop(P, G.replace(beta=40.0), TARGET).stable


def test_beta_max_map_agrees_with_pointwise():
    pts = np.array([TARGET, (0.205, 0.118), (0.15, 0.1)])
    bm = linear.beta_max_map(P, G, pts, delay_samples=1)
    for q, b in zip(pts, bm, strict=True):
        assert b == pytest.approx(linear.beta_max(P, G, q, delay_samples=1), rel=1e-6)
        assert b == pytest.approx(_m_min(P, q) / (8.0 * T), rel=0.03)


def test_bad_inputs_raise_typed_errors():
    with pytest.raises(InvalidInputError):
        linear.beta_max(P, G, (0.9, 0.9))  # unreachable
    with pytest.raises(InvalidInputError):
        linear.beta_max(P, PDGains.paper(), TARGET)  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError):
        linear.beta_max(P, G, TARGET, delay_samples=-1)
    with pytest.raises(InvalidInputError):
        linear.beta_max(P, G, TARGET, sample_period=0.0)
    with pytest.raises(InvalidInputError):
        linear.beta_max(P, G, (0.3, np.nan))
    with pytest.raises(InvalidInputError):
        linear.beta_max(P, G, TARGET, viscous=-1.0)
    with pytest.raises(InvalidInputError):
        linear.linearise_loop(P, G, np.array([TARGET]), method="guess")


def _estimator_loop_by_hand(beta, m_c, ad, bd, lam, k, a_f, dt):
    """An independent writing of the sampled boundary-layer SMC loop on the filtered difference (no delay):
    state (e, q̇, q̂_{k−1}, v̂_{k−1}); v̂_k = a v̂_{k−1} + (1 − a)(e_k − e_{k−1})/dt; F_k = −M̂_cΛv̂_k −
    Kβ(Λe_k + v̂_k) (the law (26) linearised at rest without gravity)."""
    i2, z2 = np.eye(2), np.zeros((2, 2))
    lam_m, kb = np.diag(lam), np.diag(k * beta)
    vx = np.hstack([(1 - a_f) / dt * i2, z2])  # v̂_k's dependence on x_k
    vqp, vv = -(1 - a_f) / dt * i2, a_f * i2  # … on q_{k−1} and v̂_{k−1}
    g = -(m_c @ lam_m + kb)
    fx = g @ vx + np.hstack([-kb @ lam_m, z2])
    xn = np.hstack([ad + bd @ fx, bd @ (g @ vqp), bd @ (g @ vv)])
    return np.vstack([xn, np.hstack([i2, z2, z2, z2]), np.hstack([vx, vqp, vv])])


def test_estimator_loop_equals_an_independent_writing():
    """The law on the filtered difference (``velocity_cutoff_hz``): the closed-loop matrix equals the loop
    written out by hand state by state, so its spectrum does too; the estimator's lag lowers β_max below
    the true-velocity limit."""
    heavy = PlantParams.default().robot(P)
    lm1 = linear.linearise_loop(heavy, G, np.array([TARGET]), plant=heavy)
    lm = linear.LoopMatrices(*(np.asarray(f)[0] for f in lm1))
    ad, bd = linear._discretise(lm.a, lm.b, T)
    m_c = np.asarray(mj.mass_matrix_task(heavy, np.asarray(TARGET)))
    a_f = linear.filter_coefficient(100.0, T)
    for beta in (10.0, 60.0, 90.0):
        mine = linear.closed_loop_matrix(ad, bd, lm.g0 + beta * lm.g1, 0, (a_f, T))
        ref = _estimator_loop_by_hand(beta, m_c, ad, bd, np.full(2, 7.5), np.full(2, 8.0), a_f, T)
        np.testing.assert_allclose(mine, ref, rtol=1e-12, atol=1e-9)
    with_est = linear.beta_max(heavy, G, TARGET, plant=heavy, velocity_cutoff_hz=100.0)
    true_vel = linear.beta_max(heavy, G, TARGET, plant=heavy)
    assert with_est < true_vel  # the filter's lag costs stability margin: 77.4 vs 79.3 s/m
    assert with_est == pytest.approx(77.35, rel=2e-3) and true_vel == pytest.approx(79.28, rel=2e-3)


def test_closed_form_discretisation_of_the_frictionless_plant_is_the_matrix_exponential():
    """Without friction and gravity the ZOH discretisation is the block series to T² (a nilpotent block
    matrix); it equals scipy's expm to rounding."""
    import scipy.linalg

    heavy = PlantParams.default().robot(P)
    lm = linear.linearise_loop(heavy, G, np.array([TARGET, (0.2, 0.12)]), plant=heavy)
    ad, bd = linear._discretise(np.asarray(lm.a), np.asarray(lm.b), T)
    for i in range(2):
        blk = np.zeros((6, 6))
        blk[:4, :4], blk[:4, 4:] = lm.a[i], lm.b[i]
        e = scipy.linalg.expm(blk * T)
        np.testing.assert_allclose(ad[i], e[:4, :4], rtol=0, atol=1e-15)
        np.testing.assert_allclose(bd[i], e[:4, 4:], rtol=1e-12, atol=0)
    # with viscous friction the general path runs (and differs)
    lv = linear.linearise_loop(heavy, G, np.array([TARGET]), plant=heavy, viscous=0.05)
    adv, _ = linear._discretise(np.asarray(lv.a), np.asarray(lv.b), T)
    assert not np.allclose(adv[0], ad[0], rtol=0, atol=1e-12)
