"""Estimation: weighted least squares, and the physically consistent estimate (cvxpy).

Which parameters are estimated.  The data determine only the base parameters (:func:`~redpar.identify.
regressor.base_parameters`: 13 for the horizontal robot — the six friction terms, and seven inertial
combinations, because the payload m_e acts exactly like l₁², l₁l₂, l₂² on each arm's a₁, b, a₂ and J₁, m₂,
I_act of an arm appear only together).  To name physical quantities, the link parameters (Table I or the
``--params`` file: links are weighed and measured on the bench) are the prior, and the estimate is made for
:data:`DEFAULT_FREE` — the three reflected rotor inertias I_act,i, the end-effector mass m_e and the joints'
viscous b_i and Coulomb τ_c,i — which, the links given, the data separate.

1. :func:`least_squares`: the free parameters by weighted least squares on the stacked task-force equations,
   with the fixed parameters' contribution moved to the right-hand side.  Weights: the inverse standard
   deviation of each task axis' residual from a first, unweighted pass (the two axes' noise differ).

   Standard deviations σ.  The residuals are not independent: the encoder noise reaches the regressor through
   q, q̇, q̈ of the *filtered* position (the zero-phase low-pass and two differences), so consecutive rows
   carry the same noise for about f_s/f_c samples, and the textbook s²(AᵀWA)⁻¹ (``sigma_iid``) is
   optimistic — 3.6–6.3× against the spread over noise seeds (tests/test_identify_uncertainty.py).  σ is
   the heteroskedasticity-and-autocorrelation-consistent sandwich (Newey–West, Bartlett kernel):
   Cov = B S B, B = (AᵀWA)⁻¹, S = Σ_{|l|≤L} (1 − |l|/(L+1)) Σ_t g_t g_{t+l}ᵀ with g_t = Σ_axis a_t r_t the
   score of sample t, over the samples' own time indices (records apart, dropped samples contributing 0), and
   L = :data:`HAC_LAGS_PER_CUTOFF` · f_s/f_c lags (:func:`hac_lags`).  S is computed as the overlapping
   batch means (1/(L+1)) Σ_t h_t h_tᵀ, h_t the sums of g over windows of L + 1 samples — the same sum,
   O(n p²).
2. :func:`constrained`: the same problem in cvxpy (Clarabel) with the physical-consistency constraints
   m_e ≥ 0, I_act,i ≥ 0, b_i ≥ 0, τ_c,i ≥ 0 — the estimate that is written.  With ``link_prior_rel`` > 0 it
   also varies the link parameters that act without gravity (J₁, m₂, m₂l_c2, J₂ per arm) about the prior,
   held by a Gaussian penalty of that relative standard deviation (σ from the same sandwich, the prior
   entering as independent observations: Cov = H⁻¹(S/s⁴ + P)H⁻¹, H = AᵀWA/s² + P), subject to m₂ > 0 and
   the planar pseudo-inertia LMI per link: the report's diagnostic of how far the data would move the links
   and how uncertain the rotor inertias become when the links are not trusted (J₁ + l₁²m₂ + I_act is one base
   parameter, so I_act is separable from the links only through the prior).

The planar pseudo-inertia condition (the planar analogue of Wensing, Kim and Slotine's LMI).  A planar rigid
body with mass density ρ(r), r ∈ R² in the link frame (origin at its joint), has the pseudo-inertia
P = ∫ [r; 1][r; 1]ᵀ dm = [[Σ, h], [hᵀ, m]] ⪰ 0, Σ = ∫ r rᵀ dm, h = m c (c the centre of mass); conversely
every P ⪰ 0 is realised by some density (point masses), so P ⪰ 0 is exactly physical consistency.  The planar
model sees only the inertia about the joint J = tr Σ and, the centre of mass on the link's axis,
h = (m l_c, 0).  A Σ with tr Σ = J completing P ⪰ 0 exists iff J ≥ |h|²/m (the smallest trace is that of
the rank-one Σ = h hᵀ/m, a rod), i.e. iff

    [[J, m l_c], [m l_c, m]] ⪰ 0     (⇔ m ≥ 0, J ≥ 0, J m ≥ (m l_c)²  ⇔  I_c = J − m l_c² ≥ 0).

It is imposed with a small margin (I_c ≥ ``min_inertia``) so that the TOML's centre-of-mass inertia is > 0.
For the proximal links m₁ and m₁l_c1 are fixed (gravity-free robot: they do not act) and the LMI is the linear
J₁ ≥ (m₁l_c1)²/m₁ + margin.

Torque constant / amplifier gain.  A common scale k on the applied torques multiplies the whole parameter
vector (k·Jᵀτ = Yπ ⇔ Jᵀτ = Y(π/k)): it is not identifiable from motion and torque alone, and stays the
calibration's (``torque_per_volt``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import regressor as reg
from .data import IdentificationError, Samples

__all__ = ["DEFAULT_FREE", "HAC_LAGS_PER_CUTOFF", "LINK_PARAMS", "Estimate", "constrained", "hac_lags",
           "least_squares", "sample_index", "stack", "validate"]

#: The parameters estimated by default (module docstring).
DEFAULT_FREE: tuple[str, ...] = (
    "arm1.reflected_inertia", "arm2.reflected_inertia", "arm3.reflected_inertia", "end_effector_mass",
    "joint1.viscous", "joint2.viscous", "joint3.viscous",
    "joint1.coulomb", "joint2.coulomb", "joint3.coulomb",
)
#: The link parameters the constrained estimate varies about their prior (those that act without gravity).
LINK_PARAMS: tuple[str, ...] = tuple(
    f"arm{i + 1}.{f}" for f in ("proximal_inertia_joint", "distal_mass", "distal_first_moment",
                                "distal_inertia_joint") for i in range(3))


#: Newey–West lags per f_s/f_c samples (module docstring): the filtered noise is correlated over about
#: f_s/f_c samples; twice that keeps the truncation bias small while the estimator's own noise stays at a
#: few per cent of σ (L = 250 at 8 Hz for 10⁴ samples).  Chosen against the spread over noise seeds
#: (tests/test_identify_uncertainty.py, docs/identification.md §5).
HAC_LAGS_PER_CUTOFF: float = 2.0


def hac_lags(cutoff_hz: float, sample_rate_hz: float = 1000.0) -> int:
    """The Newey–West lag count L for data low-passed at ``cutoff_hz`` (samples at ``sample_rate_hz``)."""
    if not (cutoff_hz > 0 and sample_rate_hz > 0):
        raise IdentificationError(f"cutoff_hz and sample_rate_hz must be > 0, got {cutoff_hz}, "
                                  f"{sample_rate_hz}")
    return int(math.ceil(HAC_LAGS_PER_CUTOFF * sample_rate_hz / cutoff_hz))


def sample_index(samples: Samples, rows: np.ndarray | None = None, lags: int = 0) -> np.ndarray:
    """The time index (n_rows,) int of each row :func:`stack` returns (same ``rows``): the sample number,
    records placed ``lags`` + 1 samples apart so that no lag of the sandwich links two records."""
    sel = samples.fit if rows is None else rows
    pos = np.arange(samples.t.size) + np.asarray(samples.segment) * (int(lags) + 1)
    return pos[sel]


class Estimate(NamedTuple):
    """An estimate: ``names`` of the estimated parameters with ``values`` and standard deviations ``sigma``;
    ``pi`` (28,) the full standard vector (the others from the prior); ``method``; ``residual_rms_n`` (2,)
    N per task axis on the fitted samples; ``weights`` (2,) 1/N; ``n_rows`` fitted equations;
    ``condition_number`` of the column-scaled regressor of the estimated parameters; ``status``;
    ``sigma_iid`` the σ that treats the rows as independent (s²(AᵀWA)⁻¹); ``sigma_method`` how ``sigma``
    was computed; ``hac_lags`` L of the sandwich (0: none, ``sigma`` is ``sigma_iid``); ``cov`` (p, p) the
    covariance ``sigma`` is the root of the diagonal of."""

    names: tuple[str, ...]
    values: np.ndarray
    sigma: np.ndarray
    pi: np.ndarray
    method: str
    residual_rms_n: np.ndarray
    weights: np.ndarray
    n_rows: int
    condition_number: float
    status: str
    sigma_iid: np.ndarray | None = None
    sigma_method: str = "residual covariance, rows independent"
    hac_lags: int = 0
    cov: np.ndarray | None = None


def _bartlett_meat(g: np.ndarray, index: np.ndarray, lags: int) -> np.ndarray:
    """S = Σ_{|l|≤L} (1 − |l|/(L+1)) Σ_t g_t g_{t+l}ᵀ (p, p) for scores ``g`` (n, p) at the increasing integer
    times ``index`` (n,); absent times count as zero scores.  As (1/(L+1)) Σ_t h_t h_tᵀ, h_t the sum of g over
    the window [t − L, t] of the zero-padded series (each pair i, j shares L + 1 − |i − j| windows)."""
    span = int(index[-1] - index[0]) + 1
    full = np.zeros((span + 2 * lags, g.shape[1]))
    full[index - index[0] + lags] = g
    c = np.concatenate([np.zeros((1, g.shape[1])), np.cumsum(full, axis=0)])
    h = c[lags + 1:] - c[: c.shape[0] - lags - 1]  # windows of L + 1
    return h.T @ h / (lags + 1)


def _sandwich(aw: np.ndarray, res: np.ndarray, index: np.ndarray | None, lags: int, s2: float,
              prior_prec: np.ndarray | None = None) -> np.ndarray:
    """Cov of the (penalised) least squares on the interleaved rows ``aw`` (2n, p) with residuals ``res``
    (2n,): H⁻¹(S/s⁴ + P)H⁻¹, H = AᵀA/s² + P (P the prior precision, 0 without); S the Bartlett meat of the
    per-sample scores (both task axes of a sample summed), or s²AᵀA (independent rows) without ``index``."""
    p = aw.shape[1]
    prior = np.zeros((p, p)) if prior_prec is None else prior_prec
    hess = aw.T @ aw / s2 + prior
    hinv = np.linalg.inv(hess)
    if index is None or lags <= 0:
        return hinv @ (aw.T @ aw / s2 + prior) @ hinv
    g = (aw * res[:, None]).reshape(-1, 2, p).sum(axis=1)  # (n, p) scores per sample
    meat = _bartlett_meat(g, np.asarray(index, dtype=np.int64), int(lags))
    dof = aw.shape[0] / max(aw.shape[0] - p, 1)  # the s² estimate's small-sample factor, for the meat too
    return hinv @ (dof * meat / s2**2 + prior) @ hinv


def _check_index(index: np.ndarray | None, n: int) -> np.ndarray | None:
    if index is None:
        return None
    idx = np.asarray(index)
    if idx.shape != (n,) or not np.issubdtype(idx.dtype, np.integer) or np.any(np.diff(idx) <= 0):
        raise IdentificationError(f"index: expected ({n},) strictly increasing integers (sample_index)")
    return idx


def stack(samples: Samples, robot: object, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(Y (n, 2, 28), F (n, 2)): the regressor and the measured task force L[Jᵀτ] on ``rows`` (default: the
    samples the stiction/saturation rule keeps), with the Coulomb columns the filtered L[J_iᵀ sgn(ω_i)] of
    :func:`redpar.identify.data.prepare` (the same filter as the force's)."""
    sel = samples.fit if rows is None else rows
    y = np.array(reg.regressor_batch(robot, samples.q[sel], samples.qd[sel], samples.qdd[sel]))  # type: ignore[arg-type]
    y[:, :, _COULOMB] = samples.coulomb[sel]  # the filtered Coulomb columns (parallel filtering)
    return y, samples.force[sel]


