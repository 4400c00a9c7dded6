"""``redpar verify`` end to end, cold (a fresh process: imports and JAX compilation included).

Target: under 60 s of wall time on 2 cores.  Prints the wall and CPU time of the
command and the per-stage timings that ``report.json`` records, and writes them with the date to
``--out`` (default ``out/bench_verify.json``); returns 0 (the numbers are the result; CI does not
time-gate).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import _record

TARGET_S = 60.0


def measure() -> dict[str, float]:
    """Run ``redpar verify`` once in a subprocess; wall, CPU and the report's stage timings [s]."""
    with tempfile.TemporaryDirectory() as tmp:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "redpar.cli", "verify", "--out", tmp],
                              capture_output=True, text=True, env=dict(os.environ))
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            raise SystemExit(f"redpar verify failed ({proc.returncode}): {proc.stderr.strip()}")
        stages = json.loads((Path(tmp) / "report.json").read_text())["timings_s"]
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu, **{f"stage_{k}_s": v for k, v in stages.items()}}


def main(argv: list[str] | None = None) -> int:
    """Command-line entry (``benchmarks/__main__.py`` protocol): prints, writes ``--out``, returns 0."""
    ap = argparse.ArgumentParser(prog="bench_verify")
    ap.add_argument("--out", default="out/bench_verify.json", help="JSON record (default %(default)s)")
    args = ap.parse_args(argv or [])
    r = measure()
    print(f"redpar verify (cold process): {r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} s CPU "
          f"on {os.cpu_count()} cores")
    for k, v in r.items():
        if k.startswith("stage_"):
            print(f"  {k[6:-2]:<12}{v:8.2f} s")
    print(f"  target {TARGET_S:.0f} s: {'met' if r['wall_s'] < TARGET_S else 'NOT met'}")
    out = _record.write(args.out, {**_record.stamp("verify"), **r, "target_s": TARGET_S,
                                   "target_met": r["wall_s"] < TARGET_S})
    print(f"  written {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
