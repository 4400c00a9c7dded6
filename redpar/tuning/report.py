"""``redpar tune``'s outputs: ``tuned.json`` (what deploy reads), ``tuning.json`` (the run) and
the figures (loss curve, before/after trajectories, held-out error distribution).

``tuned.json`` is the contract of :mod:`redpar.tuned` (its schema, ``redpar/data/tuned.schema.json``, and its
one reader): ``schema_version``; ``gains`` = {"lam": [x, y], "k": [x, y], "beta": [x, y]} (1/s, N, s/m);
``velocity_cutoff_hz``; ``adjustments`` (what :func:`redpar.envelope.project` changed); ``beta_limit`` (the
envelope's β limit of the tuned constant gains, :meth:`redpar.envelope.BetaLimit.to_dict`); ``provenance``;
``reference`` (the paper's gains and β used as the baseline);
``heldout.paper`` and ``heldout.tuned`` (the :class:`~redpar.tuning.tuner.Evaluation` summaries:
``loss``, ``steady_state_error_m``, ``max_torque_ratio``, ``chattering_ok``, ...);
``heldout.improvement`` (paper / tuned ratios of the loss and the steady-state error);
``acceptance`` (the acceptance criteria, each a bool); ``seed``, ``budget``, ``space``.
A scheduled tuning (``space`` "scheduled") adds ``schedule`` (the document
:func:`redpar.tuning.schedule.schedule_to_dict` writes; ``gains`` are then its value at the
centre of the targets) and ``schedule_check`` (the envelope's chattering limit per target over a grid
of the region, :func:`redpar.tuning.schedule.beta_limit_check`), and a fourth figure,
``schedule_map.png``.

A tuning for a task (``redpar tune --task``) adds ``task`` — the document of
``redpar.task.task_to_dict(task)["task"]``, the task the gains were tuned for (``redpar export --gains``
defaults to it) — and ``task_check`` (the chattering limit at points along the task with the gains there);
``heldout.paper`` and ``heldout.tuned`` then also hold the tracking error along the task
(``tracking_rms_m``, ``tracking_rms_max_m``, ``tracking_max_m``) and the error at each stop (``stops``:
``target_m``, ``t_end_s``, ``steady_state_error_m``, ``steady_state_error_max_m``), ``heldout.improvement``
the paper / tuned ratios ``tracking_rms`` and ``tracking_max``, and a fifth figure, ``task_paths.png`` (the
path followed over the reference, paper vs tuned).
"""

from __future__ import annotations

import math
import os
import platform
from pathlib import Path
from typing import Any

import jax
import numpy as np

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from .._cli_common import write_json
from . import schedule as sched
from .tuner import Evaluation, TuneResult, TuningProblem

__all__ = ["acceptance", "plot_errors", "plot_loss", "plot_schedule", "plot_task_paths", "plot_trajectories",
           "task_check_document", "tuned_document", "write_outputs"]



#: What each :data:`redpar.tuning.tuner.METHODS` entry runs (``tuning.json`` ``optimiser``).
OPTIMISERS: dict[str, str] = {
    "adam": "optax: clip_by_global_norm(1) then adam with a cosine-decayed step",
    "lbfgs": "scipy.optimize L-BFGS-B (Moré–Thuente line search), exact gradients",
}

def _gains(g: Any) -> dict[str, list[float]]:
    return {n: [float(v) for v in np.asarray(getattr(g, n)).ravel()] for n in ("lam", "k", "beta")}


