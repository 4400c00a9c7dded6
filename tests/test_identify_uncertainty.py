"""The identification's σ is true: closed-form least-squares cases (independent and AR(1) noise), and the
Monte-Carlo spread of the estimates over encoder-noise seeds (redpar.identify.montecarlo)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from redpar.identify import data as dat
from redpar.identify import estimate as est
from redpar.identify import montecarlo as mc
from redpar.identify import regressor as reg
from redpar.identify.excitation import Excitation
from redpar.identify.pipeline import Prior, identify
from redpar.identify.report import report_dict
from redpar.params import DriveParams, FrictionParams, RobotParams

ROBOT = RobotParams.paper()
CENTRE = tuple(np.asarray(ROBOT.base_positions).mean(axis=0).tolist())
PRIOR = Prior(ROBOT, DriveParams(), FrictionParams())
TRUTH = Prior(ROBOT.replace(end_effector_mass=0.2), DriveParams(rotor_inertia=1.3e-6),
              FrictionParams(viscous=(0.006, 0.012, 0.009), coulomb=(0.03, 0.05, 0.08)))
FREE = est.DEFAULT_FREE
IDX = [reg.param_index(n) for n in FREE]


def _linear_case(n: int, seed: int, noise: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A regressor (n, 2, 28) whose free columns vary slowly (as a motion's do: sums of 0.1–1 Hz sines at
    1 kHz, plus a random offset per column) and F = Yπ + noise (n, 2)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    y = np.zeros((n, 2, reg.N_PARAMS))
    for j in IDX:
        for a in range(2):
            f = rng.uniform(0.1, 1.0, 3)
            y[:, a, j] = rng.normal() + np.sin(2 * np.pi * f[:, None] * t + rng.uniform(0, 6, (3, 1))).sum(0)
    pi = np.zeros(reg.N_PARAMS)
    pi[IDX] = 1.0 + 0.1 * np.arange(len(IDX))
    return y, np.einsum("nij,j->ni", y, pi) + noise, pi


def _exact_cov(y: np.ndarray, autocov: np.ndarray) -> np.ndarray:
    """(AᵀA)⁻¹ AᵀΣA (AᵀA)⁻¹ for the free columns, Σ stationary per axis with autocovariance ``autocov``
    (lags 0..K), the two axes independent."""
    a = y[:, :, IDX]
    bread = np.linalg.inv(np.einsum("nap,naq->pq", a, a))
    meat = autocov[0] * np.einsum("nap,naq->pq", a, a)
    for k in range(1, len(autocov)):
        c = np.einsum("nap,naq->pq", a[k:], a[:-k])
        meat += autocov[k] * (c + c.T)
    return bread @ meat @ bread


def test_independent_noise_sigma_is_the_closed_form():
    """OLS with known noise: Cov = s²(AᵀA)⁻¹ exactly; both estimates' σ agree with it to the precision of
    s² from 2·20000 residuals (0.5 %; 3 % allowed for the per-axis weights, each an RMS of 20000)."""
    n, sd = 20000, 0.01
    noise = sd * np.random.default_rng(1).standard_normal((n, 2))
    y, f, pi = _linear_case(n, 0, noise)
    exact = np.sqrt(np.diag(_exact_cov(y, np.array([sd**2]))))
    ls = est.least_squares(y, f, pi, FREE)
    np.testing.assert_allclose(ls.sigma, exact, rtol=0.03)
    np.testing.assert_allclose(ls.sigma_iid, ls.sigma, rtol=1e-12)  # no index: the same formula
    con = est.constrained(y, f, pi, FREE, weights=ls.weights)  # no constraint active: the same problem
    np.testing.assert_allclose(con.sigma, exact, rtol=0.03)
    # the sandwich needs no independence, and on independent noise it agrees with the closed form within
    # its own noise: Var(Ŝ)/S² ≈ (4/3)L/n = 0.017 for L = 250, so σ within ≈ 7 % (3 SD: 20 %)
    lags = est.hac_lags(dat.DEFAULT_CUTOFF_HZ)
    hac = est.least_squares(y, f, pi, FREE, index=np.arange(n), lags=lags)
    np.testing.assert_allclose(hac.sigma, exact, rtol=0.2)
    np.testing.assert_allclose(np.sqrt(np.diag(hac.cov)), hac.sigma, rtol=1e-12)
    assert hac.hac_lags == lags == 250 and "Newey-West" in hac.sigma_method


def test_sandwich_sigma_is_the_closed_form_for_ar1_noise_and_the_independent_one_is_not():
    """AR(1) noise e_t = ρe_{t−1} + ε_t (ρ = 0.95, correlation time 20 samples) on slowly varying regressors:
    the exact covariance is the sandwich with γ_k = s_ε²ρ^k/(1 − ρ²).  The independent-rows σ is too small
    by ≈ √((1 + ρ)/(1 − ρ)) = 6.2; the Newey–West σ matches the exact one."""
    n, rho, s_eps = 20000, 0.95, 1e-3
    rng = np.random.default_rng(2)
    eps = s_eps * rng.standard_normal((n + 500, 2))
    e = np.zeros_like(eps)
    for t in range(1, len(e)):
        e[t] = rho * e[t - 1] + eps[t]
    y, f, pi = _linear_case(n, 3, e[500:])  # 500 samples of burn-in: stationary
    gamma = s_eps**2 * rho ** np.arange(400) / (1 - rho**2)  # ρ^400 ≈ 1e-9
    exact = np.sqrt(np.diag(_exact_cov(y, gamma)))
    iid = est.least_squares(y, f, pi, FREE)
    hac = est.least_squares(y, f, pi, FREE, index=np.arange(n), lags=250)
    ratio = exact / iid.sigma
    assert np.all((ratio > 4.5) & (ratio < 7.5))
    np.testing.assert_allclose(hac.sigma, exact, rtol=0.2)  # the estimator's own noise, as above


def test_index_must_be_increasing_integers():
    y, f, pi = _linear_case(100, 0, np.zeros((100, 2)))
    with pytest.raises(dat.IdentificationError, match="index"):
        est.least_squares(y, f, pi, FREE, index=np.arange(100)[::-1], lags=5)
    with pytest.raises(dat.IdentificationError, match="index"):
        est.least_squares(y, f, pi, FREE, index=np.arange(99), lags=5)


def test_bartlett_meat_is_the_weighted_sum_of_lagged_products():
    """The overlapping-window form equals Σ_l (1 − |l|/(L+1)) Σ_t g_t g_{t+l}ᵀ computed directly, gaps
    (absent times) included."""
    rng = np.random.default_rng(4)
    idx = np.sort(rng.choice(300, 200, replace=False))
    g = rng.standard_normal((200, 3))
    lags = 7
    direct = np.zeros((3, 3))
    for i in range(200):
        for j in range(200):
            d = abs(int(idx[i]) - int(idx[j]))
            if d <= lags:
                direct += (1 - d / (lags + 1)) * np.outer(g[i], g[j])
    np.testing.assert_allclose(est._bartlett_meat(g, idx, lags), direct, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------- Monte Carlo

#: 30 seeds: the whitened spread statistic has (30 − 1)·10 degrees of freedom, a standard error of
#: 1/√(2·290) = 4 %; each parameter's spread one of 1/√(2·29) = 13 %.  About 25 s on the loaded 2-core
#: development machine (0.8 s per replica).
SEEDS = range(30)


def _excitation() -> Excitation:
    """A 5 s, 0.4 Hz, 5-harmonic excitation about the centroid (random coefficients of a fixed seed, rest at
    both ends: Σ h a_h = 0, Σ h² b_h = 0), 6 cm at most from the centre."""
    h = np.arange(1, 6, dtype=float)
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((2, 5)), rng.standard_normal((2, 5))
    a[:, 0] = -(a[:, 1:] @ h[1:])
    b[:, 0] = -(b[:, 1:] @ h[1:] ** 2)
    exc = Excitation(CENTRE, 0.4, 5.0, a, b, {}, 0)
    q, _, _ = exc.sample(np.linspace(0, 5, 5001))
    scale = 0.06 / np.max(np.linalg.norm(q - np.asarray(CENTRE), axis=1))
    return Excitation(CENTRE, 0.4, 5.0, a * scale, b * scale, {}, 0)


@pytest.fixture(scope="module")
def replicas():
    # slow joints below 0.02 rad/s are dropped (the default 0.05 drops most of this short, slow motion;
    # the synthetic plant has no stiction)
    return mc.monte_carlo(_excitation(), TRUTH, PRIOR, SEEDS, min_joint_speed=0.02)  # 0.3 mm path deviation


def test_monte_carlo_spread_matches_the_reported_sigma(replicas):
    """The spread of the estimates over the noise seeds is what σ says: whitened by the mean reported
    covariance, √(mean z²) = 0.85 measured (1 for an exact σ, standard error 0.04: the sandwich is a little
    conservative, as on the 20 s acceptance excitation, out/bench_identify_sigma.json); allowed 0.7–1.25,
    3.5 standard errors below the measured value and 10 above an exact σ.  Per parameter 0.76–1.31.  The
    independent-rows σ is 2.5–4.4× too small."""
    vals = replicas["values"]
    dev = vals - vals.mean(axis=0)
    chol = np.linalg.cholesky(replicas["cov"].mean(axis=0))
    z = np.linalg.solve(chol, dev.T)
    white = np.sqrt(np.sum(z**2) / ((len(SEEDS) - 1) * len(FREE)))
    spread = vals.std(axis=0, ddof=1)
    per = spread / replicas["sigma"].mean(axis=0)
    iid = spread / replicas["sigma_iid"].mean(axis=0)
    print(f"whitened {white:.3f}; spread/σ {np.round(per, 2)}; spread/σ_iid {np.round(iid, 2)}")
    assert 0.7 < white < 1.25
    assert np.all((per > 0.6) & (per < 1.6)), per  # 13 % standard error each
    assert np.all(iid > 2.0), iid
    # unbiased within the spread (errors-in-variables bias of the filtered q̈ is far smaller)
    bias = np.abs(vals.mean(axis=0) - replicas["truth"])
    assert np.all(bias < 3 * spread / np.sqrt(len(SEEDS)) + 0.5 * spread)


def test_monte_carlo_replicas_differ_only_by_the_encoder_noise():
    clean = mc.clean_run(_excitation(), TRUTH.robot, TRUTH.pi)
    step = mc.encoder_step(TRUTH.drive)
    assert step == pytest.approx(2 * np.pi / (500 * 50))
    r0, r1 = mc.synthetic_record(clean, step, 0), mc.synthetic_record(clean, step, 1)
    np.testing.assert_array_equal(r0.tau, r1.tau)
    for r in (r0, r1):
        err = r.theta - clean.theta
        assert np.abs(err).max() <= 0.5 * step * (1 + 1e-9)
        # uniform quantisation noise: variance Δ²/12
        assert np.var(err) == pytest.approx(step**2 / 12, rel=0.1)
    assert not np.array_equal(r0.theta, r1.theta)


def test_clean_run_torques_are_the_inverse_dynamics_of_its_deviated_path():
    """The replicas' torques are the plant's along the path they follow (deviation and its fade in/out
    included): the end point from the joint angles (forward kinematics), differentiated numerically, gives
    back Jᵀτ = Y(q, q̇, q̈)π to the finite differences' error."""
    import jax
    import jax.numpy as jnp

    from redpar import model_jax as mj

    fk = jax.vmap(lambda x: mj.forward_kinematics(ROBOT, x))
    clean = mc.clean_run(_excitation(), TRUTH.robot, TRUTH.pi, deviation_m=3e-4, seed=3)
    plain = mc.clean_run(_excitation(), TRUTH.robot, TRUTH.pi)
    q = np.asarray(fk(jnp.asarray(clean.theta)))
    dev = np.linalg.norm(q - np.asarray(fk(jnp.asarray(plain.theta))), axis=1)
    assert 1e-4 < np.sqrt(np.mean(dev**2)) < 1e-3 and dev[0] < 1e-12 and dev[-1] < 1e-12  # ends: at rest
    h = clean.t[1] - clean.t[0]
    qd = np.gradient(q, h, axis=0)
    qdd = np.gradient(qd, h, axis=0)
    sl = slice(5, -5)  # one-sided differences at the ends
    force = np.einsum("nij,j->ni", np.asarray(reg.regressor_batch(ROBOT, q[sl], qd[sl], qdd[sl])), TRUTH.pi)
    jac = np.asarray(jax.vmap(lambda x: mj.jacobian_active(ROBOT, x))(jnp.asarray(q[sl])))
    jt_tau = np.einsum("nij,ni->nj", jac, clean.tau[sl])
    # central differences of a 1 kHz path: error of order h² times the fourth derivative, ~1e-6 of the
    # forces; the Coulomb sign flips where a joint reverses, so those samples are left out
    omega = np.einsum("nij,nj->ni", jac, qd[sl])
    away = np.all(np.abs(omega) > 1e-2, axis=1)
    assert away.mean() > 0.8
    np.testing.assert_allclose(jt_tau[away], force[away], rtol=0, atol=1e-4 * np.abs(force).max())


