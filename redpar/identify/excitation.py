"""Excitation trajectories: periodic task-space Fourier series optimised for identifiability.

The trajectory (per task axis a ∈ {x, y}, ω = 2π f₀, H harmonics, centre c = the start pose):

    q_a(t) = c_a + Σ_{h=1}^{H} [ A_ah sin(hωt) + B_ah (cos(hωt) − 1) ],

with the two linear (Swevers) constraints Σ_h h A_ah = 0 and Σ_h h² B_ah = 0, which make q̇(t) and q̈(t)
vanish at every multiple of the period 1/f₀; q(0) = c by construction.  A run lasting a whole number of
periods therefore starts and ends at rest at the same pose.  The free coefficients are A_a2..A_aH and
B_a2..B_aH (A_a1, B_a1 follow from the constraints): 2·2(H − 1) numbers.

Criterion (what :func:`design` minimises): the **condition number** of the stacked regressor of the parameters
the identification estimates (:data:`redpar.identify.estimate.DEFAULT_FREE`: the three reflected inertias, the
end-effector mass, the joints' viscous and Coulomb friction), over one period sampled at ``design_samples``
points, with each column scaled by its parameter's typical magnitude (the prior value, floored) and not
normalised, so that the criterion compares the parameters' contributions to the task force (a parameter whose
term is small against the others' raises it).  A small condition number bounds how much
the least-squares estimate amplifies noise in every direction of the parameter space at once (the D-optimal
log-det would favour the well-excited directions).  The Coulomb sign is smoothed (tanh(ω/0.05 rad/s)) for the
gradient.

Limits (quadratic penalties on the design grid, then checked on the 1 kHz grid of the whole run, which raises
:class:`~redpar.errors.InvalidInputError` naming the limit if the optimum still violates one): ‖q − c‖ ≤ the
radius of the largest disc about c inside the artifact's region less ``margin_m``; ‖q̇‖ ≤ ``speed_fraction`` of
the artifact's speed limit; ‖q̈‖ ≤ ``max_accel``; and every joint torque of the prior model's inverse dynamics
(min-norm distribution, with friction) ≤ ``torque_fraction`` of the torque limit.

Optimisation: L-BFGS-B (scipy) on the jitted value and gradient (JAX) from ``restarts`` random starts drawn
from ``numpy.random.default_rng(seed)``; deterministic for a seed.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from .. import model_jax as mj
from ..errors import InvalidInputError
from ..params import RobotParams
from . import regressor as reg

__all__ = ["Excitation", "ExcitationSpec", "design", "region_radius"]


@dataclasses.dataclass(frozen=True)
class ExcitationSpec:
    """How an excitation is designed (module docstring).

    ``duration_s`` s (a whole number of periods 1/``base_hz``), ``base_hz`` f₀ Hz, ``harmonics`` H,
    ``seed``, ``margin_m`` m kept from the region's edge, ``max_radius_m`` m cap on the excursion,
    ``speed_fraction`` and ``torque_fraction`` of the artifact's limits, ``max_accel`` m/s², ``restarts``,
    ``design_samples`` per period.
    """

    duration_s: float = 20.0
    base_hz: float = 0.2
    harmonics: int = 5
    seed: int = 0
    margin_m: float = 0.01
    max_radius_m: float = 0.07
    speed_fraction: float = 0.25
    torque_fraction: float = 0.5
    max_accel: float = 2.0
    restarts: int = 2
    design_samples: int = 200

    def __post_init__(self) -> None:
        for name in ("duration_s", "base_hz", "margin_m", "max_radius_m", "speed_fraction",
                     "torque_fraction", "max_accel"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InvalidInputError(f"ExcitationSpec.{name} must be a positive number, got {v!r}")
        if not (isinstance(self.harmonics, int) and 2 <= self.harmonics <= 12):
            raise InvalidInputError(f"ExcitationSpec.harmonics must be an integer in [2, 12], got "
                                    f"{self.harmonics!r}")
        periods = self.duration_s * self.base_hz
        if abs(periods - round(periods)) > 1e-9 or round(periods) < 1:
            raise InvalidInputError(
                f"the duration {self.duration_s:g} s must be a whole number of periods of the base frequency "
                f"{self.base_hz:g} Hz (1/f₀ = {1 / self.base_hz:g} s), so that the run ends at rest")
        if not (isinstance(self.restarts, int) and self.restarts >= 1):
            raise InvalidInputError(f"ExcitationSpec.restarts must be an integer >= 1, got {self.restarts!r}")
        if not (isinstance(self.design_samples, int) and self.design_samples >= 50):
            raise InvalidInputError("ExcitationSpec.design_samples must be an integer >= 50")


@dataclasses.dataclass(frozen=True, eq=False)
class Excitation:
    """A designed trajectory: ``centre`` (2,) m, ``base_hz``, ``duration_s``, the full coefficient arrays
    ``a`` and ``b`` (2, H) m (constraints included), and ``metrics`` (criterion, condition number, peak
    excursion, speed, acceleration and torque, and the limits they were held to)."""

    centre: tuple[float, float]
    base_hz: float
    duration_s: float
    a: np.ndarray
    b: np.ndarray
    metrics: dict[str, float]
    seed: int = 0

    def sample(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, q̇, q̈), each (n, 2) [m, m/s, m/s²], at the times ``t`` (n,) [s] (held at rest after the end)."""
        t = np.clip(np.asarray(t, float), 0.0, self.duration_s)
        q, qd, qdd = _series(np.asarray(self.a), np.asarray(self.b), 2 * np.pi * self.base_hz, t, np)
        return q + np.asarray(self.centre)[None, :], qd, qdd

    def to_dict(self) -> dict[str, Any]:
        return {"centre_m": list(self.centre), "base_hz": self.base_hz, "duration_s": self.duration_s,
                "harmonics": int(self.a.shape[1]), "seed": self.seed,
                "a_m": np.asarray(self.a).tolist(), "b_m": np.asarray(self.b).tolist(),
                "parametrisation": "q(t) = c + sum_h a_h sin(h w t) + b_h (cos(h w t) - 1), w = 2 pi f0",
                "criterion": "condition number of the column-scaled regressor of the estimated parameters",
                "metrics": dict(self.metrics)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Excitation:
        return cls(tuple(d["centre_m"]), float(d["base_hz"]), float(d["duration_s"]),  # type: ignore[arg-type]
                   np.asarray(d["a_m"], float), np.asarray(d["b_m"], float), dict(d.get("metrics", {})),
                   int(d.get("seed", 0)))


def _series(a: Any, b: Any, w: float, t: Any, xp: Any) -> tuple[Any, Any, Any]:
    """Σ_h a_h sin(hωt) + b_h (cos(hωt) − 1) and its two derivatives, (n, 2) each."""
    h = xp.arange(1, a.shape[1] + 1, dtype=float)
    ph = t[:, None] * (h * w)[None, :]  # (n, H)
    s, c = xp.sin(ph), xp.cos(ph)
    hw = (h * w)[None, :]
    q = s @ a.T + (c - 1.0) @ b.T
    qd = (c * hw) @ a.T - (s * hw) @ b.T
    qdd = -(s * hw**2) @ a.T - (c * hw**2) @ b.T
    return q, qd, qdd


def _full(z: Any, harmonics: int, xp: Any) -> tuple[Any, Any]:
    """(a, b) (2, H) from the free coefficients z (2·2(H−1),), with the rest-at-the-ends constraints."""
    m = harmonics - 1
    z = z.reshape(2, 2, m)
    h = xp.arange(2, harmonics + 1, dtype=float)
    a_rest, b_rest = z[:, 0, :], z[:, 1, :]
    a1 = -(a_rest @ h)
    b1 = -(b_rest @ h**2)
    return (xp.concatenate([a1[:, None], a_rest], axis=1), xp.concatenate([b1[:, None], b_rest], axis=1))


def region_radius(region: Any, centre: tuple[float, float], step_m: float = 1e-3, n_angles: int = 180,
                  r_max: float = 0.2) -> float:
    """The radius [m] of the largest disc about ``centre`` whose sampled boundary circles (every ``step_m``,
    ``n_angles`` points each) lie in ``region`` (an object with ``contains(x, y)``)."""
    ang = np.linspace(0.0, 2 * np.pi, n_angles, endpoint=False)
    cx, cy = float(centre[0]), float(centre[1])
    if not region.contains(cx, cy):
        return 0.0
    r = 0.0
    while r + step_m <= r_max:
        rr = r + step_m
        if not all(region.contains(cx + rr * math.cos(a), cy + rr * math.sin(a)) for a in ang):
            break
        r = rr
    return r


def _scales(pi0: np.ndarray, free: tuple[int, ...]) -> np.ndarray:
    """Typical magnitudes of the free parameters (the prior, floored: payload 0.1 kg, inertia 1e-3 kg·m²,
    viscous 5e-3 N·m·s/rad, Coulomb 0.02 N·m)."""
    floors = {"kg": 0.1, "kg·m²": 1e-3, "N·m·s/rad": 5e-3, "N·m": 0.02, "kg·m": 0.01}
    return np.array([max(abs(float(pi0[j])), floors[reg.PARAM_UNITS[j]]) for j in free])


@functools.lru_cache(maxsize=8)
def _objective(harmonics: int, n_samples: int, free: tuple[int, ...]) -> Any:
    def fn(z: Any, robot: RobotParams, pi0: Any, scale: Any, centre: Any, w: Any, lim: Any) -> Any:
        a, b = _full(z, harmonics, jnp)
        t = jnp.arange(n_samples) / n_samples * (2 * jnp.pi / w)
        q, qd, qdd = _series(a, b, w, t, jnp)
        q = q + centre[None, :]
        ys = jax.vmap(lambda x, v, acc: reg.regressor(robot, x, v, acc, 0.05))(q, qd, qdd)  # (n, 2, 28)
        yf = ys[:, :, jnp.asarray(free)].reshape(-1, len(free)) * scale[None, :]
        yf = yf * (1.0 / jnp.sqrt(yf.shape[0]))
        ev = jnp.linalg.eigvalsh(yf.T @ yf)
        log_cond = 0.5 * (jnp.log(ev[-1]) - jnp.log(jnp.maximum(ev[0], 1e-300)))
        radius, vmax, amax, tmax = lim[0], lim[1], lim[2], lim[3]
        force = jnp.einsum("nij,j->ni", ys, pi0)

        def tau_of(x: Any, f: Any) -> Any:
            return mj.min_norm_distribution(mj.jacobian_active(robot, x), f)

        tau = jax.vmap(tau_of)(q, force)
        relu2 = lambda x: jnp.mean(jnp.maximum(x, 0.0) ** 2)  # noqa: E731
        # squared norms (finite gradients at rest, where the norms are 0)
        pen = (relu2(jnp.sum((q - centre[None, :]) ** 2, axis=1) / radius**2 - 1.0)
               + relu2(jnp.sum(qd**2, axis=1) / vmax**2 - 1.0)
               + relu2(jnp.sum(qdd**2, axis=1) / amax**2 - 1.0)
               + relu2(tau**2 / tmax**2 - 1.0))
        return log_cond + 1e4 * pen, (log_cond, pen)

    return jax.jit(jax.value_and_grad(fn, has_aux=True)), jax.jit(fn)


def design(robot_prior: RobotParams, pi0: np.ndarray, centre: tuple[float, float], region: Any,
           speed_limit: float, torque_limit: float, spec: ExcitationSpec = ExcitationSpec(),
           free: tuple[str, ...] | None = None) -> Excitation:
    """Design the excitation about ``centre`` (module docstring).

    Args:
        robot_prior: the geometry (and gravity) of the robot.
        pi0: (28,) the prior standard parameters (:func:`redpar.identify.regressor.standard_parameters`), for
            the torque limit check and the column scales.
        centre: the start (and end) pose [m]; must lie inside ``region`` with ``spec.margin_m`` to spare.
        region: the artifact's workspace region (``contains(x, y)``).
        speed_limit: the task speed limit [m/s] (the artifact's); torque_limit: the smallest joint torque
            limit [N·m].
        free: names of the parameters to be identified (default
            :data:`~redpar.identify.estimate.DEFAULT_FREE`).

    Raises :class:`~redpar.errors.InvalidInputError` when the centre has no room in the region, or the optimum
    violates a limit on the 1 kHz grid.
    """
    from .estimate import DEFAULT_FREE

    names = DEFAULT_FREE if free is None else free
    idx = tuple(reg.param_index(n) for n in names)
    r_reg = region_radius(region, centre)
    radius = min(r_reg - spec.margin_m, spec.max_radius_m)
    if radius < 0.005:
        raise InvalidInputError(
            f"the start pose ({centre[0]:.4f}, {centre[1]:.4f}) m has only {max(r_reg, 0) * 1e3:.1f} mm to "
            f"the region's edge; an excitation needs {spec.margin_m * 1e3 + 5:.0f} mm (move the start pose "
            f"inwards)")
    vmax = spec.speed_fraction * float(speed_limit)
    tmax = spec.torque_fraction * float(torque_limit)
    w = 2 * np.pi * spec.base_hz
    vg, f = _objective(spec.harmonics, spec.design_samples, idx)
    pi0 = np.asarray(pi0, float)
    args = (robot_prior, jnp.asarray(pi0), jnp.asarray(_scales(pi0, idx)), jnp.asarray(centre, float),
            jnp.asarray(w), jnp.asarray([radius, vmax, spec.max_accel, tmax]))
    rng = np.random.default_rng(spec.seed)
    hs = np.arange(2, spec.harmonics + 1, dtype=float)
    best: tuple[float, np.ndarray] | None = None
    for _ in range(spec.restarts):
        z0 = rng.standard_normal((2, 2, spec.harmonics - 1)) * (0.25 * radius / hs**2)[None, None, :]

        def fun(z: np.ndarray) -> tuple[float, np.ndarray]:
            (v, _aux), g = vg(jnp.asarray(z), *args)
            return float(v), np.asarray(g, float)

        res = scipy.optimize.minimize(fun, z0.ravel(), jac=True, method="L-BFGS-B",
                                      options={"maxiter": 150})
        if np.isfinite(res.fun) and (best is None or res.fun < best[0]):
            best = (float(res.fun), np.asarray(res.x))
    if best is None:
        raise InvalidInputError("the excitation design failed: no finite criterion from any start")
    z = best[1]
    _, (log_cond, pen) = f(jnp.asarray(z), *args)
    a, b = _full(z, spec.harmonics, np)
    exc = Excitation((float(centre[0]), float(centre[1])), float(spec.base_hz), float(spec.duration_s), a, b,
                     {}, spec.seed)
    metrics = _check(exc, robot_prior, pi0, region, radius, vmax, spec.max_accel, tmax)
    metrics.update({"condition_number": float(np.exp(log_cond)), "penalty": float(pen),
                    "radius_limit_m": radius, "speed_limit_m_s": vmax, "accel_limit_m_s2": spec.max_accel,
                    "torque_limit_nm": tmax})
    return dataclasses.replace(exc, metrics=metrics)


@functools.lru_cache(maxsize=1)
def _min_norm_batch() -> Any:
    """Jitted τ = J(JᵀJ)⁻¹F over a batch of poses (n, 2) and forces (n, 2)."""
    return jax.jit(jax.vmap(lambda r, x, f: mj.min_norm_distribution(mj.jacobian_active(r, x), f),
                            in_axes=(None, 0, 0)))


def _check(exc: Excitation, robot: RobotParams, pi0: np.ndarray, region: Any, radius: float, vmax: float,
           amax: float, tmax: float) -> dict[str, float]:
    """Peak excursion, speed, acceleration and torque on the 1 kHz grid of one period; raise if a limit (with
    2 % slack for the design grid's coarseness) or the region is violated."""
    n = int(round(1000.0 / exc.base_hz))
    t = np.arange(n) * 1e-3
    q, qd, qdd = exc.sample(t)
    force = reg.task_force_batch(robot, pi0, q, qd, qdd)
    tau = np.asarray(_min_norm_batch()(robot, jnp.asarray(q), jnp.asarray(force)))
    m = {"max_excursion_m": float(np.max(np.linalg.norm(q - np.asarray(exc.centre), axis=1))),
         "max_speed_m_s": float(np.max(np.linalg.norm(qd, axis=1))),
         "max_accel_m_s2": float(np.max(np.linalg.norm(qdd, axis=1))),
         "max_torque_nm": float(np.max(np.abs(tau)))}
    for key, lim, what in (("max_excursion_m", radius, "excursion"), ("max_speed_m_s", vmax, "speed"),
                           ("max_accel_m_s2", amax, "acceleration"), ("max_torque_nm", tmax, "torque")):
        if m[key] > 1.02 * lim:
            raise InvalidInputError(f"the excitation design violates its {what} limit: {m[key]:.4g} > "
                                    f"{lim:.4g} (try fewer harmonics or a lower base frequency)")
    outside = [i for i in range(0, n, 10) if not region.contains(float(q[i, 0]), float(q[i, 1]))]
    if outside:
        raise InvalidInputError(f"the excitation leaves the region at t = {t[outside[0]]:.3f} s")
    return m
