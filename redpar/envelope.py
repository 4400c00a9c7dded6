"""The safe envelope: the one definition of what may run, with the reason for every bound.

Every command that decides whether a controller may run asks this module: ``redpar export`` and
``redpar deploy`` (through :mod:`redpar.deploy.artifact`), ``redpar gains``, ``redpar verify`` (the
configured gains), ``redpar tune`` (which ends with :func:`project`) and ``redpar reproduce`` (which reports
the same β limit).  The envelope is a function of two records (:mod:`redpar.spec`): the
:class:`~redpar.spec.Rig`
(robot, drives, limits, region) and the :class:`~redpar.spec.ControllerSpec` (model, gains or schedule,
estimator, target).

- :data:`BOUNDS` — the table: each guarded field (the names ``--allow-unsafe FIELD`` takes), its bound and
  its reason (``docs/envelope.md`` prints the same table).
- :func:`violations` — every value outside its bound, as :class:`Violation` (one list: what export,
  deploy, ``redpar gains`` and verify report); :func:`bounds` — the numeric bounds for a rig and spec;
  :func:`refuse` — the one refusal (an :class:`~redpar.errors.ArtifactError`, CLI exit 4) for the fields not
  allowed.
- :func:`project` — the spec moved just inside the envelope (what the tuner ends with), with a sentence per
  change.
- :func:`beta_limit` — **the** β limit (:class:`BetaLimit`; JSON key ``beta_max_s_per_m`` beside its
  ``beta_limit_assumptions``), with fixed assumptions (:func:`beta_assumptions`): the law (26) linearised in
  its boundary layer, sampled at the rig's period T with a zero-order hold and **no computation delay** (the
  deploy tick writes the DAC in the tick it reads the encoders: ~20 µs of 1 ms), the law acting on **the
  velocity estimator that runs on the tick** (the first-order filtered difference at the spec's f_c), the
  **plant the controller's own model** (the robot with N²J_m, no friction: viscous friction and extra inertia
  only raise the limit, ``tests/test_envelope.py`` checks both), the **least over the nodes of a 0.02 m grid
  of the region and the target**.  The loop depends on K and β only through K_aβ_a inside the boundary layer,
  so β_max = s*·β with s* the least factor by which the slopes may be scaled (:func:`beta_scale`);
  :mod:`redpar.verify.linear` is the engine.
- :func:`rig_violations` — the rows that concern the rig alone (what ``redpar excite`` needs), including
  the physical ranges of the robot and the drives and the **hard caps** of the limits: a hard cap is a
  mechanism's own limit (a watchdog that can fire, a staleness trip that can trip, a trip limit that can
  trip) and ``--allow-unsafe`` never passes it (:attr:`Violation.hard`).

JAX-free at import; the checks load NumPy, the linear analysis and the singularity certificate when called
(export, load and tuning time — never on the tick).
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from .errors import ArtifactError, InvalidInputError, RedparError

if TYPE_CHECKING:  # pragma: no cover - typing only
    import numpy as np

    from .deploy.region import Region
    from .params import RobotParams, SMCGains
    from .spec import ControllerSpec, Rig

__all__ = [
    "BETA_GRID_M",
    "BETA_MARGIN",
    "BOUNDS",
    "HARD_FIELDS",
    "LAM_CUTOFF_FRACTION",
    "LAM_T_MAX",
    "PROJECT_KEEP",
    "UNSAFE_FIELDS",
    "TASK_MERGE_M",
    "TASK_POSE_STEP_M",
    "Bound",
    "BetaLimit",
    "EnvelopeCheck",
    "LoopAtPoints",
    "Violation",
    "beta_assumptions",
    "beta_limit",
    "beta_points",
    "beta_scale",
    "bounds",
    "check",
    "check_allow_unsafe",
    "clip_region",
    "default_region",
    "default_target",
    "lambda_max",
    "loop_at_points",
    "physical_violations",
    "project",
    "refuse",
    "rig_violations",
    "scale_at",
    "scale_with_jacobian",
    "task_poses",
    "torque_reserve",
    "violations",
]

# --------------------------------------------------------------------------- constants

#: Relative margin kept below the sampled loop's chattering limit: β ≤ (1 − margin)·β_max.  The one margin:
#: the tuner's penalty starts there and export refuses beyond it.
BETA_MARGIN: float = 0.1
#: Λ·T at most this: the sliding surface's time constant 1/Λ spans at least ten samples.
LAM_T_MAX: float = 0.1
#: Λ at most this fraction of the velocity estimator's bandwidth 2π·f_c (≤ 27° of filter lag at Λ).
LAM_CUTOFF_FRACTION: float = 0.5
#: β_max is evaluated on the nodes of a grid of this side over the region and at the target [m].
BETA_GRID_M: float = 0.02
#: The torque reserve behind K is evaluated on a grid of this side and along the region's boundary [m].
FORCE_GRID_M: float = 2.0e-3
#: The end point moves at most this far between two guard checks at the speed limit [m].
SPEED_STEP_MAX_M: float = 2.0e-3
#: Largest closure-residual limit [m]: a slipped encoder may not move the believed pose further unnoticed.
CLOSURE_MAX_M: float = 5.0e-3
#: Watchdog timeout range [s] and its least number of sample periods.
WATCHDOG_MIN_S: float = 2.0e-3
WATCHDOG_MAX_S: float = 0.2
WATCHDOG_MIN_PERIODS: int = 3
#: The gains of a task are checked at poses along its reference this far apart in arc length [m] (a quarter of
#: the β grid: the β limit and a schedule's gains vary over centimetres), plus every segment's first and last
#: sample; poses closer than TASK_MERGE_M to one already taken are one (a repeated path revisits them).
TASK_POSE_STEP_M: float = 5.0e-3
TASK_MERGE_M: float = 1.0e-3
#: Margins assumed for a region that states none (those of :func:`default_region`).
DEFAULT_REGION_MARGINS: dict[str, float] = {"min_sin_alpha": 0.3, "min_sigma_min_u": 0.3}
#: :func:`project` leaves each projected quantity this fraction of its bound (Λ, K, f_c) or of the β
#: bound (1 − BETA_MARGIN)·β_max: inside, not on, the bound (the bisection and a target between grid nodes).
PROJECT_KEEP: float = 0.99

#: The search range of the scale s* (a factor on the slopes β) and the bisection's relative tolerance.
SCALE_LO, SCALE_HI, SCALE_RTOL = 1e-3, 1e3, 1e-9
#: Steps of the logarithmic sweep of s over [SCALE_LO, SCALE_HI] before the root is refined (a ratio of 1.47
#: between neighbours: the loop is stable below its limit and unstable above; ``tests/test_envelope.py``
#: compares the result with ``redpar.verify.linear``'s sweep of 161 steps over 10⁵ and bisection).
SCALE_SWEEP = 37
#: The tolerance of the bisections behind :func:`scale_with_jacobian`'s differences (their step is 1e-4).
JACOBIAN_RTOL = 1e-11

#: Hard caps [lo, hi] of the mechanisms the limits configure (no ``--allow-unsafe`` passes them): a watchdog
#: that fires within a second, a staleness trip within a second, trip limits that can trip.
HARD_CAPS: dict[str, tuple[float, float]] = {
    "limits.watchdog_s": (1.0e-3, 1.0),
    "limits.stale_after_s": (1.0e-4, 1.0),
    "limits.max_stale_reads_s": (0.0, 1.0),  # n·T
    "limits.task_speed_m_s": (0.0, 10.0),
    "limits.closure_residual_m": (0.0, 0.02),
    "limits.min_sin_alpha": (0.05, 1.0),
    "limits.torque_nm": (0.0, 100.0),
}

#: Physically sensible ranges of the rig [lo, hi] (SI units), each with what it stands for; outside them the
#: numbers do not describe a robot of this kind (a refusal names the field; no ``--allow-unsafe`` passes it).
PHYSICAL_RANGES: dict[str, tuple[float, float, str]] = {
    "robot.base_positions": (-5.0, 5.0, "base coordinates within ±5 m of the origin"),
    "robot.proximal_length": (0.01, 2.0, "link length 1 cm to 2 m"),
    "robot.distal_length": (0.01, 2.0, "link length 1 cm to 2 m"),
    "robot.proximal_mass": (1.0e-3, 20.0, "link mass 1 g to 20 kg"),
    "robot.distal_mass": (1.0e-3, 20.0, "link mass 1 g to 20 kg"),
    "robot.proximal_inertia": (1.0e-8, 10.0, "link inertia 1e-8 to 10 kg·m²"),
    "robot.distal_inertia": (1.0e-8, 10.0, "link inertia 1e-8 to 10 kg·m²"),
    "robot.proximal_com": (0.0, 2.0, "centre of mass within 2 m of the joint"),
    "robot.distal_com": (0.0, 2.0, "centre of mass within 2 m of the joint"),
    "robot.actuator_inertia": (0.0, 1.0, "added joint inertia at most 1 kg·m²"),
    "robot.end_effector_mass": (0.0, 20.0, "payload at most 20 kg"),
    "robot.gravity": (-10.0, 10.0, "in-plane gravity at most g"),
    "drive.gear_ratio": (1.0, 1000.0, "gear ratio 1 to 1000"),
    "drive.encoder_cpr": (16.0, 1.0e6, "16 to 10⁶ counts per motor turn"),
    "drive.rotor_inertia": (0.0, 1.0e-2, "rotor inertia at most 1e-2 kg·m²"),
    "drive.torque_per_volt": (1.0e-4, 100.0, "1e-4 to 100 N·m/V at the joint"),
    "drive.dac_range_v": (0.1, 50.0, "analog range 0.1 to 50 V"),
    "drive.sample_period": (1.0e-4, 0.1, "control period 0.1 ms to 100 ms"),
    "calibration.encoder.counter_bits": (
        16.0,
        32.0,
        "16- to 32-bit counters (the s626's are 24-bit): the "
        "counter cannot wrap by half its range in one tick",
    ),
}


@dataclass(frozen=True)
class Bound:
    """One row of the envelope's table: the guarded ``field`` (as ``--allow-unsafe`` names it), its ``bound``
    and the ``reason`` for it."""

    field: str
    bound: str
    reason: str


#: The envelope's table (T the sample period, f_c the estimator's cutoff, τ̄_i the torque the controller may
#: command on joint i: min(limits.torque_nm_i, dac_range_v·torque_per_volt_i)).
BOUNDS: tuple[Bound, ...] = (
    Bound(
        "beta",
        "β_a ≤ (1 − 0.1)·β_max,a (beta_limit)",
        "inside its boundary layer tanh(βs) is a high-gain loop that chatters, then goes unstable, above "
        "β_max",
    ),
    Bound(
        "lam",
        "Λ_a ≤ min(½·2π·f_c, 0.1/T)",
        "the surface s = Λe + ė is built from the filtered velocity: Λ well below the filter's bandwidth "
        "(≤ 27° of lag at Λ) and a surface time constant of ≥ 10 samples",
    ),
    Bound(
        "k",
        "K_a ≤ min over the region of min_i τ̄_i/‖P_i(q)‖, P the minimum-norm distribution",
        "a switching force of size K is deliverable in every direction at every pose of the region: the "
        "torque limit clips transients, never the switching term",
    ),
    Bound("estimator.cutoff_hz", "f_c ≤ 1/(2T)", "a filter above the Nyquist frequency does not filter"),
    Bound(
        "limits.task_speed_m_s",
        "≤ 2 mm/T (hard cap 10 m/s)",
        "the guards run once per tick: at the limit the end point moves ≤ 2 mm between two checks",
    ),
    Bound(
        "limits.closure_residual_m",
        "l1·2π/(cpr·N) ≤ r ≤ 5 mm (hard cap 20 mm)",
        "below one encoder count at the elbow it trips on quantisation; above 5 mm a slipped encoder moves "
        "the believed pose that far unnoticed",
    ),
    Bound(
        "limits.min_sin_alpha",
        "≥ the region's certified margin (hard cap ≥ 0.05)",
        "the singularity trip backs up the region guard exactly where the certificate ends",
    ),
    Bound(
        "limits.stale_after_s",
        "T ≤ s ≤ min(limits.watchdog_s, 200 ms) (hard cap 1 s)",
        "below one period every sample is stale; above the watchdog timeout the watchdog acts first",
    ),
    Bound(
        "limits.max_stale_reads",
        "n·T ≤ limits.watchdog_s (hard cap n·T ≤ 1 s)",
        "more stale ticks than fit in one watchdog timeout never trip before the watchdog",
    ),
    Bound(
        "limits.watchdog_s",
        "max(2 ms, 3T) ≤ w ≤ 200 ms (hard cap 1 ms ≤ w ≤ 1 s)",
        "shorter fires on scheduler jitter and the watchdog's own polling; longer is slower than a person "
        "at the emergency stop",
    ),
    Bound(
        "region",
        "inside the certified singularity-free region at the margins it states (≥ verify's 0.1)",
        "the model, the distribution and every bound above hold only there",
    ),
    Bound("target", "inside the region", "otherwise the loop trips when it arrives"),
    Bound(
        "schedule.beta",
        "β_a(q) ≤ (1 − 0.1)·β_max,a(q) at each grid pose q, for the gains at q",
        "as beta, with the gains the controller uses when q is its target",
    ),
    Bound(
        "schedule.lam", "Λ_a(q) ≤ the bound of lam", "as lam: the filter and T do not depend on the target"
    ),
    Bound(
        "schedule.k",
        "K_a(q) ≤ the torque reserve of k",
        "the reserve stays the least over the whole region: the robot crosses it towards any target",
    ),
    Bound(
        "schedule.domain",
        "the schedule's domain covers the region",
        "outside it the schedule defines no gains, so a target there could not be set",
    ),
    Bound(
        "task.region",
        "every sample of the task's reference at least its margin_m inside the region (and inside the task's "
        "own box or disc)",
        "the loop trips when the end point leaves the region; with the margin at the path tolerance (its "
        "default), a run that stays within its path tolerance never reaches the edge",
    ),
    Bound(
        "task.speed",
        "‖q̇_d‖ ≤ min(the task's max_speed_m_s, limits.task_speed_m_s) at every sample",
        "the speed guard trips at limits.task_speed_m_s: the reference itself may not ask for that speed",
    ),
    Bound(
        "task.accel",
        "‖q̈_d‖ ≤ the task's max_accel_m_s2 at every sample",
        "a sanity bound on the reference, well inside what the torque allows (docs/tasks.md)",
    ),
    Bound(
        "task.torque",
        "max_i |τ_ff,i|/τ̄_i ≤ the task's torque_fraction at every sample, τ_ff the minimum-norm inverse "
        "dynamics of the controller's model along (q_d, q̇_d, q̈_d)",
        "τ_ff is the feed-forward part of law (26) on the reference: the rest of τ̄ is left to the feedback "
        "(errors, friction, the switching term)",
    ),
    Bound(
        "task.gains",
        "at the task's poses (every 5 mm of its path): β ≤ (1 − 0.1)·β_max there for the gains the "
        "controller uses there (constant, or the schedule's), Λ and K within the bounds of lam and k",
        "the region's 2 cm grid does not hold every pose the task visits, and the β limit (and a schedule's "
        "gains) vary with the pose",
    ),
)
#: The guarded fields, as ``allow_unsafe`` / ``--allow-unsafe FIELD`` names them.
UNSAFE_FIELDS: tuple[str, ...] = tuple(b.field for b in BOUNDS)
#: Fields whose refusal nothing overrides: the physical ranges and the hard caps.
HARD_FIELDS: tuple[str, ...] = tuple(
    sorted(
        {
            *PHYSICAL_RANGES,
            *(k for k in HARD_CAPS if k != "limits.max_stale_reads_s"),
            "limits.max_stale_reads",
        }
    )
)


@dataclass(frozen=True)
class Violation:
    """A value outside the envelope: the ``field`` (one of :data:`UNSAFE_FIELDS`, or of :data:`HARD_FIELDS`
    when ``hard``) and the ``message`` naming its value and the bound.  A ``hard`` violation is a physical
    range or a mechanism's hard cap: ``--allow-unsafe`` never passes it."""

    field: str
    message: str
    hard: bool = False


