"""The two records a controller artifact is made of: the **rig** and the **controller spec**.

- :class:`Rig` — what the lab's hardware is and where it may move, whatever runs on it: the robot (geometry,
  Table I or the identified masses, working mode), the drives (:class:`~redpar.params.DriveParams`:
  encoder and amplifier calibration, rotor inertia, torque limits, sample period), the counter width, the
  safety limits (:class:`~redpar.deploy.safety.SafetyLimits`) and the workspace region
  (:class:`~redpar.deploy.region.Region`).  ``redpar excite`` runs on a rig alone.
- :class:`ControllerSpec` — what runs: the law (``smc_tanh_eq26``: law (26) with tanh(β·) and the
  minimum-norm distribution (17)–(18)), **the model the controller believes** (``model``: the rig's robot
  with the drives' reflected rotor inertia N²J_m at the actuated joints, :func:`controller_model` — the
  model the tuner tunes against, the one the β limit of :mod:`redpar.envelope` assumes and the one the deploy
  tick's law evaluates), the gains at the target or a gain schedule, the velocity estimator's bandwidth and
  the target, and optionally the **task** it follows (``task``: the document of
  :func:`redpar.task.task_to_dict`'s ``[task]`` table, read back with :func:`redpar.task.task_from_dict`;
  without one the controller holds ``target``).

Both are frozen records, JAX-free at import (the parameter classes are loaded when a record is built from a
document).  :meth:`Rig.to_dict` / :meth:`Rig.from_dict` and :meth:`ControllerSpec.to_dict` /
:meth:`ControllerSpec.from_dict` are the sections of the artifact document (:mod:`redpar.deploy.artifact`
composes, hashes and validates the whole file); ``from_dict`` raises
:class:`~redpar.errors.ArtifactError` naming the field.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .errors import ArtifactError, InvalidInputError, ParameterError

if TYPE_CHECKING:  # pragma: no cover - typing only: the records are JAX-free at import
    from .deploy.region import Region
    from .deploy.safety import SafetyLimits
    from .deploy.schedule_np import ScheduleTable
    from .params import DriveParams, RobotParams, SMCGains
    from .task import Reference, Task

__all__ = [
    "COUNTER_BITS",
    "DEFAULT_TARGET",
    "ESTIMATOR",
    "LAW",
    "ControllerSpec",
    "Rig",
    "controller_model",
    "default_cutoff_hz",
    "default_limits",
    "gains_from_mapping",
    "task_document",
]

#: The law every controller spec names: (26) with tanh(β·), minimum-norm distribution (17)–(18).
LAW = "smc_tanh_eq26"
#: The velocity estimator of the tick and of :mod:`redpar.sim`: a first-order filtered backward difference.
ESTIMATOR = "filtered_difference"
#: The s626's encoder counters are 24 bits wide (the tick unwraps them).
COUNTER_BITS = 24
#: The set point an export uses unless told otherwise: the paper's SMC target [m].
DEFAULT_TARGET: tuple[float, float] = (0.3, 0.1)


def default_cutoff_hz() -> float:
    """The velocity estimator's bandwidth of a controller spec that states none [Hz]: the simulator's
    (:data:`redpar.sim.DEFAULT_VELOCITY_CUTOFF_HZ`), so that what is simulated is what runs."""
    from .sim import DEFAULT_VELOCITY_CUTOFF_HZ

    return float(DEFAULT_VELOCITY_CUTOFF_HZ)


def controller_model(robot: RobotParams, drive: DriveParams) -> RobotParams:
    """The model the controller believes: ``robot`` with the drives' reflected rotor inertia N²J_m added
    at each actuated joint (docs/model.md §5) — the tuner's, the β limit's and the tick's model alike."""
    return robot.replace(actuator_inertia=robot.actuator_inertia + drive.reflected_inertia)


def default_limits(drive: DriveParams, region: Region) -> SafetyLimits:
    """The limits an export uses unless told otherwise: the drives' torque limits, the
    :class:`~redpar.deploy.safety.SafetyLimits` defaults, ``min_sin_alpha`` the region's certified margin
    and ``stale_after_s`` three sample periods."""
    import numpy as np

    from .deploy.safety import SafetyLimits

    margin = float(dict(region.margins).get("min_sin_alpha", 0.3))
    return SafetyLimits(
        torque_nm=tuple(np.asarray(drive.torque_limit, float).tolist()),
        min_sin_alpha=margin,
        stale_after_s=3.0 * float(drive.sample_period),
    )


