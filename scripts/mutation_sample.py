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

``setup PKG DIR`` prepares ``make mutate PKG=...``'s project folder: ``DIR/pyproject.toml`` is this
project's with ``[tool.mutmut]`` taking the package's files and tests from ``[tool.redpar.mutate.PKG]``
(``PKG`` = ``all``: every package's, for one uniform sample), mutants in ``DIR/mutants``, and links
``DIR/redpar``, ``DIR/tests``, ``DIR/benchmarks``, ``DIR/examples`` to the sources (mutmut copies them into
``DIR/mutants``).
"""

from __future__ import annotations

import json
import random
import re
import sys
import tomllib
from collections import Counter
from pathlib import Path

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


ROOT = Path(__file__).resolve().parent.parent
#: Folders the tests import or read besides redpar/ and tests/ (test_model_batch imports benchmarks).
_ALSO = ("benchmarks", "examples")


def package_config(name: str, pyproject: Path = ROOT / "pyproject.toml") -> dict[str, object]:
    """The ``[tool.mutmut]`` table for package ``name`` (or ``all``): the shared settings of this project's
    ``[tool.mutmut]`` with ``only_mutate``, ``do_not_mutate`` and the test selection of
    ``[tool.redpar.mutate.NAME]``; raises KeyError naming the packages for an unknown name."""
    data = tomllib.loads(pyproject.read_text(encoding="utf-8"))
    base = dict(data["tool"]["mutmut"])
    pkgs = data["tool"]["redpar"]["mutate"]
    if name != "all" and name not in pkgs:
        raise KeyError(f"unknown package {name!r}; known: {', '.join(sorted(pkgs))}, all")
    chosen = list(pkgs.values()) if name == "all" else [pkgs[name]]
    union = lambda key: sorted({v for p in chosen for v in p.get(key, [])})  # noqa: E731
    base.update(only_mutate=union("only_mutate"),
                do_not_mutate=sorted(set(base.get("do_not_mutate", [])) | set(union("do_not_mutate"))),
                pytest_add_cli_args_test_selection=union("tests"), mutants_dir="mutants",
                also_copy=sorted(set(base.get("also_copy", [])) | {f"{d}/" for d in _ALSO}))
    return base


def _toml_table(name: str, table: dict[str, object]) -> str:
    """``[name]`` with scalar and list-of-scalar values (JSON's string escapes are TOML's basic strings')."""
    return "\n".join([f"[{name}]"] + [f"{k} = {json.dumps(v, ensure_ascii=False)}" for k, v in table.items()])


def setup(name: str, folder: Path, root: Path = ROOT) -> Path:
    """Write ``folder/pyproject.toml`` (this project's, ``[tool.mutmut]`` for ``name``) and the source
    links."""
    folder.mkdir(parents=True, exist_ok=True)
    text = (root / "pyproject.toml").read_text(encoding="utf-8")
    keep, skip = [], False
    for line in text.splitlines():  # drop [tool.mutmut] and [tool.redpar.mutate.*]; the rest as it is
        if line.startswith("["):
            skip = line.strip() == "[tool.mutmut]" or line.startswith("[tool.redpar.mutate.")
        if not skip:
            keep.append(line)
    cfg = package_config(name, root / "pyproject.toml")
    out = folder / "pyproject.toml"
    body = "\n".join(keep).rstrip() + "\n\n" + _toml_table("tool.mutmut", cfg) + "\n"
    out.write_text(body, encoding="utf-8")
    for link in ("redpar", "tests", *_ALSO):
        target = folder / link
        if target.is_symlink() or target.exists():
            target.unlink()
        target.symlink_to(root / link, target_is_directory=True)
    return out


def main(argv: list[str]) -> int:
    if len(argv) == 3 and argv[0] == "setup":
        try:
            print(setup(argv[1], Path(argv[2])))
        except KeyError as exc:
            print(exc.args[0], file=sys.stderr)
            return 2
        return 0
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
    print(__doc__.strip().splitlines()[0], "\nusage: sample N SEED | summary [NAMES_FILE] | setup PKG DIR",
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