def check_allow_unsafe(fields: Any) -> tuple[str, ...]:
    """The sorted, de-duplicated ``allow_unsafe`` names; an unknown name raises
    :class:`~redpar.errors.InvalidInputError` (CLI exit 3) listing the known ones."""
    if isinstance(fields, str):
        fields = (fields,)
    out = set()
    for f in fields:
        if f not in UNSAFE_FIELDS:
            raise InvalidInputError(f"--allow-unsafe: unknown field {f!r}; one of {', '.join(UNSAFE_FIELDS)}")
        out.add(str(f))
    return tuple(sorted(out))


def _fmt(v: Any) -> str:
    import numpy as np

    a = np.atleast_1d(np.asarray(v, dtype=float))
    text = ", ".join(f"{x:.4g}" for x in a)
    return text if a.size == 1 else f"[{text}]"


def _quiet() -> Any:
    """A context in which NumPy's floating-point warnings stay silent: every overflow the envelope can meet
    is checked and reported as a violation instead (errors are one line)."""
    import contextlib

    import numpy as np

    stack = contextlib.ExitStack()
    stack.enter_context(np.errstate(all="ignore"))
    stack.enter_context(warnings.catch_warnings())
    warnings.simplefilter("ignore", RuntimeWarning)
    return stack


# --------------------------------------------------------------------------- the β limit


def beta_assumptions(sample_period: float, velocity_cutoff_hz: float) -> dict[str, Any]:
    """The assumptions of :func:`beta_limit`, as reported beside ``beta_max_s_per_m``."""
    return {
        "loop": "law (26) linearised in its boundary layer (tanh'(0) = 1) at each point, the point its "
                "target",
        "sample_period_s": float(sample_period),
        "hold": "zero-order",
        "computation_delay_samples": 0,
        "velocity": "filtered difference (the tick's estimator)",
        "velocity_cutoff_hz": float(velocity_cutoff_hz),
        "plant": "the controller's own model (robot with N²J_m at the joints), no friction",
        "points": f"the nodes of a {BETA_GRID_M:g} m grid of the region and the target; the least",
        "margin": BETA_MARGIN,
    }


@dataclass(frozen=True)
class LoopAtPoints:
    """The plant side of the β limit at n points, computed once (JAX): the ZOH-discretised plant
    ``ad`` (n, 4, 4), ``bd`` (n, 4, 2) of the controller's model, its task mass matrix ``mass`` (n, 2, 2) [kg]
    and gravity gradient ``dgrav`` (n, 2, 2) [N/m] at each of ``points`` (n, 2) [m]; ``sample_period`` T [s].
    The law's linearisation for gains (Λ, K_aβ_a) is then closed form (:func:`scale_at`)."""

    points: np.ndarray
    ad: np.ndarray
    bd: np.ndarray
    mass: np.ndarray
    dgrav: np.ndarray
    sample_period: float


def loop_at_points(model: RobotParams, points: Any, sample_period: float) -> LoopAtPoints:
    """:class:`LoopAtPoints` of the controller's ``model`` (also the plant: the β limit's assumption) at
    ``points`` (n, 2) [m]; InvalidInputError for a point that is unreachable or singular."""
    import numpy as np

    from .params import SMCGains
    from .verify import linear

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    unit = SMCGains(lam=1.0, k=1.0, beta=1.0)
    ad, bd, g0, _ = linear.discretised_loop(model, unit, pts, plant=model, sample_period=sample_period)
    # with Λ = K = 1 the law's gain is G₀ = [∂N̂_c/∂q, −M̂_c] (verify.linear's closed form)
    return LoopAtPoints(pts, ad, bd, -g0[:, :, 2:], g0[:, :, :2].copy(), float(sample_period))


