"""``redpar log DIR``: a deploy or excite log for a person (a thin shell over :mod:`redpar.deploy.logview`).

The log folder and every output path are checked before any work; the library (NumPy; matplotlib only for
``--plot`` and ``--animate``) is imported after.  No JAX.  A missing or unreadable log is exit 3 with one
line.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import click

from .errors import InvalidInputError

__all__ = ["register"]


def _check_log_dir(path: Path) -> None:
    """The log folder must exist and hold a readable ``log.json`` (exit 3 otherwise), checked before any
    import of the library."""
    if not os.path.lexists(path):
        raise InvalidInputError(f"{path}: no such folder")
    if not path.is_dir():
        raise InvalidInputError(f"{path}: not a folder (give the run's folder, the one holding log.json)")
    header = path / "log.json"
    if not header.is_file():
        raise InvalidInputError(f"{path}: no log.json (not a redpar deploy or excite log)")
    if not os.access(header, os.R_OK) or not os.access(path / "log.bin", os.R_OK):
        raise InvalidInputError(f"{path}: log.json or log.bin cannot be read")


def _check_output(path: Path, option: str) -> None:
    """An output file's folder must exist or be creatable, and the path must not be a folder (exit 3)."""
    p = Path(os.path.abspath(path))
    if p.is_dir():
        raise InvalidInputError(f"{option} {path}: it is a folder")
    anc = p.parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir() or not os.access(anc, os.W_OK | os.X_OK):
        raise InvalidInputError(f"{option} {path}: {anc} is not a writable folder")


@click.command("log")
@click.argument("log_dir", type=click.Path(path_type=Path))
@click.option("--csv", "csv_path", type=click.Path(path_type=Path), default=None,
              help="Write one row per tick to this CSV file (columns named with their units).")
@click.option("--plot", "plot", is_flag=True,
              help="Draw the figures `redpar deploy` draws (timing.png, tracking.png) from the log.")
@click.option("--plot-dir", type=click.Path(path_type=Path), default=None,
              help="Folder for --plot's figures (default: DIR/plots).")
@click.option("--animate", "animate_path", type=click.Path(path_type=Path), default=None,
              help="Write the mechanism moving through the run to this .gif (or .mp4 where ffmpeg is "
              "installed).")
@click.option("--fps", type=int, default=20, show_default=True, help="Frames per second of --animate.")
@click.option("--artifact", "artifact_path", type=click.Path(path_type=Path), default=None,
              help="The run's artifact, for a log that does not carry it (version 1).")
@click.option("--json", "json_out", is_flag=True, help="Print the summary as JSON.")
def log_cmd(log_dir: Path, csv_path: Path | None, plot: bool, plot_dir: Path | None,
            animate_path: Path | None, fps: int, artifact_path: Path | None, json_out: bool) -> None:
    """Summarise a deploy or excite log (DIR: the run's folder); export, plot or animate it."""
    _check_log_dir(log_dir)
    if artifact_path is not None and not artifact_path.is_file():
        raise InvalidInputError(f"--artifact {artifact_path}: no such file")
    if csv_path is not None:
        _check_output(csv_path, "--csv")
    if animate_path is not None:
        _check_output(animate_path, "--animate")
        if not 1 <= fps <= 60:
            raise InvalidInputError(f"--fps must be in 1..60, got {fps}")
    if plot_dir is not None and not plot:
        raise InvalidInputError("--plot-dir without --plot")
    figures = (log_dir / "plots" if plot_dir is None else plot_dir) if plot else None
    if figures is not None and figures.exists() and not figures.is_dir():
        raise InvalidInputError(f"--plot-dir {figures}: not a folder")

    from .deploy import logview

    run = logview.load(log_dir, artifact_path)
    summary = logview.summarize(run)
    written: list[str] = []
    if csv_path is not None:
        written.append(str(logview.write_csv(run, csv_path)))
    if figures is not None:
        written += [str(p) for p in logview.plot(run, figures)]
    if animate_path is not None:
        written.append(str(logview.animate(run, animate_path, fps=fps)))
    if json_out:
        click.echo(json.dumps(_finite({**summary, "written": written}), indent=2, allow_nan=False))
        return
    click.echo(logview.format_summary(summary))
    for w in written:
        click.echo(f"  wrote {w}")


def _finite(obj: object) -> object:
    """``obj`` with every non-finite float made ``None`` (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def register(group: click.Group) -> None:
    """Add ``log`` to the ``redpar`` command group."""
    group.add_command(log_cmd)