def acceptance(paper: Evaluation, tuned: Evaluation, factor: float = 2.0) -> dict[str, Any]:
    """The acceptance criteria on held-out scenarios: tuned ≥ ``factor``× better than the paper on
    the objective and on the mean steady-state error, within the torque limits (max |τ_cmd| ≤
    τ_lim) and the chattering limit (β ≤ β_max at every target), nothing diverged — and, as a
    check that the chattering limit is not met on paper only, no more torque variation than the
    paper's gains (whole-run mean and worst end-window value)."""
    p, t = paper.summary, tuned.summary
    loss_ratio = p["loss"] / t["loss"] if t["loss"] > 0 else float("inf")
    sse_ratio = (
        p["steady_state_error_m"] / t["steady_state_error_m"]
        if t["steady_state_error_m"] > 0
        else float("inf")
    )
    out = {
        "loss_ratio": loss_ratio,
        "steady_state_error_ratio": sse_ratio,
        "loss_better_by_factor": bool(loss_ratio >= factor),
        "steady_state_error_better_by_factor": bool(sse_ratio >= factor),
        "within_torque_limit": bool(t["within_torque_limit"]),
        "chattering_ok": bool(t["chattering_ok"]),
        "no_divergence": bool(t["diverged"] == 0),
        "chatter_not_worse_than_paper": bool(
            t["torque_variation_nm_per_s"] <= p["torque_variation_nm_per_s"]
            and t["torque_variation_end_max_nm_per_s"] <= max(p["torque_variation_end_max_nm_per_s"], 1e-9)
        ),
        "factor": factor,
    }
    out["passed"] = all(
        out[k]
        for k in (
            "loss_better_by_factor",
            "steady_state_error_better_by_factor",
            "within_torque_limit",
            "chattering_ok",
            "no_divergence",
            "chatter_not_worse_than_paper",
        )
    )
    return out


def tuned_document(
    problem: TuningProblem, result: TuneResult, paper: Evaluation, tuned: Evaluation, seed: int, budget: int,
    params: str | None = None,
) -> dict[str, Any]:
    """The content of ``tuned.json`` (module docstring); ``params`` names the parameter file of the plant."""
    from ..tuned import SCHEMA_VERSION, provenance

    acc = acceptance(paper, tuned)
    improvement = {"loss": acc["loss_ratio"], "steady_state_error": acc["steady_state_error_ratio"]}
    task: dict[str, Any] = {}
    if problem.task is not None:
        from ..task import task_to_dict

        p, t = paper.summary, tuned.summary
        improvement.update(tracking_rms=_ratio(p["tracking_rms_m"], t["tracking_rms_m"]),
                           tracking_max=_ratio(p["tracking_max_m"], t["tracking_max_m"]))
        task = {"task": task_to_dict(problem.task)["task"],
                "task_check": None if result.task_check is None else task_check_document(result.task_check)}
    return {
        "schema_version": SCHEMA_VERSION,
        "gains": _gains(result.gains),
        "velocity_cutoff_hz": float(result.cutoff_hz),
        "beta_limit": None if result.beta_limit is None else result.beta_limit.to_dict(),
        "provenance": provenance(problem.space.name, result.method, seed, budget, params),
        "reference": {
            "gains": _gains(problem.reference),
            "velocity_cutoff_hz": problem.reference_cutoff_hz,
            "note": "the paper's Λ = 7.5 I, K = 8 I with β = SMCGains.PAPER_BETA",
        },
        "heldout": {
            "paper": paper.summary,
            "tuned": tuned.summary,
            "improvement": improvement,
        },
        "acceptance": acc,
        "evaluation": {
            "friction": problem.eval_config.friction,
            "duration_s": problem.eval_config.duration,
            "substeps": problem.eval_config.substeps,
            "delay_steps": problem.eval_config.delay_steps,
            "n_heldout": int(paper.loss.shape[0]),
            "aggregate": problem.aggregate,
        },
        "seed": int(seed),
        "budget": int(budget),
        "space": problem.space.name,
        "adjustments": list(result.adjustments),
        **({} if result.schedule is None else _schedule_sections(problem, result)),
        **task,
    }


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else float("inf")


