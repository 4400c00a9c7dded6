"""Throughput of the whole model over a batch of workspace points: JAX (jit + vmap, float64) vs NumPy.

``python -m benchmarks model [-- --points N --repeats R --out FILE.json]``.  The model is the
inverse kinematics (θ, α), J, W, Ẇ, M̂, Ĉ and the singularity margins (|sin α_i|, σ_min(U), σ_min(J),
cond(J)) and the validity mask at each state (q, q̇):

- JAX: :func:`redpar.model_jax.model_terms_batch` (the single-pose closed forms, vmapped, jitted);
- NumPy: :func:`benchmarks.numpy_model.model_terms_numpy`, the same closed forms vectorised with the same
  care (structure of arrays, closed-form 2×2 eigenvalues, cache-sized chunks; the fair baseline), checked
  against the JAX result on every run (the benchmark fails if they differ by more than 1e-9 relative).
The record also holds what XLA made of the JAX side (``xla_program``: kernels, bytes moved and flops per
point, ``benchmarks/_hlo.py``): the profile behind the figures.

The two are timed in one process on the same points, interleaved (JAX, NumPy, JAX, NumPy, ...) so that the
load of a shared machine falls on both alike; the medians of R repeats and their ratio are reported, with the
CPU time (all threads) of each: XLA may run the batch on several threads, NumPy runs on one.  Targets:
≥ 1e7 points/s and ≥ 4× the NumPy baseline.

XLA settings: the JAX side runs with XLA's defaults (what ``import redpar`` gives).  ``--compare-xla`` also
measures, in a fresh process, with the XLA:CPU options the ``redpar`` command sets for the closed loop
(:func:`redpar.configure_xla`: multi-output fusion; XLA then writes shared intermediates to memory
instead of recomputing them inside each output kernel), recorded as ``jax_closed_loop_xla``.

Output: a table on stdout, and the JSON record (``date_utc``, sizes, per-repeat times, medians, ratio,
load average, the max relative difference) in ``--out`` (default ``out/bench_model.json``).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import _hlo
from benchmarks.numpy_model import FIELDS, model_terms_numpy
from redpar import RobotParams, _xla
from redpar import model_jax as mj  # (imports JAX in float64)

#: Targets: JAX points per second, and JAX over the fair NumPy baseline.
TARGET_POINTS_PER_S = 1e7
TARGET_RATIO = 4.0
#: Largest relative difference |jax − numpy| / (1 + |numpy|) accepted over every output.
AGREEMENT = 1e-9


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


def max_relative_difference(jax_terms: Any, numpy_terms: dict[str, np.ndarray]) -> float:
    """max over every output of |jax − numpy| / (1 + |numpy|); ``inf`` if the validity masks differ."""
    worst = 0.0
    for name in FIELDS:
        a, b = np.asarray(getattr(jax_terms, name)), numpy_terms[name]
        if name == "valid":
            if not np.array_equal(a, b):
                return float("inf")
            continue
        worst = max(worst, float(np.max(np.abs(a - b) / (1.0 + np.abs(b)))))
    return worst


def _timed(fn: Any) -> tuple[float, float]:
    """(wall, CPU of all threads) seconds of one call."""
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


def run(points: int = 1_000_000, repeats: int = 7, chunk: int = 4096,
        jax_only: bool = False) -> dict[str, Any]:
    """Measure; returns the JSON record (see the module docstring)."""
    p = RobotParams.paper()
    q, qd = workspace_points(points)
    qj, qdj = jnp.asarray(q), jnp.asarray(qd)
    fn = jax.jit(mj.model_terms_batch)
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(p, qj, qdj))
    first_s = time.perf_counter() - t0
    hlo = _hlo.stats(fn.lower(p, qj, qdj).compile())

    def run_jax() -> None:
        jax.block_until_ready(fn(p, qj, qdj))

    def run_numpy() -> None:
        model_terms_numpy(p, q, qd, chunk=chunk)

    rec: dict[str, Any] = {
        "benchmark": "model", "date_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "points": points, "repeats": repeats, "numpy_chunk": chunk,
        "xla": "closed-loop options" if _xla.multi_output_fusion() else "defaults",
        "devices": f"{jax.device_count()} x {jax.devices()[0].platform}", "cpu_count": os.cpu_count(),
        "python": platform.python_version(), "jax_version": jax.__version__, "numpy_version": np.__version__,
        "load_average_start": list(os.getloadavg()), "jax_compile_and_first_s": first_s,
        "xla_program": {"kernels": hlo["kernels"], "bytes_per_point": hlo["bytes_accessed"] / points,
                "flops_per_point": hlo["flops"] / points},
    }
    if not jax_only:
        ref = model_terms_numpy(p, q, qd, chunk=chunk)
        rec["max_relative_difference"] = max_relative_difference(out, ref)
    walls: dict[str, list[float]] = {"jax": [], "numpy": []}
    cpus: dict[str, list[float]] = {"jax": [], "numpy": []}
    for _ in range(repeats):
        for name, f in (("jax", run_jax), ("numpy", run_numpy)):
            if name == "numpy" and jax_only:
                continue
            w, c = _timed(f)
            walls[name].append(w)
            cpus[name].append(c)
    for name in ("jax", "numpy"):
        if walls[name]:
            med = statistics.median(walls[name])
            rec[name] = {"wall_s": walls[name], "cpu_s": cpus[name], "median_s": med,
                         "median_cpu_s": statistics.median(cpus[name]), "points_per_s": points / med}
    if not jax_only:
        rec["ratio_jax_over_numpy"] = rec["numpy"]["median_s"] / rec["jax"]["median_s"]
        rec["ratio_jax_over_numpy_cpu"] = rec["numpy"]["median_cpu_s"] / rec["jax"]["median_cpu_s"]
        rec["targets"] = {"points_per_s": TARGET_POINTS_PER_S, "ratio": TARGET_RATIO,
                          "points_per_s_met": rec["jax"]["points_per_s"] >= TARGET_POINTS_PER_S,
                          "ratio_met": rec["ratio_jax_over_numpy"] >= TARGET_RATIO}
    rec["load_average_end"] = list(os.getloadavg())
    return rec


def _compare_xla(args: argparse.Namespace) -> dict[str, Any] | None:
    """The JAX side again in a fresh process with the closed loop's XLA options (its JSON record)."""
    out = Path(args.out).with_name(Path(args.out).stem + "_closed_loop_xla.json")
    code = ("import redpar, sys; redpar.configure_xla(); "
            "from benchmarks.bench_model import main; sys.exit(main(sys.argv[1:]))")
    cmd = [sys.executable, "-c", code, "--points", str(args.points), "--repeats", str(args.repeats),
           "--jax-only", "--out", str(out)]
    if subprocess.run(cmd, check=False).returncode != 0:
        return None
    return json.loads(out.read_text(encoding="utf-8"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks model", description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--chunk", type=int, default=4096, help="NumPy poses per chunk (0: all at once)")
    ap.add_argument("--jax-only", action="store_true", help="time the JAX side only (no NumPy)")
    ap.add_argument("--compare-xla", action="store_true",
                    help="also time the JAX side with the closed loop's XLA options (a fresh process)")
    ap.add_argument("--out", default="out/bench_model.json", help="JSON record (default %(default)s)")
    args, _ = ap.parse_known_args([] if argv is None else argv)
    rec = run(args.points, args.repeats, args.chunk, args.jax_only)
    n = args.points
    j = rec["jax"]
    print(f"points: {n:,}  devices: {rec['devices']}  float64  XLA {rec['xla']}  "
          f"load {rec['load_average_start']}")
    print(f"jax   (jit+vmap):    {j['points_per_s']:14,.0f} points/s  median {j['median_s'] * 1e3:8.1f} ms "
          f"(CPU {j['median_cpu_s'] * 1e3:.1f} ms; compile+first {rec['jax_compile_and_first_s']:.2f} s)")
    x = rec["xla_program"]
    print(f"  XLA program: {x['kernels']} kernels, {x['bytes_per_point']:.0f} bytes moved and "
          f"{x['flops_per_point']:.0f} flops per point")
    ok = True
    if not args.jax_only:
        m = rec["numpy"]
        print(f"numpy (vectorised):  {m['points_per_s']:14,.0f} points/s  "
              f"median {m['median_s'] * 1e3:8.1f} ms (CPU {m['median_cpu_s'] * 1e3:.1f} ms; "
              f"chunks of {args.chunk})")
        t = rec["targets"]
        print(f"ratio jax/numpy: {rec['ratio_jax_over_numpy']:.2f}x wall, "
              f"{rec['ratio_jax_over_numpy_cpu']:.2f}x CPU time   max relative difference "
              f"{rec['max_relative_difference']:.2e}")
        print(f"targets: >= {TARGET_POINTS_PER_S:.0e} points/s "
              f"{'met' if t['points_per_s_met'] else 'NOT met'}; >= {TARGET_RATIO:g}x NumPy "
              f"{'met' if t['ratio_met'] else 'NOT met'}")
        ok = rec["max_relative_difference"] < AGREEMENT
        if not ok:
            print("ERROR: JAX and NumPy disagree")
    if args.compare_xla and not args.jax_only:
        other = _compare_xla(args)
        if other is not None:
            rec["jax_closed_loop_xla"] = {**other["jax"], "xla_program": other["xla_program"]}
            x, oj = other["xla_program"], other["jax"]
            print(f"jax with the closed loop's XLA options (fresh process): {oj['points_per_s']:,.0f} "
                  f"points/s (CPU {oj['median_cpu_s'] * 1e3:.1f} ms; {x['kernels']} kernels, "
                  f"{x['bytes_per_point']:.0f} bytes and {x['flops_per_point']:.0f} flops per point)")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rec, indent=2) + "\n", encoding="utf-8")
    print(f"written {out}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
