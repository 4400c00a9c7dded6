"""Shared pieces of the deploy tests: the centroid and a small test region.

The region is a 0.15 m disc about the centroid (well inside the certified region), so the
artifacts built in tests skip the certification's cost.
"""

from __future__ import annotations

import os
import threading

import numpy as np

from redpar.deploy import Region, SafetyLimits
from redpar.params import RobotParams

CENTROID = tuple(np.asarray(RobotParams.paper().base_positions).mean(axis=0).tolist())
TEST_DISC = Region(shape="disc", params={"centre_m": list(CENTROID), "radius_m": 0.15},
                   margins={"min_sin_alpha": 0.3}, description="test disc", source="test")
TEST_CREATED_UTC = "2026-01-01T00:00:00Z"

#: Timing limits loose enough for a shared 2-core test machine, where the process is sometimes descheduled
#: for ~100 ms (the default 50 ms watchdog and 3 ms staleness are for the lab PC's isolated real-time core);
#: 0.2 s is the safe envelope's longest watchdog, and the singularity guard sits at the test disc's certified
#: margin.  For tests of behaviour, not timing.
LOOSE_LIMITS = SafetyLimits(torque_nm=(2.0, 2.0, 2.0), stale_after_s=0.2, max_stale_reads=50, watchdog_s=0.2,
                            min_sin_alpha=0.3)
#: The fields of LOOSE_LIMITS an artifact must allow explicitly (outside the safe envelope), as an
#: experiment would.
LOOSE_UNSAFE = ("limits.watchdog_s", "limits.min_sin_alpha")


def fifo_permitted() -> bool:
    """Whether this process may ask for SCHED_FIFO (root or CAP_SYS_NICE), probed in a throw-away thread
    (its scheduling class dies with it)."""
    ok = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            ok.append(True)
        except (OSError, AttributeError):
            ok.append(False)

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return ok[0]