def task_check_document(chk: sched.BetaLimitCheck) -> dict[str, Any]:
    """``task_check`` of a task's ``tuned.json``: the chattering limit at the points along the task."""
    return {"ok": chk.ok, "margin": chk.margin, "n_points": int(len(chk.points)),
            "worst_ratio": chk.worst_ratio, "worst_point_m": chk.worst.tolist(),
            "limit": "beta/beta_max <= 1 - margin at points along the task with the gains there, beta_max "
                     "the envelope's (redpar.envelope)"}


def _schedule_sections(problem: TuningProblem, result: TuneResult) -> dict[str, Any]:
    """``schedule`` and ``schedule_check`` of a scheduled ``tuned.json``."""
    assert result.schedule is not None
    sc = result.schedule
    grid = sched.region_grid(problem.robot, sc.lo, sc.hi, step=0.005)
    chk = sched.beta_limit_check(sc, problem.model, grid, velocity_cutoff_hz=result.cutoff_hz,
                                 sample_period=problem.train_config.dt)
    return {
        "schedule": sched.schedule_to_dict(sc),
        "schedule_check": {"ok": chk.ok, "margin": chk.margin, "n_points": int(len(chk.points)),
                           "grid_step_m": 0.005, "worst_ratio": chk.worst_ratio,
                           "worst_point_m": chk.worst.tolist(),
                           "limit": "beta/beta_max <= 1 - margin, beta_max the envelope's (redpar.envelope)"},
    }


def tuning_document(problem: TuningProblem, result: TuneResult, extra: dict[str, Any] | None = None) -> dict:
    """The content of ``tuning.json``: settings, scenario draws, history, events, timings."""
    spec = problem.scenarios.spec
    draws = problem.scenarios.draws
    doc = {
        "space": {"name": problem.space.name, "names": list(problem.space.names)},
        "theta0": result.theta0.tolist(),
        "theta": result.theta.tolist(),
        "weights": problem.weights.__dict__,
        "aggregate": problem.aggregate,
        "nominal": {"robot": problem.robot.to_dict(), "drive": problem.plant.drive.to_dict(),
                    "friction": problem.plant.friction.to_dict()},
        "scenarios": {
            "spec": {k: (list(v) if isinstance(v, tuple) else v) for k, v in spec.__dict__.items()},
            "draws": {k: np.asarray(v).tolist() for k, v in draws.items()},
        },
        "train_config": problem.train_config.to_dict(),
        "eval_config": problem.eval_config.to_dict(),
        "differentiation": "reverse mode through lax.scan with jax.checkpoint on the tick (remat)",
        "method": result.method,
        "optimiser": OPTIMISERS[result.method],
        "history": result.run.history,
        "events": result.run.events,
        "stop_reason": result.run.stop_reason,
        "n_evals": result.run.n_evals,
        "best_train_loss": result.run.loss,
        "compile_s": result.compile_s,
        "wall_s": result.wall_s,
        "penalty_points": int(len(problem.penalty_points)),
        "environment": {
            "devices": [str(d) for d in jax.devices()],
            "cpu_count": os.cpu_count(),
            "load_average": list(os.getloadavg()),
            "python": platform.python_version(),
            "jax": jax.__version__,
        },
    }
    if problem.task is not None:  # how the task became scenarios (the task itself is tuned.json's)
        ref = problem.task_reference
        doc["task"] = {
            "name": problem.task.name, "duration_s": ref.duration_s, "n_ticks": len(ref.t),
            "n_stops": len(ref.stops), "window_s": problem.train_config.duration,
            "window_start_s": np.asarray(draws["window_start_s"]).tolist(),
            "n_task_points": int(len(problem.task_points)),
            "schedule_domain_m": None if problem.domain is None else [np.asarray(d).tolist()
                                                                      for d in problem.domain],
        }
    if extra:
        doc.update(extra)
    return doc


