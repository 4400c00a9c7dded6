"""Frozen parameter PyTrees: the robot (geometry, Table I, working mode), its drives, the
unmodelled plant effects, and controller gains.  Validated on construction; TOML at the edge.

All quantities are SI: metres, kilograms, seconds, radians, newton-metres.  The frame is
redpar's (docs/model.md §1): A1 = (0, 0), A2 = (0.41, 0), A3 = (0.205, 0.41·√3/2), +x along A1→A2,
angles measured from +x, counter-clockwise positive.

Every field is a PyTree leaf (a float64 array), so a parameter set can be ``vmap``-ed over
(e.g. a batch of perturbed link masses) and differentiated (``jax.grad`` with respect to a
mass).  Validation runs when a parameter set is constructed from concrete values; inside
JAX transformations, objects are rebuilt without it.  Importing this module does not import JAX
(:mod:`redpar._pytree` registers the classes when JAX is imported), so a parameter file is read and
checked without it.
"""

from __future__ import annotations

import math
import sys
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ._pytree import is_concrete, pytree_dataclass
from .errors import ParameterError, unknown_names

__all__ = [
    "MAX_MAGNITUDE",
    "DriveParams",
    "FrictionParams",
    "PDGains",
    "PlantParams",
    "RobotParams",
    "SMCGains",
    "load_toml",
    "save_toml",
]

#: Side of the equilateral base triangle (docs/model.md §1), m.
PAPER_BASE_SIDE = 0.410
#: Both link lengths (docs/model.md §1), m.
PAPER_LINK_LENGTH = 0.2


def _paper_bases() -> np.ndarray:
    s = PAPER_BASE_SIDE
    return np.array([[0.0, 0.0], [s, 0.0], [0.5 * s, 0.5 * s * math.sqrt(3.0)]])


# --------------------------------------------------------------------------- helpers


#: Nesting depth beyond which a value cannot be a parameter (the deepest field is (3, 2)).
_MAX_DEPTH = 4
#: Largest magnitude of any parameter value.  The model multiplies up to five parameters together
#: (e.g. m·l1·lc2·θ̇² terms, (l1 + l2)² against a squared distance); with every factor at most 1e60
#: those products stay far inside float64's range (1.8e308), so no check or model evaluation
#: overflows.  No physical quantity of this robot (SI units) comes near it.
MAX_MAGNITUDE = 1e60


def _check_numbers(name: str, value: Any, depth: int = 0) -> None:
    """Raise ParameterError unless ``value`` is a real number or a (nested) sequence/array of them.

    Strict: a boolean, a string, None or a mapping is not a number (NumPy would read ``True`` as 1.0
    and ``"2"`` as 2.0), and an integer beyond float64's range is refused rather than overflowing.
    """
    if isinstance(value, bool | np.bool_):
        raise ParameterError(f"{name}: expected a number, got the boolean {value!r}")
    if isinstance(value, str | bytes):
        raise ParameterError(f"{name}: expected a number, got the string {value!r:.60}")
    if isinstance(value, int):
        if abs(value) > sys.float_info.max:
            raise ParameterError(f"{name}: the integer of about {int(value.bit_length() * 0.30103)} digits "
                                 f"is beyond float64's range")
        return
    if isinstance(value, float | np.integer | np.floating):
        return
    if isinstance(value, list | tuple):
        if depth >= _MAX_DEPTH:
            raise ParameterError(f"{name}: nested too deeply to be a parameter")
        for v in value:
            _check_numbers(name, v, depth + 1)
        return
    dtype = getattr(value, "dtype", None)
    if dtype is not None and getattr(value, "shape", None) is not None:
        if np.dtype(dtype).kind not in "iuf":
            raise ParameterError(f"{name}: expected numbers, got an array of dtype {dtype}")
        return
    raise ParameterError(f"{name}: expected a number, got {type(value).__name__} {value!r:.60}")


