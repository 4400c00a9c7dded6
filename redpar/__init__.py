"""redpar: a verified control-design workbench for redundantly actuated parallel robots.

``import redpar`` is light: it imports neither JAX nor NumPy.  The public names below are loaded
on first use (PEP 562), so that the ``redpar`` command can install its signal handling
(:mod:`redpar._signals`) and ask for its XLA options before JAX starts.  Every redpar module that
uses JAX turns on JAX's float64 mode when it is imported (:mod:`redpar._jaxcfg`): the model, the
verification residuals (1e-10) and the deploy controller's agreement with the model (1e-9) need
double precision.  A script that builds JAX arrays of its own before it touches any redpar model
function imports ``redpar.model_jax`` (or any other JAX module of redpar) first.

:func:`configure_xla` asks XLA:CPU for the options that make the closed-loop simulation fast
(:mod:`redpar._xla`); a script that simulates a lot calls it right after ``import redpar``,
before JAX starts.
"""

from __future__ import annotations

import importlib
from typing import Any

from ._xla import configure as configure_xla
from ._xla import use_all_cores as use_all_cores
from .errors import (
    ArtifactError,
    BoardError,
    InvalidInputError,
    ParameterError,
    RedparError,
    SafetyTrip,
    SimulationDiverged,
    SingularPoseError,
    UnreachablePoseError,
)

__version__ = "0.1.0"

#: Public names loaded on first access: name -> (module, attribute or None for the module itself).
_LAZY: dict[str, tuple[str, str | None]] = {
    "model_jax": ("redpar.model_jax", None),
    "DriveParams": ("redpar.params", "DriveParams"),
    "FrictionParams": ("redpar.params", "FrictionParams"),
    "PDGains": ("redpar.params", "PDGains"),
    "PlantParams": ("redpar.params", "PlantParams"),
    "RobotParams": ("redpar.params", "RobotParams"),
    "SMCGains": ("redpar.params", "SMCGains"),
    "load_toml": ("redpar.params", "load_toml"),
    "save_toml": ("redpar.params", "save_toml"),
}

__all__ = [
    "ArtifactError",
    "BoardError",
    "InvalidInputError",
    "ParameterError",
    "RedparError",
    "SafetyTrip",
    "SimulationDiverged",
    "SingularPoseError",
    "UnreachablePoseError",
    "__version__",
    "configure_xla",
    "use_all_cores",
    *_LAZY,
]


def __getattr__(name: str) -> Any:
    """Load a public name of :data:`_LAZY` on first access (PEP 562)."""
    try:
        module, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'redpar' has no attribute {name!r}") from None
    mod = importlib.import_module(module)
    value = mod if attr is None else getattr(mod, attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
