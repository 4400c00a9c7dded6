"""Scalar (plain-Python ``math``) mirror of the task-space model and the SMC law, for the 1 kHz loop.

No JAX, no NumPy arrays: at three arms and two task coordinates, closed-form arithmetic on Python floats is
faster than dispatching tiny arrays.  The dynamics are those of :mod:`redpar._dynamics` in the same
formulation — each arm's block in its absolute angles φ_i = (θ_i, ψ_i), ψ_i = θ_i + α_i (docs/model.md §4):

- per arm, the geometry of :func:`redpar._kinematics.arm_geometry` (v_i, u_i, sin α_i, cos α_i from one square
  root and one reciprocal), the rows J_i = u_i/(l1 sin α_i) and J_ψ,i = −v_i/(l2 sin α_i) (eq. (13));
- the constants a1 = m1 lc1² + I1 + m2 l1² + I_act, a2 = m2 lc2² + I2, b = m2 l1 lc2 (M_φ = [[a1, b cos α],
  [b cos α, a2]]), g_t = m1 lc1 + m2 l1, g_p = m2 lc2 (N_φ = (−g_t v⊥·g, −g_p u⊥·g));
- Ĉ's action on a vector w without forming Ĉ: M_φ Ẇ_φ w + C_φ Ŵ_φ w with Ẇ_φ w = ((l1 cos α θ̇θ̇_w + l2
  ψ̇ψ̇_w)/(l1 sin α), −(l1 θ̇θ̇_w + l2 cos α ψ̇ψ̇_w)/(l2 sin α)) and C_φ = b sin α [[0, −ψ̇], [θ̇, 0]];
- the end-effector point mass m_e I in M̂ and −m_e g in N̂.

It is the same algebra as :func:`redpar._dynamics.dynamics_action` term by term (the products are grouped per
arm: M_φ(Ẇ_φ q̇_r + Ŵ_φ q̈_r) is one matrix–vector product), and ``tests/test_deploy_controller.py`` checks
:meth:`ScalarModel.smc_torque` against :func:`redpar.control.smc_force` +
:func:`redpar.model_jax.min_norm_distribution` to 1e-12 (relative to the size of the terms) over random
poses, velocities, references, gains and robots (actuator inertia, end-effector mass, gravity).  The C
kernel of the tick (``redpar/deploy/_tick.c``) performs the same operations in the same order and is
checked against this mirror bit for bit.

Frames and units are those of :mod:`redpar.model_jax`: q = (x, y) [m] in the world frame, θ_i [rad] from
+x, α_i relative elbow angles, torques [N·m] at the joints.

- :meth:`ScalarModel.forward_kinematics` — eqs. (3)–(5): C is the circumcentre of B1 B2 B3, plus the
  closure residual ‖C − B_i‖ − l2 (docs/model.md §2) that detects an encoder fault.
- :meth:`ScalarModel.inverse_kinematics` — eqs. (6)–(9), algebraic (as :func:`redpar.kernels.arm_geometry`).
- :meth:`ScalarModel.smc_torque` — the SMC law (26) with tanh(β·) and a moving reference (q_d, q̇_d, q̈_d):
  e = q − q_d, ė = q̇ − q̇_d, s = Λe + ė, q̇_r = q̇_d − Λe, q̈_r = q̈_d − Λė, Jᵀτ = M̂ q̈_r + Ĉ q̇_r + N̂ −
  K tanh(βs), then the minimum-norm distribution τ = J(JᵀJ)⁻¹F (17)–(18).  A set point is the reference
  at rest (q̇_d = q̈_d = 0), where this is exactly (26).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from ..params import RobotParams

__all__ = ["SMCTorque", "ScalarModel", "TickGains", "TickTarget"]


class TickGains(NamedTuple):
    """The SMC gains as floats, per task axis: Λ [1/s], K [N], β [s/m].  Built once from the artifact's
    :class:`~redpar.params.SMCGains` (:meth:`from_gains`), not per tick."""

    lam1: float
    lam2: float
    k1: float
    k2: float
    beta1: float
    beta2: float

    @classmethod
    def from_gains(cls, gains: Any) -> TickGains:
        """From an :class:`~redpar.params.SMCGains` (leaves (2,))."""
        lam, k, beta = (np.asarray(v, float) for v in (gains.lam, gains.k, gains.beta))
        return cls(float(lam[0]), float(lam[1]), float(k[0]), float(k[1]), float(beta[0]), float(beta[1]))


class TickTarget(NamedTuple):
    """The reference the law follows, world frame: q_d (x, y) [m], q̇_d (vx, vy) [m/s] and q̈_d (ax, ay)
    [m/s²].  A set point is the reference at rest: ``TickTarget(x, y)``."""

    x: float
    y: float
    vx: float = 0.0
    vy: float = 0.0
    ax: float = 0.0
    ay: float = 0.0


#: ``_record(SMCTorque, values)`` builds the record from a tuple without the Python-level ``__new__`` of a
#: NamedTuple (the tick's hot path: about half the cost).
_record = tuple.__new__


class SMCTorque(NamedTuple):
    """What :meth:`ScalarModel.smc_torque` returns: joint torques τ (3) [N·m], the task force F = Jᵀτ [N],
    the sliding variable s [m/s] and the serial-singularity margin min_i |sin α_i|."""

    tau1: float
    tau2: float
    tau3: float
    fx: float
    fy: float
    s1: float
    s2: float
    min_sin: float


def _inv(v: float) -> float:
    """1/v with IEEE semantics (±inf at ±0), as the C kernel's division: a singular pose gives a non-finite
    torque (the tick's FAULT guard) instead of an exception."""
    return 1.0 / v if v != 0.0 else math.copysign(math.inf, v)


def _sqrt(v: float) -> float:
    """√v, NaN below 0 (IEEE, as the C kernel's ``sqrt``) instead of an exception."""
    return math.sqrt(v) if v >= 0.0 else math.nan


class ScalarModel:
    """The robot's kinematics and the SMC law on Python floats.

    Built once from a concrete :class:`~redpar.params.RobotParams` (the model the controller believes,
    including its ``actuator_inertia``); all parameters become float attributes (:meth:`constants` lists the
    ones the law uses, in the C kernel's order).  Methods take and return floats or tuples of floats.
    """

    def __init__(self, robot: RobotParams) -> None:
        b = np.asarray(robot.base_positions, dtype=float)
        self.ax = tuple(float(v) for v in b[:, 0])
        self.ay = tuple(float(v) for v in b[:, 1])
        self.l1 = float(robot.proximal_length)
        self.l2 = float(robot.distal_length)
        self.mode = tuple(float(s) for s in np.broadcast_to(np.asarray(robot.working_mode, float), (3,)))

        def arms(v: Any) -> tuple[float, float, float]:
            a = np.broadcast_to(np.asarray(v, float), (3,))
            return float(a[0]), float(a[1]), float(a[2])

        m1, lc1, i1 = (np.asarray(v, float) for v in (robot.proximal_mass, robot.proximal_com,
                                                      robot.proximal_inertia))
        m2, lc2, i2 = (np.asarray(v, float) for v in (robot.distal_mass, robot.distal_com,
                                                      robot.distal_inertia))
        l1 = self.l1
        # the absolute-angle constants of redpar._dynamics.arm_constants (same expressions, same order)
        self.a1 = arms(m1 * lc1**2 + i1 + m2 * l1**2 + np.asarray(robot.actuator_inertia, float))
        self.a2 = arms(m2 * lc2**2 + i2)
        self.b = arms(m2 * l1 * lc2)
        self.g_t = arms(m1 * lc1 + m2 * l1)
        self.g_p = arms(m2 * lc2)
        self.me = float(robot.end_effector_mass)
        g = np.asarray(robot.gravity, float)
        self.gx, self.gy = float(g[0]), float(g[1])
        self.has_gravity = bool(self.gx != 0.0 or self.gy != 0.0)
        self.c_l = l1**2 - self.l2**2
        self.half_il1 = 0.5 / l1
        self.il1 = 1.0 / l1
        self.il2 = 1.0 / self.l2
        #: per-arm constants, unpacked in one step per arm in the hot loop
        self._arms = tuple(zip(self.ax, self.ay, self.mode, self.a1, self.a2, self.b, self.g_t, self.g_p,
                               strict=True))
        self._jrows = [0.0] * 6  # J (3, 2) column-major scratch (preallocated)

    def constants(self) -> tuple[float, ...]:
        """The law's constants as one flat tuple (what the C kernel is configured with): per arm i = 1..3
        (A_x, A_y, s, a1, a2, b, g_t, g_p), then l1, l2, 1/l1, 1/l2, l1² − l2², 0.5/l1, m_e, g_x, g_y."""
        per_arm = tuple(v for arm in self._arms for v in arm)
        return (*per_arm, self.l1, self.l2, self.il1, self.il2, self.c_l, self.half_il1, self.me,
                self.gx, self.gy)

    # ------------------------------------------------------------------ kinematics
    def forward_kinematics(self, t1: float, t2: float, t3: float) -> tuple[float, float, float, float]:
        """(x, y, D, r): the circumcentre of the elbows (eqs. (3)–(5)), the determinant D (0 when the
        elbows are collinear: no solution, x = y = 0 and r = inf returned) and the closure residual
        r = |‖C − B_1‖ − l2| [m] (C is the circumcentre, so ‖C − B_i‖ is the same for every elbow up to
        rounding: one distance gives max_i |‖C − B_i‖ − l2|)."""
        l1 = self.l1
        ax, ay = self.ax, self.ay
        x1 = ax[0] + l1 * math.cos(t1)
        y1 = ay[0] + l1 * math.sin(t1)
        x2 = ax[1] + l1 * math.cos(t2)
        y2 = ay[1] + l1 * math.sin(t2)
        x3 = ax[2] + l1 * math.cos(t3)
        y3 = ay[2] + l1 * math.sin(t3)
        den = 2.0 * (x1 * (y2 - y3) + x2 * (y3 - y1) + x3 * (y1 - y2))
        if den == 0.0:
            return 0.0, 0.0, 0.0, math.inf
        n1 = x1 * x1 + y1 * y1
        n2 = x2 * x2 + y2 * y2
        n3 = x3 * x3 + y3 * y3
        x = (n1 * (y2 - y3) + n2 * (y3 - y1) + n3 * (y1 - y2)) / den
        y = (n1 * (x3 - x2) + n2 * (x1 - x3) + n3 * (x2 - x1)) / den
        dx = x - x1
        dy = y - y1
        return x, y, den, abs(math.sqrt(dx * dx + dy * dy) - self.l2)

    def inverse_kinematics(self, x: float, y: float) -> tuple[float, float, float]:
        """θ_i = atan2 of the proximal unit vector v_i (eqs. (6)–(8)), in the working mode; NaN where the pose
        is out of reach of an arm (callers check :meth:`reachable` first)."""
        out = []
        l1, cl = self.l1, self.c_l
        for i in range(3):
            rx = x - self.ax[i]
            ry = y - self.ay[i]
            d2 = rx * rx + ry * ry
            d = math.sqrt(d2)
            cg = (d2 + cl) / (2.0 * l1 * d)
            sg = self.mode[i] * math.sqrt(1.0 - cg * cg) if abs(cg) <= 1.0 else math.nan
            ex = rx / d
            ey = ry / d
            out.append(math.atan2(cg * ey + sg * ex, cg * ex - sg * ey))
        return out[0], out[1], out[2]

    def reachable(self, x: float, y: float, margin: float = 0.0) -> bool:
        """|l1 − l2| + margin < d_i < l1 + l2 − margin for every arm (as ``model_jax.reachable``)."""
        lo = abs(self.l1 - self.l2) + margin
        hi = self.l1 + self.l2 - margin
        for i in range(3):
            d = math.hypot(x - self.ax[i], y - self.ay[i])
            if not (lo < d < hi):
                return False
        return True

    def min_sin_alpha(self, t1: float, t2: float, t3: float, x: float, y: float) -> float:
        """The serial-singularity margin min_i |sin α_i| from the measured joint angles θ (3,) [rad] and the
        end point (x, y) [m]: sin α_i = v_i × u_i with v_i = (cos θ_i, sin θ_i), u_i = (C − B_i)/l2."""
        l1, il2 = self.l1, self.il2
        msin = math.inf
        for th, axi, ayi in zip((t1, t2, t3), self.ax, self.ay, strict=True):
            c, s = math.cos(th), math.sin(th)
            sa = (c * (y - ayi - l1 * s) - s * (x - axi - l1 * c)) * il2
            sa = -sa if sa < 0.0 else sa
            if sa < msin:
                msin = sa
        return msin

    # ------------------------------------------------------------------ control
    def smc_torque(self, x: float, y: float, vx: float, vy: float, gains: TickGains,
                   target: TickTarget) -> SMCTorque:
        """SMC (26) with tanh(β·) following the reference ``target``, distributed by minimum norm (17)–(18).

        Args:
            x, y: end point [m]; vx, vy: its velocity [m/s] (the estimate).
            gains: the per-axis gains (:class:`TickGains`).
            target: the reference (q_d, q̇_d, q̈_d) (:class:`TickTarget`; a set point is at rest).

        Returns:
            :class:`SMCTorque`: joint torques [N·m], the task force Jᵀτ [N], the sliding variable [m/s]
            and the serial-singularity margin min_i |sin α_i| at (x, y).  Non-finite when the pose is
            unreachable or singular (the loop's guards catch that before the torque is used).
        """
        lam1, lam2, k1, k2, b1, b2 = gains
        xd, yd, vxd, vyd, axd, ayd = target
        ex = x - xd
        ey = y - yd
        edx = vx - vxd
        edy = vy - vyd
        s1 = lam1 * ex + edx
        s2 = lam2 * ey + edy
        # q̇_r = q̇_d − Λe (the vector Ĉ acts on) and q̈_r = q̈_d − Λė (the one M̂ acts on)
        wx = vxd - lam1 * ex
        wy = vyd - lam2 * ey
        rax = axd - lam1 * edx
        ray = ayd - lam2 * edy
        l1 = self.l1
        l2 = self.l2
        il1 = self.il1
        il2 = self.il2
        cl = self.c_l
        h2l1 = self.half_il1
        gx = self.gx
        gy = self.gy
        has_g = self.has_gravity
        fx = 0.0
        fy = 0.0
        g00 = 0.0
        g01 = 0.0
        g11 = 0.0
        jrows = self._jrows
        min_sin = math.inf
        i = 0
        for axi, ayi, mode, a1, a2, b, g_t, g_p in self._arms:
            # the geometry of _kinematics.arm_geometry
            rx = x - axi
            ry = y - ayi
            d2 = rx * rx + ry * ry
            inv_d2 = _inv(d2)
            cg = (d2 + cl) * h2l1 * inv_d2  # cos γ / d
            sg = mode * _sqrt(inv_d2 - cg * cg)  # s sin γ / d
            vvx = cg * rx - sg * ry  # v = cos γ e + s sin γ e⊥
            vvy = cg * ry + sg * rx
            uux = (rx - l1 * vvx) * il2  # u = (C − A − l1 v)/l2
            uuy = (ry - l1 * vvy) * il2
            sa = -sg * d2 * il2  # sin α = v × u
            ca = (cg * d2 - l1) * il2  # cos α = v · u
            asa = sa if sa >= 0.0 else -sa
            if asa < min_sin:
                min_sin = asa
            inv_s = _inv(sa)
            # the rows of Ŵ_φ (eq. (13)): J_i = u_i kt, J_ψ,i = v_i kp
            kt = inv_s * il1
            kp = -inv_s * il2
            jx = uux * kt
            jy = uuy * kt
            px = vvx * kp
            py = vvy * kp
            jrows[i] = jx
            jrows[i + 3] = jy
            i += 1
            g00 += jx * jx
            g01 += jx * jy
            g11 += jy * jy
            # absolute-angle rates along q̇ and along q̇_r; M_φ q̈_r's rates along q̈_r
            th_d = jx * vx + jy * vy
            ps_d = px * vx + py * vy
            th_w = jx * wx + jy * wy
            ps_w = px * wx + py * wy
            th_a = jx * rax + jy * ray
            ps_a = px * rax + py * ray
            # Ẇ_φ q̇_r along q̇ (the closure's second derivative)
            tt = th_d * th_w
            pp = ps_d * ps_w
            jdw = (l1 * ca * tt + l2 * pp) * kt
            pdw = (l1 * tt + l2 * ca * pp) * kp
            # M_φ (Ẇ_φ q̇_r + Ŵ_φ q̈_r) + C_φ Ŵ_φ q̇_r (+ N_φ), C_φ = b sin α [[0, −ψ̇], [θ̇, 0]]
            bc = b * ca
            bs = b * sa
            ut = jdw + th_a
            up = pdw + ps_a
            bt = a1 * ut + bc * up - bs * ps_d * ps_w
            bp = bc * ut + a2 * up + bs * th_d * th_w
            if has_g:
                bt -= g_t * (vvx * gy - vvy * gx)
                bp -= g_p * (uux * gy - uuy * gx)
            fx += jx * bt + px * bp
            fy += jy * bt + py * bp
        me = self.me
        if me != 0.0:  # the end-effector point mass: m_e q̈_r − m_e g
            fx += me * rax - me * gx
            fy += me * ray - me * gy
        fx -= k1 * math.tanh(b1 * s1)
        fy -= k2 * math.tanh(b2 * s2)
        # τ = J (JᵀJ)⁻¹ F by Cramer's rule (_numerics.solve2)
        inv_det = _inv(g00 * g11 - g01 * g01)
        q0 = (g11 * fx - g01 * fy) * inv_det
        q1 = (g00 * fy - g01 * fx) * inv_det
        j = jrows
        t1 = j[0] * q0 + j[3] * q1
        t2 = j[1] * q0 + j[4] * q1
        t3 = j[2] * q0 + j[5] * q1
        return _record(SMCTorque, (t1, t2, t3, fx, fy, s1, s2, min_sin))
