"""The exported controller artifact: a versioned, schema-validated, content-hashed JSON file (no pickle).

The artifact is a codec over two records (:mod:`redpar.spec`): it writes, reads, hashes and validates
documents, and asks :mod:`redpar.envelope` whether what they describe may run.

Layout (``schema_version`` 4; :data:`ARTIFACT_SCHEMA` is the JSON Schema, validated with ``jsonschema``):

- ``schema_version`` (int), ``artifact`` (``"redpar.controller"``), ``redpar_version``, ``created_utc``.
- ``rig`` (:class:`~redpar.spec.Rig`): ``robot`` (:class:`~redpar.params.RobotParams` as a table: the robot as
  built), ``sample_period_s``, ``calibration`` {``encoder`` {``gear_ratio``, ``encoder_cpr``, ``home_offset``
  (3,) rad, ``encoder_sign`` (3,), ``counter_bits``}, ``amplifier`` {``torque_per_volt`` (3,) N·m/V,
  ``dac_range_v``, ``dac_bits``}, ``motor`` {``rotor_inertia``}}, ``limits``
  (:class:`~redpar.deploy.safety.SafetyLimits`), ``region`` (:class:`~redpar.deploy.region.Region`:
  {``shape``,
  ``description``, ``params``, ``margins``, ``source``}).
- ``controller`` (:class:`~redpar.spec.ControllerSpec`): ``law`` (``"smc_tanh_eq26"``), ``model`` (the robot
  the law evaluates: the rig's robot with N²J_m at the joints), ``gains`` {``lam``, ``k``, ``beta``: per-axis
  lists of 2}, ``gains_source``, ``target_m`` (2,), ``estimator`` {``velocity``: ``"filtered_difference"``,
  ``cutoff_hz``}, optionally ``schedule`` (the document of :func:`redpar.schedule_format.schedule_document`;
  ``gains`` are then its gains at ``target_m``, checked on load) and ``task`` (the task the controller
  follows: the ``[task]`` table of :func:`redpar.task.task_to_dict`, validated against
  :data:`redpar.task.TASK_TABLE_SCHEMA`; ``target_m`` is then where its reference starts).
- ``allowed_unsafe`` (optional): the envelope fields the export was told to accept.
- ``content_hash``: {``algorithm``: ``"sha256"``, ``value``}: the SHA-256 of the canonical serialisation of
  every other field (``json.dumps(sort_keys=True, separators=(",", ":"), ensure_ascii=True,
  allow_nan=False)``; Python's float repr round-trips exactly, so the hash survives a load/save cycle).

Versions 1 and 2 (one flat layout: ``robot``, ``sample_period_s``, ``calibration``, ``estimator``, ``limits``,
``region`` at the top, ``controller`` without ``model`` and ``estimator``; a ``schedule`` needs version 2)
still load: their controller believed the bare ``robot``, which becomes its ``model``.  Version 3 is this
layout without a task (a ``task`` needs version 4, so that a redpar that cannot follow a task refuses the
file instead of holding its target).  Files of versions 1–3 deploy as set points.
:func:`load_artifact` refuses — with :class:`~redpar.errors.ArtifactError` (CLI exit 4) — a file that is
not JSON, fails its version's schema, has another ``schema_version``, whose hash does not match (tampered),
whose parameters are invalid, that lies outside the safe envelope (:mod:`redpar.envelope`; a field named in
``allow_unsafe`` becomes a warning, a hard cap or physical range never does), or whose geometry/calibration
differs from the hardware profile.  A missing or unreadable file is
:class:`~redpar.errors.InvalidInputError` (exit 3).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np

from .. import __version__
from .. import envelope as env
from .._jsonfile import read_json
from ..errors import ArtifactError, InvalidInputError, RedparError
from ..params import DriveParams, RobotParams, SMCGains
from ..schedule_format import BASIS, DEGREE, FIELDS
from ..sim import DEFAULT_VELOCITY_CUTOFF_HZ
from ..spec import COUNTER_BITS, DEFAULT_TARGET, ESTIMATOR, LAW, ControllerSpec, Rig, default_limits
from ..task import TASK_TABLE_SCHEMA, Reference, Task
from .region import Region
from .safety import SafetyLimits
from .schedule_np import ScheduleTable, schedule_from_dict

__all__ = [
    "ARTIFACT_SCHEMA",
    "READABLE_VERSIONS",
    "SCHEMA_VERSION",
    "ControllerArtifact",
    "HardwareProfile",
    "RigRun",
    "artifact_from_doc",
    "build_artifact",
    "build_rig",
    "canonical_json",
    "check_hardware",
    "content_hash",
    "default_region",
    "gains_from_file",
    "load_artifact",
    "rig_run",
    "save_artifact",
    "with_task",
]

#: Version of the artifact layout written by :func:`build_artifact` (4: the rig and the controller spec, with
#: an optional task).
SCHEMA_VERSION = 4
#: The versions :func:`load_artifact` reads (1: constant gains; 2: an optional schedule; 3: the rig and the
#: controller spec; 4: and a task).
READABLE_VERSIONS: tuple[int, ...] = (1, 2, 3, 4)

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
_GAINS = _obj({"lam": _vec(2, _POS), "k": _vec(2, _POS), "beta": _vec(2, _POS)})
_CALIBRATION = _obj(
    {
        "encoder": _obj(
            {
                "gear_ratio": _POS,
                "encoder_cpr": _POS,
                "home_offset": _vec(3),
                "encoder_sign": _vec(3, {"enum": [-1.0, 1.0]}),
                "counter_bits": {"type": "integer", "minimum": 8, "maximum": 64},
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
)
_ESTIMATOR = _obj({"velocity": {"const": ESTIMATOR}, "cutoff_hz": _POS})
_LIMITS = _obj(
    {
        "torque_nm": _vec(3, _POS),
        "task_speed_m_s": _POS,
        "closure_residual_m": _POS,
        "min_sin_alpha": {"type": "number", "minimum": 0, "exclusiveMaximum": 1},
        "stale_after_s": _POS,
        "max_stale_reads": {"type": "integer", "minimum": 1},
        "watchdog_s": _POS,
    }
)
_REGION = _obj(
    {
        "shape": {"enum": ["disc", "box", "polygon", "cells"]},
        "description": {"type": "string"},
        "params": {"type": "object"},
        "margins": {"type": "object", "additionalProperties": _NUM},
        "source": {"type": "string"},
    }
)
_HEADER = {
    "schema_version": {"type": "integer"},
    "artifact": {"const": "redpar.controller"},
    "redpar_version": {"type": "string"},
    "created_utc": {"type": "string"},
    "allowed_unsafe": {"type": "array", "items": {"enum": list(env.UNSAFE_FIELDS)}, "uniqueItems": True},
    "content_hash": _obj(
        {"algorithm": {"const": "sha256"}, "value": {"type": "string", "pattern": "^[0-9a-f]{64}$"}}
    ),
}
_HEADER_REQUIRED = ["schema_version", "artifact", "redpar_version", "created_utc", "content_hash"]


def _document_schema(props: Mapping[str, Any], required: list[str], title: str) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        **_obj({**_HEADER, **props}, required=[*_HEADER_REQUIRED, *required]),
    }


def _layout_schema(task: Mapping[str, Any], title: str) -> dict[str, Any]:
    """The schema of the rig/controller layout (versions 3 and 4), ``task`` the controller's task entry."""
    return _document_schema(
        {
            "rig": _obj(
                {
                    "robot": _ROBOT,
                    "sample_period_s": _POS,
                    "calibration": _CALIBRATION,
                    "limits": _LIMITS,
                    "region": _REGION,
                }
            ),
            "controller": _obj(
                {
                    "law": {"const": LAW},
                    "model": _ROBOT,
                    "gains": _GAINS,
                    "gains_source": {"type": "string"},
                    "target_m": _vec(2),
                    "estimator": _ESTIMATOR,
                    "schedule": _SCHEDULE,
                    "task": dict(task),
                },
                required=["law", "model", "gains", "gains_source", "target_m", "estimator"],
            ),
        },
        ["rig", "controller"],
        title,
    )


