"""The per-tick controller of the deploy loop: no JAX, no per-tick arrays, one compiled call per tick.

One call of :meth:`TickController.step` does the whole tick:

1. encoder counts (raw 24-bit) → unwrapped counts → joint angles θ
   (:class:`~redpar.deploy.estimator.EncoderDecoder`);
2. θ → end point q by FK and the closure residual
   (:meth:`~redpar.deploy.model_np.ScalarModel.forward_kinematics`);
3. q → velocity estimate q̇ by the filtered difference (:class:`~redpar.deploy.estimator.VelocityFilter`);
4. guards: region (the artifact region's :meth:`~redpar.deploy.region.Region.contains`), ‖q̇‖, closure
   residual, singularity margin, finiteness;
5. SMC law (26) with tanh(β·) following this tick's reference row (q_d, q̇_d, q̈_d and the gains) and the
   minimum-norm distribution (17)–(18) (:meth:`~redpar.deploy.model_np.ScalarModel.smc_torque`, checked
   against :func:`redpar.control.smc_force` and :func:`redpar.model_jax.min_norm_distribution` to 1e-12);
6. torque limits (clip, counted) and the 14-bit ±10 V DAC codes: V = τ / torque_per_volt, code = 2^(b−1) +
   round(V / V_range · 2^(b−1)) clipped to [0, 2^b − 1] (the s626 convention: 8192 is 0 V).

If a guard trips, the tick's output is the zero-torque code and the trip flag is returned; the loop then
stops.

**Two implementations of one tick.**  :class:`PyTickKernel` is the tick in plain Python, built from the
pieces named above; ``redpar/deploy/_tick.c`` (the extension ``redpar.deploy._tick``, built by ``pip install
-e .``) is the same tick compiled, operation for operation, and the test suite checks the two bit for bit.
:class:`TickController` runs on the compiled kernel when it is built (:data:`TICK_KERNEL` ``"c"``) and on the
Python mirror otherwise (``"python"``); :class:`PyTickController` is always the mirror.  Both keep the tick's
values as attributes (on the compiled kernel: fields of its C struct), so a tick allocates nothing.

**The reference.**  The law follows a :class:`~redpar.deploy.reference.ReferenceTable` laid out once into
rows of 12 floats (q_d, q̇_d, q̈_d and the six gains): tick k uses row min(k, N − 1), k counted from
:meth:`TickController.reset` (or from :meth:`TickController.set_reference`), so advancing the reference is
an index increment, and after the table's last row (at rest) the tick holds it.  An artifact with a task
follows the task's reference by default (:meth:`~redpar.deploy.reference.ReferenceTable.from_task` of
:func:`redpar.task.sample` at the loop's period, with the task's path and goal tolerances); a set point
(:meth:`TickController.set_target`, and the target of an artifact without a task) is the one-row table at
rest.  The gains of a row are the table's own, or the artifact's constant gains, or — for an artifact with a
gain schedule — the schedule's at the row's position, evaluated for every row at once
(:meth:`~redpar.deploy.schedule_np.ScheduleTable.gains_many`) when the reference is set, never per tick.
:meth:`TickController.advance_reference` skips rows (the deploy loop does it for the deadlines it misses, so
that the reference stays on the wall clock).

**Tolerances** (a task's, as ros2_control's joint_trajectory_controller has them): with a table's
``path_tolerance_m`` the tick's pose guards include the tracking error, ‖q̂ − q_d‖ above it trips
(``TRACKING``: zero outputs, the run stops); with its ``start_tolerance_m`` :meth:`TickController.check_start`
refuses a run whose measured start is farther from the first row (the loop asks before its first deadline).

A subclass with another law (e.g. :class:`redpar.identify.tracking.TrackingController`) overrides
:meth:`TickController.command` only; the compiled step then calls it between the sense and output stages.
"""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..errors import InvalidInputError, SafetyTrip
from ..params import DriveParams
from .artifact import ControllerArtifact
from .estimator import EncoderDecoder, VelocityFilter
from .model_np import ScalarModel, TickGains, TickTarget
from .reference import ReferenceTable
from .safety import CLOSURE, FAULT, SATURATED, SINGULAR, TRACKING, TRIP_MASK, VELOCITY, WORKSPACE

