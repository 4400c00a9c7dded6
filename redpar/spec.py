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
  the target (room is left for a reference task: ``task``, an optional document carried as it is).

Both are frozen records, JAX-free at import (the parameter classes are loaded when a record is built from a
document).  :meth:`Rig.to_dict` / :meth:`Rig.from_dict` and :meth:`ControllerSpec.to_dict` /
:meth:`ControllerSpec.from_dict` are the sections of the artifact document (:mod:`redpar.deploy.artifact`
composes, hashes and validates the whole file); ``from_dict`` raises
:class:`~redpar.errors.ArtifactError` naming the field.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .errors import ArtifactError, InvalidInputError, ParameterError

if TYPE_CHECKING:  # pragma: no cover - typing only: the records are JAX-free at import
    from .deploy.region import Region
    from .deploy.safety import SafetyLimits
    from .deploy.schedule_np import ScheduleTable
    from .params import DriveParams, RobotParams, SMCGains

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
    rig by default); ``task`` an optional reference-task document (``None``: hold ``target``)."""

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
        target: tuple[float, float],
        velocity_cutoff_hz: float,
        gains_source: str = "",
        schedule: ScheduleTable | None = None,
        model: RobotParams | None = None,
        task: Mapping[str, Any] | None = None,
    ) -> ControllerSpec:
        """The spec for ``rig``: ``model`` defaults to :func:`controller_model` of the rig; with a
        ``schedule`` the gains are its gains at ``target`` (``gains`` must then be ``None``).  Raises
        InvalidInputError (both given) or ArtifactError (the schedule does not cover the target)."""
        from .params import SMCGains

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
            task=task,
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
            task=doc.get("task"),
        )
        if sched is not None:
            spec.check_gains_at_target(where)
        return spec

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
