"""``redpar demo``: the whole pipeline on defaults — verify → reproduce → tune → export → deploy, then the
lab's task (a circle): tune for it, export it, deploy it on the simulated board and compare the paper's gains.

Each stage is the corresponding ``redpar`` subcommand, run in this process (so JAX compiles
once per function), writing into its own folder under ``--out``.  The demo then reads the
stages' JSON outputs (only their documented keys) and writes a one-screen summary and
``OUT/report.md``, which embeds every figure the stages produced.  The exit status is 0 when
every stage succeeded, else the first failing stage's exit code.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import click

from . import _progress
from ._cli_common import check_output_dir, closed_loop_xla, in_range, out_option, seed_option, write_json
from .tuning.cli import MAX_BUDGET

__all__ = ["MAX_DEPLOY_S", "MAX_JOBS", "MIN_DEPLOY_S", "TASK_FILE", "Stage", "default_jobs", "register",
           "run_demo"]

#: The range of ``redpar demo --duration`` (the deploy stage's run on the simulated board) [s].
MIN_DEPLOY_S, MAX_DEPLOY_S = 0.1, 3600.0
#: The most stages ``redpar demo --jobs`` runs side by side.
MAX_JOBS = 16
#: The task of the demo's task stages: a circle of radius 5 cm at 0.5 Hz about the base centroid, three
#: times, approached from the centre and ending with a 1 s stop (10 s in all; ``examples/tasks/circle.toml``
#: of the checkout).
TASK_FILE = Path(__file__).resolve().parents[1] / "examples" / "tasks" / "circle.toml"


@dataclass
class Stage:
    """One step of the pipeline: a name, its subcommand arguments, and what it produced."""

    name: str
    args: list[str]
    folder: Path
    exit_code: int | None = None
    seconds: float = 0.0
    outputs: dict[str, Any] = field(default_factory=dict)
    #: The stages whose outputs this one reads (it starts once they have ended).
    after: tuple[str, ...] = ()


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return {}


def _get(d: dict[str, Any], dotted: str, default: Any = None) -> Any:
    cur: Any = d
    for part in dotted.split("."):
        if not isinstance(cur, dict) or part not in cur:
            return default
        cur = cur[part]
    return cur


def _fmt(x: Any, spec: str = ".3g", scale: float = 1.0, unit: str = "") -> str:
    if isinstance(x, int | float) and not isinstance(x, bool):
        return f"{x * scale:{spec}}{unit}"
    return "n/a"


def _vec(v: Any) -> str:
    """A short rendering of a per-axis gain list."""
    if isinstance(v, list) and all(isinstance(x, int | float) for x in v):
        return "(" + ", ".join(f"{x:.3g}" for x in v) + ")"
    return "n/a"


def build_stages(out: Path, seed: int, budget: int | None, duration: float) -> list[Stage]:
    """The pipeline's stages with their command lines (paths inside ``out``)."""
    tune = ["tune", "--out", str(out / "tune"), "--seed", str(seed)]
    if budget is not None:
        tune += ["--budget", str(budget)]
    stages = _with_task(out, _with_schedule(out, _with_identification(out, [
        Stage("verify", ["verify", "--out", str(out / "verify")], out / "verify"),
        Stage("reproduce", ["reproduce", "--out", str(out / "reproduce")], out / "reproduce"),
        Stage("tune", tune, out / "tune"),
        Stage("export", ["export", "--gains", str(out / "tune" / "tuned.json"),
                         "--out", str(out / "controller.json")], out),
        Stage("deploy", ["deploy", "--artifact", str(out / "controller.json"), "--board", "sim",
                         "--duration", f"{duration:g}", "--out", str(out / "deploy")], out / "deploy"),
    ])))
    for st in stages:
        st.after = _AFTER.get(st.name, ())
    return stages


#: What each stage reads from the stages before it (its start waits for them when stages run side by side).
_AFTER: dict[str, tuple[str, ...]] = {
    "identify": ("excite", "excite-validation"),
    "tune": ("identify",), "tune-scheduled": ("identify",), "tune-task": ("identify",),
    "export": ("tune",), "deploy": ("export",),
    "export-task": ("tune-task",), "deploy-task": ("export-task",),
    "deploy-task-paper": ("export-task-paper",),
}
#: The order in which ready stages start when they run side by side: the longest chain (identification,
#: tuning, export, the real-time deploy) first, the independent stages after it.
_PRIORITY = ("excite", "excite-validation", "identify", "tune", "export", "deploy", "tune-task",
             "export-task", "deploy-task", "tune-scheduled", "verify", "reproduce", "export-task-paper",
             "deploy-task-paper")
