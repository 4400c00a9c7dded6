"""Black-box baselines on the same objective and budget as the gradient tuner.

- :func:`nelder_mead`: scipy's Nelder–Mead simplex on θ (the same log-gain coordinates and the
  same training objective, value only — no gradient).  CMA-ES would need the ``cma`` package,
  which is not a dependency; Nelder–Mead is scipy's and is the classic derivative-free tuner.
  The initial simplex is θ₀ + ``initial_step``·e_i (a step of e^0.3 ≈ 1.35× in each gain).
  A non-finite value or a diverged training scenario is given the value ``1e6`` (counted in
  ``events``) so that the simplex moves away from it.
- :func:`beta_grid`: the loss along a grid of one shared tanh slope β, the other parameters at
  the reference (the "choose β by sweeping" approach the paper's Section IV-C invites).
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

__all__ = ["BaselineResult", "BetaGridResult", "beta_grid", "nelder_mead"]

#: The value a failed evaluation (non-finite, diverged) is given in the black-box searches.
FAILED_VALUE = 1.0e6


class BaselineResult(NamedTuple):
    """``theta``/``loss``: the best point found; ``history``: one dict per evaluation (``n``,
    ``loss``, ``best``, ``t_s``); ``events``: failed evaluations; ``compile_s``: the first
    evaluation's time (compilation); ``wall_s``: the whole run."""

    theta: np.ndarray
    loss: float
    history: list[dict]
    events: list[dict]
    n_evals: int
    compile_s: float
    wall_s: float


def _counted(value: Any, t0: float, history: list[dict], events: list[dict]) -> Any:
    best = [math.inf]

    def f(theta: np.ndarray) -> float:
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
    history: list[dict] = []
    events: list[dict] = []
    t1 = time.perf_counter()
    f = _counted(value, t1, history, events)
    simplex = np.vstack([theta0, theta0 + initial_step * np.eye(theta0.size)])
    scipy.optimize.minimize(
        f,
        theta0,
        method="Nelder-Mead",
        options={"maxfev": budget, "initial_simplex": simplex, "xatol": xatol, "fatol": fatol},
    )
    best = int(np.argmin([h["loss"] for h in history]))
    return BaselineResult(
        theta=np.asarray(history[best]["theta"]),
        loss=float(history[best]["loss"]),
        history=history,
        events=events,
        n_evals=len(history),
        compile_s=compile_s,
        wall_s=compile_s + time.perf_counter() - t1,
    )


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
