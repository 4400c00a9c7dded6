"""The ``redpar`` command (click): one program, thin subcommands over library functions.

Exit codes (:data:`redpar.errors.EXIT_CODES`): 0 success; 1 a verification check failed;
2 bad command-line usage; 3 invalid input (parameters, poses, files); 4 bad artifact;
5 board error; 6 safety trip; 7 simulation diverged or tuning failed; 70 internal error.
Errors are printed as one line on stderr, never a traceback (set ``REDPAR_DEBUG=1`` for one);
SIGINT/SIGTERM end the command with 130/143 and one line (:mod:`redpar._signals`).  The console
script is :func:`redpar._entry.main`; :func:`main` / :func:`run` run the command in-process.

Importing this module is cheap: neither JAX nor NumPy, matplotlib, SciPy, cvxpy or python-control
(``tests/test_cli_startup.py``), so that ``--help`` and every error in the arguments, paths and
parameter files come back at once.  Each module of :data:`_COMMAND_MODULES` follows the pattern of
:mod:`redpar._cli_common` (heavy imports inside the command, after its inputs are checked).  The
group's ``--compile-cache DIR`` / ``--no-compile-cache`` choose the persistent XLA compilation cache
(:mod:`redpar._cache`) before any command starts JAX.
"""

from __future__ import annotations

import importlib
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from . import __version__, _cache, _signals
from ._cli_common import emit_json, json_option, mode_option, params_option, robot_from_options
from .errors import EXIT_CODES, one_line, report_error

if TYPE_CHECKING:
    from .params import RobotParams

#: Modules defining further subcommands; each exposes ``register(group: click.Group) -> None``.
#: Importing one must not import JAX or another heavy library (the pattern: :mod:`redpar._cli_common`).
_COMMAND_MODULES: list[str] = [
    "redpar.demo",
    "redpar.verify.cli",
    "redpar.deploy.cli",
    "redpar.reproduce_cli",
    "redpar.tuning.cli",
    "redpar.identify.cli",
    "redpar.gains_cli",
    "redpar.task_cli",
    "redpar.log_cli",
]

#: The paper's two targets (Section IV): PD to (0.3, 0.15), SMC to (0.3, 0.1) [m].
PAPER_TARGETS: dict[str, tuple[float, float]] = {"pd": (0.3, 0.15), "smc": (0.3, 0.1)}


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="redpar")
@click.option("--compile-cache", "compile_cache", type=click.Path(file_okay=False, path_type=Path),
              default=None, metavar="DIR",
              help=f"Folder of the persistent XLA compilation cache (default: ${_cache.ENV_VAR}, else "
                   "$XDG_CACHE_HOME/redpar/jax or ~/.cache/redpar/jax).")
@click.option("--no-compile-cache", "no_compile_cache", is_flag=True,
              help="Compile every program afresh; read and write no compilation cache.")
def app(compile_cache: Path | None, no_compile_cache: bool) -> None:
    """redpar: verified control design for the redundantly actuated 3-RR planar parallel robot."""
    # Before any subcommand; JAX takes the setting when it is imported (nothing is imported here).  A
    # command run inside another (the demo's stages) keeps the outer command's cache unless it names one.
    if _depth == 1 or compile_cache is not None or no_compile_cache:
        _cache.configure(_cache.resolve(compile_cache, no_compile_cache))


def model_table(robot: RobotParams, targets: dict[str, tuple[float, float]]) -> dict[str, dict]:
    """The model at named poses: angles, margins, M̂ and its eigenvalues (for ``redpar info``)."""
    import numpy as np

    from . import model_jax as mj

    rows: dict[str, dict] = {}
    for name, xy in targets.items():
        q = np.asarray(xy, dtype=float)
        theta, alpha = mj.inverse_kinematics(robot, q)
        mass = np.asarray(mj.mass_matrix_task(robot, q))
        marg = mj.singularity_margins(robot, q)
        rows[name] = {
            "q_m": q.tolist(),
            "theta_rad": np.asarray(theta).tolist(),
            "alpha_rad": np.asarray(alpha).tolist(),
            "mass_matrix_kg": mass.tolist(),
            "mass_eigenvalues_kg": np.linalg.eigvalsh(mass).tolist(),
            "sin_alpha_abs": np.asarray(marg.sin_alpha).tolist(),
            "sigma_min_u": float(marg.sigma_min_u),
            "sigma_min_j": float(marg.sigma_min_j),
            "cond_j": float(marg.cond_j),
        }
    return rows


