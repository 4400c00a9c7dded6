"""Black-box baselines on the same objective and budget as the gradient tuner.

Every search runs over the gradient tuner's coordinates θ (the log gains of the problem's parameter space,
:func:`redpar.tuning.objective.pack` / :func:`~redpar.tuning.objective.unpack`, mapped into the compiled
full-space objective by :func:`~redpar.tuning.objective.embedding`), unbounded like the gradient tuner unless
``bounds`` are given, on the same compiled value function (:func:`redpar.tuning.tuner.make_objective`,
value only — no gradient), and records one history entry per evaluation in one format (``n``, ``loss``,
``best``, ``t_s`` wall time since the search started, compilation excluded, ``theta``).  A non-finite value
or a diverged training scenario is given the value ``1e6`` (counted in ``events``) so that the search moves
away from it.  ``budget`` bounds the evaluations exactly: the evaluation after the last allowed one ends the
search.

- :func:`nelder_mead`: scipy's Nelder–Mead simplex, one run.  The initial simplex is θ₀ + ``initial_step``·e_i
  (a step of e^0.3 ≈ 1.35× in each gain).
- :func:`nelder_mead_restarts`: Nelder–Mead restarted until the budget is spent: each time the simplex has
  converged (``xatol``/``fatol``) a fresh one of the initial size is built about the best point so far, with
  a random orientation (a seeded orthogonal matrix), so that a collapsed or badly aligned simplex does not
  end the search.  It uses the dimension-adapted coefficients of Gao and Han (2012) (the classic ones at two
  parameters), and converges at 1e-3 in θ and 1e-4 in the loss: with encoder quantisation the training loss
  is piecewise constant in the gains below about 1e-4, so a smaller simplex measures nothing and the
  evaluations are better spent on a restart.  (On 8 scenarios × 0.3 s, seeds 0 and 3, this came within 1 %
  of the best loss any method found where the classic coefficients with 1e-4/1e-6 stayed 2–4 % above it.)
- :func:`cma_es`: CMA-ES (the maintained ``cma`` package, Hansen's pycma) with IPOP restarts (Auger and
  Hansen, 2005): the first run starts at θ₀ with step σ₀; whenever a run stops by its own criteria the next
  doubles the population and starts from a point drawn uniformly in θ₀ ± 2σ₀, until the budget is spent.
- :func:`beta_grid`: the loss along a grid of one shared tanh slope β, the other parameters at
  the reference (the "choose β by sweeping" approach the paper's Section IV-C invites).

:func:`minimise_nelder_mead` and :func:`minimise_cma` run the two restarted searches on any value function
``value(θ) -> (loss, info)`` (``info["diverged"]`` counted as a failure), e.g. an analytic test function.
"""

from __future__ import annotations

import math
import time
from typing import Any, NamedTuple

import numpy as np
import scipy.optimize

from ..errors import InvalidInputError
from ..params import SMCGains
from . import objective as obj
from .tuner import TuningProblem, make_objective

__all__ = [
    "FAILED_VALUE",
    "BaselineResult",
    "BetaGridResult",
    "beta_grid",
    "cma_es",
    "minimise_cma",
    "minimise_nelder_mead",
    "nelder_mead",
    "nelder_mead_restarts",
]

#: The value a failed evaluation (non-finite, diverged) is given in the black-box searches.
FAILED_VALUE = 1.0e6


class BaselineResult(NamedTuple):
    """``theta``/``loss``: the best point found; ``history``: one dict per evaluation (``n``,
    ``loss``, ``best``, ``t_s``, ``theta``); ``events``: failed evaluations; ``compile_s``: the first
    evaluation's time (compilation); ``wall_s``: the whole run; ``runs``: for the restarted searches one
    dict per (re)start (``start_n`` its first evaluation, ``stop`` why it ended, and ``popsize`` for
    CMA-ES); ``method``: the search's name."""

    theta: np.ndarray
    loss: float
    history: list[dict]
    events: list[dict]
    n_evals: int
    compile_s: float
    wall_s: float
    runs: tuple = ()
    method: str = ""


class _BudgetSpent(Exception):
    """Raised by the counted objective when the budget is spent: it ends the search."""


