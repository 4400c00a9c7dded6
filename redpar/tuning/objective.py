"""The tuning objective: a seeded scenario batch and a loss over closed-loop runs.

Scenario batch (:func:`make_scenarios`, fixed by a seed)
--------------------------------------------------------
Each scenario draws, independently:

- a target uniformly in a disc of radius ``target_radius`` (default 0.06 m) around the base
  centroid, kept only if it lies in the certified singularity-free region
  (:func:`redpar.verify.singularity.certify_region`, ε = 0.1 on |sin α_i| and σ_min(U)); the
  start pose q0 = target + r·(cos φ, sin φ) with r uniform in ``start_offset`` (5–20 mm) and φ
  uniform, also inside the region; q̇0 = 0;
- the plant: Coulomb and viscous friction scaled by a factor uniform in ``friction_scale``
  (0–3× the nominal plant's, by default :class:`~redpar.params.FrictionParams`), rotor inertia J_m
  scaled uniformly in ``rotor_inertia_scale`` (0.7–1.3× the nominal, by default 1e-6 kg·m²),
  encoder resolution drawn from ``encoder_cpr`` (250, 500, 1000 counts per motor turn);
- the encoder grid's phase (``encoder_phase``): each joint's home offset uniform in one count
  [0, Δ), as after homing a real rig, where the counter is zeroed wherever the arm happens to
  be — so a batch averages over where the targets fall between counts instead of every run
  sharing one grid (drawn from a second stream of the seed, which leaves the other draws as
  they were); and the seed of the scenario's encoder-noise realisation (``noise_seed``, used by
  the smooth quantiser model ``SimConfig(quantizer="uniform")``);
- the true robot: an end-effector mass uniform in ``end_effector_mass`` (0–0.3 kg, added to the nominal
  robot's own, e.g. an identified payload) and every
  link mass (with its inertia) scaled by an independent factor in 1 ± ``link_mass_rel`` (±20 %).

The controller does not know these draws: it uses the *model* robot (the nominal robot, by default
the paper's Table I, plus the nominal reflected rotor inertia N²J_m, :func:`controller_model`).
``n_train`` and ``n_heldout`` scenarios come from one generator, training first, so the split is
fixed.

On a task (``make_scenarios(..., task=)``, ``redpar tune --task``) the target and start come from the task
instead: each training scenario is a window of the task's sampled reference (:func:`window_starts`: one
ending at each stop, the rest spread so that together they cover every tick, :func:`check_coverage`),
starting from the reference's state at the window's start (within ``window_offset``) and following it as its
per-scenario :class:`redpar.sim.Reference` (:class:`TaskBatch`); each held-out scenario runs the whole task
from its start at rest.  The plant and robot draws are the same.  The loss (:func:`loss_components`) then
measures the tracking error against the reference and the steady-state error over the last part of each stop.

Per-scenario loss (weights :class:`LossWeights`; e = q − q_d, T the horizon, dt = 1 ms)
--------------------------------------------------------------------------------------
    L = w_track · Σ_k ‖e_k‖ dt                      integrated tracking error [m·s]
      + w_sse   · mean over the last window of ‖e_k‖  steady-state error [m]
      + w_effort· mean_k ‖τ_cmd,k‖² / 3                 control effort [N²·m²]
      + w_tv    · Σ_k ‖τ_cmd,k+1 − τ_cmd,k‖₁ / T            chattering: total variation of τ [N·m/s]
      + w_tv_end· the same over the steady-state window     chattering at rest (a limit cycle) [N·m/s]
      + w_band  · ‖e_band‖                             the stick–slip friction band [m] (below)
      + w_torque· mean_k Σ_i max(|τ_cmd,i| − ρ τ_lim,i, 0)²   torque-limit violation [N²·m²]
      + w_beta  · Σ_p max(1/s*(p) − (1 − margin), 0)²    β beyond the chattering limit (below)
      + w_spread· Σ_f,a Σ_j (c_f,a,j − c̄_f,a)²        a schedule's spread about its mean (below)
      + w_lam   · Σ_p Σ_axes max(Λ_a(p)/Λ_max(f_c) − (1 − margin), 0)²   Λ beyond the envelope's bound
‖·‖ is evaluated as √(‖e‖² + (1 nm)²) so that its gradient is finite at e = 0 (it matches
:func:`redpar.sim.steady_state_error` to 1e-9 m).  ρ = ``torque_margin`` (0.8) starts the torque
penalty below the limit, so that unseen scenarios keep a reserve.

The friction band (why the smooth training plant needs it).  The smooth friction τ_c tanh(ω/ω₀)
has no static friction, so in training the end point creeps to the target and the simulated
steady-state error says little about the stick–slip plant.  There, at rest (q̇ = 0, so Ĉ = 0
and q̈_r = 0) the law (26) gives the task force F = −K tanh(βΛe), and the joints' static
friction holds the end point wherever |F_a| ≤ h_a = Σ_i τ_c,i |J_ia| (the friction zonotope's
extent along axis a, :func:`friction_capacity`).  The end point can therefore stop anywhere in
the band |e_a| ≤ e_band,a = atanh(min(h_a/K_a, 1 − 1e-3)) / (β_a Λ_a) — docs/model.md §8's
"error ≈ friction/(KβΛ)", exactly for the law at rest.  The term penalises the band's size
‖e_band‖, differentiable in the gains; h is computed once per scenario at its target.

The chattering limit (the envelope's exact β limit, :func:`redpar.envelope.beta_limit`)
--------------------------------------------------------------------------------------
The loop linearised in its boundary layer depends on K and β only through K_aβ_a, so the limit
at a point p is a factor s*(p) on the slopes: the gains are inside it iff s*(p) ≥ 1, and
1/s*(p) = β_a/β_max,a(p).  The penalty keeps 1/s*(p) ≤ 1 − margin (margin
:data:`redpar.envelope.BETA_MARGIN`, the one export refuses beyond) at every penalty point p —
the nodes of the envelope's grid of the default export region (:func:`redpar.envelope.beta_points`)
and the drawn targets — with the gains there (one gain set for constant gains, the schedule's
value at p for scheduled ones) and sums the squared excess.  s* is computed exactly, with the
envelope's assumptions (no delay, the filtered velocity at the tuned f_c, the controller's model
as the plant), in NumPy, with the gradient the envelope's central difference of s* in log Λ,
log K_aβ_a and log f_c (:func:`redpar.envelope.scale_with_jacobian`), evaluated only at the points
where the penalty is active.  Two ways to evaluate the one definition: :func:`chattering_scale`
inside a trace (``jax.pure_callback`` with a ``jax.custom_vjp``; the held-out evaluation, tests),
and :func:`beta_term` on the host — what the tuner's objective uses: the compiled objective leaves
the term out (``gain_terms(..., host_beta=True)``) and :func:`redpar.tuning.tuner.make_objective`
adds its value and, through the jitted pullback of the gains at the points, its gradient.  A
compiled program with a host callback is never stored in JAX's persistent compilation cache; this
way every program of a tuning run is.  The term is the same for every scenario, so adding it after
the batch aggregate (mean, CVaR, max) changes nothing.  The plant side of the linearisation at the
points is computed once per problem (:func:`redpar.envelope.loop_at_points`).

The Λ term keeps the sliding surface inside the envelope's bound (:func:`lambda_limit`,
:func:`redpar.envelope.lambda_max`): Λ ≤ min(½·2π·f_c, 0.1/T) — the surface is built from the
filtered velocity, so Λ must stay well below the filter's bandwidth, which the tuner also tunes.
The tuner ends with :func:`redpar.envelope.project`, which makes every gain bound hard
(:func:`redpar.tuning.tuner.tune`).

The spread term (:func:`schedule_spread`) is a prior for scheduled gains: the squared deviation
of each gain's log-multipliers c_f,a,j from their mean over the control points, zero for a
constant field (and so for the constant spaces), which shrinks a schedule towards constant gains
where the training targets do not call for variation.

Aggregation over the batch (:func:`aggregate`): ``"mean"``; ``"cvar"`` — the conditional value
at risk, the mean of the worst ⌈(1 − α)B⌉ scenario losses (α = ``cvar_alpha``, default 0.75),
a robust variant; ``"max"`` — the worst case.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from .. import envelope as env
from .. import sim
from .._types import Array
from ..errors import InvalidInputError
from ..params import DriveParams, PlantParams, RobotParams, SMCGains
from ..schedule_format import FIELDS

__all__ = [
    "AGGREGATES",
    "PARAM_SPACES",
    "SPACE_ALIASES",
    "LossWeights",
    "ParamSpace",
    "ScenarioSet",
    "ScenarioSpec",
    "aggregate",
    "batched_gains",
    "beta_penalty",
    "beta_term",
    "BetaTerm",
    "certified_region",
    "chattering_scale",
    "penalty_loop",
    "target_disc_grid",
    "TaskBatch",
    "check_coverage",
    "padded_reference",
    "task_batch",
    "task_stops",
    "tracking_errors",
    "window_starts",
    "controller_model",
    "embedding",
    "field_gains",
    "field_log_gains",
    "GAIN_BOUNDS",
    "SCHEDULE_LOG_BOUND",
    "theta_bounds",
    "friction_band",
    "friction_capacity",
    "gain_terms",
    "loss_components",
    "make_scenarios",
    "pack",
    "param_space",
    "lambda_limit",
    "lambda_penalty",
    "schedule_spread",
    "scheduled_space",
    "unpack",
    "weighted_loss",
    "with_cutoff",
]

#: Batch aggregations of the per-scenario losses.
AGGREGATES: tuple[str, ...] = ("mean", "cvar", "max")


# --------------------------------------------------------------------------- weights


@dataclasses.dataclass(frozen=True)
class LossWeights:
    """Weights of the per-scenario loss (module docstring); hashable, static under jit.

    Defaults make each term O(1) for the paper's gains on a 1 cm step: ∫‖e‖dt ≈ 2e-3 m·s
    (× 1000), a steady-state error or friction band of 0.1 mm (× 1e4), mean τ² ≈ 0.15 N²m²
    (× 1), the paper's chattering during the transient, ~700 N·m/s (× 1e-3), and a limit cycle
    at rest of ~150–500 N·m/s (× 3e-3 more, ``tv_end``); the penalties are stiff (torque: 1000
    per N²m² of excess over 0.8 × the limit, β: 10 per unit² of relative excess; the β margin is
    :data:`redpar.envelope.BETA_MARGIN`, the envelope's).  Chosen among
    (tv, tv_end, band) ∈ {(1e-3, 0, 1e4), (1e-2, 0, 1e4), (1e-2, 0, 3e4), (1e-2, 1e-2, 3e4),
    (3e-3, 1e-2, 3e4), (1e-3, 1e-2, 3e4), (1e-3, 3e-3, 1e4)} as the one whose tuned gains met
    the acceptance criteria (``redpar.tuning.report.acceptance``) on held-out scenarios for
    seeds 0 and 1: heavier chattering weights push K down, which widens the stick–slip band.
    ``spread`` (scheduled gains only) was chosen among {0, 0.1, 1} by the held-out comparison
    with constant gains (``python -m benchmarks schedule``): without it a schedule fits the
    training scenarios' random plants at their targets and does worse than constant gains on
    unseen ones.
    """

    track: float = 1.0e3  #: per m·s of integrated tracking error
    sse: float = 1.0e4  #: per m of steady-state error
    effort: float = 1.0  #: per N²·m² of mean squared torque
    band: float = 1.0e4  #: per m of stick–slip friction band
    tv: float = 1.0e-3  #: per N·m/s of torque total variation (whole run)
    tv_end: float = 3.0e-3  #: per N·m/s of torque total variation in the steady-state window
    torque: float = 1.0e3  #: per N²·m² of mean squared excess over torque_margin × the limit
    torque_margin: float = 0.8  #: fraction ρ of the torque limit where the penalty starts
    beta: float = 10.0  #: per unit² of relative excess of β over (1 − BETA_MARGIN) of the chattering limit
    sse_window_s: float = 0.3  #: the steady-state window at the end of the run [s]
    cvar_alpha: float = 0.75  #: CVaR level α of the robust aggregation
    spread: float = 1.0  #: per unit² of a schedule's spread Σ (c − c̄)² (0 for constant gains)
    lam_limit: float = 10.0  #: per unit² of relative excess of Λ over the envelope's bound (lambda_limit)
    lam_margin: float = 0.05  #: keep Λ below (1 − margin) of that bound

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise InvalidInputError(f"LossWeights.{f.name} must be a finite number >= 0, got {v!r}")
        if not 0 < self.torque_margin <= 1:
            raise InvalidInputError(f"LossWeights.torque_margin must be in (0, 1], got {self.torque_margin}")
        if not 0 <= self.lam_margin < 1:
            raise InvalidInputError(f"LossWeights.lam_margin must be in [0, 1), got {self.lam_margin}")
        if not 0 <= self.cvar_alpha < 1:
            raise InvalidInputError(f"LossWeights.cvar_alpha must be in [0, 1), got {self.cvar_alpha}")
        if self.sse_window_s <= 0:
            raise InvalidInputError(f"LossWeights.sse_window_s must be > 0, got {self.sse_window_s}")


# --------------------------------------------------------------------------- parameters


class ParamSpace(NamedTuple):
    """Which controller parameters are tuned; θ holds their natural logarithms.

    ``names``: labels of θ's entries.  ``shared``: one Λ, K, β for both axes (3 parameters)
    instead of per-axis values (6).  ``cutoff``: also tune the velocity estimator's bandwidth
    f_c [Hz] (the Scenario leaf ``velocity_cutoff_hz``).  The controller has no null-space
    preload (:func:`redpar.control.smc_controller` uses the minimum-norm distribution), so there
    is none to tune.  ``schedule_shape`` (n_x, n_y): the scheduled space — θ is the
    log-multipliers c (3, 2, n_x, n_y) of a :class:`~redpar.tuning.schedule.GainSchedule`
    around the reference gains, then log f_c; ``None`` for constant gains.
    """

    name: str
    names: tuple[str, ...]
    shared: bool
    cutoff: bool
    schedule_shape: tuple[int, int] | None = None

    @property
    def size(self) -> int:
        return len(self.names)

    @property
    def scheduled(self) -> bool:
        """True for the scheduled space (gains that vary with the target)."""
        return self.schedule_shape is not None

    @property
    def n_basis(self) -> int:
        """Basis functions per gain and axis of the log-gain field: n_x·n_y, or 1 (constant)."""
        return 1 if self.schedule_shape is None else int(np.prod(self.schedule_shape))


def scheduled_space(shape: tuple[int, int] = (4, 4)) -> ParamSpace:
    """The scheduled space on (n_x, n_y) ≥ 4 control points per axis: 6·n_x·n_y + 1 parameters."""
    nx, ny = (int(v) for v in shape)
    if min(nx, ny) < 4:
        raise InvalidInputError(f"a cubic B-spline schedule needs >= 4 control points per axis, got {shape}")
    names = tuple(f"c_{f}_{a}_{i}_{j}" for f in FIELDS for a in "xy" for i in range(nx) for j in range(ny))
    return ParamSpace("scheduled", (*names, "log_cutoff_hz"), False, True, (nx, ny))


PARAM_SPACES: dict[str, ParamSpace] = {
    "shared": ParamSpace("shared", ("log_lam", "log_k", "log_beta"), True, False),
    "axes": ParamSpace(
        "axes", ("log_lam_x", "log_lam_y", "log_k_x", "log_k_y", "log_beta_x", "log_beta_y"), False, False
    ),
    "full": ParamSpace(
        "full",
        ("log_lam_x", "log_lam_y", "log_k_x", "log_k_y", "log_beta_x", "log_beta_y", "log_cutoff_hz"),
        False,
        True,
    ),
    "scheduled": scheduled_space(),
}

#: The ``--space`` aliases of ``redpar tune``: "constant" is "full".
SPACE_ALIASES: dict[str, str] = {"constant": "full"}


def param_space(name: str) -> ParamSpace:
    """The named parameter space: "shared" (3), "axes" (6), "full" (7, with f_c; alias
    "constant") or "scheduled" (97: a 4 × 4 schedule of Λ, K, β per axis, with f_c)."""
    name = SPACE_ALIASES.get(name, name)
    if name not in PARAM_SPACES:
        raise InvalidInputError(f"unknown parameter space {name!r}; choose one of "
                                f"{sorted([*PARAM_SPACES, *SPACE_ALIASES])}")
    return PARAM_SPACES[name]


def pack(space: ParamSpace, gains: SMCGains, cutoff_hz: float = sim.DEFAULT_VELOCITY_CUTOFF_HZ) -> Array:
    """θ (space.size,) = log of the gains (and f_c) — the optimiser's coordinates.  For the
    scheduled space: the constant schedule around the reference (c = 0) and log f_c."""
    if space.scheduled:
        return jnp.concatenate([jnp.zeros(space.size - 1), jnp.log(jnp.asarray([float(cutoff_hz)]))])
    lam, k, beta = (np.asarray(getattr(gains, n), dtype=np.float64) for n in ("lam", "k", "beta"))
    if space.shared:
        vals = [lam.mean(), k.mean(), beta.mean()]
    else:
        vals = [*lam, *k, *beta]
    if space.cutoff:
        vals.append(float(cutoff_hz))
    return jnp.log(jnp.asarray(vals, dtype=jnp.float64))


def unpack(
    space: ParamSpace, theta: Array, cutoff_hz: float = sim.DEFAULT_VELOCITY_CUTOFF_HZ
) -> tuple[SMCGains, Array]:
    """(gains, f_c [Hz]) from θ; traceable.  f_c is ``cutoff_hz`` when the space does not tune it.
    Constant spaces only: a scheduled θ is a field (:func:`field_gains`)."""
    if space.scheduled:
        raise InvalidInputError("unpack: the scheduled space's θ is a gain field; use field_gains or "
                                "redpar.tuning.tuner.schedule_of")
    x = jnp.exp(theta)
    if space.shared:
        lam, k, beta = (jnp.full((2,), x[i]) for i in range(3))
    else:
        lam, k, beta = x[0:2], x[2:4], x[4:6]
    fc = x[6] if space.cutoff else jnp.asarray(cutoff_hz, jnp.float64)
    return SMCGains(lam=lam, k=k, beta=beta), fc


#: The physical box of the constant gains and f_c the tuners search in (min, max), natural units:
#: Λ [1/s] up to Λ·T = 0.4 (the sampled loop's surrogate limit 1 − 1.5ΛT keeps 40 % of itself),
#: K [N], β [s/m], f_c [Hz] up to the Nyquist frequency of the 1 kHz loop.  Wide enough that no
#: tuned value has come near a bound; narrow enough that a line search never tries a gain
#: thousands of times the reference, where the loop is violently unstable and the gradient
#: through 1000 ticks of it overflows.
GAIN_BOUNDS: dict[str, tuple[float, float]] = {
    "lam": (0.5, 400.0), "k": (0.1, 50.0), "beta": (0.5, 2000.0), "cutoff_hz": (2.0, 500.0)}
#: The box of a schedule's log-multipliers c: the gains stay within e^±3 (≈ 20×) of its base.
SCHEDULE_LOG_BOUND: float = 3.0


def theta_bounds(space: ParamSpace) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (space.size,): the box of θ the tuners search (:data:`GAIN_BOUNDS` in log units;
    ±:data:`SCHEDULE_LOG_BOUND` for a schedule's coefficients)."""
    if space.scheduled:
        lo = np.full(space.size, -SCHEDULE_LOG_BOUND)
        hi = np.full(space.size, SCHEDULE_LOG_BOUND)
        lo[-1], hi[-1] = (math.log(v) for v in GAIN_BOUNDS["cutoff_hz"])
        return lo, hi
    names = ["lam", "k", "beta"] if space.shared else ["lam", "lam", "k", "k", "beta", "beta"]
    if space.cutoff:
        names.append("cutoff_hz")
    lo = np.log([GAIN_BOUNDS[n][0] for n in names])
    hi = np.log([GAIN_BOUNDS[n][1] for n in names])
    return lo, hi


def embedding(
    space: ParamSpace, cutoff_hz: float = sim.DEFAULT_VELOCITY_CUTOFF_HZ
) -> tuple[np.ndarray, np.ndarray]:
    """(A (m, n), b (m,)) with θ_field = A θ + b: ``space``'s coordinates in the field coordinates
    of the objective (:func:`field_gains`): m = 6·n_basis + 1.

    For the constant spaces m = 7, the full space (n_basis = 1): ``unpack(space, θ) ==
    unpack(full, A θ + b)``; the gradient maps back as Aᵀ∇_full.  The objective is compiled
    once per n_basis and serves every space through this; the scheduled space is its own field
    (A = I, b = 0).
    """
    if space.scheduled:
        return np.eye(space.size), np.zeros(space.size)
    full = PARAM_SPACES["full"]
    a = np.zeros((full.size, space.size))
    b = np.zeros(full.size)
    if space.shared:
        for i in range(3):
            a[2 * i : 2 * i + 2, i] = 1.0
    else:
        a[:6, :6] = np.eye(6)
    if space.cutoff:
        a[6, space.size - 1] = 1.0
    else:
        b[6] = math.log(cutoff_hz)
    return a, b


def field_gains(log_offset: Array, basis: Array, theta_field: Array) -> tuple[SMCGains, Array]:
    """The gains of a log-gain field at n points, and f_c [Hz]; traceable, smooth in θ.

    log g_f,a(p) = log_offset[f, a] + Σ_j basis[p, j] c[f, a, j], f ∈ (Λ, K, β), a ∈ (x, y),
    with θ_field = (c (3, 2, n_b) raveled, log f_c).  Constant gains: ``basis`` ≡ 1 (n_b = 1),
    offset 0; a schedule: ``basis`` the tensor B-splines at the points
    (:func:`redpar.tuning.schedule.tensor_basis`), offset the log of its base gains.

    Args: log_offset (3, 2); basis (n, n_b); theta_field (6·n_b + 1,).
    Returns: (:class:`~redpar.params.SMCGains` with (n, 2) leaves, f_c ()).
    """
    g = jnp.exp(field_log_gains(log_offset, basis, theta_field))
    return batched_gains(g[:, 0], g[:, 1], g[:, 2]), jnp.exp(theta_field[-1])


def batched_gains(lam: Any, k: Any, beta: Any) -> SMCGains:
    """:class:`~redpar.params.SMCGains` whose leaves carry a leading axis, (n, 2) each: the gains
    of n points or scenarios (``SMCGains`` itself validates one gain set, so the first is
    validated and the batch put in its place)."""
    values = {"lam": lam, "k": k, "beta": beta}
    one = SMCGains(lam=lam[0], k=k[0], beta=beta[0])
    return jax.tree_util.tree_map_with_path(lambda path, _: values[path[0].name], one)


def lambda_limit(cutoff_hz: Array, sample_period: float = 1e-3) -> Array:
    """Λ_max [1/s] = min(LAM_CUTOFF_FRACTION·2π·f_c, LAM_T_MAX/T): the envelope's bound on Λ
    (:func:`redpar.envelope.lambda_max`, traceable) for the velocity filter's bandwidth f_c [Hz] (any
    shape)."""
    fc = jnp.asarray(cutoff_hz, jnp.float64)
    return jnp.minimum(env.LAM_CUTOFF_FRACTION * 2.0 * math.pi * fc, env.LAM_T_MAX / sample_period)


def lambda_penalty(lam: Array, cutoff_hz: Array, margin: float, sample_period: float = 1e-3) -> Array:
    """Σ_axes max(Λ_a/Λ_max(f_c) − (1 − margin), 0)² for Λ (..., 2) and a scalar f_c (→ (...))."""
    ratio = jnp.asarray(lam) / lambda_limit(cutoff_hz, sample_period)
    return jnp.sum(jnp.maximum(ratio - (1.0 - margin), 0.0) ** 2, axis=-1)


def schedule_spread(theta_field: Array, n_basis: int) -> Array:
    """Σ_f,a Σ_j (c_f,a,j − c̄_f,a)² of θ_field's coefficients (c̄ the mean over the n_b basis
    functions): 0 for constant gains (n_b = 1)."""
    c = theta_field[:-1].reshape(3, 2, n_basis)
    return jnp.sum((c - jnp.mean(c, axis=-1, keepdims=True)) ** 2)


def field_log_gains(log_offset: Array, basis: Array, theta_field: Array) -> Array:
    """log g (n, 3, 2) of :func:`field_gains` (Λ, K, β rows; x, y columns)."""
    nb = basis.shape[-1]
    c = theta_field[:-1].reshape(3, 2, nb)
    return log_offset[None] + jnp.einsum("pj,faj->pfa", basis, c)


# --------------------------------------------------------------------------- scenarios


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    """How the scenario batch is drawn (module docstring); all ranges are closed intervals."""

    n_train: int = 16
    n_heldout: int = 32
    seed: int = 0
    target_radius: float = 0.06  #: m, around the base centroid
    start_offset: tuple[float, float] = (0.005, 0.02)  #: m, ‖q0 − q_d‖
    friction_scale: tuple[float, float] = (0.0, 3.0)
    rotor_inertia_scale: tuple[float, float] = (0.7, 1.3)
    encoder_cpr: tuple[float, ...] = (250.0, 500.0, 1000.0)
    end_effector_mass: tuple[float, float] = (0.0, 0.3)  #: kg
    link_mass_rel: float = 0.2  #: ± relative change of each link's mass and inertia
    encoder_phase: bool = True  #: random home offsets, uniform in one count per joint
    #: m, a task window's start: ‖q0 − q_d(t_0)‖ (the robot is tracking already, within this)
    window_offset: tuple[float, float] = (0.0, 0.001)
    #: s, the first part of a task window that starts in motion left out of the loss (the estimator starts
    #: at v̂ = 0 while the plant moves at q̇_d: its transient is the simulation's, not the task's)
    burn_in_s: float = 0.05

    def __post_init__(self) -> None:
        if not (isinstance(self.n_train, int) and self.n_train >= 1):
            raise InvalidInputError(f"ScenarioSpec.n_train must be an integer >= 1, got {self.n_train!r}")
        if not (isinstance(self.n_heldout, int) and self.n_heldout >= 1):
            raise InvalidInputError(f"ScenarioSpec.n_heldout must be an integer >= 1, got {self.n_heldout!r}")
        for name in ("start_offset", "friction_scale", "rotor_inertia_scale", "end_effector_mass",
                     "window_offset"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
                raise InvalidInputError(f"ScenarioSpec.{name} must be 0 <= lo <= hi, got {(lo, hi)}")
        if not (0 < self.target_radius < 0.2):
            raise InvalidInputError(
                f"ScenarioSpec.target_radius must be in (0, 0.2) m, got {self.target_radius}"
            )
        if not (0 <= self.link_mass_rel < 1):
            raise InvalidInputError(f"ScenarioSpec.link_mass_rel must be in [0, 1), got {self.link_mass_rel}")
        if not (isinstance(self.burn_in_s, int | float) and 0 <= self.burn_in_s < 1):
            raise InvalidInputError(f"ScenarioSpec.burn_in_s must be in [0, 1) s, got {self.burn_in_s!r}")
        if not isinstance(self.encoder_phase, bool):
            raise InvalidInputError(
                f"ScenarioSpec.encoder_phase must be True or False, got {self.encoder_phase!r}")
        if not self.encoder_cpr or any(c <= 0 for c in self.encoder_cpr):
            raise InvalidInputError(
                f"ScenarioSpec.encoder_cpr must be positive counts, got {self.encoder_cpr}"
            )


class TaskBatch(NamedTuple):
    """A batch's references and the ticks of its loss terms, on a task (:func:`make_scenarios`).

    ``q`` (B, T, 2) [m], ``qd`` [m/s], ``qdd`` [m/s²]: each scenario's reference (the leaves of a
    :class:`redpar.sim.Reference`, :meth:`reference`); ``track_weight`` (B, T): 1 on the ticks of the tracking
    term, 0 on a window's burn-in; ``stop_weight`` (B, T): 1/(n_i · m) on the n_i ticks of the last part of
    each of the m stops that lie in the scenario's loss (each row sums to 1, or to 0 without a stop);
    ``start_index`` (B,): where each window starts in the task's reference (tick)."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    track_weight: np.ndarray
    stop_weight: np.ndarray
    start_index: np.ndarray

    def reference(self) -> sim.Reference:
        """The per-scenario :class:`redpar.sim.Reference` ((B, T, 2) leaves)."""
        return sim.Reference(q=jnp.asarray(self.q), qd=jnp.asarray(self.qd), qdd=jnp.asarray(self.qdd))


class ScenarioSet(NamedTuple):
    """The drawn batch: ``train`` and ``heldout`` (batched :class:`~redpar.sim.Scenario`),
    ``draws``, a dict of the per-scenario random factors (NumPy, for reports), and the nominal
    ``centre`` (2,) m of the target disc (of a task: the centre of its reference's bounding box).

    On a task (:func:`make_scenarios` with ``task``): ``task`` (:class:`redpar.task.Task`), its sampled
    ``reference`` (:class:`redpar.task.Reference`), and the :class:`TaskBatch` of the training windows
    (``train_task``) and of the held-out runs along the whole task (``heldout_task``); all ``None`` on the
    default disc of set points."""

    train: sim.Scenario
    heldout: sim.Scenario
    draws: dict[str, np.ndarray]
    spec: ScenarioSpec
    centre: np.ndarray
    task: Any = None
    reference: Any = None
    train_task: TaskBatch | None = None
    heldout_task: TaskBatch | None = None


# --------------------------------------------------------------------------- a task's windows


def task_stops(reference: Any, sse_steps: int, length: int | None = None) -> list[tuple[int, int]]:
    """[(a, b)]: the ticks a ≤ k < b of the last part of each stop of a task's ``reference``
    (:class:`redpar.task.Reference`): its last ``sse_steps`` ticks, or the whole dwell when it is shorter —
    where the steady-state error is measured.  ``length`` (≥ the reference's rows): the reference held at
    rest at its last row to that length (:func:`padded_reference`); a final dwell then lasts to the end."""
    n = len(reference.t)
    total = n if length is None else max(int(length), n)
    out = []
    for seg in reference.stops:
        b = total if seg.stop_index == n else seg.stop_index
        out.append((max(seg.start_index, b - int(sse_steps)), b))
    return out


def padded_reference(reference: Any, length: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, q̇, q̈) (max(N, length), 2) of a task's ``reference``: held at rest at its last row (it ends at
    rest, :func:`redpar.task.sample`) when it is shorter than ``length`` ticks."""
    q, qd, qdd = (np.asarray(a, dtype=np.float64) for a in (reference.q, reference.qd, reference.qdd))
    extra = int(length) - len(q)
    if extra <= 0:
        return q, qd, qdd
    return (np.concatenate([q, np.repeat(q[-1:], extra, axis=0)]),
            np.concatenate([qd, np.zeros((extra, 2))]), np.concatenate([qdd, np.zeros((extra, 2))]))


def window_starts(total: int, steps: int, stops: list[tuple[int, int]], n: int, burn_in: int,
                  rng: np.random.Generator) -> np.ndarray:
    """(n,) int: where the n training windows of ``steps`` ticks start in a task of ``total`` ticks.

    First one window per stop (of ``stops``, :func:`task_stops`) that ends where the stop's last part ends
    (so that the move into it, or the path before it, is in the window too); then the others spaced evenly
    from the task's start (tick 0, at rest) to its end (``total − steps``), each interior one shifted at
    random by at most ±½·min(spacing, steps − spacing), so that two neighbours are never more than ``steps``
    apart: the windows cover every tick whenever spacing ≤ ``steps``.  :func:`check_coverage` checks it."""
    last = total - steps
    starts = [min(max(b - steps, 0), last) for _, b in stops][:n]
    m = n - len(starts)
    if m == 1:
        starts.append(0)
    elif m > 1:
        spacing = last / (m - 1)
        jitter = 0.5 * max(min(spacing, steps - spacing), 0.0)
        for i in range(m):
            x = i * spacing
            if 0 < i < m - 1:
                x += jitter * rng.uniform(-1.0, 1.0)
            starts.append(int(round(min(max(x, 0.0), last))))
    return np.asarray(starts, dtype=np.int64)


def check_coverage(total: int, steps: int, stops: list[tuple[int, int]], starts: np.ndarray, burn_in: int,
                   source: str) -> None:
    """Refuse (:class:`~redpar.errors.InvalidInputError`) training windows that leave a tick of the task
    uncovered, or a stop's last part outside every window's loss (after its burn-in)."""
    covered = np.zeros(total, dtype=bool)
    for s in starts:
        covered[s:s + steps] = True
    need = int(math.ceil(max(total - steps, 0) / steps)) + 1 + len(stops)
    how = (f"{len(starts)} windows of {steps} ticks do not cover the task's {total} ticks ({source}): give "
           f"at least {need} training scenarios or a longer training horizon")
    if not np.all(covered):
        raise InvalidInputError(f"{how} (tick {int(np.argmin(covered))} is in no window)")
    for a, b in stops:
        if not any(a >= s + (burn_in if s > 0 else 0) and b <= s + steps for s in starts):
            raise InvalidInputError(f"{how} (the stop ending at tick {b} is in no window's loss; a window "
                                    f"must hold its last part, {b - a} ticks, after a burn-in of {burn_in})")


def task_batch(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, stops: list[tuple[int, int]],
               starts: np.ndarray, steps: int, burn_in: int) -> TaskBatch:
    """The :class:`TaskBatch` of windows of ``steps`` ticks at ``starts`` of the (padded) reference q, q̇, q̈
    (N, 2): each window's reference rows, its tracking ticks (after ``burn_in`` ticks when it starts in
    motion, i.e. past tick 0) and the weights of the stops whose last part (``stops``) lies in them."""
    b = len(starts)
    idx = starts[:, None] + np.arange(steps)[None, :]
    track = np.ones((b, steps))
    stop = np.zeros((b, steps))
    for i, s in enumerate(starts):
        lead = burn_in if s > 0 else 0
        track[i, :lead] = 0.0
        inside = [(a - s, e - s) for a, e in stops if a >= s + lead and e <= s + steps]
        for a, e in inside:
            stop[i, a:e] += 1.0 / ((e - a) * len(inside))
    return TaskBatch(q[idx], qd[idx], qdd[idx], track, stop, np.asarray(starts, dtype=np.int64))


def _task_poses(task: Any, spec: ScenarioSpec, window_s: float, dt: float, sse_window_s: float,
                rng: np.random.Generator
                ) -> tuple[Any, list[tuple[np.ndarray, np.ndarray, np.ndarray]], TaskBatch, TaskBatch]:
    """A task's reference, the (target, q0, q̇0) of each scenario (training windows first, then the
    held-out runs along the whole task) and the two :class:`TaskBatch`."""
    from .. import task as task_mod

    reference = task_mod.sample(task, dt)
    steps = max(1, int(round(window_s / dt)))
    sse_steps = max(1, int(round(sse_window_s / dt)))
    burn = int(round(spec.burn_in_s / dt))
    q, qd, qdd = padded_reference(reference, steps)
    total = len(q)
    stops = task_stops(reference, sse_steps, total)
    starts = window_starts(total, steps, stops, spec.n_train, burn, rng)
    check_coverage(total, steps, stops, starts, burn, task.source)
    train = task_batch(q, qd, qdd, stops, starts, steps, burn)
    n = len(reference.t)
    held = task_batch(q[:n], qd[:n], qdd[:n], task_stops(reference, sse_steps), np.zeros(spec.n_heldout, int),
                      n, 0)
    poses = []
    for s in starts:
        off = rng.uniform(*spec.window_offset)
        phi = rng.uniform(0, 2 * math.pi)
        poses.append((q[s + steps - 1], q[s] + off * np.array([math.cos(phi), math.sin(phi)]), qd[s]))
    poses += [(q[n - 1], q[0], np.zeros(2))] * spec.n_heldout
    return reference, poses, train, held


def make_scenarios(
    spec: ScenarioSpec = ScenarioSpec(),
    robot: RobotParams | None = None,
    region: Any = None,
    plant: PlantParams | None = None,
    task: Any = None,
    window_s: float = 1.0,
    dt: float = 1e-3,
    sse_window_s: float = 0.3,
) -> ScenarioSet:
    """Draw the training and held-out scenarios (deterministic for ``spec.seed``).

    Args:
        robot: the nominal robot (default the paper's); the true robots perturb it.
        region: a :class:`~redpar.verify.singularity.CertifiedRegion` for targets and starts
            (default: certified for ``robot`` with ε = 0.1, computed once and cached).
        plant: the nominal drives and friction (default :meth:`PlantParams.default`); each
            scenario scales its friction, rotor inertia and encoder resolution.
        task: a :class:`redpar.task.Task` (``None``: the default disc of set points,
            :func:`redpar.task.default_task`).  Its reference is sampled at ``dt`` [s]; each training
            scenario is a window of ``window_s`` [s] of it (:func:`window_starts`: one ending at each stop,
            the others spread over the task; together they cover every tick, :func:`check_coverage`),
            starting from the reference's state at the window's start, ``spec.window_offset`` away in a
            uniform direction (the window's draws come from a third stream of the seed); each held-out
            scenario runs the whole task from its start at rest.  A stop's steady-state error is measured
            over the last ``sse_window_s`` [s] of its dwell (:func:`task_stops`, the loss's
            :attr:`LossWeights.sse_window_s`).
    """
    from ..task import default_task
    from ..verify.singularity import region_contains

    robot = RobotParams.paper() if robot is None else robot
    plant = PlantParams.default() if plant is None else plant
    region = certified_region(robot) if region is None else region
    rng = np.random.default_rng(spec.seed)
    rng_enc = np.random.default_rng([spec.seed, 1])  # the encoder's draws: a stream of their own
    disc = default_task(robot, spec.target_radius, spec.start_offset).disc
    centre = np.asarray(disc.centre_m)
    base_fr = plant.friction
    base_drive = plant.drive
    n = spec.n_train + spec.n_heldout
    reference, poses, train_task, held_task = None, None, None, None
    if task is not None:
        reference, poses, train_task, held_task = _task_poses(task, spec, window_s, dt, sse_window_s,
                                                              np.random.default_rng([spec.seed, 2]))
        lo, hi = np.min(reference.q, axis=0), np.max(reference.q, axis=0)
        centre = 0.5 * (lo + hi)
    scs: list[sim.Scenario] = []
    names = ("target", "q0", "friction_scale", "rotor_inertia_scale", "encoder_cpr", "end_effector_mass",
             "link_mass_scale", "home_offset_counts", "noise_seed")
    draws: dict[str, list[Any]] = {k: [] for k in names}
    for i in range(n):
        qd0 = np.zeros(2)
        if poses is not None:
            target, q0, qd0 = poses[i]
        else:
            for _attempt in range(1000):
                target, q0 = disc.draw(rng)
                if bool(np.all(region_contains(region, np.stack([target, q0])))):
                    break
            else:
                raise InvalidInputError(
                    "make_scenarios: the certified region holds no targets within "
                    f"target_radius = {spec.target_radius} m of the centroid"
                )
        fs = rng.uniform(*spec.friction_scale)
        js = rng.uniform(*spec.rotor_inertia_scale)
        cpr = float(rng.choice(np.asarray(spec.encoder_cpr)))
        mee = rng.uniform(*spec.end_effector_mass)
        ms = rng.uniform(1 - spec.link_mass_rel, 1 + spec.link_mass_rel, size=(2, 3))
        true_robot = robot.replace(
            proximal_mass=robot.proximal_mass * ms[0],
            proximal_inertia=robot.proximal_inertia * ms[0],
            distal_mass=robot.distal_mass * ms[1],
            distal_inertia=robot.distal_inertia * ms[1],
            end_effector_mass=robot.end_effector_mass + mee,  # added to the nominal (identified) payload
        )
        phase = rng_enc.uniform(0.0, 1.0, size=3) if spec.encoder_phase else np.zeros(3)
        seed = int(rng_enc.integers(0, 2**32))
        drive = base_drive.replace(rotor_inertia=base_drive.rotor_inertia * js, encoder_cpr=cpr)
        drive = drive.replace(home_offset=np.asarray(base_drive.home_offset) + phase * drive.rad_per_count)
        plant_i = PlantParams(drive=drive, friction=base_fr.scaled(fs))
        scs.append(sim.Scenario.make(target=target, q0=q0, qd0=qd0, robot=true_robot, plant=plant_i,
                                     noise_seed=seed))
        for k, v in zip(names, (target, q0, fs, js, cpr, mee, ms, phase, seed), strict=True):
            draws[k].append(v)
    out = {k: np.asarray(v) for k, v in draws.items()}
    if train_task is not None:
        out["window_start_s"] = train_task.start_index * dt
    return ScenarioSet(
        train=sim.stack_scenarios(scs[: spec.n_train]),
        heldout=sim.stack_scenarios(scs[spec.n_train :]),
        draws=out,
        spec=spec,
        centre=centre,
        task=task,
        reference=reference,
        train_task=train_task,
        heldout_task=held_task,
    )


def controller_model(robot: RobotParams | None = None, drive: DriveParams | None = None) -> RobotParams:
    """The robot the controller believes: Table I (or ``robot``) plus the nominal reflected rotor inertia
    N²J_m (:func:`redpar.spec.controller_model`, the artifact's and the β limit's model alike)."""
    from ..spec import controller_model as model_of

    return model_of(RobotParams.paper() if robot is None else robot,
        DriveParams() if drive is None else drive)


_REGION_CACHE: dict[tuple[Any, ...], Any] = {}


def certified_region(robot: RobotParams) -> Any:
    """The certified region of ``robot`` (ε = 0.1), computed once per geometry and cached (the margins depend
    on the geometry and the working mode only, not on the masses)."""
    from ..verify.singularity import certify_region

    key = env.geometry_key(robot)
    if key not in _REGION_CACHE:
        _REGION_CACHE[key] = certify_region(robot)
    return _REGION_CACHE[key]


def with_cutoff(scenarios: sim.Scenario, cutoff_hz: Array) -> sim.Scenario:
    """The batch with every scenario's velocity-estimator bandwidth set to ``cutoff_hz`` [Hz]."""
    return scenarios.replace(
        velocity_cutoff_hz=jnp.broadcast_to(cutoff_hz, jnp.shape(scenarios.velocity_cutoff_hz))
    )


# --------------------------------------------------------------------------- chattering limit


def penalty_loop(model: RobotParams, points: Any, sample_period: float = 1e-3) -> env.LoopAtPoints:
    """The plant side of the β limit at the penalty ``points`` (n, 2) [m]
    (:func:`redpar.envelope.loop_at_points` of the controller's ``model``), computed once per problem."""
    return env.loop_at_points(model, points, sample_period)


def _scale_callback(margin: float, with_jacobian: bool, guess: Any = None) -> Any:
    """The NumPy side of :func:`chattering_scale`: s* (P,) and, with the Jacobian, ∂s*/∂(Λ, K_aβ_a, f_c) at
    the points where the penalty is active (1/s* > 1 − margin; zero elsewhere: the penalty's gradient is
    zero there).  ``guess`` (P,): s* at nearby gains, which brackets each search (the same root to the
    envelope's tolerance, found in a few steps instead of the full sweep)."""

    def fn(lam: Any, kb: Any, fc: Any, points: Any, ad: Any, bd: Any, mass: Any, dgrav: Any,
        period: Any) -> Any:
        loop = env.LoopAtPoints(np.asarray(points), np.asarray(ad), np.asarray(bd), np.asarray(mass),
                                np.asarray(dgrav), float(period))
        lam, kb, fc = np.asarray(lam, np.float64), np.asarray(kb, np.float64), float(fc)
        s = env.scale_at(loop, lam, kb, fc, guess=guess)
        if not with_jacobian:
            return s
        d_lam, d_kb, d_fc = np.zeros_like(lam), np.zeros_like(kb), np.zeros_like(s)
        active = np.flatnonzero(~(s * (1.0 - margin) >= 1.0))  # a NaN s* counts as active
        if active.size:
            sub = env.LoopAtPoints(loop.points[active], loop.ad[active], loop.bd[active], loop.mass[active],
                                   loop.dgrav[active], loop.sample_period)
            _, a, b, c = env.scale_with_jacobian(sub, lam[active], kb[active], fc, guess=s[active])
            d_lam[active], d_kb[active], d_fc[active] = a / lam[active], b / kb[active], c / fc
        return s, d_lam, d_kb, d_fc

    return fn


def chattering_scale(lam: Array, kb: Array, cutoff_hz: Array, loop: env.LoopAtPoints,
                     margin: float = env.BETA_MARGIN) -> Array:
    """s* (P,) at the points of ``loop`` for Λ (P, 2), K_aβ_a (P, 2) and f_c (): the envelope's exact
    chattering limit (:func:`redpar.envelope.scale_at`), traceable and differentiable in the three (module
    docstring; the gradient is exact where the penalty with ``margin`` is active, zero elsewhere)."""
    consts = (jnp.asarray(loop.points), jnp.asarray(loop.ad), jnp.asarray(loop.bd), jnp.asarray(loop.mass),
              jnp.asarray(loop.dgrav), jnp.asarray(loop.sample_period))
    return _chattering_scale(float(margin), lam, kb, cutoff_hz, *consts)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _chattering_scale(margin: float, lam: Array, kb: Array, fc: Array, *consts: Array) -> Array:
    shape = jax.ShapeDtypeStruct(jnp.shape(lam)[:1], jnp.float64)
    return jax.pure_callback(_scale_callback(margin, False), shape, lam, kb, fc, *consts,
                             vmap_method="sequential")


def _chattering_fwd(margin: float, lam: Array, kb: Array, fc: Array, *consts: Array) -> Any:
    p = jnp.shape(lam)[0]
    shapes = (jax.ShapeDtypeStruct((p,), jnp.float64), jax.ShapeDtypeStruct((p, 2), jnp.float64),
              jax.ShapeDtypeStruct((p, 2), jnp.float64), jax.ShapeDtypeStruct((p,), jnp.float64))
    s, d_lam, d_kb, d_fc = jax.pure_callback(_scale_callback(margin, True), shapes, lam, kb, fc, *consts,
                                             vmap_method="sequential")
    return s, (d_lam, d_kb, d_fc, consts)


def _chattering_bwd(margin: float, res: Any, g: Array) -> Any:
    d_lam, d_kb, d_fc, consts = res
    return (g[:, None] * d_lam, g[:, None] * d_kb, jnp.sum(g * d_fc), *(jnp.zeros_like(c) for c in consts))


_chattering_scale.defvjp(_chattering_fwd, _chattering_bwd)


def beta_penalty(scale: Array, margin: float = env.BETA_MARGIN) -> Array:
    """Σ_p max(1/s*_p − (1 − margin), 0)² over the penalty points, s* (P,) from :func:`chattering_scale`
    (1/s* = β_a/β_max,a; a non-positive s* — unstable even at tiny slopes — counts as 1/s* = 1e6)."""
    inv = jnp.where(scale > 1e-6, 1.0 / jnp.maximum(scale, 1e-6), 1e6)
    return jnp.sum(jnp.maximum(inv - (1.0 - margin), 0.0) ** 2)


class BetaTerm(NamedTuple):
    """:func:`beta_term`'s result: the penalty, its gradient (or ``None``) and s* (P,) at the points."""

    value: float
    grad: tuple[np.ndarray, np.ndarray, float] | None
    scale: np.ndarray


def beta_term(lam: Any, kb: Any, cutoff_hz: Any, loop: env.LoopAtPoints, margin: float = env.BETA_MARGIN,
              with_grad: bool = False, guess: Any = None) -> BetaTerm:
    """The β term on the host: :func:`beta_penalty` of the exact s* at the points of ``loop`` for Λ (P, 2),
    K_aβ_a (P, 2) and f_c [Hz] — the value :func:`chattering_scale` gives inside a trace, without a host
    callback in the compiled program — and, ``with_grad``, its gradient (∂/∂Λ (P, 2), ∂/∂(K_aβ_a) (P, 2),
    ∂/∂f_c), exact where the penalty is active (as :func:`chattering_scale`'s).  ``guess``: s* (P,) at
    nearby gains (the previous evaluation's ``scale``), which brackets each search."""
    fn = _scale_callback(float(margin), with_grad, guess)
    args = (np.asarray(lam, np.float64), np.asarray(kb, np.float64), float(cutoff_hz), loop.points, loop.ad,
            loop.bd, loop.mass, loop.dgrav, loop.sample_period)
    if not with_grad:
        s = fn(*args)
        return BetaTerm(float(beta_penalty(jnp.asarray(s), margin)), None, s)
    s, d_lam, d_kb, d_fc = fn(*args)
    value, dp = jax.value_and_grad(beta_penalty)(jnp.asarray(s), margin)
    dp = np.asarray(dp)
    return BetaTerm(float(value), (dp[:, None] * d_lam, dp[:, None] * d_kb, float(np.sum(dp * d_fc))), s)


def target_disc_grid(centre: Any, radius: float, rings: int = 4, per_ring: int = 12) -> np.ndarray:
    """Points covering a disc (its centre and ``rings`` circles of ``per_ring`` points) (n, 2) m."""
    pts = [np.asarray(centre, dtype=np.float64)]
    for r in np.linspace(radius / rings, radius, rings):
        phi = np.linspace(0.0, 2 * np.pi, per_ring, endpoint=False)
        pts.append(np.asarray(centre)[None, :] + r * np.stack([np.cos(phi), np.sin(phi)], axis=-1))
    return np.vstack([np.atleast_2d(p) for p in pts])


# --------------------------------------------------------------------------- friction band


def friction_capacity(scenarios: sim.Scenario) -> np.ndarray:
    """h (B, 2) [N]: the largest task force along x and y the joints' Coulomb friction can hold
    at each scenario's target, h_a = Σ_i τ_c,i |J_ia| (J of the true robot at the target)."""
    from .. import model_jax as mj

    jac = jax.vmap(lambda r, q: mj.jacobian_active(r, q))(scenarios.robot, jnp.asarray(scenarios.target))
    coulomb = jnp.asarray(scenarios.plant.friction.coulomb)
    return np.asarray(jnp.einsum("bi,bia->ba", coulomb, jnp.abs(jac)))


def friction_band(gains: SMCGains, capacity: Array) -> Array:
    """‖e_band‖ (B,) [m]: the half-width of the stick band of the law (26) at rest (module doc).

    ``capacity`` (B, 2) [N] from :func:`friction_capacity`; the gains' leaves (2,) (one set for
    the batch) or (B, 2) (each scenario's own).
    """
    k = jnp.atleast_2d(jnp.asarray(gains.k))
    bl = jnp.atleast_2d(jnp.asarray(gains.beta) * jnp.asarray(gains.lam))
    ratio = jnp.minimum(jnp.asarray(capacity) / k, 1.0 - 1e-3)
    band = jnp.arctanh(ratio) / bl
    # (1 pm)² under the root: its gradient stays finite where a plant without Coulomb friction has no band
    return jnp.sqrt(jnp.sum(band**2, axis=-1) + 1e-24)


# --------------------------------------------------------------------------- loss


def _dist(e: Array) -> Array:
    return jnp.sqrt(jnp.sum(e * e, axis=-1) + 1e-18)


def loss_components(
    q: Array, tau_cmd: Array, target: Array, torque_limit: Array, weights: LossWeights, dt: float,
    track_weight: Array | None = None, stop_weight: Array | None = None,
) -> dict[str, Array]:
    """The unweighted terms of the per-scenario loss for a batch of runs.

    Args:
        q: (B, T, 2) m true end point; tau_cmd: (B, T, 3) N·m controller output (effort,
        chattering and the torque-limit excess are measured on it);
        target: (B, 2) m, a set point, or (B, T, 2) m, the reference q_d(t_k) of each run;
        torque_limit: (B, 3) N·m;
        track_weight: (B, T) the ticks of the tracking term (0 or 1), ``None``: every tick;
        stop_weight: (B, T) the weights of the steady-state error on the last part of each stop (each row
        summing to 1, or to 0 when the run holds no stop: :class:`TaskBatch`), ``None``: a set point's one
        stop, the last ``weights.sse_window_s`` of the run.
    Returns: dict of (B,) arrays: ``track`` [m·s] Σ_k w_k ‖e_k‖ dt along the reference (moves, paths and the
    dwells: a set point's whole run), ``sse`` [m] the mean ‖e‖ over the last part of each stop, averaged over
    the stops, ``effort`` [N²m²], ``tv`` [N·m/s], ``tv_end`` [N·m/s] the torque's total variation per second
    on those stop ticks (chattering at rest), ``torque`` [N²m²] (``beta`` and ``band`` are added by the
    caller: they depend on the gains and the scenario only, see :func:`beta_penalty`, :func:`friction_band`).
    A set point is the reference at rest with one stop at the end: both forms give the same terms.
    """
    ref = target[:, None, :] if jnp.ndim(target) == 2 else target
    err = _dist(q - ref)
    steps = q.shape[-2]
    excess = jnp.maximum(jnp.abs(tau_cmd) - weights.torque_margin * torque_limit[:, None, :], 0.0)
    out = {
        "track": jnp.sum(err if track_weight is None else err * track_weight, axis=-1) * dt,
        "effort": jnp.mean(jnp.mean(tau_cmd**2, axis=-1), axis=-1),
        "tv": jnp.sum(jnp.abs(jnp.diff(tau_cmd, axis=-2)), axis=(-2, -1)) / (max(steps - 1, 1) * dt),
        "torque": jnp.mean(jnp.sum(excess**2, axis=-1), axis=-1),
    }
    if stop_weight is None:
        n = max(1, min(steps, int(round(weights.sse_window_s / dt))))
        n_tv = min(max(n, 2), steps)
        out["sse"] = jnp.mean(err[:, -n:], axis=-1)
        out["tv_end"] = (jnp.sum(jnp.abs(jnp.diff(tau_cmd[:, -n_tv:], axis=-2)), axis=(-2, -1))
                         / (max(n_tv - 1, 1) * dt))
    else:
        rest = (stop_weight > 0).astype(err.dtype)
        pairs = rest[:, 1:] * rest[:, :-1]  # a difference counts when both its ticks are at a stop
        var = jnp.sum(jnp.abs(jnp.diff(tau_cmd, axis=-2)), axis=-1)
        out["sse"] = jnp.sum(err * stop_weight, axis=-1)
        out["tv_end"] = jnp.sum(var * pairs, axis=-1) / (jnp.maximum(jnp.sum(pairs, axis=-1), 1.0) * dt)
    return {k: out[k] for k in ("track", "sse", "effort", "tv", "tv_end", "torque")}


def tracking_errors(q: Any, reference_q: Any, stops: list[tuple[int, int]]) -> dict[str, np.ndarray]:
    """The tracking error along a task of a batch of runs (what ``tuned.json`` reports, NumPy).

    ``q`` (B, T, 2) m the true end point, ``reference_q`` (B, T, 2) or (T, 2) m the reference q_d(t_k),
    ``stops`` the tick intervals of the stops' last parts (:func:`task_stops`).  Returns (B,) arrays
    ``rms_m`` = √(mean_k ‖e_k‖²) and ``max_m`` = max_k ‖e_k‖ over the whole reference, and ``stops_m``
    (B, n_stops): the mean ‖e‖ over the last part of each stop (the ``sse`` term's, without the 1 nm of
    :func:`loss_components`)."""
    e = np.linalg.norm(np.asarray(q, dtype=np.float64) - np.asarray(reference_q, dtype=np.float64), axis=-1)
    per_stop = [np.mean(e[:, a:b], axis=1) for a, b in stops]
    return {"rms_m": np.sqrt(np.mean(e**2, axis=1)), "max_m": np.max(e, axis=1),
            "stops_m": np.stack(per_stop, axis=1) if per_stop else np.zeros((e.shape[0], 0))}


def gain_terms(
    gains: SMCGains,
    gains_at_points: SMCGains,
    loop: env.LoopAtPoints,
    capacity: Array,
    cutoff_hz: Array,
    spread: Array,
    weights: LossWeights,
    dt: float,
    host_beta: bool = False,
) -> dict[str, Array]:
    """The terms of the per-scenario loss that depend on the gains and the scenarios only (no run):
    ``beta`` (:func:`beta_penalty` of the exact :func:`chattering_scale` at the penalty points), ``band``
    (:func:`friction_band`), ``spread`` (a schedule's, :func:`schedule_spread`, given) and ``lam_limit``
    (:func:`lambda_penalty` summed over the points), each (B,).

    Args: gains — each scenario's, leaves (B, 2); gains_at_points — at the P penalty points of ``loop``,
    leaves (P, 2); capacity (B, 2) N; cutoff_hz () Hz; spread ().  ``host_beta``: the ``beta`` term is
    zero here — the caller adds :func:`beta_term` on the host (the tuner's compiled objective: a program
    with a host callback is never stored in the persistent compilation cache).
    """
    b = jnp.shape(jnp.asarray(capacity))[0]
    if host_beta:
        beta = jnp.zeros((), jnp.float64)
    else:
        kb = jnp.asarray(gains_at_points.k) * jnp.asarray(gains_at_points.beta)
        beta = beta_penalty(chattering_scale(jnp.asarray(gains_at_points.lam), kb, cutoff_hz, loop))
    lam = jnp.sum(lambda_penalty(jnp.asarray(gains_at_points.lam), cutoff_hz, weights.lam_margin, dt))
    return {"beta": jnp.broadcast_to(beta, (b,)), "band": friction_band(gains, capacity),
            "spread": jnp.broadcast_to(jnp.asarray(spread, jnp.float64), (b,)),
            "lam_limit": jnp.broadcast_to(lam, (b,))}


def weighted_loss(comp: dict[str, Array], weights: LossWeights) -> Array:
    """Σ_term w_term · term, per scenario (B,)."""
    return sum(getattr(weights, k) * v for k, v in comp.items())  # type: ignore[return-value]


def aggregate(losses: Array, how: str = "mean", alpha: float = 0.75) -> Array:
    """Batch aggregate of (B,) losses: mean, CVaR_α (mean of the worst ⌈(1 − α)B⌉) or max."""
    if how == "mean":
        return jnp.mean(losses)
    if how == "max":
        return jnp.max(losses)
    if how == "cvar":
        b = losses.shape[0]
        k = max(1, int(math.ceil((1.0 - alpha) * b)))
        return jnp.mean(jax.lax.top_k(losses, k)[0])
    raise InvalidInputError(f"unknown aggregation {how!r}; choose one of {AGGREGATES}")
