"""``redpar export`` and ``redpar deploy`` (thin shells over :mod:`redpar.deploy`, imported in the commands
after their inputs are checked: importing this module is cheap, :mod:`redpar._cli_common`)."""

from __future__ import annotations

import math
import os
import shutil
import signal
from pathlib import Path
from typing import TYPE_CHECKING

import click

from .. import _signals
from .._cli_common import (
    InputPath,
    check_in_workspace,
    check_number,
    check_output_dir,
    check_output_file,
    closed_loop_xla,
    emit_json,
    load_sections,
    mode_option,
    params_option,
    parse_mode,
    parse_point,
)
from .._progress import progress_option, stage
from ..errors import EXIT_CODES, BoardError, InvalidInputError, SafetyTrip, one_line
from .bounds import MAX_DURATION_S

if TYPE_CHECKING:
    from ..params import DriveParams, RobotParams
    from ..task import Task
    from ..tuned import TunedGains

__all__ = ["register"]


def _parse_channels(text: str, name: str) -> tuple[int, int, int]:
    try:
        vals = tuple(int(t) for t in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(0 <= v <= 255 for v in vals):
        raise InvalidInputError(f"{name}: expected three comma-separated channel numbers 0..255, got "
                                f"{text!r:.80}")
    return vals  # type: ignore[return-value]


def _gains_file(path: Path) -> TunedGains:
    """``--gains FILE``: the tuning output, constant gains or a gain schedule
    (:func:`redpar.tuned.load_tuned`, the one reader), an input file like ``--params`` (errors are exit 3,
    naming the option)."""
    from ..tuned import load_tuned

    try:
        return load_tuned(path)
    except InvalidInputError as exc:
        raise InvalidInputError(f"--gains: {one_line(str(exc))}") from exc


def _task_file(path: Path | None) -> Task | None:
    """``--task FILE``: the task file, parsed and validated before JAX (:func:`redpar.task.load_task`; a
    fault is exit 3 naming the option, the file, the table and the key)."""
    if path is None:
        return None
    from ..task import load_task

    try:
        return load_task(path)
    except InvalidInputError as exc:
        raise InvalidInputError(f"--task: {one_line(str(exc))}") from exc


def _tuned_task(tuned: TunedGains, where: str) -> Task | None:
    """The task ``tuned.json`` was tuned for (its ``task``, the ``[task]`` table of
    :func:`redpar.task.task_to_dict`), or ``None`` when it names none (exit 3 for one that does not parse)."""
    if tuned.task is None:
        return None
    from ..task import task_from_dict

    try:
        return task_from_dict({"task": dict(tuned.task)}, f"{where}: task")
    except InvalidInputError as exc:
        raise InvalidInputError(f"--gains: {one_line(str(exc))}") from exc


def _tuned_centre(tuned: TunedGains, task: Task | None, robot: RobotParams) -> tuple[float, float]:
    """Where the gains of ``tuned.json`` were tuned: the centre of its set-point task (the ``disc`` of
    ``task``, tuning's default), else of its schedule's domain, else the base centroid (the centre of tuning's
    default disc, :func:`redpar.task.default_task`)."""
    if task is not None and task.disc is not None:
        return float(task.disc.centre_m[0]), float(task.disc.centre_m[1])
    if tuned.schedule is not None:
        lo, hi = tuned.schedule.lo, tuned.schedule.hi
        return 0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])
    from ..task import default_task

    disc = default_task(robot).disc
    assert disc is not None
    return float(disc.centre_m[0]), float(disc.centre_m[1])


def _load_artifact(path: Path, hardware: object, allow_unsafe: tuple[str, ...]) -> object:
    from .artifact import load_artifact

    try:
        return load_artifact(path, hardware, allow_unsafe=allow_unsafe)  # type: ignore[arg-type]
    except InvalidInputError as exc:  # a missing or unreadable file
        raise InvalidInputError(f"--artifact: {one_line(str(exc))}") from exc


def _task_info(art: object) -> dict:
    """What the JSON output says of an artifact's task (:func:`redpar.deploy.tracking.task_info`)."""
    from .tracking import task_info

    return task_info(art.task, art.reference())  # type: ignore[attr-defined]


def _beta_info(art: object) -> dict:
    """The artifact's β limit for the JSON output (``beta_limit``: the keys of
    :meth:`redpar.envelope.BetaLimit.to_dict`; ``None`` for a schedule, whose limit is per pose)."""
    lim = getattr(art, "beta_limit", None)
    return {"beta_limit": None if lim is None else lim.to_dict()}


