"""The simulated plant and the closed loop at 1 kHz (docs/model.md §5; paper Section IV).

The plant is the paper's reduced model (eq. (15), :mod:`redpar.model_jax`, the single source of
truth) plus what the paper does not model: viscous + Coulomb friction at the actuated joints
(eq. (29)–(31)), rotor inertia N²J_m, encoder quantisation, torque saturation, a zero-order hold
at the control period with an optional sample of computation delay, and integrator substeps.
The closed loop is one ``jax.lax.scan`` over control ticks on a batch of scenarios (the batch
the minor axis of every array; a single scenario is a batch of one), differentiable in the gains
(``friction="smooth"``).  How it is traced is the value :class:`CompileOptions` in
:class:`SimConfig`, never read from the environment.

Public API (a contract the tuning and deploy packages code against)
--------------------------------------------------------------------
- :class:`Scenario` (PyTree, every leaf an array, so a batch is a Scenario with a leading axis on
  every leaf): ``target`` (2,) m, ``q0`` (2,) m, ``qd0`` (2,) m/s, ``robot`` (the TRUE robot,
  without rotor inertia: the plant adds N²J_m itself via :meth:`PlantParams.robot`), ``plant``
  (:class:`~redpar.params.PlantParams`), ``velocity_cutoff_hz`` () Hz (the estimator's bandwidth,
  a leaf so that tuning can differentiate it).  Build one with :meth:`Scenario.make`; stack
  several with :func:`stack_scenarios`.
- :class:`SimConfig` (frozen, hashable: shapes and branches): ``duration`` s, ``dt`` s (control
  period), ``substeps`` (RK4 steps per tick), ``delay_steps`` ∈ {0, 1}, ``friction`` ∈
  {"smooth", "stick_slip", "none"}, ``quantize``, ``saturate``, ``max_speed`` m/s, ``compile``
  (:class:`CompileOptions`: ``materialise``, ``unroll``, ``remat``, ``gravity``; no effect on values
  beyond rounding), ``remat`` (keyword and attribute: ``compile.remat``, checkpointed ticks for
  reverse mode).
- :class:`Trajectory` (NamedTuple; with a leading batch axis from :func:`simulate_batch`):
  ``t`` (T,), ``q``/``qd`` (T, 2) true state at t_k, ``q_est``/``qd_est`` (T, 2) what the
  controller saw at t_k, ``tau_cmd`` (T, 3) the controller's output at t_k, ``tau`` (T, 3) the
  torque applied on [t_k, t_k+1) (delayed and saturated), ``saturated`` (T,) bool (the applied
  torque was clipped), ``stuck`` (T,) bool (stick–slip: the plant ended the tick stuck),
  ``q_final``/``qd_final`` (2,) state at t_T, ``diverged`` () bool, ``diverged_tick`` () int
  (−1 if not), ``saturation_count`` () int.
- :class:`Reference` (PyTree): a moving reference at the control period, ``q`` (m), ``qd``
  (m/s), ``qdd`` (m/s²), each (T, 2) (shared by a batch) or (B, T, 2) (one per scenario), row k
  at t_k = k·dt, T = :attr:`SimConfig.steps`.  :meth:`Reference.make` validates;
  :meth:`Reference.of` converts any object with ``q``, ``qd``, ``qdd`` arrays (a task's
  sampled reference).
- :func:`simulate` ``(controller, scenario, config, check=True, reference=None)`` (one
  scenario), :func:`simulate_batch` ``(controller, scenarios, config, check=True,
  reference=None)`` (a batch): usable inside ``jax.grad``/``jit`` (the loop always runs through
  an inner ``jit``); called eagerly they compile (per controller closure), run, and raise
  :class:`~redpar.errors.SimulationDiverged` if any scenario diverged (``check=False`` returns
  the flags instead).  :func:`make_batch_simulator` returns one cached, jitted
  ``run(model_robot, gains, scenarios, reference=None) -> Trajectory`` per (controller factory,
  config), so that sweeps over gains (β, friction, start poses) reuse one compilation
  (``gains_batched=True``: one gain set per scenario).  All three run the same loop: with a
  controller's :class:`~redpar.control.ComponentLaw` on the whole batch at once (batch-last),
  else per scenario, vmapped over the batch.  With a ``reference`` the law follows it (below);
  without one, the program is the set-point loop's, with no per-tick input but the tick index.
- :func:`plant_step` (one ZOH interval: ``substeps`` RK4 steps), :func:`plant_derivative`,
  :func:`saturate_torque`, :func:`encoder_counts`, :func:`angles_from_counts`,
  :func:`measure_position`, :func:`velocity_filter_coefficient`, :func:`estimator_init`,
  :func:`estimator_update`, :func:`friction_capacity_contains`, :func:`plant_energy` — the
  pieces of the loop, exposed for the simulated board and deploy.
- Metrics: :func:`steady_state_error`, :func:`total_variation`, :func:`rms_torque`.

The loop, tick k (t_k = k·dt)
-----------------------------
1. Measure: θ = IK(q(t_k)) in the working mode; with ``quantize`` the encoder reading is
   θ̂ = h + Δ·round((θ − h)/Δ), Δ = ``DriveParams.rad_per_count`` = 2π/(cpr·N), h =
   ``home_offset`` (the mid-count convention: a counter value n read as h + n·Δ is within ±Δ/2
   of the truth when the counter is zeroed half a count from the edge — deploy must use the same
   reading); with ``quantizer="uniform"`` θ̂ = θ + Δ·u_k instead (the smooth model, u_k
   uniform in ±½ count, seeded per scenario).  q̂_k = FK(θ̂) (eqs. (3)–(5)).  Its derivative
   is straight through the whole chain (FK∘IK = id: the Jacobian of the reading is I), so
   gradients flow through the feedback.
2. Estimate the velocity, exactly as deploy does: a first-order low-pass filtered backward
   difference of the measured positions,
       v̂_k = a·v̂_{k−1} + (1 − a)·(q̂_k − q̂_{k−1})/dt,   a = exp(−2π f_c dt),
   started with q̂_{−1} = q̂_0, v̂_{−1} = 0 (the estimator does not know q̇0).  f_c → ∞ gives
   the raw difference (a = 0).
3. Control: τ_cmd,k = controller.update(state, q̂_k, v̂_k, target) for a set point, or, with a
   ``reference``, controller.update(state, q̂_k, v̂_k, q_d,k, q̇_d,k, q̈_d,k) with row k of the
   reference (fed to the ``lax.scan`` as a per-tick input; ``Scenario.target`` is then not used
   by the loop).  The SMC law (26) uses all three through q̇_r = q̇_d − Λe and q̈_r = q̈_d − Λė
   (:func:`redpar.control.smc_force`); PD (16) uses q_d and q̇_d.  A controller built by hand
   follows a reference only if its ``update`` takes the two extra arguments.
4. Apply: τ_k = τ_cmd,k (``delay_steps=0``) or τ_cmd,k−1 (``delay_steps=1``, τ_cmd,−1 = 0), then
   with ``saturate`` each component is clipped to ±``torque_limit`` (the amplifier; counted in
   ``saturated``).  τ_k is held on [t_k, t_k+1) (ZOH).
5. Integrate the plant over dt with ``substeps`` classical RK4 steps (h = dt/substeps).
6. Divergence: a non-finite state, a pose that is unreachable or singular
   (:func:`~redpar.model_jax.pose_valid` with ε = 1e-6), or ‖q̇‖ > ``max_speed`` sets the flag;
   from that tick on the state is frozen (never NaN), and the eager wrappers raise.

The plant, M̂ q̈ + Ĉ q̇ + N̂ + Jᵀ f = Jᵀ τ (eq. (31))
-----------------------------------------------------
M̂, Ĉ, N̂, J from :func:`redpar.model_jax.task_dynamics` of ``plant.robot(robot)`` (rotor inertia
N²J_m added at each actuated joint).  Friction at the actuated joints, ω = q̇_a = J q̇:

- ``"none"``: f = 0 (the paper's design model).
- ``"smooth"``: f = b ω + τ_c tanh(ω/ω₀), ω₀ = ``FrictionParams.smoothing_velocity`` (for
  gradients).
- ``"stick_slip"``: Coulomb friction that really sticks, by a task-space Karnopp / time-stepping
  rule.  The joints' Coulomb torques |f_i| ≤ τ_c,i act on the end point through Jᵀ, so the
  task-space forces static friction can supply form the zonotope Z = {Jᵀf : |f_i| ≤ τ_c,i} (a
  hexagon whose edges are parallel to the rows of J).  At the start of each substep let
  F_a = Jᵀ(τ − bω) − Ĉq̇ − N̂ be the applied (non-Coulomb) task force and F* = F_a + M̂q̇/h the
  force friction would have to cancel to bring the end point to rest within the substep (the
  implicit-Euler stick condition).  If F* ∈ Z the plant **sticks**: q̇ ← 0 and q stays (exactly).
  Otherwise it slips: RK4 with f = bω + τ_c sgn(ω), the sign taken from ω = Jq̇ at each stage
  (from J M̂⁻¹F_a, the direction of the impending motion, where q̇ = 0 exactly).  Membership of the
  zonotope is a closed form: F ∈ Z iff |n_kᵀF| ≤ Σ_i τ_c,i |n_kᵀJ_i| for the normals n_k ⟂ J_k
  (k = 1, 2, 3).  Limitation: a motion that keeps one joint at rest while the others slide (q̇ ⟂
  J_k) is not given a separate static state; that joint's friction chatters within the substep
  there, which has measure zero in the experiments.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from . import kernels as kn
from . import model_jax as mj
from ._pytree import is_concrete, pytree_dataclass
from ._types import Array, Mask, Mat32, Scalar, Vec2, Vec3
from ._xla import CompileOptions
from .control import Controller
from .errors import InvalidInputError, ParameterError, SimulationDiverged
from .params import DriveParams, FrictionParams, PlantParams, RobotParams

__all__ = [
    "DEFAULT_VELOCITY_CUTOFF_HZ",
    "CompileOptions",
    "FRICTION_MODES",
    "QUANTIZERS",
    "EstimatorState",
    "PlantState",
    "Reference",
    "Scenario",
    "SimConfig",
    "Trajectory",
    "angles_from_counts",
    "encoder_counts",
    "estimator_init",
    "estimator_update",
    "friction_capacity_contains",
    "make_batch_simulator",
    "measure_position",
    "plant_derivative",
    "plant_energy",
    "plant_step",
    "rms_torque",
    "saturate_torque",
    "simulate",
    "simulate_batch",
    "stack_scenarios",
    "steady_state_error",
    "total_variation",
    "velocity_filter_coefficient",
]

#: Friction models of the plant (see the module docstring).
FRICTION_MODES: tuple[str, ...] = ("smooth", "stick_slip", "none")

#: Encoder models of ``SimConfig.quantizer``: the rounding itself, or its additive uniform-noise model.
QUANTIZERS: tuple[str, ...] = ("round", "uniform")

#: Default bandwidth of the velocity estimator [Hz].  The raw 1 kHz difference of 1×-quadrature
#: encoder positions is noisy (one count, ≈ 36 µm at C, per ms is 36 mm/s); 100 Hz removes most
#: of that while adding only ≈ 1.6 ms of lag (a = exp(−2π·100·1e-3) ≈ 0.53), which keeps the
#: paper's PD and the SMC inside their sampled-loop stability margins.
DEFAULT_VELOCITY_CUTOFF_HZ: float = 100.0

#: Divergence test: |sin α_i| and σ_min(U) must stay above this (docs/model.md §3 margins).
_DIVERGENCE_EPS = 1e-6


#: The loop unrolls up to this many RK4 substeps per tick (XLA then fuses across them: a little
#: faster at 4, at some compile time, ``python -m benchmarks sim``); more stay a rolled loop.
_UNROLL_SUBSTEPS = 4


# --------------------------------------------------------------------------- data


@pytree_dataclass
class Scenario:
    """One closed-loop experiment.  Every leaf is an array, so a batch of scenarios is one
    Scenario whose leaves carry a leading batch axis (see :func:`stack_scenarios`).

    - ``target`` (2,) m: the set point q_d (world frame); a run that follows a :class:`Reference` does
      not use it (metrics may: set it to the reference's last point).
    - ``q0`` (2,) m, ``qd0`` (2,) m/s: the true initial state.
    - ``robot``: the TRUE robot (masses may differ from the controller's model; optional
      end-effector mass).  Rotor inertia is added by the plant (``plant.robot(robot)``).
    - ``plant``: drives (limits, encoder) and friction.
    - ``velocity_cutoff_hz`` () Hz: bandwidth f_c of the velocity estimator.
    - ``noise_seed`` (): seeds the encoder-noise realisation of ``SimConfig(quantizer="uniform")``
      (an integer stored as a float, like every other leaf; unused by the exact quantiser).
    """

    target: Any
    q0: Any
    qd0: Any
    robot: RobotParams
    plant: PlantParams
    velocity_cutoff_hz: Any
    noise_seed: Any

    @classmethod
    def make(cls, target: Sequence[float] | Array, q0: Sequence[float] | Array,
             qd0: Sequence[float] | Array = (0.0, 0.0), robot: RobotParams | None = None,
             plant: PlantParams | None = None,
             velocity_cutoff_hz: float = DEFAULT_VELOCITY_CUTOFF_HZ, noise_seed: int = 0) -> Scenario:
        """A validated scenario (the paper's robot and the default plant unless given).

        Raises :class:`InvalidInputError` for wrong shapes or non-finite values, and
        :class:`~redpar.errors.UnreachablePoseError` if ``q0`` or ``target`` is out of reach.
        """
        robot = RobotParams.paper() if robot is None else robot
        plant = PlantParams.default() if plant is None else plant
        if not isinstance(robot, RobotParams):
            raise InvalidInputError(f"Scenario.robot must be RobotParams, got {type(robot).__name__}")
        if not isinstance(plant, PlantParams):
            raise InvalidInputError(f"Scenario.plant must be PlantParams, got {type(plant).__name__}")
        vals = {}
        for name, v in (("target", target), ("q0", q0), ("qd0", qd0)):
            arr = np.asarray(v, dtype=np.float64)
            if arr.shape != (2,) or not np.all(np.isfinite(arr)):
                raise InvalidInputError(f"Scenario.{name}: expected 2 finite numbers, got {v!r}")
            vals[name] = jnp.asarray(arr)
        fc = float(velocity_cutoff_hz)
        if not (np.isfinite(fc) and fc > 0):
            raise InvalidInputError(f"Scenario.velocity_cutoff_hz must be > 0, got {velocity_cutoff_hz!r}")
        if not (isinstance(noise_seed, int | np.integer) and 0 <= int(noise_seed) < 2**32):
            raise InvalidInputError(
                f"Scenario.noise_seed must be an integer in [0, 2**32), got {noise_seed!r}")
        for name in ("target", "q0"):
            mj.inverse_kinematics(robot, vals[name])  # raises UnreachablePoseError eagerly
        return cls(target=vals["target"], q0=vals["q0"], qd0=vals["qd0"], robot=robot, plant=plant,
                   velocity_cutoff_hz=jnp.asarray(fc), noise_seed=jnp.asarray(float(noise_seed)))


def stack_scenarios(scenarios: Sequence[Scenario]) -> Scenario:
    """Stack scenarios into one batched Scenario (leading axis on every leaf)."""
    if len(scenarios) == 0:
        raise InvalidInputError("stack_scenarios: need at least one scenario")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *scenarios)


@pytree_dataclass
class Reference:
    """A reference trajectory sampled at the control period: q_d(t_k), q̇_d(t_k), q̈_d(t_k) at
    t_k = k·dt, k = 0 … T−1 (world frame).

    - ``q`` m, ``qd`` m/s, ``qdd`` m/s²: each (T, 2) — one reference shared by every scenario —
      or (B, T, 2), one per scenario of a batch.  T must be the run's tick count
      (:attr:`SimConfig.steps`).

    The closed loop feeds row k to the law at tick k (the SMC law (26) uses all three: q̇_r =
    q̇_d − Λe, q̈_r = q̈_d − Λė; PD (16) uses q_d and q̇_d).  Build one with :meth:`make`, or
    convert any object with ``q``, ``qd``, ``qdd`` attributes (a task's sampled reference) with
    :meth:`of`.  A PyTree: it may be traced (differentiated, or an argument of ``jit``).
    """

    q: Any
    qd: Any
    qdd: Any

    @classmethod
    def make(cls, q: Array | Sequence[Sequence[float]], qd: Array | None = None,
             qdd: Array | None = None) -> Reference:
        """A validated reference: ``q`` (T, 2) or (B, T, 2) [m]; ``qd`` [m/s] and ``qdd`` [m/s²] of the
        same shape (zeros when left out).  :class:`InvalidInputError` for a wrong shape or a
        non-finite value."""
        arrs = {}
        for name, v in (("q", q), ("qd", qd), ("qdd", qdd)):
            if v is None:
                continue
            arr = jnp.asarray(v, jnp.float64)
            if arr.ndim not in (2, 3) or arr.shape[-1] != 2 or arr.shape[-2] < 1:
                raise InvalidInputError(f"Reference.{name}: expected shape (T, 2) or (B, T, 2), "
                                        f"got {arr.shape}")
            if is_concrete(arr) and not bool(jnp.all(jnp.isfinite(arr))):
                raise InvalidInputError(f"Reference.{name}: must be finite")
            arrs[name] = arr
        if "q" not in arrs:
            raise InvalidInputError("Reference.q is required")
        shape = arrs["q"].shape
        for name in ("qd", "qdd"):
            if name not in arrs:
                arrs[name] = jnp.zeros(shape)
            elif arrs[name].shape != shape:
                raise InvalidInputError(f"Reference.{name}: expected the shape of q {shape}, "
                                        f"got {arrs[name].shape}")
        return cls(**arrs)

    @classmethod
    def of(cls, reference: Any) -> Reference:
        """``reference`` as a :class:`Reference`: itself, or built by :meth:`make` from the ``q``,
        ``qd`` and ``qdd`` attributes of any other object (e.g. a task's sampled reference)."""
        if isinstance(reference, Reference):
            return reference
        try:
            q, qd, qdd = reference.q, reference.qd, reference.qdd
        except AttributeError:
            raise InvalidInputError(f"reference must be a redpar.sim.Reference or have q, qd and qdd "
                                    f"arrays, got {type(reference).__name__}") from None
        return cls.make(q, qd, qdd)

    @property
    def steps(self) -> int:
        """T, the number of ticks the reference covers."""
        return int(jnp.shape(self.q)[-2])

    @property
    def batched(self) -> bool:
        """True for one reference per scenario ((B, T, 2) leaves)."""
        return len(jnp.shape(self.q)) == 3


@dataclasses.dataclass(frozen=True, init=False)
class SimConfig:
    """Static settings of a simulation (hashable: changing one recompiles).

    - ``duration`` s (default 3.0) and ``dt`` s, the control period (1e-3, the paper's 1 kHz);
      T = round(duration/dt) ticks.
    - ``substeps``: RK4 steps of the plant per tick (4: h = 0.25 ms).
    - ``delay_steps``: 0 or 1 sample of computation delay.
    - ``friction``: "smooth" (differentiable; the default, for tuning), "stick_slip" (for
      evaluation) or "none".
    - ``quantize``: encoder quantisation; ``saturate``: clip torques at ``torque_limit``.
    - ``quantizer`` (with ``quantize``): "round", the encoder itself (the reading is the nearest
      count, :func:`measure_position`), or "uniform", its smooth statistical model: the joint
      angle plus Δ·u_k, u_k ~ U(−½, ½) independent per tick and joint (the quantisation error's
      classical model, exact in distribution when the angle moves over many counts).  A run's
      u_k are fixed by the scenario's ``noise_seed`` (common random numbers), so the simulated
      loss is a smooth, deterministic function of the gains — the training objective's model.
    - ``gradient_window`` ticks (0: off): truncated back-propagation — the reverse-mode
      derivative does not flow through the state carried across every ``gradient_window``-th
      tick (each window's gradient starts from that window's initial state, held fixed).  The
      values are unchanged; a gradient through a long stretch of a locally unstable loop (a
      chattering scenario) cannot grow beyond one window's amplification.
    - ``max_speed`` m/s: a task speed above this counts as divergence.
    - ``compile``: how the loop is traced (:class:`CompileOptions`: materialisation, unrolling,
      remat, gravity terms); no effect on values beyond rounding.
    - ``remat`` (keyword, and a read-only attribute): ``compile.remat``, each tick wrapped in
      :func:`jax.checkpoint` for reverse mode (the tuning gradient).  Given, it overrides
      ``compile.remat``; ``dataclasses.replace(cfg, remat=...)`` works too.
    """

    duration: float
    dt: float
    substeps: int
    delay_steps: int
    friction: str
    quantize: bool
    saturate: bool
    max_speed: float
    compile: CompileOptions
    quantizer: str
    gradient_window: int

    def __init__(self, duration: float = 3.0, dt: float = 1e-3, substeps: int = 4, delay_steps: int = 1,
                 friction: str = "smooth", quantize: bool = True, saturate: bool = True,
                 max_speed: float = 20.0, remat: bool | None = None,
                 compile: CompileOptions = CompileOptions(), quantizer: str = "round",
                 gradient_window: int = 0) -> None:
        if not isinstance(compile, CompileOptions):
            raise ParameterError(f"SimConfig.compile must be a CompileOptions, got {compile!r}")
        if remat is not None:
            if not isinstance(remat, bool):
                raise ParameterError(f"SimConfig.remat must be True or False, got {remat!r}")
            compile = dataclasses.replace(compile, remat=remat)
        for name, value in (("duration", duration), ("dt", dt), ("substeps", substeps),
                            ("delay_steps", delay_steps), ("friction", friction), ("quantize", quantize),
                            ("saturate", saturate), ("max_speed", max_speed), ("compile", compile),
                            ("quantizer", quantizer), ("gradient_window", gradient_window)):
            object.__setattr__(self, name, value)
        self.__post_init__()

    def __post_init__(self) -> None:
        if not (isinstance(self.dt, int | float) and self.dt > 0 and np.isfinite(self.dt)):
            raise ParameterError(f"SimConfig.dt must be a positive number of seconds, got {self.dt!r}")
        if not (isinstance(self.duration, int | float) and np.isfinite(self.duration)
                and self.duration >= self.dt):
            raise ParameterError(f"SimConfig.duration must be >= dt = {self.dt}, got {self.duration!r}")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ParameterError(f"SimConfig.substeps must be an integer >= 1, got {self.substeps!r}")
        if self.delay_steps not in (0, 1):
            raise ParameterError(f"SimConfig.delay_steps must be 0 or 1, got {self.delay_steps!r}")
        if self.friction not in FRICTION_MODES:
            raise ParameterError(f"SimConfig.friction must be one of {FRICTION_MODES}, got {self.friction!r}")
        if not (isinstance(self.max_speed, int | float) and self.max_speed > 0):
            raise ParameterError(f"SimConfig.max_speed must be > 0, got {self.max_speed!r}")
        if self.quantizer not in QUANTIZERS:
            raise ParameterError(f"SimConfig.quantizer must be one of {QUANTIZERS}, got {self.quantizer!r}")
        if not (isinstance(self.gradient_window, int) and not isinstance(self.gradient_window, bool)
                and self.gradient_window >= 0):
            raise ParameterError(f"SimConfig.gradient_window must be an integer >= 0 (ticks), "
                                 f"got {self.gradient_window!r}")

    @property
    def remat(self) -> bool:
        """``compile.remat``: each tick checkpointed for reverse mode."""
        return self.compile.remat

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain values (for JSON records): the fields, ``remat``, and ``compile``
        as a dict."""
        return {**{f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "compile"},
                "remat": self.remat, "compile": dataclasses.asdict(self.compile)}

    @property
    def steps(self) -> int:
        """Number of control ticks T."""
        return max(1, int(round(self.duration / self.dt)))


class PlantState(NamedTuple):
    """The plant's state: end point q (2,) m and its velocity q̇ (2,) m/s (world frame)."""

    q: Vec2
    qd: Vec2


class EstimatorState(NamedTuple):
    """The velocity estimator's memory: last measured position (2,) m and estimate (2,) m/s."""

    q_prev: Vec2
    v: Vec2


class Trajectory(NamedTuple):
    """One closed-loop run (a leading batch axis on every field from :func:`simulate_batch`)."""

    t: Array  #: (T,) s, t_k = k·dt
    q: Array  #: (T, 2) m, true end point at t_k
    qd: Array  #: (T, 2) m/s, true velocity at t_k
    q_est: Array  #: (T, 2) m, the controller's position (FK of the encoder reading)
    qd_est: Array  #: (T, 2) m/s, the controller's velocity estimate
    tau_cmd: Array  #: (T, 3) N·m, controller output at t_k
    tau: Array  #: (T, 3) N·m, torque applied on [t_k, t_{k+1}) (delayed, saturated)
    saturated: Array  #: (T,) bool, the applied torque was clipped at tick k
    stuck: Array  #: (T,) bool, stick–slip plant at rest (stuck) at the end of tick k
    q_final: Array  #: (2,) m, state at t_T
    qd_final: Array  #: (2,) m/s
    diverged: Array  #: () bool
    diverged_tick: Array  #: () int, first tick whose result was invalid, −1 if none
    saturation_count: Array  #: () int, number of ticks with saturation


# --------------------------------------------------------------------------- small helpers
#
# The loop is written in components: a vector is a pair of arrays (x, y), a per-joint quantity
# one array whose leading axis (3) is the joint, and every array may carry trailing batch axes
# (the batch-last layout of the closed loop, see ``_to_batch_last``).
# No small matrix is built on the hot path: XLA:CPU would recompute the model inside every
# kernel that interleaves entries into (…, 2, 2) or (…, 3, 2) arrays.


_sum3 = kn.sum_arms

#: A task vector in components: (x, y), arrays of a common shape.
Pair = tuple[Array, Array]


def _capacity_contains(jx: Array, jy: Array, coulomb: Array, fx: Array, fy: Array) -> Mask:
    """:func:`friction_capacity_contains` in components (J's columns ``jx``, ``jy`` (3, ...))."""
    inside = None
    for k in range(3):
        nx, ny = -jy[k], jx[k]  # n_k ⟂ J_k (row k of J)
        support = _sum3(jnp.abs(nx * jx + ny * jy) * coulomb)  # h_Z(n_k) = Σ_i τ_c,i |n_kᵀJ_i|
        ok = jnp.abs(nx * fx + ny * fy) <= support * (1.0 + 1e-12)
        inside = ok if inside is None else inside & ok
    return inside


def friction_capacity_contains(jac: Mat32, coulomb: Vec3, force: Vec2) -> Mask:
    """True when the task force ``force`` (2,) N lies in Z = {Jᵀf : |f_i| ≤ τ_c,i}, the set of
    forces the joints' static friction can hold (closed form, see the module docstring).

    Args:
        jac: J (3, 2) [rad/m]; coulomb: τ_c (3,) [N·m]; force: (2,) [N].
    """
    jac = jnp.asarray(jac)
    force = jnp.asarray(force)
    return _capacity_contains(jac[:, 0], jac[:, 1], jnp.asarray(coulomb), force[0], force[1])


# --------------------------------------------------------------------------- measurement


def _any3(x: Array) -> Mask:
    return x[0] | x[1] | x[2]


def saturate_torque(drive: DriveParams, tau: Vec3) -> tuple[Vec3, Mask]:
    """Clip each joint torque to ±``torque_limit`` (the amplifier).  Returns (τ, clipped?)."""
    lim = drive.torque_limit
    return jnp.clip(tau, -lim, lim), _any3(jnp.abs(tau) > lim)


def encoder_counts(drive: DriveParams, theta: Vec3) -> Vec3:
    """Counter values for joint angles θ (3,) rad: sign·round((θ − home)/Δ) (float, integral)."""
    return drive.encoder_sign * jnp.round((theta - drive.home_offset) / drive.rad_per_count)


def angles_from_counts(drive: DriveParams, counts: Vec3) -> Vec3:
    """Joint angles read from counter values: home + Δ·sign·n (3,) rad (mid-count convention)."""
    return drive.home_offset + drive.rad_per_count * drive.encoder_sign * counts


def _measure(robot: RobotParams, drive: DriveParams, qx: Array, qy: Array,
             quantize: bool, split: bool = False, noise: Array | None = None) -> tuple[Array, Array]:
    """:func:`measure_position` in components: IK angles, quantised, then FK.

    ``noise`` (3, *S), in counts: the uniform quantiser model (``SimConfig.quantizer``) reads
    θ + Δ·noise instead of rounding.

    Derivative: the identity (straight through the whole encoder chain, FK∘IK = id), i.e.
    q̂ = q + stop_gradient(FK(θ̂) − q).  Differentiating through atan2, the rounding's
    straight-through estimate and FK instead gives J_FK(θ̂) J_IK(q) = I + O(Δ) at a cost
    comparable to the plant's, and XLA:CPU compiles that backward pass badly.  Without
    quantisation FK(IK(q)) = q, so q is returned as it is.  ``split``: the compile choice
    ``CompileOptions.materialise``.
    """
    if not quantize:
        return qx, qy

    def reading(qx: Array, qy: Array) -> tuple[Array, Array]:
        g = kn.arm_geometry(robot, (qx, qy), split=split)
        theta = kn.atan2(g.vy, g.vx)
        delta = drive.rad_per_count
        if noise is None:
            theta = drive.home_offset + delta * jnp.round((theta - drive.home_offset) / delta)
        else:
            theta = theta + delta * noise
        return kn.forward_kinematics_entries(robot, theta)

    hx, hy = jax.lax.stop_gradient(reading(qx, qy))
    return qx + jax.lax.stop_gradient(hx - qx), qy + jax.lax.stop_gradient(hy - qy)


def measure_position(robot: RobotParams, drive: DriveParams, q: Vec2, quantize: bool = True) -> Vec2:
    """What the controller sees of the end point: FK of the (quantised) encoder angles (2,) m."""
    q = kn.check_pose(robot, q, nonsingular=False)
    return jnp.stack(_measure(robot, drive, q[0], q[1], quantize))


def velocity_filter_coefficient(cutoff_hz: Scalar | float, dt: float) -> Scalar:
    """a = exp(−2π f_c dt), the pole of the estimator's first-order low-pass."""
    return jnp.exp(-2.0 * jnp.pi * cutoff_hz * dt)


def estimator_init(q_meas: Vec2) -> EstimatorState:
    """Estimator memory at the first tick: q̂_{−1} = q̂_0, v̂_{−1} = 0."""
    return EstimatorState(q_prev=q_meas, v=jnp.zeros_like(q_meas))


def _filter(a: Array, v: Array, q_meas: Array, q_prev: Array, dt: float) -> Array:
    return a * v + (1.0 - a) * (q_meas - q_prev) / dt


def estimator_update(state: EstimatorState, q_meas: Vec2, cutoff_hz: Scalar | float,
                     dt: float) -> tuple[Vec2, EstimatorState]:
    """v̂_k = a v̂_{k−1} + (1 − a)(q̂_k − q̂_{k−1})/dt, a = exp(−2π f_c dt).  Returns (v̂_k, state)."""
    v = _filter(velocity_filter_coefficient(cutoff_hz, dt), state.v, q_meas, state.q_prev, dt)
    return v, EstimatorState(q_prev=q_meas, v=v)


# --------------------------------------------------------------------------- plant


def _accel_td(td: Any, fr: FrictionParams, vx: Array, vy: Array, tau: Array, mode: str,
              at_start: bool = False) -> tuple[Array, Array, Array, Array]:
    """(q̈_x, q̈_y, F_a,x, F_a,y) from precomputed task dynamics (J, M̂ and h = Ĉq̇ + N̂ in
    entries, :func:`redpar.kernels.dynamics_action` with w = q̇): M̂q̈ = Jᵀ(τ − f(Jq̇)) − h.

    F_a = Jᵀ(τ − bω) − Ĉq̇ − N̂ is the applied non-Coulomb task force.  In "stick_slip" at the start
    of a substep (the only place q̇ can be exactly 0, after sticking) the Coulomb sign at rest is
    that of the impending motion J M̂⁻¹F_a."""
    omega = td.jx * kn.arms(vx) + td.jy * kn.arms(vy)
    bx, by = -td.h_x, -td.h_y
    m = (td.m_xx, td.m_xy, td.m_xy, td.m_yy)
    if mode == "none":
        ax, ay = kn.solve2(*m, _sum3(td.jx * tau) + bx, _sum3(td.jy * tau) + by)
        zero = jnp.zeros_like(ax)
        return ax, ay, zero, zero
    net = tau - fr.viscous * omega
    fax = _sum3(td.jx * net) + bx
    fay = _sum3(td.jy * net) + by
    if mode == "smooth":
        # one sum per component (F_a, the sum without Coulomb, is only needed for sticking)
        drive = net - fr.coulomb * jnp.tanh(omega * (1.0 / fr.smoothing_velocity))
        ax, ay = kn.solve2(*m, _sum3(td.jx * drive) + bx, _sum3(td.jy * drive) + by)
        return ax, ay, fax, fay
    else:
        direction = omega
        if at_start:
            ix, iy = kn.solve2(*m, fax, fay)
            impending = td.jx * kn.arms(ix) + td.jy * kn.arms(iy)
            direction = jnp.where((vx == 0.0) & (vy == 0.0), impending, omega)
        coul = fr.coulomb * jnp.sign(direction)
    ax, ay = kn.solve2(*m, fax - _sum3(td.jx * coul), fay - _sum3(td.jy * coul))
    return ax, ay, fax, fay


def plant_derivative(robot: RobotParams, plant: PlantParams, state: PlantState, tau: Vec3,
                     friction_mode: str = "smooth") -> PlantState:
    """(q̇, q̈) of the plant (eq. (31) with rotor inertia), for a constant torque τ (3,) N·m.

    ``friction_mode`` "stick_slip" gives the slipping dynamics (f = bω + τ_c sgn ω); the
    sticking logic lives in :func:`plant_step`.
    """
    _check_mode(friction_mode)
    rob = plant.robot(robot)
    q = kn.check_pose(rob, state.q, nonsingular=True)
    qd = kn.check_shape("qd", state.qd, (2,))
    td = kn.dynamics_action(rob, q, qd, qd)
    ax, ay, _, _ = _accel_td(td, plant.friction, qd[0], qd[1], jnp.asarray(tau, jnp.float64),
                             friction_mode, at_start=True)
    return PlantState(state.qd, jnp.stack([ax, ay]))


def _substep(rob: RobotParams, fr: FrictionParams, x: tuple[Array, ...], tau: Array, h: float,
             mode: str, k: Any, opts: CompileOptions) -> tuple[Array, ...]:
    """One classical RK4 step of length h on x = (q_x, q_y, v_x, v_y), with the stick test of
    "stick_slip" (4 model evaluations: the first stage's task dynamics also serve the stick
    test; ``k``: the robot's :func:`redpar.kernels.arm_constants`; ``opts``: resolved
    compile choices, ``gravity`` a bool).  Returns (q_x, q_y, v_x, v_y, stuck)."""
    qx, qy, vx, vy = x
    split, gravity = opts.materialise, bool(opts.gravity)

    def dyn(px: Array, py: Array, wx: Array, wy: Array) -> Any:
        return kn.dynamics_action(rob, (px, py), (wx, wy), (wx, wy), split=split, k=k, gravity=gravity)

    td0 = dyn(qx, qy, vx, vy)
    k1ax, k1ay, fax, fay = _accel_td(td0, fr, vx, vy, tau, mode, at_start=True)

    def acc(px: Array, py: Array, wx: Array, wy: Array) -> tuple[Array, Array]:
        return _accel_td(dyn(px, py, wx, wy), fr, wx, wy, tau, mode)[:2]

    hh = 0.5 * h
    v2x, v2y = vx + hh * k1ax, vy + hh * k1ay
    k2ax, k2ay = acc(qx + hh * vx, qy + hh * vy, v2x, v2y)
    v3x, v3y = vx + hh * k2ax, vy + hh * k2ay
    k3ax, k3ay = acc(qx + hh * v2x, qy + hh * v2y, v3x, v3y)
    v4x, v4y = vx + h * k3ax, vy + h * k3ay
    k4ax, k4ay = acc(qx + h * v3x, qy + h * v3y, v4x, v4y)
    w = h / 6.0
    q1x = qx + w * (vx + 2.0 * v2x + 2.0 * v3x + v4x)
    q1y = qy + w * (vy + 2.0 * v2y + 2.0 * v3y + v4y)
    v1x = vx + w * (k1ax + 2.0 * k2ax + 2.0 * k3ax + k4ax)
    v1y = vy + w * (k1ay + 2.0 * k2ay + 2.0 * k3ay + k4ay)
    if mode != "stick_slip":
        return q1x, q1y, v1x, v1y, jnp.zeros(jnp.shape(q1x), bool)
    # stick when static friction can cancel F_a and bring q̇ to 0 within h (implicit Euler)
    stick = _capacity_contains(td0.jx, td0.jy, fr.coulomb, fax + (td0.m_xx * vx + td0.m_xy * vy) / h,
                               fay + (td0.m_xy * vx + td0.m_yy * vy) / h)
    return (jnp.where(stick, qx, q1x), jnp.where(stick, qy, q1y), jnp.where(stick, 0.0, v1x),
            jnp.where(stick, 0.0, v1y), stick)


def _check_mode(mode: str) -> None:
    if mode not in FRICTION_MODES:
        raise InvalidInputError(f"friction_mode must be one of {FRICTION_MODES}, got {mode!r}")


#: The compile choices of the pieces called on their own (:func:`plant_step`): a rolled loop over
#: the substeps, the gravity terms computed.
_PIECEWISE = CompileOptions(unroll=False, gravity=True)


def _plant_step(rob: RobotParams, fr: FrictionParams, x: tuple[Array, ...], tau: Array, dt: float,
                mode: str, substeps: int, opts: CompileOptions = _PIECEWISE,
                k: Any = None) -> tuple[Array, ...]:
    """``substeps`` RK4 steps on x = (q_x, q_y, v_x, v_y); returns (q_x, q_y, v_x, v_y, stuck).

    ``opts``: resolved compile choices (``unroll`` and ``gravity`` bools).  Rolled (one copy of
    the RK4 body in the compiled program: compile time) unless ``opts.unroll``: the closed
    loop's few substeps, and always the rematerialised tick of reverse mode, where a rolled loop
    would store its per-substep residuals in an inner loop (a slower gradient,
    ``python -m benchmarks.bench_tuning``).  The robot's
    :func:`redpar.kernels.arm_constants` are computed once here for the 4·``substeps``
    model evaluations (``k``: given); hoisted out of the closed loop instead, they made the
    reverse pass of the rematerialised tick slower (``bench_tuning``).  ``opts.gravity`` False:
    the robot is known to be horizontal (no N̂ terms)."""
    h = dt / substeps
    k = kn.arm_constants(rob) if k is None else k

    def body(_: Array, c: tuple[Array, ...]) -> tuple[Array, ...]:
        return _substep(rob, fr, c[:4], tau, h, mode, k, opts)

    return jax.lax.fori_loop(0, substeps, body, (*x, jnp.zeros(jnp.shape(x[0]), bool)),
                             unroll=bool(opts.unroll))


def plant_step(robot: RobotParams, plant: PlantParams, state: PlantState, tau: Vec3, dt: float,
               friction_mode: str = "stick_slip", substeps: int = 4) -> PlantState:
    """Advance the plant over one zero-order-hold interval of length ``dt`` [s] with the torque
    τ (3,) N·m held constant: ``substeps`` RK4 steps (stick–slip logic per substep).

    ``robot`` is the true robot without rotor inertia (added here).  Used by the closed loop and
    by the deploy package's simulated board.  Pure and jit-able; no saturation (see
    :func:`saturate_torque`).
    """
    _check_mode(friction_mode)
    if not (isinstance(substeps, int) and substeps >= 1):
        raise InvalidInputError(f"substeps must be an integer >= 1, got {substeps!r}")
    q = kn.check_shape("q", state[0], (2,))
    qd = kn.check_shape("qd", state[1], (2,))
    qx, qy, vx, vy, _ = _plant_step(plant.robot(robot), plant.friction, (q[0], q[1], qd[0], qd[1]),
                                    jnp.asarray(tau, jnp.float64), dt, friction_mode, substeps)
    return PlantState(jnp.stack([qx, qy]), jnp.stack([vx, vy]))


def plant_energy(robot: RobotParams, plant: PlantParams, state: PlantState) -> Scalar:
    """Kinetic energy ½q̇ᵀM̂q̇ of the rotor-loaded plant [J] (no potential: horizontal robot)."""
    rob = plant.robot(robot)
    m = mj.task_dynamics(rob, state.q, state.qd).mass
    return 0.5 * state.qd @ m @ state.qd


# --------------------------------------------------------------------------- closed loop


def _valid_state(robot: RobotParams, qx: Array, qy: Array, vx: Array, vy: Array,
                 max_speed: float, split: bool = False) -> Mask:
    finite = jnp.isfinite(qx) & jnp.isfinite(qy) & jnp.isfinite(vx) & jnp.isfinite(vy)
    sqx, sqy = jnp.where(finite, qx, 0.0), jnp.where(finite, qy, 0.0)
    svx, svy = jnp.where(finite, vx, 0.0), jnp.where(finite, vy, 0.0)
    ok = kn.pose_valid_entries(robot, (sqx, sqy), _DIVERGENCE_EPS, _DIVERGENCE_EPS, split=split)
    return finite & ok & (svx * svx + svy * svy < max_speed**2)


def _encoder_noise(seed: Array, steps: int) -> Array:
    """u (T, 3, *S) ~ U(−½, ½) counts: the uniform quantiser model's realisation for scenario
    seeds ``seed`` (*S) (stored as floats), one stream per scenario, independent of the batch."""
    seed = jnp.asarray(seed)
    flat = jax.lax.stop_gradient(seed).reshape(-1).astype(jnp.uint32)
    u = jax.vmap(lambda s: jax.random.uniform(jax.random.key(s), (steps, 3), jnp.float64, -0.5, 0.5))(flat)
    return jnp.moveaxis(u, 0, -1).reshape(steps, 3, *seed.shape)


#: update(ctrl, q̂_x, q̂_y, v̂_x, v̂_y, t_x, t_y[, (q̇_d,x, q̇_d,y), (q̈_d,x, q̈_d,y)]) -> (τ (3, *S), ctrl):
#: a controller in components (the last two pairs only when the loop follows a reference).
_BatchUpdate = Callable[..., tuple[Array, Any]]


def _loop(update: _BatchUpdate, ctrl0: Any, sc: Scenario, rob_plant: RobotParams,
          config: SimConfig, ref: tuple[Array, ...] | None = None) -> Trajectory:
    """The closed loop (module docstring, steps 1–6) in components.

    ``sc`` and ``rob_plant`` (the rotor-loaded true robot) are a batch in the batch-last layout
    (every leaf's batch axis last: per-joint arrays (3, B), vectors (2, B), scalars (B,)), or one
    scenario (S = (): the usual shapes, for a ``vmap`` over the batch).  In the batch-last layout
    the batch is the minor (contiguous) axis of every array, and neither the model nor the laws
    build a small matrix, so XLA:CPU fuses each stage into a few kernels over the whole batch.
    ``update`` returns τ (3, *S).  ``config``'s compile choices are resolved (``unroll``,
    ``gravity`` bools).  ``ref``: the reference's components (q_x, q_y, q̇_x, q̇_y, q̈_x, q̈_y),
    each (T, *S) (or broadcasting against it), scanned with the ticks and passed to ``update`` as
    its target and two more pairs; ``None``: the scenarios' fixed targets (the set-point program,
    with no per-tick input but the tick index).  The trajectory is returned with the batch axis
    (if any) first.
    """
    dt = config.dt
    mode = config.friction
    opts = config.compile
    split = opts.materialise
    drive = sc.plant.drive
    fr = sc.plant.friction
    q0 = jnp.asarray(sc.q0, jnp.float64)
    qd0 = jnp.asarray(sc.qd0, jnp.float64)
    tx, ty = jnp.asarray(sc.target, jnp.float64)
    a = velocity_filter_coefficient(sc.velocity_cutoff_hz, dt)

    noisy = config.quantize and config.quantizer == "uniform"
    noise = _encoder_noise(sc.noise_seed, config.steps) if noisy else None

    def measure(qx: Array, qy: Array, k: Array) -> tuple[Array, Array]:
        return _measure(sc.robot, drive, qx, qy, config.quantize, split, None if noise is None else noise[k])

    ok0 = _valid_state(sc.robot, q0[0], q0[1], qd0[0], qd0[1], config.max_speed, split)
    m0x, m0y = measure(q0[0], q0[1], jnp.asarray(0))
    zero = jnp.zeros_like(m0x)
    init = ((q0[0], q0[1], qd0[0], qd0[1]), (m0x, m0y, zero, zero), ctrl0,
            jnp.zeros((3, *jnp.shape(m0x))), ~ok0, jnp.where(ok0, -1, 0))

    def tick(carry: tuple[Any, ...], xs: Any) -> tuple[tuple[Any, ...], tuple[Array, ...]]:
        k, r = xs if ref is not None else (xs, None)
        if config.gradient_window:  # truncated back-propagation: cut the carried state's derivative
            cut = (k % config.gradient_window) == 0
            carry = (*jax.tree_util.tree_map(lambda c: jnp.where(cut, jax.lax.stop_gradient(c), c),
                                             carry[:4]), *carry[4:])
        x, (pmx, pmy, evx, evy), ctrl, tau_prev, diverged, div_tick = carry
        hx, hy = measure(x[0], x[1], k)
        evx, evy = _filter(a, evx, hx, pmx, dt), _filter(a, evy, hy, pmy, dt)
        if r is None:
            tau_cmd, ctrl = update(ctrl, hx, hy, evx, evy, tx, ty)
        else:  # the reference's row k: q_d, q̇_d, q̈_d
            tau_cmd, ctrl = update(ctrl, hx, hy, evx, evy, r[0], r[1], (r[2], r[3]), (r[4], r[5]))
        cmd_ok = jnp.isfinite(tau_cmd[0]) & jnp.isfinite(tau_cmd[1]) & jnp.isfinite(tau_cmd[2])
        tau_cmd = jnp.where(cmd_ok, tau_cmd, 0.0)
        tau_in = tau_cmd if config.delay_steps == 0 else tau_prev
        if config.saturate:
            tau_app, sat = saturate_torque(drive, tau_in)
        else:
            tau_app, sat = tau_in, jnp.zeros(jnp.shape(hx), bool)
        new = _plant_step(rob_plant, fr, x, tau_app, dt, mode, config.substeps, opts)
        ok = _valid_state(sc.robot, *new[:4], config.max_speed, split) & cmd_ok
        newly = (~diverged) & (~ok)
        diverged = diverged | ~ok
        x_new = tuple(jnp.where(diverged, old, nw) for old, nw in zip(x, new[:4], strict=True))
        carry = (x_new, (hx, hy, evx, evy), ctrl, tau_cmd, diverged, jnp.where(newly, k, div_tick))
        return carry, (*x, hx, hy, evx, evy, tau_cmd, tau_app, sat, new[4])

    ks = jnp.arange(config.steps)
    body = jax.checkpoint(tick) if opts.remat else tick
    final, ys = jax.lax.scan(body, init, ks if ref is None else (ks, ref))
    qx, qy, vx, vy, hx, hy, evx, evy, tau_cmd, tau, sat, stuck = ys

    def vec(*c: Array) -> Array:  # (T, *S) components -> (*S, T, k)
        return jnp.moveaxis(jnp.stack(c, axis=-1), 0, -2)

    def joints(t: Array) -> Array:  # (T, 3, *S) -> (*S, T, 3)
        return vec(t[:, 0], t[:, 1], t[:, 2])

    def per_tick(t: Array) -> Array:  # (T, *S) -> (*S, T)
        return jnp.moveaxis(t, 0, -1)

    (fqx, fqy, fvx, fvy), _, _, _, diverged, div_tick = final
    sat = per_tick(sat)
    return Trajectory(
        t=jnp.broadcast_to(ks * dt, sat.shape), q=vec(qx, qy), qd=vec(vx, vy), q_est=vec(hx, hy),
        qd_est=vec(evx, evy), tau_cmd=joints(tau_cmd), tau=joints(tau), saturated=sat, stuck=per_tick(stuck),
        q_final=jnp.stack([fqx, fqy], -1), qd_final=jnp.stack([fvx, fvy], -1), diverged=diverged,
        diverged_tick=div_tick, saturation_count=jnp.sum(sat.astype(jnp.int32), axis=-1))


def _to_batch_last(tree: Any, batched: bool, size: int | None = None) -> Any:
    """Every leaf with its leading batch axis moved last (``batched``), or with a trailing batch
    axis added (shared, unbatched leaves): of size 1 (it broadcasts in the batch-last loop), or
    broadcast to ``size``.

    The loop gets shared leaves (the model, the gains) at the full batch size: reverse mode then
    accumulates their cotangents elementwise in the loop carry and sums over the batch once,
    after the loop.  Broadcast inside the loop, every tick's backward pass would reduce over the
    batch inside its elementwise kernels, which XLA:CPU fuses with quadratic cost (a far slower
    gradient, ``python -m benchmarks.bench_tuning``)."""
    if batched:
        return jax.tree_util.tree_map(lambda x: jnp.moveaxis(jnp.asarray(x), 0, -1), tree)
    if size is None:
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x)[..., None], tree)
    return jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(jnp.asarray(x)[..., None], (*jnp.shape(x), size)), tree)


def _reference_components(ref: Reference, batch_last: bool) -> tuple[Array, ...]:
    """The reference's six components (q_x, q_y, q̇_x, q̇_y, q̈_x, q̈_y), ticks first: (T, B) for a
    batched reference in the batch-last layout, (T, 1) for a shared one there (it broadcasts
    against the batch), (T,) for one scenario's (``batch_last`` False: the per-scenario loop)."""
    out = []
    for f in (ref.q, ref.qd, ref.qdd):
        f = jnp.asarray(f, jnp.float64)
        for c in (0, 1):
            x = f[..., c]
            if batch_last:
                x = jnp.moveaxis(x, 0, -1) if x.ndim == 2 and ref.batched else x[..., None]
            out.append(x)
    return tuple(out)


def _takes_reference(update: Callable[..., Any]) -> bool:
    """Whether a controller's ``update`` accepts the reference's q̇_d and q̈_d (two more arguments)."""
    try:
        inspect.signature(update).bind(None, None, None, None, None, None)
    except TypeError:
        return False
    except ValueError:  # no signature to inspect (a builtin): assume it does
        return True
    return True


def _run_batch(ctrl: Controller, sc: Scenario, config: SimConfig, gains_batched: bool = False,
               update_for: Callable[[Any], Callable[..., Any]] | None = None,
               gains: Any = None, reference: Reference | None = None) -> Trajectory:
    """The one closed loop (:func:`_loop`) on a batch of scenarios (a leading axis on every leaf).

    With a :class:`~redpar.control.ComponentLaw` (``ctrl.law``: the built-in laws with their
    default distribution) the loop runs on the whole batch at once in the batch-last layout, the
    law's robot and gains laid out batch-last too (the gains batched along the scenarios with
    ``gains_batched``).  Otherwise the same loop runs on one scenario's components (shape ()),
    with ``update_for(g).update``-style per-scenario updates (``update_for(g)`` the update for
    one scenario's gains ``g``; default ``ctrl.update``), ``vmap``-ed over the batch: measured
    faster for such a controller than its ``update`` vmapped inside the batch-last loop, whose
    layout changes every tick (``update`` works on (2,) vectors).  ``reference``: a checked
    :class:`Reference` ((T, 2) shared or (B, T, 2) leaves) the law follows, or ``None`` (set points).
    """
    n = int(jnp.shape(sc.q0)[0])
    rob_plant = jax.vmap(lambda s: s.plant.robot(s.robot))(sc)
    opts = config.compile
    # broadcasting (3, 1) or (B,) against (3, B) is the point of the layout: allowed here even
    # where the caller asked NumPy rank promotion to raise
    with jax.numpy_rank_promotion("allow"):
        law = getattr(ctrl, "law", None)
        if law is not None:
            robot = _to_batch_last(law.robot, False, n)
            law_gains = _to_batch_last(law.gains, gains_batched, n)
            state0: Any = jnp.zeros((), jnp.int32)  # a tick count: the law's state is unobservable

            def update(tick: Array, hx: Array, hy: Array, vx: Array, vy: Array, tx: Array,
                       ty: Array, *des: Pair) -> tuple[Array, Array]:
                tau = law.fn(robot, law_gains, (hx, hy), (vx, vy), (tx, ty), opts.materialise, opts.gravity,
                             *des)
                return tau, tick + 1
        else:  # the same loop per scenario (components of shape ()), vmapped over the batch
            update_of = (lambda g: ctrl.update) if update_for is None else update_for
            if reference is not None and not _takes_reference(update_of(gains)):
                raise InvalidInputError("the controller's update(state, q, qd, q_des) does not take the "
                                        "reference's qd_des and qdd_des: it cannot follow a reference")

            def one(s: Scenario, rp: RobotParams, g: Any, ref: Reference | None) -> Trajectory:
                upd = update_of(g)

                def update(state: Any, hx: Array, hy: Array, vx: Array, vy: Array, tx: Array,
                           ty: Array, *des: Pair) -> tuple[Array, Any]:
                    return upd(state, jnp.stack([hx, hy]), jnp.stack([vx, vy]), jnp.stack([tx, ty]),
                               *(jnp.stack(d) for d in des))

                comps = None if ref is None else _reference_components(ref, False)
                return _loop(update, ctrl.init(), s, rp, config, comps)

            ref_axis = 0 if reference is not None and reference.batched else None
            return jax.vmap(one, in_axes=(0, 0, 0 if gains_batched else None, ref_axis))(
                sc, rob_plant, gains, reference)
        comps = None if reference is None else _reference_components(reference, True)
        return _loop(update, state0, _to_batch_last(sc, True), _to_batch_last(rob_plant, True), config, comps)


def _has_gravity(r: RobotParams) -> bool | None:
    """Whether the robot's gravity vector is non-zero; ``None`` when it is traced (unknown)."""
    return bool(np.any(np.asarray(r.gravity) != 0)) if is_concrete(r.gravity) else None


def _horizontal(*robots: RobotParams) -> bool:
    """True when every robot's gravity vector is concrete and zero (the paper's robot lies on a
    table): the model's N̂ terms can then be left out of the compiled loop."""
    return all(_has_gravity(r) is False for r in robots)


def _resolve(config: SimConfig, robots: Sequence[RobotParams]) -> SimConfig:
    """``config`` with its compile choices made concrete for a call on ``robots`` (the plant's and
    the controller's model): ``gravity`` None → whether any robot may have gravity (checked
    against ``False``), ``unroll`` None → unroll up to 4 substeps, and always with remat."""
    c = config.compile
    gravity = c.gravity
    if gravity is None:
        gravity = not _horizontal(*robots)
    elif gravity is False and any(_has_gravity(r) for r in robots):
        raise InvalidInputError("CompileOptions(gravity=False) (make_batch_simulator(gravity=False)) "
                                "with a robot whose gravity is not zero")
    unroll = c.unroll if c.unroll is not None else (c.remat or config.substeps <= _UNROLL_SUBSTEPS)
    return dataclasses.replace(config, compile=dataclasses.replace(c, gravity=bool(gravity),
                                                                   unroll=bool(unroll)))


def _check_inputs(controller: Controller, sc: Scenario, config: SimConfig, batched: bool) -> None:
    if not isinstance(config, SimConfig):
        raise InvalidInputError(f"config must be a SimConfig, got {type(config).__name__}")
    if not isinstance(sc, Scenario):
        raise InvalidInputError(f"scenario must be a Scenario, got {type(sc).__name__}")
    if not (isinstance(controller, Controller) or (hasattr(controller, "init")
                                                   and hasattr(controller, "update"))):
        raise InvalidInputError(f"controller must be a redpar.control.Controller, got {type(controller)}")
    lead = 1 if batched else 0
    for name, shape in (("target", (2,)), ("q0", (2,)), ("qd0", (2,)), ("velocity_cutoff_hz", ())):
        s = jnp.shape(getattr(sc, name))
        if len(s) != lead + len(shape) or tuple(s[lead:]) != shape:
            raise InvalidInputError(f"Scenario.{name}: expected shape {('B',) * lead + shape}, got {s}"
                                    + (" (use simulate_batch for batches)" if not batched else ""))
    if is_concrete(sc.plant.drive.sample_period):
        sp = np.asarray(sc.plant.drive.sample_period)
        if not np.allclose(sp, config.dt, rtol=1e-9, atol=0):
            raise ParameterError(f"DriveParams.sample_period {np.unique(sp).tolist()} s differs from "
                                 f"SimConfig.dt = {config.dt} s")


def _check_reference(reference: Any, config: SimConfig, batch: int | None) -> Reference | None:
    """``reference`` as a :class:`Reference` whose tick count is the run's and whose batch axis (if
    any) is the scenarios' (``batch`` None: one scenario, no batch axis allowed); ``None`` stays."""
    if reference is None:
        return None
    ref = Reference.of(reference)
    shape = tuple(jnp.shape(ref.q))
    if any(tuple(jnp.shape(x)) != shape for x in (ref.qd, ref.qdd)):
        raise InvalidInputError(f"Reference: q, qd and qdd must have one shape, got {shape}, "
                                f"{tuple(jnp.shape(ref.qd))} and {tuple(jnp.shape(ref.qdd))}")
    allowed = [(config.steps, 2)] + ([] if batch is None else [(batch, config.steps, 2)])
    if shape not in allowed:
        what = " or ".join(str(a) for a in allowed)
        raise InvalidInputError(f"Reference: expected shape {what} (T = SimConfig.steps = {config.steps} "
                                f"ticks at dt = {config.dt} s), got {shape}"
                                + (" (use simulate_batch for a reference per scenario)"
                                   if batch is None and len(shape) == 3 else ""))
    return ref


def _raise_if_diverged(traj: Trajectory, config: SimConfig) -> None:
    div = np.atleast_1d(np.asarray(traj.diverged))
    if div.any():
        idx = np.flatnonzero(div)
        ticks = np.atleast_1d(np.asarray(traj.diverged_tick))[idx]
        raise SimulationDiverged(
            f"{idx.size} scenario(s) diverged (non-finite, unreachable/singular state or speed > "
            f"{config.max_speed} m/s): scenario index {idx[:8].tolist()} at t = "
            f"{(ticks[:8] * config.dt).round(6).tolist()} s")


def _robots(controller: Controller, sc: Scenario) -> list[RobotParams]:
    """The robots whose gravity the compiled loop computes: the plant's, and the law's model."""
    law = getattr(controller, "law", None)
    return [sc.robot] + ([law.robot] if law is not None else [])


def simulate_batch(controller: Controller, scenarios: Scenario, config: SimConfig = SimConfig(),
                   check: bool = True, reference: Reference | Any | None = None) -> Trajectory:
    """Run a batch of scenarios (a leading axis on every leaf) through the batched closed loop.

    The controller's :class:`~redpar.control.ComponentLaw` runs on the whole batch at once where
    it has one (the built-in factories with their defaults); otherwise the loop runs per
    scenario, ``vmap``-ed over the batch.  ``reference`` (a :class:`Reference`, or an object with
    its ``q``, ``qd``, ``qdd``: (T, 2) shared or (B, T, 2) per scenario, T = ``config.steps``):
    the law follows it instead of the scenarios' fixed targets.  Returns a batched
    :class:`Trajectory`; eager calls with ``check`` raise :class:`SimulationDiverged` naming the
    scenarios that diverged.
    """
    _check_inputs(controller, scenarios, config, batched=True)
    ref = _check_reference(reference, config, int(jnp.shape(scenarios.q0)[0]))
    cfg = _resolve(config, _robots(controller, scenarios))
    traj = jax.jit(lambda s, r: _run_batch(controller, s, cfg, reference=r))(scenarios, ref)
    if check and is_concrete(traj.diverged):
        _raise_if_diverged(traj, config)
    return traj


def simulate(controller: Controller, scenario: Scenario, config: SimConfig = SimConfig(),
             check: bool = True, reference: Reference | Any | None = None) -> Trajectory:
    """Run one closed-loop scenario (see the module docstring for the loop): a batch of one.

    ``reference`` (a :class:`Reference` with (T, 2) leaves, T = ``config.steps``, or an object
    with its ``q``, ``qd``, ``qdd``): the law follows it instead of ``scenario.target``.
    Traceable: inside ``jit``/``grad`` it returns the trajectory with its ``diverged`` flag.
    Called eagerly it compiles the loop for this controller and, with ``check``, raises
    :class:`SimulationDiverged` if the run diverged.
    """
    _check_inputs(controller, scenario, config, batched=False)
    ref = _check_reference(reference, config, None)
    cfg = _resolve(config, _robots(controller, scenario))

    # always through jit: inside it every scenario leaf is traced (also when only some leaves
    # are traced by an outer grad), and the model's eager input checks stay out of the loop
    def one(s: Scenario, r: Reference | None) -> Trajectory:
        batch = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], s)
        traj = _run_batch(controller, batch, cfg, reference=r)
        return jax.tree_util.tree_map(lambda x: x[0], traj)

    traj = jax.jit(one)(scenario, ref)
    if check and is_concrete(traj.diverged):  # not inside grad/jit, nor with traced gains
        _raise_if_diverged(traj, config)
    return traj


