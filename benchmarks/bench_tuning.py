"""Tuning benchmark: gradient tuning (Adam, and L-BFGS with exact gradients, both through the
rematerialised closed loop) against Nelder–Mead on the same objective, at 3 parameters (shared
Λ, K, β) and at the full set (7: per-axis Λ, K, β and the velocity-filter bandwidth), for
several scenario seeds; and the time of one value-and-gradient over 64 scenarios × 3 s.

    python -m benchmarks tuning                       # default run (a few minutes on 2 cores)
    python -m benchmarks.bench_tuning --quick         # shrunk: seconds of simulation, for a smoke run
    python -m benchmarks.bench_tuning --spaces "" --profile   # the value-and-gradient alone, profiled
    python -m benchmarks.bench_tuning --help

Like ``bench_sim``, it exposes one XLA host device per core (``benchmarks/_cores.py``) and the
tuning problem shards its scenario batch over them.

For each method it reports the best training loss, and the wall time (compilation excluded,
reported apart) and number of objective evaluations ("simulations" of the training batch: one
value, or one value-and-gradient) until its best-so-far loss came within 1 % of the best loss
any method found, and the largest gradient norm a gradient method saw; and whether the
gradient predicts the loss, at the reference gains and at L-BFGS's best point (the slope of the
loss along −∇L at steps h = 1e-4, 1e-3, 1e-2, against −‖∇L‖).  Where Nelder–Mead never
came within 1 %, the speed-up is reported as a lower bound (its whole run over the gradient
method's time).  The comparison runs 64 scenarios × 1 s, the tuner's training horizon: with
fewer scenarios the loss is rougher (encoder quantisation makes it piecewise constant in the
gains), and its value-only evaluations cheaper against a gradient.
Results go to stdout and ``--out`` (JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import _cores

_cores.setup()  # one XLA host device per core: the tuning batch is sharded over them

#: Targets of one value-and-gradient over 64 scenarios × 3 s: its time after compilation, and the first
#: call's (compilation included).
TARGET_VG_S = 0.2
TARGET_COMPILE_S = 5.0


def _train_config(duration: float) -> Any:
    """The tuner's training configuration (2 substeps, smooth friction) for ``duration`` s, with the
    closed loop's compile choices for the XLA flags in effect, passed explicitly."""
    from redpar import sim

    return sim.SimConfig(duration=duration, substeps=2, friction="smooth", compile=_cores.compile_options())


def _reach(history: list[dict], target: float, loss_key: str) -> dict[str, Any]:
    best = np.inf
    for i, h in enumerate(history):
        if loss_key == "best":
            best = h["best"]
        elif h.get("accepted", True):
            best = min(best, h["loss"])
        if best <= target:
            return {"n_sims": i + 1, "t_s": float(h["t_s"])}
    return {"n_sims": None, "t_s": None}