def _gain_matrices(loop: LoopAtPoints, lam: np.ndarray, kb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """G₀, G₁ (n, 2, 4) of the law at slopes scaled by s: G(s) = G₀ + sG₁, with Λ (n, 2) and K_aβ_a (n, 2)."""
    import numpy as np

    n = len(loop.points)
    g0 = np.concatenate([loop.dgrav, -loop.mass * lam[:, None, :]], axis=2)
    eye = np.broadcast_to(np.eye(2), (n, 2, 2))
    g1 = -kb[:, :, None] * np.concatenate([lam[:, None, :] * eye, eye], axis=2)
    return g0, g1


def _log_rho(loop: LoopAtPoints, g0: np.ndarray, g1: np.ndarray, est: tuple[float, float], s: np.ndarray,
             idx: np.ndarray) -> np.ndarray:
    """log ρ (spectral radius) of the sampled loops ``idx`` at slope scales ``s``: < 0 stable."""
    import numpy as np

    from .verify.linear import spectral_radius

    gain = g0[idx] + s[:, None, None] * g1[idx]
    with np.errstate(divide="ignore"):
        return np.log(spectral_radius(loop.ad[idx], loop.bd[idx], gain, 0, est))


def _root(loop: LoopAtPoints, g0: np.ndarray, g1: np.ndarray, est: tuple[float, float], lo: np.ndarray,
          hi: np.ndarray, rtol: float, f_lo: np.ndarray, f_hi: np.ndarray) -> np.ndarray:
    """The stability boundary log ρ(s) = 0 on [lo, hi] per point (f_lo < 0 ≤ f_hi there) to ``rtol``: the
    Illinois variant of the false position (superlinear where ρ is smooth), with a bisection step where the
    false position leaves the bracket and every third step while the bracket shrinks slowly; only unresolved
    points are evaluated.  Returns the midpoint of the final bracket."""
    import numpy as np

    n = len(lo)
    lo, hi, f_lo, f_hi = lo.astype(float), hi.astype(float), f_lo.astype(float), f_hi.astype(float)
    last = np.zeros(n, dtype=int)  # the end that moved last: +1 hi, -1 lo
    width0 = hi - lo
    for it in range(200):
        todo = np.flatnonzero(hi - lo > rtol * hi)
        if not todo.size:
            break
        a, b, fa, fb = lo[todo], hi[todo], f_lo[todo], f_hi[todo]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = (a * fb - b * fa) / (fb - fa)
        slow = (b - a) > 0.5 * width0[todo]
        bisect = ~np.isfinite(x) | (x <= a) | (x >= b) | (slow & (it % 3 == 2))
        x = np.where(bisect, 0.5 * (a + b), x)
        fx = _log_rho(loop, g0, g1, est, x, todo)
        up = fx >= 0.0
        # Illinois: an end kept twice in a row has its value halved, so the next point moves towards it
        f_lo[todo] = np.where(up, np.where(last[todo] == 1, 0.5 * fa, fa), fx)
        f_hi[todo] = np.where(up, fx, np.where(last[todo] == -1, 0.5 * fb, fb))
        lo[todo] = np.where(up, a, x)
        hi[todo] = np.where(up, x, b)
        last[todo] = np.where(up, 1, -1)
        if it % 3 == 2:
            width0[todo] = hi[todo] - lo[todo]
    return 0.5 * (lo + hi)


def _search(loop: LoopAtPoints, g0: np.ndarray, g1: np.ndarray, est: tuple[float, float], rtol: float
            ) -> np.ndarray:
    """The full search per point: a geometric sweep of s over [SCALE_LO, SCALE_HI] (:data:`SCALE_SWEEP` steps,
    each point only until it is unstable), then :func:`_root` on its bracket.  SCALE_HI where still stable,
    0 where unstable at SCALE_LO."""
    import numpy as np

    n = len(loop.points)
    lo, hi = np.zeros(n), np.full(n, np.nan)
    f_lo, f_hi = np.zeros(n), np.zeros(n)
    todo = np.arange(n)
    for s in np.geomspace(SCALE_LO, SCALE_HI, SCALE_SWEEP):
        if not todo.size:
            break
        f = _log_rho(loop, g0, g1, est, np.full(todo.size, s), todo)
        bad = f >= 0.0
        hi[todo[bad]], f_hi[todo[bad]] = s, f[bad]
        lo[todo[~bad]], f_lo[todo[~bad]] = s, f[~bad]
        todo = todo[~bad]
    out = np.where(np.isnan(hi), SCALE_HI, 0.0)
    idx = np.flatnonzero(~np.isnan(hi) & (lo > 0))
    if idx.size:
        out[idx] = _root(_take(loop, idx), g0[idx], g1[idx], est, lo[idx], hi[idx], rtol, f_lo[idx],
                         f_hi[idx])
    return out


def scale_at(
    loop: LoopAtPoints,
    lam: Any,
    kb: Any,
    velocity_cutoff_hz: float,
    *,
    guess: Any = None,
    rtol: float = SCALE_RTOL,
) -> np.ndarray:
    """s* (n,): the least factor by which the slopes may be scaled before the sampled loop at each point loses
    stability, for Λ (n, 2) [1/s], K_aβ_a (n, 2) [N·s/m] and the estimator at ``velocity_cutoff_hz``.  NumPy
    only.  ``guess`` (n,): a nearby s* (the same point at slightly other gains) brackets the search (±1 %);
    where it does not, the full search (:func:`_search`) runs."""
    import numpy as np

    from .verify.linear import filter_coefficient

    n = len(loop.points)
    lam = np.broadcast_to(np.asarray(lam, float), (n, 2))
    kb = np.broadcast_to(np.asarray(kb, float), (n, 2))
    est = (filter_coefficient(velocity_cutoff_hz, loop.sample_period), loop.sample_period)
    g0, g1 = _gain_matrices(loop, lam, kb)
    out = np.full(n, np.nan)
    todo = np.ones(n, dtype=bool)
    if guess is not None:
        g = np.asarray(guess, float)
        lo, hi = 0.99 * g, 1.01 * g
        idx = np.flatnonzero(np.isfinite(g) & (g > 0) & (g < SCALE_HI))
        f_lo, f_hi = np.full(n, np.nan), np.full(n, np.nan)
        if idx.size:
            f_lo[idx] = _log_rho(loop, g0, g1, est, lo[idx], idx)
            f_hi[idx] = _log_rho(loop, g0, g1, est, hi[idx], idx)
        good = (f_lo < 0.0) & (f_hi >= 0.0)
        if np.any(good):
            idx = np.flatnonzero(good)
            out[idx] = _root(_take(loop, idx), g0[idx], g1[idx], est, lo[idx], hi[idx], rtol, f_lo[idx],
                             f_hi[idx])
            todo = ~good
    if np.any(todo):
        idx = np.flatnonzero(todo)
        out[idx] = _search(_take(loop, idx), g0[idx], g1[idx], est, rtol)
    return out


def _take(loop: LoopAtPoints, idx: np.ndarray) -> LoopAtPoints:
    return LoopAtPoints(
        loop.points[idx], loop.ad[idx], loop.bd[idx], loop.mass[idx], loop.dgrav[idx], loop.sample_period
    )


#: Step in the log of Λ, K_aβ_a and f_c of :func:`scale_with_jacobian`'s central differences.
JACOBIAN_STEP: float = 1e-4


def scale_with_jacobian(
    loop: LoopAtPoints, lam: Any, kb: Any, velocity_cutoff_hz: float, *, guess: Any = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(s* (n,), ∂s*/∂log Λ (n, 2), ∂s*/∂log K_aβ_a (n, 2), ∂s*/∂log f_c (n,)) by central differences of
    :func:`scale_at` (step :data:`JACOBIAN_STEP`; each perturbed search bracketed by s* itself).  s* is the
    smallest root of ρ(s) = 1 over the loop's modes, a minimum of smooth functions: where two modes cross at
    once the difference is the mean of the one-sided slopes.  ``guess``: as :func:`scale_at`'s, for s*."""
    import numpy as np

    lam = np.broadcast_to(np.asarray(lam, float), (len(loop.points), 2))
    kb = np.broadcast_to(np.asarray(kb, float), (len(loop.points), 2))
    rt = JACOBIAN_RTOL
    s = scale_at(loop, lam, kb, velocity_cutoff_hz, rtol=rt, guess=guess)
    h = JACOBIAN_STEP
    up, dn = math.exp(h), math.exp(-h)
    d_lam = np.zeros_like(lam)
    d_kb = np.zeros_like(kb)
    for a in range(2):
        for arr, out in ((lam, d_lam), (kb, d_kb)):
            p, m = arr.copy(), arr.copy()
            p[:, a] *= up
            m[:, a] *= dn
            args_p = (p, kb) if arr is lam else (lam, p)
            args_m = (m, kb) if arr is lam else (lam, m)
            out[:, a] = (
                scale_at(loop, *args_p, velocity_cutoff_hz, guess=s, rtol=rt)
                - scale_at(loop, *args_m, velocity_cutoff_hz, guess=s, rtol=rt)
            ) / (2 * h)
    d_fc = (
        scale_at(loop, lam, kb, velocity_cutoff_hz * up, guess=s, rtol=rt)
        - scale_at(loop, lam, kb, velocity_cutoff_hz * dn, guess=s, rtol=rt)
    ) / (2 * h)
    return s, d_lam, d_kb, d_fc


def beta_scale(
    model: RobotParams, gains: SMCGains, points: Any, *, sample_period: float, velocity_cutoff_hz: float
) -> np.ndarray:
    """s* (n,) at each of ``points`` (n, 2) [m] for constant ``gains``: the sampled loop of the β limit
    (:func:`beta_assumptions`) stays stable while every slope β_a is scaled by at most s* (β_a·s* is the
    per-axis limit)."""
    import numpy as np

    loop = loop_at_points(model, points, sample_period)
    lam = np.broadcast_to(np.asarray(gains.lam, float), (2,))
    kb = np.broadcast_to(np.asarray(gains.k, float) * np.asarray(gains.beta, float), (2,))
    return scale_at(loop, lam[None, :], kb[None, :], velocity_cutoff_hz)


@dataclass(frozen=True)
class BetaLimit:
    """The β limit of constant gains (module docstring): ``beta_max`` (2,) [s/m] per axis = s*·β, ``scale``
    s*,
    the ``worst_point`` [m] where s* is least, the number of ``points`` and the assumptions' T and f_c."""

    beta_max: tuple[float, float]
    scale: float
    worst_point: tuple[float, float]
    points: int
    sample_period: float
    velocity_cutoff_hz: float

    @property
    def bound(self) -> tuple[float, float]:
        """(1 − :data:`BETA_MARGIN`)·β_max [s/m]: the envelope's bound on β."""
        return tuple((1.0 - BETA_MARGIN) * b for b in self.beta_max)  # type: ignore[return-value]

    def line(self) -> str:
        """The one-line statement every command prints."""
        bm = ", ".join(f"{v:.1f}" for v in self.beta_max)
        return (
            f"β limit {bm} s/m (no computation delay, the filtered velocity at "
            f"{self.velocity_cutoff_hz:g} Hz, the controller's model as the plant, least over {self.points} "
            f"poses of the region at ({self.worst_point[0]:.3f}, {self.worst_point[1]:.3f}) m; bound with "
            f"the {BETA_MARGIN:g} margin {', '.join(f'{v:.1f}' for v in self.bound)} s/m)"
        )

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> BetaLimit:
        """The limit :meth:`to_dict` wrote (e.g. read back from a command's JSON)."""
        a = d["beta_limit_assumptions"]
        return cls(
            tuple(float(v) for v in d["beta_max_s_per_m"]),
            float(d["beta_scale"]),  # type: ignore[arg-type]
            tuple(float(v) for v in d["worst_point_m"]),
            int(d["points"]),  # type: ignore[arg-type]
            float(a["sample_period_s"]),
            float(a["velocity_cutoff_hz"]),
        )

    def to_dict(self) -> dict[str, Any]:
        """``beta_max_s_per_m``, ``beta_bound_s_per_m``, ``beta_scale``, ``worst_point_m``, ``points`` and
        ``beta_limit_assumptions``: the keys every command writes."""
        return {
            "beta_max_s_per_m": [float(v) for v in self.beta_max],
            "beta_bound_s_per_m": [float(v) for v in self.bound],
            "beta_scale": float(self.scale),
            "worst_point_m": [float(v) for v in self.worst_point],
            "points": int(self.points),
            "beta_limit_assumptions": beta_assumptions(self.sample_period, self.velocity_cutoff_hz),
        }


def beta_points(region: Region, target: Sequence[float] | None) -> np.ndarray:
    """(n, 2) [m]: the nodes of the :data:`BETA_GRID_M` grid inside ``region`` and the target (first)."""
    import numpy as np

    grid = region.sample_points(BETA_GRID_M, boundary=False)
    if target is None:
        return grid
    return np.concatenate([np.asarray(target, float).reshape(1, 2), grid.reshape(-1, 2)])


def beta_limit(
    model: RobotParams, gains: SMCGains, points: Any, *, sample_period: float, velocity_cutoff_hz: float
) -> BetaLimit:
    """**The** β limit of constant ``gains`` for the controller's ``model`` over ``points`` (n, 2) [m] (e.g.
    :func:`beta_points` of the region and the target): the assumptions of :func:`beta_assumptions`."""
    import numpy as np

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if not len(pts):
        raise InvalidInputError("beta_limit: no points (the region holds no grid node)")
    s = beta_scale(model, gains, pts, sample_period=sample_period, velocity_cutoff_hz=velocity_cutoff_hz)
    i = int(np.argmin(s))
    beta = np.broadcast_to(np.asarray(gains.beta, float), (2,))
    return BetaLimit(
        tuple(float(v) for v in s[i] * beta),
        float(s[i]),
        (float(pts[i, 0]), float(pts[i, 1])),
        len(pts),
        float(sample_period),
        float(velocity_cutoff_hz),
    )  # type: ignore[arg-type]


# --------------------------------------------------------------------------- gain bounds


def lambda_max(velocity_cutoff_hz: float, sample_period: float) -> float:
    """Λ_max [1/s] = min(LAM_CUTOFF_FRACTION·2π·f_c, LAM_T_MAX/T): the bound on Λ (:data:`BOUNDS` ``lam``)."""
    return min(
        LAM_CUTOFF_FRACTION * 2.0 * math.pi * float(velocity_cutoff_hz), LAM_T_MAX / float(sample_period)
    )


def torque_reserve(rig: Rig, points: Any) -> float:
    """min over ``points`` (n, 2) [m] of min_i τ̄_i/‖P_i(q)‖ [N] (:data:`BOUNDS` ``k``): the largest switching
    force deliverable in every direction at every point with the torques the controller may command."""
    import numpy as np

    d = rig.drive
    full_scale = float(d.dac_range_v) * np.asarray(d.torque_per_volt, float)
    tau = np.minimum(np.asarray(rig.limits.torque_nm, float), full_scale)
    pts = np.ascontiguousarray(np.asarray(points, float).reshape(-1, 2))
    key = geometry_key(rig.robot) + hashlib.sha256(pts.tobytes()).hexdigest()
    if key not in _ROW_NORMS:  # the distribution depends on the geometry only: cached per (geometry, points)
        if len(_ROW_NORMS) >= 16:
            _ROW_NORMS.pop(next(iter(_ROW_NORMS)))
        _ROW_NORMS[key] = np.linalg.norm(_min_norm_columns(rig.robot, pts), axis=-1)  # (n, 3) N·m per N
    return float(np.min(tau[None, :] / _ROW_NORMS[key]))


_ROW_NORMS: dict[str, Any] = {}
_MIN_NORM_COLUMNS: Any = None


def _min_norm_columns(robot: RobotParams, points: np.ndarray) -> np.ndarray:
    """The minimum-norm distribution (17)–(18) as a matrix at each of ``points`` (n, 2) [m]: (n, 3, 2), column
    a the joint torques [N·m] that deliver a unit task force [N] along axis a.  Padded to a power of two so
    that the jitted map compiles for few shapes."""
    global _MIN_NORM_COLUMNS
    import jax
    import jax.numpy as jnp
    import numpy as np

    from . import model_jax as mj

    if _MIN_NORM_COLUMNS is None:

        def cols(p: RobotParams, q: Any) -> Any:
            jac = mj.jacobian_active(p, q)
            return jnp.stack(
                [
                    mj.min_norm_distribution(jac, jnp.array([1.0, 0.0])),
                    mj.min_norm_distribution(jac, jnp.array([0.0, 1.0])),
                ],
                axis=-1,
            )

        _MIN_NORM_COLUMNS = jax.jit(jax.vmap(cols, in_axes=(None, 0)))
    n = len(points)
    size = 1 << max(6, (n - 1).bit_length())
    padded = np.concatenate([points, np.repeat(points[:1], size - n, axis=0)])
    return np.asarray(_MIN_NORM_COLUMNS(robot, jnp.asarray(padded)))[:n]


def geometry_key(robot: RobotParams) -> str:
    """What the singularity margins of ``robot`` depend on — the bases, the link lengths, the working mode —
    as
    a cache key (the masses and inertias do not move a singularity)."""
    d = robot.to_dict()
    return json.dumps(
        {k: d[k] for k in ("base_positions", "proximal_length", "distal_length", "working_mode")},
        sort_keys=True,
    )


def default_region(robot: RobotParams, eps_sin: float = 0.3, eps_u: float = 0.3) -> Region:
    """The region an export uses by default: the certified singularity-free cells of ``robot`` at margins
    (ε₁, ε₂) (:func:`redpar.deploy.region.certified_cells`), cached per geometry."""
    from .deploy.region import certified_cells

    key = (geometry_key(robot), float(eps_sin), float(eps_u))
    if key not in _REGIONS:
        _REGIONS[key] = certified_cells(robot, eps_sin, eps_u)
    return _REGIONS[key]


_REGIONS: dict[tuple[str, float, float], Any] = {}
#: :func:`_region`'s result per (geometry, region, margins): the containment check samples the region every
#: half finest cell, and nothing in it depends on the gains, the drives or the masses.
_REGION_CHECKS: dict[str, tuple[Any, bool, tuple[Violation, ...]]] = {}


def default_target(robot: RobotParams, region: Region) -> tuple[float, float]:
    """The target an export uses unless told otherwise: :data:`redpar.spec.DEFAULT_TARGET` (the paper's SMC
    target) when ``region`` holds it, else the node of the region's β grid nearest the base centroid."""
    import numpy as np

    from .spec import DEFAULT_TARGET

    if region.contains(*DEFAULT_TARGET):
        return DEFAULT_TARGET
    pts = beta_points(region, None)
    if not len(pts):
        return DEFAULT_TARGET  # the envelope names the empty region
    c = np.asarray(robot.base_positions, float).mean(axis=0)
    p = pts[int(np.argmin(np.sum((pts - c) ** 2, axis=1)))]
    return float(p[0]), float(p[1])


def clip_region(region: Region, lo: Sequence[float], hi: Sequence[float]) -> Region:
    """A ``cells`` region restricted to the box [lo, hi] [m] (e.g. a gain schedule's domain: outside it the
    schedule defines no gains): each cell intersected with the box shrunk inwards to the region's grid
    (``grid_m``), so that a coarse cell across the box's edge keeps its part inside (a sub-rectangle of a
    certified cell is certified) and the clipped edge lies less than one grid step inside the box; any other
    shape, or a box that keeps no cell, is returned as it is (the envelope then names what is wrong)."""
    import numpy as np

    from .deploy.region import Region

    if region.shape != "cells":
        return region
    c = np.asarray(region.params["cells_m"], float)
    h = float(region.params["grid_m"])
    ox, oy = float(c[:, 0].min()), float(c[:, 1].min())
    tol = 1e-9
    # the box's edges on the cells' grid (origin ox, oy; step h), rounded inwards
    # (never past the box by a rounding: the grid test of the region tolerates 1e-6 of a step)
    bx0 = max(ox + h * math.ceil((float(lo[0]) - ox) / h - tol), float(lo[0]))
    by0 = max(oy + h * math.ceil((float(lo[1]) - oy) / h - tol), float(lo[1]))
    bx1 = min(ox + h * math.floor((float(hi[0]) - ox) / h + tol), float(hi[0]))
    by1 = min(oy + h * math.floor((float(hi[1]) - oy) / h + tol), float(hi[1]))
    cut = np.stack([np.maximum(c[:, 0], bx0), np.maximum(c[:, 1], by0),
                    np.minimum(c[:, 2], bx1), np.minimum(c[:, 3], by1)], axis=1)
    keep = (cut[:, 2] - cut[:, 0] > 0.5 * h) & (cut[:, 3] - cut[:, 1] > 0.5 * h)
    if not np.any(keep) or (np.all(keep) and np.array_equal(cut, c)):
        return region
    return Region(
        shape="cells",
        params={**dict(region.params), "cells_m": cut[keep].tolist()},
        description=f"{region.description}, within x [{lo[0]:.4g}, {hi[0]:.4g}], y [{lo[1]:.4g}, "
        f"{hi[1]:.4g}] m",
        margins=dict(region.margins),
        source=region.source,
    )


# --------------------------------------------------------------------------- the checks


class _Found:
    """The violations and bounds one check collects (the steps below add to it)."""

    def __init__(self) -> None:
        self.violations: list[Violation] = []
        self.bounds: dict[str, tuple[Any, Any]] = {}

    def add(self, name: str, msg: str, hard: bool = False) -> None:
        if not hard and any(v.field == name and v.hard for v in self.violations):
            return  # beyond its hard cap already: the soft bound adds nothing
        self.violations.append(Violation(name, f"{name}: {msg}", hard))


def physical_violations(robot: RobotParams, drive: Any, counter_bits: int = 24) -> list[Violation]:
    """The robot's, the drives' and the counters' values outside their physically sensible ranges
    (:data:`PHYSICAL_RANGES`; hard violations, one per field) — checked first, before anything is computed
    with them, so that an absurd model is a named refusal and never a cascade of NumPy warnings."""
    found = _Found()
    with _quiet():
        _physical(robot, drive, counter_bits, found)
    return found.violations


def _physical(robot: RobotParams, drive: Any, counter_bits: int, found: _Found) -> None:
    import numpy as np

    for name, (lo, hi, what) in PHYSICAL_RANGES.items():
        part, key = name.split(".", 1)
        if part == "robot":
            value = getattr(robot, key)
        elif part == "drive":
            value = getattr(drive, key)
        else:
            value = counter_bits
        v = np.asarray(value, dtype=float)
        if not (np.all(np.isfinite(v)) and np.all(v >= lo) and np.all(v <= hi)):
            found.add(name, f"{_fmt(v.ravel())} is outside [{lo:g}, {hi:g}] ({what})", hard=True)


def _hard_caps(rig: Rig, found: _Found) -> None:
    """The mechanisms' hard caps (:data:`HARD_CAPS`): a watchdog and a staleness trip that act within a
    second, trip limits that can trip.  Checked before the soft bounds: nothing overrides them."""
    lim, period = rig.limits, rig.sample_period
    values = {
        "limits.watchdog_s": lim.watchdog_s,
        "limits.stale_after_s": lim.stale_after_s,
        "limits.task_speed_m_s": lim.task_speed_m_s,
        "limits.closure_residual_m": lim.closure_residual_m,
        "limits.min_sin_alpha": lim.min_sin_alpha,
    }
    units = {
        "limits.watchdog_s": " s",
        "limits.stale_after_s": " s",
        "limits.task_speed_m_s": " m/s",
        "limits.closure_residual_m": " m",
        "limits.min_sin_alpha": "",
    }
    for name, v in values.items():
        lo, hi = HARD_CAPS[name]
        if not (math.isfinite(v) and lo <= v <= hi):
            u = units[name]
            found.add(
                name,
                f"{_fmt(v)}{u} is beyond the hard cap [{lo:g}, {hi:g}]{u} (a mechanism's own limit, "
                "never overridden)",
                hard=True,
            )
    span = lim.max_stale_reads * period
    if not (math.isfinite(span) and span <= HARD_CAPS["limits.max_stale_reads_s"][1]):
        found.add(
            "limits.max_stale_reads",
            f"{lim.max_stale_reads} stale reads span {_fmt(span)} s, beyond the "
            "hard cap of 1 s (never overridden)",
            hard=True,
        )
    top = max(lim.torque_nm)
    if not (math.isfinite(top) and top <= HARD_CAPS["limits.torque_nm"][1]):
        found.add(
            "limits.torque_nm",
            f"{_fmt(list(lim.torque_nm))} N·m is beyond the hard cap "
            f"{HARD_CAPS['limits.torque_nm'][1]:g} N·m",
            hard=True,
        )


def _timing(rig: Rig, found: _Found) -> None:
    """The watchdog, staleness, speed and closure limits against T and each other (closed form)."""
    lim, period = rig.limits, rig.sample_period
    wd_lo = max(WATCHDOG_MIN_S, WATCHDOG_MIN_PERIODS * period)
    found.bounds["limits.watchdog_s"] = (wd_lo, WATCHDOG_MAX_S)
    stale_hi = min(lim.watchdog_s, WATCHDOG_MAX_S)
    found.bounds["limits.stale_after_s"] = (period, stale_hi)
    found.bounds["limits.max_stale_reads"] = (1, int(min(lim.watchdog_s, 1.0) / period * (1 + 1e-12)))
    if not (wd_lo <= lim.watchdog_s <= WATCHDOG_MAX_S):
        found.add(
            "limits.watchdog_s",
            f"{_fmt(lim.watchdog_s)} s is outside [{_fmt(wd_lo)}, {_fmt(WATCHDOG_MAX_S)}] s "
            f"(at least {WATCHDOG_MIN_S * 1e3:g} ms and {WATCHDOG_MIN_PERIODS} sample periods, at most "
            f"{WATCHDOG_MAX_S * 1e3:g} ms)",
        )
    if not (period <= lim.stale_after_s <= stale_hi):
        found.add(
            "limits.stale_after_s",
            f"{_fmt(lim.stale_after_s)} s is outside [{_fmt(period)}, "
            f"{_fmt(stale_hi)}] s (one sample period to the watchdog timeout, at most "
            f"{WATCHDOG_MAX_S * 1e3:g} ms)",
        )
    if lim.max_stale_reads * period > lim.watchdog_s * (1 + 1e-12):
        found.add(
            "limits.max_stale_reads",
            f"{lim.max_stale_reads} stale reads span "
            f"{_fmt(lim.max_stale_reads * period)} s > the watchdog timeout {_fmt(lim.watchdog_s)} s (at "
            f"most {int(lim.watchdog_s / period + 1e-9)} at T = {_fmt(period)} s)",
        )
    v_max = SPEED_STEP_MAX_M / period
    found.bounds["limits.task_speed_m_s"] = (None, v_max)
    if lim.task_speed_m_s > v_max:
        found.add(
            "limits.task_speed_m_s",
            f"{_fmt(lim.task_speed_m_s)} m/s > {_fmt(v_max)} m/s "
            f"({SPEED_STEP_MAX_M * 1e3:g} mm per sample period)",
        )
    enc_step = 2.0 * math.pi / (float(rig.drive.encoder_cpr) * float(rig.drive.gear_ratio))
    res_lo = float(rig.robot.proximal_length) * enc_step
    found.bounds["limits.closure_residual_m"] = (res_lo, CLOSURE_MAX_M)
    if not (res_lo <= lim.closure_residual_m <= CLOSURE_MAX_M):
        found.add(
            "limits.closure_residual_m",
            f"{_fmt(lim.closure_residual_m)} m is outside [{_fmt(res_lo)}, "
            f"{_fmt(CLOSURE_MAX_M)}] m (one encoder count at the elbow, l1·2π/(cpr·N), to "
            f"{CLOSURE_MAX_M * 1e3:g} mm)",
        )


def _region_margins(region: Region) -> tuple[float, float]:
    m = {**DEFAULT_REGION_MARGINS, **{k: float(v) for k, v in region.margins.items()}}
    return float(m["min_sin_alpha"]), float(m["min_sigma_min_u"])


def _region(rig: Rig, found: _Found) -> tuple[Region | None, bool]:
    """The region inside the certified region at its margins, and the singularity trip at that margin;
    returns (the certified region or None, whether the region lies inside it).  The containment is cached
    per (geometry, region)."""
    region, lim = rig.region, rig.limits
    eps_sin, _ = _region_margins(region)
    found.bounds["limits.min_sin_alpha"] = (eps_sin, None)
    if lim.min_sin_alpha < eps_sin:
        found.add(
            "limits.min_sin_alpha",
            f"{_fmt(lim.min_sin_alpha)} < the region's certified margin min|sin α| ≥ {_fmt(eps_sin)}",
        )
    key = hashlib.sha256(
        (geometry_key(rig.robot) + json.dumps(region.to_dict(), sort_keys=True)).encode()
    ).hexdigest()
    if key not in _REGION_CHECKS:
        if len(_REGION_CHECKS) >= 64:
            _REGION_CHECKS.pop(next(iter(_REGION_CHECKS)))
        sub = _Found()
        cert, ok = _region_containment(rig, sub)
        _REGION_CHECKS[key] = (cert, ok, tuple(sub.violations))
    cert, ok, found_here = _REGION_CHECKS[key]
    found.violations.extend(found_here)
    return cert, ok


def _region_containment(rig: Rig, found: _Found) -> tuple[Region | None, bool]:
    """The region's margins in verify's range and its points inside the certified region at them."""
    from .verify.singularity import DEFAULT_EPS_SIN, DEFAULT_EPS_U

    region = rig.region
    eps_sin, eps_u = _region_margins(region)
    if not (DEFAULT_EPS_SIN <= eps_sin < 1.0 and DEFAULT_EPS_U <= eps_u < 1.0):
        found.add(
            "region",
            f"its margins min|sin α| ≥ {_fmt(eps_sin)}, σ_min(U) ≥ {_fmt(eps_u)} are outside "
            f"[{_fmt(DEFAULT_EPS_SIN)}, 1) × [{_fmt(DEFAULT_EPS_U)}, 1) (redpar verify's thresholds)",
        )
        return None, False
    try:
        cert = default_region(rig.robot, eps_sin, eps_u)
    except RedparError as exc:
        found.add("region", f"no certified region at its margins ({exc})")
        return None, False
    rb, cb, tol = region.bounds(), cert.bounds(), 1e-9
    if rb[0] < cb[0] - tol or rb[1] < cb[1] - tol or rb[2] > cb[2] + tol or rb[3] > cb[3] + tol:
        found.add(
            "region",
            f"{region.shape} region spans x [{_fmt(rb[0])}, {_fmt(rb[2])}], y [{_fmt(rb[1])}, "
            f"{_fmt(rb[3])}] m, beyond the certified region (x [{_fmt(cb[0])}, {_fmt(cb[2])}], y "
            f"[{_fmt(cb[1])}, {_fmt(cb[3])}] m; min|sin α| ≥ {_fmt(eps_sin)}, σ_min(U) ≥ {_fmt(eps_u)})",
        )
        return cert, False
    step = 0.5 * float(cert.params["grid_m"])
    pts = region.sample_points(step)
    out = pts[~cert.contains_many(pts)]
    if len(out):
        found.add(
            "region",
            f"{len(out)} of {len(pts)} points sampled every {_fmt(step)} m leave the certified "
            f"region (min|sin α| ≥ {_fmt(eps_sin)}, σ_min(U) ≥ {_fmt(eps_u)}), e.g. {_fmt(out[0])} m",
        )
        return cert, False
    return cert, True


def _rig_checks(rig: Rig, found: _Found) -> tuple[Region | None, bool]:
    """Every row that concerns the rig alone; returns :func:`_region`'s result (None when the physical
    ranges already fail: nothing downstream is meaningful for such a model)."""
    _physical(rig.robot, rig.drive, rig.counter_bits, found)
    if found.violations:
        return None, False
    _hard_caps(rig, found)
    _timing(rig, found)
    return _region(rig, found)


def rig_violations(rig: Rig) -> list[Violation]:
    """The violations of the rows that concern the rig alone (:data:`BOUNDS` ``limits.*`` and ``region``, the
    physical ranges and the hard caps): what ``redpar excite`` checks before it runs."""
    found = _Found()
    with _quiet():
        _rig_checks(rig, found)
    return found.violations


def _gain_points(
    rig: Rig, spec: ControllerSpec, cert: Region | None, region_ok: bool
) -> tuple[np.ndarray, np.ndarray]:
    """(force points, β points) [m]: where K's torque reserve and the β limit are evaluated — the region's
    2 mm grid and boundary, and its 0.02 m grid, each with the target first (inside the certified region
    only: elsewhere the model is singular)."""
    import numpy as np

    region = rig.region
    if cert is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    if region_ok:
        force_pts = region.sample_points(FORCE_GRID_M)
        beta_pts = region.sample_points(BETA_GRID_M, boundary=False)
    else:
        force_pts = cert.sample_points(FORCE_GRID_M)
        force_pts = force_pts[region.contains_many(force_pts)] if len(force_pts) else force_pts
        beta_pts = force_pts[:: max(1, len(force_pts) // 256)]
    tx, ty = spec.target
    if cert.contains(tx, ty):
        beta_pts = np.concatenate([np.array([[tx, ty]]), beta_pts.reshape(-1, 2)])
        force_pts = np.concatenate([np.array([[tx, ty]]), force_pts.reshape(-1, 2)])
    return force_pts, beta_pts


def _estimator_and_lam(rig: Rig, spec: ControllerSpec, found: _Found) -> float:
    """The estimator's cutoff below Nyquist and Λ's bound (constant gains: checked here); returns Λ_max."""
    import numpy as np

    period, cutoff = rig.sample_period, spec.velocity_cutoff_hz
    nyquist = 0.5 / period
    found.bounds["estimator.cutoff_hz"] = (None, nyquist)
    if not (math.isfinite(cutoff) and 0 < cutoff <= nyquist):
        found.add("estimator.cutoff_hz", f"{_fmt(cutoff)} Hz > the Nyquist frequency {_fmt(nyquist)} Hz")
    lam_max = lambda_max(cutoff, period)
    found.bounds["lam"] = (None, np.full(2, lam_max))
    lam = np.broadcast_to(np.asarray(spec.gains.lam, float), (2,))
    if spec.schedule is not None:
        found.bounds["schedule.lam"] = (None, np.full(2, lam_max))
    elif np.any(lam > lam_max):
        found.add(
            "lam",
            f"Λ = {_fmt(lam)} 1/s > {_fmt(lam_max)} 1/s = min({LAM_CUTOFF_FRACTION:g}·2π·f_c, "
            f"{LAM_T_MAX:g}/T) (f_c = {_fmt(cutoff)} Hz, T = {_fmt(period)} s)",
        )
    return lam_max


def _constant_gains(
    rig: Rig, spec: ControllerSpec, force_pts: np.ndarray, beta_pts: np.ndarray, found: _Found
) -> BetaLimit | None:
    """K against the torque reserve and β against the β limit, for constant gains; returns the limit."""
    import numpy as np

    if not len(force_pts):
        found.add(
            "beta", "no pose of the region lies in the certified region: the chattering limit is undefined"
        )
        found.add("k", "no pose of the region lies in the certified region: the torque reserve is undefined")
        return None
    k = np.broadcast_to(np.asarray(spec.gains.k, float), (2,))
    beta = np.broadcast_to(np.asarray(spec.gains.beta, float), (2,))
    reserve = torque_reserve(rig, force_pts)
    found.bounds["k"] = (None, np.full(2, reserve))
    if np.any(k > reserve):
        found.add(
            "k",
            f"K = {_fmt(k)} N > {_fmt(reserve)} N, the task force the torque limits deliver in every "
            f"direction through the minimum-norm distribution at the worst of {len(force_pts)} poses "
            "of the region",
        )
    kb = k * beta
    if not np.all(np.isfinite(kb)):
        found.add(
            "beta",
            f"K·β = {_fmt(kb)} N·s/m overflows (K = {_fmt(k)} N, β = {_fmt(beta)} s/m): the "
            "switching term's gain is not a number",
        )
        return None
    lim = beta_limit(
        spec.model,
        spec.gains,
        beta_pts,
        sample_period=rig.sample_period,
        velocity_cutoff_hz=spec.velocity_cutoff_hz,
    )
    bound = np.asarray(lim.bound)
    found.bounds["beta"] = (None, bound)
    if np.any(beta > bound):
        found.add(
            "beta",
            f"β = {_fmt(beta)} s/m > (1 − {BETA_MARGIN:g})·β_max = {_fmt(bound)} s/m (β_max = "
            f"{_fmt(lim.beta_max)} s/m: {_limit_words(lim)})",
        )
    return lim


def _limit_words(lim: BetaLimit) -> str:
    return (
        f"the sampled loop's chattering limit, least over {lim.points} poses of the region at "
        f"{_fmt(lim.worst_point)} m, no computation delay, the filtered velocity at "
        f"{_fmt(lim.velocity_cutoff_hz)} Hz, the controller's model as the plant, T = "
        f"{_fmt(lim.sample_period)} s"
    )


def _schedule_gains(spec: ControllerSpec, points: np.ndarray) -> np.ndarray:
    """The schedule's gains (n, 3, 2) — Λ [1/s], K [N], β [s/m] per axis — at ``points`` (n, 2) [m], by the
    deploy side's evaluator (:meth:`~redpar.deploy.schedule_np.ScheduleTable.gains_many`, the one that lays a
    reference table's gains out)."""
    import numpy as np

    assert spec.schedule is not None
    pts = np.asarray(points, float).reshape(-1, 2)
    return spec.schedule.gains_many(pts[:, 0], pts[:, 1])


def _schedule_domain(rig: Rig, spec: ControllerSpec, boundary_pts: np.ndarray, found: _Found) -> None:
    """``schedule.domain``: the domain box covers the region (its bounding box, exact; the worst of
    ``boundary_pts`` or of the box's corners named)."""
    import numpy as np

    assert spec.schedule is not None
    lo, hi = np.asarray(spec.schedule.lo, float), np.asarray(spec.schedule.hi, float)
    rb = rig.region.bounds()
    short = max(lo[0] - rb[0], lo[1] - rb[1], rb[2] - hi[0], rb[3] - hi[1])
    if short > 1e-9:
        cand = boundary_pts if len(boundary_pts) else np.array([[rb[0], rb[1]], [rb[2], rb[3]]])
        w = int(np.argmax(np.max(np.maximum(lo[None, :] - cand, cand - hi[None, :]), axis=1)))
        found.add(
            "schedule.domain",
            f"the domain x [{_fmt(lo[0])}, {_fmt(hi[0])}], y [{_fmt(lo[1])}, {_fmt(hi[1])}] m does not "
            f"cover the region (x [{_fmt(rb[0])}, {_fmt(rb[2])}], y [{_fmt(rb[1])}, {_fmt(rb[3])}] m): "
            f"{_fmt(short)} m short, worst at {_fmt(cand[w])} m — no gains are defined for a target there",
        )


def _schedule_scale(spec: ControllerSpec, g: np.ndarray, pts: np.ndarray, period: float) -> np.ndarray:
    """s*(q) (n,) at each of ``pts`` for the schedule's gains there (each pose the loop's own target)."""
    loop = loop_at_points(spec.model, pts, period)
    return scale_at(loop, g[:, 0], g[:, 1] * g[:, 2], spec.velocity_cutoff_hz)


def _schedule_rows(
    rig: Rig, spec: ControllerSpec, beta_pts: np.ndarray, reserve: float | None, lam_max: float, found: _Found
) -> None:
    """``schedule.lam``, ``schedule.k`` and ``schedule.beta`` at the poses of ``beta_pts`` inside the domain,
    with the schedule's gains at each (the refusal names the worst pose and how many exceed)."""
    import numpy as np

    assert spec.schedule is not None
    inside = np.array([spec.schedule.contains(float(x), float(y)) for x, y in beta_pts], dtype=bool)
    pts = beta_pts[inside] if len(beta_pts) else beta_pts
    if not len(beta_pts):
        found.add(
            "schedule.beta",
            "no pose of the region lies in the certified region: the chattering limit is undefined",
        )
    elif not len(pts):
        found.add("schedule.beta", "no pose of the region's grid lies in the schedule's domain")
    if reserve is None:
        found.add(
            "schedule.k",
            "no pose of the region lies in the certified region: the torque reserve is undefined",
        )
    if not len(pts):
        return
    g = _schedule_gains(spec, pts)
    n = len(pts)

    def worst(excess: np.ndarray) -> tuple[int, int]:
        return int(np.argmax(np.max(excess, axis=1))), int(np.sum(np.any(excess > 0, axis=1)))

    for name, sym, vals, cap, unit, what in (
        ("schedule.lam", "Λ", g[:, 0], lam_max, "1/s", "the bound of lam"),
        ("schedule.k", "K", g[:, 1], reserve, "N", "the torque reserve of k"),
    ):
        if cap is not None and np.any(vals > cap):
            i, m = worst(vals / cap - 1.0)
            found.add(
                name,
                f"{sym}(q) = {_fmt(vals[i])} {unit} > {_fmt(cap)} {unit} ({what}) at q = "
                f"{_fmt(pts[i])} m, the worst of {n} poses of the region ({m} exceed)",
            )
    if not np.all(np.isfinite(g[:, 1] * g[:, 2])):
        found.add("schedule.beta", "K(q)·β(q) overflows at some pose of the region")
        return
    s = _schedule_scale(spec, g, pts, rig.sample_period)
    limit = s[:, None] * g[:, 2]
    cap_b = (1.0 - BETA_MARGIN) * limit
    if np.any(g[:, 2] > cap_b):
        ratio = np.where(cap_b > 0, g[:, 2] / np.where(cap_b > 0, cap_b, 1.0), np.inf)
        i, m = worst(ratio - 1.0)
        found.add(
            "schedule.beta",
            f"β(q) = {_fmt(g[i, 2])} s/m > (1 − {BETA_MARGIN:g})·β_max(q) = {_fmt(cap_b[i])} s/m at q = "
            f"{_fmt(pts[i])} m (β_max(q) = {_fmt(limit[i])} s/m: the sampled loop's chattering limit for "
            f"the gains at q, no computation delay, the filtered velocity at "
            f"{_fmt(spec.velocity_cutoff_hz)} Hz, T = {_fmt(rig.sample_period)} s), the worst of {n} poses "
            f"of the region ({m} exceed)",
        )


@dataclass(frozen=True)
class EnvelopeCheck:
    """The result of :func:`check`: every :class:`Violation`, the numeric ``bounds`` (field → (lower, upper),
    ``None`` for an open side; per-axis (2,) arrays for ``beta``, ``lam``, ``k``) and, for constant gains, the
    :class:`BetaLimit`."""

    violations: tuple[Violation, ...]
    bounds: Mapping[str, tuple[Any, Any]]
    beta: BetaLimit | None = None


def _check(rig: Rig, spec: ControllerSpec) -> EnvelopeCheck:
    import numpy as np

    found = _Found()
    cert, region_ok = _rig_checks(rig, found)
    if any(v.field in PHYSICAL_RANGES for v in found.violations):
        return EnvelopeCheck(tuple(found.violations), dict(found.bounds))
    tx, ty = spec.target
    if not rig.region.contains(tx, ty):
        found.add("target", f"{_fmt([tx, ty])} m lies outside the artifact's region ({rig.region.shape})")
    lam_max = _estimator_and_lam(rig, spec, found)
    force_pts, beta_pts = _gain_points(rig, spec, cert, region_ok)
    if spec.schedule is None:
        lim = _constant_gains(rig, spec, force_pts, beta_pts, found)
        if spec.task is not None:
            _task_rows(rig, spec, cert is not None, lam_max, None, found)
        return EnvelopeCheck(tuple(found.violations), dict(found.bounds), lim)
    reserve = torque_reserve(rig, force_pts) if len(force_pts) else None
    if reserve is not None:
        found.bounds["k"] = found.bounds["schedule.k"] = (None, np.full(2, reserve))
    _schedule_domain(rig, spec, force_pts if region_ok else np.zeros((0, 2)), found)
    _schedule_rows(rig, spec, beta_pts, reserve, lam_max, found)
    if spec.task is not None:
        _task_rows(rig, spec, cert is not None, lam_max, reserve, found)
    return EnvelopeCheck(tuple(found.violations), dict(found.bounds))


def task_poses(reference: Any, step: float = TASK_POSE_STEP_M, merge: float = TASK_MERGE_M) -> np.ndarray:
    """The sample indices (m,) of a task's reference (:class:`redpar.task.Reference`) where the ``task.gains``
    row is checked: the first sample of every ``step`` [m] of arc length along q_d, every segment's first and
    last sample and the last one, without the samples within ``merge`` [m] of one taken before (a repeated
    path revisits its poses; a stop holds one).  In time order."""
    import numpy as np

    q = np.asarray(reference.q, float)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(q, axis=0).T))])
    bins = np.floor(arc / step)
    keep = np.flatnonzero(np.diff(bins, prepend=-1.0) != 0.0)
    ends = [i for s in reference.segments for i in (s.start_index, s.stop_index - 1)]
    keep = np.unique(np.concatenate([keep, np.asarray(ends, dtype=np.int64), [len(q) - 1]]))
    cells = np.floor(q[keep] / merge).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    return keep[np.sort(first)]


