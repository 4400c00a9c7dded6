"""Options and helpers shared by the ``redpar`` subcommands (one definition each).

A command module whose import is cheap
--------------------------------------
``redpar --help``, ``redpar CMD --help`` and every error in what the user typed come back without
starting JAX (≤ 0.5 s; ``benchmarks/bench_cli.py``).  The ``redpar`` command imports every module of
:data:`redpar.cli._COMMAND_MODULES` to build its help, so each of them follows one pattern
(``tests/test_cli_startup.py`` fails when a registered module imports JAX, NumPy, SciPy,
matplotlib, cvxpy, python-control, optax or jsonschema at import time):

1. At module level import only the standard library, ``click``, this module, :mod:`redpar.errors`
   and other modules that are cheap by the same rule (e.g. :mod:`redpar.schedule_format`); names
   needed only in annotations go under ``if TYPE_CHECKING:``.  A package's ``__init__`` on the way
   (``redpar.deploy``, ``redpar.tuning``, ``redpar.verify``) loads its names lazily (PEP 562).
2. In the command body, check every input first, in this order, with the helpers here: numbers
   (:func:`check_number`, or ``callback=in_range(...)`` on the option), points
   (:func:`parse_point`, then :func:`check_in_workspace`), the output (:func:`check_output_dir` /
   :func:`check_output_file`), the input files (``type=INPUT_FILE`` etc. on the option:
   :class:`InputPath`), the parameter files (:func:`load_sections` / :func:`robot_from_options`: TOML
   read and validated with NumPy only).
3. Then ask for the closed loop's XLA options (:func:`closed_loop_xla`; before JAX starts), and only
   then import what computes (``from .tuner import tune`` inside the function) and compute.

``register(group)`` adds the command(s) to the ``redpar`` group; add the module's name to
:data:`redpar.cli._COMMAND_MODULES`.
"""

from __future__ import annotations

import json
import math
import os
import stat
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click

from . import _xla
from .errors import InvalidInputError

if TYPE_CHECKING:
    from .params import RobotParams

__all__ = [
    "INPUT_DIR",
    "INPUT_FILE",
    "INPUT_PATH",
    "InputPath",
    "check_in_workspace",
    "check_input_path",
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

    Imports no JAX (call it after the inputs are checked: :mod:`redpar._cli_common`'s pattern).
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


# --------------------------------------------------------------------------- input files


def check_input_path(path: Path, option: str, kind: str = "file", what: str | None = None) -> Path:
    """Return ``path`` if it can be read as ``kind`` (``"file"``: a regular file, ``"dir"``: a
    directory, ``"any"``: either), else raise :class:`InvalidInputError` (exit 3) naming the option:
    missing (``no such <what>``), a directory where a file belongs or the reverse, not a regular
    file (a FIFO, a device), or not readable.  Opens nothing (a FIFO would block)."""
    what = what or {"file": "file", "dir": "directory", "any": "file or directory"}[kind]
    where = f"{option} {path}"
    try:
        st = os.stat(path)
    except FileNotFoundError:
        link = " (a dangling link)" if os.path.islink(path) else ""
        raise InvalidInputError(f"{where}: no such {what}{link}") from None
    except NotADirectoryError:
        raise InvalidInputError(f"{where}: no such {what} (a part of the path is a file)") from None
    except OSError as exc:
        raise InvalidInputError(f"{where}: cannot read: {exc.strerror or exc}") from None
    is_dir, is_reg = stat.S_ISDIR(st.st_mode), stat.S_ISREG(st.st_mode)
    if kind == "file" and is_dir:
        raise InvalidInputError(f"{where}: cannot read: it is a directory")
    if kind == "dir" and not is_dir:
        raise InvalidInputError(f"{where}: not a directory ({what} expected)")
    if not (is_dir or is_reg):
        raise InvalidInputError(f"{where}: cannot read: not a regular file")
    if not os.access(path, os.R_OK | (os.X_OK if is_dir else 0)):
        raise InvalidInputError(f"{where}: cannot read: permission denied")
    return path


class InputPath(click.ParamType):
    """A click type for an option that names an input file or folder: the value as a
    :class:`~pathlib.Path`, checked by :func:`check_input_path` while the command line is parsed
    (exit 3, before any work; a missing file is never a usage error)."""

    def __init__(self, kind: str = "file", what: str | None = None) -> None:
        self.kind, self.what = kind, what
        self.name = {"file": "file", "dir": "directory", "any": "path"}[kind]

    def get_metavar(self, param: click.Parameter, ctx: click.Context | None = None) -> str:
        return {"file": "FILE", "dir": "DIR", "any": "PATH"}[self.kind]

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Path:
        if isinstance(value, Path):
            path = value
        else:
            path = Path(os.fsdecode(value))
        option = param.opts[0] if param is not None and param.opts else "path"
        return check_input_path(path, option, self.kind, self.what)


#: Option types for an input file, an input folder, and either (see :class:`InputPath`).
INPUT_FILE = InputPath("file")
INPUT_DIR = InputPath("dir")
INPUT_PATH = InputPath("any")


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
    "--params", type=InputPath("file", "parameter file"), default=None,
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


#: Millimetres per metre (a point typed in millimetres gets a hint in metres).
_MM_PER_M = 1000.0


def check_in_workspace(xy: tuple[float, float], robot: RobotParams, option: str) -> tuple[float, float]:
    """Return ``xy`` [m] if every arm of ``robot`` reaches it
    (:meth:`redpar.deploy.model_np.ScalarModel.reachable`), else raise :class:`InvalidInputError`
    (exit 3) naming the option, the arms' reach and — when the numbers read in millimetres are in
    reach — ``did you mean X,Y m?``.  Plain Python (no JAX): a point no arm reaches is refused before
    any work; the command's own checks (the certified region, the artifact's envelope) follow."""
    from .deploy.model_np import ScalarModel

    model = ScalarModel(robot)
    x, y = xy
    if model.reachable(x, y):
        return xy
    lo, hi = abs(model.l1 - model.l2), model.l1 + model.l2
    reach = f"at most {hi:g} m" if lo == 0 else f"between {lo:g} and {hi:g} m"
    msg = f"{option} {x:g},{y:g}: outside the robot's workspace (each arm reaches {reach} from its base)"
    mx, my = x / _MM_PER_M, y / _MM_PER_M
    if model.reachable(mx, my):
        msg += f"; did you mean {mx:g},{my:g} m? (positions are in metres, not millimetres)"
    raise InvalidInputError(msg)


def load_sections(params: Path | None) -> dict[str, Any]:
    """All tables of a parameter file (empty when not given), validated (NumPy only, no JAX; the
    option's type, :class:`InputPath`, has checked that the file can be read)."""
    if params is None:
        return {}
    from .params import load_toml

    return load_toml(params)


def robot_from_options(params: Path | None, mode: str | None) -> RobotParams:
    """The robot of ``--params`` (the paper's if None), in ``--mode`` if given (checked first)."""
    working_mode = None if mode is None else parse_mode(mode)
    from .params import RobotParams

    robot = load_sections(params).get("robot", RobotParams.paper())
    if working_mode is not None:
        robot = robot.replace(working_mode=working_mode)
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
        return obj if math.isfinite(obj) else None
    import numpy as np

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