def _compare(space: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    from redpar.tuning import ScenarioSpec, TuneConfig, make_problem, tune
    from redpar.tuning.baselines import nelder_mead

    cfg = _train_config(args.duration)
    pb = make_problem(ScenarioSpec(n_train=args.n_train, n_heldout=1, seed=seed), space=space,
                      train_config=cfg)
    runs: dict[str, Any] = {}
    for method in ("adam", "lbfgs"):
        runs[method] = tune(pb, TuneConfig(budget=args.grad_budget, learning_rate=args.lr, progress=False,
                                           patience=args.grad_budget, method=method))
    nm_budget = args.nm_budget if space == "full" else max(10, args.nm_budget // 2)
    nm = nelder_mead(pb, budget=nm_budget)
    best = min([nm.loss] + [g.run.loss for g in runs.values()])
    target = best * 1.01 if best > 0 else best + 1e-12
    out: dict[str, Any] = {"space": space, "seed": seed, "n_params": pb.space.size,
                           "n_train": int(pb.train.target.shape[0]), "duration_s": args.duration,
                           "best_loss": best}
    # the first gradient evaluation was the compile call: its time is in compile_s, not in t_s
    for method, g in runs.items():
        norms = [h["grad_norm"] for h in g.run.history if np.isfinite(h["grad_norm"])]
        out[method] = {"best_loss": g.run.loss, "n_evals": g.run.n_evals, "compile_s": g.compile_s,
                       "wall_s": g.run.wall_s, "to_1pct": _reach(g.run.history, target, "loss"),
                       "s_per_eval": g.run.wall_s / max(1, g.run.n_evals - 1),
                       "stop_reason": g.run.stop_reason, "rejected": len(g.run.events),
                       "max_grad_norm": max(norms, default=float("nan"))}
    out["nelder_mead"] = {"best_loss": nm.loss, "n_evals": nm.n_evals, "compile_s": nm.compile_s,
                          "wall_s": nm.wall_s - nm.compile_s, "to_1pct": _reach(nm.history, target, "best"),
                          "s_per_eval": (nm.wall_s - nm.compile_s) / max(1, nm.n_evals)}
    out["gradient_check"] = {
        "reference": _slope_check(pb, runs["lbfgs"].theta0),
        "lbfgs_best": _slope_check(pb, runs["lbfgs"].theta),
    }
    nm_t = out["nelder_mead"]["to_1pct"]["t_s"]
    for method in runs:
        g_t = out[method]["to_1pct"]["t_s"]
        if g_t is None or g_t <= 0:
            continue
        if nm_t is not None:
            out[f"speedup_{method}_over_nm"] = nm_t / g_t
        else:  # Nelder–Mead never came within 1 %: a lower bound, its whole run over the gradient's time
            out[f"speedup_{method}_over_nm_at_least"] = out["nelder_mead"]["wall_s"] / g_t
    return out


def _slope_check(pb: Any, theta: np.ndarray, steps: tuple[float, ...] = (1e-4, 1e-3, 1e-2)) -> dict[str, Any]:
    """Does the gradient predict the loss?  The slope along d = −∇L/‖∇L‖ is −‖∇L‖ by the gradient;
    the loss's own slopes (L(θ + h d) − L(θ))/h at a few steps h say what the loss does there."""
    from redpar.tuning import make_objective

    value, vg = make_objective(pb)
    v0, g, _ = vg(theta)
    norm = float(np.linalg.norm(g))
    d = -g / norm if norm > 0 else np.zeros_like(g)
    return {"loss": v0, "gradient_slope": -norm,
            "loss_slopes": {f"{h:g}": (value(theta + h * d)[0] - v0) / h for h in steps}}


def _first_and_repeats(fn, th, repeats: int) -> tuple[float, list[float]]:
    """Wall time of the first call (compile + run) and of ``repeats`` calls at nearby points."""
    t = time.perf_counter()
    fn(th)
    first = time.perf_counter() - t
    runs = []
    for i in range(repeats):
        t = time.perf_counter()
        fn(th + 1e-3 * (i + 1))
        runs.append(time.perf_counter() - t)
    return first, runs


def _value_and_grad_timing(args: argparse.Namespace) -> dict[str, Any]:
    from redpar.tuning import ScenarioSpec, make_objective, make_problem, pack

    cfg = _train_config(args.vg_duration)
    pb = make_problem(ScenarioSpec(n_train=args.vg_scenarios, n_heldout=1, seed=args.seed), space="full",
                      train_config=cfg)
    value, vg = make_objective(pb)
    th = np.asarray(pack(pb.space, pb.reference, pb.reference_cutoff_hz))
    compile_s, runs = _first_and_repeats(vg, th, args.vg_repeats)
    v_compile, vruns = _first_and_repeats(value, th, args.vg_repeats)
    return {"n_scenarios": int(pb.train.target.shape[0]), "duration_s": args.vg_duration, "substeps": 2,
            "mode": "reverse, jax.checkpoint on the tick", "compile_s": compile_s,
            "value_and_grad_s": float(np.median(runs)), "value_compile_s": v_compile,
            "value_s": float(np.median(vruns)), "grad_over_value": float(np.median(runs) / np.median(vruns)),
            "target_s": TARGET_VG_S, "target_compile_s": TARGET_COMPILE_S,
            "targets_met": {"value_and_grad": float(np.median(runs)) <= TARGET_VG_S,
                            "compile": compile_s <= TARGET_COMPILE_S}}


def _compile_profile(args: argparse.Namespace) -> dict[str, Any]:
    """Where the first call's time goes, for the value-and-gradient of :func:`_value_and_grad_timing`:
    tracing, lowering and XLA's compilation apart (wall and CPU seconds, ahead of time), and the kernels
    the compiled program launches (per tick in each loop body: the forward scan, the backward scan)."""
    import jax.numpy as jnp

    from benchmarks import _hlo
    from redpar import sim
    from redpar.tuning import ScenarioSpec, embedding, make_problem, pack
    from redpar.tuning import tuner as tune_mod

    cfg = _train_config(args.vg_duration)
    pb = make_problem(ScenarioSpec(n_train=args.vg_scenarios, n_heldout=1, seed=args.seed), space="full",
                      train_config=cfg)
    flat = sim._horizontal(pb.model, pb.scenarios.train.robot)
    fg = tune_mod._objective_fns.__wrapped__(pb.weights, cfg, pb.aggregate, True, flat)[1]
    a, b = embedding(pb.space)
    th = jnp.asarray(a @ np.asarray(pack(pb.space, pb.reference, pb.reference_cutoff_hz)) + b)
    xs = (*tune_mod._objective_args(pb), jnp.asarray(0.0))
    out: dict[str, Any] = {}
    clock = (time.perf_counter(), time.process_time())
    stage: Any = fg
    for name, step in (("trace", lambda f: f.trace(th, *xs)), ("lower", lambda t: t.lower()),
                       ("compile", lambda low: low.compile())):
        stage = step(stage)
        now = (time.perf_counter(), time.process_time())
        out[f"{name}_s"], out[f"{name}_cpu_s"] = now[0] - clock[0], now[1] - clock[1]
        clock = now
    out["xla_program"] = _hlo.stats(stage)
    return out


def _modes(args: argparse.Namespace) -> dict[str, Any]:
    """Value-and-gradient time by differentiation mode, at a small size (compiles three times)."""
    import jax
    import jax.numpy as jnp

    from redpar import sim
    from redpar.tuning import ScenarioSpec, embedding, make_problem, pack
    from redpar.tuning import tuner as tune_mod
    cfg = _train_config(args.duration)
    pb = make_problem(ScenarioSpec(n_train=args.n_train, n_heldout=1, seed=args.seed), space="full",
                      train_config=cfg)
    a, b = embedding(pb.space)
    th = jnp.asarray(a @ np.asarray(pack(pb.space, pb.reference, 100.0)) + b)
    xs = tune_mod._objective_args(pb)
    out: dict[str, Any] = {"n_scenarios": int(pb.train.target.shape[0]), "duration_s": args.duration}
    flat = sim._horizontal(pb.model, pb.train.robot)
    f_plain = tune_mod._objective_fns.__wrapped__(pb.weights, cfg, pb.aggregate, False, flat)[0]
    f_remat = tune_mod._objective_fns.__wrapped__(pb.weights, cfg, pb.aggregate, True, flat)[0]
    fns = {
        "reverse_remat": jax.jit(jax.value_and_grad(lambda t: f_remat(t, *xs)[0])),
        "reverse_plain": jax.jit(jax.value_and_grad(lambda t: f_plain(t, *xs)[0])),
        "forward_jacfwd": jax.jit(
            lambda t: (f_plain(t, *xs)[0], jax.jacfwd(lambda u: f_plain(u, *xs)[0])(t))
        ),
    }
    for name, fn in fns.items():
        t0 = time.perf_counter()
        jax.block_until_ready(fn(th))
        c = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(fn(th + 1e-3))
        out[name] = {"compile_s": c, "run_s": time.perf_counter() - t0}
        print(f"  mode {name:<15} run {out[name]['run_s']:.3f} s, compile {c:.1f} s", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_tuning", description=__doc__.splitlines()[0])
    p.add_argument("--spaces", default="shared,full", help="comma-separated parameter spaces to compare")
    p.add_argument("--n-train", type=int, default=64, help="training scenarios in the comparison")
    p.add_argument("--duration", type=float, default=1.0, help="training horizon in the comparison [s]")
    p.add_argument("--seeds", default="0,1", help="comma-separated scenario seeds of the comparison")
    p.add_argument("--grad-budget", type=int, default=60,
                   help="value-and-gradient evaluations (Adam, L-BFGS)")
    p.add_argument("--lr", type=float, default=0.08, help="Adam's learning rate (log-gain units)")
    p.add_argument("--nm-budget", type=int, default=600,
                   help="Nelder–Mead evaluations at the full set (half at 3 parameters)")
    p.add_argument("--vg-scenarios", type=int, default=64)
    p.add_argument("--vg-duration", type=float, default=3.0)
    p.add_argument("--vg-repeats", type=int, default=7, help="timed value-and-gradient calls (median)")
    p.add_argument("--skip-vg", action="store_true", help="skip the 64 × 3 s value-and-gradient timing")
    p.add_argument("--modes", action="store_true",
                   help="also time reverse+remat, plain reverse and forward mode (3 more compilations)")
    p.add_argument("--profile", action="store_true",
                   help="also split the value-and-gradient's first call into tracing, lowering and "
                        "compilation, with its kernel counts (one more compilation; with --skip-vg the "
                        "tracing is not shortened by the timing's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="shrink everything (a smoke run)")
    p.add_argument("--out", default="out/bench_tuning.json")
    args = p.parse_args([] if argv is None else argv)
    if args.quick:
        args.n_train, args.duration, args.grad_budget, args.nm_budget, args.seeds = 2, 0.1, 4, 20, "0"
        args.vg_scenarios, args.vg_duration = 4, 0.2
    import redpar  # noqa: F401  (x64)

    rc = _cores.rerun_if_needed("benchmarks.bench_tuning", argv)
    if rc is not None:
        return rc

    t0 = time.perf_counter()
    result: dict[str, Any] = {"load_average_start": list(os.getloadavg()), "cpu_count": os.cpu_count()}
    if not args.skip_vg:
        vgt = _value_and_grad_timing(args)
        result["value_and_grad"] = vgt
        print(f"value-and-grad, {vgt['n_scenarios']} scenarios × {vgt['duration_s']} s: "
              f"{vgt['value_and_grad_s']:.3f} s (compile {vgt['compile_s']:.1f} s); value only "
              f"{vgt['value_s']:.3f} s (compile {vgt['value_compile_s']:.1f} s); "
              f"ratio {vgt['grad_over_value']:.1f}", flush=True)
    if args.profile:
        prof = _compile_profile(args)
        result["compile_profile"] = prof
        loops = prof["xla_program"]["loop_body_kernels"]
        print(f"first call: trace {prof['trace_s']:.1f} s ({prof['trace_cpu_s']:.1f} CPU), lower "
              f"{prof['lower_s']:.1f} s ({prof['lower_cpu_s']:.1f}), compile {prof['compile_s']:.1f} s "
              f"({prof['compile_cpu_s']:.1f} CPU); kernels per loop iteration {loops}", flush=True)
    if args.modes:
        print(f"differentiation modes, {args.n_train} scenarios × {args.duration} s:", flush=True)
        result["modes"] = _modes(args)
    result["comparison"] = []
    for space in [s for s in args.spaces.split(",") if s]:
        for seed in [int(v) for v in args.seeds.split(",") if v]:
            r = _compare(space, seed, args)
            result["comparison"].append(r)
            print(f"[{space}: {r['n_params']} params, seed {seed}, {r['n_train']} scenarios × "
                  f"{r['duration_s']} s] best loss {r['best_loss']:.5g}", flush=True)
            for name in ("adam", "lbfgs", "nelder_mead"):
                m = r[name]
                reach = m["to_1pct"]
                when = (f"{reach['n_sims']} sims, {reach['t_s']:.1f} s" if reach["n_sims"] is not None
                        else "never within 1 %")
                extra = (f"  max |grad| {m['max_grad_norm']:.3g}  stop {m['stop_reason']}"
                         if "max_grad_norm" in m else "")
                print(f"  {name:<12} best {m['best_loss']:.5g}  evals {m['n_evals']:>4}  "
                      f"{m['s_per_eval']:.3f} s/eval  compile {m['compile_s']:.1f} s  to 1 %: {when}{extra}",
                      flush=True)
            for where, c in r["gradient_check"].items():
                slopes = ", ".join(f"{v:.3g} (h = {h})" for h, v in c["loss_slopes"].items())
                print(f"  slope along -grad at {where} (loss {c['loss']:.4g}): "
                      f"gradient {c['gradient_slope']:.3g}; loss {slopes}", flush=True)
            for method in ("adam", "lbfgs"):
                if f"speedup_{method}_over_nm" in r:
                    print(f"  wall-time speed-up of {method} over Nelder–Mead to 1 %: "
                          f"{r[f'speedup_{method}_over_nm']:.2f}×", flush=True)
                elif f"speedup_{method}_over_nm_at_least" in r:
                    print(f"  wall-time speed-up of {method} over Nelder–Mead to 1 %: at least "
                          f"{r[f'speedup_{method}_over_nm_at_least']:.2f}× (Nelder–Mead never got there)",
                          flush=True)
    result["load_average_end"] = list(os.getloadavg())
    result["total_s"] = time.perf_counter() - t0
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(f"total {result['total_s']:.1f} s; load average {result['load_average_start']} -> "
          f"{result['load_average_end']}; written {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
