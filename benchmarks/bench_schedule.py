"""Scheduled against constant gains on held-out scenarios spread over the region.

For each scenario seed it draws one batch (``--n-train`` training scenarios of ``--duration`` s,
``--n-heldout`` held-out ones; targets over the whole target disc), tunes the constant gains
(``--space constant``: Λ, K, β per axis and f_c) and the scheduled ones (``--space scheduled``:
a 4 × 4 B-spline field of each and f_c) with the default gradient tuner on the same training
batch, and evaluates both on the same held-out batch with the exact loop (stick–slip friction,
the rounding encoder with its random phase, one sample of delay, 3 s).  It reports per seed and
as medians: the held-out mean steady-state error of each and their ratio (constant / scheduled),
the torque variation at rest (median and largest over the scenarios: chattering), the largest
torque over the limit and the tuning wall time.

    python -m benchmarks schedule                       # 5 seeds, 64 × 1 s training, 64 held out
    python -m benchmarks.bench_schedule --quick         # a smoke run: 1 seed, 4 × 0.2 s, 4 held out

Like ``bench_baselines`` it exposes one XLA host device per core (``benchmarks/_cores.py``).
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

#: The summary fields compared, from :func:`redpar.tuning.evaluate`'s summary.
FIELDS = ("loss", "steady_state_error_m", "steady_state_error_median_m",
          "torque_variation_end_median_nm_per_s", "torque_variation_end_max_nm_per_s", "max_torque_ratio",
          "chattering_ok", "diverged")


def run_seed(seed: int, args: argparse.Namespace) -> dict[str, Any]:
    from redpar.tuning import LossWeights, ScenarioSpec, TuneConfig, evaluate, make_problem, tune
    from redpar.tuning import tuner as tune_mod

    cfg = dataclasses.replace(tune_mod.DEFAULT_TRAIN_CONFIG, duration=args.duration)
    spec = ScenarioSpec(n_train=args.n_train, n_heldout=args.n_heldout, seed=seed)
    weights = LossWeights() if args.spread is None else LossWeights(spread=args.spread)
    out: dict[str, Any] = {"seed": seed}
    for space in ("constant", "scheduled"):
        pb = make_problem(spec, space=space, train_config=cfg, weights=weights)
        budget = TuneConfig().budget if args.budget is None else args.budget
        r = tune(pb, TuneConfig(budget=budget, progress=False))
        ev = evaluate(pb, r.gains if r.schedule is None else r.schedule, r.cutoff_hz)
        out[space] = {"train_loss": r.run.loss, "n_evals": r.run.n_evals, "stop": r.run.stop_reason,
                      "rejected": len(r.run.events), "wall_s": r.wall_s, "cutoff_hz": r.cutoff_hz,
                      "n_params": pb.space.size, **{k: ev.summary[k] for k in FIELDS}}
    c, s = out["constant"], out["scheduled"]
    out["sse_ratio_constant_over_scheduled"] = c["steady_state_error_m"] / s["steady_state_error_m"]
    out["loss_ratio_constant_over_scheduled"] = c["loss"] / s["loss"]
    return out


def summarise(per_seed: list[dict[str, Any]]) -> dict[str, Any]:
    med = {k: float(np.median([s[k] for s in per_seed]))
           for k in ("sse_ratio_constant_over_scheduled", "loss_ratio_constant_over_scheduled")}
    out: dict[str, Any] = {"median": med}
    for space in ("constant", "scheduled"):
        out[space] = {k: float(np.median([s[space][k] for s in per_seed]))
                      for k in ("steady_state_error_m", "loss", "torque_variation_end_median_nm_per_s",
                                "torque_variation_end_max_nm_per_s", "max_torque_ratio", "wall_s")}
    tv = "torque_variation_end_median_nm_per_s"
    out["no_more_chattering"] = all(s["scheduled"][tv] <= s["constant"][tv] for s in per_seed)
    out["within_torque_limits"] = all(s["scheduled"]["max_torque_ratio"] <= 1.0 for s in per_seed)
    out["sse_target_1_5x_met"] = med["sse_ratio_constant_over_scheduled"] >= 1.5
    return out


def table(per_seed: list[dict[str, Any]], summary: dict[str, Any]) -> str:
    lines = [f"{'seed':>4} {'space':<10} {'held-out loss':>13} {'sse mean µm':>11} {'sse med µm':>10} "
             f"{'tv_end med':>10} {'tv_end max':>10} {'max τ/lim':>9} {'tune s':>7}"]
    for s in per_seed:
        for space in ("constant", "scheduled"):
            r = s[space]
            lines.append(f"{s['seed']:>4} {space:<10} {r['loss']:>13.5g} "
                         f"{r['steady_state_error_m'] * 1e6:>11.2f} "
                         f"{r['steady_state_error_median_m'] * 1e6:>10.2f} "
                         f"{r['torque_variation_end_median_nm_per_s']:>10.3g} "
                         f"{r['torque_variation_end_max_nm_per_s']:>10.3g} {r['max_torque_ratio']:>9.3f} "
                         f"{r['wall_s']:>7.1f}")
        lines.append(f"     steady-state error constant/scheduled "
                     f"×{s['sse_ratio_constant_over_scheduled']:.3f}, "
                     f"loss ×{s['loss_ratio_constant_over_scheduled']:.3f}")
    m = summary["median"]
    lines.append(f"median over seeds: steady-state error constant/scheduled "
                 f"×{m['sse_ratio_constant_over_scheduled']:.3f} "
                 f"(target ≥ 1.5: {summary['sse_target_1_5x_met']}), "
                 f"loss ×{m['loss_ratio_constant_over_scheduled']:.3f}; "
                 f"scheduled no more chattering on every seed: {summary['no_more_chattering']}; "
                 f"within torque limits: {summary['within_torque_limits']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_schedule",
                                description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0,1,2,3,4")
    p.add_argument("--n-train", type=int, default=64)
    p.add_argument("--n-heldout", type=int, default=64)
    p.add_argument("--duration", type=float, default=1.0, help="training horizon [s]")
    p.add_argument("--budget", type=int, default=None, help="tuner evaluations (default: TuneConfig's)")
    p.add_argument("--spread", type=float, default=None,
                   help="weight of the schedule's spread term (default: LossWeights')")
    p.add_argument("--quick", action="store_true", help="1 seed, 4 × 0.2 s training, 4 held out, budget 3")
    p.add_argument("--out", default="out/bench_schedule.json")
    args = p.parse_args(argv)
    if args.quick:
        args.seeds, args.n_train, args.n_heldout, args.duration, args.budget = "0", 4, 4, 0.2, 3
    rc = _cores.rerun_if_needed("benchmarks.bench_schedule", argv)
    if rc is not None:
        return rc
    t0 = time.perf_counter()
    per_seed = []
    for seed in (int(s) for s in args.seeds.split(",") if s.strip()):
        per_seed.append(run_seed(seed, args))
        print(f"  seed {seed} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    summary = summarise(per_seed)
    print(table(per_seed, summary))
    command = "python -m benchmarks.bench_schedule " + " ".join(sys.argv[1:] if argv is None else argv)
    record = {**_record.stamp("schedule"), "command": command,
              "settings": {k: v for k, v in vars(args).items() if k != "out"}, "seeds": per_seed,
              "summary": summary, "total_s": time.perf_counter() - t0}
    print(f"written {_record.write(Path(args.out), record)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