def _beta_line(art: object) -> str:
    lim = getattr(art, "beta_limit", None)
    if lim is None:
        return "  β limit: per pose of the schedule (every pose of the region's grid inside its bound)"
    return f"  {lim.line()}"


def _hardware(params: Path | None, mode: str | None) -> tuple[RobotParams, DriveParams]:
    """The robot and drives of ``--params`` (the paper's and the defaults without it), refused (exit 3, naming
    the field) outside the envelope's physical ranges before anything is computed with them."""
    from ..envelope import physical_violations
    from ..params import DriveParams, RobotParams

    sec = load_sections(params)
    robot = sec.get("robot", RobotParams.paper())
    if mode is not None:
        robot = robot.replace(working_mode=parse_mode(mode))
    drive = sec.get("drive", DriveParams())
    bad = physical_violations(robot, drive)
    if bad:
        raise InvalidInputError(f"--params {params}: not a physically sensible rig: "
                                + "; ".join(v.message for v in bad))
    return robot, drive


#: ``--allow-unsafe FIELD`` (repeatable): downgrade that field's safe-envelope refusal to a warning.
allow_unsafe_option = click.option(
    "--allow-unsafe",
    "allow_unsafe",
    multiple=True,
    metavar="FIELD",
    help="Accept a value outside the artifact's safe envelope for FIELD (e.g. beta, limits.watchdog_s; "
    "repeatable; for experiments: warned about and recorded).",
)


def _warn_unsafe(art: object) -> None:
    for line in getattr(art, "envelope_warnings", ()):
        click.echo(f"redpar: warning: {line}", err=True)


@click.command("export")
@click.option(
    "--gains",
    "gains_path",
    type=InputPath("file", "gains file"),
    default=None,
    help="Tuned gains: tuned.json with constant gains (gains.lam/k/beta, per-axis lists of 2) or a gain "
    "schedule (carried in the artifact; the gains at --target as its constant gains), and its "
    "velocity_cutoff_hz unless --velocity-cutoff-hz is given; default: the paper's (or the [smc] table of "
    "--params).",
)
@click.option(
    "--out",
    "out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("controller.json"),
    show_default=True,
    help="Artifact file to write.",
)
@click.option("--target", default=None,
              help="Set point x,y [m] of a set-point artifact (default: with --gains, where the gains were "
                   "tuned — the centre of tuned.json's targets; without, 0.3,0.1, the paper's SMC target, "
                   "when the region holds it, else the region's grid node nearest the base centroid).")
@click.option("--task", "task_path", type=InputPath("file", "task file"), default=None,
              help="A task file (TOML, docs/tasks.md) for the controller to follow; checked at every "
                   "sample against the safe envelope (default: the task tuned.json was tuned for, if any).")