@app.command()
@params_option
@mode_option
@json_option
def info(params: Path | None, mode: str | None, json_out: bool) -> None:
    """The robot's parameters and the model at the centroid and the paper's two targets."""
    robot = robot_from_options(params, mode)  # the inputs first (no JAX, NumPy only with --params)
    import numpy as np

    centroid = tuple(np.asarray(robot.base_positions).mean(axis=0).tolist())
    targets = {"centroid": centroid, "pd_target": PAPER_TARGETS["pd"], "smc_target": PAPER_TARGETS["smc"]}
    table = model_table(robot, targets)
    if json_out:
        emit_json({"robot": robot.to_dict(), "model": table})
        return
    d = robot.to_dict()
    echo = click.echo
    echo(f"redpar {__version__} — 3-RR redundantly actuated planar parallel robot")
    echo(f"  bases A1..A3 [m]    {[[round(c, 4) for c in b] for b in d['base_positions']]}")
    echo(f"  link lengths [m]    l1 = {d['proximal_length']:.4g}, l2 = {d['distal_length']:.4g}")
    echo(f"  proximal (Arm i1)   m = {d['proximal_mass'][0]:.5g} kg, lc = {d['proximal_com'][0]:.4g} m, "
         f"I = {d['proximal_inertia'][0]:.4g} kg·m²")
    echo(f"  distal   (Arm i2)   m = {d['distal_mass'][0]:.5g} kg, lc = {d['distal_com'][0]:.4g} m, "
         f"I = {d['distal_inertia'][0]:.4g} kg·m²")
    echo(f"  end-effector mass   {d['end_effector_mass']:.4g} kg;  gravity {d['gravity']} m/s²")
    echo(f"  working mode        {tuple(int(s) for s in d['working_mode'])}")
    echo("")
    echo(f"  {'pose':<11}{'x [m]':>8}{'y [m]':>8}   {'θ1, θ2, θ3 [deg]':<22}{'eig M̂ [kg]':<18}"
         f"{'min|sin α|':>10}{'σmin(U)':>9}{'cond J':>8}")
    for name, r in table.items():
        th = ", ".join(f"{np.degrees(t):.1f}" for t in r["theta_rad"])
        ev = ", ".join(f"{e:.4f}" for e in r["mass_eigenvalues_kg"])
        echo(f"  {name:<11}{r['q_m'][0]:>8.4f}{r['q_m'][1]:>8.4f}   {th:<22}{ev:<18}"
             f"{min(r['sin_alpha_abs']):>10.4f}{r['sigma_min_u']:>9.4f}{r['cond_j']:>8.3f}")


def _register_subcommands() -> None:
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(app)


_register_subcommands()


#: click >= 8.2 raises this for a group called without a command (older click prints the help itself).
_NO_ARGS: type = getattr(click.exceptions, "NoArgsIsHelpError", ())  # type: ignore[assignment]


def _usage_line(exc: click.UsageError) -> str:
    where = exc.ctx.command_path if exc.ctx is not None else "redpar"
    return f"redpar: usage error: {one_line(exc.format_message())} (see '{where} --help')"


_depth = 0  # how many run() calls are active in this thread of control (1: the outermost command)


def run(args: list[str]) -> int:
    """Run the click application on ``args`` and return its exit code, never raising.

    Every failure is one line on stderr (:func:`redpar.errors.report_error`): usage errors 2,
    :class:`~redpar.errors.RedparError` by class (:data:`~redpar.errors.EXIT_CODES`), a file or
    folder that cannot be read or written 3, anything unexpected 70 (``REDPAR_DEBUG=1`` adds the
    traceback).  A SIGINT/SIGTERM recorded during the command (:mod:`redpar._signals`) makes the
    result ``128 + signum`` with the one line ``redpar: interrupted by SIGINT``.
    """
    global _depth
    if not _signals.process_mode():
        _signals.clear()  # in-process use: a request belongs to one command
    _depth += 1
    try:
        return _run(args)
    finally:
        _depth -= 1


def _run(args: list[str]) -> int:
    try:
        rv = app.main(args=args, prog_name="redpar", standalone_mode=False)
        code = rv if isinstance(rv, int) else EXIT_CODES["ok"]
    except click.exceptions.Exit as exc:
        code = exc.exit_code
    except click.UsageError as exc:
        if isinstance(exc, _NO_ARGS) and exc.ctx is not None:  # `redpar` (or a group) alone: the help
            click.echo(exc.ctx.get_help())
        else:
            click.echo(_usage_line(exc), err=True)
        code = EXIT_CODES["usage"]
    except click.ClickException as exc:  # e.g. click.FileError: a path the user named
        click.echo(f"redpar: error: {one_line(exc.format_message())}", err=True)
        code = exc.exit_code if exc.exit_code not in (0, 1) else EXIT_CODES["invalid_input"]
    except (click.exceptions.Abort, KeyboardInterrupt):  # library mode only (process mode blocks SIGINT)
        _signals.announce(signal.SIGINT)
        return _signals.exit_code(signal.SIGINT)
    except SystemExit as exc:  # sys.exit() somewhere below: its code (None is success)
        code = exc.code if isinstance(exc.code, int) else EXIT_CODES["ok" if exc.code is None else "internal"]
    except Exception as exc:  # noqa: BLE001 - the CLI's outermost handler (see the docstring)
        code = report_error(exc)
    sig = _signals.requested()
    if sig is not None:
        _signals.announce(sig)
        code = _signals.exit_code(sig)
    return code


def main(argv: list[str] | None = None) -> int:
    """Run the ``redpar`` command in this process (tests, scripts): :func:`run` on ``argv``
    (default ``sys.argv[1:]``, then exiting with the code).  The console script is
    :func:`redpar._entry.main`, which handles signals from its first instruction."""
    code = run(sys.argv[1:] if argv is None else list(argv))
    if argv is None:
        sys.exit(code)
    return code


if __name__ == "__main__":  # pragma: no cover
    main()