#: Stages that run alone when stages run side by side (their timing is what they report): the
#: real-time deploy.
_REALTIME = frozenset({"deploy"})


def _with_identification(out: Path, stages: list[Stage]) -> list[Stage]:
    """The identification stages (:func:`redpar.identify.stages.demo_stages`: excite a simulated plant whose
    friction differs per joint from the nominal, identify it) inserted before tuning, which then tunes
    against the identified parameter file (``--params``)."""
    from .identify.stages import LAB_TOML, demo_stages

    k = next(i for i, st in enumerate(stages) if st.name == "tune")
    stages[k].args[1:1] = ["--params", str(out / LAB_TOML)]
    # the export checks and carries the gains for the plant they were tuned for (its β limit is that plant's)
    next(st for st in stages if st.name == "export").args[1:1] = ["--params", str(out / LAB_TOML)]
    return stages[:k] + [Stage(n, a, d) for n, a, d in demo_stages(out)] + stages[k:]


def _with_schedule(out: Path, stages: list[Stage]) -> list[Stage]:
    """A last stage that tunes gains scheduled over the region on the same scenarios (``tune --space
    scheduled``, the tuning stage's other options), for the report's comparison and schedule map; the
    exported controller keeps the constant gains."""
    tune = next(st for st in stages if st.name == "tune")
    args = list(tune.args)
    args[args.index("--out") + 1] = str(out / "tune_scheduled")
    return [*stages, Stage("tune-scheduled", [*args, "--space", "scheduled"], out / "tune_scheduled")]


def _with_task(out: Path, stages: list[Stage]) -> list[Stage]:
    """The task stages: tune for the circle (``tune --task``, the tuning stage's other options: its plant,
    seed and budget), export the tuned gains for it (the task tuned.json names) and the paper's gains for the
    same task, and deploy both on the simulated board for the task's length on a virtual clock (as fast as
    the machine computes: the run's arithmetic is the loop's own, its timing is not the demo's point)."""
    tune = next(st for st in stages if st.name == "tune")
    args = list(tune.args)
    args[args.index("--out") + 1] = str(out / "tune_task")
    task = str(TASK_FILE)
    # both exports for the plant the tuning stage tuned for (its --params), as the set-point export
    params = args[args.index("--params"):args.index("--params") + 2] if "--params" in args else []

    def deploy(name: str, artifact: str, folder: str) -> Stage:
        return Stage(name, ["deploy", "--artifact", str(out / artifact), "--board", "sim", "--virtual-time",
                            "--out", str(out / folder)], out / folder)

    return [*stages,
            Stage("tune-task", [*args, "--task", task], out / "tune_task"),
            Stage("export-task", ["export", *params, "--gains", str(out / "tune_task" / "tuned.json"),
                                  "--out", str(out / "controller_task.json")], out),
            Stage("export-task-paper",
                  ["export", *params, "--task", task, "--out", str(out / "controller_task_paper.json")], out),
            deploy("deploy-task", "controller_task.json", "deploy_task"),
            deploy("deploy-task-paper", "controller_task_paper.json", "deploy_task_paper")]


#: What a stage needs before it runs (a file an earlier stage writes): skipped, with the reason, without it.
_NEEDS = {"export-task": ("tune_task/tuned.json", "no tune_task/tuned.json — skipping the task's export"),
          "deploy": ("controller.json", "no controller.json — skipping deploy"),
          "deploy-task": ("controller_task.json", "no controller_task.json — skipping the task's deploy"),
          "deploy-task-paper": ("controller_task_paper.json",
                                "no controller_task_paper.json — skipping the paper's run of the task")}


def _clock(seconds: float) -> str:
    """``m:ss`` of an elapsed time."""
    m, sec = divmod(int(round(seconds)), 60)
    return f"{m}:{sec:02d}"