#: The JSON Schema (draft 2020-12) of a version-4 artifact file (:data:`SCHEMA_VERSION`): ``controller.task``
#: is the task's table (:data:`redpar.task.TASK_TABLE_SCHEMA`).
ARTIFACT_SCHEMA: dict[str, Any] = _layout_schema(TASK_TABLE_SCHEMA, "redpar controller artifact")
#: The JSON Schema of version 3 (read only): the same layout, without a task.
V3_SCHEMA: dict[str, Any] = _layout_schema({"not": {}}, "redpar controller artifact (version 3)")
#: The JSON Schema of the flat layout of versions 1 and 2 (read only).
LEGACY_SCHEMA: dict[str, Any] = _document_schema(
    {
        "controller": _obj(
            {
                "law": {"const": LAW},
                "gains": _GAINS,
                "gains_source": {"type": "string"},
                "target_m": _vec(2),
                "schedule": _SCHEDULE,
            },
            required=["law", "gains", "gains_source", "target_m"],
        ),
        "robot": _ROBOT,
        "sample_period_s": _POS,
        "calibration": _CALIBRATION,
        "estimator": _ESTIMATOR,
        "limits": _LIMITS,
        "region": _REGION,
    },
    ["controller", "robot", "sample_period_s", "calibration", "estimator", "limits", "region"],
    "redpar controller artifact (versions 1 and 2)",
)
_VALIDATORS = {
    4: jsonschema.Draft202012Validator(ARTIFACT_SCHEMA),
    3: jsonschema.Draft202012Validator(V3_SCHEMA),
    1: jsonschema.Draft202012Validator(LEGACY_SCHEMA),
}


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