try:
    from ._tick import Kernel as _CompiledKernel
except ImportError:  # not built (no C compiler at install time): the plain-Python mirror runs the tick
    _CompiledKernel = None

__all__ = ["TICK_KERNEL", "DacCodec", "LoopController", "PyTickController", "PyTickKernel", "TickController"]

#: Which implementation :class:`TickController` runs: ``"c"`` (the compiled kernel) or ``"python"``.
TICK_KERNEL = "python" if _CompiledKernel is None else "c"
#: DAC widths up to this many bits get a table of preallocated code objects (no int made per tick).
_CODE_TABLE_BITS = 16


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


def _kernel_constants(c: _TickSetup) -> tuple[float, ...]:
    """The compiled kernel's constants, in ``_tick.c``'s order: the model's
    (:meth:`~redpar.deploy.model_np.ScalarModel.constants`), the decoder's (bits, preload ×3, scale ×3,
    offset ×3), the filter's 2π f_c, the DAC's (half, top, codes per N·m ×3, N·m per code ×3), the torque
    limits ×3, ‖q̇‖²_max, the closure and singularity limits, and the flag bits it sets (the path tolerance
    travels apart: :meth:`_TickSetup.set_reference`)."""
    dec, dac = c.decoder, c.dac
    return tuple(float(v) for v in (
        *c.model.constants(), dec.bits, *dec.preload, *dec.scale, *dec.offset, c.filter.omega,
        dac.half, dac.max_code, *dac.k, *dac.kinv, *c.tau_max, c.v2_max, c.res_max, c.sin_min,
        SATURATED, WORKSPACE, VELOCITY, CLOSURE, SINGULAR, FAULT, TRIP_MASK, TRACKING))


