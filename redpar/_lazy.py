"""Lazy package namespaces (PEP 562): a package's public names load from their submodules on first use.

``redpar.deploy``, ``redpar.tuning`` and ``redpar.verify`` export names from submodules that import JAX,
NumPy, cvxpy or matplotlib; importing one submodule (e.g. the ``redpar`` command's ``redpar.deploy.cli``)
must not import all the others.  Standard library only.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_attributes"]


def lazy_attributes(package: str, exports: Mapping[str, str],
                    namespace: dict[str, Any]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for the package ``package`` whose module globals are ``namespace``:
    a name of ``exports`` (name -> submodule) or a submodule of the package is imported on first
    access and kept in ``namespace``; anything else is an :class:`AttributeError`."""

    def __getattr__(name: str) -> Any:
        if name in exports:
            value = getattr(importlib.import_module(f".{exports[name]}", package), name)
        elif not name.startswith("__"):
            try:
                value = importlib.import_module(f".{name}", package)
            except ModuleNotFoundError as exc:
                if exc.name != f"{package}.{name}":
                    raise
                raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        else:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
