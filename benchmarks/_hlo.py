"""What XLA made of a compiled program: the kernel (fusion) counts of the entry computation and of its
loop bodies, and XLA's own cost estimate — the figures behind the profile in docs/benchmarks.md.

``stats(compiled)`` takes a ``jax.stages.Compiled`` (``jax.jit(f).lower(*args).compile()``) and returns
``{"kernels": …, "multi_output_kernels": …, "loop_body_kernels": [...], "flops": …, "bytes_accessed": …,
"transcendentals": …}``: a kernel is one fusion (or an unfused op) XLA:CPU launches; in a ``lax.scan``
the loop body's kernels run once per iteration, so their count is the per-tick launch overhead of the
closed loop; ``bytes_accessed`` sums every kernel's operands and results (memory traffic).
"""

from __future__ import annotations

import re
from typing import Any

_COMPUTATION = re.compile(r"^(?:ENTRY )?(%[\w.\-]+) .*?\{\n(.*?)\n\}", re.M | re.S)
_BODY = re.compile(r"body=(%[\w.\-]+)")
_SKIP = ("parameter(", "get-tuple-element(", "tuple(", "constant(", "bitcast(")


def _kernels(body: str) -> tuple[int, int]:
    """(kernels, of which multi-output) among the instructions of one computation."""
    n = multi = 0
    for line in body.split("\n"):
        if " = " not in line or any(s in line for s in _SKIP):
            continue
        op = line.split(" = ", 1)[1]
        if " fusion(" in op:
            n += 1
            multi += op.startswith("(")
        elif re.search(r"\) [a-z-]+\(|^\S+ [a-z-]+\(", op) and " while(" not in op:
            n += 1
    return n, multi


def stats(compiled: Any) -> dict[str, Any]:
    """Kernel counts and XLA's cost analysis of ``compiled`` (see the module docstring)."""
    txt = compiled.as_text()
    comps = {m.group(1): m.group(2) for m in _COMPUTATION.finditer(txt)}
    entry = re.search(r"^ENTRY (%[\w.\-]+)", txt, re.M)
    k, multi = _kernels(comps.get(entry.group(1), "")) if entry else (0, 0)
    bodies = [b for b in dict.fromkeys(_BODY.findall(txt)) if b in comps]
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else (cost or {})
    return {"kernels": k, "multi_output_kernels": multi,
            "loop_body_kernels": [_kernels(comps[b])[0] for b in bodies],
            "flops": float(cost.get("flops", float("nan"))),
            "bytes_accessed": float(cost.get("bytes accessed", float("nan"))),
            "transcendentals": float(cost.get("transcendentals", float("nan")))}
