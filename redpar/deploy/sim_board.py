"""The simulated board: the plant of :mod:`redpar.sim` advanced by the clock between calls.

Between two calls the plant integrates the closed-loop simulation's plant (:func:`redpar.sim.plant_step`:
RK4 substeps, stick–slip friction by default) over the time that really passed on the board's clock, holding
the torque last written (ZOH), so timing faults have physical consequences: a late tick holds the old torque
longer, a stall lets the robot coast.  The integration runs on the caller's thread (the loop's, inside each
read): by default in plain Python (:class:`~redpar.deploy.plant_np.ScalarPlant`, the same plant checked
against :func:`redpar.sim.plant_step` to 1e-9), so that the tick calls no JAX and wakes no XLA thread pool —
under ``--realtime`` those threads would run at normal priority beneath the loop's ``SCHED_FIFO`` thread,
and a tick would wait for them.  ``plant="jax"`` integrates with the compiled :func:`redpar.sim.plant_step`
instead (compiled once in :meth:`SimBoard.configure`; for comparisons: ``python -m benchmarks deploy``).

Sensing and actuation go through the same conversions as the hardware: the joint angles of the true pose
(inverse kinematics in the working mode) are quantised to encoder counts (the sim's mid-count rounding),
wrapped to the counters' 24 bits; the DAC codes become volts (14 bit, ±10 V) and torques by the amplifier
calibration (:class:`~redpar.deploy.controller.DacCodec` of the artifact's drive), clipped at the plant
drive's torque limit (:func:`redpar.sim.saturate_torque`'s rule).

Zeroing (:meth:`SimBoard.zero_outputs`) takes no lock and integrates nothing: it notes the latch time and
sets the latch, and the plant feels zero torque from that time on — the next integration (by a read or a
write, which hold the plant's lock) runs the old torque up to the latch time and zero after it.  A write
that finds the latch set changes nothing and reports the zero code.

The board times its own work (on ``time.perf_counter``): :attr:`SimBoard.last_read_plant_s` is how long
the plant integration took in the last read, :meth:`SimBoard.simulator_s_since_write` how long it has run
since the last write.  When a timing guard trips (a stale sample, the watchdog), the loop asks them
whether the simulator's own work took at least half of the delay that tripped it; such a stop is reported as
``simulator_overrun`` — the simulator's limit on this machine, not a fault of the robot (docs/deploy.md).
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import BoardError, InvalidInputError
from ..params import DriveParams, FrictionParams, PlantParams, RobotParams
from .artifact import ControllerArtifact
from .clock import Clock, RealClock
from .controller import DacCodec
from .estimator import EncoderDecoder
from .model_np import ScalarModel
from .plant_np import ScalarPlant

__all__ = ["PLANTS", "SimBoard"]

#: Intervals longer than two plant steps (a late tick, a stall) are integrated in calls covering up to
#: ``COARSE_FACTOR`` steps with ``COARSE_FACTOR`` times the substeps (the same substep length): with the
#: compiled plant the board's cost per simulated second then falls as the loop falls behind, instead of
#: growing with it (the plain-Python plant costs the same per substep either way).
COARSE_FACTOR = 8
#: The plant integrators of :class:`SimBoard`.
PLANTS = ("numpy", "jax")

StepFn = Any  # (x, y, vx, vy, τ1, τ2, τ3, dt) -> (x, y, vx, vy)

_STEPS: dict[tuple, Any] = {}


def _compiled_step(robot: RobotParams, plant: PlantParams, friction_mode: str, substeps: int) -> StepFn:
    """:func:`redpar.sim.plant_step` for these parameters as a :data:`StepFn`, compiled once per process for
    each (parameter values, friction mode, substeps) — the parameters are closed over (constants of the
    compiled step: no per-call transfer of 26 parameter arrays), and a cache keyed by their values lets
    every SimBoard of the same robot share the compilation."""
    key = (
        friction_mode,
        substeps,
        json.dumps([robot.to_dict(), plant.drive.to_dict(), plant.friction.to_dict()], sort_keys=True),
    )
    fn = _STEPS.get(key)
    if fn is None:
        import jax
        import jax.numpy as jnp

        from .. import sim

        def step(st: Any, tau: Any, dt: Any) -> Any:
            new = sim.plant_step(
                robot,
                plant,
                sim.PlantState(st[:2], st[2:]),
                tau,
                dt,
                friction_mode=friction_mode,
                substeps=substeps,
            )
            return jnp.concatenate([new.q, new.qd])

        jitted = jax.jit(step)

        def fn(x: float, y: float, vx: float, vy: float, t1: float, t2: float, t3: float,
               dt: float) -> tuple[float, float, float, float]:
            out = np.asarray(jitted(np.array([x, y, vx, vy]), np.array([t1, t2, t3]), np.float64(dt)))
            return float(out[0]), float(out[1]), float(out[2]), float(out[3])

        _STEPS[key] = fn
    return fn


def _scalar_step(robot: RobotParams, plant: PlantParams, friction_mode: str, substeps: int) -> StepFn:
    """The plain-Python plant (:class:`~redpar.deploy.plant_np.ScalarPlant`) as a :data:`StepFn`."""
    sp = ScalarPlant(robot, plant, friction_mode)
    step = sp.step

    def fn(x: float, y: float, vx: float, vy: float, t1: float, t2: float, t3: float,
           dt: float) -> tuple[float, float, float, float]:
        return step(x, y, vx, vy, t1, t2, t3, dt, substeps)

    return fn


def _default_start(art: ControllerArtifact, robot: RobotParams) -> tuple[float, float]:
    """Where the simulated robot starts unless told: where the artifact's task starts (its reference's first
    row), else the base centroid."""
    ref = art.reference() if getattr(art, "task", None) is not None else None
    if ref is not None:
        return float(ref.q[0, 0]), float(ref.q[0, 1])
    c = np.asarray(robot.base_positions, float).mean(axis=0)
    return float(c[0]), float(c[1])


class SimBoard:
    """A simulated robot behind the :class:`~redpar.deploy.board.Board` protocol.

    Args:
        q0, qd0: the true initial end point [m] (default: where the artifact's task starts, else the base
            centroid) and velocity [m/s].
        robot: the true robot (default: the artifact's model robot); the plant adds the rotor inertia.
        friction: joint friction of the plant (default :class:`~redpar.params.FrictionParams` defaults).
        drive: the true plant's drive (rotor inertia, torque limit; default: the artifact's drive).  The
            conversions — DAC codes → torque and angles → encoder counts — stay the artifact's, as on the
            real board where the artifact's calibration is what the codes mean.
        friction_mode: ``"stick_slip"`` (default), ``"smooth"`` or ``"none"`` (see :mod:`redpar.sim`).
        substeps: RK4 substeps per plant step (2, of at most ``max_step_s``: h ≤ 0.5 ms at 1 kHz; the
            closed-loop simulation uses 4 of 0.25 ms — the board's plant step runs on the loop's thread every
            tick, and its cost matters more than the last digits of the integration).
        max_step_s: the nominal step [s]: an interval up to twice this is one plant step (normally one per
            tick); longer ones are integrated ``COARSE_FACTOR`` steps per call.
        hold_s: a write later than this after the last read first integrates the plant with the old torque
            up to the write (a stall between read and write has its physical effect); a prompt write
            switches the torque without a plant step (the read → write delay, the read's own cost plus the
            controller's, then acts as the computation delay that the closed-loop simulation models with
            one sample of delay).
        clock: the time source (a :class:`~redpar.deploy.clock.VirtualClock` makes the run faster than real
            time).
        plant: ``"numpy"`` (default: the plain-Python :class:`~redpar.deploy.plant_np.ScalarPlant`, no JAX on
            the loop's thread) or ``"jax"`` (the compiled :func:`redpar.sim.plant_step`).
    """

    #: A simulator (the loop names it as the cause when it cannot keep up: ``simulator_overrun``).
    simulated = True

    def __init__(
        self,
        q0: Sequence[float] | None = None,
        qd0: Sequence[float] = (0.0, 0.0),
        robot: RobotParams | None = None,
        friction: FrictionParams | None = None,
        friction_mode: str = "stick_slip",
        substeps: int = 2,
        max_step_s: float = 1e-3,
        hold_s: float = 1e-3,
        clock: Clock | None = None,
        drive: DriveParams | None = None,
        plant: str = "numpy",
    ) -> None:
        if plant not in PLANTS:
            raise InvalidInputError(f"SimBoard plant must be one of {PLANTS}, got {plant!r}")
        self.name = "sim"
        self.plant_kind = plant
        self._drive = drive
        self.q0 = None if q0 is None else (float(q0[0]), float(q0[1]))
        self.qd0 = (float(qd0[0]), float(qd0[1]))
        self._robot = robot
        self.friction = FrictionParams() if friction is None else friction
        self.friction_mode = friction_mode
        self.substeps = int(substeps)
        self.max_step_s = float(max_step_s)
        self.hold_s = float(hold_s)
        self.clock: Clock = RealClock() if clock is None else clock
        self.counts = [0, 0, 0]
        self._lock = threading.Lock()
        self.active = False
        self.latched = True
        self._zero_at = -math.inf  # the latch time
        self._zero_pending = False  # latched, but the plant has not been switched to zero yet
        self.configured = False
        #: (time, τ (3,)) of every change of the applied torque, and the times outputs were zeroed.
        self.torque_events: list[tuple[float, tuple[float, float, float]]] = []
        self.zero_times: list[float] = []
        self.steps = 0
        self._st = (0.0, 0.0, 0.0, 0.0)  # the true state (x, y, ẋ, ẏ) [m, m/s]
        self.tau = (0.0, 0.0, 0.0)  # the torque the plant feels [N·m]
        #: ``time.perf_counter`` when the running plant integration began (NaN when none runs)
        self.busy_since = math.nan
        #: total time spent integrating the plant [s] (``time.perf_counter``)
        self.plant_s_total = 0.0
        self._plant_s_at_write = 0.0
        #: the last read's duration [s] (waiting for the plant's lock, integration, sensing) and the plant
        #: integration's part of it (``time.perf_counter``)
        self.last_read_s = 0.0
        self.last_read_plant_s = 0.0
        #: the longest read and the total time spent in reads [s], and the number of reads
        self.max_read_s = 0.0
        self.read_s_total = 0.0
        self.reads = 0

    # ------------------------------------------------------------------ lifecycle
    def configure(self, art: ControllerArtifact) -> None:
        robot = art.robot if self._robot is None else self._robot
        self.robot = robot
        plant_drive = art.drive if self._drive is None else self._drive
        self.plant = PlantParams(drive=plant_drive, friction=self.friction)
        make = _scalar_step if self.plant_kind == "numpy" else _compiled_step
        self._step = make(robot, self.plant, self.friction_mode, self.substeps)
        self._step_coarse = make(robot, self.plant, self.friction_mode, self.substeps * COARSE_FACTOR)
        self.model = ScalarModel(robot)
        self.decoder = EncoderDecoder(art.drive, bits=art.counter_bits)
        self.dac = DacCodec.from_drive(art.drive)
        self.written = [self.dac.zero_code] * 3
        self.tau_limit = tuple(float(v) for v in np.asarray(plant_drive.torque_limit, float))
        q0 = self.q0 if self.q0 is not None else _default_start(art, robot)
        if not self.model.reachable(q0[0], q0[1]):
            raise BoardError(f"sim: start pose {list(q0)} m is out of reach")
        self._st = (float(q0[0]), float(q0[1]), self.qd0[0], self.qd0[1])
        self.tau = (0.0, 0.0, 0.0)
        # first calls (and, for the compiled plant, its compilation) and a check, off the loop's path
        out = self._step(*self._st, 0.0, 0.0, 0.0, 1e-3)
        out_c = self._step_coarse(*self._st, 0.0, 0.0, 0.0, COARSE_FACTOR * 1e-3)
        if not all(math.isfinite(v) for v in (*out, *out_c)):
            raise BoardError("sim: the plant step is not finite at the start pose")
        self._sense()
        self.configured = True

    def activate(self) -> None:
        if not self.configured:
            raise BoardError("sim: activate() before configure()")
        with self._lock:
            self.t_last = self.clock.now()
            self.tau = (0.0, 0.0, 0.0)
            self._zero_pending = False
            self.latched = False
            self.active = True
            self.torque_events.append((self.t_last, (0.0, 0.0, 0.0)))

    def _advance(self, t: float) -> None:
        """Integrate the plant to ``t`` (lock held), switching to zero torque at a pending latch time."""
        if self._zero_pending and self._zero_at <= t:
            self._integrate(self._zero_at)
            self.tau = (0.0, 0.0, 0.0)
            self._zero_pending = False
            if self.torque_events[-1][1] != (0.0, 0.0, 0.0):  # a write in flight at the latch
                self.torque_events.append((self._zero_at, (0.0, 0.0, 0.0)))
        self._integrate(t)

    def _integrate(self, t: float) -> None:
        dt = t - self.t_last
        if dt > 1e-9:
            x, y, vx, vy = self._st
            t1, t2, t3 = self.tau
            long_s = COARSE_FACTOR * self.max_step_s
            c0 = self.busy_since = time.perf_counter()
            try:
                while dt > 1e-9:
                    if dt > 2.0 * self.max_step_s:  # a late tick or a stall: same substep length, fewer calls
                        h = dt if dt <= long_s else long_s
                        x, y, vx, vy = self._step_coarse(x, y, vx, vy, t1, t2, t3, h)
                    else:  # one call per tick: up to two nominal steps (substeps of at most max_step_s)
                        h = dt
                        x, y, vx, vy = self._step(x, y, vx, vy, t1, t2, t3, h)
                    dt -= h
                    self.steps += 1
            finally:
                self.busy_since = math.nan
                self.plant_s_total += time.perf_counter() - c0
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(vx) and math.isfinite(vy)):
                raise BoardError(f"sim: the plant diverged (state {[x, y, vx, vy]})")
            self._st = (x, y, vx, vy)
        if t > self.t_last:
            self.t_last = t

    def _sense(self) -> None:
        x, y = self._st[0], self._st[1]
        if not self.model.reachable(x, y):
            raise BoardError(f"sim: the end point ({x:.4f}, {y:.4f}) m left the reachable workspace")
        r = self.decoder.counts_for_angles(self.model.inverse_kinematics(x, y))
        c = self.counts
        c[0], c[1], c[2] = r

    def read(self, now: float) -> float:
        c0 = time.perf_counter()
        with self._lock:
            p0 = self.plant_s_total
            t = self.clock.now()
            self._advance(t)
            self._sense()
            self.last_read_plant_s = self.plant_s_total - p0
        d = time.perf_counter() - c0
        self.last_read_s = d
        self.read_s_total += d
        self.reads += 1
        if d > self.max_read_s:
            self.max_read_s = d
        return t

    def write(self, codes: list[int]) -> list[int]:
        if not self.active:
            raise BoardError("sim: write() while not active")
        out = self.written
        with self._lock:
            t = self.clock.now()
            if t - self.t_last > self.hold_s:  # a slow tick: the old torque was held meanwhile
                self._advance(t)
            if self.latched:
                z = self.dac.zero_code
                out[0] = out[1] = out[2] = z
                self._plant_s_at_write = self.plant_s_total
                return out
            dac = self.dac
            lim = self.tau_limit
            v1 = dac.torque(0, int(codes[0]))
            v2 = dac.torque(1, int(codes[1]))
            v3 = dac.torque(2, int(codes[2]))
            new = (
                lim[0] if v1 > lim[0] else (-lim[0] if v1 < -lim[0] else v1),
                lim[1] if v2 > lim[1] else (-lim[1] if v2 < -lim[1] else v2),
                lim[2] if v3 > lim[2] else (-lim[2] if v3 < -lim[2] else v3),
            )
            if new != self.torque_events[-1][1]:
                self.torque_events.append((t, new))
                self.tau = new
            out[0], out[1], out[2] = int(codes[0]), int(codes[1]), int(codes[2])
            self._plant_s_at_write = self.plant_s_total
        return out

    def zero_outputs(self) -> None:
        if not self.configured:
            return
        t = self.clock.now()
        if not self.latched:
            self._zero_at = t
            self._zero_pending = self.active
            self.latched = True  # from here on no write changes the torque
            if self.torque_events and self.torque_events[-1][1] != (0.0, 0.0, 0.0):
                self.torque_events.append((t, (0.0, 0.0, 0.0)))
        self.zero_times.append(t)

    def deactivate(self) -> None:
        if not self.configured:
            return
        self.zero_outputs()
        self.active = False

    # ------------------------------------------------------------------ the simulator's own timing
    def simulator_s_since_write(self) -> float:
        """Time [s, ``time.perf_counter``] the plant integration has taken since the last write returned,
        a running integration included (the watchdog asks this when it fires: was the silent loop thread
        busy in the simulator?)."""
        busy = self.busy_since
        running = time.perf_counter() - busy if busy == busy else 0.0
        return self.plant_s_total - self._plant_s_at_write + running

    # ------------------------------------------------------------------ inspection
    @property
    def state(self) -> np.ndarray:
        """The true state (x, y, ẋ, ẏ) (4,) [m, m/s] (a copy)."""
        return np.array(self._st)

    @property
    def q(self) -> tuple[float, float]:
        """The true end point [m]."""
        return self._st[0], self._st[1]

    @property
    def applied_torque(self) -> tuple[float, float, float]:
        """The torque the plant feels now [N·m] (zero from the latch on)."""
        if self.latched:
            return (0.0, 0.0, 0.0)
        return self.tau