def run_demo(out: Path, seed: int = 0, budget: int | None = None, duration: float = 10.0,
             runner: Callable[[list[str]], int] | None = None,
             echo: Callable[[str], None] = click.echo,
             progress: bool | None = None, jobs: int = 1) -> tuple[int, dict[str, Any]]:
    """Run the pipeline; return (exit code, summary dict).

    With ``jobs`` = 1 the stages run one after another in this process, each through ``runner`` (one
    command line; default :func:`redpar.cli.main`).  With ``jobs`` > 1 (and no ``runner``) each stage is a
    ``redpar`` subprocess and up to ``jobs`` run at once, each once the stages it reads have ended
    (:mod:`redpar._pipeline`; the longest chain first; the real-time deploy alone, so that its timing
    figures are its own); their output is relayed prefixed with the stage's name.  Each stage
    is announced with the time since the demo started, and ends with its exit code and duration;
    ``progress`` (True/False) shows or hides the stages' own stage lines and progress bars (None: each
    stage's default, shown when stderr is a terminal).  The exit status is the first failing stage's (in
    the order of the report), else 0."""
    out.mkdir(parents=True, exist_ok=True)
    stages = build_stages(out, seed, budget, duration)
    t_all = time.perf_counter()
    number = {st.name: i for i, st in enumerate(stages, 1)}

    def ready(st: Stage) -> bool:
        """The stage's inputs: a fallback or a skip (with the reason) where an earlier stage left none."""
        if st.name == "export" and not (out / "tune" / "tuned.json").exists():
            st.args = [a for a in st.args if a not in ("--gains", str(out / "tune" / "tuned.json"))]
            echo("demo: no tuned.json — exporting the paper's gains instead")
        need = _NEEDS.get(st.name)
        if need is not None and not (out / need[0]).exists():
            st.exit_code = next((s.exit_code for s in stages if s.exit_code), None) or 3
            echo(f"demo: {need[1]}")
            return False
        return True

    def started(st: Stage) -> None:
        echo(f"\n── [{number[st.name]}/{len(stages)}, {_clock(time.perf_counter() - t_all)}] {st.name}: "
             f"redpar {' '.join(st.args)}")

    def ended(st: Stage) -> None:
        echo(f"── {st.name}: exit {st.exit_code} in {st.seconds:.1f} s "
             f"(demo total {_clock(time.perf_counter() - t_all)})")

    if jobs > 1 and runner is None:
        from . import _pipeline

        order = sorted(stages, key=lambda st: _PRIORITY.index(st.name) if st.name in _PRIORITY else 99)
        flag = [] if progress is None else ["--progress" if progress else "--no-progress"]
        _pipeline.run_parallel(
            order, jobs=jobs, echo=echo, prepare=ready, on_start=started, on_end=ended,
            extra_args=lambda st: flag if st.args[0] != "export" else [],
            command=None, alone=lambda st: st.name in _REALTIME)
    else:
        if runner is None:
            from .cli import main as runner  # late import: cli imports this module
        for st in stages:
            if not ready(st):
                continue
            t0 = time.perf_counter()
            started(st)
            with contextlib.nullcontext() if progress is None else _progress.override(progress):
                st.exit_code = int(runner(st.args))
            st.seconds = time.perf_counter() - t0
            ended(st)
    first_failure = next((st.exit_code for st in stages if st.exit_code), 0) or 0
    _task_figure(out)
    total = time.perf_counter() - t_all
    summary = _summarise(out, stages, total)
    write_json(out / "demo.json", summary)
    (out / "report.md").write_text(_report_md(out, stages, summary), encoding="utf-8")
    for line in _summary_lines(summary):
        echo(line)
    echo(f"\nreport: {out / 'report.md'}")
    return first_failure, summary


def _tuned(path: Path) -> dict[str, Any]:
    """What the demo shows of a ``tuned.json``, read by its one reader (:func:`redpar.tuned.load_tuned`): the
    constant gains (a schedule's at the centre of its domain) and the tuner's adjustments; empty when the
    stage left no valid file."""
    from .errors import RedparError
    from .tuned import load_tuned

    try:
        t = load_tuned(path)
    except RedparError:
        return {}
    g = t.smc_gains()
    return {"gains": {k: [float(v) for v in getattr(g, k)] for k in ("lam", "k", "beta")},
            "adjustments": list(t.adjustments)}


def _task_figure(out: Path) -> Path | None:
    """``OUT/task_paths.png``: the paths the task's two runs followed over the reference and their tracking
    errors (:func:`redpar.deploy.plots.plot_task_comparison`, from their logs); ``None`` when a run left no
    readable log."""
    from .deploy.log import read_log
    from .deploy.plots import plot_task_comparison
    from .errors import RedparError

    runs = {}
    for label, folder in (("tuned gains", "deploy_task"), ("paper's gains", "deploy_task_paper")):
        try:
            runs[label] = read_log(out / folder)
        except (RedparError, OSError, ValueError):
            return None
    title = "the circle task on the simulated board: tuned against the paper's gains"
    return plot_task_comparison(runs, out / "task_paths.png", title=title)