class _RigView:
    """What the deploy loop, the boards and the tick's estimation read of the rig of a document (``rig`` and
    ``doc`` are the subclass's fields)."""

    rig: Rig
    doc: Mapping[str, Any]

    robot = property(lambda self: self.rig.robot, doc="The robot as built (the rig's; no reflected inertia).")
    drive = property(lambda self: self.rig.drive, doc="The drives' calibration, rotor inertia and limits.")
    limits = property(lambda self: self.rig.limits, doc="The safety limits of the loop.")
    region = property(lambda self: self.rig.region, doc="The workspace region the end point may use.")
    counter_bits = property(lambda self: self.rig.counter_bits, doc="The encoder counters' width.")

    @property
    def content_hash(self) -> str:
        return str(self.doc["content_hash"]["value"])

    @property
    def sample_period(self) -> float:
        return float(self.rig.drive.sample_period)


@dataclass(frozen=True)
class ControllerArtifact(_RigView):
    """A loaded (or freshly built) artifact: the :class:`~redpar.spec.Rig`, the
    :class:`~redpar.spec.ControllerSpec` and the document they came from (``doc``, with its
    ``content_hash``), validated.  The attributes the deploy loop reads are properties of the two records:
    ``robot`` (the rig's, as built), ``model`` (the robot the law evaluates), ``drive``, ``gains`` (at
    ``target``), ``schedule`` (or ``None``), ``limits``, ``region``, ``velocity_cutoff_hz``,
    ``counter_bits``, ``sample_period``.  ``beta_limit`` is the envelope's β limit of constant gains (``None``
    for a schedule, whose limit is per pose)."""

    rig: Rig
    controller: ControllerSpec
    doc: Mapping[str, Any]
    #: Envelope fields whose refusal this load/build downgraded to a warning (``allow_unsafe``), sorted.
    allowed_unsafe: tuple[str, ...] = ()
    #: One line per downgraded refusal (the field, its value and the bound).
    envelope_warnings: tuple[str, ...] = ()
    beta_limit: env.BetaLimit | None = None

    model = property(lambda self: self.controller.model, doc="The robot the controller's law evaluates.")
    gains = property(lambda self: self.controller.gains, doc="The gains at the target.")
    target = property(lambda self: self.controller.target, doc="The set point [m].")
    schedule = property(lambda self: self.controller.schedule, doc="The gain schedule, or None.")
    velocity_cutoff_hz = property(
        lambda self: self.controller.velocity_cutoff_hz, doc="The velocity estimator's bandwidth [Hz]."
    )
    gains_source = property(lambda self: self.controller.gains_source, doc="Where the gains came from.")
    task = property(lambda self: self.controller.task_record,
                    doc="The task the controller follows (:class:`~redpar.task.Task`), or None: a set point.")

    @property
    def schema_version(self) -> int:
        return int(self.doc["schema_version"])

    def reference(self) -> Reference | None:
        """The task's reference at the rig's sample period (:func:`redpar.task.sample`, computed once), or
        ``None`` for a set point."""
        return self.controller.reference(self.sample_period)