def _task_rows(rig: Rig, spec: ControllerSpec, certified: bool, lam_max: float, reserve: float | None,
               found: _Found) -> None:
    """The task's rows (``task.*``, and ``target``: the task's start): every sample of its reference at the
    rig's period against the region with the task's margin, the speed, acceleration and feed-forward torque
    limits (:func:`redpar.task.task_violations`, the task module's pieces), the loop's speed limit, and the
    gains at :func:`task_poses`.  Each refusal names the first offending sample: its index, time, value
    and bound."""
    import numpy as np

    from .task import (
        feedforward_torque,
        first_above,
        region_clearance,
        task_regions,
        task_violations,
        torque_capacity,
    )

    task, ref = spec.task_record, spec.reference(rig.sample_period)
    assert task is not None and ref is not None
    t = ref.t

    def at(i: int) -> str:
        return f"sample {i} (t = {t[i]:.3f} s)"

    start = np.asarray(ref.start, float)
    if np.max(np.abs(np.asarray(spec.target, float) - start)) > 1e-12:
        found.add("target", f"{_fmt(spec.target)} m is not where the task starts ({_fmt(start)} m): with a "
                            "task, target_m is its reference's first point")
    regions = task_regions(task, rig.robot, rig.region)
    cap = task.region.margin_m + 0.01
    clearances = [region_clearance(r, ref.q, cap) for r in regions]
    inside = np.min(np.stack(clearances), axis=0) >= 0.0
    capacity = torque_capacity(rig.drive, rig.limits.torque_nm)
    torque = np.zeros((len(t), 3))
    if certified and np.any(inside):  # the model's torques mean something only inside the region
        # the controller's model already holds the reflected rotor inertia: the drive adds none
        torque[inside] = feedforward_torque(spec.model, rig.drive.replace(rotor_inertia=0.0),
                                            _rows(ref, inside))
    fields = {"region": "task.region", "speed": "task.speed", "accel": "task.accel", "torque": "task.torque"}
    prefix = f"{task.source}: "
    for v in task_violations(task, ref, regions, torque, capacity, clearances):
        found.add(fields[v.check], v.message.removeprefix(prefix))
    found.bounds["task.speed"] = (None, min(task.max_speed_m_s, rig.limits.task_speed_m_s))
    speed = np.hypot(*ref.qd.T)
    i = first_above(speed, rig.limits.task_speed_m_s)
    if i is not None and not any(v.field == "task.speed" for v in found.violations):
        found.add("task.speed", f"{at(i)} moves at ‖q̇‖ = {speed[i]:.4g} m/s > limits.task_speed_m_s = "
                                f"{_fmt(rig.limits.task_speed_m_s)} m/s (the loop's speed trip)")
    if not certified or not np.all(inside):
        return  # outside the region the gains' rows mean nothing (task.region names the sample)
    _task_gains(rig, spec, ref, lam_max, reserve, found)


