"""The ``redpar gains`` subcommand: the SMC gains a ``tuned.json`` makes the controller use at a target.

``redpar gains --tuned tuned.json --target X,Y [--json]`` reads constant gains or a gain schedule
(:func:`redpar.deploy.schedule_np.load_tuned`, the deploy side's reader and evaluator) and prints Λ, K, β
per axis and the velocity estimator's bandwidth at the target; with ``--json`` exactly the keys ``lam``,
``k``, ``beta`` (per-axis lists [x, y]) and ``velocity_cutoff_hz``.  The target must lie in the certified
singularity-free region of the robot (the paper's, or ``--params``/``--mode``; ε = 0.1, the region the
tuning scenarios are drawn from) and, for a schedule, in its domain.  Any fault in the file or the target
is one line on stderr and exit code 3.  Importing this module is cheap (:mod:`redpar._cli_common`).
"""

from __future__ import annotations

from pathlib import Path

import click

from ._cli_common import (
    InputPath,
    check_in_workspace,
    emit_json,
    json_option,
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
    import numpy as np

    from .deploy.schedule_np import load_tuned
    from .sim import DEFAULT_VELOCITY_CUTOFF_HZ
    from .tuning.objective import certified_region
    from .verify.singularity import region_contains

    doc = load_tuned(tuned, DEFAULT_VELOCITY_CUTOFF_HZ)
    if not bool(region_contains(certified_region(robot), np.array([[x, y]]))[0]):
        raise InvalidInputError(f"--target {x:g},{y:g}: outside the robot's certified singularity-free "
                                "region")
    g = doc.gains_at(x, y)
    out = {"lam": list(g.lam), "k": list(g.k), "beta": list(g.beta),
           "velocity_cutoff_hz": doc.velocity_cutoff_hz}
    if json_out:
        emit_json(out)
        return
    click.echo(f"redpar gains at ({x:g}, {y:g}) m from {tuned} ({doc.kind} gains):")
    for key, unit in (("lam", "1/s"), ("k", "N"), ("beta", "s/m")):
        click.echo(f"  {key:<5} = [{out[key][0]:.6g}, {out[key][1]:.6g}] {unit}")
    click.echo(f"  velocity_cutoff_hz = {doc.velocity_cutoff_hz:.6g} Hz")


def register(group: click.Group) -> None:
    """Add ``gains`` to the ``redpar`` command group."""
    group.add_command(gains_command)
