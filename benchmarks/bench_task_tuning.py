"""Tuning for a task: the paper's gains, tuned constant gains and gain schedules along the lab's tasks.

For each scenario seed and each task (``examples/tasks/points.toml``: a triangle of set points 15 cm apart,
each held 1 s; ``examples/tasks/circle.toml``: a circle of radius 5 cm at 0.5 Hz, three times) it draws one
batch of scenarios from the task (``--n-train`` training windows of ``--window`` s along the task's reference,
``--n-heldout`` held-out runs of the whole task; the plant varied as ``redpar tune`` varies it), tunes the
constant gains (Λ, K, β per axis and f_c) with the default gradient tuner (``--budget`` evaluations) and
runs the paper's and the tuned gains on the held-out runs in the exact loop (stick–slip friction, the rounding
encoder with its random phase, one sample of delay).  On the circle it also tunes three gain schedules
(their gains following the reference) and runs them on the same held-out runs:

- ``schedule_4x4``: the default 4 × 4 B-spline basis, from the paper's gains;
- ``schedule_6x6``: a larger basis (6 × 6), from the paper's gains;
- ``schedule_more_scenarios``: the 4 × 4 basis on twice the training windows;
- ``schedule_from_constant``: the 4 × 4 basis starting from the tuned constant optimum (the schedule's
  base gains and f_c are the constant optimum, all its log-multipliers 0);
- ``schedule_from_constant_fine``: the same with a tenth of Adam's learning rate (:data:`FINE_LR`).

It reports per seed and as medians over the seeds the RMS tracking error along the task, its largest over
the held-out runs, the maximum error, the mean steady-state error at the stops, and the ratios paper /
tuned constant (target ≥ 2 on both tasks) and tuned constant / schedule on the circle (target ≥ 1.3).  The
record (``out/bench_task_tuning.json``) is rewritten after every seed, so an interrupted run keeps the seeds
it finished.

    python -m benchmarks task_tuning                  # 5 seeds, 16 × 1 s windows, 16 held out, budget 40
    python -m benchmarks.bench_task_tuning --quick    # a smoke run: 1 seed, budget 2, 4 held out

Like ``bench_schedule`` it exposes one XLA host device per core (``benchmarks/_cores.py``).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import _cores, _record

_cores.setup()

ROOT = Path(__file__).resolve().parent.parent
TASKS = {"points": ROOT / "examples/tasks/points.toml", "circle": ROOT / "examples/tasks/circle.toml"}
ATTEMPTS = ("schedule_4x4", "schedule_6x6", "schedule_more_scenarios", "schedule_from_constant",
            "schedule_from_constant_fine")
#: Adam's learning rate of ``schedule_from_constant_fine`` (a tenth of the default: near an optimum the
#: default first steps overshoot)
FINE_LR = 0.02
#: the figures compared, from :func:`redpar.tuning.evaluate`'s summary on a task
FIELDS = ("tracking_rms_m", "tracking_rms_max_m", "tracking_max_m", "steady_state_error_m", "loss",
          "torque_variation_end_median_nm_per_s", "max_torque_ratio", "chattering_ok", "diverged")


def _figures(ev: Any) -> dict[str, Any]:
    out = {k: ev.summary[k] for k in FIELDS}
    out["stops_steady_state_error_m"] = [s["steady_state_error_m"] for s in ev.summary["stops"]]
    return out


def _tuned(r: Any, pb: Any, ev: Any) -> dict[str, Any]:
    return {"train_loss": r.run.loss, "n_evals": r.run.n_evals, "stop": r.run.stop_reason,
            "rejected": len(r.run.events), "wall_s": r.wall_s, "compile_s": r.compile_s,
            "cutoff_hz": r.cutoff_hz, "n_params": pb.space.size, "adjustments": list(r.adjustments),
            "task_check_ok": None if r.task_check is None else bool(r.task_check.ok), **_figures(ev)}


def run_task(seed: int, name: str, args: argparse.Namespace) -> dict[str, Any]:
    from redpar import sim
    from redpar.params import SMCGains
    from redpar.task import load_task
    from redpar.tuning import ScenarioSpec, TuneConfig, evaluate, make_problem, pack, tune
    from redpar.tuning import objective as obj
    from redpar.tuning import tuner as tune_mod

    task = load_task(TASKS[name])
    cfg = dataclasses.replace(tune_mod.DEFAULT_TRAIN_CONFIG, duration=args.window)
    spec = ScenarioSpec(n_train=args.n_train, n_heldout=args.n_heldout, seed=seed)
    conf = TuneConfig(budget=args.budget, progress=False)
    t0 = time.perf_counter()
    pb = make_problem(spec, space="constant", train_config=cfg, task=task)
    ref = pb.task_reference
    out: dict[str, Any] = {"duration_s": ref.duration_s, "n_stops": len(ref.stops)}
    out["paper"] = _figures(evaluate(pb, SMCGains.paper(), sim.DEFAULT_VELOCITY_CUTOFF_HZ))
    r = tune(pb, conf)
    out["constant"] = _tuned(r, pb, evaluate(pb, r.gains, r.cutoff_hz))
    out["constant"]["gains"] = {k: np.asarray(getattr(r.gains, k)).tolist() for k in ("lam", "k", "beta")}
    p, c = out["paper"], out["constant"]
    out["rms_ratio_paper_over_constant"] = p["tracking_rms_m"] / c["tracking_rms_m"]
    if name == "circle" and not args.no_schedules:
        # every attempt runs on the held-out runs of this seed's batch (those of the constant gains; the
        # attempt with more scenarios draws other held-out runs: it is evaluated on a problem of the seed's)
        held = None
        for attempt in (a for a in ATTEMPTS if a in args.attempts.split(",")):
            kw: dict[str, Any] = {"space": "scheduled"}
            theta0 = None
            if attempt == "schedule_6x6":
                kw["space"] = obj.scheduled_space((6, 6))
            elif attempt == "schedule_more_scenarios":
                kw["spec"] = dataclasses.replace(spec, n_train=2 * spec.n_train)
            elif attempt.startswith("schedule_from_constant"):
                kw["reference"] = r.gains
            pbs = make_problem(kw.pop("spec", spec), train_config=cfg, task=task, **kw)
            if attempt.startswith("schedule_from_constant"):
                theta0 = np.asarray(pack(pbs.space, r.gains, r.cutoff_hz))
            if held is None and attempt != "schedule_more_scenarios":  # the constant gains' held-out runs
                held = pbs
            fine = dataclasses.replace(conf, learning_rate=FINE_LR)
            rs = tune(pbs, fine if attempt.endswith("_fine") else conf, theta0=theta0)
            out[attempt] = _tuned(rs, pbs, evaluate(pbs if held is None else held, rs.schedule, rs.cutoff_hz))
            out[attempt]["domain_m"] = [np.asarray(d).tolist() for d in pbs.domain]
            out[f"rms_ratio_constant_over_{attempt}"] = c["tracking_rms_m"] / out[attempt]["tracking_rms_m"]
    out["wall_s"] = time.perf_counter() - t0
    return out


def summarise(per_seed: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"n_seeds": len(per_seed)}
    for name in TASKS:
        rows = [s[name] for s in per_seed if name in s]
        if not rows:
            continue
        who = ["paper", "constant", *[a for a in ATTEMPTS if a in rows[0]]]
        keys = ("tracking_rms_m", "tracking_rms_max_m", "tracking_max_m", "steady_state_error_m")
        med = {w: {k: float(np.median([r[w][k] for r in rows])) for k in keys} for w in who}
        ratios = {k: float(np.median([r[k] for r in rows])) for k in rows[0] if k.startswith("rms_ratio")}
        out[name] = {"median": med, "median_ratios": ratios,
                     "min_ratio_paper_over_constant": float(min(r["rms_ratio_paper_over_constant"]
                                                                for r in rows)),
                     "target_2x_met": ratios["rms_ratio_paper_over_constant"] >= 2.0}
        sched = {a: ratios[f"rms_ratio_constant_over_{a}"] for a in ATTEMPTS
                 if f"rms_ratio_constant_over_{a}" in ratios}
        if sched:
            best = max(sched, key=sched.get)
            out[name]["best_schedule"] = best
            out[name]["schedule_target_1_3x_met"] = sched[best] >= 1.3
    return out


def table(per_seed: list[dict[str, Any]], summary: dict[str, Any]) -> str:
    lines = [f"{'seed':>4} {'task':<7} {'gains':<24} {'RMS µm':>8} {'RMS max µm':>10} {'max µm':>8} "
             f"{'stops µm':>9} {'tune s':>7}"]
    for s in per_seed:
        for name in TASKS:
            if name not in s:
                continue
            for who in ("paper", "constant", *ATTEMPTS):
                if who not in s[name]:
                    continue
                r = s[name][who]
                lines.append(f"{s['seed']:>4} {name:<7} {who:<24} {r['tracking_rms_m'] * 1e6:>8.2f} "
                             f"{r['tracking_rms_max_m'] * 1e6:>10.2f} {r['tracking_max_m'] * 1e6:>8.2f} "
                             f"{r['steady_state_error_m'] * 1e6:>9.2f} {r.get('wall_s', 0.0):>7.1f}")
            ratios = ", ".join(f"{k.removeprefix('rms_ratio_')} ×{v:.3f}" for k, v in s[name].items()
                               if k.startswith("rms_ratio"))
            lines.append(f"     {name}: RMS {ratios}")
    for name in TASKS:
        if name in summary:
            m = summary[name]
            lines.append(f"median over {summary['n_seeds']} seeds, {name}: " + ", ".join(
                f"{k.removeprefix('rms_ratio_')} ×{v:.3f}" for k, v in m["median_ratios"].items())
                + f" (paper/constant ≥ 2: {m['target_2x_met']}"
                + (f"; best schedule {m['best_schedule']}, ≥ 1.3: {m['schedule_target_1_3x_met']}"
                   if "best_schedule" in m else "") + ")")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_task_tuning",
                                description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0,1,2,3,4")
    p.add_argument("--tasks", default="points,circle", help="comma-separated: points, circle")
    p.add_argument("--n-train", type=int, default=16, help="training windows (enough to cover each task)")
    p.add_argument("--n-heldout", type=int, default=16, help="held-out runs of the whole task")
    p.add_argument("--window", type=float, default=1.0, help="training window [s]")
    p.add_argument("--budget", type=int, default=40, help="tuner evaluations per tuning")
    p.add_argument("--no-schedules", action="store_true", help="constant gains only (no schedule attempts)")
    p.add_argument("--attempts", default=",".join(ATTEMPTS),
                   help=f"schedule attempts on the circle, comma-separated (default: {', '.join(ATTEMPTS)})")
    p.add_argument("--quick", action="store_true", help="1 seed, budget 2, 4 held out")
    p.add_argument("--out", default="out/bench_task_tuning.json")
    args = p.parse_args(argv)
    if args.quick:
        args.seeds, args.n_heldout, args.budget = "0", 4, 2
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    bad = sorted(set(a.strip() for a in args.attempts.split(",")) - set(ATTEMPTS))
    if bad:
        p.error(f"unknown attempt(s) {bad}; choose from {list(ATTEMPTS)}")
    unknown = sorted(set(tasks) - set(TASKS))
    if unknown:
        p.error(f"unknown task(s) {unknown}; choose from {sorted(TASKS)}")
    rc = _cores.rerun_if_needed("benchmarks.bench_task_tuning", argv)
    if rc is not None:
        return rc
    import os

    t0 = time.perf_counter()
    command = "python -m benchmarks.bench_task_tuning " + " ".join(sys.argv[1:] if argv is None else argv)
    per_seed: list[dict[str, Any]] = []
    load = [list(os.getloadavg())]
    for seed in (int(s) for s in args.seeds.split(",") if s.strip()):
        row: dict[str, Any] = {"seed": seed}
        for name in tasks:
            row[name] = run_task(seed, name, args)
            print(f"  seed {seed} {name} done ({time.perf_counter() - t0:.0f} s)", flush=True)
        per_seed.append(row)
        load.append(list(os.getloadavg()))
        summary = summarise(per_seed)
        record = {**_record.stamp("task_tuning"), "command": command,
                  "settings": {k: v for k, v in vars(args).items() if k != "out"}, "seeds": per_seed,
                  "summary": summary, "load_average_per_seed": load, "total_s": time.perf_counter() - t0}
        path = _record.write(Path(args.out), record)
    print(table(per_seed, summary))
    print(f"written {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
