"""Options and helpers shared by the ``redpar`` subcommands (one definition each)."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click
import numpy as np

from . import _xla
from .errors import InvalidInputError, ParameterError
from .params import RobotParams, load_toml

__all__ = [
    "check_number",
    "check_output_dir",
    "check_output_file",
    "closed_loop_xla",
    "describe_value",
    "emit_json",
    "in_range",
    "json_option",
    "load_sections",
    "mode_option",
    "out_option",
    "params_option",
    "parse_mode",
    "parse_point",
    "robot_from_options",
    "seed_option",
    "to_jsonable",
    "write_json",
]

F = TypeVar("F", bound=Callable[..., Any])


def closed_loop_xla(all_cores: bool = False,
                    choice: _xla.CompileOptions | None = None) -> _xla.CompileOptions:
    """Ask for the closed loop's XLA:CPU options (:func:`redpar._xla.configure`) and, with
    ``all_cores``, one XLA host device per core (:func:`redpar._xla.use_all_cores`).  A subcommand
    that simulates calls this first, before its first JAX computation; the XLA set-up is a no-op
    once JAX's backend has started (e.g. a second command in the same process).

    Returns the compile choices for the simulator (:class:`redpar.sim.CompileOptions`, built
    once here from the flags now in effect), to be passed down in ``SimConfig(compile=...)``:
    ``choice`` when given (then one line on stderr if it does not suit the flags), else
    :func:`redpar._xla.compile_options`."""
    _xla.configure()
    if all_cores:
        _xla.use_all_cores()
    if choice is None:
        return _xla.compile_options()
    why = _xla.disagreement(choice)
    if why is not None:
        click.echo(f"redpar: warning: {why}", err=True)
    return choice


# --------------------------------------------------------------------------- value checks


def _interval(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    left = "(" if lo_open or lo is None else "["
    right = ")" if hi_open or hi is None else "]"
    def show(v: float) -> str:
        return str(v) if isinstance(v, int) else f"{v:g}"

    return f"{left}{'-inf' if lo is None else show(lo)}, {'inf' if hi is None else show(hi)}{right}"


def describe_value(value: Any) -> str:
    """A short rendering of a user's value for a message (a huge integer by its size only)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**30:
        return f"an integer of about {int(value.bit_length() * 0.30103)} digits"
    return f"{value!r:.60}"


def check_number(name: str, value: Any, lo: float | None = None, hi: float | None = None, *,
                 lo_open: bool = False, hi_open: bool = False, unit: str = "") -> Any:
    """Return ``value`` if it is a finite real number (not a bool) in the interval, else raise
    :class:`InvalidInputError` naming ``name`` (exit code 3).  Integers of any size are compared
    exactly (a 400-digit ``--seed`` is out of range, not an OverflowError)."""
    unit_s = f" {unit}" if unit else ""
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if ok and isinstance(value, float):
        ok = math.isfinite(value)
    if ok and lo is not None:
        ok = value > lo if lo_open else value >= lo
    if ok and hi is not None:
        ok = value < hi if hi_open else value <= hi
    if not ok:
        shown = describe_value(value)
        raise InvalidInputError(f"{name} must be a finite number in {_interval(lo, hi, lo_open, hi_open)}"
                                f"{unit_s}, got {shown}")
    return value


def in_range(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
             hi_open: bool = False, unit: str = "") -> Callable[[click.Context, click.Parameter, Any], Any]:
    """A click option callback: :func:`check_number` on the option's value (``None`` passes)."""

    def callback(_ctx: click.Context, param: click.Parameter, value: Any) -> Any:
        if value is None:
            return value
        name = param.opts[0] if param.opts else str(param.name)
        return check_number(name, value, lo, hi, lo_open=lo_open, hi_open=hi_open, unit=unit)

    return callback


#: Virtual file systems no output belongs in.
_VIRTUAL_FS: tuple[Path, ...] = (Path("/proc"), Path("/sys"), Path("/dev"))


def _nearest_existing(p: Path) -> Path:
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def check_output_dir(path: Path, option: str = "--out") -> None:
    """Raise :class:`InvalidInputError` (exit 3) unless ``path`` is a writable directory or could be
    created as one; creates nothing.  Checks the nearest existing ancestor: it must be a directory
    (not a file, not a dangling link), writable and searchable, on a file system mounted read-write,
    and not under /proc, /sys or /dev."""
    p = Path(os.path.abspath(path))
    for v in _VIRTUAL_FS:
        if p == v or v in p.parents:
            raise InvalidInputError(f"cannot write to {option} {path}: {v} is a virtual file system")
    anc = _nearest_existing(p)
    if not anc.is_dir():
        what = "a file" if anc.is_file() else "not a directory"
        where = "is" if anc == p else f"is inside {anc}, which is"
        raise InvalidInputError(f"cannot write to {option} {path}: it {where} {what}")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise InvalidInputError(f"cannot write to {option} {path}: {anc} is not writable")
    try:
        read_only = bool(os.statvfs(anc).f_flag & os.ST_RDONLY)
    except OSError:
        read_only = False
    if read_only:
        raise InvalidInputError(f"cannot write to {option} {path}: {anc} is on a read-only file system")


