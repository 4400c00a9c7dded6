"""Run the benchmarks: ``python -m benchmarks`` (all), ``python -m benchmarks model sim``, or
``python -m benchmarks compare REV`` (a previous revision against the working tree: benchmarks/compare.py).

Each benchmark module ``benchmarks/bench_NAME.py`` exposes ``main(argv: list[str]) -> int``;
arguments after ``--`` are passed to every selected benchmark.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
from pathlib import Path

#: Benchmarks run only when named (``python -m benchmarks soak``): the soak, the five-seed baselines and
#: the five-seed schedule comparison take about ten minutes or more each, the multi-process one several.
ON_REQUEST = frozenset({"soak", "baselines", "schedule", "distributed", "task_tuning"})


def available() -> list[str]:
    here = Path(__file__).parent
    return sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules([str(here)])
                  if m.name.startswith("bench_"))


def main(argv: list[str]) -> int:
    if argv[:1] == ["compare"]:  # python -m benchmarks compare REV [options]: benchmarks/compare.py
        return importlib.import_module("benchmarks.compare").main(argv[1:])
    names, extra = (argv[: argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, [])
    if "--" not in argv:  # `python -m benchmarks soak --duration 60`: options start at the first "-"
        cut = next((i for i, a in enumerate(argv) if a.startswith("-")), len(argv))
        names, extra = argv[:cut], argv[cut:]
    names = names or [n for n in available() if n not in ON_REQUEST]
    unknown = sorted(set(names) - set(available()))
    if unknown:
        print(f"unknown benchmark(s) {unknown}; available: {available()}", file=sys.stderr)
        return 2
    rc = 0
    for name in names:
        print(f"\n=== benchmark: {name} ===", flush=True)
        mod = importlib.import_module(f"benchmarks.bench_{name}")
        rc = max(rc, int(mod.main(extra) or 0))
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
