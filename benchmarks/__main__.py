"""Run the benchmarks: ``python -m benchmarks`` (all) or ``python -m benchmarks model sim``.

Each benchmark module ``benchmarks/bench_NAME.py`` exposes ``main(argv: list[str]) -> int``;
arguments after ``--`` are passed to every selected benchmark.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
from pathlib import Path


def available() -> list[str]:
    here = Path(__file__).parent
    return sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules([str(here)])
                  if m.name.startswith("bench_"))


def main(argv: list[str]) -> int:
    names, extra = (argv[: argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, [])
    names = names or available()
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
