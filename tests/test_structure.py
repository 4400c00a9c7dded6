"""The package's shape: no import cycles between redpar's modules, no module shadowed by a name.

Both are read from the source (``ast``), so the check sees imports inside functions too: a cycle
hidden in a function-level import still makes the two modules depend on each other.
"""

from __future__ import annotations

import ast
import importlib
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "redpar"


def _modules() -> dict[str, Path]:
    """{dotted name: file} of every module of the package (a package is its ``__init__``)."""
    out = {}
    for path in ROOT.rglob("*.py"):
        parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _targets(module: str, node: ast.Import | ast.ImportFrom, is_package: bool) -> set[str]:
    """The redpar modules an import statement of ``module`` loads (its own package excluded)."""
    if isinstance(node, ast.Import):
        return {a.name for a in node.names if a.name in MODULES}
    here = module.split(".") if is_package else module.split(".")[:-1]
    if node.level:
        base = here[: len(here) - (node.level - 1)] + ([node.module] if node.module else [])
        target = ".".join(base)
    else:
        target = node.module or ""
    found = set()
    for alias in node.names:
        sub = f"{target}.{alias.name}"
        found.add(sub if sub in MODULES else target)
    return {t for t in found if t in MODULES}


def import_graph() -> dict[str, set[str]]:
    """{module: the redpar modules it imports anywhere in its source}."""
    graph = {}
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        deps: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                deps |= _targets(name, node, path.name == "__init__.py")
        deps.discard(name)
        graph[name] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, 10 * len(graph) + 100))
    try:
        for v in sorted(graph):
            if v not in index:
                visit(v)
    finally:
        sys.setrecursionlimit(old)
    return found


def test_cycle_finder_sees_a_cycle():
    # the finder itself: a → b → c → a is one component, d (imported, importing nothing) is not
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set()}
    assert cycles(graph) == [["a", "b", "c"]]


def test_graph_sees_function_level_imports():
    # redpar.verify.report imports its plots inside write_report (matplotlib only when needed)
    assert "redpar.verify.plots" in import_graph()["redpar.verify.report"]


def test_no_import_cycles():
    assert cycles(import_graph()) == []


PACKAGES = sorted(n for n, p in MODULES.items() if p.name == "__init__.py")


@pytest.mark.parametrize("package", PACKAGES)
def test_no_module_is_shadowed_by_a_package_attribute(package):
    # ``from .x import x`` in a package's __init__ would hide the module x behind the function x
    pkg = importlib.import_module(package)
    # (a ``__main__`` is left out: importing it runs the command)
    subs = [n for n in MODULES if n.rsplit(".", 1)[0] == package and n != package
            and not n.endswith(".__main__")]
    for sub in subs:
        mod = importlib.import_module(sub)
        attr = sub.rsplit(".", 1)[1]
        assert getattr(pkg, attr, mod) is mod, f"{package}.{attr} is not the module {sub}"


#: What each layer of the data flow may import from redpar (docs/architecture.md): params → model →
#: verify | control → sim → tuning → deploy; identify beside deploy.  Anything not listed is refused.
_BASE = {"redpar.errors", "redpar.params", "redpar._pytree", "redpar._types", "redpar._jaxcfg",
         "redpar._lazy"}
