"""Gradient tuner against strong black-box baselines on the same compiled objective and budget.

For each scenario seed (one draw of the training batch) it runs the default gradient tuner
(:func:`redpar.tuning.tune` with :class:`~redpar.tuning.TuneConfig`'s defaults: Adam, 60 value-and-gradient
evaluations at most, early stopping), CMA-ES with IPOP restarts (:func:`redpar.tuning.baselines.cma_es`) and
Nelder–Mead with restarts (:func:`redpar.tuning.baselines.nelder_mead_restarts`), both value-only on the
same compiled objective from the same start (the paper's gains) in the same coordinates, and reports for
each method the evaluations and the wall time (compilation excluded, reported apart) until its best-so-far
loss came within 1 % of the best loss any method found for that seed, and the median over the seeds.

    python -m benchmarks baselines                         # 5 seeds, 64 scenarios × 1 s, full space (7)
    python -m benchmarks.bench_baselines --quick           # a smoke run: 2 seeds, 4 scenarios × 0.1 s
    python -m benchmarks.bench_baselines --help

Like ``bench_tuning`` it exposes one XLA host device per core (``benchmarks/_cores.py``); the tuning
problem shards its batch over them.  Results go to stdout (a table) and ``--out`` (JSON).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import _cores, _record

_cores.setup()  # one XLA host device per core: the tuning batch is sharded over them

#: The methods compared, in table order: "gradient" is the default tuner (TuneConfig's method),
#: "adam"/"lbfgs" the two gradient optimisers named (whichever is not the default is run too).
METHODS = ("gradient", "other_gradient", "cma_es", "nm_restarts")


def reach(history: list[dict], target: float) -> dict[str, Any]:
    """Evaluations and wall time [s] until the best valid loss so far is ≤ ``target`` (None if never)."""
    best = math.inf
    for i, h in enumerate(history):
        if h.get("accepted", True) and math.isfinite(h["loss"]):
            best = min(best, h["loss"])
        if best <= target:
            return {"evals": i + 1, "t_s": float(h["t_s"])}
    return {"evals": None, "t_s": None}


def run_seed(seed: int, args: argparse.Namespace) -> dict[str, Any]:
    """The three methods on one scenario draw; the per-method record of the module docstring."""
    from redpar.tuning import ScenarioSpec, TuneConfig, make_problem, tune
    from redpar.tuning import tuner as tune_mod
    from redpar.tuning.baselines import cma_es, nelder_mead_restarts

    cfg = dataclasses.replace(tune_mod.DEFAULT_TRAIN_CONFIG, duration=args.duration)
    t0 = time.perf_counter()
    pb = make_problem(ScenarioSpec(n_train=args.n_train, n_heldout=1, seed=seed), space=args.space,
                      train_config=cfg)
    setup_s = time.perf_counter() - t0
    runs: dict[str, dict[str, Any]] = {}
    g_default_theta: Any = None
    default = TuneConfig().method
    other = next(m for m in tune_mod.METHODS if m != default)
    for name, method in (("gradient", default), ("other_gradient", other)):
        budget = TuneConfig().budget if args.grad_budget is None else args.grad_budget
        g = tune(pb, TuneConfig(budget=budget, progress=False, method=method))
        gn = np.asarray([h["grad_norm"] for h in g.run.history if math.isfinite(h["grad_norm"])])
        if name == "gradient":
            g_default_theta = g.theta
        runs[name] = {"method": method, "theta": g.theta.tolist(), "best_loss": g.run.loss,
                      "history": g.run.history, "n_evals": g.run.n_evals, "compile_s": g.compile_s,
                      "wall_s": g.run.wall_s,
                      "stop": g.run.stop_reason, "rejected": len(g.run.events),
                      "grad_norm_max_over_median": float(gn.max() / np.median(gn)) if gn.size else None,
                      "grad_norm_argmax": int(np.argmax(gn)) if gn.size else None,
                      "grad_norm_max_after_first_over_median":
                          float(gn[1:].max() / np.median(gn)) if gn.size > 1 else None}
    for name, fn in (("cma_es", cma_es), ("nm_restarts", nelder_mead_restarts)):
        if args.skip_nm and name == "nm_restarts":
            continue
        r = fn(pb, budget=args.bb_budget, seed=seed)
        runs[name] = {"theta": r.theta.tolist(), "best_loss": r.loss, "history": r.history,
                      "n_evals": r.n_evals,
                      "compile_s": r.compile_s, "wall_s": r.wall_s - r.compile_s,
                      "stop": [x["stop"] for x in r.runs],
                      "rejected": len(r.events), "restarts": max(0, len(r.runs) - 1)}
    best = min(r["best_loss"] for r in runs.values())
    target = best * (1.0 + args.within) if best > 0 else best + 1e-12
    out: dict[str, Any] = {"seed": seed, "n_params": pb.space.size,
                           "n_train": int(pb.train.target.shape[0]), "duration_s": args.duration,
                           "setup_s": setup_s, "best_loss": best, "target": target}
    out["slope_check"] = slope_check(pb, {"reference": np.asarray(g.theta0), "optimum": g_default_theta})
    for name, r in runs.items():
        hist = r.pop("history")
        r["to_target"] = reach(hist, target)
        r["gap_pct"] = 100.0 * (r["best_loss"] / best - 1.0) if best > 0 else 0.0
        r["s_per_eval"] = r["wall_s"] / max(1, r["n_evals"] - (1 if name.endswith("gradient") else 0))
        out[name] = r
    return out


#: Steps along −∇L/‖∇L‖ [θ units] at which the loss's own slope is compared with the gradient.
SLOPE_STEPS = (1e-3, 1e-2)


def slope_check(pb: Any, points: dict[str, Any]) -> dict[str, Any]:
    """At each named θ: the loss's slope along d = −∇L/‖∇L‖ by central differences,
    (L(θ + h d) − L(θ − h d))/2h at h in :data:`SLOPE_STEPS`, over the directional derivative
    ∇L·d = −‖∇L‖ of the default tuner's gradient (1 where they agree; a central difference is
    exact to O(h²), so curvature does not enter).  Also the number of training scenarios whose
    share of the gradient was clipped there (TuneConfig's ``scenario_clip``)."""
    from redpar.tuning import TuneConfig, make_objective

    f, fg = make_objective(pb, scenario_clip=TuneConfig().scenario_clip)
    out: dict[str, Any] = {}
    for name, th in points.items():
        th = np.asarray(th, dtype=np.float64)
        _, grad, info = fg(th)
        gn = float(np.linalg.norm(grad))
        d = -grad / gn
        ratios = {f"{h:g}": ((f(th + h * d)[0] - f(th - h * d)[0]) / (2 * h)) / (-gn) for h in SLOPE_STEPS}
        out[name] = {"grad_norm": gn, "slope_over_gradient": ratios, "clipped": info.get("clipped", 0)}
    return out


def summarise(per_seed: list[dict[str, Any]]) -> dict[str, Any]:
    """Median over seeds of each method's evaluations and time to the target (a seed where a method never
    reached it counts as +inf), how many seeds it reached, and the gradient tuner's time over the best
    baseline's (both medians)."""
    out: dict[str, Any] = {}
    for m in (m for m in METHODS if m in per_seed[0]):
        ev = [s[m]["to_target"]["evals"] for s in per_seed]
        ts = [s[m]["to_target"]["t_s"] for s in per_seed]
        out[m] = {
            "reached": sum(e is not None for e in ev),
            "median_evals": float(np.median([math.inf if e is None else e for e in ev])),
            "median_t_s": float(np.median([math.inf if t is None else t for t in ts])),
            "median_gap_pct": float(np.median([s[m]["gap_pct"] for s in per_seed])),
            "median_compile_s": float(np.median([s[m]["compile_s"] for s in per_seed])),
        }
    base = min(out[m]["median_t_s"] for m in ("cma_es", "nm_restarts") if m in out)
    grad = out["gradient"]["median_t_s"]
    out["gradient_reached_every_seed"] = out["gradient"]["reached"] == len(per_seed)
    ratios = [r for sd in per_seed for pt in sd["slope_check"].values()
              for r in pt["slope_over_gradient"].values()]
    out["slope_over_gradient_range"] = [float(min(ratios)), float(max(ratios))]
    out["slope_within_20pct"] = bool(all(abs(r - 1.0) <= 0.2 for r in ratios))
    gr = [sd["gradient"]["grad_norm_max_over_median"] for sd in per_seed]
    out["gradient_norm_max_over_median_worst"] = float(max(gr))
    after = [sd["gradient"].get("grad_norm_max_after_first_over_median") for sd in per_seed]
    out["gradient_norm_max_after_first_over_median_worst"] = (
        float(max(after)) if all(a is not None for a in after) else None)
    out["gradient_rejected_total"] = int(sum(sd["gradient"]["rejected"] for sd in per_seed))
    out["gradient_time_over_best_baseline"] = grad / base if math.isfinite(base) and base > 0 else None
    return out


def _fmt(v: Any, spec: str) -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def table(per_seed: list[dict[str, Any]], summary: dict[str, Any], within: float) -> str:
    """The printed table: one row per seed and method, then the medians."""
    pct = f"{100 * within:g} %"
    lines = [f"{'seed':>4} {'method':<12} {'best loss':>11} {'gap %':>7} {'evals to ' + pct:>13} "
             f"{'s to ' + pct:>9} {'evals':>6} {'wall s':>8} {'s/eval':>7} {'compile s':>9}"]
    for s in per_seed:
        for m in (m for m in METHODS if m in s):
            r = s[m]
            lines.append(f"{s['seed']:>4} {m:<12} {r['best_loss']:>11.6g} {r['gap_pct']:>7.2f} "
                         f"{_fmt(r['to_target']['evals'], 'd'):>13} {_fmt(r['to_target']['t_s'], '.1f'):>9} "
                         f"{r['n_evals']:>6} {r['wall_s']:>8.1f} {r['s_per_eval']:>7.3f} "
                         f"{r['compile_s']:>9.1f}")
    lines.append("median over seeds (a seed not reached counts as inf):")
    for m in (m for m in METHODS if m in summary):
        r = summary[m]
        lines.append(f"     {m:<12} reached {r['reached']}/{len(per_seed)}, "
                     f"evals {_fmt(r['median_evals'], '.0f')}, time {_fmt(r['median_t_s'], '.1f')} s, "
                     f"gap {r['median_gap_pct']:.2f} %")
    ratio = summary["gradient_time_over_best_baseline"]
    lines.append(f"gradient time / best baseline time (medians): {_fmt(ratio, '.2f')}; "
                 f"gradient within {pct} on every seed: {summary['gradient_reached_every_seed']}")
    lo, hi = summary["slope_over_gradient_range"]
    lines.append(f"loss slope / gradient along -grad at steps {', '.join(f'{h:g}' for h in SLOPE_STEPS)} "
                 f"(reference and the tuner's optimum, every seed): {lo:.3f} to {hi:.3f} "
                 f"(within 20 %: {summary['slope_within_20pct']})")
    lines.append(f"default tuner: largest gradient norm / median over a run, worst seed: "
                 f"{summary['gradient_norm_max_over_median_worst']:.3g} (leaving out the first, at the "
                 f"start: {_fmt(summary['gradient_norm_max_after_first_over_median_worst'], '.3g')}); "
                 f"rejected steps: {summary['gradient_rejected_total']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_baselines",
                                description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0,1,2,3,4", help="comma-separated scenario seeds")
    p.add_argument("--n-train", type=int, default=64, help="training scenarios")
    p.add_argument("--duration", type=float, default=1.0, help="training horizon [s]")
    p.add_argument("--space", default="full", choices=("full", "axes", "shared", "scheduled"),
                   help="parameter space")
    p.add_argument("--grad-budget", type=int, default=None,
                   help="value-and-gradient evaluations of the gradient tuners (default: TuneConfig's)")
    p.add_argument("--bb-budget", type=int, default=600, help="value evaluations of each black-box search")
    p.add_argument("--within", type=float, default=0.01,
                   help="relative distance to the best loss (0.01 = 1 %%)")
    p.add_argument("--skip-nm", action="store_true",
                   help="leave out Nelder–Mead (e.g. in the scheduled space)")
    p.add_argument("--quick", action="store_true",
                   help="a smoke run: seeds 0,1, 4 scenarios × 0.1 s, budgets 8 and 40")
    p.add_argument("--out", default="out/bench_baselines.json")
    args = p.parse_args(argv)
    if args.quick:
        args.seeds, args.n_train, args.duration, args.grad_budget, args.bb_budget = "0,1", 4, 0.1, 8, 40
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    rc = _cores.rerun_if_needed("benchmarks.bench_baselines", argv)
    if rc is not None:
        return rc
    t0 = time.perf_counter()
    per_seed = []
    for seed in seeds:
        per_seed.append(run_seed(seed, args))
        print(f"  seed {seed} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    summary = summarise(per_seed)
    print(table(per_seed, summary, args.within))
    command = "python -m benchmarks.bench_baselines " + " ".join(sys.argv[1:] if argv is None else argv)
    settings = {k: v for k, v in vars(args).items() if k != "out"}
    record = {**_record.stamp("baselines"), "command": command, "settings": settings,
              "seeds": per_seed, "summary": summary, "total_s": time.perf_counter() - t0}
    print(f"written {_record.write(Path(args.out), record)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