def gains_from_file(path: str | Path) -> SMCGains:
    """The constant SMC gains of a ``tuned.json`` (:func:`redpar.tuned.load_tuned`, the one reader; a gain
    schedule's at the centre of its domain).  Raises :class:`~redpar.errors.InvalidInputError` (exit 3) for
    a missing, unreadable or invalid file."""
    from ..tuned import load_tuned

    tuned = load_tuned(path)
    return tuned.smc_gains()


def default_region(robot: RobotParams, eps_sin: float = 0.3, eps_u: float = 0.3) -> Region:
    """The region an export uses by default: :func:`redpar.envelope.default_region` (the certified cells at
    margins (ε₁, ε₂)) when the verification package is available, else the conservative workspace disc of
    :func:`~redpar.deploy.region.conservative_disc` at the same margins."""
    try:
        import redpar.verify.singularity  # noqa: F401
    except ImportError:
        from .region import conservative_disc

        return conservative_disc(robot, eps_sin, eps_u)
    return env.default_region(robot, eps_sin, eps_u)


def build_rig(
    robot: RobotParams | None = None,
    drive: DriveParams | None = None,
    region: Region | None = None,
    limits: SafetyLimits | None = None,
    counter_bits: int = COUNTER_BITS,
    allow_unsafe: Any = (),
    source: str = "rig",
) -> tuple[Rig, tuple[str, ...]]:
    """A :class:`~redpar.spec.Rig` (the paper's robot and default drives, the default region and limits of
    :func:`~redpar.spec.default_limits`), checked against the rows of the envelope that concern it alone
    (:func:`redpar.envelope.rig_violations`); returns (the rig, the warnings of the allowed fields).  Raises
    ArtifactError (outside the envelope) or InvalidInputError (an unknown ``allow_unsafe`` field)."""
    robot = RobotParams.paper() if robot is None else robot
    drive = DriveParams() if drive is None else drive
    region = default_region(robot) if region is None else region
    limits = default_limits(drive, region) if limits is None else limits
    rig = Rig(robot=robot, drive=drive, limits=limits, region=region, counter_bits=int(counter_bits))
    return rig, env.refuse(env.rig_violations(rig), allow_unsafe, source)


