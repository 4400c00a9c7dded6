"""``redpar export`` and ``redpar deploy`` (thin shells over :mod:`redpar.deploy`)."""

from __future__ import annotations

from pathlib import Path

import click

from .._cli_common import emit_json, load_sections, mode_option, params_option, parse_mode
from ..errors import BoardError, InvalidInputError, SafetyTrip
from ..params import DriveParams, RobotParams, SMCGains

__all__ = ["register"]


def _parse_xy(text: str) -> tuple[float, float]:
    try:
        vals = tuple(float(t) for t in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 2:
        raise InvalidInputError(f"expected two comma-separated numbers x,y in metres, got {text!r}")
    return vals  # type: ignore[return-value]


def _hardware(params: Path | None, mode: str | None) -> tuple[RobotParams, DriveParams]:
    sec = load_sections(params)
    robot = sec.get("robot", RobotParams.paper())
    if mode is not None:
        robot = robot.replace(working_mode=parse_mode(mode))
    return robot, sec.get("drive", DriveParams())


@click.command("export")
@click.option(
    "--gains",
    "gains_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Tuned gains (JSON with gains.lam/k/beta, per-axis lists of 2); default: the paper's "
    "(or the [smc] table of --params).",
)
@click.option(
    "--out",
    "out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("controller.json"),
    show_default=True,
    help="Artifact file to write.",
)
@click.option("--target", default="0.3,0.1", show_default=True, help="Set point x,y [m].")
@click.option(
    "--velocity-cutoff-hz",
    type=float,
    default=None,
    help="Velocity estimator bandwidth [Hz] (default: redpar.sim's).",
)
@click.option(
    "--region",
    "region_kind",
    type=click.Choice(["certified", "disc"]),
    default="certified",
    show_default=True,
    help="Workspace guard: the verification's certified cells, or the conservative disc.",
)
@params_option
@mode_option
@click.option("--json", "json_out", is_flag=True, help="Print a JSON summary of the artifact.")
def export_cmd(
    gains_path: Path | None,
    out: Path,
    target: str,
    velocity_cutoff_hz: float | None,
    region_kind: str,
    params: Path | None,
    mode: str | None,
    json_out: bool,
) -> None:
    """Export the SMC controller as a versioned, hashed JSON artifact for `redpar deploy`."""
    from ..sim import DEFAULT_VELOCITY_CUTOFF_HZ
    from .artifact import build_artifact, gains_from_file, save_artifact
    from .region import certified_cells, conservative_disc

    robot, drive = _hardware(params, mode)
    sec = load_sections(params)
    if gains_path is not None:
        gains, source = gains_from_file(gains_path), f"file:{gains_path.name}"
    elif "smc" in sec:
        gains, source = sec["smc"], f"params:{params.name if params else ''}[smc]"
    else:
        gains, source = SMCGains.paper(), "paper (Λ = 7.5, K = 8, β = SMCGains.PAPER_BETA)"
    region = certified_cells(robot) if region_kind == "certified" else conservative_disc(robot)
    cutoff = DEFAULT_VELOCITY_CUTOFF_HZ if velocity_cutoff_hz is None else velocity_cutoff_hz
    if not cutoff > 0:
        raise InvalidInputError(f"--velocity-cutoff-hz must be > 0, got {cutoff}")
    art = build_artifact(
        robot, drive, gains, _parse_xy(target), region=region, velocity_cutoff_hz=cutoff, gains_source=source
    )
    save_artifact(art, out)
    info = {
        "artifact": str(out),
        "content_hash": art.content_hash,
        "gains": art.doc["controller"]["gains"],
        "gains_source": source,
        "target_m": list(art.target),
        "region": art.region.shape,
        "region_source": art.region.source,
        "limits": art.limits.to_dict(),
    }
    if json_out:
        emit_json(info)
        return
    g = info["gains"]
    click.echo(f"wrote {out} (sha256 {art.content_hash[:16]}…)")
    click.echo(f"  SMC Λ = {g['lam']}, K = {g['k']}, β = {g['beta']}  ({source})")
    click.echo(f"  target {list(art.target)} m; region: {art.region.shape} from {art.region.source}")
    click.echo(
        f"  limits: torque {list(art.limits.torque_nm)} N·m, |q̇| ≤ {art.limits.task_speed_m_s} m/s, "
        f"closure ≤ {art.limits.closure_residual_m} m, watchdog {art.limits.watchdog_s * 1e3:.0f} ms"
    )


@click.command("deploy")
@click.option(
    "--artifact",
    "artifact_path",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="Controller artifact from `redpar export`.",
)
@click.option("--board", type=click.Choice(["sim", "comedi"]), default="sim", show_default=True)
@click.option("--duration", type=float, default=10.0, show_default=True, help="Run length [s].")
@click.option(
    "--out",
    "out",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("out/deploy"),
    show_default=True,
    help="Directory for log.bin/log.json, summary.json and plots.",
)
@click.option("--dry-run", is_flag=True, help="Outputs disabled: compute and log, but write 0 V.")
@click.option(
    "--realtime/--no-realtime",
    default=None,
    help="SCHED_FIFO, mlockall and CPU affinity when permitted (default: on for comedi, off for sim).",
)
@click.option(
    "--spin-us",
    type=float,
    default=200.0,
    show_default=True,
    help="Spin (instead of sleep) for the last µs before each deadline.",
)
@click.option("--cpu", type=int, default=None, help="CPU to pin the loop to (default: the last one).")
@click.option("--device", default="/dev/comedi0", show_default=True, help="Comedi device (--board comedi).")
@click.option("--ao-subdevice", type=int, default=1, show_default=True)
@click.option("--ao-channels", default="0,1,2", show_default=True)
@click.option("--enc-subdevice", type=int, default=5, show_default=True)
@click.option("--enc-channels", default="0,1,2", show_default=True)
@click.option(
    "--start", default=None, help="Simulated start pose x,y [m] (--board sim; default: the centroid)."
)
@click.option("--no-plots", is_flag=True, help="Skip the PNG plots.")
@params_option
@click.option("--json", "json_out", is_flag=True, help="Print the summary as JSON.")
def deploy_cmd(
    artifact_path: Path,
    board: str,
    duration: float,
    out: Path,
    dry_run: bool,
    realtime: bool | None,
    spin_us: float,
    cpu: int | None,
    device: str,
    ao_subdevice: int,
    ao_channels: str,
    enc_subdevice: int,
    enc_channels: str,
    start: str | None,
    no_plots: bool,
    params: Path | None,
    json_out: bool,
) -> int:
    """Run the exported controller at 1 kHz on the simulated board or the Sensoray 626 (Comedi)."""
    from .artifact import HardwareProfile, load_artifact
    from .loop import LoopConfig
    from .runner import deploy

    if not (duration > 0):
        raise InvalidInputError(f"--duration must be > 0 s, got {duration}")
    robot, drive = _hardware(params, None)
    art = load_artifact(artifact_path, HardwareProfile(robot, drive))
    if board == "sim":
        from .sim_board import SimBoard

        b = SimBoard(q0=None if start is None else _parse_xy(start))
    else:
        from .comedi_board import ComediBoard

        def chans(text: str, name: str) -> tuple[int, ...]:
            try:
                vals = tuple(int(t) for t in text.split(","))
            except ValueError:
                vals = ()
            if len(vals) != 3:
                raise InvalidInputError(
                    f"{name}: expected three comma-separated channel numbers, got {text!r}"
                )
            return vals

        b = ComediBoard(
            device=device,
            ao_subdevice=ao_subdevice,
            ao_channels=chans(ao_channels, "--ao-channels"),
            enc_subdevice=enc_subdevice,
            enc_channels=chans(enc_channels, "--enc-channels"),
            dry_run=dry_run,
        )
    rt = (board == "comedi") if realtime is None else realtime
    if not (0.0 <= spin_us <= 1e6 * art.sample_period):
        raise InvalidInputError(f"--spin-us must be in [0, {1e6 * art.sample_period:g}], got {spin_us}")
    cfg = LoopConfig(duration_s=duration, dry_run=dry_run, realtime=rt, cpu=cpu, spin_s=spin_us * 1e-6)
    click.echo(
        f"redpar deploy: {artifact_path} (sha256 {art.content_hash[:12]}…) on {b.name} for {duration:g} s"
        + (" — DRY RUN, outputs disabled" if dry_run else ""),
        err=True,
    )
    b.configure(art)  # a missing library or device fails here, before anything is written or logged
    summary = deploy(art, b, cfg, out_dir=out, plots=not no_plots, raise_on_stop=False)
    if json_out:
        emit_json(summary)
    else:
        _print_summary(summary, out)
    reason = summary["stop_reason"]
    if reason in ("SIGINT", "SIGTERM"):
        click.echo(f"redpar deploy: stopped by {reason}; outputs zeroed", err=True)
        return 130 if reason == "SIGINT" else 143
    if reason in ("safety", "watchdog", "fault"):
        ev = summary["safety_events"][-1] if summary["safety_events"] else {"kind": reason, "detail": ""}
        msg = f"{reason} stop: {ev['kind']}: {ev['detail']} (outputs zeroed; {out / 'summary.json'})"
        raise BoardError(msg) if reason == "fault" else SafetyTrip(msg)
    return 0


def _print_summary(s: dict, out: Path) -> None:
    echo = click.echo
    echo(
        f"ticks {s['ticks']}, overruns {s['overruns']} (missed deadlines {s['missed_deadlines']}), "
        f"stop: {s['stop_reason']}"
    )
    for key, label in (("lateness_us", "lateness"), ("compute_us", "compute"), ("cycle_us", "cycle")):
        p = s[key]
        echo(
            f"  {label:<9} p50 {p['p50']:8.1f}  p99 {p['p99']:8.1f}  p99.9 {p['p999']:8.1f}  "
            f"max {p['max']:9.1f} µs"
        )
    fe = s["final_error_m"]
    echo(f"  final error {fe * 1e3:.3f} mm" if fe is not None else "  final error: n/a")
    echo(
        f"  saturated ticks {s['saturated_ticks']}, stale reads {s['stale_reads']}, "
        f"safety events {len(s['safety_events'])}"
    )
    for ev in s["safety_events"]:
        echo(f"    tick {ev['tick']} t={ev['t_s']:.3f} s {ev['kind']}: {ev['detail']}")
    for m in s["realtime"]:
        echo(f"  {m}")
    echo(
        f"  wrote {out}/summary.json, log.bin, log.json"
        + ("" if not (out / "timing.png").exists() else ", timing.png, tracking.png")
    )


def register(group: click.Group) -> None:
    """Add ``export`` and ``deploy`` to the ``redpar`` command group."""
    group.add_command(export_cmd)
    group.add_command(deploy_cmd)
