"""Throughput of the batched closed-loop simulation (redpar.sim): control steps per second.

``python -m benchmarks sim [-- --scenarios 256 --duration 3 --friction smooth --repeats 3]`` or
``python -m benchmarks.bench_sim``.  One compiled :func:`redpar.sim.make_batch_simulator` runs
``scenarios`` SMC scenarios (start poses on a 5 cm ring around (0.3, 0.1), default plant) for
``duration`` s at 1 kHz with the plant's 4 RK4 substeps per tick, encoder quantisation, the
velocity estimator, saturation and one sample of delay (the default :class:`~redpar.sim.SimConfig`).
Printed: the compile time (first call minus a run), the best wall time of ``repeats`` runs, the
aggregated control steps per second (scenarios × ticks / wall time), the same per CPU-second
(robust on a shared machine), and the model evaluations per second this implies.  Target
(issue 4): ≥ 2e6 control steps/s on 2 cores after compilation.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any

import jax
import numpy as np

import redpar  # noqa: F401  (float64)
from redpar import control, sim
from redpar.params import RobotParams, SMCGains

#: Model evaluations (redpar.model_jax.task_dynamics) per control tick: 4 substeps × 4 RK4
#: stages in the plant, 1 in the SMC law (measurement FK/IK and the divergence test are extra).
MODEL_EVALS_PER_TICK = 17
TARGET_STEPS_PER_S = 2e6


def scenarios(n: int) -> sim.Scenario:
    """n start poses on a 5 cm ring around the SMC target, default plant."""
    phi = 2 * np.pi * np.arange(n) / n
    tgt = np.array([0.3, 0.1])
    return sim.stack_scenarios([sim.Scenario.make(tgt, tgt + 0.05 * np.array([np.cos(a), np.sin(a)]))
                                for a in phi])


def run(n_scenarios: int = 256, duration: float = 3.0, friction: str = "smooth",
        repeats: int = 3) -> dict[str, Any]:
    """Measure; returns the numbers printed by :func:`main`."""
    cfg = sim.SimConfig(duration=duration, friction=friction)
    robot = RobotParams.paper()
    gains = SMCGains.paper()
    sc = scenarios(n_scenarios)
    runner = sim.make_batch_simulator(control.smc_controller, cfg)
    t0 = time.perf_counter()
    jax.block_until_ready(runner(robot, gains, sc))
    first = time.perf_counter() - t0
    walls, cpus = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        traj = runner(robot, gains, sc)
        jax.block_until_ready(traj)
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    best = min(walls)
    steps = n_scenarios * cfg.steps
    return {
        "scenarios": n_scenarios, "ticks": cfg.steps, "substeps": cfg.substeps, "friction": friction,
        "compile_s": first - best, "run_s": best, "cpu_s": min(cpus),
        "steps_per_s": steps / best, "steps_per_cpu_s": steps / min(cpus),
        "model_evals_per_s": steps * MODEL_EVALS_PER_TICK / best,
        "diverged": int(np.asarray(traj.diverged).sum()),
        "cpus": os.cpu_count(), "load_avg_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }


def main(argv: list[str] | None = None) -> int:
    """Command-line entry (``benchmarks/__main__.py`` protocol): prints, returns 0."""
    ap = argparse.ArgumentParser(prog="bench_sim", description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=256)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--friction", choices=sim.FRICTION_MODES, default="smooth")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args([] if argv is None else argv)
    r = run(args.scenarios, args.duration, args.friction, args.repeats)
    print(f"closed loop: {r['scenarios']} scenarios x {r['ticks']} ticks (1 kHz, {r['substeps']} RK4 "
          f"substeps, friction={r['friction']}, SMC), {r['cpus']} CPUs, load {r['load_avg_1min']}")
    print(f"  compile        {r['compile_s']:8.2f} s")
    print(f"  run (best of {args.repeats}) {r['run_s']:8.3f} s wall, {r['cpu_s']:.3f} s CPU")
    print(f"  control steps  {r['steps_per_s']:12.4g} /s aggregated  "
          f"({r['steps_per_cpu_s']:.4g} per CPU-second)")
    print(f"  model evals    {r['model_evals_per_s']:12.4g} /s  ({MODEL_EVALS_PER_TICK} per tick)")
    ok = r["steps_per_s"] >= TARGET_STEPS_PER_S
    print(f"  target {TARGET_STEPS_PER_S:.0e} steps/s: {'met' if ok else 'NOT met'}; "
          f"diverged: {r['diverged']}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
