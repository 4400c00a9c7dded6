"""The per-tick trajectory-tracking controller of ``redpar excite``: PD + model feedforward, no JAX per tick.

Law (task space, distributed by minimum norm like the SMC, eqs. (17)–(18)):

    τ_k = τ_ff,k + G_k [K_p (q_d,k − q̂_k) + K_v (q̇_d,k − q̂̇_k)],

- τ_ff,k = J(JᵀJ)⁻¹ [M̂ q̈_d + Ĉ q̇_d + N̂ + Jᵀ f(J q̇_d)] at the reference (q_d, q̇_d, q̈_d) of tick k: the
  computed-torque feedforward of the *prior* model (the artifact's robot plus the drive's reflected rotor
  inertia, and the prior friction with the smooth sign tanh(ω/ω₀)) —
  :func:`redpar.model_jax.inverse_dynamics`'s terms, evaluated by :func:`redpar.identify.regressor.task_force`
  of the prior standard parameters;
- G_k = J(JᵀJ)⁻¹ at q_d,k (3×2): the feedback force is distributed at the reference pose, which the end point
  follows to a fraction of a millimetre (the Jacobian changes by ≈ ‖∂J/∂q‖·‖e‖, 1e-3 relative).

Both are precomputed for every tick before the run (``jax`` vmapped, once) and stored as tuples of Python
floats, so the tick is a lookup and a dozen multiplications.  Estimation (counts → θ → q, the filtered
velocity), the guards (closure residual, region, speed, singularity margin, finiteness), the torque limits and
the DAC codes are those of :class:`~redpar.deploy.controller.TickController`, which this class extends.
After the trajectory's end the reference holds its last sample (at rest at the start pose).

Logged fields as the SMC's, except ``s1, s2``: the tracking error e = q_d − q̂ [m].
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from .. import model_jax as mj
from ..deploy.artifact import ControllerArtifact, RigRun
from ..deploy.controller import TickController
from ..errors import InvalidInputError
from ..params import FrictionParams, PlantParams
from . import regressor as reg
from .excitation import Excitation

__all__ = ["DEFAULT_KP", "DEFAULT_KV", "TrackingController", "reference_table"]

#: Task-space PD gains [N/m], [N·s/m]: with the moving mass m̂ ≈ 0.3–0.5 kg a natural frequency of ≈ 30 rad/s
#: and a damping ratio ≈ 0.8, far inside the 1 kHz loop's limits with the 100 Hz velocity filter.
DEFAULT_KP = 400.0
DEFAULT_KV = 20.0


def reference_table(art: ControllerArtifact | RigRun, exc: Excitation,
    friction: FrictionParams) -> list[tuple]:
    """Per tick k = 0..N (N = duration / period): (x_d, y_d, ẋ_d, ẏ_d, τ_ff1..3, G (3×2) row-major).

    The prior model: ``art.robot`` with the reflected rotor inertia of ``art.drive`` and ``friction``.
    """
    period = art.sample_period
    n = int(round(exc.duration_s / period))
    t = np.arange(n + 1) * period
    q, qd, qdd = exc.sample(t)
    pi0 = reg.standard_parameters(art.robot, art.drive, friction)
    force = reg.task_force_batch(art.robot, pi0, q, qd, qdd, float(friction.smoothing_velocity))

    def one(r: object, x: jax.Array, f: jax.Array) -> tuple[jax.Array, jax.Array]:
        jac = mj.jacobian_active(r, x)  # type: ignore[arg-type]
        g = jac @ jnp.linalg.inv(jac.T @ jac)
        return g @ f, g

    tau, g = jax.jit(jax.vmap(one, in_axes=(None, 0, 0)))(art.robot, jnp.asarray(q), jnp.asarray(force))
    tau, g = np.asarray(tau), np.asarray(g).reshape(-1, 6)
    table = np.column_stack([q, qd, tau, g])
    if not np.all(np.isfinite(table)):
        raise InvalidInputError("the excitation's reference passes a singular pose (non-finite feedforward)")
    return [tuple(float(v) for v in row) for row in table]


class TrackingController(TickController):
    """PD + feedforward tracking of an :class:`~redpar.identify.excitation.Excitation` (module docstring).

    Args:
        art: the rig to run on (:class:`~redpar.deploy.artifact.RigRun`: robot, drive calibration, limits,
            region, velocity filter), or an artifact (its SMC gains are not used).
        exc: the trajectory; its start pose should be where the robot is when the loop starts.
        friction: the prior friction for the feedforward (default :class:`~redpar.params.FrictionParams`).
        kp, kv: task-space PD gains [N/m], [N·s/m].
    """

    def __init__(self, art: ControllerArtifact | RigRun, exc: Excitation,
        friction: FrictionParams | None = None,
                 kp: float = DEFAULT_KP, kv: float = DEFAULT_KV) -> None:
        if not (kp > 0 and kv >= 0 and math.isfinite(kp) and math.isfinite(kv)):
            raise InvalidInputError(f"tracking gains must be kp > 0, kv >= 0, got {kp}, {kv}")
        self.excitation = exc
        self.kp = float(kp)
        self.kv = float(kv)
        self.prior_friction = FrictionParams() if friction is None else friction
        self.prior_model = PlantParams(art.drive, self.prior_friction).robot(art.robot)
        self.table = reference_table(art, exc, self.prior_friction)
        self.n_ref = len(self.table) - 1
        self.period = art.sample_period
        super().__init__(art)

    def _gains_at(self, table: object) -> tuple[float, ...]:
        """No SMC gains in the reference rows: the tracker's law is its own PD + feedforward (a rig run
        carries no gains)."""
        return (0.0,) * 6

    def reset(self) -> None:
        super().reset()
        self.t = -self.period  # the loop's first dt is one period: the first tick is t = 0
        self.k_ref = 0

    def step(self, r1: int, r2: int, r3: int, dt: float) -> int:
        """One tick (see :meth:`TickController.step`): the reference sample is the one of the time elapsed
        since the first tick (the sum of ``dt``), so a late tick tracks the reference of its real time."""
        self.t += dt
        k = int(self.t / self.period + 0.5)
        self.k_ref = 0 if k < 0 else (self.n_ref if k > self.n_ref else k)
        return super().step(r1, r2, r3, dt)

    def command(self) -> tuple[float, float, float]:
        """PD + feedforward at the reference sample of this tick (module docstring); ``s1, s2`` hold the
        tracking error q_d − q̂ [m], ``min_sin`` the serial-singularity margin at the measured pose."""
        x, y, vx, vy = self.x, self.y, self.vx, self.vy
        xd, yd, vxd, vyd, f1, f2, f3, g11, g12, g21, g22, g31, g32 = self.table[self.k_ref]
        self.min_sin = self.model.min_sin_alpha(self.theta1, self.theta2, self.theta3, x, y)
        ex, ey = xd - x, yd - y
        self.s1, self.s2 = ex, ey
        fx = self.kp * ex + self.kv * (vxd - vx)
        fy = self.kp * ey + self.kv * (vyd - vy)
        return f1 + g11 * fx + g12 * fy, f2 + g21 * fx + g22 * fy, f3 + g31 * fx + g32 * fy