@click.option(
    "--velocity-cutoff-hz",
    type=float,
    default=None,
    help="Velocity estimator bandwidth [Hz] (default: the --gains file's velocity_cutoff_hz, else "
    "redpar.sim's).",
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
@allow_unsafe_option
@click.option("--json", "json_out", is_flag=True, help="Print a JSON summary of the artifact.")
@progress_option
def export_cmd(
    gains_path: Path | None,
    out: Path,
    target: str | None,
    task_path: Path | None,
    velocity_cutoff_hz: float | None,
    region_kind: str,
    params: Path | None,
    mode: str | None,
    allow_unsafe: tuple[str, ...],
    json_out: bool,
) -> None:
    """Export the SMC controller as a versioned, hashed JSON artifact for `redpar deploy`."""
    from ..params import SMCGains

    # every input is checked before any work, and nothing is written before all of them passed
    if target is not None and task_path is not None:
        raise click.UsageError("give --target (a set point) or --task (a task to follow), not both")
    xy = None if target is None else parse_point(target, "--target")
    task = _task_file(task_path)  # before JAX: a bad task file is one line at once
    check_output_file(out)
    robot, drive = _hardware(params, mode)
    if xy is not None:
        check_in_workspace(xy, robot, "--target")  # before JAX: a point no arm reaches, or in millimetres
    tuned = None if gains_path is None else _gains_file(gains_path)
    if tuned is not None and xy is None and task is None:  # where the gains were tuned, or what for
        tuned_for = _tuned_task(tuned, str(gains_path))
        if tuned_for is not None and tuned_for.kind != "disc":
            task = tuned_for
        else:
            xy = _tuned_centre(tuned, tuned_for, robot)
    sec = load_sections(params)
    nyquist = 0.5 / float(drive.sample_period)
    if velocity_cutoff_hz is not None:  # checked before JAX when given (the default after, below)
        check_number("--velocity-cutoff-hz", velocity_cutoff_hz, 0.0, nyquist, lo_open=True, hi_open=True,
                     unit="Hz (below the Nyquist frequency of the drive's sample period)")
    closed_loop_xla()
    from ..envelope import check_allow_unsafe, clip_region, default_region, default_target
    from ..sim import DEFAULT_VELOCITY_CUTOFF_HZ
    from .artifact import build_artifact, save_artifact
    from .region import conservative_disc

    check_allow_unsafe(allow_unsafe)  # an unknown FIELD is exit 3 before any work
    cutoff = DEFAULT_VELOCITY_CUTOFF_HZ if velocity_cutoff_hz is None else velocity_cutoff_hz
    check_number("--velocity-cutoff-hz", cutoff, 0.0, nyquist, lo_open=True, hi_open=True,
                 unit="Hz (below the Nyquist frequency of the drive's sample period)")
    gains: SMCGains | None = None
    schedule = None
    if tuned is not None:
        assert gains_path is not None
        source = f"file:{gains_path.name}"
        if velocity_cutoff_hz is None:  # the bandwidth the gains were tuned with
            cutoff = tuned.cutoff_or(cutoff)
            check_number(f"--gains {gains_path}: velocity_cutoff_hz", cutoff, 0.0, nyquist, lo_open=True,
                         hi_open=True, unit="Hz (below the Nyquist frequency of the drive's sample period)")
        if tuned.schedule is not None:
            schedule = tuned.schedule
            source += " (schedule)"
        else:
            assert tuned.gains is not None
            g = tuned.gains
            gains = SMCGains(lam=list(g.lam), k=list(g.k), beta=list(g.beta))
    elif "smc" in sec:
        gains, source = sec["smc"], f"params:{params.name if params else ''}[smc]"
    else:
        gains, source = SMCGains.paper(), "paper (Λ = 7.5, K = 8, β = SMCGains.PAPER_BETA)"
    with stage(f"the workspace region ({region_kind})"):
        region = default_region(robot) if region_kind == "certified" else conservative_disc(robot)
    if schedule is not None:  # the schedule defines gains inside its domain only: the region's cells there
        region = clip_region(region, schedule.lo, schedule.hi)
    if xy is None and task is None:
        xy = default_target(robot, region)
    what = "the exact β limit over the region" + ("" if task is None else ", the task at every sample")
    with stage(f"building the artifact and checking its safe envelope ({what})"):
        art = build_artifact(
            robot,
            drive,
            gains,
            xy,
            region=region,
            velocity_cutoff_hz=cutoff,
            gains_source=source,
            allow_unsafe=allow_unsafe,
            schedule=schedule,
            task=task,
        )
    _warn_unsafe(art)
    save_artifact(art, out)
    info = {
        "artifact": str(out),
        "content_hash": art.content_hash,
        "gains": art.doc["controller"]["gains"],
        "gains_source": source,
        "schedule": art.schedule is not None,
        "target_m": list(art.target),
        "task": None if art.task is None else _task_info(art),
        "region": art.region.shape,
        "region_source": art.region.source,
        "limits": art.limits.to_dict(),
        "velocity_cutoff_hz": art.velocity_cutoff_hz,
        **_beta_info(art),
    }
    if json_out:
        emit_json(info)
        return
    g = info["gains"]
    click.echo(f"wrote {out} (sha256 {art.content_hash[:16]}…)")
    click.echo(f"  SMC Λ = {g['lam']}, K = {g['k']}, β = {g['beta']}  ({source})")
    if art.schedule is not None:
        sc = art.schedule
        click.echo(f"  gain schedule over x [{sc.lo[0]:g}, {sc.hi[0]:g}], y [{sc.lo[1]:g}, {sc.hi[1]:g}] m "
                   f"({sc.shape[0]} × {sc.shape[1]} control points); the gains above are its gains at the "
                   "target")
    if art.task is not None:
        t = info["task"]
        click.echo(f"  task {t['name'] or task_path or 'from ' + str(gains_path)}: {t['description']}; "
                   f"{t['samples']} samples, {t['duration_s']:g} s, from {list(art.target)} m; path "
                   f"tolerance {t['path_tolerance_m'] * 1e3:g} mm, goal tolerance "
                   f"{t['goal_tolerance_m'] * 1e3:g} mm")
    else:
        click.echo(f"  target {list(art.target)} m (a set point)")
    click.echo(f"  region: {art.region.shape} from {art.region.source}")
    click.echo(
        f"  limits: torque {list(art.limits.torque_nm)} N·m, |q̇| ≤ {art.limits.task_speed_m_s} m/s, "
        f"closure ≤ {art.limits.closure_residual_m} m, watchdog {art.limits.watchdog_s * 1e3:.0f} ms"
    )
    click.echo(_beta_line(art))


@click.command("deploy")
@click.option(
    "--artifact",
    "artifact_path",
    type=InputPath("file", "artifact file"),
    required=True,
    help="Controller artifact from `redpar export`.",
)
@click.option("--task", "task_path", type=InputPath("file", "task file"), default=None,
              help="Follow this task file (TOML, docs/tasks.md) with the artifact's gains, checked against "
                   "the safe envelope at every sample as `redpar export --task` checks it (default: the "
                   "artifact's own task, or its set point).")
@click.option("--board", type=click.Choice(["sim", "comedi"]), default="sim", show_default=True)
@click.option("--duration", type=float, default=None,
              help="Run length [s] (default: the task's length; a set point: 10 s).  Shorter ends the task "
                   "early; longer holds its last point.")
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
    "--start", default=None,
    help="Simulated start pose x,y [m] (--board sim; default: where the task starts, else the centroid)."
)
@click.option("--virtual-time", is_flag=True,
              help="--board sim only: run on a virtual clock, as fast as the machine computes (the plant "
                   "advances by the loop's period per tick; no deadline waits, no watchdog thread, and the "
                   "timing figures measure computation only).  For demos and scripted checks.")
