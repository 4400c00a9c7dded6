"""redpar: a verified control-design workbench for redundantly actuated parallel robots.

Importing redpar turns on JAX's float64 mode: the model, the verification residuals (1e-10)
and the deploy controller's agreement with the model (1e-9) need double precision.  It also
asks XLA:CPU for multi-output fusion (and 512-bit vectors on AVX-512 machines) if JAX's backend
has not started yet (:mod:`redpar._xla`; opt out with ``REDPAR_XLA_DEFAULTS=0``).
"""

from __future__ import annotations

import jax as _jax

from . import _xla

_xla.configure()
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