def _run_of_task(summary: dict[str, Any]) -> dict[str, Any]:
    """What the demo shows of a task run's ``summary.json``: its ``tracking`` and ``stops`` figures."""
    stops = summary.get("stops") if isinstance(summary.get("stops"), list) else []
    return {"ticks": summary.get("ticks"), "stop_reason": summary.get("stop_reason"),
            "rms_m": _get(summary, "tracking.rms_m"), "max_m": _get(summary, "tracking.max_m"),
            "stop_errors_m": [st.get("steady_state_error_m") for st in stops],
            "within_goal_tolerance": [st.get("within_goal_tolerance") for st in stops]}


def _summarise(out: Path, stages: list[Stage], total: float) -> dict[str, Any]:
    ver = _read_json(out / "verify" / "report.json")
    rep = _read_json(out / "reproduce" / "reproduce.json")
    tun = _read_json(out / "tune" / "tuned.json")  # the tuning's reports (held-out results)
    sch = _read_json(out / "tune_scheduled" / "tuned.json")
    tuned = _tuned(out / "tune" / "tuned.json")
    dep = _read_json(out / "deploy" / "summary.json")
    tun_task = _read_json(out / "tune_task" / "tuned.json")
    checks = ver.get("checks", []) if isinstance(ver.get("checks"), list) else []
    return {
        "stages": {s.name: {"exit_code": s.exit_code, "seconds": round(s.seconds, 2)} for s in stages},
        "total_seconds": round(total, 2),
        "verify": {
            "checks_passed": sum(1 for c in checks if c.get("passed")),
            "checks_total": len(checks),
            "failed": [c.get("name") for c in checks if not c.get("passed")],
            "certified_area_m2": _get(ver, "certified_region.area_m2"),
            "certified_description": _get(ver, "certified_region.description"),
            "erratum_28_detected": ver.get("erratum_28_detected"),
            "beta_max": _get(ver, "beta_limit.beta_max_s_per_m"),
        },
        "reproduce": {
            "pd_steady_state_error_m": _get(rep, "pd.steady_state_error_m"),
            "smc_steady_state_error_m": _get(rep, "smc.steady_state_error_m"),
            "pd_rms_torque_Nm": _get(rep, "pd.rms_torque_Nm"),
            "smc_rms_torque_Nm": _get(rep, "smc.rms_torque_Nm"),
            "smc_chattering": _get(rep, "smc.chattering"),
            "beta": rep.get("beta"),
            "beta_limit": _get(rep, "beta_limit.beta_max_s_per_m"),
        },
        "tune": {
            "gains": tuned.get("gains"),
            "adjustments": tuned.get("adjustments"),
            "beta_max": _get(tun, "beta_limit.beta_max_s_per_m"),
            "paper_loss": _get(tun, "heldout.paper.loss"),
            "tuned_loss": _get(tun, "heldout.tuned.loss"),
            "paper_sse_m": _get(tun, "heldout.paper.steady_state_error_m"),
            "tuned_sse_m": _get(tun, "heldout.tuned.steady_state_error_m"),
        },
        "tune_scheduled": {
            "gains_at_centre": sch.get("gains"),
            "tuned_loss": _get(sch, "heldout.tuned.loss"),
            "tuned_sse_m": _get(sch, "heldout.tuned.steady_state_error_m"),
            "torque_variation_end_median_nm_per_s":
                _get(sch, "heldout.tuned.torque_variation_end_median_nm_per_s"),
            "schedule_check_ok": _get(sch, "schedule_check.ok"),
            "schedule_worst_beta_ratio": _get(sch, "schedule_check.worst_ratio"),
        },
        "deploy": {
            "ticks": dep.get("ticks"),
            "overruns": dep.get("overruns"),
            "lateness_us": dep.get("lateness_us"),
            "compute_us": dep.get("compute_us"),
            "final_error_m": dep.get("final_error_m"),
            "safety_events": dep.get("safety_events"),
        },
        "task": {
            "file": str(TASK_FILE),
            "gains": _tuned(out / "tune_task" / "tuned.json").get("gains"),
            "paper_loss": _get(tun_task, "heldout.paper.loss"),
            "tuned_loss": _get(tun_task, "heldout.tuned.loss"),
            "tuned": _run_of_task(_read_json(out / "deploy_task" / "summary.json")),
            "paper": _run_of_task(_read_json(out / "deploy_task_paper" / "summary.json")),
        },
    }


