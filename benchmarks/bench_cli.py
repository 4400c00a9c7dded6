"""The command line's answer time, and what the persistent compilation cache saves.

1. **Start-up** (always): the wall time of ``redpar --help``, every subcommand's ``--help`` and typical
   input errors (a missing file, a bad TOML key, a value out of range, a target in millimetres), each in a
   fresh process of the console script (``python -m redpar``, the same entry point), ``--repeats`` times;
   the median per case against the 0.5 s target, beside the bare interpreter's start-up (``python -c
   pass``) and the time to import JAX (what every case would cost if it started JAX).  Each case's exit
   code is checked (0 for help, the documented code for an error).
2. **Compilation cache** (``--cache``; minutes): ``redpar tune --budget 3`` and ``redpar verify`` each run
   twice in fresh processes on one new, empty cache folder.  From JAX's own compile log
   (``JAX_LOG_COMPILES=1``) the benchmark sums the time spent getting executables (XLA compilation, or
   loading from the cache on a hit) and counts the programs and the cache hits; with the wall time of each
   run.  The target: the second run of each gets its executables in ≤ 1 s.

Run: ``python -m benchmarks cli [-- --repeats N --cache --out FILE.json]``; writes ``out/bench_cli.json``.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import _record

#: The start-up target [s] (median wall time of one case in a fresh process).
TARGET_S = 0.5
#: The cache target [s]: the executables of a second run, compiled or loaded.
COMPILE_TARGET_S = 1.0
#: The subcommands whose ``--help`` is timed (``redpar --help`` lists them; a missing one fails the case).
COMMANDS = ("info", "verify", "reproduce", "tune", "export", "deploy", "excite", "identify", "gains", "demo")


def _error_cases(work: Path) -> list[tuple[str, list[str], int]]:
    """(name, arguments, expected exit code) of typical input errors, with the files they need in ``work``."""
    bad_key = work / "bad_key.toml"
    bad_key.write_text("[robot]\nproximal_mas = 0.1\n[smc]\nlamda = 7.5\n", encoding="utf-8")
    out_of_range = work / "out_of_range.toml"
    out_of_range.write_text("[robot]\nproximal_mass = -1.0\n", encoding="utf-8")
    missing = str(work / "no-such-file.json")
    return [
        ("deploy --artifact missing", ["deploy", "--artifact", missing, "--out", str(work / "d")], 3),
        ("deploy --duration nan", ["deploy", "--artifact", missing, "--duration", "nan"], 3),
        ("verify --params bad key", ["verify", "--params", str(bad_key), "--out", str(work / "v")], 3),
        ("tune --params out of range", ["tune", "--params", str(out_of_range), "--out", str(work / "t")], 3),
        ("tune --budget 0", ["tune", "--budget", "0", "--out", str(work / "t")], 3),
        ("export --target in mm", ["export", "--target", "300,100", "--out", str(work / "c.json")], 3),
        ("gains --tuned missing", ["gains", "--tuned", missing, "--target", "0.3,0.1"], 3),
        ("excite --start in mm", ["excite", "--start", "300,100", "--out", str(work / "e")], 3),
        ("identify --log missing", ["identify", "--log", missing, "--out", str(work / "i.toml")], 3),
        ("reproduce --beta 0", ["reproduce", "--beta", "0", "--out", str(work / "r")], 3),
        ("info --mode 1,2,3", ["info", "--mode", "1,2,3"], 3),
        ("unknown option", ["tune", "--bogus"], 2),
    ]


def _wall(cmd: list[str], env: dict[str, str]) -> tuple[float, int, str]:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    return time.perf_counter() - t0, proc.returncode, proc.stderr


def startup(repeats: int) -> dict:
    """Part 1: the median wall time of each case (see the module docstring)."""
    env = {**os.environ, "REDPAR_COMPILATION_CACHE": "off"}
    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="bench_cli_") as tmp:
        work = Path(tmp)
        cases = [("--help", ["--help"], 0)] + [(f"{c} --help", [c, "--help"], 0) for c in COMMANDS]
        cases += _error_cases(work)
        baselines = {"python -c pass": [sys.executable, "-c", "pass"],
                     "python -c 'import jax'": [sys.executable, "-c", "import jax"]}
        for name, cmd in baselines.items():
            times = [_wall(cmd, env)[0] for _ in range(repeats)]
            rows[name] = {"median_s": statistics.median(times), "baseline": True}
            print(f"  {name:<32} {rows[name]['median_s']:.3f} s (baseline)", flush=True)
        for name, args, expect in cases:
            times, codes, last_err = [], set(), ""
            for _ in range(repeats):
                t, code, err = _wall([sys.executable, "-m", "redpar", *args], env)
                times.append(t)
                codes.add(code)
                last_err = err.strip().splitlines()[-1] if err.strip() else ""
            med = statistics.median(times)
            ok = codes == {expect}
            rows[name] = {"args": args, "median_s": med, "min_s": min(times), "max_s": max(times),
                          "exit_codes": sorted(codes), "expected_exit": expect, "exit_ok": ok,
                          "within_target": med <= TARGET_S, "stderr_last_line": last_err[:200]}
            flag = "" if ok else f"  EXIT {sorted(codes)} (expected {expect})"
            print(f"  {name:<32} {med:.3f} s{'' if med <= TARGET_S else '  > target'}{flag}", flush=True)
    cases_only = [r for r in rows.values() if not r.get("baseline")]
    return {"target_s": TARGET_S, "repeats": repeats, "cases": rows,
            "worst_median_s": max(r["median_s"] for r in cases_only),
            "all_within_target": all(r["within_target"] for r in cases_only),
            "all_exit_codes_ok": all(r["exit_ok"] for r in cases_only)}


_XLA = re.compile(r"Finished XLA compilation of (.*?) in ([0-9.eE+-]+) sec")
_HIT = re.compile(r"Persistent compilation cache hit for")


def _compile_log(stderr: str) -> dict:
    """Sums over JAX's compile log (``JAX_LOG_COMPILES=1``): executables obtained, their time, cache hits."""
    times = [float(m.group(2)) for m in _XLA.finditer(stderr)]
    return {"programs": len(times), "executables_s": round(sum(times), 3),
            "cache_hits": len(_HIT.findall(stderr)), "slowest_s": round(max(times, default=0.0), 3)}