@click.option("--no-plots", is_flag=True, help="Skip the PNG plots.")
@params_option
@allow_unsafe_option
@click.option("--json", "json_out", is_flag=True, help="Print the summary as JSON.")
@progress_option
def deploy_cmd(
    artifact_path: Path,
    task_path: Path | None,
    board: str,
    duration: float | None,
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
    virtual_time: bool,
    no_plots: bool,
    params: Path | None,
    allow_unsafe: tuple[str, ...],
    json_out: bool,
) -> int:
    """Run the exported controller at 1 kHz on the simulated board or the Sensoray 626 (Comedi)."""
    # every input is checked before any file is created and before the board is touched (and before JAX)
    if duration is not None:
        check_number("--duration", duration, 0.0, MAX_DURATION_S, lo_open=True, unit="s")
    check_number("--spin-us", spin_us, 0.0, None, unit="µs")
    if cpu is not None:
        check_number("--cpu", cpu, 0, (os.cpu_count() or 1) - 1)
    check_number("--ao-subdevice", ao_subdevice, 0, 255)
    check_number("--enc-subdevice", enc_subdevice, 0, 255)
    ao = _parse_channels(ao_channels, "--ao-channels")
    enc = _parse_channels(enc_channels, "--enc-channels")
    q0 = None if start is None else parse_point(start, "--start")
    if virtual_time and board != "sim":
        raise click.UsageError("--virtual-time needs --board sim (a real board runs on the real clock)")
    task = _task_file(task_path)  # before JAX: a bad task file is one line at once
    check_output_dir(out)
    robot, drive = _hardware(params, None)
    if q0 is not None:
        check_in_workspace(q0, robot, "--start")
    closed_loop_xla()
    from .artifact import HardwareProfile
    from .log import RECORD_BYTES
    from .loop import LoopConfig
    from .runner import deploy

    with stage("checking the artifact against the hardware and its safe envelope"):
        art = _load_artifact(artifact_path, HardwareProfile(robot, drive), allow_unsafe)
    if task is not None:
        from .artifact import with_task

        with stage("checking the task with the artifact's gains against the safe envelope at every sample"):
            art = with_task(art, task, allow_unsafe, source=f"--task {task_path}")
    ref = art.reference()  # type: ignore[attr-defined]
    if duration is None:  # the task's length: one tick per row of its reference
        duration = 10.0 if ref is None else len(ref) * art.sample_period
    if not spin_us <= 1e6 * art.sample_period:
        raise InvalidInputError(f"--spin-us must be in [0, {1e6 * art.sample_period:g}], got {spin_us}")
    _check_disk(out, duration, art.sample_period, RECORD_BYTES)
    _warn_unsafe(art)
    if board == "sim":
        from .clock import VirtualClock
        from .sim_board import SimBoard

        clock = VirtualClock() if virtual_time else None
        b = SimBoard(q0=q0, clock=clock)
    else:
        from .comedi_board import ComediBoard

        clock = None

        b = ComediBoard(
            device=device,
            ao_subdevice=ao_subdevice,
            ao_channels=ao,
            enc_subdevice=enc_subdevice,
            enc_channels=enc,
            dry_run=dry_run,
        )
    rt = (board == "comedi") if realtime is None else realtime
    cfg = LoopConfig(duration_s=duration, dry_run=dry_run, realtime=rt, cpu=cpu, spin_s=spin_us * 1e-6)
    following = "" if ref is None else f", following {art.task.description}"  # type: ignore[attr-defined]
    banner = (
        f"redpar deploy: {artifact_path} (sha256 {art.content_hash[:12]}…) on {b.name} for {duration:g} s"
        + following + (" — DRY RUN, outputs disabled" if dry_run else "")
    )
    # The folder's run lock first: a second deploy into the same --out is refused (exit 3) before it opens
    # the device (its configure would write 0 V on the first run's channels).  Then, from the banner on, a
    # SIGINT/SIGTERM zeroes whatever the board has (nothing before it opens the device) and stops the run at
    # its first tick, with the stop in summary.json, instead of ending the process at once.  The one
    # registration spans configure *and* the run: a signal between the two (configure returns, the loop has
    # not yet registered its own) is recorded and stops the loop at its first tick, never an exit without
    # summary.json.  A missing library or device fails in configure, before anything is logged.
    from .runlock import RunLock

    with RunLock(out) as lock, _signals.live_outputs(b.zero_outputs):
        click.echo(banner, err=True)
        try:
            with stage(f"configuring {b.name}"):
                b.configure(art)
        except BaseException:
            lock.discard()  # nothing was written: leave --out as it was
            raise
        summary = deploy(art, b, cfg, out_dir=out, clock=clock, plots=not no_plots, raise_on_stop=False,
                         lock=lock)
    if json_out:
        emit_json({**summary, **_beta_info(art)})
    else:
        _print_summary(summary, out)
        click.echo(_beta_line(art))
    reason = summary["stop_reason"]
    if reason in ("SIGINT", "SIGTERM"):
        sig = signal.Signals[reason]
        _signals.announce(sig)  # the one line (the CLI prints it once, whoever recorded the signal)
        return _signals.exit_code(sig)
    if reason in ("safety", "watchdog", "fault", "simulator_overrun"):
        ev = summary["safety_events"][-1] if summary["safety_events"] else {"kind": reason, "detail": ""}
        msg = f"{reason} stop: {ev['kind']}: {ev['detail']} (outputs zeroed; {out / 'summary.json'})"
        if reason == "fault" and summary.get("fault_source") not in (None, "board"):
            # the control law (or redpar itself) raised: a bug, not the board's fault
            click.echo(f"redpar: internal error: {one_line(msg)} (fault source: {summary['fault_source']})",
                       err=True)
            return EXIT_CODES["internal"]
        raise BoardError(msg) if reason in ("fault", "simulator_overrun") else SafetyTrip(msg)
    return 0