ControllerFactory = Callable[[RobotParams, Any], Controller]


@functools.lru_cache(maxsize=32)
def _batch_runner(factory: ControllerFactory, config: SimConfig,
                  gains_batched: bool) -> Callable[..., Trajectory]:
    """The jitted ``run(model, gains, scenarios)`` for a factory and a resolved config."""

    def run(model: RobotParams, gains: Any, sc: Scenario, reference: Reference | None = None) -> Trajectory:
        return _run_batch(factory(model, gains), sc, config, gains_batched,
                          lambda g: factory(model, g).update, gains, reference)

    return jax.jit(run)


def make_batch_simulator(factory: ControllerFactory, config: SimConfig = SimConfig(),
                         check: bool = True, gains_batched: bool = False,
                         gravity: bool | None = None) -> Callable[..., Trajectory]:
    """A compiled batch simulator ``run(model_robot, gains, scenarios, reference=None) -> Trajectory``.

    ``factory`` is e.g. :func:`redpar.control.smc_controller`: the controller is built inside
    the compiled function from the model robot and gains (PyTrees, traced), so one compilation
    serves every gain value and scenario batch of the same shape.  With ``gains_batched`` the
    gains carry the scenarios' leading axis too (one gain set per scenario: sweeps in one call).
    Cached per (factory, config, gains_batched, the resolved compile choices).  With ``check``,
    a diverged scenario raises :class:`SimulationDiverged`.  ``gravity`` (None, True, False)
    fills ``config.compile.gravity`` when given (see :class:`CompileOptions`: ``None`` leaves
    the gravity terms out when every robot's gravity is concretely zero; ``False`` promises
    that, e.g. for the tuning objective, whose robots are traced).  ``reference`` (as in
    :func:`simulate_batch`: (T, 2) shared or (B, T, 2) per scenario): the law follows it; each
    of the three kinds (none, shared, per scenario) is its own compiled program, and without one
    the program is the set-point loop's.

    The loop is the one of :func:`simulate_batch`: a controller with a
    :class:`~redpar.control.ComponentLaw` (:func:`~redpar.control.smc_controller`,
    :func:`~redpar.control.pd_controller` with their default min-norm distribution) computes
    its torque on the whole batch at once; with any other the loop runs per scenario, vmapped.
    """
    if not isinstance(config, SimConfig):
        raise InvalidInputError(f"config must be a SimConfig, got {type(config).__name__}")
    if gravity not in (None, True, False):
        raise InvalidInputError(f"gravity must be None, True or False, got {gravity!r}")
    if gravity is not None:
        config = dataclasses.replace(config, compile=dataclasses.replace(config.compile, gravity=gravity))

    def run(model: RobotParams, gains: Any, scenarios: Scenario,
            reference: Reference | Any | None = None) -> Trajectory:
        if not isinstance(scenarios, Scenario):
            raise InvalidInputError(f"scenarios must be a Scenario, got {type(scenarios).__name__}")
        ref = _check_reference(reference, config, int(jnp.shape(scenarios.q0)[0]))
        cfg = _resolve(config, (model, scenarios.robot))
        runner = _batch_runner(factory, cfg, bool(gains_batched))
        traj = runner(model, gains, scenarios) if ref is None else runner(model, gains, scenarios, ref)
        if check and is_concrete(traj.diverged):
            _raise_if_diverged(traj, config)
        return traj

    return run