#: The model's private modules: imported only by its two public faces (and each other).
_MODEL_PRIVATE = {"redpar._numerics", "redpar._kinematics", "redpar._dynamics"}
#: The model's public faces, what the layers above it import.
_MODEL = {"redpar.model_jax", "redpar.kernels"}
ALLOWED: dict[str, set[str]] = {
    "redpar.errors": set(),
    "redpar._pytree": {"redpar._jaxcfg"},
    "redpar._types": set(),
    "redpar._lazy": set(),
    "redpar._jaxcfg": set(),
    "redpar.params": _BASE,
    "redpar.schedule_format": set(),
    # the safe envelope and its records: JAX-free at import (the parameters, the region, the limits record
    # and the schedule reader are loaded inside functions), the linear analysis and the certificate lazily
    "redpar.spec": _BASE | {"redpar.deploy.region", "redpar.deploy.safety", "redpar.deploy.schedule_np",
                            "redpar.sim", "redpar.task"},
    "redpar.envelope": _BASE | _MODEL | {"redpar.spec", "redpar.verify", "redpar.deploy.region",
                                         "redpar.deploy.safety", "redpar.deploy.schedule_np", "redpar.task"},
    # the lab's task: a record over the parameters and the region, its checks through the model
    "redpar.task": _BASE | {"redpar.model_jax", "redpar.deploy.region", "redpar._plotting", "redpar.task"},
    "redpar.distributed": {"redpar.errors"},
    # the model: private definitions behind two public faces, model_jax (one pose, matrices, checks)
    # and kernels (components of any shape)
    "redpar._numerics": {"redpar._types", "redpar._jaxcfg"},
    "redpar._kinematics": _BASE | {"redpar._numerics"},
    "redpar._dynamics": _BASE | {"redpar._numerics", "redpar._kinematics"},
    "redpar.kernels": _BASE | _MODEL_PRIVATE,
    "redpar.model_jax": _BASE | _MODEL_PRIVATE,
    "redpar.distribution": _BASE | _MODEL,
    "redpar.control": _BASE | _MODEL | {"redpar.distribution"},
    "redpar.sim": _BASE | _MODEL | {"redpar.control", "redpar._xla"},
    "redpar.verify": _BASE | _MODEL | {"redpar.control", "redpar.distribution", "redpar.verify",
                                       "redpar._cli_common", "redpar._plotting", "redpar._progress",
                                       "redpar.distributed", "redpar.envelope", "redpar.spec"},
    "redpar.tuning": _BASE | _MODEL | {"redpar.control", "redpar.sim", "redpar.verify",
                                       "redpar.tuning", "redpar._xla", "redpar._cli_common",
                                       "redpar.schedule_format", "redpar.envelope", "redpar.spec",
                                       "redpar.tuned", "redpar.deploy.schedule_np", "redpar._plotting",
                                       "redpar._progress", "redpar.distributed", "redpar.task"},
}
#: Layers that must not import these at all (the rest of the graph is free, e.g. the CLI).
FORBIDDEN: dict[str, set[str]] = {
    "redpar.deploy": {"redpar.tuning", "redpar.identify", "redpar.cli", "redpar.demo"},
    "redpar.identify": {"redpar.tuning", "redpar.cli", "redpar.demo"},
}
#: The deploy loop's per-tick modules: no JAX-based module imported directly (the tick must not call JAX).
TICK_MODULES = ("controller", "model_np", "estimator", "reference", "safety", "clock", "log", "board", "loop")
JAX_MODULES = {"redpar.model_jax", "redpar.kernels", *_MODEL_PRIVATE, "redpar.sim", "redpar.control",
               "redpar.distribution", "redpar.verify", "redpar.tuning", "redpar._xla"}


def _layer(module: str, layers: dict[str, set[str]]) -> str | None:
    """The longest key of ``layers`` that is ``module`` or a package above it."""
    keys = [k for k in layers if module == k or module.startswith(k + ".")]
    return max(keys, key=len) if keys else None


def _in(dep: str, allowed: set[str]) -> bool:
    return any(dep == a or dep.startswith(a + ".") for a in allowed)


def test_layers_import_only_what_the_data_flow_allows():
    graph = import_graph()
    bad = []
    for mod, deps in graph.items():
        layer = _layer(mod, ALLOWED)
        if layer is not None:
            bad += [f"{mod} -> {d}" for d in deps if not _in(d, ALLOWED[layer])]
        layer = _layer(mod, FORBIDDEN)
        if layer is not None:
            bad += [f"{mod} -> {d}" for d in deps if _in(d, FORBIDDEN[layer])]
    assert bad == []