def _rows(ref: Any, mask: np.ndarray) -> Any:
    """The samples of ``ref`` where ``mask`` holds, as :func:`redpar.task.feedforward_torque` reads them."""
    return _Rows(ref.q[mask], ref.qd[mask], ref.qdd[mask])


@dataclass(frozen=True)
class _Rows:
    """q, q̇, q̈ (n, 2) of some samples of a reference."""

    q: Any
    qd: Any
    qdd: Any

    def __len__(self) -> int:
        return len(self.q)


def _task_gains(rig: Rig, spec: ControllerSpec, ref: Any, lam_max: float, reserve: float | None,
                found: _Found) -> None:
    """``task.gains``: the gains the controller uses at each of :func:`task_poses` (constant, or the
    schedule's there) against the bounds of Λ and K and the β limit at that pose; the refusal names the
    first offending sample and how many of the poses exceed."""
    import numpy as np

    idx = task_poses(ref)
    pts = np.asarray(ref.q, float)[idx]
    t = ref.t
    n = len(idx)
    if spec.schedule is not None:
        out = [k for k, (x, y) in enumerate(pts) if not spec.schedule.contains(float(x), float(y))]
        if out:
            k = out[0]
            found.add("task.gains", f"sample {idx[k]} (t = {t[idx[k]]:.3f} s) at {_fmt(pts[k])} m lies "
                                    "outside the schedule's domain: no gains are defined there "
                                    f"({len(out)} of {n} poses)")
            return
        g = _schedule_gains(spec, pts)
    else:
        g0 = np.array([np.broadcast_to(np.asarray(v, float), (2,))
                       for v in (spec.gains.lam, spec.gains.k, spec.gains.beta)])
        g = np.repeat(g0[None], n, axis=0)
    bad: list[tuple[int, str]] = []
    for row, sym, cap, unit, what in ((0, "Λ", lam_max, "1/s", "the bound of lam"),
                                      (1, "K", reserve, "N", "the torque reserve of k")):
        if cap is None or spec.schedule is None:  # constant Λ, K: the rows lam and k
            continue
        over = np.flatnonzero(np.any(g[:, row] > cap, axis=1))
        if over.size:
            k = int(over[0])
            bad.append((k, f"{sym} = {_fmt(g[k, row])} {unit} > {_fmt(cap)} {unit} ({what}) there; "
                           f"{over.size} of {n} poses exceed"))
    if np.all(np.isfinite(g[:, 1] * g[:, 2])):
        s = _schedule_scale(spec, g, pts, rig.sample_period)
        cap_b = (1.0 - BETA_MARGIN) * s[:, None] * g[:, 2]
        over = np.flatnonzero(np.any(g[:, 2] > cap_b, axis=1))
        if over.size:
            k = int(over[0])
            bad.append((k, f"β = {_fmt(g[k, 2])} s/m > (1 − {BETA_MARGIN:g})·β_max = {_fmt(cap_b[k])} s/m "
                           f"there (the sampled loop's chattering limit for the gains there); {over.size} of "
                           f"{n} poses exceed"))
    else:
        bad.append((0, "K·β overflows"))
    if bad:
        k, what = min(bad)
        found.add("task.gains", f"sample {idx[k]} (t = {t[idx[k]]:.3f} s) at {_fmt(pts[k])} m: {what} (the "
                                f"poses every {TASK_POSE_STEP_M * 1e3:g} mm of the task's path)")