def build_artifact(
    robot: RobotParams | None = None,
    drive: DriveParams | None = None,
    gains: SMCGains | None = None,
    target: tuple[float, float] | None = None,
    region: Region | None = None,
    limits: SafetyLimits | None = None,
    velocity_cutoff_hz: float | None = None,
    gains_source: str = "paper",
    created_utc: str | None = None,
    allow_unsafe: Any = (),
    schedule: Mapping[str, Any] | ScheduleTable | None = None,
    model: RobotParams | None = None,
    task: Task | Mapping[str, Any] | None = None,
) -> ControllerArtifact:
    """Assemble, hash and validate an artifact (the paper's robot, default drives and paper gains by default).

    ``task`` (optional): the task the controller follows (a :class:`~redpar.task.Task` or its document,
    :func:`redpar.spec.task_document`), carried as ``controller.task``; ``target`` is then where its reference
    starts (``None``, the default, takes it; without a task ``None`` is the paper's SMC target
    :data:`redpar.spec.DEFAULT_TARGET`).  The envelope checks the task at every sample (its ``task.*`` rows).

    ``schedule`` (optional): a gain schedule — its document or a
    :class:`~redpar.deploy.schedule_np.ScheduleTable` — carried as ``controller.schedule``; ``gains`` are then
    the schedule's at ``target`` (a ``gains`` argument must be ``None``).  ``model`` defaults to the rig's
    robot
    with the drives' reflected rotor inertia (:func:`redpar.spec.controller_model`); ``velocity_cutoff_hz`` to
    :data:`redpar.sim.DEFAULT_VELOCITY_CUTOFF_HZ`.  ``region`` and ``limits`` default as in :func:`build_rig`.
    The artifact must lie in the safe envelope except for the fields named in ``allow_unsafe``
    (:data:`redpar.envelope.UNSAFE_FIELDS`; recorded in the document as ``allowed_unsafe``).  Raises
    ArtifactError (outside the envelope) or InvalidInputError (an unknown field name, gains and a schedule).
    """
    allowed = env.check_allow_unsafe(allow_unsafe)
    robot = RobotParams.paper() if robot is None else robot
    drive = DriveParams() if drive is None else drive
    region = default_region(robot) if region is None else region
    limits = default_limits(drive, region) if limits is None else limits
    rig = Rig(robot=robot, drive=drive, limits=limits, region=region)
    cutoff = DEFAULT_VELOCITY_CUTOFF_HZ if velocity_cutoff_hz is None else float(velocity_cutoff_hz)
    table = None
    if schedule is not None:
        try:
            table = (
                schedule
                if isinstance(schedule, ScheduleTable)
                else schedule_from_dict(schedule, "controller.schedule")
            )
        except InvalidInputError as exc:
            raise ArtifactError(f"export: malformed artifact: {exc}") from exc
    if target is None and task is None:
        target = DEFAULT_TARGET
    try:
        spec = ControllerSpec.build(rig, gains, target, cutoff, gains_source, table, model, task)
    except ArtifactError as exc:
        raise ArtifactError(f"export: {exc}") from exc
    return _assemble(rig, spec, allowed, created_utc)


def _assemble(rig: Rig, spec: ControllerSpec, allowed: tuple[str, ...], created_utc: str | None = None,
              source: str = "export") -> ControllerArtifact:
    """The document of ``rig`` and ``spec`` (this version's layout, hashed) validated into an artifact."""
    doc: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "artifact": "redpar.controller",
        "redpar_version": __version__,
        "created_utc": created_utc or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "rig": rig.to_dict(),
        "controller": spec.to_dict(),
    }
    if allowed:
        doc["allowed_unsafe"] = list(allowed)
    doc["content_hash"] = {"algorithm": "sha256", "value": content_hash(doc)}
    return artifact_from_doc(doc, allow_unsafe=allowed, source=source)


def with_task(art: ControllerArtifact, task: Task | Mapping[str, Any], allow_unsafe: Any = (),
              source: str = "deploy --task") -> ControllerArtifact:
    """``art``'s rig and controller (model, gains or schedule, estimator) following ``task`` instead: a new
    document of this version, hashed, and checked against the safe envelope exactly as :func:`build_artifact`
    checks an export (``redpar deploy --task``).  Its ``gains_source`` names the artifact it came from.
    Raises ArtifactError (outside the envelope, a task that does not parse)."""
    allowed = env.check_allow_unsafe(allow_unsafe)
    c = art.controller
    try:
        spec = ControllerSpec.build(art.rig, None if c.schedule is not None else c.gains, None,
                                    c.velocity_cutoff_hz, f"{c.gains_source} (artifact "
                                    f"{art.content_hash[:12]}…)", c.schedule, c.model, task)
    except ArtifactError as exc:
        raise ArtifactError(f"{source}: {exc}") from exc
    return _assemble(art.rig, spec, allowed, source=source)