def gains_from_mapping(obj: Any, where: str) -> SMCGains:
    """:class:`~redpar.params.SMCGains` from {``lam``, ``k``, ``beta``} (each a number or a per-axis list of
    2); :class:`~redpar.errors.ArtifactError` naming ``where`` otherwise."""
    from .params import SMCGains

    if isinstance(obj, SMCGains):
        return obj
    if not isinstance(obj, Mapping) or not {"lam", "k", "beta"} <= set(obj):
        raise ArtifactError(f"{where}: expected gains with keys lam, k, beta, got {obj!r:.200}")
    try:
        return SMCGains(lam=obj["lam"], k=obj["k"], beta=obj["beta"])
    except ParameterError as exc:
        raise ArtifactError(f"{where}: {exc}") from exc


def _gains_dict(gains: SMCGains) -> dict[str, list[float]]:
    import numpy as np

    return {
        k: np.broadcast_to(np.asarray(getattr(gains, k), float), (2,)).tolist() for k in ("lam", "k", "beta")
    }


@dataclass(frozen=True)
class Rig:
    """The hardware and its guards (module docstring).  ``robot`` is the robot as built (no reflected rotor
    inertia: that is the drives'); ``counter_bits`` the encoder counters' width."""

    robot: RobotParams
    drive: DriveParams
    limits: SafetyLimits
    region: Region
    counter_bits: int = COUNTER_BITS

    @property
    def sample_period(self) -> float:
        """The control period T [s]."""
        return float(self.drive.sample_period)

    def to_dict(self) -> dict[str, Any]:
        """The ``rig`` section of the artifact document."""
        import numpy as np

        d = self.drive
        return {
            "robot": self.robot.to_dict(),
            "sample_period_s": float(d.sample_period),
            "calibration": {
                "encoder": {
                    "gear_ratio": float(d.gear_ratio),
                    "encoder_cpr": float(d.encoder_cpr),
                    "home_offset": np.asarray(d.home_offset, float).tolist(),
                    "encoder_sign": np.asarray(d.encoder_sign, float).tolist(),
                    "counter_bits": int(self.counter_bits),
                },
                "amplifier": {
                    "torque_per_volt": np.asarray(d.torque_per_volt, float).tolist(),
                    "dac_range_v": float(d.dac_range_v),
                    "dac_bits": int(d.dac_bits),
                },
                "motor": {"rotor_inertia": float(d.rotor_inertia)},
            },
            "limits": self.limits.to_dict(),
            "region": self.region.to_dict(),
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], where: str = "rig") -> Rig:
        """The rig of a (schema-valid) ``rig`` section; ArtifactError naming ``where`` for invalid values."""
        from .deploy.region import Region
        from .deploy.safety import SafetyLimits
        from .params import DriveParams, RobotParams

        try:
            enc, amp = doc["calibration"]["encoder"], doc["calibration"]["amplifier"]
            drive = DriveParams(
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
            return cls(
                robot=RobotParams.from_dict(doc["robot"]),
                drive=drive,
                limits=SafetyLimits.from_dict(doc["limits"]),
                region=Region.from_dict(doc["region"]),
                counter_bits=int(enc["counter_bits"]),
            )
        except (ParameterError, ArtifactError, TypeError, KeyError, ValueError, OverflowError) as exc:
            raise ArtifactError(f"{where}: invalid parameters: {exc}") from exc


@dataclass(frozen=True)
class ControllerSpec:
    """What the controller is (module docstring).  ``gains`` are the gains at ``target`` — the schedule's
    there when ``schedule`` is set; ``model`` the robot the law evaluates (:func:`controller_model` of the
    rig by default); ``task`` the task it follows, as its document (the ``[task]`` table of
    :func:`redpar.task.task_to_dict`, every default explicit; ``None``: hold ``target``).  With a task,
    ``target`` is where its reference starts (a schedule's ``gains`` are its gains there)."""

    model: RobotParams
    gains: SMCGains
    target: tuple[float, float]
    velocity_cutoff_hz: float
    gains_source: str = ""
    schedule: ScheduleTable | None = None
    law: str = LAW
    task: Mapping[str, Any] | None = field(default=None, compare=False)

    @classmethod
    def build(
        cls,
        rig: Rig,
        gains: SMCGains | None,
        target: tuple[float, float] | None,
        velocity_cutoff_hz: float,
        gains_source: str = "",
        schedule: ScheduleTable | None = None,
        model: RobotParams | None = None,
        task: Task | Mapping[str, Any] | None = None,
    ) -> ControllerSpec:
        """The spec for ``rig``: ``model`` defaults to :func:`controller_model` of the rig; with a
        ``schedule`` the gains are its gains at ``target`` (``gains`` must then be ``None``).  ``task``: a
        :class:`~redpar.task.Task` or its document (:func:`task_document`); ``target`` must then be where
        its reference starts (``target=None`` takes it).  Raises InvalidInputError (gains and a schedule, a
        target that is not the task's start) or ArtifactError (the schedule does not cover the target, a
        task document that does not parse)."""
        from .params import SMCGains

        doc = None if task is None else task_document(task, "controller.task")
        if doc is not None:
            start = _task_reference(doc, rig.sample_period).start
            if target is not None and max(abs(float(target[0]) - start[0]),
                                          abs(float(target[1]) - start[1])) > 1e-12:
                raise InvalidInputError(f"a task's controller starts at the task's start {list(start)} m, "
                                        f"not at the target {list(target)} m: give one of them")
            target = start
        if target is None:
            raise InvalidInputError("a controller spec needs a target (or a task, whose start it takes)")
        tgt = (float(target[0]), float(target[1]))
        if schedule is not None:
            if gains is not None:
                raise InvalidInputError(
                    "give gains or a schedule, not both (with a schedule the gains are "
                    "the schedule's at the target)"
                )
            gains = schedule_gains_at(schedule, tgt, "controller.schedule")
        gains = SMCGains.paper() if gains is None else gains
        model = controller_model(rig.robot, rig.drive) if model is None else model
        return cls(
            model=model,
            gains=gains,
            target=tgt,
            velocity_cutoff_hz=float(velocity_cutoff_hz),
            gains_source=str(gains_source),
            schedule=schedule,
            task=doc,
        )

    def to_dict(self) -> dict[str, Any]:
        """The ``controller`` section of the artifact document."""
        out: dict[str, Any] = {
            "law": self.law,
            "model": self.model.to_dict(),
            "gains": _gains_dict(self.gains),
            "gains_source": self.gains_source,
            "target_m": [float(self.target[0]), float(self.target[1])],
            "estimator": {"velocity": ESTIMATOR, "cutoff_hz": float(self.velocity_cutoff_hz)},
        }
        if self.schedule is not None:
            out["schedule"] = self.schedule.to_dict()
        if self.task is not None:
            out["task"] = dict(self.task)
        return out

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], where: str = "controller") -> ControllerSpec:
        """The spec of a (schema-valid) ``controller`` section; ArtifactError naming ``where`` for invalid
        values (a malformed schedule, gains that are not the schedule's at the target)."""
        from .deploy.schedule_np import schedule_from_dict
        from .params import RobotParams

        try:
            sched = (
                None
                if doc.get("schedule") is None
                else schedule_from_dict(doc["schedule"], f"{where}.schedule")
            )
        except InvalidInputError as exc:
            raise ArtifactError(f"{where}: malformed: {exc}") from exc
        try:
            model = RobotParams.from_dict(doc["model"])
        except (ParameterError, TypeError, ValueError) as exc:
            raise ArtifactError(f"{where}.model: invalid parameters: {exc}") from exc
        gains = gains_from_mapping(doc["gains"], f"{where}.gains")
        target = (float(doc["target_m"][0]), float(doc["target_m"][1]))
        spec = cls(
            model=model,
            gains=gains,
            target=target,
            velocity_cutoff_hz=float(doc["estimator"]["cutoff_hz"]),
            gains_source=str(doc.get("gains_source", "")),
            schedule=sched,
            law=str(doc["law"]),
            task=None if doc.get("task") is None else task_document(doc["task"], f"{where}.task"),
        )
        if sched is not None:
            spec.check_gains_at_target(where)
        return spec

    @property
    def task_record(self) -> Task | None:
        """The :class:`~redpar.task.Task` the controller follows (parsed once per document), or ``None``."""
        return None if self.task is None else _task_record(self.task)

    def reference(self, period: float) -> Reference | None:
        """The task's reference sampled every ``period`` [s] (:func:`redpar.task.sample`, computed once per
        task and period), or ``None`` without a task."""
        return None if self.task is None else _task_reference(self.task, float(period))

    def check_gains_at_target(self, where: str = "controller") -> None:
        """Refuse (ArtifactError) gains that are not the schedule's at the target: a reader of constant gains
        would run other gains than the controller."""
        import numpy as np

        if self.schedule is None:
            return
        want = schedule_gains_at(self.schedule, self.target, where)
        for name in ("lam", "k", "beta"):
            a = np.broadcast_to(np.asarray(getattr(self.gains, name), float), (2,))
            b = np.asarray(getattr(want, name), float)
            if not np.allclose(a, b, rtol=GAINS_AT_TARGET_RTOL, atol=0.0):
                raise ArtifactError(
                    f"{where}: invalid parameters: gains.{name} = {a.tolist()} differs from the schedule's "
                    f"{b.tolist()} at the target {list(self.target)} m (gains must be the schedule's at "
                    "the target)"
                )