_CACHE: dict[str, EnvelopeCheck] = {}


def _key(rig: Rig, spec: ControllerSpec) -> str:
    body = {"rig": rig.to_dict(), "controller": spec.to_dict()}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=True)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def check(rig: Rig, spec: ControllerSpec) -> EnvelopeCheck:
    """Check ``spec`` on ``rig`` against every row of the envelope (module docstring; the table
    :data:`BOUNDS`).  Runs JAX and the linear analysis (export, load, tuning and verify time); cached by
    content.  NumPy's floating-point warnings are silenced: an overflow is a violation, reported by name."""
    key = _key(rig, spec)
    if key not in _CACHE:
        if len(_CACHE) >= 64:
            _CACHE.pop(next(iter(_CACHE)))
        with _quiet():
            _CACHE[key] = _check(rig, spec)
    return _CACHE[key]


def violations(rig: Rig, spec: ControllerSpec) -> list[Violation]:
    """Every value of ``spec`` on ``rig`` outside the envelope (:func:`check`)."""
    return list(check(rig, spec).violations)


def bounds(rig: Rig, spec: ControllerSpec) -> dict[str, tuple[Any, Any]]:
    """The numeric bounds (lower, upper) of each guarded field with one (:class:`EnvelopeCheck`)."""
    return dict(check(rig, spec).bounds)


