"""The ``redpar gains`` subcommand: the SMC gains a ``tuned.json`` makes the controller use at a target.

``redpar gains --tuned tuned.json --target X,Y [--json]`` reads constant gains or a gain schedule
(:func:`redpar.tuned.load_tuned`, the one reader; the schedule evaluated by the deploy tick's own evaluator)
and prints Λ, K, β per axis and the velocity estimator's bandwidth at the target; with ``--json`` exactly
the keys ``lam``, ``k``, ``beta`` (per-axis lists [x, y]) and ``velocity_cutoff_hz``.  The target must lie in
the region a controller may be sent to — the certified singularity-free cells an export carries
(:func:`redpar.envelope.default_region` of the robot: the paper's, or ``--params``/``--mode``; margins 0.3),
the one definition export and deploy use — and, for a schedule, in its domain (a schedule whose domain covers
that region gives gains at every target in it).  Any fault in the file or
the target is one line on stderr and exit code 3.  The gains at the target, exported there as constant
gains, are checked against the safe envelope (:func:`redpar.envelope.violations` of the default export
rig): each violation is one warning line on stderr, and the β limit is printed.  Importing this module is
cheap (:mod:`redpar._cli_common`).
"""

from __future__ import annotations

from pathlib import Path

import click

from ._cli_common import (
    InputPath,
    check_in_workspace,
    emit_json,
    json_option,
    load_sections,
    mode_option,
    params_option,
    parse_point,
    robot_from_options,
)
from .errors import InvalidInputError

__all__ = ["gains_command", "register"]


@click.command("gains")
@click.option("--tuned", "tuned", type=InputPath("file", "tuned-gains file"), required=True,
              help="The tuning output (tuned.json): constant gains or a gain schedule.")
@click.option("--target", type=str, required=True, help="Target position x,y [m].")
@params_option
@mode_option
@json_option
def gains_command(tuned: Path, target: str, params: Path | None, mode: str | None, json_out: bool) -> None:
    """Print the SMC gains (Λ, K, β per axis) and the velocity-filter bandwidth used at a target."""
    x, y = parse_point(target, "--target")
    robot = robot_from_options(params, mode)
    check_in_workspace((x, y), robot, "--target")  # before JAX: a point no arm reaches, or in millimetres
    from . import envelope as env
    from .sim import DEFAULT_VELOCITY_CUTOFF_HZ
    from .tuned import load_tuned

    doc = load_tuned(tuned)
    cutoff = doc.cutoff_or(DEFAULT_VELOCITY_CUTOFF_HZ)
    region = env.default_region(robot)
    if not region.contains(x, y):
        m = region.margins
        raise InvalidInputError(f"--target {x:g},{y:g}: outside the robot's certified singularity-free "
                                f"region (|sin α_i| ≥ {m.get('min_sin_alpha', 0.3):g}, σ_min(U) ≥ "
                                f"{m.get('min_sigma_min_u', 0.3):g}), where an exported controller may go")
    sched = doc.schedule
    if sched is not None and not sched.contains(x, y):  # in the region, but the schedule was not tuned there
        raise InvalidInputError(
            f"--target {x:g},{y:g}: inside the certified region but outside the schedule's domain "
            f"[{sched.lo[0]:g}, {sched.hi[0]:g}] × [{sched.lo[1]:g}, {sched.hi[1]:g}] m, the box it was "
            "tuned over (tune for a task whose region covers the target: redpar tune --task)")
    g = doc.gains_at(x, y)
    out = {"lam": list(g.lam), "k": list(g.k), "beta": list(g.beta), "velocity_cutoff_hz": cutoff}
    limit = _envelope_lines(robot, load_sections(params).get("drive"), g, (x, y), cutoff)
    if json_out:
        emit_json(out)
        return
    click.echo(f"redpar gains at ({x:g}, {y:g}) m from {tuned} ({doc.kind} gains):")
    for key, unit in (("lam", "1/s"), ("k", "N"), ("beta", "s/m")):
        click.echo(f"  {key:<5} = [{out[key][0]:.6g}, {out[key][1]:.6g}] {unit}")
    click.echo(f"  velocity_cutoff_hz = {cutoff:.6g} Hz")
    if limit is not None:
        click.echo(f"  {limit}")


def _envelope_lines(robot: object, drive: object, g: object, target: tuple[float, float],
                    cutoff: float) -> str | None:
    """Warn (stderr, one line each) about every envelope violation of the gains ``g`` exported at ``target``
    on the default rig of ``robot`` and ``drive``; return the β limit's line (None outside the region)."""
    from . import envelope as env
    from .params import DriveParams, SMCGains
    from .spec import ControllerSpec, Rig, default_limits

    drive = DriveParams() if drive is None else drive
    region = env.default_region(robot)  # type: ignore[arg-type]
    rig = Rig(robot=robot, drive=drive, limits=default_limits(drive, region), region=region)  # type: ignore[arg-type]
    gains = SMCGains(lam=list(g.lam), k=list(g.k), beta=list(g.beta))  # type: ignore[attr-defined]
    result = env.check(rig, ControllerSpec.build(rig, gains, target, cutoff, "tuned.json"))
    for v in result.violations:
        click.echo(f"redpar: warning: outside the safe envelope: {v.message}", err=True)
    return None if result.beta is None else result.beta.line()


def register(group: click.Group) -> None:
    """Add ``gains`` to the ``redpar`` command group."""
    group.add_command(gains_command)