def _summary_lines(s: dict[str, Any]) -> list[str]:
    v, r, t, d = s["verify"], s["reproduce"], s["tune"], s["deploy"]
    sc = s.get("tune_scheduled", {})
    gains = t.get("gains") or {}
    lat, comp = d.get("lateness_us") or {}, d.get("compute_us") or {}
    stages = ", ".join(f"{k} {'ok' if x['exit_code'] == 0 else 'FAILED(' + str(x['exit_code']) + ')'}"
                       f" {x['seconds']:.0f}s" for k, x in s["stages"].items())
    return [
        "",
        "════════════════════════════ redpar demo summary ════════════════════════════",
        f" stages       {stages}  (total {s['total_seconds']:.0f} s)",
        f" verify       {v['checks_passed']}/{v['checks_total']} checks passed"
        + (f"; failed: {', '.join(map(str, v['failed']))}" if v["failed"] else "")
        + f"; erratum (28) detected: {v['erratum_28_detected']};"
        f" β limit {_vec(v['beta_max'])} s/m",
        f" region       certified singularity-free area {_fmt(v['certified_area_m2'], '.4f', 1.0, ' m²')}",
        f" reproduce    steady-state error PD {_fmt(r['pd_steady_state_error_m'], '.3g', 1e3, ' mm')}"
        f" vs SMC {_fmt(r['smc_steady_state_error_m'], '.3g', 1e3, ' mm')};"
        f" rms torque PD {_fmt(r['pd_rms_torque_Nm'], '.3g')} / SMC "
        f"{_fmt(r['smc_rms_torque_Nm'], '.3g')} N·m",
        f" tune         Λ = {_vec(gains.get('lam'))}, K = {_vec(gains.get('k'))}, "
        f"β = {_vec(gains.get('beta'))}  (paper Λ = 7.5, K = 8)",
        f"              held-out loss {_fmt(t['paper_loss'])} → {_fmt(t['tuned_loss'])}; steady-state error"
        f" {_fmt(t['paper_sse_m'], '.3g', 1e3, ' mm')} → {_fmt(t['tuned_sse_m'], '.3g', 1e3, ' mm')}",
        f" scheduled    held-out loss {_fmt(sc.get('tuned_loss'))}; steady-state error"
        f" {_fmt(sc.get('tuned_sse_m'), '.3g', 1e3, ' mm')} (constant gains"
        f" {_fmt(t['tuned_sse_m'], '.3g', 1e3, ' mm')})",
        f" deploy       {d.get('ticks', 'n/a')} ticks, {d.get('overruns', 'n/a')} overruns; lateness p50/p99"
        f" {_fmt(lat.get('p50'), '.0f')}/{_fmt(lat.get('p99'), '.0f')} µs; compute p50/p99"
        f" {_fmt(comp.get('p50'), '.1f')}/{_fmt(comp.get('p99'), '.1f')} µs;"
        f" final error {_fmt(d.get('final_error_m'), '.3g', 1e3, ' mm')}",
        *_task_lines(s.get("task", {})),
        "═════════════════════════════════════════════════════════════════════════════",
    ]


def _stop_mm(run: dict[str, Any]) -> str:
    errs = run.get("stop_errors_m") or []
    return ", ".join(_fmt(e, ".3g", 1e3, " mm") for e in errs) or "n/a"


def _task_lines(k: dict[str, Any]) -> list[str]:
    """The summary's lines on the task stages: the tracking error along the circle, tuned against paper."""
    tu, pa = k.get("tuned") or {}, k.get("paper") or {}
    mm = lambda r, key: _fmt(r.get(key), ".3g", 1e3, " mm")  # noqa: E731
    return [f" task         circle: tracking rms {mm(tu, 'rms_m')} (tuned) vs {mm(pa, 'rms_m')} (paper); max "
            f"{mm(tu, 'max_m')} vs {mm(pa, 'max_m')}; stop error {_stop_mm(tu)} vs {_stop_mm(pa)}"]


def _figures(folder: Path, root: Path) -> list[str]:
    if not folder.is_dir():
        return []
    return [f"![{p.stem}]({p.relative_to(root).as_posix()})" for p in sorted(folder.glob("*.png"))]


