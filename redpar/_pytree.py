"""Frozen dataclasses registered as JAX PyTrees (parameters are immutable data).

``pytree_dataclass`` makes a frozen dataclass whose fields are PyTree leaves (arrays) except
those marked ``static=True`` in their metadata.  Unflattening bypasses ``__init__`` and its
validation, so JAX may rebuild the object with tracers or sentinels as leaves; validation runs
only when a user constructs one with concrete values.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

import jax

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

T = TypeVar("T")

__all__ = ["pytree_dataclass", "static_field"]


def static_field(**kwargs: Any) -> Any:
    """A dataclass field kept in the PyTree's static (hashable) auxiliary data."""
    metadata = dict(kwargs.pop("metadata", {}))
    metadata["static"] = True
    return dataclasses.field(metadata=metadata, **kwargs)


def pytree_dataclass(cls: type[T]) -> type[T]:
    """Decorate ``cls`` as a frozen dataclass and register it with JAX as a PyTree."""
    cls = dataclasses.dataclass(frozen=True, eq=False)(cls)
    fields = dataclasses.fields(cls)
    data_names = tuple(f.name for f in fields if not f.metadata.get("static", False))
    meta_names = tuple(f.name for f in fields if f.metadata.get("static", False))

    def flatten_with_keys(obj: Any) -> tuple[list[tuple[Any, Any]], tuple[Any, ...]]:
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

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)

    def replace(self: Any, **changes: Any) -> Any:
        """A copy with ``changes`` applied (validated again, like a fresh construction)."""
        return dataclasses.replace(self, **changes)

    cls.replace = replace  # type: ignore[attr-defined]
    return cls


def is_concrete(*xs: Any) -> bool:
    """True when none of ``xs`` (or their leaves) is a JAX tracer: values can be inspected."""
    leaves: list[Any] = []
    for x in xs:
        leaves.extend(jax.tree_util.tree_leaves(x))
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)


def map_fields(obj: Any, fn: Callable[[str, Any], Any]) -> dict[str, Any]:
    """``{name: fn(name, value)}`` over the dataclass fields of ``obj``."""
    return {f.name: fn(f.name, getattr(obj, f.name)) for f in dataclasses.fields(obj)}