def cache(work_root: Path | None = None) -> dict:
    """Part 2: first and second run of ``tune --budget 3`` and ``verify`` on one new cache folder."""
    out: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="bench_cli_cache_", dir=work_root) as tmp:
        folder = Path(tmp) / "jax-cache"
        env = {**os.environ, "REDPAR_COMPILATION_CACHE": str(folder), "JAX_LOG_COMPILES": "1"}
        runs = {"tune --budget 3": ["tune", "--budget", "3", "--no-progress"], "verify": ["verify"]}
        for name, args in runs.items():
            rec: dict[str, dict] = {}
            for which in ("first", "second"):
                dest = Path(tmp) / f"{args[0]}-{which}"
                t, code, err = _wall([sys.executable, "-m", "redpar", *args, "--out", str(dest)], env)
                r = rec[which] = {"wall_s": round(t, 2), "exit_code": code, **_compile_log(err)}
                print(f"  {name:<18} {which:<6} wall {t:7.1f} s, exit {code}, {r['programs']} programs "
                      f"in {r['executables_s']:.2f} s ({r['cache_hits']} cache hits)", flush=True)
            rec["second_within_target"] = rec["second"]["executables_s"] <= COMPILE_TARGET_S
            out[name] = rec
        entries = [p for p in folder.glob("*-cache")]
        out["folder"] = {"entries": len(entries), "bytes": sum(p.stat().st_size for p in entries)}
    return {"target_s": COMPILE_TARGET_S, "runs": out}


def main(argv: list[str] | None = None) -> int:
    """Command-line entry (``benchmarks/__main__.py`` protocol): prints, writes ``--out``, returns 0."""
    ap = argparse.ArgumentParser(prog="bench_cli")
    ap.add_argument("--repeats", type=int, default=7, help="fresh processes per start-up case (default 7)")
    ap.add_argument("--cache", action="store_true", help="also the compilation cache runs (minutes)")
    ap.add_argument("--out", default="out/bench_cli.json", help="JSON record (default %(default)s)")
    args = ap.parse_args(argv or [])
    if args.repeats < 1:
        print("--repeats must be at least 1", file=sys.stderr)
        return 2
    rec: dict = _record.stamp("cli")
    print("start-up (median wall time per case, fresh processes):", flush=True)
    rec["startup"] = startup(args.repeats)
    if args.cache:
        print("compilation cache (first and second run on one new folder):", flush=True)
        rec["cache"] = cache()
    rec["load_average_end"] = list(os.getloadavg())
    path = _record.write(args.out, rec)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
