"""The ``redpar verify`` subcommand: a thin shell over :mod:`redpar.verify.report` (imported in the command,
after its inputs are checked: importing this module is cheap, :mod:`redpar._cli_common`)."""

from __future__ import annotations

import time
from pathlib import Path

import click

from .. import distributed
from .._cli_common import (
    check_output_dir,
    closed_loop_xla,
    emit_json,
    json_option,
    load_sections,
    mode_option,
    out_option,
    params_option,
    robot_from_options,
    seed_option,
)
from .._progress import progress_option, stage
from ..errors import CheckFailed

__all__ = ["register", "verify"]


@click.command("verify")
@out_option("out/verify")
@params_option
@mode_option
@seed_option
@json_option
@progress_option
@distributed.cli_options
def verify(out: Path, params: Path | None, mode: str | None, seed: int, json_out: bool,
           coordinator: str | None, num_processes: str | None, process_id: str | None) -> None:
    """Run every verification check; write report.md, report.json and PNG maps into --out.

    Exits with status 1 (check failed) if any check fails — also when the configured SMC gains (the [smc]
    table of --params, else the paper's) lie outside the safe envelope, naming the gain and its bound.
    With --coordinator, --num-processes and --process-id the pose grids are sharded over every process's
    devices; process 0 writes.
    """
    cluster = distributed.cluster_from_cli(coordinator, num_processes, process_id)  # before JAX
    primary = cluster is None or cluster.primary
    from ..params import PDGains, PlantParams, SMCGains

    t0 = time.perf_counter()
    if primary:  # before the work: a folder that cannot be written fails at once (exit 3)
        check_output_dir(out)
    robot = robot_from_options(params, mode)
    sections = load_sections(params)
    closed_loop_xla()  # the inputs are checked: now JAX may start
    from .report import run_verification, write_report

    default = PlantParams.default()
    plant = PlantParams(drive=sections.get("drive", default.drive),
                        friction=sections.get("friction", default.friction))
    distributed.initialize(cluster)  # the inputs are checked: join the other processes
    distributed.check_same("parameters", robot, plant)
    result = run_verification(robot, plant=plant, smc=sections.get("smc", SMCGains.paper()),
                              pd=sections.get("pd", PDGains.paper()), seed=seed)
    if not primary:  # the report is process 0's
        return
    with stage("writing report.md, report.json and the figures"):
        write_report(result, out)
    failed = [c["name"] for c in result["checks"] if not c["passed"]]
    elapsed = time.perf_counter() - t0
    if json_out:
        emit_json({k: v for k, v in result.items() if k != "_figures"})
    else:
        cr = result["certified_region"]
        n = len(result["checks"])
        click.echo(f"redpar verify: {n - len(failed)}/{n} checks passed; certified area "
                   f"{cr['area_m2']:.5f} m²; erratum (28) detected: {result['erratum_28_detected']}; "
                   f"{elapsed:.1f} s; report in {out}")
        b = result["beta_limit"]
        if b is not None:
            from ..envelope import BetaLimit

            click.echo("  " + BetaLimit.from_dict(b).line())
    if failed:
        outside = "; ".join(result["envelope"]["violations"])
        why = f" — configured gains outside the safe envelope: {outside}" if outside else ""
        raise CheckFailed(f"verification failed: {', '.join(failed)}{why} (see {out / 'report.md'})")


def register(group: click.Group) -> None:
    """Add ``verify`` to the ``redpar`` command group."""
    group.add_command(verify)