def plot_loss(result: TuneResult, path: Path) -> Path:
    """Training loss against the step; rejected steps marked."""
    from .._plotting import save_figure, subplots

    h = result.run.history
    fig, ax = subplots(figsize=(6.4, 3.8))
    acc = [(r["step"], r["loss"]) for r in h if r["accepted"]]
    rej = [(r["step"], r["loss"]) for r in h if not r["accepted"]]
    if acc:
        ax.plot(*zip(*acc, strict=True), "o-", ms=3, label="accepted")
    if rej:
        top = max((v for _, v in acc), default=1.0)
        ys = [v if np.isfinite(v) and v > 0 else top for _, v in rej]  # non-finite: drawn at the top
        ax.plot([s for s, _ in rej], ys, "rx", label="rejected (non-finite: at the top)")
    ax.set_yscale("log")
    ax.set_ylabel("training loss [dimensionless]")
    name = "L-BFGS" if result.method == "lbfgs" else "Adam"
    ax.set_title(f"gradient tuning ({name}, reverse mode with remat)")
    ax.set_xlabel("evaluation (value and gradient)" if result.method == "lbfgs" else "optimiser step")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return save_figure(fig, path)


#: Line styles of the three joints' torques in :func:`plot_trajectories`.
_JOINT_STYLES = ("-", "--", ":")