_COULOMB = [reg.param_index(f"joint{i}.coulomb") for i in (1, 2, 3)]


def _scales(pi0: np.ndarray, idx: list[int]) -> np.ndarray:
    floors = {"kg": 0.1, "kg·m²": 1e-3, "N·m·s/rad": 5e-3, "N·m": 0.02, "kg·m": 0.01}
    return np.array([max(abs(float(pi0[j])), floors[reg.PARAM_UNITS[j]]) for j in idx])


def _check_identifiable(a: np.ndarray, names: tuple[str, ...], scale: np.ndarray, n_fit: int) -> float:
    if n_fit < 4 * len(names):
        raise IdentificationError(
            f"too few usable samples: {n_fit} pass the stiction/saturation rule, need at least "
            f"{4 * len(names)} (the data are at rest, saturated, or too short)")
    bp = reg.base_parameters(a, names, scale, rtol=1e-6, preference=names)
    missing = [*bp.unidentifiable, *bp.not_separable]
    if missing or bp.condition_number > 1e6:
        why = ", ".join(missing) if missing else f"all (condition number {bp.condition_number:.3g})"
        raise IdentificationError(
            f"the data cannot identify: {why} — the motion does not excite them (too little motion, a joint "
            f"at rest or moving one way only, or a singular trajectory); use an excitation from "
            f"`redpar excite`")
    return bp.condition_number