@dataclass(frozen=True)
class RigRun(_RigView):
    """A run on a rig by a controller that is not the artifact's SMC (``redpar excite``'s tracker): the
    :class:`~redpar.spec.Rig`, the set point ``target`` [m] and the estimator's ``velocity_cutoff_hz``, with
    the attributes the deploy loop, the boards and the tick's estimation read of an artifact (``gains`` and
    ``schedule`` are ``None``: the run's controller brings its own law).  ``doc`` is its document — the
    ``rig`` section, ``target_m`` and ``estimator`` — and ``content_hash`` the hash of that."""

    rig: Rig
    target: tuple[float, float]
    velocity_cutoff_hz: float
    doc: Mapping[str, Any]
    envelope_warnings: tuple[str, ...] = ()
    gains = None
    schedule = None
    task = None

    def reference(self) -> None:
        """A rig run follows its own controller's reference, not a task: ``None``."""
        return None

    @property
    def model(self) -> RobotParams:
        """The rig's robot with the drives' reflected rotor inertia (the estimation's kinematics)."""
        from ..spec import controller_model

        return controller_model(self.rig.robot, self.rig.drive)


def rig_run(
    rig: Rig,
    target: tuple[float, float],
    velocity_cutoff_hz: float | None = None,
    warnings: tuple[str, ...] = (),
) -> RigRun:
    """The :class:`RigRun` of ``rig`` (checked by :func:`build_rig`) at ``target``, which must lie in the
    rig's
    region (ArtifactError otherwise), with the estimator at ``velocity_cutoff_hz`` (default the
    simulator's)."""
    tgt = (float(target[0]), float(target[1]))
    if not rig.region.contains(*tgt):
        raise ArtifactError(f"rig: target: {list(tgt)} m lies outside the rig's region ({rig.region.shape})")
    cutoff = DEFAULT_VELOCITY_CUTOFF_HZ if velocity_cutoff_hz is None else float(velocity_cutoff_hz)
    doc: dict[str, Any] = {
        "rig": rig.to_dict(),
        "target_m": list(tgt),
        "estimator": {"velocity": ESTIMATOR, "cutoff_hz": cutoff},
    }
    doc["content_hash"] = {"algorithm": "sha256", "value": content_hash(doc)}
    return RigRun(rig=rig, target=tgt, velocity_cutoff_hz=cutoff, doc=doc, envelope_warnings=warnings)


def _version(doc: Mapping[str, Any], source: str) -> int:
    ver = doc.get("schema_version")
    if isinstance(ver, bool) or ver not in READABLE_VERSIONS:
        raise ArtifactError(
            f"{source}: incompatible schema_version {ver!r}; this redpar ({__version__}) reads "
            f"schema_version "
            f"{', '.join(map(str, READABLE_VERSIONS))} only — re-export the controller"
        )
    return int(ver)  # type: ignore[arg-type]


def _validate(doc: Mapping[str, Any], ver: int, source: str) -> None:
    if ver == 3 and isinstance(doc.get("controller"), Mapping) and "task" in doc["controller"]:
        raise ArtifactError(f"{source}: malformed artifact at controller/task: a task needs schema_version "
                            "4, the file says 3 (a redpar that reads version 3 would hold its target instead "
                            "of following the task)")
    err = jsonschema.exceptions.best_match(_VALIDATORS[ver if ver >= 3 else 1].iter_errors(doc))
    if err is not None:
        where = "/".join(str(p) for p in err.absolute_path) or "(top level)"
        raise ArtifactError(f"{source}: malformed artifact at {where}: {err.message}")
    if ver == 1 and "schedule" in doc["controller"]:
        raise ArtifactError(
            f"{source}: malformed artifact at controller/schedule: a gain schedule needs "
            "schema_version 2 or later, the file says 1"
        )


