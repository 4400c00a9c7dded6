"""Linear analysis of the sampled PD and boundary-layer SMC loops (python-control).

The loop at a pose q₀ (the target, so that (q₀, q̇ = 0) is the equilibrium):

- **Plant** (continuous, task space; docs/model.md §4, eq. (15)): the model of ``plant`` (default:
  the controller's own model ``p``; pass e.g. ``PlantParams.robot(p)`` to add the reflected rotor
  inertia) linearised at rest, state x = (q − q₀, q̇) ∈ R⁴ [m, m/s], input the task force F ∈ R²
  [N] distributed by the minimum-norm law (17)–(18).  Optional viscous friction b [N·m·s/rad]
  at the actuated joints (the linear part of docs/model.md §5's friction; Coulomb friction has no
  linearisation at rest).  At rest Ĉ = 0, so the plant is M̂_p q̈ = F − JᵀbJ q̇ (+ gravity terms
  when gravity ≠ 0).
- **Controller**: PD (16), F = K_p e + K_v ė, or SMC (26) with tanh(βs) in its boundary layer,
  where tanh′(0) = 1 makes it F ≈ −M̂_c Λ q̇ − Kβ(Λe + q̇) (the ĈΛe term is of second order at
  rest).  The gain matrix ∂F/∂x is exactly affine in β: G(β) = G₀ + βG₁.
- Both are computed in closed form from :mod:`redpar.model_jax` (``method="closed"``, the
  default: cheap to compile), or by ``jax.jacfwd`` of :func:`redpar.model_jax.forward_dynamics`
  and of :func:`redpar.control.smc_force` / :func:`~redpar.control.pd_force` themselves
  (``method="autodiff"``); the tests check that the two agree, so the closed form cannot drift
  from the implemented laws unnoticed.
- **Velocity**: the controller sees the true velocity q̇ (``velocity_cutoff_hz=None``) or, as
  the deploy tick and :mod:`redpar.sim` do, the first-order filtered backward difference of the
  sampled positions, v̂_k = a v̂_{k−1} + (1 − a)(q_k − q_{k−1})/T, a = exp(−2π f_c T)
  (``velocity_cutoff_hz=f_c``): every q̇ of the linearised law is then v̂, and the estimator's
  state (q_{k−1}, v̂_{k−1}) is part of the loop's.
- **Sampling**: zero-order hold at period T (1 ms) and ``delay_samples`` samples of computation
  delay: the force computed from the state sampled at t_k is applied on [t_{k+d}, t_{k+d+1}).
  The default is no delay (the deploy tick writes the DAC in the tick it reads the encoders);
  other delays are an option for analysis.

Stability is the spectral radius of the closed-loop discrete matrix being < 1.

The chattering limit β_max (:func:`beta_max`): inside the boundary layer M̂ṡ ≈ −Kβs, so the
sampled s-dynamics are s⁺ = s − a s (no delay, stable for a = KβT/m̂ < 2) or
s⁺ = s − a s⁻ (one sample of delay, z² − z + a = 0, stable for a < 1), m̂ the smallest eigenvalue
of M̂.  With the paper's gains (K = 8 N, Λ = 7.5 /s) and bare model at (0.3, 0.1) m, where
λ_min(M̂) = 0.251 kg, the exact computation gives ≈ 62.5 s/m without delay and the true velocity
(≈ 31 with one sample of delay).  This module is the engine; the β limit every command reports
(its assumptions fixed: no delay, the tick's estimator, the plant the controller's own model,
the least over a grid of the region) is :func:`redpar.envelope.beta_limit`.

β_max is found per pose by a logarithmic sweep of β from ``beta_lo`` up to the first unstable
value, then bisection to relative tolerance ``rtol``: it is the supremum of the β for which the
loop is stable for every β′ in [beta_lo, β].  For β → 0⁺ the continuous loop has poles −Λ and
−Kβ/m̂ (stable), so the sampled loop is stable at small β; a return of 0 means that it was not
stable even at ``beta_lo``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any, NamedTuple

import control
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from .. import control as ctl
from .. import model_jax as mj
from .._pytree import is_concrete
from ..errors import InvalidInputError
from ..params import PDGains, RobotParams, SMCGains

__all__ = [
    "DEFAULT_BETA_HI",
    "DEFAULT_BETA_LO",
    "DEFAULT_BETA_RTOL",
    "DEFAULT_SAMPLE_PERIOD",
    "LoopAnalysis",
    "LoopMatrices",
    "analyse_loop",
    "beta_max",
    "beta_max_map",
    "closed_loop_matrix",
    "discrete_loop",
    "discretised_loop",
    "filter_coefficient",
    "linearise_loop",
    "spectral_radius",
    "stability_limit",
]

#: The paper's sampling period (1 kHz), s.
DEFAULT_SAMPLE_PERIOD: float = 1e-3
#: Lower end of the β search, s/m: far below any useful slope (the boundary layer would be 1 m/s
#: wide), yet the loop is comfortably stable there (poles at −Λ and −Kβ/m̂ ≈ −30 /s).
DEFAULT_BETA_LO: float = 1.0
#: Upper end of the β search, s/m: 2·m̂_max/(K T) for any plausible gain and mass is below this;
#: a pose still stable here is reported as ``beta_hi``.
DEFAULT_BETA_HI: float = 1.0e5
#: Relative tolerance of the bisection on β (reported numbers have 4 significant digits).
DEFAULT_BETA_RTOL: float = 1e-6


class LoopMatrices(NamedTuple):
    """The linearised continuous-time loop at one pose (state x = (q − q₀, q̇), input F)."""

    a: Any  #: (4, 4) plant state matrix [1/s, 1/s²]
    b: Any  #: (4, 2) plant input matrix [1/kg]
    g0: Any  #: (2, 4) ∂F/∂x of the law's β-independent part [N/m, N·s/m]
    g1: Any  #: (2, 4) ∂²F/∂x∂β (0 for PD) [N/m per s/m]
    mass_plant: Any  #: (2, 2) M̂ of the plant at q₀ [kg]


def _as_pose(q: Any) -> jax.Array:
    q = jnp.asarray(q, dtype=jnp.float64)
    if q.shape != (2,):
        raise InvalidInputError(f"q: expected shape (2,), got {q.shape}")
    if is_concrete(q) and not bool(jnp.all(jnp.isfinite(q))):
        raise InvalidInputError(f"q: must be finite, got {np.asarray(q).tolist()}")
    return q


def _viscous(viscous: Any) -> jax.Array:
    b = jnp.broadcast_to(jnp.asarray(viscous, dtype=jnp.float64), (3,))
    if is_concrete(b) and (not bool(jnp.all(jnp.isfinite(b))) or bool(jnp.any(b < 0))):
        raise InvalidInputError(f"viscous: must be finite and >= 0, got {np.asarray(b).tolist()}")
    return b


def _plant_lin(plant: RobotParams, q0: jax.Array, f0: jax.Array, b: jax.Array) -> tuple[Any, Any, Any]:
    def qdd(q: Any, qd: Any, force: Any) -> Any:
        jac = mj.jacobian_active(plant, q)
        tau = mj.min_norm_distribution(jac, force)
        return mj.forward_dynamics(plant, q, qd, tau, friction=lambda w: b * w)

    z = jnp.zeros(2)
    dq, dqd, df = jax.jacfwd(qdd, argnums=(0, 1, 2))(q0, z, f0)
    a = jnp.block([[jnp.zeros((2, 2)), jnp.eye(2)], [dq, dqd]])
    bm = jnp.concatenate([jnp.zeros((2, 2)), df], axis=0)
    return a, bm, mj.mass_matrix_task(plant, q0)


class _Lin(NamedTuple):
    a: Any
    b: Any
    smc_g0: Any
    smc_g1: Any
    pd_g: Any
    mass_plant: Any
    valid: Any


def _loop_lin_autodiff(p: RobotParams, plant: RobotParams, lam: Any, k: Any, kp: Any, kv: Any, q0: Any,
                       b: Any) -> _Lin:
    """Plant and both laws linearised at q₀ by ``jax.jacfwd`` of the implemented functions."""
    x0 = jnp.zeros(4)

    def smc(x: Any) -> Any:
        return ctl.smc_force(p, SMCGains(lam=lam, k=k, beta=jnp.ones(2)), q0 + x[:2], x[2:], q0)

    def sliding(x: Any) -> Any:
        return ctl.sliding_variable(SMCGains(lam=lam, k=k, beta=jnp.ones(2)), q0 + x[:2], x[2:], q0)

    def pd(x: Any) -> Any:
        return ctl.pd_force(PDGains(kp=kp, kv=kv), q0 + x[:2], x[2:], q0)

    g_beta1 = jax.jacfwd(smc)(x0)
    # only K tanh(βs) depends on β, and d/dx K tanh(βs(x)) = Kβ ∂s/∂x at s = 0: exactly affine
    g1 = -k[:, None] * jax.jacfwd(sliding)(x0)
    f0 = smc(x0)  # = N̂(q₀): the force that holds the pose (0 without gravity)
    a, bm, mp = _plant_lin(plant, q0, f0, b)
    valid = mj.pose_valid(p, q0) & mj.pose_valid(plant, q0)
    return _Lin(a, bm, g_beta1 - g1, g1, jax.jacfwd(pd)(x0), mp, valid)


def _loop_lin(p: RobotParams, plant: RobotParams, lam: Any, k: Any, kp: Any, kv: Any, q0: Any,
              b: Any, gravity: bool = True) -> _Lin:
    """The same linearisation in closed form (cheap to compile; equal to the autodiff one, tested).

    At rest Ĉ = 0 and Ĉq̇ is quadratic, and the held force F = N̂ cancels the ∂M̂⁻¹/∂q term, so
    q̈ ≈ M̂_p⁻¹(δF − ∂N̂_p/∂q δq − JᵀbJ δq̇); SMC (26): δF = ∂N̂_c/∂q δe − M̂_cΛ δq̇ − Kβ(Λδe + δq̇);
    PD (16): δF = −K_p δe − K_v δq̇.
    """
    mc = mj.mass_matrix_task(p, q0)
    mp = mj.mass_matrix_task(plant, q0)
    jac = mj.jacobian_active(plant, q0)
    if gravity:
        dn_p = jax.jacfwd(lambda q: mj.gravity_task(plant, q))(q0)
        dn_c = jax.jacfwd(lambda q: mj.gravity_task(p, q))(q0)
    else:  # both gravity vectors are zero (checked by the caller): N̂ ≡ 0
        dn_p = dn_c = jnp.zeros((2, 2))
    minv = jnp.linalg.inv(mp)
    z, eye = jnp.zeros((2, 2)), jnp.eye(2)
    a = jnp.block([[z, eye], [-minv @ dn_p, -minv @ (jac.T @ (b[:, None] * jac))]])
    bm = jnp.concatenate([z, minv], axis=0)
    g1 = -k[:, None] * jnp.concatenate([jnp.diag(lam), eye], axis=1)
    g0 = jnp.concatenate([dn_c, -mc * lam[None, :]], axis=1)
    g_pd = -jnp.concatenate([jnp.diag(kp), jnp.diag(kv)], axis=1)
    valid = mj.pose_valid(p, q0) & mj.pose_valid(plant, q0)
    return _Lin(a, bm, g0, g1, g_pd, mp, valid)


_LIN_AXES = (None, None, None, None, None, None, 0, None)
_lin_batch = {"closed": jax.jit(jax.vmap(_loop_lin, in_axes=_LIN_AXES)),
              "closed_no_gravity": jax.jit(jax.vmap(functools.partial(_loop_lin, gravity=False),
                                                    in_axes=_LIN_AXES)),
              "autodiff": jax.jit(jax.vmap(_loop_lin_autodiff, in_axes=_LIN_AXES))}


def _bucket(n: int, smallest: int = 512) -> int:
    """Padded batch size (a power of two ≥ ``smallest``): few compilations for many n."""
    return max(smallest, 1 << max(0, int(n) - 1).bit_length())


def linearise_loop(p: RobotParams, gains: SMCGains | PDGains, points: Any, *,
                   plant: RobotParams | None = None, viscous: Any = 0.0,
                   method: str = "closed") -> LoopMatrices:
    """The continuous loop linearised at each of ``points`` (n, 2) [m] (each its own target).

    Args:
        p: the model the controller believes (the paper's).
        gains: :class:`~redpar.params.SMCGains` (boundary-layer SMC, β taken from ``g1``; the
            gains' own β is ignored) or :class:`~redpar.params.PDGains`.
        plant: the model of the plant (default ``p``).
        viscous: viscous friction b at the actuated joints, scalar or (3,) [N·m·s/rad].
        method: "closed" (closed form at rest, cheap to compile) or "autodiff" (``jax.jacfwd`` of
            :func:`~redpar.model_jax.forward_dynamics` and of the control laws themselves); the
            tests check that the two agree to 1e-10.

    Returns:
        :class:`LoopMatrices` with a leading axis of length n on every field.

    Raises:
        InvalidInputError: a point is not a valid (reachable, non-singular) pose.
    """
    if not isinstance(p, RobotParams) or (plant is not None and not isinstance(plant, RobotParams)):
        raise InvalidInputError("p and plant must be RobotParams")
    if not isinstance(gains, SMCGains | PDGains):
        raise InvalidInputError(f"gains: expected SMCGains or PDGains, got {type(gains).__name__}")
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0 or not np.all(np.isfinite(pts)):
        raise InvalidInputError(f"points: expected finite (n, 2) poses, got shape {pts.shape}")
    if method not in ("closed", "autodiff"):
        raise InvalidInputError(f"method: expected 'closed' or 'autodiff', got {method!r}")
    plant = p if plant is None else plant
    if method == "closed" and not (np.any(np.asarray(p.gravity)) or np.any(np.asarray(plant.gravity))):
        method = "closed_no_gravity"
    b = _viscous(viscous)
    n = len(pts)
    padded = np.concatenate([pts, np.repeat(pts[-1:], _bucket(n) - n, axis=0)])
    smc = gains if isinstance(gains, SMCGains) else SMCGains.paper()
    pd = gains if isinstance(gains, PDGains) else PDGains.paper()
    lin = _lin_batch[method](p, plant, smc.lam, smc.k, pd.kp, pd.kv, jnp.asarray(padded), b)
    valid = np.asarray(lin.valid)[:n]
    if not np.all(valid):
        bad = pts[~valid][0]
        raise InvalidInputError(f"pose ({bad[0]:.6g}, {bad[1]:.6g}) m is unreachable or singular: "
                                "no linearisation there")
    cut = lambda x: np.asarray(x)[:n]
    if isinstance(gains, SMCGains):
        return LoopMatrices(cut(lin.a), cut(lin.b), cut(lin.smc_g0), cut(lin.smc_g1), cut(lin.mass_plant))
    return LoopMatrices(cut(lin.a), cut(lin.b), cut(lin.pd_g), np.zeros_like(cut(lin.pd_g)),
                        cut(lin.mass_plant))


def _discretise(a: np.ndarray, b: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold (A_d, B_d) of stacked (…, 4, 4), (…, 4, 2) systems (matrix exponential).

    A plant without friction and gravity, A = [[0, I], [0, 0]], B = [[0], [M̂⁻¹]], has a nilpotent block
    matrix, so the exponential is its series to the second power, exactly: A_d = [[I, T I], [0, I]],
    B_d = [[T²/2 M̂⁻¹], [T M̂⁻¹]] (the β limit's plant; scipy's expm loops over the stack in Python)."""
    n, m = a.shape[-1], b.shape[-1]
    if n == 4 and not np.any(a[..., 2:, :]) and not np.any(b[..., :2, :]) and np.array_equal(
            a[..., :2, :], np.broadcast_to(np.hstack([np.zeros((2, 2)), np.eye(2)]), a[..., :2, :].shape)):
        ad = np.broadcast_to(np.block([[np.eye(2), t * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]]),
            a.shape).copy()
        minv = b[..., 2:, :]
        return ad, np.concatenate([0.5 * t * t * minv, t * minv], axis=-2)
    blk = np.zeros(a.shape[:-2] + (n + m, n + m))
    blk[..., :n, :n] = a
    blk[..., :n, n:] = b
    e = scipy.linalg.expm(blk * t)
    return e[..., :n, :n], e[..., :n, n:]


def filter_coefficient(velocity_cutoff_hz: float, sample_period: float) -> float:
    """a = exp(−2π f_c T) of the velocity estimator v̂_k = a v̂_{k−1} + (1 − a)(q_k − q_{k−1})/T (the
    estimator of :mod:`redpar.sim` and the deploy tick)."""
    fc, t = float(velocity_cutoff_hz), float(sample_period)
    if not (np.isfinite(fc) and fc > 0):
        raise InvalidInputError(f"velocity_cutoff_hz must be > 0 Hz, got {velocity_cutoff_hz!r}")
    return float(np.exp(-2.0 * np.pi * fc * t))


def _controller(gain: np.ndarray, estimator: tuple[float, float] | None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The sampled controller as (A_c, B_c, C_c, D_c): ξ⁺ = A_c ξ + B_c x, F = C_c ξ + D_c x, x = (e, q̇).

    True velocity (``estimator`` None): no state, D_c = G.  With the filtered difference
    (``estimator`` = (a, T)): ξ_k = (q_{k−1}, v̂_{k−1}) and, G = [G_e | G_v],
    F_k = G_e e_k + G_v v̂_k = [G_e + cG_v, 0] x_k − cG_v q_{k−1} + aG_v v̂_{k−1}, c = (1 − a)/T.
    """
    batch = gain.shape[:-2]
    if estimator is None:
        return (np.zeros(batch + (0, 0)), np.zeros(batch + (0, 4)), np.zeros(batch + (2, 0)), gain)
    a, t = estimator
    c = (1.0 - a) / t
    ge, gv = gain[..., :, :2], gain[..., :, 2:]
    eye = np.eye(2)
    ac = np.zeros(batch + (4, 4))
    ac[..., 2:, :2] = -c * eye
    ac[..., 2:, 2:] = a * eye
    bc = np.zeros(batch + (4, 4))
    bc[..., :2, :2] = eye
    bc[..., 2:, :2] = c * eye
    cc = np.concatenate([-c * gv, a * gv], axis=-1)
    dc = np.concatenate([ge + c * gv, np.zeros(batch + (2, 2))], axis=-1)
    return ac, bc, cc, dc


def closed_loop_matrix(ad: np.ndarray, bd: np.ndarray, gain: np.ndarray, delay_samples: int = 0,
                       estimator: tuple[float, float] | None = None) -> np.ndarray:
    """The sampled closed loop's state matrix, (…, 4 + n_ξ + 2d, 4 + n_ξ + 2d).

    x_{k+1} = A_d x_k + B_d u_k with u_k = F_{k−d} (d = ``delay_samples``), F the law's force from
    ``gain`` G (2, 4) on x = (e, q̇) — or on (e, v̂) with the velocity estimator ``estimator`` = (a, T)
    (:func:`filter_coefficient`, period T): its state ξ = (q_{k−1}, v̂_{k−1}) (n_ξ = 4) is part of
    the loop's.  The delay line (u_k, …, u_{k+d−1}) is part of the state, and u_{k+d} = F_k.
    """
    n, m = ad.shape[-1], bd.shape[-1]
    d = int(delay_samples)
    if d < 0:
        raise InvalidInputError(f"delay_samples must be >= 0, got {delay_samples}")
    batch = np.broadcast_shapes(ad.shape[:-2], gain.shape[:-2])
    ad = np.broadcast_to(ad, batch + ad.shape[-2:])
    bd = np.broadcast_to(bd, batch + bd.shape[-2:])
    ac, bc, cc, dc = _controller(np.broadcast_to(gain, batch + gain.shape[-2:]), estimator)
    k = ac.shape[-1]
    size = n + k + m * d
    out = np.zeros(batch + (size, size))
    xs, ks = slice(0, n), slice(n, n + k)
    out[..., ks, xs] = bc
    out[..., ks, ks] = ac
    if d == 0:
        out[..., xs, xs] = ad + bd @ dc
        out[..., xs, ks] = bd @ cc
        return out
    out[..., xs, xs] = ad
    out[..., xs, n + k:n + k + m] = bd  # the oldest queued force acts now
    for j in range(d - 1):  # shift the queue
        r, c = n + k + m * j, n + k + m * (j + 1)
        out[..., r:r + m, c:c + m] = np.eye(m)
    last = slice(n + k + m * (d - 1), size)
    out[..., last, xs] = dc  # newest force from the current sample
    out[..., last, ks] = cc
    return out


def _spectral_radius(mats: np.ndarray) -> np.ndarray:
    return np.max(np.abs(np.linalg.eigvals(mats)), axis=-1)


def _check_search(sample_period: float, beta_lo: float, beta_hi: float, rtol: float) -> None:
    if not (np.isfinite(sample_period) and sample_period > 0):
        raise InvalidInputError(f"sample_period must be > 0, got {sample_period}")
    if not (0 < beta_lo < beta_hi and np.isfinite(beta_hi)):
        raise InvalidInputError(f"need 0 < beta_lo < beta_hi < inf, got {beta_lo}, {beta_hi}")
    if not (0 < rtol < 1):
        raise InvalidInputError(f"rtol must be in (0, 1), got {rtol}")


def _estimator(velocity_cutoff_hz: float | None, sample_period: float) -> tuple[float, float] | None:
    if velocity_cutoff_hz is None:
        return None
    return filter_coefficient(velocity_cutoff_hz, sample_period), float(sample_period)


def discretised_loop(p: RobotParams, gains: SMCGains, points: Any, *, plant: RobotParams | None = None,
                     viscous: Any = 0.0, sample_period: float = DEFAULT_SAMPLE_PERIOD
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A_d (n, 4, 4), B_d (n, 4, 2), G₀ (n, 2, 4), G₁ (n, 2, 4)): the SMC loop at each of ``points``
    linearised (:func:`linearise_loop`) and its plant discretised with a zero-order hold at
    ``sample_period``; the law's gain at slope β is G₀ + βG₁."""
    lm = linearise_loop(p, gains, points, plant=plant, viscous=viscous)
    ad, bd = _discretise(np.asarray(lm.a), np.asarray(lm.b), sample_period)
    return ad, bd, np.asarray(lm.g0), np.asarray(lm.g1)


def spectral_radius(ad: np.ndarray, bd: np.ndarray, gain: np.ndarray, delay_samples: int = 0,
                    estimator: tuple[float, float] | None = None) -> np.ndarray:
    """max |z| (…,) of the sampled closed loop of :func:`closed_loop_matrix`."""
    return _spectral_radius(closed_loop_matrix(ad, bd, gain, delay_samples, estimator))


def stability_limit(ad: np.ndarray, bd: np.ndarray, g0: np.ndarray, g1: np.ndarray, *, delay_samples: int = 0,
                    estimator: tuple[float, float] | None = None, beta_lo: float = DEFAULT_BETA_LO,
                    beta_hi: float = DEFAULT_BETA_HI, rtol: float = DEFAULT_BETA_RTOL,
                    sweep_steps: int = 161) -> np.ndarray:
    """The largest β (n,) for which the sampled loops G₀ + βG₁ (leading axis n on every argument) are
    stable for every β′ in [beta_lo, β]: a logarithmic sweep of ``sweep_steps`` values to the first unstable
    one (each point only until it is found), then bisection to ``rtol`` (module docstring).  ``beta_hi``
    where still stable there, 0 where unstable at ``beta_lo``."""
    _check_search(1.0, beta_lo, beta_hi, rtol)

    def unstable(beta: np.ndarray, idx: Any) -> np.ndarray:
        gain = g0[idx] + beta[:, None, None] * g1[idx]
        return spectral_radius(ad[idx], bd[idx], gain, delay_samples, estimator) >= 1.0

    n = ad.shape[0]
    sweep = np.geomspace(beta_lo, beta_hi, int(sweep_steps))
    lo = np.zeros(n)
    hi = np.full(n, np.nan)
    todo = np.arange(n)
    for beta in sweep:
        if not todo.size:
            break
        bad = unstable(np.full(todo.size, beta), todo)
        hi[todo[bad]] = beta
        lo[todo[~bad]] = beta
        todo = todo[~bad]
    result = np.where(np.isnan(hi), beta_hi, 0.0)
    idx = np.flatnonzero(~np.isnan(hi) & (lo > 0))
    if idx.size:
        a_lo, a_hi = lo[idx].copy(), hi[idx].copy()
        while np.any(a_hi - a_lo > rtol * a_hi):
            mid = 0.5 * (a_lo + a_hi)
            bad = unstable(mid, idx)
            a_hi = np.where(bad, mid, a_hi)
            a_lo = np.where(bad, a_lo, mid)
        result[idx] = 0.5 * (a_lo + a_hi)
    return result


def beta_max_map(p: RobotParams, gains: SMCGains, points: Any, *, plant: RobotParams | None = None,
                 viscous: Any = 0.0, sample_period: float = DEFAULT_SAMPLE_PERIOD, delay_samples: int = 0,
                 velocity_cutoff_hz: float | None = None, beta_lo: float = DEFAULT_BETA_LO,
                 beta_hi: float = DEFAULT_BETA_HI, rtol: float = DEFAULT_BETA_RTOL) -> np.ndarray:
    """The chattering limit β_max [s/m] at each of ``points`` (n, 2) [m]; see the module docstring.

    ``gains.lam`` and ``gains.k`` are used; ``gains.beta`` is the unknown and is ignored.
    ``velocity_cutoff_hz`` f_c: the law acts on the filtered difference at f_c (None: on the true
    velocity).  Returns an (n,) array; ``beta_hi`` where the loop is still stable there, 0 where it is
    unstable already at ``beta_lo``.
    """
    if not isinstance(gains, SMCGains):
        raise InvalidInputError(f"gains: expected SMCGains, got {type(gains).__name__}")
    _check_search(sample_period, beta_lo, beta_hi, rtol)
    if int(delay_samples) < 0:
        raise InvalidInputError(f"delay_samples must be >= 0, got {delay_samples}")
    est = _estimator(velocity_cutoff_hz, sample_period)
    ad, bd, g0, g1 = discretised_loop(p, gains, points, plant=plant, viscous=viscous,
                                      sample_period=sample_period)
    return stability_limit(ad, bd, g0, g1, delay_samples=delay_samples, estimator=est, beta_lo=beta_lo,
                           beta_hi=beta_hi, rtol=rtol)


def beta_max(p: RobotParams, gains: SMCGains, q: Sequence[float] | Any = (0.3, 0.1), *,
             plant: RobotParams | None = None, viscous: Any = 0.0,
             sample_period: float = DEFAULT_SAMPLE_PERIOD, delay_samples: int = 0,
             velocity_cutoff_hz: float | None = None, beta_lo: float = DEFAULT_BETA_LO,
             beta_hi: float = DEFAULT_BETA_HI, rtol: float = DEFAULT_BETA_RTOL) -> float:
    """The largest tanh slope β [s/m] for which the sampled SMC loop at ``q`` is stable.

    The SMC law (26) with tanh(βs), linearised in its boundary layer at the target ``q``
    (default the paper's SMC target (0.3, 0.1) m), zero-order hold at ``sample_period``,
    ``delay_samples`` samples of computation delay (default none) and the true velocity or the
    filtered difference at ``velocity_cutoff_hz``.  With the paper's bare model and gains:
    ≈ 62.5 s/m with no delay and the true velocity, ≈ 31.1 s/m with one sample of delay (module
    docstring).

    Example::

        beta_max(RobotParams.paper(), SMCGains.paper())                    # no delay, true velocity
        beta_max(RobotParams.paper(), SMCGains.paper(), delay_samples=1)   # one sample of delay
        beta_max(p, g, plant=PlantParams.default().robot(p))               # with rotor inertia
    """
    pts = np.asarray(q, dtype=np.float64).reshape(1, -1)
    if pts.shape != (1, 2):
        raise InvalidInputError(f"q: expected a pose (x, y), got {np.asarray(q).tolist()}")
    return float(beta_max_map(p, gains, pts, plant=plant, viscous=viscous, sample_period=sample_period,
                              delay_samples=delay_samples, velocity_cutoff_hz=velocity_cutoff_hz,
                              beta_lo=beta_lo, beta_hi=beta_hi, rtol=rtol)[0])


# --------------------------------------------------------------------------- python-control analysis


class LoopAnalysis(NamedTuple):
    """Poles, damping and margins of the sampled loop at one pose."""

    poles: np.ndarray  #: closed-loop poles in the z-plane (complex)
    natural_frequency: np.ndarray  #: ω_n of each pole [rad/s] (python-control ``damp``)
    damping: np.ndarray  #: ζ of each pole
    spectral_radius: float  #: max |z|; < 1 is stable
    stable: bool
    gain_margin: np.ndarray  #: (2,) loop-at-a-time gain margin at each force channel (factor)
    phase_margin: np.ndarray  #: (2,) loop-at-a-time phase margin [deg]
    system: Any  #: the closed-loop ``control.StateSpace`` (discrete, dt = T)


def discrete_loop(lm: LoopMatrices, beta: float, sample_period: float = DEFAULT_SAMPLE_PERIOD,
                  delay_samples: int = 0, velocity_cutoff_hz: float | None = None) -> tuple[Any, Any]:
    """(closed loop, open loop) as python-control discrete ``StateSpace`` for one pose.

    ``lm`` holds a single pose (no leading axis).  The open loop L(z) maps the force applied to
    the plant to the (negated) force the controller computes, ``d`` samples later: breaking the
    loop at the plant input, u = −L u closes it (negative feedback).  With ``velocity_cutoff_hz``
    the controller is the law on the filtered difference (a dynamic system of its own, as in
    :func:`closed_loop_matrix`).
    """
    a, b = np.asarray(lm.a), np.asarray(lm.b)
    gain = np.asarray(lm.g0) + float(beta) * np.asarray(lm.g1)
    plant_c = control.ss(a, b, np.eye(4), np.zeros((4, 2)))
    plant_d = control.c2d(plant_c, sample_period, method="zoh")
    d = int(delay_samples)
    est = _estimator(velocity_cutoff_hz, sample_period)
    if est is None:
        ctrl = control.ss([], [], [], -gain, dt=sample_period)
    else:
        ac, bc, cc, dc = _controller(gain, est)
        ctrl = control.ss(ac, bc, -cc, -dc, dt=sample_period)
    if d > 0:
        n = 2 * d
        ad = np.zeros((n, n))
        ad[2:, :-2] = np.eye(n - 2)
        bd_ = np.zeros((n, 2))
        bd_[:2] = np.eye(2)
        cd = np.zeros((2, n))
        cd[:, -2:] = np.eye(2)
        delay = control.ss(ad, bd_, cd, np.zeros((2, 2)), dt=sample_period)
        ctrl = delay * ctrl
    open_loop = ctrl * plant_d
    closed = control.feedback(open_loop, np.eye(2), sign=-1)
    return closed, open_loop


def analyse_loop(p: RobotParams, gains: SMCGains | PDGains, q: Sequence[float] | Any, *,
                 plant: RobotParams | None = None, viscous: Any = 0.0,
                 sample_period: float = DEFAULT_SAMPLE_PERIOD, delay_samples: int = 0,
                 velocity_cutoff_hz: float | None = None) -> LoopAnalysis:
    """Linearise the PD or boundary-layer SMC loop at ``q`` (its own target), discretise it at
    ``sample_period`` with zero-order hold and ``delay_samples`` of delay (the law on the true
    velocity, or on the filtered difference at ``velocity_cutoff_hz``), and report its poles,
    damping (python-control ``damp``) and loop-at-a-time gain/phase margins at the plant input
    (each force channel broken with the other closed; ``stability_margins``).  For SMC the
    gains' own β is used."""
    pts = np.asarray(q, dtype=np.float64).reshape(1, -1)
    lm_b = linearise_loop(p, gains, pts, plant=plant, viscous=viscous)
    lm = LoopMatrices(*(np.asarray(f)[0] for f in lm_b))
    beta = float(np.asarray(gains.beta)[0]) if isinstance(gains, SMCGains) else 0.0
    if isinstance(gains, SMCGains) and not np.allclose(gains.beta, gains.beta[0]):
        # β per axis: fold it into the gain (g1 has one row per axis, F_i ∝ β_i)
        g1 = np.asarray(lm.g1) * (np.asarray(gains.beta) / beta)[:, None]
        lm = lm._replace(g1=g1)
    closed, open_loop = discrete_loop(lm, beta, sample_period, delay_samples, velocity_cutoff_hz)
    poles = np.asarray(control.poles(closed))
    wn, zeta, _ = control.damp(closed, doprint=False)
    gm = np.zeros(2)
    pm = np.zeros(2)
    # frequency response on a dense grid up to Nyquist (no transfer-function conversion, which is
    # badly conditioned for these 1 kHz poles near z = 1)
    omega = np.geomspace(1e-2, np.pi / sample_period, 4000)
    for j in range(2):
        other = np.zeros((2, 2))
        other[1 - j, 1 - j] = 1.0
        lj = control.feedback(open_loop, other, sign=-1)[j, j]
        g, ph, *_ = control.stability_margins(control.frd(lj, omega))
        gm[j], pm[j] = float(g), float(ph)
    rho = float(np.max(np.abs(poles)))
    return LoopAnalysis(poles, np.asarray(wn), np.asarray(zeta), rho, rho < 1.0, gm, pm, closed)
