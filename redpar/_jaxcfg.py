"""JAX configuration every redpar module that uses JAX imports first (``from . import _jaxcfg``).

float64 everywhere: the model, the verification residuals (1e-10) and the deploy controller's
agreement with the model (1e-9) need double precision.  Importing this module imports JAX and
turns on ``jax_enable_x64``; ``import redpar`` alone imports neither (the package is lazy, so that
the ``redpar`` command can install its signal handling and XLA options before JAX starts).
"""

from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)
