"""The per-tick controller of the deploy loop: no JAX, no per-tick arrays.

One call of :meth:`TickController.step` does the whole tick:

1. encoder counts (raw 24-bit) → unwrapped counts → joint angles θ
   (:class:`~redpar.deploy.estimator.EncoderDecoder`);
2. θ → end point q by FK and the closure residual
   (:meth:`~redpar.deploy.model_np.ScalarModel.forward_kinematics`);
3. q → velocity estimate q̇ by the filtered difference (:class:`~redpar.deploy.estimator.VelocityFilter`);
4. guards: region (workspace / certified region), ‖q̇‖, closure residual, singularity margin, finiteness;
5. SMC law (26) with tanh(β·) and minimum-norm distribution (17)–(18)
   (:meth:`~redpar.deploy.model_np.ScalarModel.smc_torque`, checked against
   :func:`redpar.control.smc_force` and :func:`redpar.model_jax.min_norm_distribution` to 1e-9);
6. torque limits (clip, counted) and the 14-bit ±10 V DAC codes: V = τ / torque_per_volt, code = 2^(b−1) +
   round(V / V_range · 2^(b−1)) clipped to [0, 2^b − 1] (the s626 convention: 8192 is 0 V).

If a guard trips, the tick's output is the zero-torque code and the trip flag is returned; the loop then
stops.

The gains of step 5 are fixed while the target is: the artifact's constant gains, or — for an artifact with a
gain schedule — the schedule's Λ, K, β at the target, evaluated in plain Python
(:meth:`~redpar.deploy.schedule_np.ScheduleTable.gains_at`) once when the target is set (construction,
:meth:`TickController.set_target`), never per tick.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import InvalidInputError
from ..params import DriveParams
from .artifact import ControllerArtifact
from .estimator import EncoderDecoder, VelocityFilter
from .model_np import ScalarModel, TickGains, TickTarget
from .safety import CLOSURE, FAULT, SATURATED, SINGULAR, TRIP_MASK, VELOCITY, WORKSPACE

__all__ = ["DacCodec", "LoopController", "TickController"]


@runtime_checkable
class LoopController(Protocol):
    """What :func:`redpar.deploy.loop.run_loop` needs from a per-tick controller (the SMC's
    :class:`TickController`, or e.g. an identification or trajectory-tracking one).

    :meth:`step` runs on the real-time path: plain Python floats and ints, no JAX, no arrays allocated per
    call.  After each call the attributes below hold that tick's values; the loop logs them (floats; NaN
    where a controller has no such quantity) and writes :attr:`codes` unless a flag in
    :data:`~redpar.deploy.safety.TRIP_MASK` is set.

    Attributes:
        codes: the 3 DAC codes to write (a list the controller owns and updates in place).
        zero_codes: the zero-torque codes (2^(bits−1) each).
        theta1, theta2, theta3: joint angles [rad]; x, y: end point [m]; vx, vy: its velocity [m/s].
        residual: closure residual [m]; s1, s2: sliding variables [m/s] (or the tracking error's);
        min_sin: min_i |sin α_i|; tau_cmd1..3: the commanded torques before limits [N·m].
    """

    codes: list[int]
    zero_codes: list[int]
    theta1: float
    theta2: float
    theta3: float
    x: float
    y: float
    vx: float
    vy: float
    residual: float
    s1: float
    s2: float
    min_sin: float
    tau_cmd1: float
    tau_cmd2: float
    tau_cmd3: float

    def reset(self) -> None:
        """Forget the history (the loop calls it after its warm-up, before the first tick)."""

    def step(self, r1: int, r2: int, r3: int, dt: float) -> int:
        """One tick from the raw counter readings and the time since the previous sample [s]; returns the
        tick's :mod:`~redpar.deploy.safety` flags and leaves the codes to write in :attr:`codes`."""


class DacCodec:
    """Joint torque ↔ DAC code for the three analog outputs (amplifier calibration of the artifact).

    ``zero_code`` = 2^(bits−1) is 0 V; one code is V_range / 2^(bits−1) volts.
    """

    def __init__(
        self, torque_per_volt: tuple[float, float, float], dac_range_v: float, dac_bits: int
    ) -> None:
        self.half = 1 << (int(dac_bits) - 1)
        self.max_code = (1 << int(dac_bits)) - 1
        self.zero_code = self.half
        self.tpv = tuple(float(v) for v in torque_per_volt)
        self.range_v = float(dac_range_v)
        #: codes per N·m, per joint
        self.k = tuple(self.half / (self.range_v * t) for t in self.tpv)
        #: N·m per code, per joint
        self.kinv = tuple(self.range_v * t / self.half for t in self.tpv)

    @classmethod
    def from_drive(cls, drive: DriveParams) -> DacCodec:
        """The codec of ``drive``'s amplifier calibration (``torque_per_volt``, ``dac_range_v``,
        ``dac_bits``)."""
        tpv = np.asarray(drive.torque_per_volt, float)
        tpv3 = (float(tpv[0]), float(tpv[1]), float(tpv[2]))
        return cls(tpv3, float(drive.dac_range_v), int(drive.dac_bits))

    def code(self, i: int, tau: float) -> int:
        c = self.half + round(tau * self.k[i])
        return 0 if c < 0 else (self.max_code if c > self.max_code else c)

    def torque(self, i: int, code: int) -> float:
        """The torque the amplifier produces for ``code`` (quantised) [N·m]."""
        return (code - self.half) * self.kinv[i]

    def volts(self, code: int) -> float:
        return (code - self.half) * self.range_v / self.half


class TickController:
    """Estimation and SMC for one artifact; mutable state lives here (the filter, the counter history).

    After :meth:`step`, the attributes hold the tick's values for logging: ``theta1..3`` [rad], ``x, y``
    [m], ``vx, vy`` [m/s], ``residual`` [m], ``s1, s2`` [m/s], ``tau_cmd1..3`` (before limits) and
    ``tau1..3`` (the quantised torque the codes stand for) [N·m], ``codes`` (list of 3 ints), ``min_sin``
    and ``flags``.  The law reads ``target`` (:class:`~redpar.deploy.model_np.TickTarget`) and ``gains``
    (:class:`~redpar.deploy.model_np.TickGains`, the schedule's at the target when the artifact has one);
    :meth:`set_target` changes both.
    """

    def __init__(self, art: ControllerArtifact) -> None:
        self.art = art
        self.model = ScalarModel(art.model)  # the model the controller believes (robot with N²J_m)
        self.decoder = EncoderDecoder(art.drive, bits=art.counter_bits)
        self.filter = VelocityFilter(art.velocity_cutoff_hz)
        self.dac = DacCodec.from_drive(art.drive)
        full_scale = [self.dac.range_v * t for t in self.dac.tpv]
        self.tau_max = tuple(min(float(a), b) for a, b in zip(art.limits.torque_nm, full_scale, strict=True))
        lim = art.limits
        self.v2_max = lim.task_speed_m_s**2
        self.res_max = lim.closure_residual_m
        self.sin_min = lim.min_sin_alpha
        self.region = art.region
        #: the gain schedule (``None``: the artifact's constant gains at every target)
        self.schedule = art.schedule
        self._use_target(float(art.target[0]), float(art.target[1]))  # the artifact's: validated at load
        self.zero_codes = [self.dac.zero_code] * 3
        self.saturation_count = 0
        self.reset()

    def set_target(self, x: float, y: float) -> None:
        """Set the set point q_d = (x, y) [m, world frame] and the gains the law uses there: the artifact's
        constant gains, or its schedule's at (x, y) (evaluated here, once; the tick only reads
        :attr:`gains`).  Call it between ticks, from the loop's thread.  Raises
        :class:`~redpar.errors.InvalidInputError` for a non-finite target or one outside the artifact's
        region (the schedule's domain covers the region: the export checked it)."""
        x, y = float(x), float(y)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise InvalidInputError(f"target must be finite, got ({x!r}, {y!r})")
        if not self.region.contains(x, y):
            raise InvalidInputError(f"target ({x:g}, {y:g}) m lies outside the artifact's region "
                                    f"({self.region.shape})")
        self._use_target(x, y)

    def _use_target(self, x: float, y: float) -> None:
        gains = self.art.gains if self.schedule is None else self.schedule.gains_at(x, y)
        self.gains = TickGains.from_gains(gains)
        self.target = TickTarget(x, y)

    def reset(self) -> None:
        """Forget the history (counters, filter); outputs zero."""
        self.decoder.reset()
        self.filter.reset()
        self.codes = list(self.zero_codes)
        self.theta1 = self.theta2 = self.theta3 = 0.0
        self.x = self.y = self.vx = self.vy = 0.0
        self.residual = self.s1 = self.s2 = 0.0
        self.tau_cmd1 = self.tau_cmd2 = self.tau_cmd3 = 0.0
        self.tau1 = self.tau2 = self.tau3 = 0.0
        self.min_sin = 1.0
        self.flags = 0

    def step(self, r1: int, r2: int, r3: int, dt: float) -> int:
        """One tick from raw counter readings; ``dt`` [s] is the time since the previous sample.

        Returns the tick's safety flags (see :mod:`redpar.deploy.safety`); ``self.codes`` holds the DAC
        codes to write (the zero code when a trip flag is set).  The tick is :meth:`sense` (estimation and
        the pose guards), :meth:`command` (the law: here the SMC) and :meth:`output` (the torque guards,
        limits and codes); a subclass with another law overrides :meth:`command` only."""
        flags = self.sense(r1, r2, r3, dt)
        if flags:  # closure, region or speed: no law at a pose that cannot be trusted
            self.flags = flags
            self._zero()
            return flags
        tc1, tc2, tc3 = self.command()
        return self.output(tc1, tc2, tc3)

    def sense(self, r1: int, r2: int, r3: int, dt: float) -> int:
        """Counts → θ (unwrapped) → q̂ (forward kinematics) → q̂̇ (the filter); returns the pose guards'
        flags (``CLOSURE``, ``WORKSPACE``, ``VELOCITY``)."""
        t1, t2, t3 = self.decoder.update(r1, r2, r3)
        self.theta1 = t1
        self.theta2 = t2
        self.theta3 = t3
        x, y, den, res = self.model.forward_kinematics(t1, t2, t3)
        self.x = x
        self.y = y
        self.residual = res
        vx, vy = self.filter.update(x, y, dt)
        self.vx = vx
        self.vy = vy
        flags = 0
        if not (res <= self.res_max):  # also catches NaN / collinear elbows (res = inf)
            flags |= CLOSURE
        if not self.region.contains(x, y):
            flags |= WORKSPACE
        if vx * vx + vy * vy > self.v2_max:
            flags |= VELOCITY
        return flags

    def command(self) -> tuple[float, float, float]:
        """The law at the estimate: SMC (26) with tanh(β·), min-norm distribution (17)–(18).  Sets ``s1, s2``
        and ``min_sin`` (the serial-singularity margin at the estimated pose); returns τ (3,) [N·m]."""
        tc1, tc2, tc3, _, _, s1, s2, msin = self.model.smc_torque(
            self.x, self.y, self.vx, self.vy, self.gains, self.target
        )
        self.s1 = s1
        self.s2 = s2
        self.min_sin = msin
        return tc1, tc2, tc3

    def output(self, tc1: float, tc2: float, tc3: float) -> int:
        """The commanded torque τ (3,) [N·m] → guards (``SINGULAR`` on ``min_sin``, ``FAULT`` on a
        non-finite τ: both trip, zero codes), the per-joint limits (``SATURATED``) and the DAC codes."""
        self.tau_cmd1 = tc1
        self.tau_cmd2 = tc2
        self.tau_cmd3 = tc3
        flags = 0
        if not (self.min_sin >= self.sin_min):
            flags |= SINGULAR
        if not (math.isfinite(tc1) and math.isfinite(tc2) and math.isfinite(tc3)):
            flags |= FAULT
        if flags & TRIP_MASK:
            self.flags = flags
            self._zero()
            return flags
        codes = self.codes
        m1, m2, m3 = self.tau_max
        if tc1 > m1:
            tc1 = m1
            flags |= SATURATED
        elif tc1 < -m1:
            tc1 = -m1
            flags |= SATURATED
        if tc2 > m2:
            tc2 = m2
            flags |= SATURATED
        elif tc2 < -m2:
            tc2 = -m2
            flags |= SATURATED
        if tc3 > m3:
            tc3 = m3
            flags |= SATURATED
        elif tc3 < -m3:
            tc3 = -m3
            flags |= SATURATED
        if flags:
            self.saturation_count += 1
        dac = self.dac
        half, top, k, kinv = dac.half, dac.max_code, dac.k, dac.kinv
        c1 = half + round(tc1 * k[0])
        c2 = half + round(tc2 * k[1])
        c3 = half + round(tc3 * k[2])
        c1 = 0 if c1 < 0 else (top if c1 > top else c1)
        c2 = 0 if c2 < 0 else (top if c2 > top else c2)
        c3 = 0 if c3 < 0 else (top if c3 > top else c3)
        codes[0] = c1
        codes[1] = c2
        codes[2] = c3
        self.tau1 = (c1 - half) * kinv[0]
        self.tau2 = (c2 - half) * kinv[1]
        self.tau3 = (c3 - half) * kinv[2]
        self.flags = flags
        return flags

    def _zero(self) -> None:
        z = self.dac.zero_code
        codes = self.codes
        codes[0] = z
        codes[1] = z
        codes[2] = z
        self.tau1 = self.tau2 = self.tau3 = 0.0
