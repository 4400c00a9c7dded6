"""``redpar excite`` and ``redpar identify`` (thin shells over :mod:`redpar.identify.pipeline`, imported in
the commands after their inputs are checked: importing this module is cheap, :mod:`redpar._cli_common`)."""

from __future__ import annotations

from pathlib import Path

import click

from .._cli_common import (
    INPUT_PATH,
    InputPath,
    check_in_workspace,
    check_number,
    check_output_dir,
    check_output_file,
    closed_loop_xla,
    emit_json,
    load_sections,
    params_option,
    parse_point,
    seed_option,
)
from .._progress import progress_option, stage
from ..errors import BoardError, InvalidInputError, SafetyTrip
from .csv_format import CSV_COLUMNS

__all__ = ["register"]


@click.command("excite")
@params_option
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Directory for the log (log.bin/log.json), summary.json and excitation.json.")
@click.option("--duration", type=float, default=20.0, show_default=True,
              help="Run length [s]: a whole number of periods of --base-hz.")
@click.option("--board", type=click.Choice(["sim", "comedi"]), default="sim", show_default=True)
@click.option("--plant-params", "plant_params", type=InputPath("file", "parameter file"), default=None,
              help="TOML file of the TRUE simulated plant ([robot] masses/payload, [drive] rotor inertia, "
                   "[friction] per joint) when it differs from --params (--board sim only).")
@seed_option
@click.option("--base-hz", type=float, default=0.2, show_default=True, help="Base frequency f0 [Hz].")
@click.option("--harmonics", type=int, default=5, show_default=True, help="Harmonics of the Fourier series.")
@click.option("--start", default=None, help="Start (and end) pose x,y [m] (default: the base centroid); the "
                                           "robot must be at rest there when the run starts.")
@click.option("--virtual-clock", is_flag=True,
              help="--board sim: run faster than real time on a virtual clock (tests, demos).")
@click.option("--realtime/--no-realtime", default=None,
              help="SCHED_FIFO, mlockall, CPU affinity (default: on for comedi, off for sim).")
@click.option("--device", default="/dev/comedi0", show_default=True, help="Comedi device (--board comedi).")
@click.option("--no-plots", is_flag=True, help="Skip the PNG plots.")
@click.option("--json", "json_out", is_flag=True, help="Print the summary as JSON.")
@progress_option
def excite_cmd(params: Path | None, out: Path, duration: float, board: str, plant_params: Path | None,
               seed: int, base_hz: float, harmonics: int, start: str | None, virtual_clock: bool,
               realtime: bool | None, device: str, no_plots: bool, json_out: bool) -> int:
    """Run an excitation trajectory for identification through the deploy loop (all of its safety).

    The trajectory is a periodic Fourier series in task space about the start pose, designed for the
    smallest condition number of the identification regressor within the region, speed, acceleration and
    torque limits; it starts and ends at rest.  A PD + model-feedforward tracker runs it at 1 kHz and the
    usual deploy log is written; then run `redpar identify --log DIR`.
    """
    check_number("--duration", duration, 0.0, 3600.0, lo_open=True, unit="s")
    check_number("--base-hz", base_hz, 0.0, 5.0, lo_open=True, unit="Hz")
    check_number("--harmonics", harmonics, 2, 12)
    check_output_dir(out)
    sections = load_sections(params)
    truth_sections = None
    if plant_params is not None:
        if board != "sim":
            raise InvalidInputError("--plant-params describes a simulated plant: use it with --board sim")
        truth_sections = load_sections(plant_params)
    if virtual_clock and board != "sim":
        raise InvalidInputError("--virtual-clock runs the simulated board only")
    q0 = None if start is None else parse_point(start, "--start")  # two finite numbers, else exit 3
    if q0 is not None:
        from ..params import RobotParams

        check_in_workspace(q0, sections.get("robot", RobotParams.paper()), "--start")
    closed_loop_xla()  # the simulated plant's step, before JAX starts
    from .excitation import ExcitationSpec
    from .pipeline import Prior, excite

    spec = ExcitationSpec(duration_s=duration, base_hz=base_hz, harmonics=harmonics, seed=seed)
    prior = Prior.from_sections(sections)
    truth = None if truth_sections is None else Prior.from_sections(truth_sections)
    clock = None
    b = None  # --board sim: excite() builds the simulated plant (truth, start pose, clock)
    if board == "sim":
        from ..deploy.clock import VirtualClock

        clock = VirtualClock() if virtual_clock else None
    else:
        from ..deploy.comedi_board import ComediBoard

        b = ComediBoard(device=device)
    rt = (board == "comedi") if realtime is None else realtime
    summary = excite(prior, out, spec, board=b, start=q0, clock=clock, realtime=rt, plots=not no_plots,
                     truth=truth)
    exc = summary["excitation"]
    if json_out:
        emit_json(summary)
    else:
        m = exc["excitation"]["metrics"]
        click.echo(f"redpar excite ({duration:g} s, f0 = {base_hz:g} Hz, {harmonics} harmonics, seed {seed}, "
                   f"{board}): ticks {summary['ticks']}, stop: {summary['stop_reason']}")
        click.echo(f"  design: condition number "
                   f"{m['condition_number']:.3g}, excursion {m['max_excursion_m'] * 1e3:.1f} mm, speed "
                   f"{m['max_speed_m_s']:.3f} m/s, torque {m['max_torque_nm']:.3f} N·m")
        err = exc.get("max_tracking_error_m")
        if err is not None:
            click.echo(f"  max tracking error {err * 1e3:.3f} mm; wrote {out}/log.bin, log.json, "
                       f"summary.json, excitation.json")
    reason = summary["stop_reason"]
    if reason in ("SIGINT", "SIGTERM"):
        click.echo(f"redpar excite: stopped by {reason}; outputs zeroed", err=True)
        return 130 if reason == "SIGINT" else 143
    if reason in ("safety", "watchdog", "fault"):
        ev = summary["safety_events"][-1] if summary["safety_events"] else {"kind": reason, "detail": ""}
        msg = f"{reason} stop: {ev['kind']}: {ev['detail']} (outputs zeroed; {out / 'summary.json'})"
        raise BoardError(msg) if reason == "fault" else SafetyTrip(msg)
    return 0