class PyTickKernel:
    """The tick in plain Python (the module docstring's steps 1–6): the mirror the compiled kernel is checked
    against, and :class:`TickController`'s fallback.  A base of :class:`PyTickController`; its state is the
    decoder's and the filter's, the reference rows and the tick's values as attributes."""

    model: ScalarModel
    decoder: EncoderDecoder
    filter: VelocityFilter
    dac: DacCodec
    tau_max: tuple[float, float, float]
    v2_max: float
    res_max: float
    sin_min: float

    def _configure_kernel(self, contains: Any, fused: bool) -> None:
        self._contains = contains
        self._fused = fused
        self.codes = [self.dac.zero_code] * 3
        self.saturation_count = 0
        self._rows: tuple[tuple[TickGains, TickTarget], ...] = ()
        self._e2_max = math.inf

    def _set_tolerance(self, e2_max: float) -> None:
        e2 = float(e2_max)
        if not e2 > 0.0:
            raise ValueError("_set_tolerance: the squared path tolerance must be > 0 (inf: none)")
        self._e2_max = e2

    def _set_rows(self, rows: np.ndarray) -> None:
        self._rows = tuple((TickGains(*r[6:]), TickTarget(*r[:6])) for r in np.asarray(rows).tolist())
        self._next = 0
        self._load_row(0)

    def _load_row(self, k: int) -> None:
        n = len(self._rows)
        i = k if k < n else n - 1
        self._gains, self._ref = self._rows[i]
        self.ref_index = i
        self.tick_index = k

    # the reference row of this tick, for the log
    xd = property(lambda self: self._ref.x, doc="reference x of this tick [m]")
    yd = property(lambda self: self._ref.y, doc="reference y of this tick [m]")
    vxd = property(lambda self: self._ref.vx, doc="reference velocity x of this tick [m/s]")
    vyd = property(lambda self: self._ref.vy, doc="reference velocity y of this tick [m/s]")
    axd = property(lambda self: self._ref.ax, doc="reference acceleration x of this tick [m/s²]")
    ayd = property(lambda self: self._ref.ay, doc="reference acceleration y of this tick [m/s²]")

    def advance_reference(self, n: int) -> None:
        """Skip ``n`` ≥ 0 rows of the reference (the next tick uses row min(k + n, N − 1))."""
        n = int(n)
        if n < 0:
            raise ValueError("advance_reference: n must be >= 0")
        self._next += n

    def reset(self) -> None:
        """Forget the history (counters, filter, the reference's tick index); outputs zero."""
        self.decoder.reset()
        self.filter.reset()
        self.codes[:] = (self.dac.zero_code,) * 3
        self.theta1 = self.theta2 = self.theta3 = 0.0
        self.x = self.y = self.vx = self.vy = 0.0
        self.residual = self.s1 = self.s2 = 0.0
        self.tau_cmd1 = self.tau_cmd2 = self.tau_cmd3 = 0.0
        self.tau1 = self.tau2 = self.tau3 = 0.0
        self.min_sin = 1.0
        self.flags = 0
        self._next = 0
        self._load_row(0)

    def step(self, r1: int, r2: int, r3: int, dt: float) -> int:
        """One tick from raw counter readings; ``dt`` [s] is the time since the previous sample.

        Returns the tick's safety flags (see :mod:`redpar.deploy.safety`); ``self.codes`` holds the DAC
        codes to write (the zero code when a trip flag is set).  The tick takes its reference row, then
        :meth:`sense` (estimation and the pose guards), :meth:`command` (the law: here the SMC) and
        :meth:`output` (the torque guards, limits and codes)."""
        k = self._next
        self._next = k + 1
        self._load_row(k)
        flags = self.sense(r1, r2, r3, dt)
        if flags:  # closure, region or speed: no law at a pose that cannot be trusted
            self.flags = flags
            self._zero()
            return flags
        tc1, tc2, tc3 = self.law() if self._fused else self.command()  # type: ignore[attr-defined]
        return self.output(tc1, tc2, tc3)

    def sense(self, r1: int, r2: int, r3: int, dt: float) -> int:
        """Counts → θ (unwrapped) → q̂ (forward kinematics) → q̂̇ (the filter); returns the pose guards'
        flags (``CLOSURE``, ``WORKSPACE``, ``VELOCITY``, and ``TRACKING`` when ‖q̂ − q_d‖ exceeds the
        reference's path tolerance)."""
        t1, t2, t3 = self.decoder.update(r1, r2, r3)
        self.theta1 = t1
        self.theta2 = t2
        self.theta3 = t3
        x, y, _, res = self.model.forward_kinematics(t1, t2, t3)
        self.x = x
        self.y = y
        self.residual = res
        vx, vy = self.filter.update(x, y, dt)
        self.vx = vx
        self.vy = vy
        flags = 0
        if not (res <= self.res_max):  # also catches NaN / collinear elbows (res = inf)
            flags |= CLOSURE
        if not self._contains(x, y):
            flags |= WORKSPACE
        if vx * vx + vy * vy > self.v2_max:
            flags |= VELOCITY
        ex = x - self._ref.x
        ey = y - self._ref.y
        if ex * ex + ey * ey > self._e2_max:
            flags |= TRACKING
        return flags

    def law(self) -> tuple[float, float, float]:
        """The SMC law (26) with tanh(β·) at the estimate and this tick's reference row, min-norm
        distribution (17)–(18).  Sets ``s1, s2`` and ``min_sin`` (the serial-singularity margin at the
        estimated pose); returns τ (3,) [N·m]."""
        tc1, tc2, tc3, _, _, s1, s2, msin = self.model.smc_torque(
            self.x, self.y, self.vx, self.vy, self._gains, self._ref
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


if _CompiledKernel is not None:

    class _CKernel(_CompiledKernel):  # type: ignore[misc,valid-type]
        """The compiled kernel with the configuration step of :class:`_TickSetup`."""

        def _configure_kernel(self, contains: Any, fused: bool) -> None:
            bits = int(self.dac.max_code).bit_length()  # type: ignore[attr-defined]
            codes = tuple(range(self.dac.max_code + 1)) if bits <= _CODE_TABLE_BITS else None  # type: ignore[attr-defined]
            self._configure(_kernel_constants(self), contains, codes, fused)  # type: ignore[arg-type]

    _Kernel: type = _CKernel
else:
    _Kernel = PyTickKernel


class _TickSetup:
    """What both tick implementations share: the artifact's calibration, limits and region, and the
    reference (:meth:`set_target`, :meth:`set_reference`).  Mixed into :class:`TickController` (with the
    compiled kernel or the mirror) and :class:`PyTickController` (the mirror)."""

    def __init__(self, art: ControllerArtifact, reference: ReferenceTable | None = None) -> None:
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
        self.zero_codes = [self.dac.zero_code] * 3
        # a rig run (redpar excite's tracker, redpar.deploy.artifact.RigRun) carries no SMC gains
        self._constant_gains = None if art.gains is None else tuple(TickGains.from_gains(art.gains))
        # the law is the SMC unless a subclass overrides command(): then the step calls it
        self._configure_kernel(self.region.contains, type(self).command is _TickSetup.command)
        if reference is None:
            task = getattr(art, "task", None)
            ref = None if task is None else art.reference()
            if ref is None:
                x, y = float(art.target[0]), float(art.target[1])
                self._use(ReferenceTable.at_rest(x, y, art.sample_period))
            else:
                tol = (task.path_tolerance_m, task.goal_tolerance_m)
                self.set_reference(ReferenceTable.from_task(ref, *tol))
        else:
            self.set_reference(reference)
        self.reset()

    def command(self) -> tuple[float, float, float]:
        """The law at the estimate: SMC (26) with tanh(β·) following this tick's reference row, min-norm
        distribution (17)–(18).  Sets ``s1, s2`` and ``min_sin`` (the serial-singularity margin at the
        estimated pose); returns τ (3,) [N·m].  A subclass with another law overrides this method."""
        return self.law()  # type: ignore[attr-defined,no-any-return]

    def set_target(self, x: float, y: float) -> None:
        """Set the set point q_d = (x, y) [m, world frame] — the one-row reference at rest — and the gains
        the law uses there: the artifact's constant gains, or its schedule's at (x, y) (evaluated here,
        once).  Call it between ticks, from the loop's thread.  Raises
        :class:`~redpar.errors.InvalidInputError` for a non-finite target or one outside the artifact's
        region (the schedule's domain covers the region: the export checked it)."""
        x, y = float(x), float(y)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise InvalidInputError(f"target must be finite, got ({x!r}, {y!r})")
        if not self.region.contains(x, y):
            raise InvalidInputError(f"target ({x:g}, {y:g}) m lies outside the artifact's region "
                                    f"({self.region.shape})")
        self._use(ReferenceTable.at_rest(x, y, self.art.sample_period))

    def set_reference(self, table: ReferenceTable) -> None:
        """Follow ``table`` from its first row on the next tick (and after each :meth:`reset`).

        The table must be sampled at the artifact's period, lie inside its region at every row and stay
        within its speed limit (``limits.task_speed_m_s``); its gains are its own, or the artifact's: the
        constant gains, or the schedule's along the table (evaluated here, once per row).  Raises
        :class:`~redpar.errors.InvalidInputError` naming the first offending row (nothing changes then).
        The gains of a table are checked to be positive and finite, not against the safe envelope: that
        is the export's check of the task (:mod:`redpar.deploy.artifact`)."""
        if not isinstance(table, ReferenceTable):
            raise InvalidInputError(f"reference: expected a ReferenceTable, got {type(table).__name__}")
        period = self.art.sample_period
        if abs(table.period_s - period) > 1e-9 * period:
            raise InvalidInputError(f"reference: sampled every {table.period_s:g} s, the loop's period is "
                                    f"{period:g} s")
        inside = self.region.contains_many(np.column_stack([table.x, table.y]))
        bad = np.flatnonzero(~inside)
        if bad.size:
            i = int(bad[0])
            raise InvalidInputError(f"reference row {i} (t = {i * period:g} s) at ({table.x[i]:g}, "
                                    f"{table.y[i]:g}) m lies outside the artifact's region "
                                    f"({self.region.shape})")
        speed2 = table.vx * table.vx + table.vy * table.vy
        bad = np.flatnonzero(speed2 > self.v2_max)
        if bad.size:
            i = int(bad[0])
            raise InvalidInputError(f"reference row {i} (t = {i * period:g} s) moves at "
                                    f"{math.sqrt(speed2[i]):.4g} m/s, above the limit "
                                    f"{math.sqrt(self.v2_max):g} m/s (limits.task_speed_m_s)")
        if not table.has_gains and self.schedule is not None:
            table = table.with_gains_from(self.schedule)
        self._use(table)

    def _use(self, table: ReferenceTable) -> None:
        """Lay ``table`` out as the tick's rows and hand them to the kernel (index back to row 0)."""
        rows = table.rows(None if table.has_gains else self._gains_at(table))
        rows.setflags(write=False)
        self._set_rows(rows)  # type: ignore[attr-defined]
        tol = table.path_tolerance_m
        self._set_tolerance(math.inf if tol is None else tol * tol)  # type: ignore[attr-defined]
        self._row_array = rows  # kept alive beside the kernel's view of it
        self.reference = table
        last = len(table) - 1
        #: the gains of the reference's first row (for a set point: the gains); TickGains
        self.gains = TickGains(*(float(v) for v in rows[0, 6:]))
        #: where the reference ends, at rest (for a set point: the set point); TickTarget
        self.target = TickTarget(float(table.x[last]), float(table.y[last]))

    @property
    def path_tolerance_m(self) -> float | None:
        """The reference's path tolerance [m] (``None``: no tracking guard)."""
        return self.reference.path_tolerance_m

    def check_start(self) -> None:
        """Refuse to start (:class:`~redpar.errors.SafetyTrip`, the outputs still zero) when the measured pose
        — the estimate of the last :meth:`step`, which the loop's warm-up ran on a real reading — lies farther
        than the reference's ``start_tolerance_m`` from its first row.  A reference without one (a set point)
        starts anywhere."""
        tol = self.reference.start_tolerance_m
        if tol is None:
            return
        x0, y0 = float(self.reference.x[0]), float(self.reference.y[0])
        x, y = float(self.x), float(self.y)  # type: ignore[attr-defined]
        d = math.hypot(x - x0, y - y0)
        if not d <= tol:
            raise SafetyTrip(
                f"the robot is at ({x:.4f}, {y:.4f}) m, {d * 1e3:.3f} mm from where the task starts "
                f"({x0:.4f}, {y0:.4f}) m, more than its goal tolerance of {tol * 1e3:g} mm: nothing was run "
                "(outputs zero); bring it there first (e.g. deploy a set point there), or give the task "
                "start = [x, y] where the robot is (its first move then starts there)")

    def _gains_at(self, table: ReferenceTable) -> tuple[float, ...]:
        """The gains of a table without its own: the constant gains, or the schedule's at a set point."""
        if self.schedule is not None:  # a one-row table (set_reference evaluates longer ones per row)
            return tuple(TickGains.from_gains(self.schedule.gains_at(float(table.x[0]), float(table.y[0]))))
        return self._constant_gains


class TickController(_TickSetup, _Kernel):  # type: ignore[misc,valid-type]
    """Estimation and SMC for one artifact, following a reference (module docstring); the tick runs on the
    compiled kernel when it is built (:data:`TICK_KERNEL`), else on :class:`PyTickKernel`.

    Args:
        art: the artifact (model, calibration, gains or schedule, limits, region, target).
        reference: a :class:`~redpar.deploy.reference.ReferenceTable` to follow (default: the artifact's
            target as a set point); see :meth:`set_reference`.

    After :meth:`step`, the attributes hold the tick's values for logging: ``theta1..3`` [rad], ``x, y``
    [m], ``vx, vy`` [m/s], ``residual`` [m], ``s1, s2`` [m/s], ``tau_cmd1..3`` (before limits) and
    ``tau1..3`` (the quantised torque the codes stand for) [N·m], ``codes`` (list of 3 ints), ``min_sin``
    and ``flags``; the reference row the law used, ``xd, yd`` [m], ``vxd, vyd`` [m/s], ``axd, ayd``
    [m/s²], its index ``ref_index`` = min(``tick_index``, N − 1) and ``tick_index`` (ticks since the
    reference started).  ``reference`` is the table followed, ``gains`` (:class:`TickGains`) its first
    row's gains and ``target`` (:class:`TickTarget`) its last row's position (for a set point: the set
    point and its gains).
    """


class PyTickController(_TickSetup, PyTickKernel):
    """:class:`TickController` on the plain-Python mirror of the tick (:class:`PyTickKernel`), whatever
    :data:`TICK_KERNEL` is: the reference the compiled kernel is checked against."""