def _as_array(name: str, value: Any, shape: tuple[int, ...], broadcast: bool = True) -> np.ndarray:
    """Coerce ``value`` to a float64 array of ``shape`` (scalars broadcast), or raise ParameterError
    (see :func:`_check_numbers` for what counts as a number)."""
    _check_numbers(name, value)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ParameterError(f"{name}: expected numbers of shape {shape}, got {value!r:.100}") from exc
    if arr.shape != shape:
        if broadcast and arr.ndim == 0:
            arr = np.full(shape, float(arr))
        else:
            raise ParameterError(f"{name}: expected shape {shape}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name}: must be finite, got {arr.tolist()}")
    big = np.abs(arr) > MAX_MAGNITUDE
    if np.any(big):
        raise ParameterError(f"{name}: {float(arr[big].flat[0]):.3g} would overflow float64 in the model's "
                             f"arithmetic (products of up to five parameters); every value must be at most "
                             f"{MAX_MAGNITUDE:g} in magnitude")
    return arr


def _require(cond: bool, msg: str) -> None:
    if not cond:
        raise ParameterError(msg)


class _Params:
    """Shared construction, validation and TOML round-trip for the parameter PyTrees."""

    #: field name -> shape (``()`` for scalars).  Set by each subclass.
    _shapes: ClassVar[dict[str, tuple[int, ...]]] = {}
    #: section name in TOML files.
    _section: ClassVar[str] = ""

    def __post_init__(self) -> None:
        if not is_concrete(*(getattr(self, n) for n in self._shapes)):
            return  # rebuilt inside a JAX transformation: leaves are tracers
        for name, shape in self._shapes.items():
            object.__setattr__(self, name, _as_array(f"{type(self).__name__}.{name}",
                                                     getattr(self, name), shape))
        self._validate()  # every value is within MAX_MAGNITUDE: no check overflows

    def _validate(self) -> None:  # pragma: no cover - every subclass overrides
        raise ParameterError(f"{type(self).__name__} has no validation")

    # -- dict / TOML ---------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain-Python representation (nested lists of floats), suitable for TOML/JSON."""
        out: dict[str, Any] = {}
        for name in self._shapes:
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            out[name] = arr.tolist() if arr.ndim else float(arr)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Any:
        """Build from a mapping as written by :meth:`to_dict`; unknown keys are an error."""
        if not isinstance(data, Mapping):
            raise ParameterError(f"{cls.__name__}: expected a table of values, got {type(data).__name__}")
        unknown = cls.unknown_keys(data)
        if unknown:
            raise ParameterError(f"{cls.__name__}: {unknown_names(unknown, cls._shapes)}")
        return cls(**dict(data))

    @classmethod
    def unknown_keys(cls, data: Mapping[str, Any]) -> list[str]:
        """The keys of ``data`` that are not fields, in the mapping's order."""
        return [k for k in data if k not in cls._shapes]

    def __repr__(self) -> str:
        parts = []
        for name in self._shapes:
            v = getattr(self, name)
            parts.append(f"{name}={np.asarray(v).tolist() if is_concrete(v) else v}")
        return f"{type(self).__name__}({', '.join(parts)})"


# --------------------------------------------------------------------------- robot