def task_document(task: Task | Mapping[str, Any], where: str = "controller.task") -> dict[str, Any]:
    """The ``controller.task`` document of ``task`` (a :class:`~redpar.task.Task`, or a document to check):
    the ``[task]`` table of :func:`redpar.task.task_to_dict`, validated against
    :data:`redpar.task.TASK_TABLE_SCHEMA` and read back with :func:`redpar.task.task_from_dict` (every fault
    an :class:`~redpar.errors.ArtifactError` naming ``where``).  A ``disc`` task (tuning's distribution of
    set-points, :func:`redpar.task.default_task`) has no reference and is refused."""
    import json

    from .task import Task, task_to_dict

    if isinstance(task, Task):
        if task.kind == "disc":
            raise ArtifactError(f"{where}: a disc task is a distribution of set-points (tuning's default), "
                                "not a reference a controller can follow")
        return task_to_dict(task)["task"]
    if not isinstance(task, Mapping):
        raise ArtifactError(f"{where}: expected the task's table (an object), got {type(task).__name__}")
    import jsonschema

    from .task import TASK_TABLE_SCHEMA

    validator = jsonschema.Draft202012Validator(TASK_TABLE_SCHEMA)
    err = jsonschema.exceptions.best_match(validator.iter_errors(task))
    if err is not None:
        at = "/".join(str(p) for p in err.absolute_path)
        raise ArtifactError(f"{where}{'/' + at if at else ''}: malformed task: {err.message}")
    doc = json.loads(json.dumps(task))  # a plain copy, detached from the caller's
    record = _task_record(doc, where)
    if record.kind == "disc":
        raise ArtifactError(f"{where}: a disc task is a distribution of set-points (tuning's default), not a "
                            "reference a controller can follow")
    return doc


