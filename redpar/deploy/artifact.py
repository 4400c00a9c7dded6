"""The exported controller artifact: a versioned, schema-validated, content-hashed JSON file (no pickle).

Layout (``schema_version`` 1; :data:`ARTIFACT_SCHEMA` is the JSON Schema, validated with ``jsonschema``):

- ``schema_version`` (int), ``artifact`` (``"redpar.controller"``), ``redpar_version``, ``created_utc``.
- ``controller``: ``law`` (``"smc_tanh_eq26"``: law (26) with tanh(β·), minimum-norm distribution
  (17)–(18)), ``gains`` {``lam``, ``k``, ``beta``: per-axis lists of 2}, ``gains_source``, ``target_m``
  (2,).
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

:func:`load_artifact` refuses — with :class:`~redpar.errors.ArtifactError` (CLI exit 4) — a file that is
not JSON, fails the schema, has another ``schema_version``, whose hash does not match (tampered), whose
parameters are invalid, whose target lies outside its region, or whose geometry/calibration differs from
the hardware profile.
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
from ..errors import ArtifactError, ParameterError, RedparError
from ..params import DriveParams, RobotParams, SMCGains
from ..sim import DEFAULT_VELOCITY_CUTOFF_HZ
from .estimator import COUNTER_BITS
from .region import Region
from .safety import SafetyLimits

__all__ = [
    "ARTIFACT_SCHEMA",
    "SCHEMA_VERSION",
    "ControllerArtifact",
    "HardwareProfile",
    "build_artifact",
    "canonical_json",
    "content_hash",
    "gains_from_file",
    "load_artifact",
    "save_artifact",
]

#: Version of the artifact layout; loading any other version is refused.
SCHEMA_VERSION = 1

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
                }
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
            "content_hash": _obj(
                {"algorithm": {"const": "sha256"}, "value": {"type": "string", "pattern": "^[0-9a-f]{64}$"}}
            ),
        }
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

    ``doc`` is the JSON document itself (with its ``content_hash``)."""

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

    @property
    def content_hash(self) -> str:
        return str(self.doc["content_hash"]["value"])

    @property
    def sample_period(self) -> float:
        return float(self.drive.sample_period)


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
) -> ControllerArtifact:
    """Assemble, hash and validate an artifact (the paper's robot, default drives and paper gains by default).

    ``region`` defaults to :func:`default_region` (the verification package's certified region when it
    provides one, else :func:`~redpar.deploy.region.conservative_disc`); ``limits`` defaults to the drive's
    torque limits and :class:`SafetyLimits`' defaults with ``min_sin_alpha`` two thirds of the region's
    margin.
    """
    robot = RobotParams.paper() if robot is None else robot
    drive = DriveParams() if drive is None else drive
    gains = SMCGains.paper() if gains is None else gains
    region = default_region(robot) if region is None else region
    if limits is None:
        margin = float(region.margins.get("min_sin_alpha", 0.3))
        limits = SafetyLimits(
            torque_nm=tuple(np.asarray(drive.torque_limit, float).tolist()),
            min_sin_alpha=round(2.0 * margin / 3.0, 6),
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
    doc["content_hash"] = {"algorithm": "sha256", "value": content_hash(doc)}
    return artifact_from_doc(doc)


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
    doc: Mapping[str, Any], hardware: HardwareProfile | None = None, source: str = "artifact"
) -> ControllerArtifact:
    """Validate a parsed document (schema version, schema, hash, parameters, region, hardware) and build the
    :class:`ControllerArtifact`.  Raises :class:`~redpar.errors.ArtifactError` naming ``source`` and the
    reason."""
    if not isinstance(doc, Mapping):
        raise ArtifactError(f"{source}: not a JSON object")
    ver = doc.get("schema_version")
    if ver != SCHEMA_VERSION:
        raise ArtifactError(
            f"{source}: incompatible schema_version {ver!r}; this redpar ({__version__}) reads "
            f"schema_version {SCHEMA_VERSION} only — re-export the controller"
        )
    err = jsonschema.exceptions.best_match(_VALIDATOR.iter_errors(doc))
    if err is not None:
        where = "/".join(str(p) for p in err.absolute_path) or "(top level)"
        raise ArtifactError(f"{source}: malformed artifact at {where}: {err.message}")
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
    if not region.contains(*target):
        raise ArtifactError(
            f"{source}: target {list(target)} m lies outside the artifact's region "
            f"({region.shape} {dict(region.params)})"
        )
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


def load_artifact(path: str | Path, hardware: HardwareProfile | None = None) -> ControllerArtifact:
    """Read and validate an artifact file (see the module docstring).  Raises ArtifactError."""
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
        return artifact_from_doc(doc, hardware, str(path))
    except ArtifactError:
        raise
    except RedparError as exc:
        raise ArtifactError(f"{path}: {exc}") from exc
    except (ValueError, TypeError, OverflowError) as exc:
        if isinstance(exc, ArtifactError):
            raise
        raise ArtifactError(f"{path}: invalid artifact: {exc}") from exc