@pytree_dataclass
class RobotParams(_Params):
    """The mechanism: three RR arms whose distal links meet at the end point C (docs/model.md §1).

    Fields (per-arm quantities have shape (3,); a scalar given to the constructor broadcasts):

    - ``base_positions`` (3, 2) m: A_i in the world frame.
    - ``proximal_length``, ``distal_length`` () m: l1 = |A_i B_i|, l2 = |B_i C| (paper: 0.2, 0.2).
    - ``proximal_mass`` kg, ``proximal_com`` m (from A_i), ``proximal_inertia`` kg·m² (about the
      link's centre of mass) — Table I "Arm i1"; ``distal_*`` likewise, the com measured from B_i.
    - ``actuator_inertia`` (3,) kg·m²: inertia added at each actuated joint (a rotor's N²·J_m).
      0 in the paper's model; the simulated plant sets it (docs/model.md §5).
    - ``end_effector_mass`` () kg: a point mass at C (paper: none, 0).
    - ``gravity`` (2,) m/s²: in-plane gravity (paper: horizontal robot, 0).
    - ``working_mode`` (3,) ∈ {+1, −1}: s_i of eq. (6)–(8), which of the two elbow solutions each
      arm takes (docs/model.md §2).  Default (+1, +1, +1).
    """

    base_positions: Any
    proximal_length: Any
    distal_length: Any
    proximal_mass: Any
    proximal_com: Any
    proximal_inertia: Any
    distal_mass: Any
    distal_com: Any
    distal_inertia: Any
    actuator_inertia: Any = 0.0
    end_effector_mass: Any = 0.0
    gravity: Any = (0.0, 0.0)
    working_mode: Any = (1.0, 1.0, 1.0)

    _shapes: ClassVar[dict[str, tuple[int, ...]]] = {
        "base_positions": (3, 2),
        "proximal_length": (),
        "distal_length": (),
        "proximal_mass": (3,),
        "proximal_com": (3,),
        "proximal_inertia": (3,),
        "distal_mass": (3,),
        "distal_com": (3,),
        "distal_inertia": (3,),
        "actuator_inertia": (3,),
        "end_effector_mass": (),
        "gravity": (2,),
        "working_mode": (3,),
    }
    _section: ClassVar[str] = "robot"

    @classmethod
    def paper(cls, working_mode: Sequence[int] = (1, 1, 1)) -> RobotParams:
        """The paper's robot (Table I, docs/model.md §1) in the given working mode."""
        return cls(
            base_positions=_paper_bases(),
            proximal_length=PAPER_LINK_LENGTH,
            distal_length=PAPER_LINK_LENGTH,
            proximal_mass=104.65e-3,
            proximal_com=105e-3,
            proximal_inertia=3.97e-4,
            distal_mass=111.1e-3,
            distal_com=108e-3,
            distal_inertia=6.01e-4,
            working_mode=tuple(working_mode),
        )

    def _validate(self) -> None:
        n = type(self).__name__
        _require(bool(np.all(np.isin(self.working_mode, (-1.0, 1.0)))),
                 f"{n}.working_mode must be in {{+1, -1}}^3, got {self.working_mode.tolist()}")
        for name in ("proximal_length", "distal_length"):
            _require(float(getattr(self, name)) > 0, f"{n}.{name} must be > 0, got {getattr(self, name)}")
        for name in ("proximal_mass", "distal_mass", "proximal_inertia", "distal_inertia"):
            v = getattr(self, name)
            _require(bool(np.all(v > 0)), f"{n}.{name} must be > 0 for every arm, got {v.tolist()}")
        for name in ("proximal_com", "distal_com", "actuator_inertia"):
            v = getattr(self, name)
            _require(bool(np.all(v >= 0)), f"{n}.{name} must be >= 0 for every arm, got {v.tolist()}")
        _require(float(self.end_effector_mass) >= 0,
                 f"{n}.end_effector_mass must be >= 0, got {float(self.end_effector_mass)}")
        b = self.base_positions
        for i in range(3):
            for j in range(i + 1, 3):
                dist = float(np.hypot(*(b[i] - b[j])))
                _require(dist > 1e-6, f"{n}.base_positions: bases A{i + 1} and A{j + 1} coincide "
                                      f"(distance {dist:.3g} m)")
        reach = float(self.proximal_length) + float(self.distal_length)  # Python floats: inf, no warning
        for i in range(3):
            for j in range(i + 1, 3):
                dist = float(np.hypot(*(b[i] - b[j])))
                _require(dist < 2 * reach,
                         f"{n}.base_positions: A{i + 1} and A{j + 1} are {dist:.3g} m apart, beyond "
                         f"twice the reach {reach:.3g} m, so the arms cannot meet")

    @property
    def arms(self) -> int:
        return 3


# --------------------------------------------------------------------------- drives / plant