def _counted(
    value: Any, t0: float, history: list[dict], events: list[dict], budget: int | None = None
) -> Any:
    best = [math.inf]

    def f(theta: np.ndarray) -> float:
        if budget is not None and len(history) >= budget:
            raise _BudgetSpent
        v, info = value(np.asarray(theta, dtype=np.float64))
        if not math.isfinite(v) or info["diverged"] > 0:
            events.append(
                {"n": len(history), "reason": "non-finite or diverged", "theta": list(map(float, theta))}
            )
            v = FAILED_VALUE
        best[0] = min(best[0], v)
        history.append(
            {
                "n": len(history) + 1,
                "loss": float(v),
                "best": best[0],
                "t_s": time.perf_counter() - t0,
                "theta": list(map(float, theta)),
            }
        )
        return float(v)

    return f


def _check_budget(budget: Any, lo: int = 2) -> None:
    if not (isinstance(budget, int) and not isinstance(budget, bool) and budget >= lo):
        raise InvalidInputError(f"budget must be an integer >= {lo}, got {budget!r}")


def _start(theta0: Any) -> np.ndarray:
    th = np.asarray(theta0, dtype=np.float64)
    if th.ndim != 1 or th.size == 0 or not np.all(np.isfinite(th)):
        raise InvalidInputError(f"theta0 must be a finite non-empty vector, got {np.asarray(theta0)!r:.200}")
    return th


