"""The ``redpar tune`` subcommand: a thin shell over :mod:`redpar.tuning` (imported in the command, after
its inputs are checked: importing this module is cheap, :mod:`redpar._cli_common`)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import click

from .. import distributed
from .._cli_common import (
    check_number,
    check_output_dir,
    closed_loop_xla,
    emit_json,
    json_option,
    load_sections,
    mode_option,
    out_option,
    params_option,
    parse_mode,
    seed_option,
)
from .._progress import stage

__all__ = ["MAX_BUDGET", "MAX_SCENARIOS", "register", "tune_command"]

#: Largest ``--budget`` (evaluations; each is a batch of closed-loop simulations).
MAX_BUDGET = 100_000
#: Largest ``--n-train`` / ``--n-heldout`` (scenarios simulated side by side).
MAX_SCENARIOS = 4096


@click.command("tune")
@out_option("out/tune")
@click.option(
    "--budget",
    type=int,
    default=100,
    show_default=True,
    help="Gradient steps (value-and-gradient evaluations) at most; early stopping may end sooner.",
)
@seed_option
@click.option(
    "--space",
    type=click.Choice(["constant", "scheduled", "full", "axes", "shared"]),
    default="constant",
    show_default=True,
    help="Tuned parameters: constant (= full) = Λx, Λy, Kx, Ky, βx, βy and the velocity-filter "
    "bandwidth; scheduled = Λ, K, β per axis as smooth functions of the target over the region "
    "(a 4 × 4 cubic B-spline field each: 96 coefficients) and the bandwidth; axes = constant "
    "without the bandwidth; shared = one Λ, K, β for both axes.",
)
@click.option(
    "--robust",
    type=click.Choice(["mean", "cvar", "max"]),
    default="mean",
    show_default=True,
    help="Aggregation over the scenario batch (cvar: mean of the worst 25 %).",
)
@click.option("--n-train", type=int, default=16, show_default=True, help="Training scenarios.")
@click.option("--n-heldout", type=int, default=32, show_default=True, help="Held-out scenarios.")
@click.option(
    "--train-duration",
    type=float,
    default=1.0,
    show_default=True,
    help="Training horizon [s] (held-out runs last 3 s).",
)
@click.option(
    "--method",
    type=click.Choice(["adam", "lbfgs"]),
    default="adam",
    show_default=True,
    help="Gradient optimiser: adam (optax, clipped, cosine-decayed step) or lbfgs (L-BFGS-B with a "
    "line search; --budget counts its evaluations).",
)
@click.option(
    "--lr", type=float, default=0.2, show_default=True, help="Adam's learning rate (log-gain units)."
)
@click.option("--task", "task_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Tune for this task file (docs/tasks.md): training windows along its reference "
              "(--train-duration each), held-out runs of the whole task, the loss on the tracking error "
              "and at each stop; tuned.json records the task.  Default: set points in a 6 cm disc.")
@click.option("--schedule-domain", type=click.Choice(["task", "region"]), default="task", show_default=True,
              help="With --space scheduled and --task: the schedule's domain covers the task's samples "
              "(task) or the task's whole region (region: the certified region, narrowed by the task's own "
              "box or disc).")
@click.option("--progress/--no-progress", default=None,
              help="Show (or hide) stage lines with elapsed times and the progress bar on stderr "
              "[default: shown when stderr is a terminal, the bar not under --json].")
@params_option
@mode_option
@json_option
@distributed.cli_options
def tune_command(
    out: Path,
    budget: int,
    seed: int,
    space: str,
    robust: str,
    n_train: int,
    n_heldout: int,
    train_duration: float,
    method: str,
    lr: float,
    task_file: Path | None,
    schedule_domain: str,
    progress: bool | None,
    params: Path | None,
    mode: str | None,
    json_out: bool,
    coordinator: str | None,
    num_processes: str | None,
    process_id: str | None,
) -> None:
    """Tune the SMC gains by gradient descent (Adam or L-BFGS) through the closed loop.

    Writes tuned.json (gains and held-out results, paper vs tuned; with --space scheduled also
    the schedule), tuning.json (the run) and loss_curve.png, trajectories.png,
    heldout_errors.png (and schedule_map.png for a schedule) into --out.  With --params the
    scenarios perturb that file's [robot], [drive] and [friction] (e.g. an identified plant)
    instead of the paper's robot and the default plant.  With --task the scenarios come from the task
    (windows of its reference for training, the whole task held out; exit 3 for a task that `redpar task
    check` refuses), tuned.json records it under `task` and task_paths.png draws the path followed.  With
    --coordinator, --num-processes and --process-id the training batch is sharded over every process's
    devices; process 0 writes.
    """
    cluster = distributed.cluster_from_cli(coordinator, num_processes, process_id)  # before JAX
    primary = cluster is None or cluster.primary
    # every input is checked before the (long) tuning starts, and before JAX starts
    check_number("--budget", budget, 1, MAX_BUDGET)
    check_number("--n-train", n_train, 1, MAX_SCENARIOS)
    check_number("--n-heldout", n_heldout, 1, MAX_SCENARIOS)
    check_number("--train-duration", train_duration, 0.05, 10.0, unit="s")
    check_number("--lr", lr, 0.0, 10.0, lo_open=True)
    if primary:  # the only process that writes
        check_output_dir(out)
    task = None
    if task_file is not None:
        from ..task import load_task

        task = load_task(task_file)  # parsed and checked before JAX starts
    from ..params import DriveParams, FrictionParams, PlantParams, RobotParams

    sections = load_sections(params)
    robot = sections.get("robot", RobotParams.paper())
    if mode is not None:
        robot = robot.replace(working_mode=parse_mode(mode))
    plant = PlantParams(drive=sections.get("drive", DriveParams()),
                        friction=sections.get("friction", FrictionParams()))
    # the scenario batch is sharded over one XLA device per core; the loop's compile choices suit the flags
    compile_options = closed_loop_xla(all_cores=True)
    if task is not None:
        from ..task import check_task

        with stage("checking the task against the robot (region, speed, acceleration, feed-forward torque)"):
            check_task(task, robot, plant.drive)  # exit 3 naming the first offending sample
    from . import objective as obj
    from . import tuner as tune_mod
    from .report import write_outputs
    from .tuner import TuneConfig, evaluate, make_problem, tune

    distributed.initialize(cluster)  # the inputs are checked: join the other processes
    t0 = time.perf_counter()
    spec = obj.ScenarioSpec(n_train=n_train, n_heldout=n_heldout, seed=seed)
    # the module's defaults, read at call time: the training horizon is the only override
    train_cfg = dataclasses.replace(tune_mod.DEFAULT_TRAIN_CONFIG, duration=train_duration,
                                    compile=compile_options)
    eval_cfg = dataclasses.replace(tune_mod.DEFAULT_EVAL_CONFIG, compile=compile_options)
    what = "" if task is None else f" of the task {task_file}"
    with stage(f"drawing {n_train} training and {n_heldout} held-out scenarios{what} and the "
               "chattering-limit points"):
        problem = make_problem(
            spec, space=space, aggregate=robust, train_config=train_cfg, eval_config=eval_cfg,
            robot=robot, plant=plant, task=task, schedule_domain=schedule_domain,
        )
    # the bar follows --progress/--no-progress (redpar._progress reads it from the command); process 0's only
    result = tune(problem, TuneConfig(budget=budget, learning_rate=lr,
                                      progress=progress is not False and primary, method=method))
    if not primary:  # the held-out evaluation (per process) and the files are process 0's
        return
    n_held = problem.scenarios.spec.n_heldout
    if task is not None:
        n_held = f"{n_held} runs of the {problem.eval_config.duration:g} s task"
    with stage(f"held-out evaluation of the paper's gains ({n_held} scenarios, exact loop)",
               compiling="the exact closed loop"):
        paper = evaluate(problem, problem.reference, problem.reference_cutoff_hz)
    with stage(f"held-out evaluation of the tuned gains ({n_held} scenarios)"):
        tuned = evaluate(problem, result.gains if result.schedule is None else result.schedule,
                         result.cutoff_hz)
    elapsed = time.perf_counter() - t0
    with stage("writing tuned.json, tuning.json and the figures"):
        paths = write_outputs(out, problem, result, paper, tuned, seed, budget,
                              extra={"total_wall_s": elapsed,
                                     **({} if task_file is None else {"task_file": str(task_file)})},
                              params=None if params is None else str(params))
    from .report import acceptance

    acc = acceptance(paper, tuned)
    if json_out:
        emit_json(
            {
                "gains": {n: getattr(result.gains, n) for n in ("lam", "k", "beta")},
                "velocity_cutoff_hz": result.cutoff_hz,
                "adjustments": list(result.adjustments),
                "beta_limit": None if result.beta_limit is None else result.beta_limit.to_dict(),
                "space": problem.space.name,
                "method": method,
                "heldout": {"paper": paper.summary, "tuned": tuned.summary},
                "acceptance": acc,
                "task": None if task is None else {
                    "file": str(task_file), "name": task.name,
                    "improvement": {k: v for k, v in _improvement(paper, tuned).items()},
                    "task_check_ok": None if result.task_check is None else result.task_check.ok},
                "files": {k: str(v) for k, v in paths.items()},
                "wall_s": elapsed,
            }
        )
        return
    g = result.gains
    click.echo(
        f"redpar tune ({method}): {result.run.n_evals} evaluations ({result.run.stop_reason}), "
        f"{len(result.run.events)} rejected, {elapsed:.1f} s"
    )
    at = "" if result.schedule is None else " (the schedule at the centre of the targets)"
    click.echo(
        f"  tuned  Λ = {[round(float(v), 3) for v in g.lam]}, K = {[round(float(v), 3) for v in g.k]}, "
        f"β = {[round(float(v), 2) for v in g.beta]}, f_c = {result.cutoff_hz:.1f} Hz{at}"
    )
    click.echo(
        f"  held-out loss {paper.summary['loss']:.4g} (paper) -> {tuned.summary['loss']:.4g} (tuned), "
        f"×{acc['loss_ratio']:.2f}; steady-state error {paper.summary['steady_state_error_m'] * 1e3:.4f} "
        f"-> {tuned.summary['steady_state_error_m'] * 1e3:.4f} mm, ×{acc['steady_state_error_ratio']:.2f}"
    )
    if task is not None:
        _echo_task(paper, tuned, result)
    for note in result.adjustments:
        click.echo(f"  adjusted into the safe envelope: {note}")
    if result.beta_limit is not None:
        click.echo(f"  {result.beta_limit.line()}")
    click.echo(
        f"  acceptance {'passed' if acc['passed'] else 'NOT passed'}: "
        + ", ".join(f"{k}={v}" for k, v in acc.items() if isinstance(v, bool))
    )
    click.echo(f"  files in {out}")


def _improvement(paper: Any, tuned: Any) -> dict[str, float]:
    """Paper / tuned ratios of the tracking error along the task (RMS, max) and of the mean stop error."""
    p, t = paper.summary, tuned.summary
    return {k: (p[f] / t[f] if t[f] > 0 else float("inf"))
            for k, f in (("tracking_rms", "tracking_rms_m"), ("tracking_max", "tracking_max_m"),
                         ("steady_state_error", "steady_state_error_m"))}


def _echo_task(paper: Any, tuned: Any, result: Any) -> None:
    """The task's lines of the report: tracking error along it, the error at each stop, the β check."""
    p, t = paper.summary, tuned.summary
    imp = _improvement(paper, tuned)
    click.echo(f"  along the task: tracking RMS {p['tracking_rms_m'] * 1e3:.4f} -> "
               f"{t['tracking_rms_m'] * 1e3:.4f} mm (×{imp['tracking_rms']:.2f}), max "
               f"{p['tracking_max_m'] * 1e3:.4f} -> {t['tracking_max_m'] * 1e3:.4f} mm "
               f"(×{imp['tracking_max']:.2f})")
    for a, b in zip(p["stops"], t["stops"], strict=True):
        click.echo(f"  stop at ({a['target_m'][0]:.4f}, {a['target_m'][1]:.4f}) m, t = {a['t_end_s']:.3f} s: "
                   f"error {a['steady_state_error_m'] * 1e3:.4f} -> {b['steady_state_error_m'] * 1e3:.4f} mm")
    chk = result.task_check
    if chk is not None:
        state = "within" if chk.ok else "NOT within"
        click.echo(f"  β along the task {state} the envelope's limit: largest β/β_max {chk.worst_ratio:.3f} "
                   f"(bound {1 - chk.margin:g}) at ({chk.worst[0]:.4f}, {chk.worst[1]:.4f}) m over "
                   f"{len(chk.points)} points")


def register(group: click.Group) -> None:
    """Add ``tune`` to the ``redpar`` command group."""
    group.add_command(tune_command)