def check_output_file(path: Path, option: str = "--out") -> None:
    """Like :func:`check_output_dir` for a file written atomically (a temporary file beside it,
    then a rename): ``path`` must not be a directory, and its folder must be writable."""
    p = Path(os.path.abspath(path))
    if p.is_dir():
        raise InvalidInputError(f"cannot write to {option} {path}: it is a directory")
    if os.path.lexists(p) and not p.is_file():
        raise InvalidInputError(f"cannot write to {option} {path}: it is not a regular file")
    check_output_dir(p.parent, option=f"{option} {path}: folder")


def out_option(default: str) -> Callable[[F], F]:
    """``--out DIR``: where a subcommand writes its files (created if missing; see
    :func:`check_output_dir`, which each subcommand calls before any work)."""
    return click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path),
                        default=default, show_default=True, help="Output directory (created if missing).")


#: The largest ``--seed`` (NumPy's and JAX's generators take 32-bit seeds).
MAX_SEED = 2**32 - 1

seed_option = click.option("--seed", type=int, default=0, show_default=True, callback=in_range(0, MAX_SEED),
                           help="Random seed; results are deterministic for a seed.")
json_option = click.option("--json", "json_out", is_flag=True, help="Print the result as JSON on stdout.")
params_option = click.option(
    "--params", type=click.Path(dir_okay=False, path_type=Path), default=None,
    help="TOML parameter file with any of the tables [robot], [drive], [friction], [pd], [smc].")
mode_option = click.option(
    "--mode", type=str, default=None,
    help="Working mode s1,s2,s3, each +1 or -1 (default: the parameter file's, else 1,1,1).")


def parse_mode(text: str) -> tuple[int, int, int]:
    """Parse ``"1,1,-1"`` (or ``"+1,-1,+1"``) into a working mode; raise InvalidInputError."""
    parts = [t.strip() for t in text.split(",")]
    try:
        vals = tuple(int(t) for t in parts)
    except ValueError:
        vals = ()
    if len(vals) != 3 or any(v not in (-1, 1) for v in vals):
        raise InvalidInputError(f"--mode must be three comma-separated values of +1 or -1, got {text!r:.80}")
    return vals  # type: ignore[return-value]


def parse_point(text: str, name: str) -> tuple[float, float]:
    """``"x,y"`` in metres (an option such as ``--target``): two finite numbers, else
    InvalidInputError naming the option."""
    try:
        vals = tuple(float(t) for t in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 2 or not all(math.isfinite(v) for v in vals):
        raise InvalidInputError(f"{name}: expected two comma-separated finite numbers x,y in metres, got "
                                f"{text!r:.80}")
    return vals  # type: ignore[return-value]


def load_sections(params: Path | None) -> dict[str, Any]:
    """All tables of ``--params`` (empty when not given)."""
    if params is None:
        return {}
    if not params.exists():
        raise ParameterError(f"{params}: no such parameter file")
    return load_toml(params)


def robot_from_options(params: Path | None, mode: str | None) -> RobotParams:
    """The robot of ``--params`` (the paper's if None), in ``--mode`` if given."""
    robot = load_sections(params).get("robot", RobotParams.paper())
    if mode is not None:
        robot = robot.replace(working_mode=parse_mode(mode))
    return robot


def to_jsonable(obj: Any) -> Any:
    """Arrays, NumPy scalars, tuples, NamedTuples and Paths to JSON-ready Python values.

    Non-finite floats become ``None`` (JSON has no NaN/inf).
    """
    if hasattr(obj, "_asdict"):
        return {k: to_jsonable(v) for k, v in obj._asdict().items()}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, bool | int | str) or obj is None:
        return obj
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    arr = np.asarray(obj)
    if arr.dtype == bool or arr.dtype.kind in "iu":
        return arr.tolist()
    if arr.dtype.kind == "f":
        return to_jsonable(arr.astype(float).tolist()) if arr.ndim else to_jsonable(float(arr))
    return str(obj)


def emit_json(obj: Any) -> None:
    """Print ``obj`` as indented JSON on stdout."""
    click.echo(json.dumps(to_jsonable(obj), indent=2))


def write_json(path: Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON, atomically (a temporary file, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(to_jsonable(obj), indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path
