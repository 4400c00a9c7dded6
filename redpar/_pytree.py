"""Frozen dataclasses registered as JAX PyTrees (parameters are immutable data).

``pytree_dataclass`` makes a frozen dataclass whose fields are PyTree leaves (arrays) except
those marked ``static=True`` in their metadata.  Unflattening bypasses ``__init__`` and its
validation, so JAX may rebuild the object with tracers or sentinels as leaves; validation runs
only when a user constructs one with concrete values.

This module does not import JAX.  A class is registered with JAX's PyTree registry at once when
JAX is already imported, else the moment JAX's import finishes (:func:`after_jax_import`, a
one-shot import hook), and that moment also turns on float64 (:mod:`redpar._jaxcfg`).  So
``redpar.params`` — reading and checking a parameter file — works without JAX (the ``redpar``
command checks its inputs before it starts JAX), and a parameter object is a PyTree in every JAX
computation, whoever imports JAX first.
"""

from __future__ import annotations

import dataclasses
import importlib.abc
import importlib.machinery
import sys
import threading
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Any, TypeVar

T = TypeVar("T")

__all__ = ["after_jax_import", "is_concrete", "pytree_dataclass", "static_field"]

_pending: list[Callable[[], None]] = []  # callbacks waiting for JAX's import (under _lock)
_lock = threading.RLock()


def _jax_imported() -> bool:
    return "jax" in sys.modules


def _run_pending() -> None:
    with _lock:
        todo = list(_pending)
        _pending.clear()
    for fn in todo:
        fn()


class _AfterJaxImport(importlib.abc.MetaPathFinder):
    """A ``sys.meta_path`` entry that only watches for the top-level ``jax`` package: it lets the
    other finders find it and runs :data:`_pending` right after the package's own code has run."""

    def find_spec(self, fullname: str, path: Sequence[str] | None,
                  target: ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        if fullname != "jax":
            return None
        with _lock:
            if self in sys.meta_path:
                sys.meta_path.remove(self)  # one shot: later imports of jax are plain
        spec = None
        for finder in sys.meta_path:
            find = getattr(finder, "find_spec", None)
            if find is not None:
                spec = find(fullname, path, target)
                if spec is not None:
                    break
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        inner = spec.loader.exec_module

        def exec_module(module: ModuleType) -> None:
            inner(module)
            _run_pending()

        spec.loader.exec_module = exec_module  # type: ignore[method-assign]  # this spec's loader only
        return spec


_hook = _AfterJaxImport()


def after_jax_import(fn: Callable[[], None]) -> None:
    """Call ``fn()`` once JAX is imported: now if it is, else right after ``import jax`` completes
    (in the importing thread).  Callbacks run in the order they were given."""
    with _lock:
        if not _jax_imported():
            _pending.append(fn)
            if _hook not in sys.meta_path:
                sys.meta_path.insert(0, _hook)
            return
    fn()


def _enable_float64() -> None:
    import redpar._jaxcfg  # noqa: F401  (float64 before any array)


after_jax_import(_enable_float64)


def static_field(**kwargs: Any) -> Any:
    """A dataclass field kept in the PyTree's static (hashable) auxiliary data."""
    metadata = dict(kwargs.pop("metadata", {}))
    metadata["static"] = True
    return dataclasses.field(metadata=metadata, **kwargs)


def pytree_dataclass(cls: type[T]) -> type[T]:
    """Decorate ``cls`` as a frozen dataclass and register it with JAX as a PyTree (now, or when
    JAX is imported: :func:`after_jax_import`)."""
    cls = dataclasses.dataclass(frozen=True, eq=False)(cls)
    fields = dataclasses.fields(cls)
    data_names = tuple(f.name for f in fields if not f.metadata.get("static", False))
    meta_names = tuple(f.name for f in fields if f.metadata.get("static", False))

    def flatten_with_keys(obj: Any) -> tuple[list[tuple[Any, Any]], tuple[Any, ...]]:
        import jax

        children = [(jax.tree_util.GetAttrKey(n), getattr(obj, n)) for n in data_names]
        return children, tuple(getattr(obj, n) for n in meta_names)

    def flatten(obj: Any) -> tuple[list[Any], tuple[Any, ...]]:
        return [getattr(obj, n) for n in data_names], tuple(getattr(obj, n) for n in meta_names)

    def unflatten(meta: tuple[Any, ...], children: Any) -> Any:
        obj = object.__new__(cls)
        for n, v in zip(data_names, children, strict=True):
            object.__setattr__(obj, n, v)
        for n, v in zip(meta_names, meta, strict=True):
            object.__setattr__(obj, n, v)
        return obj

    def register() -> None:
        import jax

        jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)

    after_jax_import(register)

    def replace(self: Any, **changes: Any) -> Any:
        """A copy with ``changes`` applied (validated again, like a fresh construction)."""
        return dataclasses.replace(self, **changes)

    cls.replace = replace  # type: ignore[attr-defined]
    return cls


def is_concrete(*xs: Any) -> bool:
    """True when none of ``xs`` (or their leaves) is a JAX tracer: values can be inspected.
    Without JAX imported nothing can be a tracer."""
    if not _jax_imported():
        return True
    import jax

    leaves: list[Any] = []
    for x in xs:
        leaves.extend(jax.tree_util.tree_leaves(x))
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)


def map_fields(obj: Any, fn: Callable[[str, Any], Any]) -> dict[str, Any]:
    """``{name: fn(name, value)}`` over the dataclass fields of ``obj``."""
    return {f.name: fn(f.name, getattr(obj, f.name)) for f in dataclasses.fields(obj)}