@pytree_dataclass
class DriveParams(_Params):
    """The drives and the I/O chain (docs/model.md §1; the paper gives only N = 50 and 1 ms).

    - ``gear_ratio`` () : N, motor turns per joint turn (paper: 50).
    - ``encoder_cpr`` () : encoder counts per *motor* revolution as the board counts them
      (the s626 under Comedi counts at 1×; a 500-line encoder gives 500).  Default 500:
      2π/(500·50) = 2.5e-4 rad per count at the joint, about 45 µm at C.
    - ``rotor_inertia`` () kg·m²: J_m on the motor side; reflected to the joint as N²·J_m.
      Default 1.0e-6 (a 25 mm precious-metal DC motor with its gearhead input).
    - ``torque_limit`` (3,) N·m at the joint (default 2.0).
    - ``torque_per_volt`` (3,) N·m/V at the joint: amplifier gain × torque constant × N.
      Default 0.2, so that the DAC's ±10 V spans ±2 N·m = ``torque_limit``.
    - ``dac_range_v`` () V: the analog outputs' symmetric range (s626: ±10 V, 14 bit).
    - ``dac_bits`` (): DAC resolution.
    - ``home_offset`` (3,) rad: joint angle when the counter reads 0.
    - ``encoder_sign`` (3,) ∈ {±1}: +1 when counts increase with θ_i.
    - ``sample_period`` () s: the control period (paper: 1 ms).
    """

    gear_ratio: Any = 50.0
    encoder_cpr: Any = 500.0
    rotor_inertia: Any = 1.0e-6
    torque_limit: Any = 2.0
    torque_per_volt: Any = 0.2
    dac_range_v: Any = 10.0
    dac_bits: Any = 14.0
    home_offset: Any = 0.0
    encoder_sign: Any = 1.0
    sample_period: Any = 1e-3

    _shapes: ClassVar[dict[str, tuple[int, ...]]] = {
        "gear_ratio": (),
        "encoder_cpr": (),
        "rotor_inertia": (),
        "torque_limit": (3,),
        "torque_per_volt": (3,),
        "dac_range_v": (),
        "dac_bits": (),
        "home_offset": (3,),
        "encoder_sign": (3,),
        "sample_period": (),
    }
    _section: ClassVar[str] = "drive"

    def _validate(self) -> None:
        n = type(self).__name__
        for name in ("gear_ratio", "encoder_cpr", "dac_range_v", "dac_bits", "sample_period"):
            _require(float(getattr(self, name)) > 0, f"{n}.{name} must be > 0, got {getattr(self, name)}")
        _require(float(self.rotor_inertia) >= 0, f"{n}.rotor_inertia must be >= 0")
        for name in ("torque_limit", "torque_per_volt"):
            v = getattr(self, name)
            _require(bool(np.all(v > 0)), f"{n}.{name} must be > 0 for every arm, got {v.tolist()}")
        _require(bool(np.all(np.isin(self.encoder_sign, (-1.0, 1.0)))),
                 f"{n}.encoder_sign must be +1 or -1 per arm, got {self.encoder_sign.tolist()}")
        _require(float(self.dac_bits) == int(self.dac_bits), f"{n}.dac_bits must be an integer")

    @property
    def reflected_inertia(self) -> Any:
        """N²·J_m, the rotor inertia seen at the joint (kg·m²)."""
        return self.gear_ratio**2 * self.rotor_inertia

    @property
    def rad_per_count(self) -> Any:
        """Joint angle per encoder count: 2π / (cpr · N) (rad)."""
        return 2.0 * np.pi / (self.encoder_cpr * self.gear_ratio)


@pytree_dataclass
class FrictionParams(_Params):
    """Actuator friction at the joint, f_j(ω) = b·ω + τ_c·sgn(ω) (docs/model.md §5; paper eq. (29)).

    - ``viscous`` (3,) N·m·s/rad: b.
    - ``coulomb`` (3,) N·m: τ_c.
    - ``smoothing_velocity`` () rad/s: ω₀ of the smooth sgn, tanh(ω/ω₀), used where gradients
      are needed; the evaluation plant uses stick–slip (exact sticking) instead.

    Defaults (the paper gives none; chosen so that PD at the paper's gains shows a visible steady-state
    error, docs/model.md §5): τ_c = 0.05 N·m, b = 0.01 N·m·s/rad, ω₀ = 0.01 rad/s.  The PD band's
    radius is about ‖Jᵀ‖·τ_c / K_p, a few millimetres at K_p = 110 N/m; ``redpar reproduce`` reports
    the friction bands and stop errors they give.  τ_c = 0.05 N·m at the joint is ≈ 1 mN·m at the
    motor through N = 50, a typical no-load friction of a small DC motor with planetary gearhead, and
    ω₀ = 0.01 rad/s keeps the smooth model's stiffness (τ_c/ω₀ through JᵀJ/m̂ ≈ 1.6e3 /s) well
    inside RK4's stability at the 0.25 ms substep.
    """

    viscous: Any = 0.01
    coulomb: Any = 0.05
    smoothing_velocity: Any = 0.01

    _shapes: ClassVar[dict[str, tuple[int, ...]]] = {
        "viscous": (3,),
        "coulomb": (3,),
        "smoothing_velocity": (),
    }
    _section: ClassVar[str] = "friction"

    @classmethod
    def none(cls) -> FrictionParams:
        """No friction at all (the paper's design model)."""
        return cls(viscous=0.0, coulomb=0.0)

    def scaled(self, factor: float) -> FrictionParams:
        """Viscous and Coulomb terms multiplied by ``factor`` (for friction sweeps)."""
        return self.replace(viscous=self.viscous * factor, coulomb=self.coulomb * factor)

    def _validate(self) -> None:
        n = type(self).__name__
        for name in ("viscous", "coulomb"):
            v = getattr(self, name)
            _require(bool(np.all(v >= 0)), f"{n}.{name} must be >= 0 for every arm, got {v.tolist()}")
        _require(float(self.smoothing_velocity) > 0, f"{n}.smoothing_velocity must be > 0")


