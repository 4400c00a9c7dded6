"""The black-box baselines: restarted Nelder–Mead and CMA-ES (IPOP) on analytic functions with a known
optimum, their budget and history, failed evaluations, and one run on a small tuning problem."""

from __future__ import annotations

import math

import numpy as np
import pytest

from redpar.errors import InvalidInputError
from redpar.tuning import baselines as bl

N = 5
_Q = np.linalg.qr(np.random.default_rng(0).standard_normal((N, N)))[0]
#: an ill-conditioned (condition number 100) rotated quadratic plus a quartic, minimum 1 at X_STAR
_A = _Q @ np.diag(np.geomspace(1.0, 100.0, N)) @ _Q.T
X_STAR = np.array([0.3, -0.5, 1.2, 0.0, 2.0])


def quartic_bowl(theta: np.ndarray) -> tuple[float, dict]:
    d = theta - X_STAR
    return float(1.0 + d @ _A @ d + np.sum(d**4)), {"diverged": 0}


def rosenbrock(theta: np.ndarray) -> tuple[float, dict]:
    x = np.asarray(theta)
    return float(np.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2)), {"diverged": 0}


SEARCHES = {"cma": bl.minimise_cma, "nm": bl.minimise_nelder_mead}
#: tolerances for the analytic functions: Nelder–Mead's defaults (1e-3 in θ, 1e-4 in the loss) suit the
#: quantised training loss, not an exact optimum; CMA-ES's defaults are 1e-4 in θ, 1e-6 in the loss
TIGHT = {"cma": {}, "nm": {"xatol": 1e-5, "fatol": 1e-9}}


def _check_history(res: bl.BaselineResult, budget: int) -> None:
    h = res.history
    assert res.n_evals == len(h) <= budget
    assert [e["n"] for e in h] == list(range(1, len(h) + 1))
    running = np.minimum.accumulate([e["loss"] for e in h])
    np.testing.assert_array_equal([e["best"] for e in h], running)  # best so far, never rising
    assert all(b >= a for a, b in zip([e["t_s"] for e in h], [e["t_s"] for e in h][1:], strict=False))
    # the reported best point is the evaluated point with the reported loss
    assert res.loss == running[-1]
    i = int(np.argmin([e["loss"] for e in h]))
    np.testing.assert_array_equal(res.theta, np.asarray(h[i]["theta"]))


@pytest.mark.parametrize("name", sorted(SEARCHES))
def test_reaches_the_optimum_of_a_smooth_bowl(name):
    res = SEARCHES[name](quartic_bowl, np.zeros(N), 3000, seed=1, **TIGHT[name])
    _check_history(res, 3000)
    # the stopping tolerance on θ is at most 1e-4; f − 1 = dᵀAd + Σd⁴ lies between ‖d‖² and ~100‖d‖²,
    # so a point 1e-4 from the optimum has f − 1 <= 1e-6
    assert res.loss - 1.0 < 1e-6
    assert np.linalg.norm(res.theta - X_STAR) < 1e-3


@pytest.mark.parametrize("name", sorted(SEARCHES))
def test_reaches_the_rosenbrock_minimum(name):
    res = SEARCHES[name](rosenbrock, np.full(4, -1.0), 6000, seed=0, **TIGHT[name])
    _check_history(res, 6000)
    # the minimum is 0 at (1, 1, 1, 1); the valley is flat, so θ is looser than f
    assert res.loss < 1e-6
    np.testing.assert_allclose(res.theta, 1.0, atol=1e-2)


@pytest.mark.parametrize("name", sorted(SEARCHES))
@pytest.mark.parametrize("budget", [2, 13, 37])
def test_budget_is_exact_and_restarts_happen(name, budget):
    res = SEARCHES[name](quartic_bowl, np.zeros(N), budget, seed=0)
    # both searches run to the budget: the evaluation after the last allowed one ends them
    assert res.n_evals == budget
    _check_history(res, budget)


def test_restarts_spend_the_budget_after_convergence():
    # loose tolerances make each run stop early: the rest of the budget goes to restarts
    nm = bl.minimise_nelder_mead(quartic_bowl, np.zeros(N), 800, xatol=1e-2, fatol=1e-2)
    assert len(nm.runs) >= 2 and nm.runs[0]["stop"] == "converged" and nm.n_evals == 800
    starts = [r["start_n"] for r in nm.runs]
    assert starts[0] == 1 and starts == sorted(set(starts))
    es = bl.minimise_cma(quartic_bowl, np.zeros(N), 4000, tolfun=1e-3, tolx=1e-2, restarts=3)
    pops = [r["popsize"] for r in es.runs]
    assert len(pops) == 4 and pops == [pops[0] * 2**i for i in range(4)]  # IPOP: the population doubles
    assert pops[0] == 4 + math.floor(3 * math.log(N))
    assert es.n_evals <= 4000 and all(r["stop"] != "budget" for r in es.runs)