def least_squares(y: np.ndarray, force: np.ndarray, pi0: np.ndarray,
                  free: tuple[str, ...] = DEFAULT_FREE, index: np.ndarray | None = None,
                  lags: int = 0) -> Estimate:
    """Weighted least squares of the ``free`` parameters, the others at ``pi0`` (module docstring).

    ``y`` (n, 2, 28), ``force`` (n, 2) N.  With ``index`` (n,) (:func:`sample_index`) and ``lags`` > 0
    (:func:`hac_lags`) σ is the Newey–West sandwich, otherwise the independent-rows σ.  Raises
    :class:`IdentificationError` when the free parameters are not all identifiable from these rows (naming
    them)."""
    idx = [reg.param_index(nm) for nm in free]
    fixed = [j for j in range(reg.N_PARAMS) if j not in idx]
    pi0 = np.asarray(pi0, float)
    n = y.shape[0]
    index = _check_index(index, n)
    a3 = y[:, :, idx]  # (n, 2, p)
    rhs = force - np.einsum("nij,j->ni", y[:, :, fixed], pi0[fixed])  # (n, 2)
    scale = _scales(pi0, idx)
    cond = _check_identifiable(a3.reshape(-1, len(idx)), free, scale, n)
    x0 = np.linalg.lstsq(a3.reshape(-1, len(idx)), rhs.ravel(), rcond=None)[0]
    r0 = rhs - np.einsum("nij,j->ni", a3, x0)
    sd = np.sqrt(np.mean(r0**2, axis=0))
    w = 1.0 / np.maximum(sd, 1e-12 * max(float(sd.max()), 1e-300))
    aw = (a3 * w[None, :, None]).reshape(-1, len(idx))
    bw = (rhs * w[None, :]).ravel()
    x = np.linalg.lstsq(aw, bw, rcond=None)[0]
    res = bw - aw @ x
    dof = max(aw.shape[0] - len(idx), 1)
    s2 = max(float(res @ res) / dof, 1e-300)
    cov_iid = s2 * np.linalg.inv(aw.T @ aw)
    cov = _sandwich(aw, res, index, lags, s2)
    pi = pi0.copy()
    pi[idx] = x
    r = rhs - np.einsum("nij,j->ni", a3, x)
    sig_iid = np.sqrt(np.diag(cov_iid))
    return Estimate(tuple(free), x, np.sqrt(np.diag(cov)), pi, "weighted least squares",
                    np.sqrt(np.mean(r**2, axis=0)), w, 2 * n, cond, "optimal", sig_iid, _method(index, lags),
                    int(lags) if index is not None else 0, cov)