def _bounds(bounds: Any, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    if bounds is None:
        return None
    lo, hi = (np.broadcast_to(np.asarray(b, dtype=np.float64), (n,)).copy() for b in bounds)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
        raise InvalidInputError(f"bounds must be finite with lo < hi, got {lo.tolist()}, {hi.tolist()}")
    return lo, hi


class _Search:
    """What every search keeps: the counted objective ``f`` (at most ``budget`` evaluations, when given), its
    history, the failed evaluations, the (re)starts and the clock started with it."""

    def __init__(self, value: Any, budget: int | None = None) -> None:
        self.history: list[dict] = []
        self.events: list[dict] = []
        self.runs: list[dict] = []
        self.t1 = time.perf_counter()
        self.f = _counted(value, self.t1, self.history, self.events, budget)

    def result(self, compile_s: float, method: str) -> BaselineResult:
        return _result(self.history, self.events, compile_s, self.t1, self.runs, method)


def _result(history: list[dict], events: list[dict], compile_s: float, t1: float, runs: list[dict],
            method: str) -> BaselineResult:
    best = int(np.argmin([h["loss"] for h in history]))
    return BaselineResult(
        theta=np.asarray(history[best]["theta"]),
        loss=float(history[best]["loss"]),
        history=history,
        events=events,
        n_evals=len(history),
        compile_s=compile_s,
        wall_s=compile_s + time.perf_counter() - t1,
        runs=tuple(runs),
        method=method,
    )


def _random_rotation(rng: np.random.Generator, n: int) -> np.ndarray:
    """A uniformly random orthogonal (n, n) matrix (QR of a Gaussian matrix, signs fixed)."""
    q, r = np.linalg.qr(rng.standard_normal((n, n)))
    return q * np.sign(np.diag(r))[None, :]


def minimise_nelder_mead(
    value: Any,
    theta0: Any,
    budget: int,
    *,
    initial_step: float = 0.3,
    xatol: float = 1e-3,
    fatol: float = 1e-4,
    adaptive: bool = True,
    bounds: Any = None,
    seed: int = 0,
    compile_s: float = 0.0,
) -> BaselineResult:
    """Nelder–Mead with restarts (module docstring) on ``value(θ) -> (loss, info)``, exactly ``budget``
    evaluations.  ``adaptive`` uses scipy's dimension-adapted coefficients; ``xatol``/``fatol`` are scipy's
    convergence tests (both must hold) that end a run; ``bounds`` (lo, hi) are scipy's (points clipped into
    the box)."""
    _check_budget(budget)
    x = _start(theta0)
    n = x.size
    box = _bounds(bounds, n)
    if not (math.isfinite(initial_step) and initial_step > 0):
        raise InvalidInputError(f"initial_step must be > 0, got {initial_step!r}")
    rng = np.random.default_rng(seed)
    rec = _Search(value, budget)
    history, runs, f = rec.history, rec.runs, rec.f
    basis = np.eye(n)
    while len(history) < budget:
        start = x if not history else np.asarray(min(history, key=lambda h: h["loss"])["theta"])
        simplex = np.vstack([start, start + initial_step * basis.T])
        if box is not None:
            simplex = np.clip(simplex, box[0], box[1])
        run = {"start_n": len(history) + 1, "stop": "budget"}
        runs.append(run)
        before = len(history)
        try:
            res = scipy.optimize.minimize(
                f, start, method="Nelder-Mead",
                bounds=None if box is None else list(zip(box[0], box[1], strict=True)),
                options={"maxfev": budget - len(history), "initial_simplex": simplex, "xatol": xatol,
                         "fatol": fatol, "adaptive": bool(adaptive)},
            )
            run["stop"] = "converged" if res.status == 0 else "budget"
        except _BudgetSpent:
            break
        if len(history) == before:  # scipy evaluated nothing (cannot happen with budget left): stop
            break
        basis = _random_rotation(rng, n)  # the next simplex: same size, random orientation
    return rec.result(compile_s, "nelder_mead_restarts")


def minimise_cma(
    value: Any,
    theta0: Any,
    budget: int,
    *,
    sigma0: float = 0.3,
    popsize: int | None = None,
    restarts: int = 9,
    bounds: Any = None,
    tolfun: float = 1e-6,
    tolx: float = 1e-4,
    seed: int = 0,
    compile_s: float = 0.0,
) -> BaselineResult:
    """CMA-ES with IPOP restarts (module docstring) on ``value(θ) -> (loss, info)``, at most ``budget``
    evaluations and ``restarts`` restarts after the first run.

    ``popsize`` λ₀ of the first run defaults to pycma's 4 + ⌊3 ln n⌋; run r has 2^r λ₀.  ``tolfun`` /
    ``tolx`` are pycma's stopping tolerances on the loss and on θ (the same scale as Nelder–Mead's
    ``fatol``/``xatol``).  ``bounds`` (lo, hi) use pycma's boundary handling.  Deterministic for ``seed``.
    """
    import cma

    _check_budget(budget)
    x0 = _start(theta0)
    n = x0.size
    box = _bounds(bounds, n)
    if not (math.isfinite(sigma0) and sigma0 > 0):
        raise InvalidInputError(f"sigma0 must be > 0, got {sigma0!r}")
    if not (isinstance(restarts, int) and restarts >= 0):
        raise InvalidInputError(f"restarts must be an integer >= 0, got {restarts!r}")
    lam0 = int(4 + math.floor(3 * math.log(n))) if popsize is None else int(popsize)
    if lam0 < 2:
        raise InvalidInputError(f"popsize must be >= 2, got {popsize!r}")
    rng = np.random.default_rng(seed)
    rec = _Search(value, budget)
    history, runs, f = rec.history, rec.runs, rec.f
    for r in range(restarts + 1):
        if len(history) >= budget:
            break
        start = x0 if r == 0 else x0 + rng.uniform(-2 * sigma0, 2 * sigma0, n)
        if box is not None:
            start = np.clip(start, box[0], box[1])
        opts = {"popsize": lam0 * 2**r, "seed": int(rng.integers(1, 2**31 - 1)), "verbose": -9,
                "verb_log": 0, "verb_disp": 0, "tolfun": tolfun, "tolx": tolx,
                "maxfevals": budget - len(history)}
        if box is not None:
            opts["bounds"] = [box[0].tolist(), box[1].tolist()]
        es = cma.CMAEvolutionStrategy(start.tolist(), sigma0, opts)
        run = {"start_n": len(history) + 1, "popsize": lam0 * 2**r, "stop": "budget"}
        runs.append(run)
        try:
            while not es.stop():
                xs = es.ask()
                es.tell(xs, [f(np.asarray(xi)) for xi in xs])
            run["stop"] = ",".join(sorted(es.stop()))
        except _BudgetSpent:
            break
    return rec.result(compile_s, "cma_es")


def _compiled_value(problem: TuningProblem, theta0: Any) -> tuple[Any, np.ndarray, float]:
    """The problem's compiled value function, θ₀ (default: the reference gains) and the compile time
    (one evaluation at θ₀, outside the counted ones)."""
    if theta0 is None:
        theta0 = obj.pack(problem.space, problem.reference, problem.reference_cutoff_hz)
    theta0 = np.asarray(theta0, dtype=np.float64)
    if theta0.shape != (problem.space.size,):
        raise InvalidInputError(f"theta0: expected shape ({problem.space.size},), got {theta0.shape}")
    value, _ = make_objective(problem)
    t0 = time.perf_counter()
    value(theta0)  # compile outside the counted evaluations
    return value, theta0, time.perf_counter() - t0


def nelder_mead_restarts(problem: TuningProblem, budget: int = 600, theta0: Any = None, **options: Any
                         ) -> BaselineResult:
    """:func:`minimise_nelder_mead` on the problem's training objective from the reference gains (or
    ``theta0``), exactly ``budget`` evaluations; ``options`` as there."""
    _check_budget(budget)
    value, theta0, compile_s = _compiled_value(problem, theta0)
    return minimise_nelder_mead(value, theta0, budget, compile_s=compile_s, **options)


def cma_es(problem: TuningProblem, budget: int = 600, theta0: Any = None, **options: Any) -> BaselineResult:
    """:func:`minimise_cma` (CMA-ES with IPOP restarts) on the problem's training objective from the
    reference gains (or ``theta0``), at most ``budget`` evaluations; ``options`` as there."""
    _check_budget(budget)
    value, theta0, compile_s = _compiled_value(problem, theta0)
    return minimise_cma(value, theta0, budget, compile_s=compile_s, **options)


def nelder_mead(
    problem: TuningProblem,
    budget: int = 200,
    theta0: Any = None,
    initial_step: float = 0.3,
    xatol: float = 1e-4,
    fatol: float = 1e-6,
) -> BaselineResult:
    """scipy Nelder–Mead on the training objective with at most ``budget`` evaluations."""
    if not (isinstance(budget, int) and budget >= 2):
        raise InvalidInputError(f"budget must be an integer >= 2, got {budget!r}")
    if theta0 is None:
        theta0 = obj.pack(problem.space, problem.reference, problem.reference_cutoff_hz)
    theta0 = np.asarray(theta0, dtype=np.float64)
    value, _ = make_objective(problem)
    t0 = time.perf_counter()
    value(theta0)  # compile outside the counted evaluations
    compile_s = time.perf_counter() - t0
    rec = _Search(value)
    f = rec.f
    simplex = np.vstack([theta0, theta0 + initial_step * np.eye(theta0.size)])
    scipy.optimize.minimize(
        f,
        theta0,
        method="Nelder-Mead",
        options={"maxfev": budget, "initial_simplex": simplex, "xatol": xatol, "fatol": fatol},
    )
    return rec.result(compile_s, "nelder_mead")


class BetaGridResult(NamedTuple):
    """``betas`` (n,) s/m and ``losses`` (n,) along the grid; the best β and its loss."""

    betas: np.ndarray
    losses: np.ndarray
    best_beta: float
    best_loss: float


def beta_grid(problem: TuningProblem, betas: Any = None) -> BetaGridResult:
    """The training loss along a grid of one shared β (Λ, K and f_c at the reference).

    ``betas`` default: 12 values geometrically from 5 to 80 s/m.
    """
    betas = np.geomspace(5.0, 80.0, 12) if betas is None else np.asarray(betas, dtype=np.float64).ravel()
    if betas.size == 0 or not np.all(np.isfinite(betas) & (betas > 0)):
        raise InvalidInputError(f"betas must be positive finite slopes, got {betas.tolist()}")
    value, _ = make_objective(problem)
    ref = problem.reference
    losses = []
    for b in betas:
        th = obj.pack(
            problem.space, SMCGains(lam=ref.lam, k=ref.k, beta=float(b)), problem.reference_cutoff_hz
        )
        v, info = value(th)
        losses.append(v if (math.isfinite(v) and info["diverged"] == 0) else FAILED_VALUE)
    losses_a = np.asarray(losses)
    i = int(np.argmin(losses_a))
    return BetaGridResult(
        betas=betas, losses=losses_a, best_beta=float(betas[i]), best_loss=float(losses_a[i])
    )