@pytest.mark.parametrize("name", sorted(SEARCHES))
def test_deterministic_for_a_seed(name):
    # loose tolerances: Nelder–Mead restarts (with a random simplex) within the budget too
    opts = {"xatol": 1e-2, "fatol": 1e-2} if name == "nm" else {"tolfun": 1e-2, "tolx": 1e-2}
    a, b, c = (SEARCHES[name](quartic_bowl, np.zeros(N), 300, seed=s, **opts) for s in (4, 4, 5))
    assert len(a.runs) >= (2 if name == "nm" else 1)
    assert [e["theta"] for e in a.history] == [e["theta"] for e in b.history]
    assert [e["theta"] for e in a.history] != [e["theta"] for e in c.history]


@pytest.mark.parametrize("name", sorted(SEARCHES))
def test_failed_evaluations_are_recorded_and_avoided(name):
    def guarded(theta):
        if theta[0] > 0.1:  # the optimum (x₀ = 0.3) lies in the failing half-space
            return math.nan, {"diverged": 0}
        v, _ = quartic_bowl(theta)
        return v, {"diverged": int(theta[1] < -0.45)}  # and "diverges" below x₁ = −0.45

    res = SEARCHES[name](guarded, np.zeros(N), 600, seed=2)
    failed = [e for e in res.history if e["loss"] == bl.FAILED_VALUE]
    assert failed and len(res.events) == len(failed)
    assert res.theta[0] <= 0.1 and res.theta[1] >= -0.45 and res.loss < bl.FAILED_VALUE


@pytest.mark.parametrize("name", sorted(SEARCHES))
def test_bounds_are_respected(name):
    lo, hi = np.full(N, -0.2), np.full(N, 0.5)
    res = SEARCHES[name](quartic_bowl, np.zeros(N), 400, bounds=(lo, hi), seed=3)
    th = np.array([e["theta"] for e in res.history])
    assert np.all(th >= lo - 1e-12) and np.all(th <= hi + 1e-12)
    # the box cuts off the optimum (x₂* = 1.2, x₄* = 2): compare with the constrained minimum (L-BFGS-B with
    # the exact gradient); 400 evaluations get within 1 % of its excess over the unconstrained minimum
    import scipy.optimize

    ref = scipy.optimize.minimize(lambda x: quartic_bowl(x)[0], np.zeros(N), method="L-BFGS-B",
                                  bounds=list(zip(lo, hi, strict=True)),
                                  options={"ftol": 1e-15, "gtol": 1e-12})
    assert res.loss == pytest.approx(ref.fun, rel=1e-2 * (ref.fun - 1.0) / ref.fun)


@pytest.mark.parametrize(
    ("kwargs", "fn"),
    [
        ({"budget": 1}, "nm"),
        ({"budget": 2.5}, "cma"),
        ({"theta0": [np.nan, 0.0]}, "cma"),
        ({"theta0": []}, "nm"),
        ({"sigma0": 0.0}, "cma"),
        ({"initial_step": -1.0}, "nm"),
        ({"restarts": -1}, "cma"),
        ({"bounds": ([0.0, 0.0], [0.0, 1.0])}, "nm"),
    ],
)
def test_invalid_arguments(kwargs, fn):
    args = {"value": quartic_bowl, "theta0": np.zeros(2), "budget": 10, **kwargs}
    with pytest.raises(InvalidInputError):
        SEARCHES[fn](**args)


# --------------------------------------------------------------------------- on a tuning problem


@pytest.fixture(scope="module")
def problem():
    import dataclasses

    from redpar.tuning import ScenarioSpec, make_problem
    from redpar.tuning import tuner as tune_mod

    cfg = dataclasses.replace(tune_mod.DEFAULT_TRAIN_CONFIG, duration=0.05)
    return make_problem(ScenarioSpec(n_train=2, n_heldout=1, seed=0), space="shared", train_config=cfg)


def test_on_a_tuning_problem_the_same_objective_and_budget(problem):
    from redpar.tuning import make_objective, pack

    es = bl.cma_es(problem, budget=11, seed=0)
    nm = bl.nelder_mead_restarts(problem, budget=9)
    value, _ = make_objective(problem)
    theta0 = np.asarray(pack(problem.space, problem.reference, problem.reference_cutoff_hz))
    for res, budget in ((es, 11), (nm, 9)):
        assert res.n_evals == budget and len(res.history[0]["theta"]) == problem.space.size
        # the recorded losses are the compiled training objective's values at the recorded points
        for e in res.history[:3]:
            assert e["loss"] == pytest.approx(value(np.asarray(e["theta"]))[0], rel=1e-12)
    # Nelder–Mead starts at the reference gains, CMA-ES samples around them
    np.testing.assert_array_equal(nm.history[0]["theta"], theta0)
    assert es.compile_s >= 0 and nm.method == "nelder_mead_restarts" and es.method == "cma_es"