def test_identify_reports_the_sandwich_sigma_and_the_independent_one(tmp_path):
    """``identify.json`` and ``report.md``: σ is the Newey–West σ of the chosen estimate (recomputed here
    from the same rows), with the independent-rows σ beside it."""
    clean = mc.clean_run(_excitation(), TRUTH.robot, TRUTH.pi)
    rec = mc.synthetic_record(clean, mc.encoder_step(TRUTH.drive), 7)
    res = identify([rec], PRIOR, min_joint_speed=0.02)
    s = res.samples
    lags = est.hac_lags(s.cutoff_hz)
    y, f = est.stack(s, ROBOT)
    index = est.sample_index(s, lags=lags)
    again = est.constrained(y, f, PRIOR.pi, FREE, weights=res.wls.weights, index=index, lags=lags)
    np.testing.assert_allclose(res.chosen.sigma, again.sigma, rtol=1e-6)
    assert res.chosen.hac_lags == lags and np.all(res.chosen.sigma > 2 * res.chosen.sigma_iid)
    doc = json.loads(json.dumps(report_dict(res, TRUTH), default=float))
    for k, row in enumerate(doc["estimates"]):
        assert row["sigma"] == pytest.approx(float(res.chosen.sigma[k]))
        assert row["sigma_iid"] == pytest.approx(float(res.chosen.sigma_iid[k]))
    assert doc["sigma_method"].startswith("Newey-West") and f"{lags} lags" in doc["sigma_method"]