@pytree_dataclass
class PlantParams:
    """What the simulated plant adds to the paper's model: drives and friction (docs/model.md §5)."""

    drive: DriveParams
    friction: FrictionParams

    @classmethod
    def default(cls) -> PlantParams:
        return cls(drive=DriveParams(), friction=FrictionParams())

    def __post_init__(self) -> None:
        if not isinstance(self.drive, DriveParams) and is_concrete(self.drive):
            raise ParameterError(f"PlantParams.drive must be DriveParams, got {type(self.drive).__name__}")
        if not isinstance(self.friction, FrictionParams) and is_concrete(self.friction):
            raise ParameterError(
                f"PlantParams.friction must be FrictionParams, got {type(self.friction).__name__}")

    def robot(self, robot: RobotParams) -> RobotParams:
        """``robot`` with this plant's reflected rotor inertia added at the actuated joints."""
        return robot.replace(actuator_inertia=robot.actuator_inertia + self.drive.reflected_inertia)


# --------------------------------------------------------------------------- gains


@pytree_dataclass
class PDGains(_Params):
    """PD gains of eq. (16), per task axis: F = K_p e + K_v ė with e = q_d − q.

    ``kp`` (2,) N/m, ``kv`` (2,) N·s/m (diagonal gain matrices).  Paper: K_p = 110 I, K_v = 5 I.
    """

    kp: Any
    kv: Any

    _shapes: ClassVar[dict[str, tuple[int, ...]]] = {"kp": (2,), "kv": (2,)}
    _section: ClassVar[str] = "pd"

    @classmethod
    def paper(cls) -> PDGains:
        return cls(kp=110.0, kv=5.0)

    def _validate(self) -> None:
        _require(bool(np.all(self.kp > 0)), f"PDGains.kp must be > 0, got {self.kp.tolist()}")
        _require(bool(np.all(self.kv >= 0)), f"PDGains.kv must be >= 0, got {self.kv.tolist()}")


@pytree_dataclass
class SMCGains(_Params):
    """Sliding-mode gains of eqs. (19)–(26), per task axis, with sign(·) → tanh(β·).

    ``lam`` (2,) 1/s: Λ of s = Λe + ė.  ``k`` (2,) N: K of the switching term.
    ``beta`` (2,) s/m: the tanh slope β (1/β is the boundary layer's half-width in s).
    Paper: Λ = 7.5 I, K = 8 I; β is not given.  The default β = 40 is chosen by analysis
    (``redpar reproduce``): the boundary-layer SMC loop at (0.3, 0.1), sampled at 1 kHz with the
    torque written in the same tick as the read (as the deploy loop does), is stable up to
    β ≈ 62 for the paper's model and ≈ 78 with the rotor inertia, so β = 40 keeps a gain
    margin of about 2.  With a full sample of computation delay (the conservative case that
    ``redpar verify`` reports as ``beta_max``) the limit drops to ≈ 31 (docs/model.md §6).
    """

    lam: Any
    k: Any
    beta: Any

    _shapes: ClassVar[dict[str, tuple[int, ...]]] = {"lam": (2,), "k": (2,), "beta": (2,)}
    _section: ClassVar[str] = "smc"

    #: β used with the paper's gains unless stated otherwise (s/m).
    PAPER_BETA: ClassVar[float] = 40.0

    @classmethod
    def paper(cls, beta: float | None = None) -> SMCGains:
        return cls(lam=7.5, k=8.0, beta=cls.PAPER_BETA if beta is None else beta)

    def _validate(self) -> None:
        for name in ("lam", "k", "beta"):
            v = getattr(self, name)
            _require(bool(np.all(v > 0)), f"SMCGains.{name} must be > 0, got {v.tolist()}")


