"""Property checks of the model and the SMC law, as functions returning residuals.

Each ``*_residuals`` function is pure JAX, takes one state and is ``vmap``-ed by the batched
``check_*`` functions, which return a :class:`CheckResult` (tests, ``redpar verify`` and the
notebooks share them).  Relative residuals are normalised by the sum of the magnitudes of the
terms that cancel, so that a residual of 1e-10 means "agrees to 1e-10 of the computation's own
size" (float64 rounding is ~1e-16 times the condition of the pose, below 1e3 at the margins
used).

Checked properties (docs/model.md §4, §6, §7):

- M̂ symmetric positive definite, with a *sound* lower bound on λ_min(M̂) over any set on which
  σ_min(U) ≥ σ (:func:`mass_matrix_lower_bound`).
- dM̂/dt − 2Ĉ skew-symmetric, with dM̂/dt = ``jax.jvp`` of M̂ along q̇ (no finite differences).
- Energy balance: along trajectories of the nominal model under arbitrary torques,
  ½q̇ᵀM̂q̇ changes by the work ∫q̇ᵀJᵀτ dt (classical RK4 with the work as an extra state).
- Lyapunov (27): along the nominal closed loop with law (26) (tanh), V = ½sᵀM̂s has
  V̇ = −sᵀK tanh(βs); V̇ by ``jax.jvp`` of V along (q̇, q̈).  The law as printed in (28) fails it.
- With friction |f_j| ≤ f̄_j at the actuated joints: the gain K for which V̇ < 0 outside the
  boundary layer {‖s‖_∞ < δ}, δ = w/β (:func:`friction_gain_bound`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from .. import control as ctl
from .. import model_jax as mj
from ..errors import InvalidInputError
from ..params import FrictionParams, RobotParams, SMCGains
from ._batching import map_poses
from .claims import Claim

__all__ = [
    "CheckResult",
    "DEFAULT_ENERGY_RTOL",
    "DEFAULT_LAYER_WIDTH",
    "DEFAULT_LYAPUNOV_RTOL",
    "DEFAULT_MAX_SPEED",
    "DEFAULT_SKEW_RTOL",
    "check_energy_balance",
    "check_friction_gain",
    "check_lyapunov",
    "check_mass_matrix",
    "check_skew_symmetry",
    "energy_balance_residuals",
    "friction_gain_bound",
    "friction_gain_certified",
    "friction_gain_claims",
    "friction_gain_needed",
    "lyapunov_residuals",
    "mass_bound_claims",
    "mass_matrix_lower_bound",
    "proximal_schur",
    "skew_symmetry_residuals",
]

#: Skew-symmetry of dM̂/dt − 2Ĉ, relative: exact in exact arithmetic, so any
#: residual above rounding (≈1e-15 at the margins used) is a modelling error.
DEFAULT_SKEW_RTOL: float = 1e-10
#: Lyapunov identity (27), relative; same reasoning.
DEFAULT_LYAPUNOV_RTOL: float = 1e-10
#: Energy balance, relative to the energy scale: RK4 at h = 1e-4 s over 0.2 s has a global error
#: of ~1e-12 here (measured by step halving in the tests), so 1e-9 leaves a wide margin and
#: still catches a wrong Ĉ (which gives O(1e-2) residuals).
DEFAULT_ENERGY_RTOL: float = 1e-9
#: Boundary-layer half-width in units of 1/β: outside ‖βs‖_∞ ≥ 1, tanh ≥ tanh(1) = 0.76.
DEFAULT_LAYER_WIDTH: float = 1.0
#: Task-speed bound [m/s] for the friction bound (viscous part): the paper's motions stay below
#: ~0.3 m/s; 0.5 m/s is a margin above them.
DEFAULT_MAX_SPEED: float = 0.5


class CheckResult(NamedTuple):
    """One verification check, as reported (``report.json``'s ``checks`` entries)."""

    name: str
    passed: bool
    worst_residual: float  #: the largest residual over the samples (relative unless stated)
    samples: int  #: how many states/poses/trajectories were checked
    tolerance: float  #: the threshold the residual is compared with
    detail: str = ""  #: what the residual is, and any extra number

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "passed": bool(self.passed), "worst_residual": float(self.worst_residual),
                "samples": int(self.samples), "tolerance": float(self.tolerance), "detail": self.detail}