def _report_md(out: Path, stages: list[Stage], s: dict[str, Any]) -> str:
    v, r, t, d = s["verify"], s["reproduce"], s["tune"], s["deploy"]
    lines = ["# redpar demo report", "",
             "The whole pipeline on defaults: verification of the model and the paper's claims, the",
             "reproduction of the paper's two experiments, identification of a simulated plant whose",
             "friction, rotor inertia and payload differ from the nominal, gradient tuning of the SMC on the",
             "identified plant, export of the tuned controller and a 10 s run of the 1 kHz deploy loop on",
             "the simulated board.", "",
             "```", *_summary_lines(s)[2:-1], "```", "",
             "| stage | command | exit | seconds |", "|---|---|---|---|"]
    for st in stages:
        lines.append(f"| {st.name} | `redpar {' '.join(st.args)}` | {st.exit_code} | {st.seconds:.1f} |")
    lines += ["", "## 1. Verification", "",
              f"{v['checks_passed']} of {v['checks_total']} checks passed. The erratum in eq. (28) was "
              f"{'detected' if v['erratum_28_detected'] else 'NOT detected'}. "
              f"The β limit of the paper's gains, the one every command reports: {_vec(v['beta_max'])} s/m "
              "(the sampled loop at 1 kHz without computation delay, the law on the tick's filtered "
              "velocity, the controller's own model as the plant, least over the default export region); "
              f"the reproduction uses β = {_fmt(r['beta'], '.3g')}. "
              f"Certified region: {v['certified_description'] or 'n/a'} "
              f"(area {_fmt(v['certified_area_m2'], '.4f', 1.0, ' m²')}). "
              "Full report: [verify/report.md](verify/report.md).", "",
              *_figures(out / "verify", out), "",
              "## 2. The paper's experiments", "",
              f"PD (K_p = 110, K_v = 5) to (0.3, 0.15): mean steady-state error "
              f"{_fmt(r['pd_steady_state_error_m'], '.3g', 1e3, ' mm')}; SMC (Λ = 7.5, K = 8) to (0.3, 0.1): "
              f"{_fmt(r['smc_steady_state_error_m'], '.3g', 1e3, ' mm')}. Chattering (total variation of τ "
              f"per second) {_fmt(r['smc_chattering'])} N·m/s. Details: "
              "[reproduce/reproduce.json](reproduce/reproduce.json).", "",
              *_figures(out / "reproduce", out), "",
              "## 3. Tuning", "",
              f"Tuned gains: `{json.dumps(t.get('gains'))}`. Held-out objective {_fmt(t['paper_loss'])} "
              f"(paper's gains) → {_fmt(t['tuned_loss'])} (tuned); steady-state error "
              f"{_fmt(t['paper_sse_m'], '.3g', 1e3, ' mm')} → "
              f"{_fmt(t['tuned_sse_m'], '.3g', 1e3, ' mm')}.", "",
              *_figures(out / "tune", out), "",
              *_schedule_section(out, s), "",
              "## 4. Deploy (simulated board, real time)", "",
              f"{d.get('ticks')} ticks, {d.get('overruns')} overruns, "
              f"safety events {d.get('safety_events')}; "
              f"lateness {d.get('lateness_us')} µs; compute {d.get('compute_us')} µs; final error "
              f"{_fmt(d.get('final_error_m'), '.3g', 1e3, ' mm')}. Summary: "
              "[deploy/summary.json](deploy/summary.json).", "",
              *_figures(out / "deploy", out), "",
              *_task_section(out, s.get("task", {})), ""]
    from .identify.stages import report_lines

    return "\n".join(lines + report_lines(out))