def test_deploy_tick_modules_import_no_jax():
    graph = import_graph()
    found = []
    for name in TICK_MODULES:
        path = MODULES.get(f"redpar.deploy.{name}")
        assert path is not None, name
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                found += [f"{name}: {a.name}" for a in node.names if a.name.split(".")[0] == "jax"]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                if (node.module or "").split(".")[0] == "jax":
                    found.append(f"{name}: {node.module}")
        found += [f"{name}: {d}" for d in graph[f"redpar.deploy.{name}"] if _in(d, JAX_MODULES)]
    assert found == []


def test_layer_rules_see_a_violation():
    # the checker on a made-up graph: the model importing the simulator is refused
    graph = {"redpar.model_jax": {"redpar.sim"}}
    layer = _layer("redpar.model_jax", ALLOWED)
    assert layer == "redpar.model_jax"
    assert [d for d in graph["redpar.model_jax"] if not _in(d, ALLOWED[layer])] == ["redpar.sim"]


def test_model_private_modules_stay_behind_the_model():
    # outside the model, everything goes through model_jax or kernels (the identify, deploy and CLI
    # layers have no ALLOWED row, so this is checked on its own)
    graph = import_graph()
    faces = _MODEL | _MODEL_PRIVATE
    bad = [f"{m} -> {d}" for m, deps in graph.items() if m not in faces for d in deps if d in _MODEL_PRIVATE]
    assert bad == []


def _private_model_uses(root: Path) -> list[str]:
    """Uses of a private attribute of model_jax (``mj._x``, ``model_jax._x``) in the files under ``root``."""
    found = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        aliases = {"model_jax"}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom | ast.Import):
                aliases |= {a.asname for a in node.names if a.name.endswith("model_jax") and a.asname}
        found += [f"{path.relative_to(root.parent)}:{node.lineno}: {node.value.id}.{node.attr}"
                  for node in ast.walk(tree)
                  if isinstance(node, ast.Attribute) and node.attr.startswith("_")
                  and not node.attr.startswith("__") and isinstance(node.value, ast.Name)
                  and node.value.id in aliases]
    return found


def test_nothing_uses_the_models_private_names():
    # the component-level API is redpar.kernels; model_jax's private names are its own
    repo = ROOT.parent
    found = [f for d in ("redpar", "tests", "benchmarks") for f in _private_model_uses(repo / d)]
    assert found == []


def test_private_name_finder_sees_a_use(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    src = "from redpar import model_jax as mj\nx = mj._arm_geometry\ny = mj.SINGULAR_TOL\n"
    (pkg / "a.py").write_text(src)
    assert _private_model_uses(pkg) == ["pkg/a.py:2: mj._arm_geometry"]


#: Modules whose every function is a named step of at most :data:`MAX_FUNCTION_LINES` lines: the envelope's
#: checks (formerly one 179-line function of the artifact), the artifact codec, the records and the
#: tuned-gains
#: reader, and the verification report (formerly one 185-line ``run_verification``).
SHORT_FUNCTION_MODULES = ("redpar.envelope", "redpar.spec", "redpar.tuned", "redpar.deploy.artifact",
                          "redpar.verify.report")
MAX_FUNCTION_LINES = 80


def _long_functions(path: Path, limit: int) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return [f"{path.name}:{n.lineno} {n.name} ({n.end_lineno - n.lineno + 1} lines)" for n in ast.walk(tree)
            if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef) and n.end_lineno - n.lineno + 1 > limit]


def test_named_steps_stay_short():
    found = [f for m in SHORT_FUNCTION_MODULES for f in _long_functions(MODULES[m], MAX_FUNCTION_LINES)]
    assert found == []


def test_function_length_rule_sees_a_long_function(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    (tmp_path / "m.py").write_text(f"def f():\n{body}\n\n\ndef g():\n    return 1\n")
    assert _long_functions(tmp_path / "m.py",
        MAX_FUNCTION_LINES) == [f"m.py:1 f ({MAX_FUNCTION_LINES + 1} lines)"]