def _method(index: np.ndarray | None, lags: int) -> str:
    if index is None or lags <= 0:
        return "residual covariance, rows independent"
    return f"Newey-West sandwich (Bartlett kernel, {int(lags)} lags of 1 ms)"


def constrained(y: np.ndarray, force: np.ndarray, pi0: np.ndarray, free: tuple[str, ...] = DEFAULT_FREE,
                link_prior_rel: float = 0.0, min_inertia: float = 1e-7,
                weights: np.ndarray | None = None, index: np.ndarray | None = None,
                lags: int = 0) -> Estimate:
    """The physically consistent estimate (module docstring): free parameters ≥ 0; with ``link_prior_rel``
    > 0 the link parameters vary about the prior ``pi0`` within that relative standard deviation, subject to
    the planar pseudo-inertia LMI per link; cvxpy (Clarabel).

    ``weights`` (2,): the per-axis weights (default: those of :func:`least_squares`, which also supplies the
    residual variance that scales the prior against the data).  σ from the sandwich H⁻¹(S/s⁴ + P)H⁻¹ of the
    linearised problem (``index`` and ``lags`` as in :func:`least_squares`; without them S = s²AᵀWA and σ is
    the posterior (AᵀWA/s² + P)⁻¹'s).  Raises :class:`IdentificationError` if the solver fails.
    """
    import cvxpy as cp

    index = _check_index(index, y.shape[0])
    ls = least_squares(y, force, pi0, free)
    w = ls.weights if weights is None else np.asarray(weights, float)
    pi0 = np.asarray(pi0, float)
    names = tuple(free) + (tuple(n for n in LINK_PARAMS if n not in free) if link_prior_rel > 0 else ())
    idx = [reg.param_index(nm) for nm in names]
    fixed = [j for j in range(reg.N_PARAMS) if j not in idx]
    rhs = force - np.einsum("nij,j->ni", y[:, :, fixed], pi0[fixed])
    aw = (y[:, :, idx] * w[None, :, None]).reshape(-1, len(idx))
    bw = (rhs * w[None, :]).ravel()
    s = _scales(pi0, idx)
    # the data term through the QR of the scaled matrix: ‖A x − b‖² = ‖R u − Qᵀb‖² + const, x = s ⊙ u
    qm, rm = np.linalg.qr(aw * s[None, :])
    z = qm.T @ bw
    res_ls = bw - aw @ np.asarray([ls.pi[j] for j in idx])
    s2 = max(float(res_ls @ res_ls) / max(aw.shape[0] - len(free), 1), 1e-300)
    u = cp.Variable(len(idx))
    x = cp.multiply(s, u)
    link = [k for k, nm in enumerate(names) if nm in LINK_PARAMS]
    prior_sd = np.array([link_prior_rel * max(abs(pi0[idx[k]]), 1e-12) for k in link])
    prior = (x[link] - pi0[[idx[k] for k in link]]) / prior_sd
    objective = cp.sum_squares(rm @ u - z) / s2 + cp.sum_squares(prior)
    pos = {nm: x[k] for k, nm in enumerate(names)}
    cons = [pos[nm] >= 0 for nm in free]
    for i in range(1, 4) if link_prior_rel > 0 else ():
        j2, m2, c2 = (pos[f"arm{i}.distal_{f}"] for f in ("inertia_joint", "mass", "first_moment"))
        cons += [m2 >= 1e-6, cp.bmat([[j2 - min_inertia, c2], [c2, m2]]) >> 0]
        m1 = pi0[reg.param_index(f"arm{i}.proximal_mass")]
        c1 = pi0[reg.param_index(f"arm{i}.proximal_first_moment")]
        cons.append(pos[f"arm{i}.proximal_inertia_joint"] >= c1**2 / max(m1, 1e-12) + min_inertia)
    prob = cp.Problem(cp.Minimize(objective if link else cp.sum_squares(rm @ u - z) / s2), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        raise IdentificationError(f"the constrained estimation failed: {exc}") from exc
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or u.value is None:
        raise IdentificationError(f"the constrained estimation failed: solver status {prob.status}")
    xv = s * np.asarray(u.value, float)
    prior_prec = np.zeros((len(idx), len(idx)))
    if link:
        prior_prec[link, link] = 1.0 / prior_sd**2
    cov_iid = np.linalg.inv(aw.T @ aw / s2 + prior_prec)
    cov = _sandwich(aw, bw - aw @ xv, index, lags, s2, prior_prec)
    pi = pi0.copy()
    pi[idx] = xv
    r = rhs - np.einsum("nij,j->ni", y[:, :, idx], xv)
    method = ("constrained least squares (cvxpy): links free within a "
              f"{100 * link_prior_rel:g} % prior, planar pseudo-inertia LMI" if link else
              "constrained least squares (cvxpy): friction, payload and rotor inertias >= 0, links from the "
              "prior")
    return Estimate(names, xv, np.sqrt(np.diag(cov)), pi, method,
                    np.sqrt(np.mean(r**2, axis=0)), w, 2 * y.shape[0], ls.condition_number, str(prob.status),
                    np.sqrt(np.diag(cov_iid)), _method(index, lags), int(lags) if index is not None else 0,
                    cov)


def validate(y: np.ndarray, force: np.ndarray, pi: np.ndarray) -> dict[str, object]:
    """Predicted (Yπ) against measured (Jᵀτ) task force: R² per axis and overall, RMS [N], and the arrays."""
    pred = np.einsum("nij,j->ni", y, np.asarray(pi, float))
    err = force - pred
    r2_axis = 1.0 - np.sum(err**2, axis=0) / np.sum((force - force.mean(axis=0)) ** 2, axis=0)
    r2 = 1.0 - float(np.sum(err**2)) / float(np.sum((force - force.mean(axis=0)) ** 2))
    return {"r2": r2, "r2_axis": r2_axis.tolist(), "rms_n": float(np.sqrt(np.mean(err**2))),
            "rms_axis_n": np.sqrt(np.mean(err**2, axis=0)).tolist(), "predicted": pred, "measured": force}