def _batch(x: Any, n: int | None, shape: tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != len(shape) + 1 or a.shape[1:] != shape or (n is not None and a.shape[0] != n):
        raise InvalidInputError(f"{name}: expected shape (n, {', '.join(map(str, shape))}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InvalidInputError(f"{name}: must be finite")
    return a


def _robot(p: Any) -> RobotParams:
    if not isinstance(p, RobotParams):
        raise InvalidInputError(f"p: expected RobotParams, got {type(p).__name__}")
    return p


# --------------------------------------------------------------------------- mass matrix


def _arm_inertia_terms(p: RobotParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per arm (3,): a = m1 lc1² + I1 + m2 l1² + I_act, b = m2 l1 lc2, c = m2 lc2² + I2 [kg·m²], the
    entries of A_i(α) = [[a, b cos α], [b cos α, c]] in ½[θ̇ ψ̇] A_i [θ̇ ψ̇]ᵀ (docs/model.md §4)."""
    l1 = float(p.proximal_length)
    a = (np.asarray(p.proximal_mass) * np.asarray(p.proximal_com) ** 2 + np.asarray(p.proximal_inertia)
         + np.asarray(p.distal_mass) * l1**2 + np.asarray(p.actuator_inertia))
    b = np.asarray(p.distal_mass) * l1 * np.asarray(p.distal_com)
    c = np.asarray(p.distal_mass) * np.asarray(p.distal_com) ** 2 + np.asarray(p.distal_inertia)
    return a, b, c


def proximal_schur(p: RobotParams) -> np.ndarray:
    """s_i = a_i − b_i²/c_i [kg·m²] (3,): the least kinetic-energy coefficient of θ̇_i² over every ψ̇_i and
    every α_i, min over (ψ̇, α) of [θ̇ ψ̇] A_i(α) [θ̇ ψ̇]ᵀ / θ̇² (at |cos α| = 1; a_i if c_i = 0).
    s_i ≥ J1_i + I_act,i: at least the proximal link's and the rotor's inertia about the joint."""
    a, b, c = _arm_inertia_terms(_robot(p))
    return a - np.divide(b**2, c, out=np.zeros_like(a), where=c > 0)


def mass_matrix_lower_bound(p: RobotParams, sigma_u: float) -> float:
    """Sound lower bound on λ_min(M̂) [kg] at every pose with σ_min(U) ≥ ``sigma_u``.

    In absolute link angles (θ_i, ψ_i) each arm's kinetic energy is ½[θ̇ ψ̇] A_i [θ̇ ψ̇]ᵀ with
    A_i = [[a, b cos α], [b cos α, c]] (:func:`_arm_inertia_terms`).  Minimising over ψ̇ (completing the
    square) gives ≥ (a − b² cos²α/c) θ̇² ≥ s_i θ̇², s_i = :func:`proximal_schur`.  So
    q̇ᵀM̂q̇ ≥ min_i s_i Σ θ̇_i² + m_e‖q̇‖², and Σ θ̇_i² = ‖Jq̇‖² ≥ σ_min(U)²‖q̇‖²/l1² (JᵀJ = Σ u_i u_iᵀ/(l1²
    sin²α_i) ⪰ UᵀU/l1²).  Valid at every such pose, not only at samples; each step is a claim of
    :func:`mass_bound_claims`.  It drops the 1/sin² factors and the distal links' own rotation: near a
    parallel singularity of a robot with heavy distal links it is loose (they keep M̂ away from 0
    there), for light distal links it is attained.
    """
    s = float(np.min(proximal_schur(p)))
    return s * float(sigma_u) ** 2 / float(p.proximal_length) ** 2 + float(p.end_effector_mass)


def _mass_terms(p: RobotParams, q: Any) -> tuple[Any, Any, Any, Any]:
    m = mj.mass_matrix_task(p, q)
    mg = mj.singularity_margins(p, q)
    _, alpha = mj.inverse_kinematics(p, q)
    return jnp.linalg.eigvalsh(m)[0], mg.sigma_min_u, mg.sigma_min_j, jnp.cos(alpha)


_mass_terms_batch = jax.jit(jax.vmap(_mass_terms, in_axes=(None, 0)))


def mass_bound_claims(p: RobotParams, points: Any) -> dict[str, Claim]:
    """The steps of :func:`mass_matrix_lower_bound` as :class:`~redpar.verify.claims.Claim` objects at the
    poses ``points`` (n, 2) [m], the model's side from :mod:`redpar.model_jax` (M̂, J, α):

    - ``schur`` (n, 3): s_i ≤ a_i − b_i² cos²α_i/c_i, the least KE coefficient of θ̇_i² at the pose's α_i
      (equal at |cos α_i| = 1);
    - ``jacobian``: σ_min(U)²/l1² ≤ σ_min(J)² [rad²/m²];
    - ``mass``: the bound at the pose's own σ_min(U) ≤ λ_min(M̂) [kg].
    """
    p = _robot(p)
    pts = _batch(points, None, (2,), "points")
    lam, sig_u, sig_j, cos_a = (np.asarray(v) for v in map_poses(_mass_terms_batch, (p,), pts)[0])
    a, b, c = _arm_inertia_terms(p)
    at_pose = a - np.divide(b**2 * cos_a**2, c, out=np.zeros_like(cos_a), where=c > 0)
    l1 = float(p.proximal_length)
    bound = np.array([mass_matrix_lower_bound(p, s) for s in sig_u])
    scale = float(np.max(a))
    return {
        "schur": Claim("schur", "s_i ≤ a_i − b_i² cos²α_i / c_i [kg·m²]", proximal_schur(p)[None, :], at_pose,
                       1e-12 * scale),
        "jacobian": Claim("jacobian", "σ_min(U)²/l1² ≤ σ_min(J)² [rad²/m²]", sig_u**2 / l1**2, sig_j**2,
                          1e-9 * np.max(sig_j**2)),
        "mass": Claim("mass", "mass_matrix_lower_bound(σ_min(U)(q)) ≤ λ_min(M̂(q)) [kg]", bound, lam,
                      1e-12 * np.max(lam)),
    }


def check_mass_matrix(p: RobotParams, points: Any, sigma_u: float) -> CheckResult:
    """λ_min(M̂) > 0 at ``points`` (n, 2) [m], all with σ_min(U) ≥ ``sigma_u``, and never below
    :func:`mass_matrix_lower_bound`.  Residual: max(0, bound − λ_min)/bound (0 when it holds)."""
    p = _robot(p)
    pts = _batch(points, None, (2,), "points")
    lam, sig = (np.asarray(v) for v in map_poses(_mass_terms_batch, (p,), pts)[0][:2])
    if np.any(sig < sigma_u):
        raise InvalidInputError(f"check_mass_matrix: {int(np.sum(sig < sigma_u))} point(s) have "
                                f"σ_min(U) below {sigma_u}")
    bound = mass_matrix_lower_bound(p, sigma_u)
    resid = float(np.max(np.maximum(0.0, bound - lam)) / bound)
    ok = bool(np.all(lam > 0) and resid == 0.0)
    return CheckResult("mass_matrix_spd", ok, resid, len(pts), 0.0,
                       f"min λ(M̂) sampled = {lam.min():.4g} kg ≥ certified bound {bound:.4g} kg "
                       f"(σ_min(U) ≥ {sigma_u:g})")


# --------------------------------------------------------------------------- skew symmetry


def skew_symmetry_residuals(p: RobotParams, q: Any, qd: Any) -> Any:
    """‖N + Nᵀ‖_F / (‖dM̂/dt‖_F + 2‖Ĉ‖_F), N = dM̂/dt − 2Ĉ, dM̂/dt = jvp of M̂ along q̇ (scalar)."""
    mdot = jax.jvp(lambda x: mj.mass_matrix_task(p, x), (q,), (qd,))[1]
    cor = mj.coriolis_task(p, q, qd)
    n = mdot - 2.0 * cor
    scale = jnp.linalg.norm(mdot) + 2.0 * jnp.linalg.norm(cor)
    return jnp.linalg.norm(n + n.T) / jnp.where(scale > 0, scale, 1.0)


_skew_batch = jax.jit(jax.vmap(skew_symmetry_residuals, in_axes=(None, 0, 0)))


def check_skew_symmetry(p: RobotParams, q: Any, qd: Any, rtol: float = DEFAULT_SKEW_RTOL) -> CheckResult:
    """Skew-symmetry of dM̂/dt − 2Ĉ at the states (q, q̇), each (n, 2)."""
    q = _batch(q, None, (2,), "q")
    qd = _batch(qd, len(q), (2,), "qd")
    r = np.asarray(_skew_batch(_robot(p), jnp.asarray(q), jnp.asarray(qd)))
    worst = float(r.max())
    return CheckResult("skew_symmetry", worst <= rtol, worst, len(q), rtol,
                       "‖N+Nᵀ‖/(‖dM̂/dt‖+2‖Ĉ‖), N = dM̂/dt − 2Ĉ, dM̂/dt by jax.jvp")


# --------------------------------------------------------------------------- Lyapunov (27)

ForceLaw = Callable[..., Any]


def _law26(p: RobotParams, g: SMCGains, q: Any, qd: Any, q_des: Any) -> Any:
    return ctl.smc_force(p, g, q, qd, q_des)


def _law28(p: RobotParams, g: SMCGains, q: Any, qd: Any, q_des: Any) -> Any:
    return ctl.smc_force_printed_eq28(p, g, q, qd, q_des)


LAWS: dict[str, ForceLaw] = {"eq26": _law26, "eq28_printed": _law28}


def _vdot(p: RobotParams, g: SMCGains, q: Any, qd: Any, q_des: Any, force: Any,
          friction: Any = None) -> tuple[Any, Any, Any]:
    """(V̇, s, scale) along the nominal model driven by the task force ``force`` (min-norm τ)."""
    jac = mj.jacobian_active(p, q)
    tau = mj.min_norm_distribution(jac, force)
    qdd = mj.forward_dynamics(p, q, qd, tau, friction=friction)

    def v(x: Any, xd: Any) -> Any:
        s = ctl.sliding_variable(g, x, xd, q_des)
        return 0.5 * s @ mj.mass_matrix_task(p, x) @ s

    vdot = jax.jvp(v, (q, qd), (qd, qdd))[1]
    s = ctl.sliding_variable(g, q, qd, q_des)
    m = mj.mass_matrix_task(p, q)
    mdot = jax.jvp(lambda x: mj.mass_matrix_task(p, x), (q,), (qd,))[1]
    scale = jnp.abs(s @ m @ qdd) + jnp.abs(s @ m @ (g.lam * qd)) + 0.5 * jnp.abs(s @ mdot @ s)
    return vdot, s, scale


def lyapunov_residuals(p: RobotParams, g: SMCGains, q: Any, qd: Any, q_des: Any, law: str = "eq26") -> Any:
    """|V̇ − (−sᵀK tanh(βs))| / (|sᵀM̂q̈| + |sᵀM̂Λq̇| + ½|sᵀṀs| + |sᵀK tanh(βs)|) (scalar),
    along the nominal (frictionless) model under ``law`` ("eq26" or "eq28_printed")."""
    force = LAWS[law](p, g, q, qd, q_des)
    vdot, s, scale = _vdot(p, g, q, qd, q_des, force)
    claim = -s @ (g.k * jnp.tanh(g.beta * s))
    scale = scale + jnp.abs(claim)
    return jnp.abs(vdot - claim) / jnp.where(scale > 0, scale, 1.0)


def _lyap_both(p: RobotParams, g: SMCGains, q: Any, qd: Any, q_des: Any) -> Any:
    return jnp.stack([lyapunov_residuals(p, g, q, qd, q_des, law) for law in LAWS])


#: Both laws in one trace (one compilation for the pair).
_lyap_batch = jax.jit(jax.vmap(_lyap_both, in_axes=(None, None, 0, 0, 0)))


def check_lyapunov(p: RobotParams, g: SMCGains, q: Any, qd: Any, q_des: Any, law: str = "eq26",
                   rtol: float = DEFAULT_LYAPUNOV_RTOL) -> CheckResult:
    """The Lyapunov identity (27) at the states (q, q̇, q_d), each (n, 2), under ``law``.

    For "eq26" it must pass; for "eq28_printed" the check is *expected* to fail (the erratum)."""
    if law not in LAWS:
        raise InvalidInputError(f"law: expected one of {sorted(LAWS)}, got {law!r}")
    if not isinstance(g, SMCGains):
        raise InvalidInputError(f"g: expected SMCGains, got {type(g).__name__}")
    q = _batch(q, None, (2,), "q")
    qd = _batch(qd, len(q), (2,), "qd")
    qs = _batch(q_des, len(q), (2,), "q_des")
    both = np.asarray(_lyap_batch(_robot(p), g, jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qs)))
    r = both[:, list(LAWS).index(law)]
    worst = float(r.max())
    return CheckResult(f"lyapunov_{law}", worst <= rtol, worst, len(q), rtol,
                       "|V̇ + sᵀK tanh(βs)| / (sum of |terms|), V̇ by jax.jvp along the closed loop")


# --------------------------------------------------------------------------- energy balance


class _Torque(NamedTuple):
    bias: Any  #: (3,) N·m
    amp: Any  #: (3,) N·m
    omega: Any  #: (3,) rad/s
    phase: Any  #: (3,) rad


def _torque(t: Any, c: _Torque) -> Any:
    return c.bias + c.amp * jnp.sin(c.omega * t + c.phase)


def _energy_traj(p: RobotParams, q0: Any, qd0: Any, c: _Torque, h: Any, steps: Any) -> tuple[Any, ...]:
    """RK4 of y = (q, q̇, W) with Ẇ = q̇ᵀJᵀτ(t); returns (KE0, KE1, W, min σ_min(U), min |sin α|)."""

    def rhs(t: Any, y: Any) -> Any:
        q, qd = y[:2], y[2:4]
        tau = _torque(t, c)
        qdd = mj.forward_dynamics(p, q, qd, tau)
        power = qd @ (mj.jacobian_active(p, q).T @ tau)
        return jnp.concatenate([qd, qdd, power[None]])

    def body(k: Any, carry: Any) -> Any:
        y, min_sig, min_sin = carry
        t = k * h
        k1 = rhs(t, y)
        k2 = rhs(t + 0.5 * h, y + 0.5 * h * k1)
        k3 = rhs(t + 0.5 * h, y + 0.5 * h * k2)
        k4 = rhs(t + h, y + h * k3)
        y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        m = mj.singularity_margins(p, y[:2])
        return y, jnp.minimum(min_sig, m.sigma_min_u), jnp.minimum(min_sin, jnp.min(m.sin_alpha))

    y0 = jnp.concatenate([q0, qd0, jnp.zeros(1)])
    # a dynamic trip count (a while loop): one compilation for every step size and horizon
    y1, sig, sin_a = jax.lax.fori_loop(0, steps, body, (y0, jnp.inf, jnp.inf))
    ke0 = 0.5 * qd0 @ mj.mass_matrix_task(p, q0) @ qd0
    ke1 = 0.5 * y1[2:4] @ mj.mass_matrix_task(p, y1[:2]) @ y1[2:4]
    return ke0, ke1, y1[4], sig, sin_a


_energy_batch = jax.jit(jax.vmap(_energy_traj, in_axes=(None, 0, 0, 0, None, None)))


def energy_balance_residuals(p: RobotParams, q0: Any, qd0: Any, torque: Any, *, step: float = 1e-4,
                             duration: float = 0.2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrate the nominal model (15) under τ(t) = b + a sin(ωt + φ) from each (q0, q̇0).

    Args:
        q0, qd0: (n, 2) initial states [m, m/s].
        torque: (n, 4, 3): rows b [N·m], a [N·m], ω [rad/s], φ [rad] per joint.
        step: RK4 step h [s]; duration: horizon [s].

    Returns:
        ``(residual, min_sigma_u, min_sin_alpha)``, each (n,): residual
        |ΔKE − W| / (KE0 + KE1 + |W|), and the smallest margins met along each trajectory (a
        trajectory that came near a singularity must be discarded by the caller).
    """
    q0 = _batch(q0, None, (2,), "q0")
    qd0 = _batch(qd0, len(q0), (2,), "qd0")
    tq = _batch(torque, len(q0), (4, 3), "torque")
    if not (step > 0 and duration > 0):
        raise InvalidInputError("step and duration must be > 0")
    steps = int(round(duration / step))
    c = _Torque(*(jnp.asarray(tq[:, i]) for i in range(4)))
    ke0, ke1, w, sig, sin_a = (np.asarray(v) for v in _energy_batch(
        _robot(p), jnp.asarray(q0), jnp.asarray(qd0), c, jnp.asarray(float(step)), jnp.asarray(steps)))
    scale = ke0 + ke1 + np.abs(w)
    resid = np.abs(ke1 - ke0 - w) / np.where(scale > 0, scale, 1.0)
    return resid, sig, sin_a


def check_energy_balance(p: RobotParams, q0: Any, qd0: Any, torque: Any, *, eps: float,
                         rtol: float = DEFAULT_ENERGY_RTOL, step: float = 1e-4,
                         duration: float = 0.2) -> CheckResult:
    """Energy balance along trajectories (:func:`energy_balance_residuals`); trajectories whose
    margins fell below ``eps`` (|sin α| or σ_min(U)) are not counted (the model is not defined at
    a singularity).  Fails if fewer than half of the trajectories stayed inside the margins."""
    resid, sig, sin_a = energy_balance_residuals(p, q0, qd0, torque, step=step, duration=duration)
    keep = (sig >= eps) & (sin_a >= eps)
    n = int(keep.sum())
    worst = float(resid[keep].max()) if n else float("inf")
    ok = n >= max(1, len(resid) // 2) and worst <= rtol
    return CheckResult("energy_balance", ok, worst, n, rtol,
                       f"|Δ(½q̇ᵀM̂q̇) − ∫q̇ᵀJᵀτ dt| / energy scale; RK4 h = {step:g} s over {duration:g} s; "
                       f"{len(resid) - n} of {len(resid)} trajectories left the margins and were dropped")


# --------------------------------------------------------------------------- friction and K


def _friction_terms(p: RobotParams, q: Any, coulomb: Any, viscous: Any, max_speed: Any) -> tuple[Any, Any]:
    """(J (3, 2) [rad/m], f̄ (3,) [N·m]) with f̄_j = τ_c,j + b_j ‖J_j‖ v̄: the bound on |f_j| at task speeds
    ‖q̇‖ ≤ v̄ (|ω_j| = |J_j q̇| ≤ ‖J_j‖ v̄)."""
    jac = mj.jacobian_active(p, q)
    return jac, coulomb + viscous * jnp.linalg.norm(jac, axis=1) * max_speed


def _friction_phi(p: RobotParams, q: Any, coulomb: Any, viscous: Any, max_speed: Any) -> Any:
    """φ_i = Σ_j |J_ji| f̄_j: the bound on |(Jᵀf)_i| [N] (2,)."""
    jac, fbar = _friction_terms(p, q, coulomb, viscous, max_speed)
    return jnp.abs(jac).T @ fbar


_phi_batch = jax.jit(jax.vmap(lambda p, c, v, s, q: _friction_phi(p, q, c, v, s),
                              in_axes=(None, None, None, None, 0)))
_fric_terms_batch = jax.jit(jax.vmap(lambda p, c, v, s, q: _friction_terms(p, q, c, v, s),
                                     in_axes=(None, None, None, None, 0)))


def _friction_args(p: Any, points: Any, friction: Any, max_speed: float, layer_width: float
                   ) -> tuple[RobotParams, np.ndarray]:
    if not isinstance(friction, FrictionParams):
        raise InvalidInputError(f"friction: expected FrictionParams, got {type(friction).__name__}")
    if not (max_speed >= 0 and layer_width > 0):
        raise InvalidInputError("max_speed must be >= 0 and layer_width > 0")
    return _robot(p), _batch(points, None, (2,), "points")


def friction_gain_bound(p: RobotParams, points: Any, friction: FrictionParams, *,
                        max_speed: float = DEFAULT_MAX_SPEED,
                        layer_width: float = DEFAULT_LAYER_WIDTH) -> np.ndarray:
    """The switching gain K [N] sufficient for V̇ < 0 outside the boundary layer, per point (n,).

    With friction, V̇ = −Σ_i K_i s_i tanh(βs_i) − sᵀJᵀf, and |f_j| ≤ f̄_j = τ_c + b‖J_j‖v̄ for task
    speeds ‖q̇‖ ≤ v̄ (``max_speed``), so |(Jᵀf)_i| ≤ φ_i = Σ_j |J_ji| f̄_j.  Outside the layer
    {‖s‖_∞ < δ}, δ = w/β (w = ``layer_width``), some |s_i| ≥ δ; then
    V̇ ≤ −Σ_{|s_i|≥δ} |s_i|(K_i tanh(w) − φ_i) + Σ_{|s_i|<δ} δ φ_i < 0 whenever
    min_i K_i > (φ_1 + φ_2)/tanh(w).  The returned value is (φ_1 + φ_2)/tanh(w); β cancels.
    """
    p, pts = _friction_args(p, points, friction, max_speed, layer_width)
    phi = np.asarray(map_poses(_phi_batch, (p, friction.coulomb, friction.viscous,
                                            jnp.asarray(float(max_speed))), pts)[0])
    return phi.sum(axis=1) / np.tanh(layer_width)


#: Directions on the boundary of the layer for :func:`friction_gain_needed`: t = (1, τ) and (τ, 1) for
#: 4001 values τ ∈ [−1, 1] each, refined once about the best; the ratio is smooth in τ between kinks at
#: the zeros of (Jt)_j, which the refinement brackets.
_GAIN_DIRECTIONS: int = 4001


def _gain_ratio(jac: np.ndarray, fbar: np.ndarray, t: np.ndarray, w: float) -> np.ndarray:
    """Σ_j f̄_j |(J t)_j| / Σ_i t_i tanh(w t_i) for poses (n,) and directions t (n, m, 2) → (n, m)."""
    num = np.sum(fbar[:, None, :] * np.abs(np.einsum("njc,nmc->nmj", jac, t)), axis=-1)
    return num / np.sum(t * np.tanh(w * t), axis=-1)


def friction_gain_needed(p: RobotParams, points: Any, friction: FrictionParams, *,
                         max_speed: float = DEFAULT_MAX_SPEED,
                         layer_width: float = DEFAULT_LAYER_WIDTH) -> tuple[np.ndarray, np.ndarray]:
    """The least K [N] (n,) for which the worst admissible friction keeps V̇ < 0 outside the layer, by
    search, and the direction t* (n, 2) (‖t*‖_∞ = 1) of s = δ t* where it binds.

    With K_1 = K_2 = K, V̇ = −K Σ_i s_i tanh(βs_i) − sᵀJᵀf and the worst f (|f_j| ≤ f̄_j) makes
    −sᵀJᵀf = Σ_j f̄_j |(Js)_j|, so the needed K is the supremum over ‖s‖_∞ ≥ δ of their ratio.  It is
    homogeneous of degree 0 in the numerator and the denominator grows faster than linearly along each
    ray, so the supremum lies on ‖s‖_∞ = δ: s = δt, and β cancels (w = βδ).  The ground truth of
    :func:`friction_gain_bound`'s claim (:func:`friction_gain_claims`).
    """
    p, pts = _friction_args(p, points, friction, max_speed, layer_width)
    jac, fbar = (np.asarray(v) for v in map_poses(_fric_terms_batch, (p, friction.coulomb, friction.viscous,
                                                                     jnp.asarray(float(max_speed))), pts)[0])
    w = float(layer_width)
    tau = np.linspace(-1.0, 1.0, _GAIN_DIRECTIONS)
    t = np.concatenate([np.column_stack([np.ones_like(tau), tau]), np.column_stack([tau, np.ones_like(tau)])])
    r = _gain_ratio(jac, fbar, np.broadcast_to(t, (len(pts),) + t.shape), w)
    k = np.argmax(r, axis=1)
    best = t[k]  # (n, 2)
    # refine about the best: ±one grid step along the free coordinate
    step = 2.0 / (_GAIN_DIRECTIONS - 1)
    free = np.where(np.abs(best[:, 0]) == 1.0, 1, 0)
    off = np.linspace(-step, step, 201)
    tt = np.repeat(best[:, None, :], len(off), axis=1)
    tt[np.arange(len(pts)), :, free] = np.clip(best[np.arange(len(pts)), free][:, None] + off, -1.0, 1.0)
    r2 = _gain_ratio(jac, fbar, tt, w)
    k2 = np.argmax(r2, axis=1)
    return r2[np.arange(len(pts)), k2], tt[np.arange(len(pts)), k2]


def friction_gain_claims(p: RobotParams, points: Any, friction: FrictionParams, *,
                         max_speed: float = DEFAULT_MAX_SPEED,
                         layer_width: float = DEFAULT_LAYER_WIDTH) -> dict[str, Claim]:
    """The steps of :func:`friction_gain_bound` as :class:`~redpar.verify.claims.Claim` objects at ``points``
    (n, 2) [m]:

    - ``friction_axis`` (n, 8, 2): |(Jᵀf)_i| ≤ φ_i for the 8 vertex frictions f ∈ {±f̄_1}×{±f̄_2}×{±f̄_3}
      (|(Jᵀf)_i| is convex in f, so its maximum over the box is at a vertex: exact, factor 1);
    - ``gain`` (n,): the gain the worst friction needs (:func:`friction_gain_needed`) ≤ the bound
      (φ_1 + φ_2)/tanh(w).  Since the needed gain is at least max_i φ_i/tanh(w) (s = δe_i), the bound is
      within a factor 2 of it.
    """
    p, pts = _friction_args(p, points, friction, max_speed, layer_width)
    jac, fbar = (np.asarray(v) for v in map_poses(_fric_terms_batch, (p, friction.coulomb, friction.viscous,
                                                                     jnp.asarray(float(max_speed))), pts)[0])
    phi = np.asarray(map_poses(_phi_batch, (p, friction.coulomb, friction.viscous,
                                            jnp.asarray(float(max_speed))), pts)[0])
    signs = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], dtype=float)
    f = signs[None, :, :] * fbar[:, None, :]  # (n, 8, 3)
    jtf = np.abs(np.einsum("njc,nmj->nmc", jac, f))
    needed, _ = friction_gain_needed(p, pts, friction, max_speed=max_speed, layer_width=layer_width)
    bound = friction_gain_bound(p, pts, friction, max_speed=max_speed, layer_width=layer_width)
    scale = float(np.max(phi)) if phi.size else 1.0
    return {
        "friction_axis": Claim("friction_axis", "|(Jᵀf)_i| ≤ φ_i = Σ_j |J_ji| f̄_j [N]", jtf, phi[:, None, :],
                               1e-12 * scale),
        "gain": Claim("gain", "K needed by the worst friction ≤ (φ_1 + φ_2)/tanh(w) [N]", needed, bound,
                      1e-12 * scale),
    }


def friction_gain_certified(p: RobotParams, sin_lower: Any, friction: FrictionParams, *,
                            max_speed: float = DEFAULT_MAX_SPEED,
                            layer_width: float = DEFAULT_LAYER_WIDTH) -> float:
    """A switching gain K [N] sufficient at *every* pose of a set on which |sin α_j| ≥ ``sin_lower``.

    Row j of J is u_jᵀ/(l1 sin α_j), so ‖J_j‖ ≤ 1/(l1 s) with s the lower bound, and
    φ_1 + φ_2 = Σ_j f̄_j(|J_j1| + |J_j2|) ≤ √2 Σ_j f̄_j ‖J_j‖ with f̄_j ≤ τ_c,j + b_j v̄/(l1 s).  The
    result, √2 Σ_j f̄_j/(l1 s)/tanh(w), bounds :func:`friction_gain_bound` everywhere on the set
    (pass a :class:`~redpar.verify.singularity.CertifiedRegion`'s ``sin_lower``: the maximum over its
    cells is taken).  Sound but conservative.
    """
    if not isinstance(friction, FrictionParams):
        raise InvalidInputError(f"friction: expected FrictionParams, got {type(friction).__name__}")
    s = np.asarray(sin_lower, dtype=np.float64).reshape(-1)
    if s.size == 0 or not np.all(s > 0):
        raise InvalidInputError("sin_lower must be a non-empty array of positive bounds")
    l1 = float(_robot(p).proximal_length)
    jn = 1.0 / (l1 * s)[:, None]  # (n, 1) bound of ‖J_j‖
    fbar = np.asarray(friction.coulomb)[None, :] + np.asarray(friction.viscous)[None, :] * jn * max_speed
    return float(np.max(np.sqrt(2.0) * np.sum(fbar * jn, axis=1)) / np.tanh(layer_width))


def _vdot_friction(p: RobotParams, g: SMCGains, q: Any, qd: Any, q_des: Any, coulomb: Any,
                   viscous: Any, max_speed: Any) -> Any:
    """V̇ under law (26) with the worst friction torques |f_j| ≤ f̄_j: f = −f̄ ⊙ sign(J s), which
    maximises −sᵀJᵀf (friction that pushes along s instead of dissipating)."""
    jac, fbar = _friction_terms(p, q, coulomb, viscous, max_speed)
    s = ctl.sliding_variable(g, q, qd, q_des)
    f_worst = -fbar * jnp.sign(jac @ s)
    force = ctl.smc_force(p, g, q, qd, q_des)
    return _vdot(p, g, q, qd, q_des, force, friction=lambda w: f_worst)[0]


_vdot_fric_batch = jax.jit(jax.vmap(_vdot_friction, in_axes=(None, None, 0, 0, 0, None, None, None)))


def check_friction_gain(p: RobotParams, g: SMCGains, q: Any, qd: Any, q_des: Any, friction: FrictionParams,
                        k_needed: float, *, max_speed: float = DEFAULT_MAX_SPEED,
                        layer_width: float = DEFAULT_LAYER_WIDTH) -> CheckResult:
    """With K = ``k_needed`` (from :func:`friction_gain_bound` over the region), V̇ < 0 at every
    drawn state outside the boundary layer under the worst admissible friction.  States inside the
    layer or faster than ``max_speed`` are dropped.  Residual: max V̇ / max |V̇| (must be < 0)."""
    q = _batch(q, None, (2,), "q")
    qd = _batch(qd, len(q), (2,), "qd")
    qs = _batch(q_des, len(q), (2,), "q_des")
    g_k = g.replace(k=np.full(2, float(k_needed)))
    s = np.asarray(g.lam) * (q - qs) + qd
    keep = (np.max(np.abs(s) * np.asarray(g.beta), axis=1) >= layer_width) & (
        np.linalg.norm(qd, axis=1) <= max_speed)
    if not np.any(keep):
        raise InvalidInputError("check_friction_gain: no state outside the boundary layer")
    vd = np.asarray(_vdot_fric_batch(_robot(p), g_k, jnp.asarray(q[keep]), jnp.asarray(qd[keep]),
                                     jnp.asarray(qs[keep]), friction.coulomb, friction.viscous,
                                     float(max_speed)))
    worst = float(vd.max() / np.abs(vd).max())
    return CheckResult("friction_gain", worst < 0, worst, int(keep.sum()), 0.0,
                       f"max V̇/max|V̇| with K = {k_needed:.4g} N under worst friction "
                       f"(τ_c = {np.asarray(friction.coulomb).tolist()} N·m, "
                       f"b = {np.asarray(friction.viscous).tolist()} N·m·s/rad, ‖q̇‖ ≤ {max_speed:g} m/s)")