def refuse(found: Iterable[Violation], allow_unsafe: Any = (), source: str = "artifact") -> tuple[str, ...]:
    """The one refusal: raise :class:`~redpar.errors.ArtifactError` (CLI exit 4) naming every violation whose
    field is not in ``allow_unsafe`` — and every hard one, which nothing allows — with its bound; return one
    warning line per violation that was allowed."""
    allowed = check_allow_unsafe(allow_unsafe)
    found = list(found)
    refused = [v for v in found if v.hard or v.field not in allowed]
    if refused:
        soft = list(dict.fromkeys(v.field for v in refused if not v.hard))
        hint = (
            (" (--allow-unsafe " + " --allow-unsafe ".join(soft) + " overrides, for experiments)")
            if soft
            else ""
        )
        raise ArtifactError(
            f"{source}: outside the safe envelope: " + "; ".join(v.message for v in refused) + hint
        )
    return tuple(f"{source}: unsafe (allowed): {v.message}" for v in found)


# --------------------------------------------------------------------------- projection


def project(rig: Rig, spec: ControllerSpec) -> tuple[ControllerSpec, tuple[str, ...]]:
    """``spec`` moved just inside the gain rows of the envelope (what the tuner ends with), and one sentence
    per change: f_c to :data:`PROJECT_KEEP` of Nyquist, Λ (or the Λ field) to that fraction of its bound, K
    to that fraction of the torque reserve, then β (or the β field, by one factor for both axes: the loop's
    stability depends on K·β only, so the limit s* scales exactly) to that fraction of (1 − BETA_MARGIN)·β_max
    over the region's grid and the target.  The rig's rows and the schedule's domain cannot be moved by
    changing gains: they are left to :func:`check`."""
    notes: list[str] = []
    with _quiet():
        spec = _project_cutoff(rig, spec, notes)
        spec = _project_lam_k(rig, spec, notes)
        spec = _project_beta(rig, spec, notes)
    return spec, tuple(notes)


