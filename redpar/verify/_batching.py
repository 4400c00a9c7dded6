"""Evaluate a per-pose JAX function over many poses in fixed-size chunks, sharded over devices.

Every call with any number of poses reuses one compilation per (function, chunk size): the
poses are padded to whole chunks (by repeating the last one) and the padding is cut off again.
With several JAX devices each chunk is sharded across all of them along the pose axis — in a
multi-process run (:mod:`redpar.distributed`) across every process's devices, each process
computing its share of each chunk and every process receiving the whole result.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from .. import distributed

__all__ = ["CHUNK", "map_poses"]

#: Poses per compiled call (a multiple of any plausible device count).
CHUNK: int = 4096


def map_poses(fn: Callable[..., Any], args: tuple[Any, ...], pts: np.ndarray,
              chunk: int = CHUNK) -> tuple[Any, int]:
    """``fn(*args, pts)`` for ``fn`` = ``jax.jit(jax.vmap(f, in_axes=(None,)*len(args) + (0,)))``.

    Returns ``(outputs as NumPy arrays with a leading axis len(pts), number of devices used)``.
    In a multi-process run every process must call it with the same ``pts``.
    """
    pts = np.asarray(pts, dtype=np.float64)
    n = len(pts)
    devs = jax.devices()
    size = -(-chunk // len(devs)) * len(devs)
    if n <= size // 8:  # small batches: a smaller chunk (still a fixed size), cheaper to run
        size = -(-(size // 8) // len(devs)) * len(devs)
    mesh = distributed.global_mesh("poses", devs) if len(devs) > 1 else None
    outs: list[Any] = []
    used = 1
    for start in range(0, max(n, 1), size):
        block = pts[start:start + size]
        m = len(block)
        if m < size:
            block = np.concatenate([block, np.repeat(block[-1:], size - m, axis=0)])
        x = jnp.asarray(block) if mesh is None else distributed.shard(block, mesh)
        out = fn(*args, x)
        leaf = jax.tree_util.tree_leaves(out)[0]
        used = max(used, len(leaf.sharding.device_set))
        outs.append(jax.tree_util.tree_map(lambda a, m=m: a[:m], distributed.gather(out)))
    merged = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=0), *outs)
    return merged, used
