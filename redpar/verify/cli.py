"""The ``redpar verify`` subcommand: a thin shell over :mod:`redpar.verify.report`."""

from __future__ import annotations

import time
from pathlib import Path

import click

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
from ..params import PDGains, PlantParams, SMCGains

__all__ = ["register", "verify"]


@click.command("verify")
@out_option("out/verify")
@params_option
@mode_option
@seed_option
@json_option
@progress_option
def verify(out: Path, params: Path | None, mode: str | None, seed: int, json_out: bool) -> None:
    """Run every verification check; write report.md, report.json and PNG maps into --out.

    Exits with status 1 (check failed) if any check fails.
    """
    closed_loop_xla()
    from .report import run_verification, write_report

    t0 = time.perf_counter()
    check_output_dir(out)  # before the work: a folder that cannot be written fails at once (exit 3)
    robot = robot_from_options(params, mode)
    sections = load_sections(params)
    default = PlantParams.default()
    plant = PlantParams(drive=sections.get("drive", default.drive),
                        friction=sections.get("friction", default.friction))
    result = run_verification(robot, plant=plant, smc=sections.get("smc", SMCGains.paper()),
                              pd=sections.get("pd", PDGains.paper()), seed=seed)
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
                   f"{cr['area_m2']:.5f} m²; beta_max {result['beta_max']:.2f} s/m; erratum (28) detected: "
                   f"{result['erratum_28_detected']}; {elapsed:.1f} s; report in {out}")
    if failed:
        raise CheckFailed(f"verification failed: {', '.join(failed)} (see {out / 'report.md'})")


def register(group: click.Group) -> None:
    """Add ``verify`` to the ``redpar`` command group."""
    group.add_command(verify)