def _median_scenario(paper: Evaluation) -> int:
    """The held-out scenario of median paper error: steady-state error, or tracking RMS on a task."""
    key = paper.sse_m if paper.tracking is None else paper.tracking["rms_m"]
    return int(np.argsort(key)[len(key) // 2])


def _error_norm(ev: Evaluation, i: int) -> np.ndarray:
    """‖q − q_d‖(t_k) (T,) of scenario ``i``: against its target, or its reference on a task."""
    q = np.asarray(ev.trajectory.q[i])
    want = np.asarray(ev.targets[i]) if ev.reference is None else np.asarray(ev.reference[i])
    return np.linalg.norm(q - want, axis=-1)


def _times(ev: Evaluation, i: int) -> np.ndarray:
    t = np.asarray(ev.trajectory.t)
    return t[i] if t.ndim == 2 else t  # (T,) or, from a vmapped run, (B, T)


def plot_trajectories(paper: Evaluation, tuned: Evaluation, path: Path, index: int | None = None) -> Path:
    """Error norm ‖q − q_d‖(t) and joint torques for one held-out scenario, paper vs tuned (on a task: the
    error against the reference q_d(t))."""
    from .._plotting import legend_outside, save_figure, subplots

    i = _median_scenario(paper) if index is None else int(index)
    fig, axes = subplots(2, 1, figsize=(8.6, 6.0), sharex=True)
    for name, ev, color in (("paper", paper, "C0"), ("tuned", tuned, "C1")):
        t = _times(ev, i)
        axes[0].semilogy(t, np.maximum(_error_norm(ev, i), 1e-7) * 1e3, color=color, label=f"{name} gains")
        tau = np.asarray(ev.trajectory.tau_cmd[i])
        for j, ls in enumerate(_JOINT_STYLES):
            axes[1].plot(t, tau[:, j], color=color, ls=ls, lw=0.7, alpha=0.85, label=f"{name}, joint {j + 1}")
    axes[0].set_ylabel("‖q − q_d‖ [mm]")
    legend_outside(axes[0])
    axes[0].grid(True, which="both", alpha=0.3)
    at = tuple(np.round(np.asarray(paper.targets[i]), 3).tolist())
    what = (f"median paper error; target {at} m" if paper.reference is None
            else "median paper tracking RMS along the task")
    axes[0].set_title(f"held-out scenario {i} ({what}): tracking error, stick–slip plant", fontsize=10)
    axes[1].set_ylabel("τ_cmd [N·m]")
    axes[1].set_xlabel("t [s]")
    axes[1].set_title("commanded joint torques", fontsize=10)
    axes[1].grid(True, alpha=0.3)
    legend_outside(axes[1])
    return save_figure(fig, path)


def plot_task_paths(problem: TuningProblem, paper: Evaluation, tuned: Evaluation, path: Path,
                    index: int | None = None) -> Path:
    """The path followed over the task's reference in one held-out scenario (median paper tracking RMS),
    paper vs tuned — the error q − q_d(t) magnified by a power of ten so that the largest reaches about a
    tenth of the task's size (the factor in the legend) — with the stops and the mechanism at the start; and
    the tracking error along the task of both, with the RMS over the held-out scenarios in the legend."""
    from .._plotting import draw_mechanism, legend_outside, save_figure, subplots

    assert paper.reference is not None and paper.tracking is not None and tuned.tracking is not None
    i = _median_scenario(paper) if index is None else int(index)
    ref = np.asarray(paper.reference[i])
    lo, hi = ref.min(axis=0), ref.max(axis=0)
    size = float(max(np.max(hi - lo), 0.02))
    # the error drawn magnified (a power of ten), so that the largest reaches about a tenth of the task's size
    worst = max(float(np.max(_error_norm(ev, i))) for ev in (paper, tuned))
    gain = 10.0 ** max(0, math.floor(math.log10(0.1 * size / worst))) if worst > 0 else 1.0
    fig, axes = subplots(1, 2, figsize=(12.4, 5.2))
    ax = axes[0]
    draw_mechanism(ax, problem.robot, ref[0], alpha=0.35, lw=1.0)
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.0, label="reference q_d(t)")
    for name, ev, color in (("paper", paper, "C0"), ("tuned", tuned, "C1")):
        q = ref + gain * (np.asarray(ev.trajectory.q[i]) - ref)
        ax.plot(q[:, 0], q[:, 1], color=color, lw=0.9, alpha=0.9,
                label=f"followed, {name} gains" + (f" (error ×{gain:g})" if gain > 1 else ""))
        axes[1].semilogy(_times(ev, i), np.maximum(_error_norm(ev, i), 1e-7) * 1e3, color=color, lw=0.8,
                         label=f"{name} gains (RMS over the held-out runs "
                               f"{ev.summary['tracking_rms_m'] * 1e3:.3g} mm)")
    stops = np.array([s.target_m for s in problem.task_reference.stops]).reshape(-1, 2)
    if len(stops):
        ax.plot(stops[:, 0], stops[:, 1], "ks", ms=5, mfc="none", label="stops")
    pad = 0.15 * size
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"held-out scenario {i}: the path followed over the reference", fontsize=10)
    legend_outside(ax, "below", ncols=2)
    axes[1].set_xlabel("t [s]")
    axes[1].set_ylabel("‖q − q_d(t)‖ [mm]")
    axes[1].set_title("tracking error along the task (stick–slip plant)", fontsize=10)
    axes[1].grid(True, which="both", alpha=0.3)
    legend_outside(axes[1], "below")
    name = problem.task.name or problem.task.description
    fig.suptitle(f"task: {name}")
    return save_figure(fig, path)


