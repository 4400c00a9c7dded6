"""Helpers of ``make mutate-deploy`` (docs/mutation.md): draw a uniform sample of mutant names, and
summarise a run.

Both read the output of ``mutmut results --all true`` (one ``    NAME: STATUS`` line per mutant) on stdin:

    mutmut results --all true | python scripts/mutation_sample.py sample 200 12 > sample.txt
    mutmut results --all true | python scripts/mutation_sample.py summary [sample.txt]

``sample N SEED`` prints the first ``N`` names of ``random.Random(SEED).shuffle`` of all names, in the order
mutmut lists them (a uniform sample without replacement, reproducible for the same code).  ``summary``
counts the statuses (of the names in the file, if given; else of every checked mutant), prints the strict
kill rate ``(killed + timeout + segfault) / checked`` with its exact (Clopper–Pearson) 95 % interval, and
lists the mutants that were not killed.  It exits 1 when nothing was checked.
"""

from __future__ import annotations

import random
import re
import sys
from collections import Counter

from scipy.stats import binomtest

_LINE = re.compile(r"^\s*(redpar\.\S+):\s*(.+?)\s*$")
DETECTED = ("killed", "timeout", "segfault")
NOT_COUNTED = ("not checked", "skipped")


def parse(lines: list[str]) -> dict[str, str]:
    """``{mutant name: status}`` from ``mutmut results --all true`` lines (other lines ignored)."""
    out: dict[str, str] = {}
    for line in lines:
        m = _LINE.match(line)
        if m:
            out[m.group(1)] = m.group(2)
    return out


def sample(names: list[str], n: int, seed: int) -> list[str]:
    """The first ``n`` of ``names`` after ``random.Random(seed).shuffle``."""
    names = list(names)
    random.Random(seed).shuffle(names)
    return names[:n]


def summary(status: dict[str, str], only: list[str] | None) -> int:
    """Print the counts, the kill rate with its 95 % interval and the undetected mutants (1: none checked)."""
    if only is not None:
        missing = [n for n in only if n not in status]
        if missing:
            print(f"{len(missing)} sampled names are not mutants of this code (first: {missing[0]})")
        status = {n: status[n] for n in only if n in status}
    counts = Counter(status.values())
    checked = sum(v for k, v in counts.items() if k not in NOT_COUNTED)
    hit = sum(counts[k] for k in DETECTED)
    print("statuses:", dict(sorted(counts.items())))
    if checked == 0:
        print("no mutant checked")
        return 1
    ci = binomtest(hit, checked).proportion_ci(0.95, method="exact")
    print(f"kill rate {hit}/{checked} = {100.0 * hit / checked:.1f} % "
          f"(95 % Clopper-Pearson interval {100.0 * ci.low:.1f}-{100.0 * ci.high:.1f} %)")
    for name, st in sorted(status.items()):
        if st not in DETECTED and st not in NOT_COUNTED:
            print(f"  {st}: {name}")
    return 0


def main(argv: list[str]) -> int:
    status = parse(sys.stdin.read().splitlines())
    if len(argv) == 3 and argv[0] == "sample":
        print("\n".join(sample(list(status), int(argv[1]), int(argv[2]))))
        return 0
    if argv and argv[0] == "summary" and len(argv) <= 2:
        only = None
        if len(argv) == 2:
            with open(argv[1]) as f:
                only = [line.strip() for line in f if line.strip()]
        return summary(status, only)
    print(__doc__.strip().splitlines()[0], "\nusage: sample N SEED | summary [NAMES_FILE]", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
