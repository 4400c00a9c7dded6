"""Throughput of the full model over 10⁶ workspace points: JAX (jit + vmap, float64) vs NumPy.

The JAX side is :func:`redpar.model_jax.model_terms_batch` (vmap of the single-pose closed forms).

``python -m benchmarks model [-- --points N --repeats R]``.  The full model is IK (θ, α), J, W,
Ẇ, M̂, Ĉ, N̂ and the singularity margins at each (q, q̇).  Both implementations are run side by side
in one process on the same points; the medians of R repeats are reported, with the ratio.
Targets (issue 2): ≥ 5e6 points/s and ≥ 4× NumPy on a 2-core machine.

XLA settings: the JAX side runs with XLA's defaults (what ``import redpar`` gives), and again,
side by side in a fresh process, with the XLA:CPU options the ``redpar`` command sets for the
closed loop (:func:`redpar.configure_xla`: multi-output fusion), which cost this sweep of 10⁶
points about 20 %: without them XLA recomputes cheap intermediates inside each output kernel
instead of writing them to memory (``--no-compare-xla`` skips the second measurement).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import redpar  # noqa: F401  (float64)
from benchmarks.numpy_model import full_model_numpy
from redpar import RobotParams
from redpar import model_jax as mj


def workspace_points(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n reachable poses with margin (rejection sampling in the base triangle) and velocities."""
    p = RobotParams.paper()
    rng = np.random.default_rng(seed)
    out = np.empty((0, 2))
    while len(out) < n:
        cand = rng.uniform([0.0, 0.0], [0.41, 0.36], size=(2 * n, 2))
        d = np.linalg.norm(cand[:, None, :] - np.asarray(p.base_positions)[None], axis=-1)
        out = np.concatenate([out, cand[np.all((d > 0.02) & (d < 0.39), axis=1)]])
    return out[:n], rng.uniform(-0.5, 0.5, size=(n, 2))


def _median_time(fn, repeats: int, cpu: list[float] | None = None) -> float:
    """Median wall time of ``repeats`` calls; their median CPU time (all threads) into ``cpu``."""
    ts, cs = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    if cpu is not None:
        cpu.append(statistics.median(cs))
    return statistics.median(ts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks model")
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--jax-only", action="store_true", help="time the JAX side only (no NumPy)")
    ap.add_argument("--no-compare-xla", action="store_true",
                    help="skip the second JAX measurement without redpar's XLA defaults")
    args, _ = ap.parse_known_args(argv or [])
    if not args.jax_only and not args.no_compare_xla and not redpar._xla.multi_output_fusion():
        # first, while this process has not started JAX's threads (they would compete)
        cmd = [sys.executable, "-c", "import redpar, sys; redpar.configure_xla(); "
               "from benchmarks.bench_model import main; sys.exit(main(sys.argv[1:]))",
               "--points", str(args.points), "--repeats", str(args.repeats), "--jax-only"]
        subprocess.run(cmd, check=False)
    p = RobotParams.paper()
    q, qd = workspace_points(args.points)
    qj, qdj = jnp.asarray(q), jnp.asarray(qd)
    fn = jax.jit(mj.model_terms_batch)
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(p, qj, qdj))
    compile_s = time.perf_counter() - t0
    cpu_jax: list[float] = []
    t_jax = _median_time(lambda: jax.block_until_ready(fn(p, qj, qdj)), args.repeats, cpu_jax)
    n = args.points
    xla = "closed-loop XLA options" if redpar._xla.multi_output_fusion() else "XLA defaults"
    if args.jax_only:
        print(f"jax   (jit+vmap, {xla}): {n / t_jax:14,.0f} points/s   median {t_jax * 1e3:8.1f} ms")
        return 0
    ref = full_model_numpy(p, q, qd)
    t_np = _median_time(lambda: full_model_numpy(p, q, qd), max(1, args.repeats // 2))
    got = {"theta": out.theta, "alpha": out.alpha, "W": out.jacobian_all, "Wdot": out.jacobian_all_dot,
           "M": out.mass, "C": out.coriolis, "sin_alpha": out.sin_alpha, "sigma_min_u": out.sigma_min_u,
           "sigma_min_j": out.sigma_min_j, "cond_j": out.cond_j}
    worst = max(float(np.max(np.abs(np.asarray(got[k]) - ref[k]) / (1 + np.abs(ref[k])))) for k in ref)
    print(f"points: {n:,}  devices: {jax.device_count()} x {jax.devices()[0].platform}  float64")
    print(f"jax   (jit+vmap, {xla}): {n / t_jax:14,.0f} points/s   median {t_jax * 1e3:8.1f} ms  "
          f"(compile+first {compile_s:.2f} s)")
    print(f"      CPU time (all threads): median {cpu_jax[0] * 1e3:8.1f} ms  "
          f"(wall/CPU {t_jax / cpu_jax[0]:.2f}: < 1 when both cores were free), "
          f"load {os.getloadavg()[0]:.2f}")
    print(f"numpy (vectorised): {n / t_np:12,.0f} points/s   median {t_np * 1e3:8.1f} ms")
    print(f"ratio jax/numpy: {t_np / t_jax:.1f}x   max relative difference: {worst:.2e}")
    ok = worst < 1e-9
    if not ok:
        print("ERROR: JAX and NumPy disagree")

    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main(__import__("sys").argv[1:]))