_TASKS: dict[str, Any] = {}


def _doc_key(doc: Mapping[str, Any]) -> str:
    import json

    return json.dumps(doc, sort_keys=True, separators=(",", ":"))


def _cached(cache: dict[Any, Any], key: Any, limit: int, make: Callable[[], Any]) -> Any:
    """``cache[key]``, made by ``make()`` the first time; the oldest entry goes when ``limit`` are held."""
    if key not in cache:
        value = make()
        if len(cache) >= limit:
            cache.pop(next(iter(cache)))
        cache[key] = value
    return cache[key]


def _task_record(doc: Mapping[str, Any], where: str = "controller.task") -> Task:
    """The task of a ``controller.task`` document, parsed once per content (ArtifactError naming
    ``where``)."""
    from .task import task_from_dict

    def make() -> Task:
        try:
            return task_from_dict({"task": dict(doc)}, where)
        except InvalidInputError as exc:
            raise ArtifactError(f"{where}: malformed task: {exc}") from exc

    return _cached(_TASKS, _doc_key(doc), 32, make)  # type: ignore[no-any-return]


_REFERENCES: dict[tuple[str, float], Any] = {}


def _task_reference(doc: Mapping[str, Any], period: float) -> Reference:
    """:func:`redpar.task.sample` of the task of ``doc`` at ``period``, once per (content, period)."""
    from .task import sample

    def make() -> Reference:
        try:
            return sample(_task_record(doc), period)
        except InvalidInputError as exc:
            raise ArtifactError(f"controller.task: {exc}") from exc

    return _cached(_REFERENCES, (_doc_key(doc), period), 8, make)  # type: ignore[no-any-return]


#: ``gains`` beside a schedule must equal the schedule's gains at the target to this relative tolerance (the
#: export writes them exactly; the bound leaves room for a platform's last-digit exp()).
GAINS_AT_TARGET_RTOL: float = 1e-9


def schedule_gains_at(schedule: ScheduleTable, target: tuple[float, float], where: str) -> SMCGains:
    """The schedule's gains at ``target`` [m] as :class:`~redpar.params.SMCGains`; ArtifactError naming
    ``where`` when the schedule does not cover the target."""
    from .params import SMCGains

    try:
        g = schedule.gains_at(target[0], target[1])
    except InvalidInputError as exc:
        raise ArtifactError(f"{where}: {exc} (no gains are defined there)") from exc
    return SMCGains(lam=list(g.lam), k=list(g.k), beta=list(g.beta))
