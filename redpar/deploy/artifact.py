"""The exported controller artifact: a versioned, schema-validated, content-hashed JSON file (no pickle).

Layout (``schema_version`` 2; :data:`ARTIFACT_SCHEMA` is the JSON Schema, validated with ``jsonschema``):

- ``schema_version`` (int), ``artifact`` (``"redpar.controller"``), ``redpar_version``, ``created_utc``.
- ``controller``: ``law`` (``"smc_tanh_eq26"``: law (26) with tanh(β·), minimum-norm distribution
  (17)–(18)), ``gains`` {``lam``, ``k``, ``beta``: per-axis lists of 2}, ``gains_source``, ``target_m``
  (2,), and optionally ``schedule``: Λ, K, β as functions of the target (the document of
  :func:`redpar.tuning.schedule.schedule_to_dict`, read by
  :func:`redpar.deploy.schedule_np.schedule_from_dict`: ``basis``, ``domain_m`` {``lo``, ``hi``},
  ``base``, ``log_scale`` {``lam``, ``k``, ``beta``: two n_x × n_y grids each}).  With a schedule,
  ``gains`` are the schedule's gains at ``target_m`` (checked on load), so a reader of constant gains sees
  what the controller uses at that target.
- ``robot``: :class:`~redpar.params.RobotParams` as a table (geometry, Table I, ``working_mode``) — the
  model the controller believes.
- ``sample_period_s``.
- ``calibration``: ``encoder`` {``gear_ratio``, ``encoder_cpr``, ``home_offset`` (3,) rad, ``encoder_sign``
  (3,), ``counter_bits``}, ``amplifier`` {``torque_per_volt`` (3,) N·m/V, ``dac_range_v``, ``dac_bits``},
  ``motor`` {``rotor_inertia``} — with ``limits.torque_nm`` and ``sample_period_s`` the
  :class:`~redpar.params.DriveParams`.
- ``estimator``: ``velocity`` (``"filtered_difference"``), ``cutoff_hz``.
- ``limits``: :class:`~redpar.deploy.safety.SafetyLimits` (torque, task speed, closure residual,
  singularity margin, staleness, watchdog).
- ``region``: the certified region / workspace guard, general form {``shape``, ``description``, ``params``,
  ``margins``, ``source``} (:class:`~redpar.deploy.region.Region`).
- ``content_hash``: {``algorithm``: ``"sha256"``, ``value``}: the SHA-256 of the canonical serialisation of
  every other field (``json.dumps(sort_keys=True, separators=(",", ":"), ensure_ascii=True,
  allow_nan=False)``; Python's float repr round-trips exactly, so the hash survives a load/save cycle).

- ``allowed_unsafe`` (optional): the envelope fields the export was told to accept (below).

Version 1 (the same layout without ``schedule``: constant gains) still loads; a schedule needs version 2.
:func:`load_artifact` refuses — with :class:`~redpar.errors.ArtifactError` (CLI exit 4) — a file that is
not JSON, fails the schema, has another ``schema_version``, whose hash does not match (tampered), whose
parameters are invalid (a schedule whose grids differ in shape, with a non-finite number, an empty domain, or
whose gains at the target are not ``gains``), that lies outside the safe envelope, or whose
geometry/calibration differs from the hardware profile.

The safe envelope
-----------------
A valid hash says the file is what was exported, not that its values are safe to run.
:func:`load_artifact` and :func:`build_artifact` (``redpar export``) check every value below; outside its
bound the artifact is refused naming the field and the bound, unless the field is named in
``allow_unsafe`` (``--allow-unsafe FIELD``, repeatable), which turns the refusal into a warning recorded
in :attr:`ControllerArtifact.allowed_unsafe` (and the run's ``summary.json``).  T is ``sample_period_s``,
f_c the estimator's ``cutoff_hz``, τ̄_i = min(``limits.torque_nm``_i, ``dac_range_v``·``torque_per_volt``_i)
the torque the controller may command.  Each entry: field — bound — reason.

- ``beta`` — β_a ≤ (1 − 0.1)·β_max,a, β_max the sampled SMC loop's stability (chattering) limit of
  :func:`redpar.verify.linear.beta_max_map` with the tuner's margin 0.1, least over a 0.02 m grid of the
  region and the target, no computation delay, the artifact's model and T — inside its boundary layer
  tanh(βs) is a high-gain loop that chatters above β_max; the deploy loop writes in the tick it reads, and
  the model without rotor inertia is the conservative plant (inertia raises the limit).
- ``lam`` — Λ_a ≤ min(½·2π·f_c, 0.1/T) — the surface s = Λe + ė is built from the filtered velocity: Λ
  well below the filter's bandwidth (≤ 27° of lag at Λ) and a surface time constant of ≥ 10 samples.
- ``k`` — K_a ≤ min over the region (2 mm grid and its boundary) of min_i τ̄_i / ‖P_i(q)‖, P(q) (3, 2) the
  minimum-norm distribution (17)–(18) — a switching force of size K is then deliverable in every direction
  at every pose of the region: the torque limit clips transients, never the switching term itself.
- ``estimator.cutoff_hz`` — f_c ≤ 1/(2T) — a filter above the Nyquist frequency does not filter.
- ``limits.task_speed_m_s`` — ≤ 2 mm / T (2 m/s at 1 kHz) — the guards run once per tick; at the limit the
  end point moves at most 2 mm (two finest certified cells) between two checks.
- ``limits.closure_residual_m`` — l1·2π/(cpr·N) ≤ r ≤ 5 mm — below one encoder count at the elbow it
  trips on quantisation; above 5 mm a slipped encoder moves the believed pose that far unnoticed.
- ``limits.min_sin_alpha`` — ≥ the region's certified margin min|sin α| — the singularity trip backs up
  the region guard exactly where the certificate ends.
- ``limits.stale_after_s`` — T ≤ s ≤ min(``limits.watchdog_s``, 200 ms) — below one period every sample
  is stale; above the watchdog timeout the watchdog acts first.
- ``limits.max_stale_reads`` — n·T ≤ ``limits.watchdog_s`` — more stale ticks than fit in one watchdog
  timeout never trip before the watchdog.
- ``limits.watchdog_s`` — max(2 ms, 3 T) ≤ w ≤ 200 ms — shorter fires on scheduler jitter and the
  watchdog's own polling (timeout/5); longer is slower than a person at the emergency stop.
- ``region`` — inside the certified singularity-free region of the robot
  (:func:`~redpar.deploy.region.certified_cells`) at the margins the region states (defaults 0.3, at
  least ``redpar verify``'s 0.1), checked every half finest cell (0.5 mm) and along its boundary — the
  model, the distribution and every bound above hold only there.
- ``target`` — inside the region — otherwise the loop trips when it arrives.

With a ``schedule`` the gains depend on the target, and the three gain rows are checked per target instead,
at every node q of the 0.02 m grid of the region and at the target, with the schedule's Λ(q), K(q), β(q)
(the gains the controller uses when q is its target); the refusal names the worst point:

- ``schedule.beta`` — β_a(q) ≤ (1 − 0.1)·β_max,a(q), β_max,a(q) the chattering limit at q for the gains at
  q (as ``beta``, one pose at a time).
- ``schedule.k`` — K_a(q) ≤ the torque reserve of ``k`` (least over the whole region: the robot travels
  through all of it towards any target).
- ``schedule.lam`` — Λ_a(q) ≤ the bound of ``lam``.
- ``schedule.domain`` — the schedule's domain box covers the region — outside it the schedule defines no
  gains, so a target there could not be set.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np

from .. import __version__
from ..errors import ArtifactError, InvalidInputError, ParameterError, RedparError
from ..gain_limits import LAM_CUTOFF_FRACTION, LAM_T_MAX
from ..params import DriveParams, RobotParams, SMCGains
from ..sim import DEFAULT_VELOCITY_CUTOFF_HZ
from .estimator import COUNTER_BITS
from .region import Region
from .safety import SafetyLimits
from .schedule_np import BASIS, DEGREE, FIELDS, ScheduleTable, schedule_from_dict

__all__ = [
    "ARTIFACT_SCHEMA",
    "BETA_MARGIN",
    "READABLE_VERSIONS",
    "SCHEMA_VERSION",
    "UNSAFE_FIELDS",
    "ControllerArtifact",
    "EnvelopeViolation",
    "HardwareProfile",
    "apply_envelope",
    "build_artifact",
    "canonical_json",
    "check_allow_unsafe",
    "content_hash",
    "envelope_bounds",
    "envelope_violations",
    "gains_from_file",
    "load_artifact",
    "save_artifact",
    "schedule_document",
]

#: Version of the artifact layout written by :func:`build_artifact` (2: an optional gain ``schedule``).
SCHEMA_VERSION = 2
#: The versions :func:`load_artifact` reads (1: constant gains only); any other is refused.
READABLE_VERSIONS: tuple[int, ...] = (1, 2)

#: The guarded fields of the safe envelope, as named by ``allow_unsafe`` / ``--allow-unsafe FIELD``.
UNSAFE_FIELDS: tuple[str, ...] = (
    "beta",
    "lam",
    "k",
    "estimator.cutoff_hz",
    "limits.task_speed_m_s",
    "limits.closure_residual_m",
    "limits.min_sin_alpha",
    "limits.stale_after_s",
    "limits.max_stale_reads",
    "limits.watchdog_s",
    "region",
    "target",
    "schedule.beta",
    "schedule.lam",
    "schedule.k",
    "schedule.domain",
)
#: Relative margin kept below the sampled loop's chattering limit: β ≤ (1 − margin)·β_max.  It is the tuner's
#: (:attr:`redpar.tuning.objective.LossWeights.beta_margin`); a test keeps the two equal.
BETA_MARGIN: float = 0.1
#: β_max is evaluated on the nodes of a grid of this side over the region (the grid of ``redpar verify``'s
#: β_max map) and at the target [m].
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
#: Margins assumed for a region that states none (those of :func:`default_region`).
DEFAULT_REGION_MARGINS: dict[str, float] = {"min_sin_alpha": 0.3, "min_sigma_min_u": 0.3}

#: The sections of an artifact that decide what the controller does (the safe envelope is a function of
#: these alone: its cache is keyed by their canonical JSON).
_SEMANTIC_SECTIONS = (
    "controller", "robot", "sample_period_s", "calibration", "estimator", "limits", "region",
)

_NUM = {"type": "number"}
_POS = {"type": "number", "exclusiveMinimum": 0}


def _vec(n: int, item: Mapping[str, Any] = _NUM) -> dict[str, Any]:
    return {"type": "array", "items": dict(item), "minItems": n, "maxItems": n}


def _obj(props: Mapping[str, Any], required: list[str] | None = None, extra: bool = False) -> dict[str, Any]:
    return {
        "type": "object",
        "properties": dict(props),
        "required": list(props) if required is None else required,
        "additionalProperties": extra,
    }


_ROBOT = _obj(
    {
        "base_positions": {"type": "array", "items": _vec(2), "minItems": 3, "maxItems": 3},
        "proximal_length": _POS,
        "distal_length": _POS,
        "proximal_mass": _vec(3, _POS),
        "proximal_com": _vec(3),
        "proximal_inertia": _vec(3, _POS),
        "distal_mass": _vec(3, _POS),
        "distal_com": _vec(3),
        "distal_inertia": _vec(3, _POS),
        "actuator_inertia": _vec(3),
        "end_effector_mass": _NUM,
        "gravity": _vec(2),
        "working_mode": _vec(3, {"enum": [-1.0, 1.0]}),
    }
)

_GRID = {  # the log-multipliers of one gain on one axis: n_x rows of n_y numbers (n >= 4)
    "type": "array",
    "minItems": DEGREE + 1,
    "items": {"type": "array", "minItems": DEGREE + 1, "items": _NUM},
}
_SCHEDULE = _obj(
    {
        "basis": {"const": BASIS},
        "domain_m": _obj({"lo": _vec(2), "hi": _vec(2)}),
        "base": _obj({f: _vec(2, _POS) for f in FIELDS}),
        "log_scale": _obj({f: _vec(2, _GRID) for f in FIELDS}),
    }
)

#: The JSON Schema (draft 2020-12) of an artifact file.
ARTIFACT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "redpar controller artifact",
    **_obj(
        {
            "schema_version": {"type": "integer"},
            "artifact": {"const": "redpar.controller"},
            "redpar_version": {"type": "string"},
            "created_utc": {"type": "string"},
            "controller": _obj(
                {
                    "law": {"const": "smc_tanh_eq26"},
                    "gains": _obj({"lam": _vec(2, _POS), "k": _vec(2, _POS), "beta": _vec(2, _POS)}),
                    "gains_source": {"type": "string"},
                    "target_m": _vec(2),
                    "schedule": _SCHEDULE,
                },
                required=["law", "gains", "gains_source", "target_m"],
            ),
            "robot": _ROBOT,
            "sample_period_s": _POS,
            "calibration": _obj(
                {
                    "encoder": _obj(
                        {
                            "gear_ratio": _POS,
                            "encoder_cpr": _POS,
                            "home_offset": _vec(3),
                            "encoder_sign": _vec(3, {"enum": [-1.0, 1.0]}),
                            "counter_bits": {"type": "integer", "minimum": 8, "maximum": 32},
                        }
                    ),
                    "amplifier": _obj(
                        {
                            "torque_per_volt": _vec(3, _POS),
                            "dac_range_v": _POS,
                            "dac_bits": {"type": "integer", "minimum": 8, "maximum": 24},
                        }
                    ),
                    "motor": _obj({"rotor_inertia": {"type": "number", "minimum": 0}}),
                }
            ),
            "estimator": _obj({"velocity": {"const": "filtered_difference"}, "cutoff_hz": _POS}),
            "limits": _obj(
                {
                    "torque_nm": _vec(3, _POS),
                    "task_speed_m_s": _POS,
                    "closure_residual_m": _POS,
                    "min_sin_alpha": {"type": "number", "minimum": 0, "exclusiveMaximum": 1},
                    "stale_after_s": _POS,
                    "max_stale_reads": {"type": "integer", "minimum": 1},
                    "watchdog_s": _POS,
                }
            ),
            "region": _obj(
                {
                    "shape": {"enum": ["disc", "box", "polygon", "cells"]},
                    "description": {"type": "string"},
                    "params": {"type": "object"},
                    "margins": {"type": "object", "additionalProperties": _NUM},
                    "source": {"type": "string"},
                }
            ),
            "allowed_unsafe": {"type": "array", "items": {"enum": list(UNSAFE_FIELDS)}, "uniqueItems": True},
            "content_hash": _obj(
                {"algorithm": {"const": "sha256"}, "value": {"type": "string", "pattern": "^[0-9a-f]{64}$"}}
            ),
        },
        required=["schema_version", "artifact", "redpar_version", "created_utc", *_SEMANTIC_SECTIONS,
                  "content_hash"],
    ),
}

_VALIDATOR = jsonschema.Draft202012Validator(ARTIFACT_SCHEMA)


def canonical_json(obj: Any) -> str:
    """The canonical serialisation the hash is taken over (sorted keys, no whitespace, no NaN)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def content_hash(doc: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of :func:`canonical_json` of ``doc`` without its ``content_hash`` field."""
    body = {k: v for k, v in doc.items() if k != "content_hash"}
    return hashlib.sha256(canonical_json(body).encode("ascii")).hexdigest()


@dataclass(frozen=True)
class HardwareProfile:
    """What the lab's hardware is: the robot's geometry and the drives' calibration.  An artifact whose
    geometry or calibration differs is refused."""

    robot: RobotParams
    drive: DriveParams

    @classmethod
    def default(cls) -> HardwareProfile:
        return cls(RobotParams.paper(), DriveParams())


@dataclass(frozen=True)
class ControllerArtifact:
    """A loaded (or freshly built) artifact: everything the deploy loop needs, validated.

    ``doc`` is the JSON document itself (with its ``content_hash``).  ``gains`` are the gains at ``target``;
    ``schedule`` (or ``None``: constant gains) gives them at any target of its domain, in plain Python
    (:meth:`~redpar.deploy.schedule_np.ScheduleTable.gains_at`)."""

    robot: RobotParams
    drive: DriveParams
    gains: SMCGains
    target: tuple[float, float]
    limits: SafetyLimits
    region: Region
    velocity_cutoff_hz: float
    counter_bits: int
    gains_source: str
    doc: Mapping[str, Any]
    #: Envelope fields whose refusal this load/build downgraded to a warning (``allow_unsafe``), sorted.
    allowed_unsafe: tuple[str, ...] = ()
    #: One line per downgraded refusal (the field, its value and the bound).
    envelope_warnings: tuple[str, ...] = ()
    #: The gain schedule (``controller.schedule``), or ``None`` for constant gains.
    schedule: ScheduleTable | None = None

    @property
    def content_hash(self) -> str:
        return str(self.doc["content_hash"]["value"])

    @property
    def sample_period(self) -> float:
        return float(self.drive.sample_period)


# --------------------------------------------------------------------------- the safe envelope


@dataclass(frozen=True)
class EnvelopeViolation:
    """A value outside the safe envelope: the field (one of :data:`UNSAFE_FIELDS`) and why."""

    field: str
    message: str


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
    a = np.atleast_1d(np.asarray(v, dtype=float))
    text = ", ".join(f"{x:.4g}" for x in a)
    return text if a.size == 1 else f"[{text}]"


def _region_margins(region: Region) -> tuple[float, float]:
    m = {**DEFAULT_REGION_MARGINS, **{k: float(v) for k, v in region.margins.items()}}
    return float(m["min_sin_alpha"]), float(m["min_sigma_min_u"])


def _certified(robot: RobotParams, eps_sin: float, eps_u: float) -> Region:
    from .region import certified_cells

    return certified_cells(robot, eps_sin, eps_u)


_MIN_NORM_COLUMNS: Any = None


def _min_norm_columns(robot: RobotParams, points: np.ndarray) -> np.ndarray:
    """The minimum-norm distribution (17)–(18) as a matrix at each of ``points`` (n, 2) [m]: (n, 3, 2),
    column a the joint torques [N·m] that deliver a unit task force [N] along axis a
    (:func:`redpar.model_jax.min_norm_distribution`).  Padded to a power of two so that the jitted map
    compiles for few shapes."""
    global _MIN_NORM_COLUMNS
    import jax
    import jax.numpy as jnp

    from .. import model_jax as mj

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


def _beta_limit(robot: RobotParams, gains: SMCGains, points: np.ndarray, sample_period: float) -> np.ndarray:
    """The per-axis chattering limit (2,) [s/m]: the slopes β_a·s with s the least factor over ``points`` by
    which β may be scaled before the sampled SMC loop loses stability.

    The loop depends on K and β only through K_aβ_a inside the boundary layer, so the gain set
    (Λ, K_aβ_a, β = 1) has the same linearisation and :func:`redpar.verify.linear.beta_max_map` on it
    returns s directly (the definition ``redpar verify`` reports as ``beta_max``).  No computation delay:
    the deploy loop writes the torque in the tick it reads the encoders; the plant is the artifact's own
    model (no extra rotor inertia, which would only raise the limit)."""
    from ..verify.linear import beta_max_map

    kb = np.asarray(gains.k, float) * np.asarray(gains.beta, float)
    equiv = SMCGains(lam=np.asarray(gains.lam, float), k=kb, beta=1.0)
    s = beta_max_map(
        robot,
        equiv,
        points,
        plant=robot,
        delay_samples=0,
        sample_period=sample_period,
        rtol=1e-5,
        beta_lo=1e-3,
        beta_hi=1e3,
    )
    return float(np.min(s)) * np.asarray(gains.beta, float)


def _schedule_of(doc: Mapping[str, Any], where: str = "controller.schedule") -> ScheduleTable | None:
    """The document's gain schedule (``controller.schedule``, validated), or ``None`` for constant gains;
    raises :class:`~redpar.errors.InvalidInputError` naming the field."""
    raw = doc["controller"].get("schedule")
    return None if raw is None else schedule_from_dict(raw, where)


def schedule_document(table: ScheduleTable) -> dict[str, Any]:
    """The ``controller.schedule`` document of a validated schedule: the layout of
    :func:`redpar.tuning.schedule.schedule_to_dict` (which the deploy layer may not import), every number a
    float, so that :func:`~redpar.deploy.schedule_np.schedule_from_dict` reads back the same table (a test
    holds the two writers equal)."""
    return {
        "basis": BASIS,
        "domain_m": {"lo": [float(v) for v in table.lo], "hi": [float(v) for v in table.hi]},
        "base": {f: [float(v) for v in getattr(table.base, f)] for f in FIELDS},
        "log_scale": {
            f: [[[float(c) for c in row] for row in table.log_scale[i][a]] for a in range(2)]
            for i, f in enumerate(FIELDS)
        },
    }


def _schedule_gains(sched: ScheduleTable, points: np.ndarray) -> np.ndarray:
    """The schedule's gains (n, 3, 2) — Λ [1/s], K [N], β [s/m] per axis — at each of ``points`` (n, 2) [m],
    by the deploy tick's own evaluator (:meth:`~redpar.deploy.schedule_np.ScheduleTable.gains_at`)."""
    out = np.empty((len(points), 3, 2))
    for i, (x, y) in enumerate(points):
        g = sched.gains_at(float(x), float(y))
        out[i] = (g.lam, g.k, g.beta)
    return out


def _schedule_beta_limit(
    robot: RobotParams, gains: np.ndarray, points: np.ndarray, sample_period: float
) -> np.ndarray:
    """The chattering limit β_max,a(q) (n, 2) [s/m] at each of ``points`` (n, 2) [m] for the gains there
    (``gains`` (n, 3, 2) as :func:`_schedule_gains`): :func:`_beta_limit` one pose at a time (each pose is
    the loop's target, as in ``redpar verify``'s β_max map)."""
    out = np.empty((len(points), 2))
    for i, (p, g) in enumerate(zip(points, gains, strict=True)):
        smc = SMCGains(lam=g[0], k=g[1], beta=g[2])
        out[i] = _beta_limit(robot, smc, p[None, :], sample_period)
    return out


def _check_schedule(
    sched: ScheduleTable,
    robot: RobotParams,
    region: Region,
    beta_pts: np.ndarray,
    boundary_pts: np.ndarray,
    lam_max: float,
    reserve: float | None,
    period: float,
    refuse: Any,
) -> None:
    """The schedule's rows of the safe envelope (module docstring): its domain covers the region
    (``schedule.domain``: the region's bounding box, exact; the worst of ``boundary_pts`` (m, 2) [m] or of
    the box's corners named); at the poses ``beta_pts`` (n, 2) [m] inside the domain, Λ(q) ≤ ``lam_max``
    (``schedule.lam``), K(q) ≤ ``reserve`` (``schedule.k``; ``None``: undefined, refused) and β(q) ≤ (1 −
    :data:`BETA_MARGIN`)·β_max(q) (``schedule.beta``).  Each refusal goes through ``refuse(field, msg)``."""
    lo, hi = np.asarray(sched.lo, float), np.asarray(sched.hi, float)
    rb = region.bounds()
    short = max(lo[0] - rb[0], lo[1] - rb[1], rb[2] - hi[0], rb[3] - hi[1])
    if short > 1e-9:
        cand = boundary_pts if len(boundary_pts) else np.array([[rb[0], rb[1]], [rb[2], rb[3]]])
        by = np.max(np.maximum(lo[None, :] - cand, cand - hi[None, :]), axis=1)
        w = int(np.argmax(by))
        refuse(
            "schedule.domain",
            f"the domain x [{_fmt(lo[0])}, {_fmt(hi[0])}], y [{_fmt(lo[1])}, {_fmt(hi[1])}] m does not cover "
            f"the region (x [{_fmt(rb[0])}, {_fmt(rb[2])}], y [{_fmt(rb[1])}, {_fmt(rb[3])}] m): "
            f"{_fmt(short)} m short, worst at {_fmt(cand[w])} m — no gains are defined for a target there",
        )
    inside = np.array([sched.contains(float(x), float(y)) for x, y in beta_pts], dtype=bool)
    pts = beta_pts[inside] if len(beta_pts) else beta_pts
    if not len(beta_pts):
        refuse("schedule.beta", "no pose of the region lies in the certified region: the chattering limit is "
                                "undefined")
    elif not len(pts):
        refuse("schedule.beta", "no pose of the region's grid lies in the schedule's domain")
    if reserve is None:
        refuse("schedule.k", "no pose of the region lies in the certified region: the torque reserve is "
                             "undefined")
    if not len(pts):
        return
    g = _schedule_gains(sched, pts)
    lam_s, k_s, beta_s = g[:, 0], g[:, 1], g[:, 2]
    n = len(pts)

    def worst(excess: np.ndarray) -> tuple[int, int]:
        return int(np.argmax(np.max(excess, axis=1))), int(np.sum(np.any(excess > 0, axis=1)))

    if np.any(lam_s > lam_max):
        i, m = worst(lam_s / lam_max - 1.0)
        refuse(
            "schedule.lam",
            f"Λ(q) = {_fmt(lam_s[i])} 1/s > {_fmt(lam_max)} 1/s (the bound of lam) at q = {_fmt(pts[i])} m, "
            f"the worst of {n} poses of the region ({m} exceed)",
        )
    if reserve is not None and np.any(k_s > reserve):
        i, m = worst(k_s / reserve - 1.0)
        refuse(
            "schedule.k",
            f"K(q) = {_fmt(k_s[i])} N > {_fmt(reserve)} N (the torque reserve of k) at q = {_fmt(pts[i])} m, "
            f"the worst of {n} poses of the region ({m} exceed)",
        )
    limit = _schedule_beta_limit(robot, g, pts, period)
    cap = (1.0 - BETA_MARGIN) * limit
    if np.any(beta_s > cap):
        ratio = np.where(cap > 0, beta_s / np.where(cap > 0, cap, 1.0), np.inf)
        i, m = worst(ratio - 1.0)
        refuse(
            "schedule.beta",
            f"β(q) = {_fmt(beta_s[i])} s/m > (1 − {BETA_MARGIN:g})·β_max(q) = {_fmt(cap[i])} s/m at "
            f"q = {_fmt(pts[i])} m (β_max(q) = {_fmt(limit[i])} s/m: the sampled loop's chattering limit "
            f"for the gains at q, no computation delay, T = {_fmt(period)} s), the worst of {n} poses of "
            f"the region ({m} exceed)",
        )


_ENVELOPE_CACHE: dict[str, tuple[list[EnvelopeViolation], dict[str, tuple[Any, Any]]]] = {}


def envelope_violations(doc: Mapping[str, Any]) -> list[EnvelopeViolation]:
    """Every value of a (schema-valid, parameter-valid) artifact document outside the safe envelope.

    The envelope (the table in the module docstring and ``docs/artifact.md``): β below the sampled
    loop's chattering limit with :data:`BETA_MARGIN`; Λ below the estimator's bandwidth and the
    sampling rate; K within the force the torque limits deliver through the minimum-norm distribution
    everywhere in the region; the estimator's cutoff below Nyquist; the speed, closure, singularity,
    staleness and watchdog limits in their ranges; the region inside the certified singularity-free
    region of the artifact's robot at the margins it states; the target inside the region.  With a
    ``controller.schedule`` the gain rows are ``schedule.beta``, ``schedule.lam``, ``schedule.k`` (per pose of
    the grid, with the schedule's gains there) and ``schedule.domain`` (the domain covers the region)
    instead of ``beta``, ``lam``, ``k``.  Runs JAX and the linear analysis (export/load time only); cached by
    content."""
    return list(_envelope_cached(doc)[0])


def envelope_bounds(doc: Mapping[str, Any]) -> dict[str, tuple[Any, Any]]:
    """The bounds (lower, upper) of each field of :data:`UNSAFE_FIELDS` with a numeric bound, for the document
    ``doc`` (per-axis (2,) arrays for ``beta``, ``lam``, ``k``; ``None`` where a side is unbounded).  With a
    schedule, ``schedule.lam`` and ``schedule.k`` (the same bounds, applied to Λ(q), K(q)) and no ``beta``:
    the chattering limit is then a bound per pose (named in the refusal)."""
    return dict(_envelope_cached(doc)[1])


def _envelope_cached(doc: Mapping[str, Any]) -> tuple[list[EnvelopeViolation], dict[str, tuple[Any, Any]]]:
    key = hashlib.sha256(
        canonical_json(
            {k: doc[k] for k in _SEMANTIC_SECTIONS}
        ).encode("ascii")
    ).hexdigest()
    if key not in _ENVELOPE_CACHE:
        if len(_ENVELOPE_CACHE) >= 64:
            _ENVELOPE_CACHE.pop(next(iter(_ENVELOPE_CACHE)))
        _ENVELOPE_CACHE[key] = _envelope(doc)
    return _ENVELOPE_CACHE[key]


def _envelope(doc: Mapping[str, Any]) -> tuple[list[EnvelopeViolation], dict[str, tuple[Any, Any]]]:
    robot = RobotParams.from_dict(doc["robot"])
    drive = _drive_from_doc(doc)
    gains = _as_gains(doc["controller"]["gains"], "controller.gains")
    sched = _schedule_of(doc)
    limits = SafetyLimits.from_dict(doc["limits"])
    region = Region.from_dict(doc["region"])
    tx, ty = (float(v) for v in doc["controller"]["target_m"])
    period = float(doc["sample_period_s"])
    cutoff = float(doc["estimator"]["cutoff_hz"])
    lam, k = np.asarray(gains.lam, float), np.asarray(gains.k, float)
    bad: list[EnvelopeViolation] = []
    bounds: dict[str, tuple[Any, Any]] = {}

    def refuse(field: str, msg: str) -> None:
        bad.append(EnvelopeViolation(field, f"{field}: {msg}"))

    # -- timing and estimator limits (closed form)
    wd_lo = max(WATCHDOG_MIN_S, WATCHDOG_MIN_PERIODS * period)
    bounds["limits.watchdog_s"] = (wd_lo, WATCHDOG_MAX_S)
    stale_hi = min(limits.watchdog_s, WATCHDOG_MAX_S)
    bounds["limits.stale_after_s"] = (period, stale_hi)
    bounds["limits.max_stale_reads"] = (1, int(limits.watchdog_s / period * (1 + 1e-12)))
    if not (wd_lo <= limits.watchdog_s <= WATCHDOG_MAX_S):
        refuse(
            "limits.watchdog_s",
            f"{_fmt(limits.watchdog_s)} s is outside [{_fmt(wd_lo)}, {_fmt(WATCHDOG_MAX_S)}] s "
            f"(at least {WATCHDOG_MIN_S * 1e3:g} ms and {WATCHDOG_MIN_PERIODS} sample periods, at most "
            f"{WATCHDOG_MAX_S * 1e3:g} ms)",
        )
    if not (period <= limits.stale_after_s <= stale_hi):
        refuse(
            "limits.stale_after_s",
            f"{_fmt(limits.stale_after_s)} s is outside [{_fmt(period)}, "
            f"{_fmt(stale_hi)}] s (one sample period to the watchdog timeout, at most "
            f"{WATCHDOG_MAX_S * 1e3:g} ms)",
        )
    if limits.max_stale_reads * period > limits.watchdog_s * (1 + 1e-12):
        refuse(
            "limits.max_stale_reads",
            f"{limits.max_stale_reads} stale reads span "
            f"{_fmt(limits.max_stale_reads * period)} s > the watchdog timeout {_fmt(limits.watchdog_s)} s "
            f"(at most {int(limits.watchdog_s / period + 1e-9)} at T = {_fmt(period)} s)",
        )
    v_max = SPEED_STEP_MAX_M / period
    bounds["limits.task_speed_m_s"] = (None, v_max)
    if limits.task_speed_m_s > v_max:
        refuse(
            "limits.task_speed_m_s",
            f"{_fmt(limits.task_speed_m_s)} m/s > {_fmt(v_max)} m/s "
            f"({SPEED_STEP_MAX_M * 1e3:g} mm per sample period)",
        )
    enc_step = 2.0 * math.pi / (float(drive.encoder_cpr) * float(drive.gear_ratio))
    res_lo = float(robot.proximal_length) * enc_step
    bounds["limits.closure_residual_m"] = (res_lo, CLOSURE_MAX_M)
    if not (res_lo <= limits.closure_residual_m <= CLOSURE_MAX_M):
        refuse(
            "limits.closure_residual_m",
            f"{_fmt(limits.closure_residual_m)} m is outside "
            f"[{_fmt(res_lo)}, {_fmt(CLOSURE_MAX_M)}] m (one encoder count at the elbow, l1·2π/(cpr·N), "
            f"to {CLOSURE_MAX_M * 1e3:g} mm)",
        )
    nyquist = 0.5 / period
    bounds["estimator.cutoff_hz"] = (None, nyquist)
    if cutoff > nyquist:
        refuse("estimator.cutoff_hz", f"{_fmt(cutoff)} Hz > the Nyquist frequency {_fmt(nyquist)} Hz")
    lam_max = min(LAM_CUTOFF_FRACTION * 2.0 * math.pi * cutoff, LAM_T_MAX / period)
    bounds["lam"] = (None, np.full(2, lam_max))
    if sched is not None:
        bounds["schedule.lam"] = (None, np.full(2, lam_max))
    elif np.any(lam > lam_max):
        refuse(
            "lam",
            f"Λ = {_fmt(lam)} 1/s > {_fmt(lam_max)} 1/s = min({LAM_CUTOFF_FRACTION:g}·2π·f_c, "
            f"{LAM_T_MAX:g}/T) (f_c = {_fmt(cutoff)} Hz, T = {_fmt(period)} s)",
        )

    # -- region, target and the certified region's margin
    eps_sin, eps_u = _region_margins(region)
    bounds["limits.min_sin_alpha"] = (eps_sin, None)
    if limits.min_sin_alpha < eps_sin:
        refuse(
            "limits.min_sin_alpha",
            f"{_fmt(limits.min_sin_alpha)} < the region's certified margin min|sin α| ≥ {_fmt(eps_sin)}",
        )
    from ..verify.singularity import DEFAULT_EPS_SIN, DEFAULT_EPS_U

    cert: Region | None = None
    if not (DEFAULT_EPS_SIN <= eps_sin < 1.0 and DEFAULT_EPS_U <= eps_u < 1.0):
        refuse(
            "region",
            f"its margins min|sin α| ≥ {_fmt(eps_sin)}, σ_min(U) ≥ {_fmt(eps_u)} are outside "
            f"[{_fmt(DEFAULT_EPS_SIN)}, 1) × [{_fmt(DEFAULT_EPS_U)}, 1) (redpar verify's thresholds)",
        )
    else:
        try:
            cert = _certified(robot, eps_sin, eps_u)
        except RedparError as exc:
            refuse("region", f"no certified region at its margins ({exc})")
    region_ok = cert is not None
    rb = region.bounds()
    cb = cert.bounds() if cert is not None else rb
    tol = 1e-9
    if cert is None:
        pass
    elif rb[0] < cb[0] - tol or rb[1] < cb[1] - tol or rb[2] > cb[2] + tol or rb[3] > cb[3] + tol:
        region_ok = False
        refuse(
            "region",
            f"{region.shape} region spans x [{_fmt(rb[0])}, {_fmt(rb[2])}], y [{_fmt(rb[1])}, "
            f"{_fmt(rb[3])}] m, beyond the certified region (x [{_fmt(cb[0])}, {_fmt(cb[2])}], "
            f"y [{_fmt(cb[1])}, {_fmt(cb[3])}] m; min|sin α| ≥ {_fmt(eps_sin)}, σ_min(U) ≥ {_fmt(eps_u)})",
        )
    elif cert is not None:
        step = 0.5 * float(cert.params["grid_m"])
        pts = region.sample_points(step)
        out = pts[~cert.contains_many(pts)]
        if len(out):
            region_ok = False
            refuse(
                "region",
                f"{len(out)} of {len(pts)} points sampled every {_fmt(step)} m leave the certified "
                f"region (min|sin α| ≥ {_fmt(eps_sin)}, σ_min(U) ≥ {_fmt(eps_u)}), e.g. {_fmt(out[0])} m",
            )
    if not region.contains(tx, ty):
        refuse("target", f"{_fmt([tx, ty])} m lies outside the artifact's region ({region.shape})")

    # -- gains against the region's poses (inside the certified region only: elsewhere the model is singular)
    if cert is None:
        force_pts = beta_pts = np.zeros((0, 2))
    elif region_ok:
        force_pts = region.sample_points(FORCE_GRID_M)
        beta_pts = region.sample_points(BETA_GRID_M, boundary=False)
    else:
        force_pts = cert.sample_points(FORCE_GRID_M)
        force_pts = force_pts[region.contains_many(force_pts)] if len(force_pts) else force_pts
        beta_pts = force_pts[:: max(1, len(force_pts) // 256)]
    target_ok = cert is not None and cert.contains(tx, ty)
    reserve: float | None = None
    if target_ok:
        beta_pts = np.concatenate([np.array([[tx, ty]]), beta_pts.reshape(-1, 2)])
        force_pts = np.concatenate([np.array([[tx, ty]]), force_pts.reshape(-1, 2)])
    if len(force_pts):
        full_scale = float(drive.dac_range_v) * np.asarray(drive.torque_per_volt, float)
        tau = np.minimum(np.asarray(limits.torque_nm, float), full_scale)
        cols = _min_norm_columns(robot, force_pts)  # (n, 3, 2)
        reserve = float(np.min(tau[None, :] / np.linalg.norm(cols, axis=-1)))
        bounds["k"] = (None, np.full(2, reserve))
    if sched is not None:
        if reserve is not None:
            bounds["schedule.k"] = (None, np.full(2, reserve))
        _check_schedule(sched, robot, region, beta_pts, force_pts if region_ok else np.zeros((0, 2)),
                        lam_max, reserve, period, refuse)
    elif len(force_pts):
        assert reserve is not None
        if np.any(k > reserve):
            refuse(
                "k",
                f"K = {_fmt(k)} N > {_fmt(reserve)} N, the task force the torque limits "
                f"{_fmt(tau)} N·m deliver in every direction through the minimum-norm distribution at the "
                f"worst of {len(force_pts)} poses of the region",
            )
        margin = BETA_MARGIN
        limit = _beta_limit(robot, gains, beta_pts, period)
        beta = np.asarray(gains.beta, float)
        bounds["beta"] = (None, (1.0 - margin) * limit)
        if np.any(beta > (1.0 - margin) * limit):
            refuse(
                "beta",
                f"β = {_fmt(beta)} s/m > (1 − {margin:g})·β_max = {_fmt((1.0 - margin) * limit)} s/m "
                f"(β_max = {_fmt(limit)} s/m: the sampled loop's chattering limit, least over "
                f"{len(beta_pts)} poses of the region, no computation delay, T = {_fmt(period)} s)",
            )
    else:
        refuse(
            "beta", "no pose of the region lies in the certified region: the chattering limit is undefined"
        )
        refuse("k", "no pose of the region lies in the certified region: the torque reserve is undefined")
    return bad, bounds


def apply_envelope(
    doc: Mapping[str, Any], allow_unsafe: Any = (), source: str = "artifact"
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Check ``doc`` against the safe envelope (:func:`envelope_violations`).  A violation of a field in
    ``allow_unsafe`` becomes a warning; any other raises :class:`~redpar.errors.ArtifactError` (CLI exit 4)
    naming every refused field and its bound.  Returns (the allowed fields, the warnings)."""
    allowed = check_allow_unsafe(allow_unsafe)
    found = envelope_violations(doc)
    refused = [v for v in found if v.field not in allowed]
    if refused:
        raise ArtifactError(
            f"{source}: outside the safe envelope: "
            + "; ".join(v.message for v in refused)
            + " (--allow-unsafe "
            + " --allow-unsafe ".join(dict.fromkeys(v.field for v in refused))
            + " overrides, for experiments)"
        )
    return allowed, tuple(f"{source}: unsafe (allowed): {v.message}" for v in found)


def _drive_from_doc(doc: Mapping[str, Any]) -> DriveParams:
    enc = doc["calibration"]["encoder"]
    amp = doc["calibration"]["amplifier"]
    return DriveParams(
        gear_ratio=enc["gear_ratio"],
        encoder_cpr=enc["encoder_cpr"],
        home_offset=enc["home_offset"],
        encoder_sign=enc["encoder_sign"],
        torque_per_volt=amp["torque_per_volt"],
        dac_range_v=amp["dac_range_v"],
        dac_bits=float(amp["dac_bits"]),
        rotor_inertia=doc["calibration"]["motor"]["rotor_inertia"],
        torque_limit=doc["limits"]["torque_nm"],
        sample_period=doc["sample_period_s"],
    )


def _as_gains(obj: Any, where: str) -> SMCGains:
    if isinstance(obj, SMCGains):
        return obj
    if not isinstance(obj, Mapping) or not {"lam", "k", "beta"} <= set(obj):
        raise ArtifactError(f"{where}: expected gains with keys lam, k, beta, got {obj!r:.200}")
    try:
        return SMCGains(lam=obj["lam"], k=obj["k"], beta=obj["beta"])
    except ParameterError as exc:
        raise ArtifactError(f"{where}: {exc}") from exc


def gains_from_file(path: str | Path) -> SMCGains:
    """Read tuned SMC gains from the tuning output: a JSON object with ``gains`` {``lam``, ``k``, ``beta``},
    each a per-axis list of 2 (a bare {``lam``, ``k``, ``beta``} object is accepted too).  Raises
    ArtifactError."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ArtifactError(f"{path}: no such gains file") from exc
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{path}: not a readable JSON gains file: {exc}") from exc
    if isinstance(data, Mapping) and "gains" in data:
        data = data["gains"]
    return _as_gains(data, str(path))


def build_artifact(
    robot: RobotParams | None = None,
    drive: DriveParams | None = None,
    gains: SMCGains | None = None,
    target: tuple[float, float] = (0.3, 0.1),
    region: Region | None = None,
    limits: SafetyLimits | None = None,
    velocity_cutoff_hz: float = DEFAULT_VELOCITY_CUTOFF_HZ,
    gains_source: str = "paper",
    created_utc: str | None = None,
    allow_unsafe: Any = (),
    schedule: Mapping[str, Any] | ScheduleTable | None = None,
) -> ControllerArtifact:
    """Assemble, hash and validate an artifact (the paper's robot, default drives and paper gains by default).

    ``schedule`` (optional): a gain schedule — its document (:func:`redpar.tuning.schedule.schedule_to_dict`,
    the ``schedule`` of ``tuned.json``) or a :class:`~redpar.deploy.schedule_np.ScheduleTable` (what
    :func:`~redpar.deploy.schedule_np.load_tuned` read) — carried as ``controller.schedule``
    (:func:`schedule_document`); ``gains`` are then the schedule's at ``target`` (a ``gains`` argument must
    be ``None``) and the envelope checks the schedule per pose of the region (module docstring).

    ``region`` defaults to :func:`default_region` (the verification package's certified region when it
    provides one, else :func:`~redpar.deploy.region.conservative_disc`); ``limits`` defaults to the drive's
    torque limits and :class:`SafetyLimits`' defaults with ``min_sin_alpha`` the region's certified margin
    and ``stale_after_s`` three sample periods.  The artifact must lie in the safe envelope (module
    docstring) except for the fields named in ``allow_unsafe`` (:data:`UNSAFE_FIELDS`; recorded in the
    document as ``allowed_unsafe``).  Raises ArtifactError (outside the envelope) or InvalidInputError (an
    unknown field name).
    """
    allowed = check_allow_unsafe(allow_unsafe)
    robot = RobotParams.paper() if robot is None else robot
    drive = DriveParams() if drive is None else drive
    sched_doc: dict[str, Any] | None = None
    if schedule is not None:
        if gains is not None:
            raise InvalidInputError("build_artifact: give gains or a schedule, not both (with a schedule the "
                                    "gains are the schedule's at the target)")
        try:
            table = (schedule if isinstance(schedule, ScheduleTable)
                     else schedule_from_dict(schedule, "controller.schedule"))
        except InvalidInputError as exc:
            raise ArtifactError(f"export: malformed artifact: {exc}") from exc
        sched_doc = schedule_document(table)
        gains = _schedule_at(table, (float(target[0]), float(target[1])), "export")
    gains = SMCGains.paper() if gains is None else gains
    region = default_region(robot) if region is None else region
    if limits is None:
        limits = SafetyLimits(
            torque_nm=tuple(np.asarray(drive.torque_limit, float).tolist()),
            min_sin_alpha=_region_margins(region)[0],
            stale_after_s=3.0 * float(drive.sample_period),
        )
    created = created_utc or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    doc: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "artifact": "redpar.controller",
        "redpar_version": __version__,
        "created_utc": created,
        "controller": {
            "law": "smc_tanh_eq26",
            "gains": {k: np.asarray(getattr(gains, k), float).tolist() for k in ("lam", "k", "beta")},
            "gains_source": str(gains_source),
            "target_m": [float(target[0]), float(target[1])],
            **({} if sched_doc is None else {"schedule": sched_doc}),
        },
        "robot": robot.to_dict(),
        "sample_period_s": float(drive.sample_period),
        "calibration": {
            "encoder": {
                "gear_ratio": float(drive.gear_ratio),
                "encoder_cpr": float(drive.encoder_cpr),
                "home_offset": np.asarray(drive.home_offset, float).tolist(),
                "encoder_sign": np.asarray(drive.encoder_sign, float).tolist(),
                "counter_bits": COUNTER_BITS,
            },
            "amplifier": {
                "torque_per_volt": np.asarray(drive.torque_per_volt, float).tolist(),
                "dac_range_v": float(drive.dac_range_v),
                "dac_bits": int(drive.dac_bits),
            },
            "motor": {"rotor_inertia": float(drive.rotor_inertia)},
        },
        "estimator": {"velocity": "filtered_difference", "cutoff_hz": float(velocity_cutoff_hz)},
        "limits": limits.to_dict(),
        "region": region.to_dict(),
    }
    if allowed:
        doc["allowed_unsafe"] = list(allowed)
    doc["content_hash"] = {"algorithm": "sha256", "value": content_hash(doc)}
    return artifact_from_doc(doc, allow_unsafe=allowed, source="export")


def default_region(robot: RobotParams, eps_sin: float = 0.3, eps_u: float = 0.3) -> Region:
    """The certified region of :func:`redpar.verify.singularity.certify_region` at margins (ε₁, ε₂) when the
    verification package is available, else the conservative workspace disc of
    :func:`~redpar.deploy.region.conservative_disc` at the same margins."""
    from .region import certified_cells, conservative_disc

    try:
        import redpar.verify.singularity  # noqa: F401
    except ImportError:
        return conservative_disc(robot, eps_sin, eps_u)
    return certified_cells(robot, eps_sin, eps_u)


def artifact_from_doc(
    doc: Mapping[str, Any],
    hardware: HardwareProfile | None = None,
    source: str = "artifact",
    allow_unsafe: Any = (),
) -> ControllerArtifact:
    """Validate a parsed document (schema version, schema, hash, parameters, safe envelope, hardware) and
    build the :class:`ControllerArtifact`.  Raises :class:`~redpar.errors.ArtifactError` naming ``source``
    and the reason; ``allow_unsafe`` (:data:`UNSAFE_FIELDS`) turns those fields' envelope refusals into
    :attr:`ControllerArtifact.envelope_warnings`.  The document's own ``allowed_unsafe`` list (what the export
    allowed) grants nothing here: the hash is no signature."""
    allowed = check_allow_unsafe(allow_unsafe)
    if not isinstance(doc, Mapping):
        raise ArtifactError(f"{source}: not a JSON object")
    ver = doc.get("schema_version")
    if isinstance(ver, bool) or ver not in READABLE_VERSIONS:
        raise ArtifactError(
            f"{source}: incompatible schema_version {ver!r}; this redpar ({__version__}) reads "
            f"schema_version {' and '.join(map(str, READABLE_VERSIONS))} only — re-export the controller"
        )
    err = jsonschema.exceptions.best_match(_VALIDATOR.iter_errors(doc))
    if err is not None:
        where = "/".join(str(p) for p in err.absolute_path) or "(top level)"
        raise ArtifactError(f"{source}: malformed artifact at {where}: {err.message}")
    if "schedule" in doc["controller"] and ver < 2:
        raise ArtifactError(f"{source}: malformed artifact at controller/schedule: a gain schedule needs "
                            f"schema_version 2, the file says {ver}")
    try:  # shapes, finiteness, the domain: before the hash, which needs finite numbers
        sched = _schedule_of(doc)
    except InvalidInputError as exc:
        raise ArtifactError(f"{source}: malformed artifact: {exc}") from exc
    want = content_hash(doc)
    if doc["content_hash"]["value"] != want:
        raise ArtifactError(
            f"{source}: content hash mismatch (file says {doc['content_hash']['value'][:12]}…, "
            f"content hashes to {want[:12]}…): the artifact was modified after export"
        )
    try:
        robot = RobotParams.from_dict(doc["robot"])
        drive = _drive_from_doc(doc)
        gains = _as_gains(doc["controller"]["gains"], f"{source}: controller.gains")
        limits = SafetyLimits.from_dict(doc["limits"])
        region = Region.from_dict(doc["region"])
    except (ParameterError, ArtifactError, TypeError, KeyError) as exc:
        raise ArtifactError(f"{source}: invalid parameters: {exc}") from exc
    target = (float(doc["controller"]["target_m"][0]), float(doc["controller"]["target_m"][1]))
    if sched is not None:
        _check_gains_at_target(sched, gains, target, source)
    allowed, warns = apply_envelope(doc, allowed, source)
    art = ControllerArtifact(
        robot=robot,
        drive=drive,
        gains=gains,
        target=target,
        limits=limits,
        region=region,
        velocity_cutoff_hz=float(doc["estimator"]["cutoff_hz"]),
        counter_bits=int(doc["calibration"]["encoder"]["counter_bits"]),
        gains_source=str(doc["controller"]["gains_source"]),
        doc=dict(doc),
        allowed_unsafe=allowed,
        envelope_warnings=warns,
        schedule=sched,
    )
    if hardware is not None:
        check_hardware(art, hardware, source)
    return art


#: ``controller.gains`` beside a schedule must equal the schedule's gains at the target to this relative
#: tolerance (the export writes them exactly; the bound leaves room for a platform's last-digit exp()).
GAINS_AT_TARGET_RTOL: float = 1e-9


def _schedule_at(sched: ScheduleTable, target: tuple[float, float], where: str) -> SMCGains:
    """The schedule's gains at ``target`` [m] as :class:`~redpar.params.SMCGains`; ArtifactError naming
    ``where`` when the schedule does not cover the target."""
    try:
        g = sched.gains_at(target[0], target[1])
    except InvalidInputError as exc:
        raise ArtifactError(f"{where}: controller.schedule: {exc} (no gains are defined there)") from exc
    return SMCGains(lam=list(g.lam), k=list(g.k), beta=list(g.beta))


def _check_gains_at_target(
    sched: ScheduleTable, gains: SMCGains, target: tuple[float, float], source: str
) -> None:
    """Refuse a document whose ``controller.gains`` are not its schedule's gains at ``target_m``: a reader
    of constant gains would run other gains than the controller."""
    want = _schedule_at(sched, target, source)
    for name in FIELDS:
        a, b = np.asarray(getattr(gains, name), float), np.asarray(getattr(want, name), float)
        if not np.allclose(a, b, rtol=GAINS_AT_TARGET_RTOL, atol=0.0):
            raise ArtifactError(
                f"{source}: invalid parameters: controller.gains.{name} = {a.tolist()} differs from the "
                f"schedule's {b.tolist()} at the target {list(target)} m (gains must be the schedule's at "
                "the target)"
            )


def _mismatch(name: str, a: Any, b: Any, tol: float = 1e-9) -> str | None:
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    if a.shape != b.shape or not np.allclose(a, b, rtol=tol, atol=tol):
        return f"{name}: artifact {a.tolist()} vs hardware {b.tolist()}"
    return None


def check_hardware(art: ControllerArtifact, hw: HardwareProfile, source: str = "artifact") -> None:
    """Refuse an artifact whose geometry, working mode or drive calibration differs from the hardware's."""
    r, d = art.robot, art.drive
    checks = [
        _mismatch("robot.base_positions", r.base_positions, hw.robot.base_positions),
        _mismatch("robot.proximal_length", r.proximal_length, hw.robot.proximal_length),
        _mismatch("robot.distal_length", r.distal_length, hw.robot.distal_length),
        _mismatch("robot.working_mode", r.working_mode, hw.robot.working_mode),
    ]
    for name in (
        "gear_ratio",
        "encoder_cpr",
        "home_offset",
        "encoder_sign",
        "torque_per_volt",
        "dac_range_v",
        "dac_bits",
        "sample_period",
    ):
        checks.append(_mismatch(f"drive.{name}", getattr(d, name), getattr(hw.drive, name)))
    bad = [c for c in checks if c is not None]
    if bad:
        raise ArtifactError(f"{source}: does not match the hardware profile: " + "; ".join(bad))
    over = [
        i for i in range(3) if art.limits.torque_nm[i] > float(np.asarray(hw.drive.torque_limit)[i]) + 1e-12
    ]
    if over:
        raise ArtifactError(
            f"{source}: limits.torque_nm {list(art.limits.torque_nm)} exceed the hardware's "
            f"torque limits {np.asarray(hw.drive.torque_limit).tolist()}"
        )


def save_artifact(art: ControllerArtifact, path: str | Path) -> Path:
    """Write the artifact's JSON (indented; the hash is over the canonical form, so the layout does not
    matter)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(art.doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-finite number {name} is not allowed")


def load_artifact(
    path: str | Path, hardware: HardwareProfile | None = None, allow_unsafe: Any = ()
) -> ControllerArtifact:
    """Read and validate an artifact file (see the module docstring); ``allow_unsafe`` as in
    :func:`artifact_from_doc`.  Raises ArtifactError, or InvalidInputError for an unknown
    ``allow_unsafe`` name."""
    allowed = check_allow_unsafe(allow_unsafe)
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise ArtifactError(f"{path}: no such artifact file") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"{path}: cannot read: {exc}") from exc
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except ValueError as exc:
        raise ArtifactError(f"{path}: not valid JSON: {exc}") from exc
    try:
        return artifact_from_doc(doc, hardware, str(path), allowed)
    except ArtifactError:
        raise
    except RedparError as exc:
        raise ArtifactError(f"{path}: {exc}") from exc
    except (ValueError, TypeError, OverflowError) as exc:
        if isinstance(exc, ArtifactError):
            raise
        raise ArtifactError(f"{path}: invalid artifact: {exc}") from exc
