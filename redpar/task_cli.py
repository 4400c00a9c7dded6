"""The ``redpar task`` subcommands: a task file checked and summarised, or sampled (docs/tasks.md).

``redpar task check TASK [--params F] [--mode M] [--period S] [--plot FILE] [--json]`` parses the task file,
samples its reference at the loop's period and checks every sample (:func:`redpar.task.check_task`): in the
certified region with the margin, within the speed and acceleration limits and the torque fraction.  It
prints the extent, the peak speed, acceleration and feed-forward torque and exits 0, or refuses with one line
naming the first offending sample and its time (exit 3).  ``--plot FILE`` draws the task over the region.

``redpar task sample TASK --out ref.csv [--period S] [--params F]`` writes the reference, one row per tick
from t = 0: columns ``t,x,y,vx,vy,ax,ay`` (SI, world frame), starting and ending at rest.

The task file is parsed and checked before JAX is imported; this module imports neither at load.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from ._cli_common import in_range, json_option, mode_option, params_option

__all__ = ["register", "task_group", "write_reference_csv"]

#: The columns of ``redpar task sample``'s CSV.
REFERENCE_COLUMNS = ("t", "x", "y", "vx", "vy", "ax", "ay")

_task_argument = click.argument("task_file", metavar="TASK", type=click.Path(path_type=Path))
_period_option = click.option(
    "--period", type=float, default=None, callback=in_range(0.0, 1.0, lo_open=True, unit="s"),
    help="Sample period [s] (default: the drive's sample_period of --params, else 1 ms: the loop's).")


@click.group("task")
def task_group() -> None:
    """Check or sample a task file: where and how the robot moves (docs/tasks.md)."""


def _drive(params: Path | None) -> Any:
    from ._cli_common import load_sections
    from .params import DriveParams

    return load_sections(params).get("drive", DriveParams())


def _fmt_vec(v: Any, spec: str = ".4g") -> str:
    return "[" + ", ".join(format(float(x), spec) for x in v) + "]"


def _print_report(rep: Any) -> None:
    from collections import Counter

    echo = click.echo
    echo(f"redpar task check: {rep.source} — {rep.description}")
    x0, y0, x1, y1 = rep.extent_m
    kinds = Counter(s["kind"] for s in rep.segments)
    echo(f"  reference    {rep.samples} samples at {rep.period_s * 1e3:g} ms, {rep.duration_s:.3f} s, from "
         f"({rep.start_m[0]:.4f}, {rep.start_m[1]:.4f}) m to ({rep.end_m[0]:.4f}, {rep.end_m[1]:.4f}) m")
    echo(f"  segments     {', '.join(f'{n} {k}' for k, n in kinds.items())}; "
         f"stops: {len(rep.stops) or 'none'}")
    echo(f"  extent       x {x0:.4f} … {x1:.4f} m, y {y0:.4f} … {y1:.4f} m")
    c = rep.clearance
    closest = (f"at least {rep.clearance_cap_m * 1e3:g} mm" if c.value >= rep.clearance_cap_m
               else f"{c.value * 1e3:.2f} mm at t = {c.time_s:.3f} s")
    for label in rep.regions:
        echo(f"  region       {label}")
    echo(f"  clearance    closest to the region's edge: {closest} (margin {rep.margin_m * 1e3:g} mm)")
    lim = rep.limits
    echo(f"  peak speed   {rep.speed.value:.4g} m/s at t = {rep.speed.time_s:.3f} s "
         f"(limit {lim['max_speed_m_s']:g} m/s)")
    echo(f"  peak accel   {rep.accel.value:.4g} m/s² at t = {rep.accel.time_s:.3f} s "
         f"(limit {lim['max_accel_m_s2']:g} m/s²)")
    echo(f"  peak torque  {_fmt_vec(rep.torque_nm)} N·m feed-forward, "
         f"{rep.torque_fraction.value * 100:.1f} % of τ̄ = {_fmt_vec(rep.capacity_nm)} N·m at t = "
         f"{rep.torque_fraction.time_s:.3f} s "
         f"(limit {lim['torque_fraction'] * 100:g} %)")
    echo(f"  tolerances   path {lim['path_tolerance_m'] * 1e3:g} mm, "
         f"goal {lim['goal_tolerance_m'] * 1e3:g} mm")
    echo("ok: every sample is inside the region with the margin and within the limits")


@task_group.command("check")
@_task_argument
@params_option
@mode_option
@_period_option
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also draw the task over the region into this PNG file.")
@json_option
def check_command(task_file: Path, params: Path | None, mode: str | None, period: float | None,
                  plot_path: Path | None, json_out: bool) -> None:
    """Validate and summarise a task; exit 3 naming the first sample that leaves the region or a limit."""
    from ._cli_common import check_output_file, emit_json, robot_from_options
    from .task import load_task

    task = load_task(task_file)  # before JAX: a bad file is one line at once
    if plot_path is not None:
        check_output_file(plot_path, "--plot")
    robot = robot_from_options(params, mode)
    drive = _drive(params)
    from .task import check_task, sample
    from .task.check import region_label, task_regions

    reference = sample(task, float(drive.sample_period) if period is None else period)
    report = check_task(task, robot, drive, reference=reference)
    if plot_path is not None:
        from .task.plot import plot_task

        regions = task_regions(task, robot)
        plot_task(plot_path, reference, regions, [region_label(r) for r in regions],
                  f"{task_file.name}: {task.description}")
    if json_out:
        emit_json({**report.to_dict(), **({"plot": str(plot_path)} if plot_path is not None else {})})
        return
    _print_report(report)
    if plot_path is not None:
        click.echo(f"plot: {plot_path}")


def write_reference_csv(path: Path, reference: Any) -> Path:
    """Write ``reference`` as CSV, columns :data:`REFERENCE_COLUMNS` (SI), every float to 17 significant
    digits (exact on reading back), atomically (a temporary file beside it, then a rename)."""
    import numpy as np

    data = np.column_stack([reference.t, reference.q, reference.qd, reference.qdd])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    np.savetxt(tmp, data, fmt="%.17g", delimiter=",", header=",".join(REFERENCE_COLUMNS), comments="")
    tmp.replace(path)
    return path


@task_group.command("sample")
@_task_argument
@click.option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="The CSV file to write (columns t,x,y,vx,vy,ax,ay).")
@_period_option
@params_option
@json_option
def sample_command(task_file: Path, out: Path, period: float | None, params: Path | None,
                   json_out: bool) -> None:
    """Write a task's reference at the loop's period: one row per tick from t = 0, at rest at both ends."""
    from ._cli_common import check_output_file, emit_json
    from .task import load_task, sample

    task = load_task(task_file)
    check_output_file(out)
    if period is None:
        period = float(_drive(params).sample_period)
    reference = sample(task, period)
    write_reference_csv(out, reference)
    info = {"out": str(out), "samples": len(reference), "period_s": reference.period,
            "duration_s": reference.duration_s, "columns": list(REFERENCE_COLUMNS),
            "segments": [s.to_dict() for s in reference.segments]}
    if json_out:
        emit_json(info)
        return
    click.echo(f"redpar task sample: {out}: {len(reference)} rows at {reference.period * 1e3:g} ms "
               f"({reference.duration_s:.3f} s), columns {','.join(REFERENCE_COLUMNS)}")


def register(group: click.Group) -> None:
    """Add ``task`` to the ``redpar`` command group."""
    group.add_command(task_group)