def _project_cutoff(rig: Rig, spec: ControllerSpec, notes: list[str]) -> ControllerSpec:
    nyquist = 0.5 / rig.sample_period
    if spec.velocity_cutoff_hz <= nyquist:
        return spec
    new = PROJECT_KEEP * nyquist
    notes.append(
        f"f_c = {spec.velocity_cutoff_hz:.4g} Hz lowered to {new:.4g} Hz ({PROJECT_KEEP:g} of the "
        f"Nyquist frequency {nyquist:.4g} Hz)"
    )
    return replace(spec, velocity_cutoff_hz=new)


def _field_top(spec: ControllerSpec, points: np.ndarray, row: int) -> np.ndarray:
    """The largest value (2,) of gain row ``row`` (0 Λ, 1 K, 2 β) over ``points`` (the constant gains'
    without a schedule)."""
    import numpy as np

    if spec.schedule is None:
        g = spec.gains
        return np.broadcast_to(np.asarray((g.lam, g.k, g.beta)[row], float), (2,)).copy()
    inside = np.array([spec.schedule.contains(float(x), float(y)) for x, y in points], dtype=bool)
    return np.max(_schedule_gains(spec, points[inside])[:, row], axis=0)


def _scaled(spec: ControllerSpec, row: int, factor: Any) -> ControllerSpec:
    """``spec`` with gain row ``row`` multiplied by ``factor`` (2,) (a schedule: its log field shifted)."""
    import numpy as np

    from .spec import schedule_gains_at

    f = np.broadcast_to(np.asarray(factor, float), (2,))
    name = ("lam", "k", "beta")[row]
    if spec.schedule is None:
        gains = spec.gains.replace(
            **{name: np.broadcast_to(np.asarray(getattr(spec.gains, name), float), (2,)) * f}
        )
        return replace(spec, gains=gains)
    sched = spec.schedule.scaled(name, f)
    return replace(spec, schedule=sched, gains=schedule_gains_at(sched, spec.target, "controller.schedule"))


def _project_lam_k(rig: Rig, spec: ControllerSpec, notes: list[str]) -> ControllerSpec:

    cert, region_ok = _rig_checks(rig, _Found())
    force_pts, beta_pts = _gain_points(rig, spec, cert, region_ok)
    lam_cap = PROJECT_KEEP * lambda_max(spec.velocity_cutoff_hz, rig.sample_period)
    spec = _lowered(spec, 0, lam_cap, beta_pts, "1/s", "the envelope's bound", notes)
    if len(force_pts):
        k_cap = PROJECT_KEEP * torque_reserve(rig, force_pts)
        spec = _lowered(spec, 1, k_cap, beta_pts, "N", "the torque reserve", notes)
    return spec


def _lowered(spec: ControllerSpec, row: int, cap: float, points: np.ndarray, unit: str, what: str,
             notes: list[str]) -> ControllerSpec:
    """``spec`` with gain row ``row`` (0 Λ, 1 K) lowered on each axis whose largest value over ``points``
    exceeds the bound, to ``cap`` (PROJECT_KEEP of the bound), with the sentence that says so."""
    import numpy as np

    top = _field_top(spec, points, row)
    if not np.any(top > cap / PROJECT_KEEP):  # inside the bound: left as it is (the projection is idempotent)
        return spec
    f = np.where(top > cap / PROJECT_KEEP, cap / top, 1.0)
    notes.append(f"{'ΛK'[row]}{' field' if spec.schedule is not None else ''} = {np.round(top, 4).tolist()} "
                 f"{unit} lowered by the factors {np.round(f, 4).tolist()} to {PROJECT_KEEP:g} of {what} "
                 f"{cap / PROJECT_KEEP:.4g} {unit}")
    return _scaled(spec, row, f)


def _project_beta(rig: Rig, spec: ControllerSpec, notes: list[str]) -> ControllerSpec:
    import numpy as np

    cert, region_ok = _rig_checks(rig, _Found())
    _, pts = _gain_points(rig, spec, cert, region_ok)
    if not len(pts):
        return spec
    if spec.schedule is None:
        g = np.array(
            [
                [
                    np.broadcast_to(np.asarray(v, float), (2,))
                    for v in (spec.gains.lam, spec.gains.k, spec.gains.beta)
                ]
            ]
        )
        g = np.repeat(g, len(pts), axis=0)
    else:
        pts = pts[np.array([spec.schedule.contains(float(x), float(y)) for x, y in pts], dtype=bool)]
        if not len(pts):
            return spec
        g = _schedule_gains(spec, pts)
    s = _schedule_scale(spec, g, pts, rig.sample_period)
    if float(np.min(s)) * (1.0 - BETA_MARGIN) >= 1.0:  # inside the bound: left as it is (idempotent)
        return spec
    need = float(np.min(s)) * (1.0 - BETA_MARGIN) * PROJECT_KEEP  # puts the worst point inside
    i = int(np.argmin(s))
    notes.append(
        f"β{' field' if spec.schedule is not None else ''} lowered by the factor {need:.4g} (both axes): "
        f"β = {np.round(g[i, 2], 3).tolist()} s/m at {np.round(pts[i], 4).tolist()} m was "
        f"{1.0 / float(s[i]):.4g} of β_max there; now {PROJECT_KEEP:g} of (1 − {BETA_MARGIN:g})·β_max"
    )
    return _scaled(spec, 2, np.full(2, need))