def plot_errors(paper: Evaluation, tuned: Evaluation, path: Path) -> Path:
    """Distribution of held-out steady-state errors and losses, paper vs tuned."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    from .._plotting import legend_outside, save_figure, subplots

    fig, axes = subplots(1, 2, figsize=(9.6, 4.4))
    for ax, key, label in ((axes[0], "sse_m", "steady-state error [mm]"),
                           (axes[1], "loss", "loss [dimensionless]")):
        a = np.asarray(getattr(paper, key)) * (1e3 if key == "sse_m" else 1.0)
        b = np.asarray(getattr(tuned, key)) * (1e3 if key == "sse_m" else 1.0)
        lo = max(min(a.min(), b.min()), 1e-6)
        bins = np.geomspace(lo, max(a.max(), b.max()) * 1.01, 20)
        ax.hist(a, bins=bins, histtype="step", lw=1.6, label="paper gains")
        ax.hist(b, bins=bins, histtype="step", lw=1.6, label="tuned gains")
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(label)
        ax.set_ylabel("held-out scenarios [count]")
        ax.set_title(label.split(" [")[0], fontsize=10)
        legend_outside(ax, "below", ncols=2)
    fig.suptitle(f"held-out distribution over {len(np.asarray(paper.loss))} scenarios (stick–slip plant)")
    return save_figure(fig, path)


def write_outputs(
    out: Path,
    problem: TuningProblem,
    result: TuneResult,
    paper: Evaluation,
    tuned: Evaluation,
    seed: int,
    budget: int,
    extra: dict[str, Any] | None = None,
    params: str | None = None,
) -> dict[str, Path]:
    """Write tuned.json, tuning.json and the three PNGs into ``out``; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    doc = tuned_document(problem, result, paper, tuned, seed, budget, params)
    paths = {
        "tuned": write_json(out / "tuned.json", doc),
        "tuning": write_json(out / "tuning.json", tuning_document(problem, result, extra)),
        "loss_curve": plot_loss(result, out / "loss_curve.png"),
        "trajectories": plot_trajectories(paper, tuned, out / "trajectories.png"),
        "heldout_errors": plot_errors(paper, tuned, out / "heldout_errors.png"),
    }
    if result.schedule is not None:
        paths["schedule_map"] = plot_schedule(problem, result.schedule, out / "schedule_map.png")
    if problem.task is not None:
        paths["task_paths"] = plot_task_paths(problem, paper, tuned, out / "task_paths.png")
    return paths


def plot_schedule(problem: TuningProblem, schedule: sched.GainSchedule, path: Path) -> Path:
    """The schedule as a map over the certified part of its domain: Λ, K, β (columns) per axis
    (rows), each relative to the reference gains, with the training targets (on a task: its reference path)
    marked and the mechanism drawn at the centre of the targets."""
    from .._plotting import draw_mechanism, save_figure, subplots

    pts = sched.region_grid(problem.robot, schedule.lo, schedule.hi, step=0.002)
    g = sched.evaluate_many(schedule, pts)
    tgt = np.asarray(problem.scenarios.train.target)
    centre = np.asarray(problem.scenarios.centre, float).reshape(2)
    fig, axes = subplots(2, 3, figsize=(13, 8.4), sharex=True, sharey=True)
    for j, (name, unit) in enumerate((("Λ", "1/s"), ("K", "N"), ("β", "s/m"))):
        field = sched.FIELDS[j]
        ref = np.broadcast_to(np.asarray(getattr(problem.reference, field), float), (2,))
        for a in range(2):
            ax = axes[a, j]
            vals = g[field][:, a]
            sc = ax.scatter(pts[:, 0], pts[:, 1], c=vals, s=9, marker="s", cmap="viridis")
            if problem.task_reference is None:
                ax.plot(tgt[:, 0], tgt[:, 1], "k.", ms=3, label="training targets")
            else:
                path_q = np.asarray(problem.task_reference.q)
                ax.plot(path_q[:, 0], path_q[:, 1], "k-", lw=0.8, label="the task's reference")
            draw_mechanism(ax, problem.robot, centre, alpha=0.5, lw=1.0)
            ax.set_title(f"{name}_{'xy'[a]} (reference {ref[a]:.3g} {unit})", fontsize=9)
            ax.set_aspect("equal")
            fig.colorbar(sc, ax=ax, shrink=0.8, label=f"{name}_{'xy'[a]} [{unit}]")
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
    # the view: the schedule's domain (the arms of the mechanism run out of it, towards their bases)
    lo, hi = np.asarray(schedule.lo, float), np.asarray(schedule.hi, float)
    pad = 0.25 * float(np.max(hi - lo))
    axes[0, 0].set_xlim(lo[0] - pad, hi[0] + pad)
    axes[0, 0].set_ylim(lo[1] - pad, hi[1] + pad)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(handles), frameon=False)
    fig.suptitle("scheduled gains over the certified part of the schedule's domain")
    return save_figure(fig, path)
