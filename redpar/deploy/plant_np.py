"""The simulated board's plant on Python floats: :func:`redpar.sim.plant_step` without JAX.

The simulated board advances its plant on the loop's own thread, inside every read.  A JAX call there costs a
dispatch per tick and runs XLA's thread pool, at normal priority, on the loop's path: under ``--realtime`` a
``SCHED_FIFO`` loop then waits for threads the scheduler ranks below it.  :class:`ScalarPlant` is the same
plant in plain Python arithmetic — no JAX, no NumPy arrays, no thread — for the board's tick.
:mod:`redpar.sim` stays the plant's definition (the closed-loop simulation, tuning, verification);
``tests/test_deploy_plant_np.py`` checks this mirror against :func:`redpar.sim.plant_step` to 1e-9 over seeded
open-loop trajectories in every friction mode and step by step by hypothesis.

What it computes (:func:`redpar.sim.plant_step`, docs/model.md §5): M̂ q̈ = Jᵀ(τ − f(J q̇)) − (Ĉ q̇ + N̂)
(eq. (31)) on the robot with the drive's reflected rotor inertia N²J_m added at the actuated joints, in the
absolute-angle formulation of :mod:`redpar._dynamics` (per arm a1 = m1 lc1² + I1 + m2 l1² + I_act,
a2 = m2 lc2² + I2, b = m2 l1 lc2; the action h = Ĉ(q, q̇) q̇ + N̂ without forming Ĉ), integrated by
``substeps`` classical RK4 steps of h = dt/substeps with the torque held; friction at the actuated joints
``"none"``, ``"smooth"`` (b ω + τ_c tanh(ω/ω₀)) or ``"stick_slip"`` (the task-space Karnopp rule: the plant
sticks — q̇ ← 0, q kept — when the force static friction would need to stop it within the substep lies in
the zonotope {Jᵀf : |f_i| ≤ τ_c,i}; otherwise it slips with τ_c sgn ω, the sign at rest that of the impending
motion).  Saturation is the board's (the amplifier clips the torque before the plant feels it).  The
operations are those of :mod:`redpar._dynamics` and :mod:`redpar.sim` in the same order, so the two agree to
rounding; where a zero would divide, the result is 0 as there (:func:`redpar._numerics.reciprocal`).

Cost (``python -m benchmarks deploy``, ``plant`` section): one nominal board step (2 substeps, 8 model
evaluations) is a few tens of µs of Python — more arithmetic than the compiled step, less than its
dispatch, and nothing beside the calling thread.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["ScalarPlant"]

#: Friction models (as :data:`redpar.sim.FRICTION_MODES`).
MODES = ("smooth", "stick_slip", "none")


def _floats(v: Any, n: int = 3) -> tuple[float, ...]:
    a = np.broadcast_to(np.asarray(v, dtype=float), (n,))
    return tuple(float(x) for x in a)


def _inv(x: float) -> float:
    """1/x, 0 where x == 0 (:func:`redpar._numerics.reciprocal`)."""
    return 1.0 / x if x != 0.0 else 0.0


def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


class ScalarPlant:
    """The plant of :func:`redpar.sim.plant_step` on Python floats (see the module docstring).

    Args:
        robot: the true robot, without rotor inertia (:class:`~redpar.params.RobotParams`, concrete).
        plant: :class:`~redpar.params.PlantParams` (drive: reflected rotor inertia; friction).
        friction_mode: ``"stick_slip"``, ``"smooth"`` or ``"none"``.
    """

    def __init__(self, robot: Any, plant: Any, friction_mode: str = "stick_slip") -> None:
        if friction_mode not in MODES:
            from ..errors import InvalidInputError

            raise InvalidInputError(f"friction_mode must be one of {MODES}, got {friction_mode!r}")
        self.mode = friction_mode
        rob = plant.robot(robot)
        base = np.asarray(rob.base_positions, dtype=float)
        l1, l2 = float(rob.proximal_length), float(rob.distal_length)
        m1, lc1, i1 = (_floats(rob.proximal_mass), _floats(rob.proximal_com), _floats(rob.proximal_inertia))
        m2, lc2, i2 = (_floats(rob.distal_mass), _floats(rob.distal_com), _floats(rob.distal_inertia))
        iact = _floats(rob.actuator_inertia)
        mode = _floats(rob.working_mode)
        self.l1, self.l2 = l1, l2
        self.inv_l1 = 1.0 / l1
        self.inv_l2 = 1.0 / l2
        self.half_inv_l1 = 0.5 / l1
        self.c_l = l1**2 - l2**2
        self.me = float(rob.end_effector_mass)
        g = _floats(rob.gravity, 2)
        self.gx, self.gy = g
        # per arm: A_x, A_y, working mode, a1, a2, b, g_t, g_p (redpar._dynamics.arm_constants)
        self.arms = tuple(
            (
                float(base[i, 0]),
                float(base[i, 1]),
                mode[i],
                m1[i] * lc1[i] ** 2 + i1[i] + m2[i] * l1**2 + iact[i],
                m2[i] * lc2[i] ** 2 + i2[i],
                m2[i] * l1 * lc2[i],
                m1[i] * lc1[i] + m2[i] * l1,
                m2[i] * lc2[i],
            )
            for i in range(3)
        )
        fr = plant.friction
        self.viscous = _floats(fr.viscous)
        self.coulomb = _floats(fr.coulomb)
        self.inv_w0 = 1.0 / float(fr.smoothing_velocity)
        self._jx = [0.0, 0.0, 0.0]
        self._jy = [0.0, 0.0, 0.0]

    # ------------------------------------------------------------------ the model at one state
    def dynamics(self, x: float, y: float, vx: float, vy: float) -> tuple[float, float, float, float, float]:
        """J's columns (into the scratch lists ``self._jx``, ``self._jy``) and (m_xx, m_xy, m_yy, h_x, h_y):
        M̂ [kg] and h = Ĉ(q, q̇) q̇ + N̂ [N] at the state (:func:`redpar._dynamics.dynamics_action` with
        w = q̇, gravity terms included)."""
        l1, l2, il1, il2, hl1, cl = self.l1, self.l2, self.inv_l1, self.inv_l2, self.half_inv_l1, self.c_l
        gx, gy = self.gx, self.gy
        jxs, jys = self._jx, self._jy
        sqrt = math.sqrt
        mxx = mxy = myy = hx = hy = 0.0
        i = 0
        for axi, ayi, wm, a1, a2, b, g_t, g_p in self.arms:
            # arm geometry (redpar._kinematics.arm_geometry)
            rx = x - axi
            ry = y - ayi
            d2 = rx * rx + ry * ry
            inv_d2 = 1.0 / d2 if d2 != 0.0 else 0.0
            cg = (d2 + cl) * hl1 * inv_d2
            r = inv_d2 - cg * cg
            sg = wm * (sqrt(r) if r > 0.0 else 0.0)
            vvx = cg * rx - sg * ry
            vvy = cg * ry + sg * rx
            uux = (rx - l1 * vvx) * il2
            uuy = (ry - l1 * vvy) * il2
            sa = -sg * d2 * il2
            ca = (cg * d2 - l1) * il2
            # rows (redpar._dynamics._rows)
            inv_s = 1.0 / sa if sa != 0.0 else 0.0
            kt = inv_s * il1
            kp = -inv_s * il2
            jx = uux * kt
            jy = uuy * kt
            px = vvx * kp
            py = vvy * kp
            jxs[i] = jx
            jys[i] = jy
            i += 1
            th_d = jx * vx + jy * vy
            ps_d = px * vx + py * vy
            # velocity forces (w = q̇) and gravity
            tt = th_d * th_d
            pp = ps_d * ps_d
            jdw = (l1 * ca * tt + l2 * pp) * kt
            pdw = (l1 * tt + l2 * ca * pp) * kp
            bc = b * ca
            bs = b * sa
            bt = a1 * jdw + bc * pdw - bs * ps_d * ps_d
            bp = bc * jdw + a2 * pdw + bs * th_d * th_d
            bt = bt + -g_t * (vvx * gy - vvy * gx)
            bp = bp + -g_p * (uux * gy - uuy * gx)
            hx += jx * bt + px * bp
            hy += jy * bt + py * bp
            # M̂ (redpar._dynamics._mass)
            r0x = a1 * jx + bc * px
            r0y = a1 * jy + bc * py
            r1x = bc * jx + a2 * px
            r1y = bc * jy + a2 * py
            mxx += jx * r0x + px * r1x
            mxy += jx * r0y + px * r1y
            myy += jy * r0y + py * r1y
        me = self.me
        return mxx + me, mxy, myy + me, hx - me * gx, hy - me * gy

    def _accel(self, x: float, y: float, vx: float, vy: float, t1: float, t2: float, t3: float,
               at_start: bool) -> tuple[float, float, float, float, float, float, float]:
        """(q̈_x, q̈_y, F_a,x, F_a,y, m_xx, m_xy, m_yy) at the state under the held torque
        (:func:`redpar.sim._accel_td`); J stays in the scratch lists."""
        mxx, mxy, myy, hx, hy = self.dynamics(x, y, vx, vy)
        jx, jy = self._jx, self._jy
        jx0, jx1, jx2 = jx
        jy0, jy1, jy2 = jy
        bx = -hx
        by = -hy
        inv_det = _inv(mxx * myy - mxy * mxy)
        mode = self.mode
        if mode == "none":
            rx = jx0 * t1 + jx1 * t2 + jx2 * t3 + bx
            ry = jy0 * t1 + jy1 * t2 + jy2 * t3 + by
            return ((myy * rx - mxy * ry) * inv_det, (mxx * ry - mxy * rx) * inv_det, 0.0, 0.0, mxx, mxy,
                    myy)
        w0 = jx0 * vx + jy0 * vy
        w1 = jx1 * vx + jy1 * vy
        w2 = jx2 * vx + jy2 * vy
        b0, b1, b2 = self.viscous
        n0 = t1 - b0 * w0
        n1 = t2 - b1 * w1
        n2 = t3 - b2 * w2
        fax = jx0 * n0 + jx1 * n1 + jx2 * n2 + bx
        fay = jy0 * n0 + jy1 * n1 + jy2 * n2 + by
        c0, c1, c2 = self.coulomb
        if mode == "smooth":
            iw = self.inv_w0
            d0 = n0 - c0 * math.tanh(w0 * iw)
            d1 = n1 - c1 * math.tanh(w1 * iw)
            d2 = n2 - c2 * math.tanh(w2 * iw)
            rx = jx0 * d0 + jx1 * d1 + jx2 * d2 + bx
            ry = jy0 * d0 + jy1 * d1 + jy2 * d2 + by
            return ((myy * rx - mxy * ry) * inv_det, (mxx * ry - mxy * rx) * inv_det, fax, fay, mxx, mxy,
                    myy)
        if at_start and vx == 0.0 and vy == 0.0:  # at rest: the sign of the impending motion J M̂⁻¹ F_a
            ix = (myy * fax - mxy * fay) * inv_det
            iy = (mxx * fay - mxy * fax) * inv_det
            w0 = jx0 * ix + jy0 * iy
            w1 = jx1 * ix + jy1 * iy
            w2 = jx2 * ix + jy2 * iy
        k0 = c0 * _sign(w0)
        k1 = c1 * _sign(w1)
        k2 = c2 * _sign(w2)
        rx = fax - (jx0 * k0 + jx1 * k1 + jx2 * k2)
        ry = fay - (jy0 * k0 + jy1 * k1 + jy2 * k2)
        return ((myy * rx - mxy * ry) * inv_det, (mxx * ry - mxy * rx) * inv_det, fax, fay, mxx, mxy, myy)

    def _sticks(self, fx: float, fy: float) -> bool:
        """F ∈ {Jᵀf : |f_i| ≤ τ_c,i} (J in the scratch lists; :func:`redpar.sim._capacity_contains`)."""
        jx, jy = self._jx, self._jy
        c0, c1, c2 = self.coulomb
        for k in range(3):
            nx = -jy[k]
            ny = jx[k]
            support = (abs(nx * jx[0] + ny * jy[0]) * c0 + abs(nx * jx[1] + ny * jy[1]) * c1
                       + abs(nx * jx[2] + ny * jy[2]) * c2)
            if not abs(nx * fx + ny * fy) <= support * (1.0 + 1e-12):
                return False
        return True

    # ------------------------------------------------------------------ integration
    def substep(self, x: float, y: float, vx: float, vy: float, t1: float, t2: float, t3: float,
                h: float) -> tuple[float, float, float, float]:
        """One classical RK4 step of length ``h`` [s] with the stick test (:func:`redpar.sim._substep`)."""
        acc = self._accel
        k1x, k1y, fax, fay, mxx, mxy, myy = acc(x, y, vx, vy, t1, t2, t3, True)
        # stick–slip: the first stage's J, M̂ and F_a decide sticking (then the other stages are not needed)
        if self.mode == "stick_slip" and self._sticks(fax + (mxx * vx + mxy * vy) / h,
                                                      fay + (mxy * vx + myy * vy) / h):
            return x, y, 0.0, 0.0
        hh = 0.5 * h
        v2x = vx + hh * k1x
        v2y = vy + hh * k1y
        k2x, k2y = acc(x + hh * vx, y + hh * vy, v2x, v2y, t1, t2, t3, False)[:2]
        v3x = vx + hh * k2x
        v3y = vy + hh * k2y
        k3x, k3y = acc(x + hh * v2x, y + hh * v2y, v3x, v3y, t1, t2, t3, False)[:2]
        v4x = vx + h * k3x
        v4y = vy + h * k3y
        k4x, k4y = acc(x + h * v3x, y + h * v3y, v4x, v4y, t1, t2, t3, False)[:2]
        w = h / 6.0
        return (x + w * (vx + 2.0 * v2x + 2.0 * v3x + v4x), y + w * (vy + 2.0 * v2y + 2.0 * v3y + v4y),
                vx + w * (k1x + 2.0 * k2x + 2.0 * k3x + k4x), vy + w * (k1y + 2.0 * k2y + 2.0 * k3y + k4y))

    def step(self, x: float, y: float, vx: float, vy: float, t1: float, t2: float, t3: float, dt: float,
             substeps: int) -> tuple[float, float, float, float]:
        """Advance the state (q [m], q̇ [m/s]) over ``dt`` [s] with the torque (t1, t2, t3) [N·m] held:
        ``substeps`` RK4 steps of dt/substeps (:func:`redpar.sim.plant_step`)."""
        h = dt / substeps
        sub = self.substep
        for _ in range(substeps):
            x, y, vx, vy = sub(x, y, vx, vy, t1, t2, t3, h)
        return x, y, vx, vy
