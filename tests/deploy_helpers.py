"""Shared pieces of the deploy tests: the centroid and a small test region.

The region is a 0.15 m disc about the centroid (well inside the certified region), so the
artifacts built in tests skip the certification's cost.
"""

from __future__ import annotations

import numpy as np

from redpar.deploy import Region
from redpar.params import RobotParams

CENTROID = tuple(np.asarray(RobotParams.paper().base_positions).mean(axis=0).tolist())
TEST_DISC = Region(shape="disc", params={"centre_m": list(CENTROID), "radius_m": 0.15},
                   margins={"min_sin_alpha": 0.3}, description="test disc", source="test")
TEST_CREATED_UTC = "2026-01-01T00:00:00Z"