# --------------------------------------------------------------------------- metrics


def steady_state_error(traj: Trajectory, target: Array, window_s: float = 0.5, dt: float = 1e-3) -> Array:
    """Mean distance ‖q − q_d‖ [m] over the last ``window_s`` seconds of the true trajectory.

    Works on single (→ ()) and batched (→ (B,)) trajectories; ``target`` (2,) or (B, 2).
    """
    n = max(1, int(round(window_s / dt)))
    q = traj.q[..., -n:, :]
    tgt = jnp.asarray(target)[..., None, :]
    tgt = tgt.reshape((1,) * (q.ndim - tgt.ndim) + tgt.shape)  # explicit (no rank promotion)
    return jnp.mean(jnp.sqrt(jnp.sum((q - tgt) ** 2, axis=-1)), axis=-1)


def total_variation(tau: Array, dt: float = 1e-3, window_s: float | None = None) -> Array:
    """Total variation of the torque per second [N·m/s]: Σ_k Σ_i |τ_i,k+1 − τ_i,k| / duration,
    over the whole record or its last ``window_s`` seconds.  ``tau`` (..., T, 3) → (...)."""
    if window_s is not None:
        tau = tau[..., -max(2, int(round(window_s / dt))):, :]
    steps = tau.shape[-2] - 1
    if steps < 1:
        raise InvalidInputError("total_variation: need at least two samples")
    return jnp.sum(jnp.abs(jnp.diff(tau, axis=-2)), axis=(-2, -1)) / (steps * dt)


def rms_torque(tau: Array) -> Array:
    """Root-mean-square torque over time and the three joints [N·m]: (..., T, 3) → (...)."""
    return jnp.sqrt(jnp.mean(tau**2, axis=(-2, -1)))