#: Free space kept beyond a deploy's log (the summary, plots, the file system's own margin), bytes.
_DISK_MARGIN_BYTES = 64 * 2**20


def _check_disk(out: Path, duration: float, sample_period: float, record_bytes: int) -> None:
    """Refuse (exit 3) a ``--duration`` whose log would not fit on ``out``'s file system: the log
    grows as the run goes, so a full disk would otherwise stop the run part-way."""
    anc = Path(os.path.abspath(out))
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    need = (math.ceil(duration / sample_period) + 16) * record_bytes + _DISK_MARGIN_BYTES
    free = shutil.disk_usage(anc).free
    if need > free:
        raise InvalidInputError(
            f"--duration {duration:g} s needs {need / 1e9:.3g} GB for the log in {out}, but only "
            f"{free / 1e9:.3g} GB are free there"
        )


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
    tr = s.get("tracking")
    if tr is not None:
        mm = lambda v: "n/a" if v is None else f"{v * 1e3:.3f} mm"  # noqa: E731
        echo(f"  tracking rms {mm(tr['rms_m'])}, max {mm(tr['max_m'])} over {len(tr['segments'])} segments "
             f"(path tolerance {mm(tr['path_tolerance_m'])})")
        for st in s["stops"]:
            ok = {True: "within", False: "OUTSIDE", None: "not reached"}[st["within_goal_tolerance"]]
            x, y = st["target_m"]
            echo(f"    stop at ({x:.4f}, {y:.4f}) m: steady-state error {mm(st['steady_state_error_m'])} "
                 f"({ok} the goal tolerance {mm(tr['goal_tolerance_m'])})")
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
