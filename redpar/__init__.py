"""redpar: a verified control-design workbench for redundantly actuated parallel robots.

Importing redpar turns on JAX's float64 mode: the model, the verification residuals (1e-10)
and the deploy controller's agreement with the model (1e-9) need double precision.

:func:`configure_xla` (called by the ``redpar`` command before JAX starts) asks XLA:CPU for
the options that make the closed-loop simulation fast (:mod:`redpar._xla`); a script that
simulates a lot calls it right after ``import redpar``.
"""

from __future__ import annotations

import jax as _jax

from ._xla import configure as configure_xla  # noqa: F401
from ._xla import use_all_cores as use_all_cores  # noqa: F401

_jax.config.update("jax_enable_x64", True)

from . import model_jax as model_jax  # noqa: E402
from .errors import (  # noqa: E402
    ArtifactError as ArtifactError,
)
from .errors import (  # noqa: E402
    BoardError as BoardError,
)
from .errors import (  # noqa: E402
    InvalidInputError as InvalidInputError,
)
from .errors import (  # noqa: E402
    ParameterError as ParameterError,
)
from .errors import (  # noqa: E402
    RedparError as RedparError,
)
from .errors import (  # noqa: E402
    SafetyTrip as SafetyTrip,
)
from .errors import (  # noqa: E402
    SimulationDiverged as SimulationDiverged,
)
from .errors import (  # noqa: E402
    SingularPoseError as SingularPoseError,
)
from .errors import (  # noqa: E402
    UnreachablePoseError as UnreachablePoseError,
)
from .params import (  # noqa: E402
    DriveParams as DriveParams,
)
from .params import (  # noqa: E402
    FrictionParams as FrictionParams,
)
from .params import (  # noqa: E402
    PDGains as PDGains,
)
from .params import (  # noqa: E402
    PlantParams as PlantParams,
)
from .params import (  # noqa: E402
    RobotParams as RobotParams,
)
from .params import (  # noqa: E402
    SMCGains as SMCGains,
)
from .params import load_toml as load_toml  # noqa: E402
from .params import save_toml as save_toml  # noqa: E402

__version__ = "0.1.0"
