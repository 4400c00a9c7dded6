"""Options and helpers shared by the ``redpar`` subcommands (one definition each)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click
import numpy as np

from .errors import InvalidInputError, ParameterError
from .params import RobotParams, load_toml

__all__ = [
    "emit_json",
    "json_option",
    "load_sections",
    "mode_option",
    "out_option",
    "params_option",
    "parse_mode",
    "robot_from_options",
    "seed_option",
    "to_jsonable",
    "write_json",
]

F = TypeVar("F", bound=Callable[..., Any])


def out_option(default: str) -> Callable[[F], F]:
    """``--out DIR``: where a subcommand writes its files (created if missing)."""
    return click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path),
                        default=default, show_default=True, help="Output directory (created if missing).")


seed_option = click.option("--seed", type=int, default=0, show_default=True,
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
        raise InvalidInputError(f"--mode must be three comma-separated values of +1 or -1, got {text!r}")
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