@click.command("identify", epilog=(
    "CSV format: a header line that is exactly " + ",".join(CSV_COLUMNS) + ", then one row per sample at "
    "1 kHz: t [s] strictly increasing; theta1..3 [rad] the actuated joint angles as read from the encoders; "
    "tau1..3 [N·m] the joint torques applied at t."))
@click.option("--log", "logs", multiple=True, type=InputPath("dir", "log directory"),
              help="A deploy/excite log directory (repeatable).")
@click.option("--csv", "csvs", multiple=True, type=InputPath("file", "CSV file"),
              help="A CSV file t,theta1,theta2,theta3,tau1,tau2,tau3 at 1 kHz (repeatable).")
@click.option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="The identified parameter file (TOML) to write.")
@click.option("--validate", "validate", multiple=True, type=INPUT_PATH,
              help="Held-out data (a log directory or a CSV file; repeatable) for the validation R².")
@params_option
@click.option("--report-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Where identify.json, report.md and identify_validation.png go (default: next to --out).")
@click.option("--truth", type=InputPath("file", "parameter file"), default=None,
              help="A parameter file of the true plant (simulation): the report compares the estimates "
                   "with it.")
@click.option("--cutoff-hz", type=float, default=None,
              help="Low-pass cutoff of the zero-phase filter [Hz] (default 8).")
@click.option("--json", "json_out", is_flag=True, help="Print identify.json on stdout.")
@progress_option
def identify_cmd(logs: tuple[Path, ...], csvs: tuple[Path, ...], out: Path, validate: tuple[Path, ...],
                 params: Path | None, report_dir: Path | None, truth: Path | None, cutoff_hz: float | None,
                 json_out: bool) -> int:
    """Identify friction, rotor inertia and payload from logs or CSV data; write a --params file.

    Fits the closed chain's task-space inverse dynamics (linear in the parameters; regressor by autodiff)
    by weighted least squares and, with physical-consistency constraints, by cvxpy; the parameters the data
    cannot separate are named in the report.  Every field not identified is kept from --params.
    """
    if not logs and not csvs:
        raise InvalidInputError("give the data: --log DIR and/or --csv FILE (repeatable)")
    if cutoff_hz is not None:
        check_number("--cutoff-hz", cutoff_hz, 0.0, 500.0, lo_open=True, hi_open=True, unit="Hz")
    check_output_file(out)
    if report_dir is not None:
        check_output_dir(report_dir, "--report-dir")
    base = load_sections(params)
    truth_sections = load_sections(truth) if truth is not None else None
    from .data import DEFAULT_CUTOFF_HZ
    from .pipeline import Prior, identify
    from .report import report_dict, write_outputs

    prior = Prior.from_sections(base)
    truth_p = Prior.from_sections(truth_sections) if truth_sections is not None else None
    with stage(f"identification from {len(logs) + len(csvs)} data set(s): filtering, least squares, the "
               "physically consistent estimate", compiling="the regressor"):
        res = identify([*logs, *csvs], prior, validate=validate,
                       cutoff_hz=DEFAULT_CUTOFF_HZ if cutoff_hz is None else cutoff_hz)
    rd = out.parent if report_dir is None else report_dir
    with stage("writing the parameter file, identify.json, report.md and the figure"):
        paths = write_outputs(res, out, rd, base, truth_p)
    if json_out:
        emit_json(report_dict(res, truth_p))
        return 0
    click.echo(f"redpar identify: {res.samples.fit.sum()} of {res.samples.t.size} samples fitted, condition "
               f"number {res.wls.condition_number:.3g}, {res.timings_s['total']:.2f} s")
    for r in report_dict(res, truth_p)["estimates"]:
        tr = (f"  (truth {r['truth']:.5g}, {100 * r['rel_error']:+.1f} %)"
              if r.get("rel_error") is not None else "")
        click.echo(f"  {r['name']:<24} {r['estimate']:.5g} ± {r['sigma']:.2g} {r['unit']}{tr}")
    v = res.validation
    click.echo(f"  validation ({v['on']}): R² = {v['r2']:.4f}, RMS {v['rms_n'] * 1e3:.3g} mN")
    click.echo(f"  wrote {paths['params']}, {paths['json']}, {paths['report']}, {paths['plot']}")
    return 0


def register(group: click.Group) -> None:
    """Add ``excite`` and ``identify`` to the ``redpar`` command group."""
    group.add_command(excite_cmd)
    group.add_command(identify_cmd)