# --------------------------------------------------------------------------- TOML


_TOML_TYPES: dict[str, type] = {
    "robot": RobotParams,
    "drive": DriveParams,
    "friction": FrictionParams,
    "pd": PDGains,
    "smc": SMCGains,
}


def _check_known_names(path: Path, raw: Mapping[str, Any]) -> None:
    """Raise one :class:`ParameterError` naming every unknown table and every unknown key of the
    known tables in ``raw`` (each with the nearest valid name, :func:`redpar.errors.unknown_names`)."""
    problems = []
    tables = [t for t in raw if t not in _TOML_TYPES]
    if tables:
        problems.append(unknown_names(tables, _TOML_TYPES, "table"))
    for section, table in raw.items():
        typ = _TOML_TYPES.get(section)
        if typ is not None and isinstance(table, Mapping):
            keys = typ.unknown_keys(table)
            if keys:
                problems.append(f"[{section}]: {unknown_names(keys, typ._shapes)}")
    if problems:
        raise ParameterError(f"{path}: {'; '.join(problems)}")


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a parameter file: any of the tables ``[robot]``, ``[drive]``, ``[friction]``,
    ``[pd]``, ``[smc]``.  Returns ``{section: params}``; each is validated.  A missing
    ``[robot]`` key falls back to the paper's value; other tables are built from their
    defaults plus the keys given.  Raises :class:`ParameterError` with the file and reason.
    """
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ParameterError(f"{path}: no such parameter file") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{path}: cannot read: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from exc
    except RecursionError as exc:
        raise ParameterError(f"{path}: not a parameter file: arrays or tables nested too deeply") from exc
    except ValueError as exc:  # e.g. an integer of more digits than Python converts (sys.int_info)
        raise ParameterError(f"{path}: not a usable TOML file: {exc}") from exc
    _check_known_names(path, raw)
    out: dict[str, Any] = {}
    for section, table in raw.items():
        typ = _TOML_TYPES[section]
        if not isinstance(table, Mapping):
            raise ParameterError(f"{path}: [{section}] must be a table")
        try:
            if section == "robot":
                base = RobotParams.paper().to_dict()
                base.update(table)
                out[section] = typ.from_dict(base)
            elif section in ("pd", "smc"):
                base = typ.paper().to_dict()
                base.update(table)
                out[section] = typ.from_dict(base)
            else:
                out[section] = typ.from_dict(table)
        except ParameterError as exc:
            raise ParameterError(f"{path}: [{section}]: {exc}") from exc
        except TypeError as exc:  # e.g. a nested table where a number belongs
            raise ParameterError(f"{path}: [{section}]: {exc}") from exc
    return out


def _toml_value(value: Any) -> str:
    """A parameter value in TOML: a number (an integral float as an integer, exactly, up to 2⁵³;
    otherwise Python's shortest round-trip repr) or an array of them on one line."""
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"save_toml: {v!r} cannot be written (parameters are finite)")
    negative_zero = v == 0.0 and math.copysign(1.0, v) < 0.0
    if v.is_integer() and abs(v) < 2.0**53 and not negative_zero:
        return str(int(v))
    return repr(v)  # (-0.0 stays "-0.0")


def save_toml(path: str | Path, **sections: Any) -> Path:
    """Write parameter objects as TOML tables, e.g. ``save_toml(p, robot=r, smc=g)``: one line per
    field, each array on one line, integral values as integers (``gear_ratio = 50``); reading the
    file back (:func:`load_toml`) gives equal parameters."""
    path = Path(path)
    lines: list[str] = []
    for section, obj in sections.items():
        if section not in _TOML_TYPES or not isinstance(obj, _TOML_TYPES[section]):
            raise ParameterError(f"save_toml: {section}= must be a {_TOML_TYPES.get(section, 'known table')}")
        if lines:
            lines.append("")
        lines.append(f"[{section}]")
        lines += [f"{name} = {_toml_value(value)}" for name, value in obj.to_dict().items()]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
