"""Scalar (plain-Python ``math``) mirror of :mod:`redpar.model_jax` and the SMC law, for the 1 kHz loop.

No JAX, no NumPy arrays: at three arms and two task coordinates, closed-form arithmetic on Python floats is
faster than dispatching tiny arrays.  Every formula here is the one of :mod:`redpar.model_jax` (same
algebra, same order of the sums where it matters), and ``tests/test_deploy_controller.py`` checks agreement
with the JAX model and with :func:`redpar.control.smc_force` +
:func:`redpar.model_jax.min_norm_distribution` to 1e-9 over random poses, velocities and gains.  This is
therefore not a second unchecked copy of the model.

Frames and units are those of :mod:`redpar.model_jax`: q = (x, y) [m] in the world frame, θ_i [rad] from
+x, α_i relative elbow angles, torques [N·m] at the joints.

- :meth:`ScalarModel.forward_kinematics` — eqs. (3)–(5): C is the circumcentre of B1 B2 B3, plus the
  closure residuals ‖C − B_i‖ − l2 (docs/model.md §2) that detect an encoder fault.
- :meth:`ScalarModel.inverse_kinematics` — eqs. (6)–(9), algebraic (as :func:`redpar.kernels.arm_geometry`).
- :meth:`ScalarModel.smc_torque` — the SMC law (26) with tanh(β·) for a fixed target, Jᵀτ = M̂ q̈_r + Ĉ
  q̇_r + N̂ − K tanh(βs), q̇_r = −Λe, q̈_r = −Λq̇, e = q − q_d, s = Λe + q̇, then the minimum-norm
  distribution τ = J(JᵀJ)⁻¹F (17)–(18).  M̂ and Ĉ are never formed: their products with q̈_r and q̇_r are
  accumulated arm by arm (M̂ w = Σ_i Ŵ_iᵀ M_i Ŵ_i w, eq. (2)).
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
    """The fixed set point q_d (x, y) [m], world frame."""

    x: float
    y: float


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


class ScalarModel:
    """The robot's kinematics and the SMC law on Python floats.

    Built once from a concrete :class:`~redpar.params.RobotParams` (the model the controller believes); all
    parameters become float attributes.  Methods take and return floats or tuples of floats.
    """

    def __init__(self, robot: RobotParams) -> None:
        b = np.asarray(robot.base_positions, dtype=float)
        self.ax = tuple(float(v) for v in b[:, 0])
        self.ay = tuple(float(v) for v in b[:, 1])
        self.l1 = float(robot.proximal_length)
        self.l2 = float(robot.distal_length)
        self.mode = tuple(float(s) for s in np.asarray(robot.working_mode))
        m1 = np.asarray(robot.proximal_mass, float)
        lc1 = np.asarray(robot.proximal_com, float)
        i1 = np.asarray(robot.proximal_inertia, float)
        m2 = np.asarray(robot.distal_mass, float)
        lc2 = np.asarray(robot.distal_com, float)
        i2 = np.asarray(robot.distal_inertia, float)
        iact = np.asarray(robot.actuator_inertia, float)
        l1 = self.l1
        # M_i entries (eq. (10)): m22 = m2 lc2² + I2; m12 = m22 + m2 l1 lc2 c; m11 = const + 2 m2 l1 lc2 c.
        m22 = m2 * lc2**2 + i2
        self.m22 = tuple(float(v) for v in m22)
        self.mlc = tuple(float(v) for v in m2 * l1 * lc2)  # m2 l1 lc2 (coefficient of cos α, and h)
        self.m11c = tuple(float(v) for v in m1 * lc1**2 + i1 + m2 * l1**2 + m22 + iact)
        self.me = float(robot.end_effector_mass)
        g = np.asarray(robot.gravity, float)
        self.gx, self.gy = float(g[0]), float(g[1])
        self.has_gravity = bool(self.gx != 0.0 or self.gy != 0.0)
        self.na_c = tuple(float(v) for v in m2 * lc2)  # m2 lc2
        self.nt_c = tuple(float(v) for v in m1 * lc1 + m2 * l1)  # m1 lc1 + m2 l1
        self.c_l = l1 * l1 - self.l2 * self.l2
        self.il1 = 1.0 / l1
        self.il2 = 1.0 / self.l2
        self.inv_2l1 = 1.0 / (2.0 * l1)
        #: per-arm constants, unpacked in one step per arm in the hot loop
        self._arms = tuple(zip(self.ax, self.ay, self.mode, self.m22, self.mlc, self.m11c, strict=True))
        self._jrows = [0.0] * 6  # J (3, 2) column-major scratch (preallocated)

    # ------------------------------------------------------------------ kinematics
    def forward_kinematics(self, t1: float, t2: float, t3: float) -> tuple[float, float, float, float]:
        """(x, y, D, r_max): the circumcentre of the elbows (eqs. (3)–(5)), the determinant D (0 when the
        elbows are collinear: no solution, x = y = 0 returned) and max_i |‖C − B_i‖ − l2| [m], the closure
            residual."""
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
        # C is the circumcentre: ‖C − B_i‖ is the same circumradius for every elbow, so one distance gives
        # max_i |‖C − B_i‖ − l2| (the three differ only by rounding)
        return x, y, den, abs(math.hypot(x - x1, y - y1) - self.l2)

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
        """SMC (26) with tanh(β·) for a fixed target, distributed by minimum norm (17)–(18).

        Args:
            x, y: end point [m]; vx, vy: its velocity [m/s] (the estimate).
            gains: the per-axis gains (:class:`TickGains`); target: q_d (:class:`TickTarget`).

        Returns:
            :class:`SMCTorque`: joint torques [N·m], the task force Jᵀτ [N], the sliding variable [m/s]
            and the serial-singularity margin.  NaN when the pose is unreachable or singular (the loop's
            guards catch that before the torque is used).
        """
        lam1, lam2, k1, k2, b1, b2 = gains
        xd, yd = target
        ex = x - xd
        ey = y - yd
        s1 = lam1 * ex + vx
        s2 = lam2 * ey + vy
        # q̇_r = −Λe and q̈_r = −Λq̇
        zx = -lam1 * ex
        zy = -lam2 * ey
        wx = -lam1 * vx
        wy = -lam2 * vy
        l1 = self.l1
        il1 = self.il1
        il2 = self.il2
        cl = self.c_l
        h2l1 = self.inv_2l1
        fx = 0.0
        fy = 0.0
        g00 = 0.0
        g01 = 0.0
        g11 = 0.0
        jrows = self._jrows
        min_sin = math.inf
        has_g = self.has_gravity
        i = 0
        for axi, ayi, mode, m22, mlc, m11c in self._arms:
            rx = x - axi
            ry = y - ayi
            d2 = rx * rx + ry * ry
            d = math.sqrt(d2)
            cg = (d2 + cl) * h2l1 / d  # cos γ_i
            sg = mode * math.sqrt(1.0 - cg * cg)  # s_i sin γ_i
            vvx = (cg * rx - sg * ry) / d  # v_i = cos γ e_i + s_i sin γ e_i⊥
            vvy = (cg * ry + sg * rx) / d
            uux = (rx - l1 * vvx) * il2  # u_i = (C − A_i − l1 v_i)/l2
            uuy = (ry - l1 * vvy) * il2
            sa = vvx * uuy - vvy * uux  # sin α_i = v_i × u_i
            ca = vvx * uux + vvy * uuy  # cos α_i = v_i · u_i
            asa = sa if sa >= 0.0 else -sa
            if asa < min_sin:
                min_sin = asa
            isa = 1.0 / sa
            # J row (13): u_i/(l1 sin α_i); α row of W (14): −(v_i/l2 + u_i/l1)/sin α_i
            jx = uux * il1 * isa
            jy = uuy * il1 * isa
            jax = -(vvx * il2 + uux * il1) * isa
            jay = -(vvy * il2 + uuy * il1) * isa
            jrows[i] = jx
            jrows[i + 3] = jy
            i += 1
            g00 += jx * jx
            g01 += jx * jy
            g11 += jy * jy
            # joint rates along q̇ and (sin α)˙/sin α
            th_d = jx * vx + jy * vy
            al_d = jax * vx + jay * vy
            ps_d = th_d + al_d
            rate = ca * al_d * isa
            # J̇ and J̇_α rows along q̇ (v̇ = θ̇ v⊥, u̇ = ψ̇ u⊥, perp(a) = (−a_y, a_x))
            pu = ps_d * il1 * isa
            jdx = -uuy * pu - jx * rate
            jdy = uux * pu - jy * rate
            tv = th_d * il2 * isa
            jadx = vvy * tv + uuy * pu - jax * rate
            jady = -vvx * tv - uux * pu - jay * rate
            # M_i entries (10) and h = −m2 l1 lc2 sin α
            m12 = m22 + mlc * ca
            m11 = m11c + 2.0 * mlc * ca
            h = -mlc * sa
            # M̂ q̈_r + Ĉ q̇_r, arm i: Ŵ_iᵀ (M_i Ŵ_i w + (M_i Ẇ_i + C_i Ŵ_i) z)
            aw = jx * wx + jy * wy
            bw = jax * wx + jay * wy
            az = jx * zx + jy * zy
            bz = jax * zx + jay * zy
            cj = jdx * zx + jdy * zy
            cja = jadx * zx + jady * zy
            r0 = m11 * (aw + cj) + m12 * (bw + cja) + h * (al_d * az + ps_d * bz)
            r1 = m12 * (aw + cj) + m22 * (bw + cja) - h * th_d * az
            if has_g:  # N̂ = Jᵀ n_θ + J_αᵀ n_α, n from the open chain's potential
                n_a = -self.na_c[i - 1] * (-uuy * self.gx + uux * self.gy)
                r0 += -self.nt_c[i - 1] * (-vvy * self.gx + vvx * self.gy) + n_a
                r1 += n_a
            fx += jx * r0 + jax * r1
            fy += jy * r0 + jay * r1
        me = self.me
        if me != 0.0:
            fx += me * wx
            fy += me * wy
            if has_g:
                fx -= me * self.gx
                fy -= me * self.gy
        fx -= k1 * math.tanh(b1 * s1)
        fy -= k2 * math.tanh(b2 * s2)
        # τ = J (JᵀJ)⁻¹ F by Cramer's rule
        det = g00 * g11 - g01 * g01
        px = (g11 * fx - g01 * fy) / det
        py = (g00 * fy - g01 * fx) / det
        j = jrows
        t1 = j[0] * px + j[3] * py
        t2 = j[1] * px + j[4] * py
        t3 = j[2] * px + j[5] * py
        return _record(SMCTorque, (t1, t2, t3, fx, fy, s1, s2, min_sin))