def _sections(doc: Mapping[str, Any]) -> tuple[Mapping[str, Any], Mapping[str, Any]]:
    """The (``rig``, ``controller``) sections of a schema-valid document of any readable version: versions 1
    and 2 are rearranged into the version-3 layout (their controller believed the bare robot: its
    ``model``)."""
    if int(doc["schema_version"]) >= 3:
        return doc["rig"], doc["controller"]
    rig = {k: doc[k] for k in ("robot", "sample_period_s", "calibration", "limits", "region")}
    ctrl = {**doc["controller"], "model": doc["robot"], "estimator": doc["estimator"]}
    return rig, ctrl


def _records(doc: Mapping[str, Any], source: str) -> tuple[Rig, ControllerSpec]:
    rig_doc, ctrl_doc = _sections(doc)
    try:
        spec = ControllerSpec.from_dict(ctrl_doc, "controller")
    except ArtifactError as exc:
        raise ArtifactError(f"{source}: {exc}") from exc
    rig = Rig.from_dict(rig_doc, f"{source}: rig")
    bad = [
        f
        for f in ("base_positions", "proximal_length", "distal_length", "working_mode")
        if not np.allclose(getattr(spec.model, f), getattr(rig.robot, f), rtol=1e-12, atol=1e-12)
    ]
    if bad:
        raise ArtifactError(
            f"{source}: invalid parameters: controller.model differs from rig.robot in "
            f"{', '.join(bad)} (the law must see the rig's geometry)"
        )
    return rig, spec


def artifact_from_doc(
    doc: Mapping[str, Any],
    hardware: HardwareProfile | None = None,
    source: str = "artifact",
    allow_unsafe: Any = (),
) -> ControllerArtifact:
    """Validate a parsed document (schema version, schema, hash, parameters, safe envelope, hardware) and
    build the :class:`ControllerArtifact`: the document is parsed once into its two records and the envelope
    checks those.  Raises :class:`~redpar.errors.ArtifactError` naming ``source`` and the reason;
    ``allow_unsafe`` turns those fields' envelope refusals into :attr:`ControllerArtifact.envelope_warnings`.
    The document's own ``allowed_unsafe`` list (what the export allowed) grants nothing here: the hash is no
    signature."""
    allowed = env.check_allow_unsafe(allow_unsafe)
    if not isinstance(doc, Mapping):
        raise ArtifactError(f"{source}: not a JSON object")
    ver = _version(doc, source)
    _validate(doc, ver, source)
    rig, spec = _records(doc, source)  # before the hash, which needs finite numbers: a bad value is named
    want = content_hash(doc)
    if doc["content_hash"]["value"] != want:
        raise ArtifactError(
            f"{source}: content hash mismatch (file says {doc['content_hash']['value'][:12]}…, "
            f"content hashes to {want[:12]}…): the artifact was modified after export"
        )
    result = env.check(rig, spec)
    warns = env.refuse(result.violations, allowed, source)
    art = ControllerArtifact(
        rig=rig,
        controller=spec,
        doc=dict(doc),
        allowed_unsafe=allowed,
        envelope_warnings=warns,
        beta_limit=result.beta,
    )
    if hardware is not None:
        check_hardware(art, hardware, source)
    return art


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
        _mismatch(f"robot.{n}", getattr(r, n), getattr(hw.robot, n))
        for n in ("base_positions", "proximal_length", "distal_length", "working_mode")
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


def load_artifact(
    path: str | Path, hardware: HardwareProfile | None = None, allow_unsafe: Any = ()
) -> ControllerArtifact:
    """Read and validate an artifact file (module docstring); ``allow_unsafe`` as in
    :func:`artifact_from_doc`.
    Raises InvalidInputError (exit 3) for a missing or unreadable file or an unknown ``allow_unsafe`` name,
    ArtifactError (exit 4) for anything wrong with its content."""
    allowed = env.check_allow_unsafe(allow_unsafe)
    doc = read_json(path, "artifact", ArtifactError)
    try:
        return artifact_from_doc(doc, hardware, str(path), allowed)
    except ArtifactError:
        raise
    except RedparError as exc:
        raise ArtifactError(f"{path}: {exc}") from exc
    except (ValueError, TypeError, OverflowError) as exc:
        raise ArtifactError(f"{path}: invalid artifact: {exc}") from exc