def _task_section(out: Path, k: dict[str, Any]) -> list[str]:
    """The report's section on the task stages: the circle followed with the gains tuned for it and with the
    paper's, with the comparison figure and each run's own tracking figure."""
    tu, pa = k.get("tuned") or {}, k.get("paper") or {}
    mm = lambda r, key: _fmt(r.get(key), ".3g", 1e3, " mm")  # noqa: E731
    rows = [f"| {name} | {mm(r, 'rms_m')} | {mm(r, 'max_m')} | {_stop_mm(r)} | {r.get('ticks')} "
            f"| {r.get('stop_reason')} |"
            for name, r in (("tuned for the task", tu), ("paper's (Λ = 7.5, K = 8, β = 40)", pa))]
    fig = ["![task_paths](task_paths.png)"] if (out / "task_paths.png").exists() else []
    return ["## 5. The lab's task: a circle", "",
            f"The task file `{Path(k.get('file') or TASK_FILE).name}` (docs/tasks.md): a circle of radius "
            "5 cm at 0.5 Hz about the base centroid, three times, approached from the centre and ending with "
            "a 1 s stop. `redpar tune --task` tuned the gains along it "
            f"(`{json.dumps(k.get('gains'))}`; held-out objective {_fmt(k.get('paper_loss'))} with the "
            f"paper's gains → {_fmt(k.get('tuned_loss'))}), `redpar export` carried the task in the artifact "
            "(checked against the safe envelope at every sample), and `redpar deploy` followed it on the "
            "simulated board for the task's length (virtual clock). The paper's gains ran the same task.", "",
            "| gains | tracking rms | tracking max | stop error | ticks | stop |",
            "|---|---|---|---|---|---|",
            *rows, "",
            "Summaries: [deploy_task/summary.json](deploy_task/summary.json), "
            "[deploy_task_paper/summary.json](deploy_task_paper/summary.json).", "", *fig, "",
            *_figures(out / "deploy_task", out)]


def _schedule_section(out: Path, s: dict[str, Any]) -> list[str]:
    """The report's paragraph on the scheduled gains (the last stage) with the schedule map."""
    sc, t = s.get("tune_scheduled", {}), s["tune"]
    if not (out / "tune_scheduled" / "tuned.json").exists():
        return ["### Scheduled gains", "", "Not tuned (the tune-scheduled stage did not finish)."]
    ok = sc.get("schedule_check_ok")
    return ["### Scheduled gains", "",
            "Λ, K and β per axis as smooth functions of the target (a 4 × 4 cubic B-spline field each, "
            "`redpar tune --space scheduled`), tuned on the same scenarios: held-out objective "
            f"{_fmt(sc.get('tuned_loss'))} (constant gains {_fmt(t['tuned_loss'])}); steady-state error "
            f"{_fmt(sc.get('tuned_sse_m'), '.3g', 1e3, ' mm')} (constant "
            f"{_fmt(t['tuned_sse_m'], '.3g', 1e3, ' mm')}). The tanh slope stays within the chattering "
            f"limit on a 5 mm grid of the region: {'yes' if ok else 'no' if ok is not None else 'n/a'} "
            f"(largest β/β_max {_fmt(sc.get('schedule_worst_beta_ratio'), '.3f')}). The exported controller "
            "keeps the constant gains. The map, over the certified part of the schedule's domain:", "",
            *_figures(out / "tune_scheduled", out)]


def register(group: click.Group) -> None:
    @group.command("demo")
    @out_option("out")
    @seed_option
    @click.option("--budget", type=int, default=None, callback=in_range(1, MAX_BUDGET),
                  help="Tuning budget (optimiser steps); default: tune's own default.")
    @click.option("--duration", type=float, default=10.0, show_default=True,
                  callback=in_range(MIN_DEPLOY_S, MAX_DEPLOY_S, unit="s"),
                  help=f"Seconds of the real-time deploy run on the simulated board "
                       f"({MIN_DEPLOY_S:g} to {MAX_DEPLOY_S:g}).")
    @click.option("--jobs", type=int, default=None, callback=in_range(1, MAX_JOBS),
                  help="Stages run side by side, each a redpar process (1: one after another in this "
                       "process); default: the number of cores, at most 4.")
    @_progress.progress_option
    def demo(out: Path, seed: int, budget: int | None, duration: float, jobs: int | None) -> int:
        """Run the whole pipeline (verify → reproduce → tune → export → deploy, and the lab's task) and write
        OUT/report.md."""
        jobs = default_jobs() if jobs is None else jobs
        if jobs == 1:
            closed_loop_xla(all_cores=True)  # before JAX starts: the stages run in this process
        check_output_dir(out)  # before any stage: nothing is created when --out cannot be written
        # the demo's choice of stage lines and bars is handed down to every stage
        code, _ = run_demo(out, seed=seed, budget=budget, duration=duration,
                           progress=_progress.stages_enabled(), jobs=jobs)
        return code


def default_jobs() -> int:
    """``redpar demo``'s default ``--jobs``: the cores this process may run on, at most 4."""
    import os

    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(1, min(4, n))
