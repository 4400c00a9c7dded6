"""State estimation from the encoders: counts → joint angles → end point (FK) → velocity (see docs/model.md).

- :class:`EncoderDecoder`: the s626 counters are 24-bit and wrap around; each reading is unwrapped against
  the previous one (the difference taken modulo 2²⁴ into [−2²³, 2²³)), accumulated, and converted with the
  drive calibration: θ_i = home_offset_i + encoder_sign_i · 2π/(cpr·N) · n_i, n_i the counts since the
  counter was preloaded (at the home pose, where θ_i = home_offset_i).
- Position: forward kinematics (the circumcentre of the elbows, eqs. (3)–(5)) in
  :meth:`redpar.deploy.model_np.ScalarModel.forward_kinematics`, whose closure residual max_i |‖C − B_i‖ −
  l2| is the encoder-consistency signal.
- :class:`VelocityFilter`: velocity by a *filtered difference* of the FK positions (not least squares
  through J), the same estimator as the simulation's (:func:`redpar.sim.estimator_update`): the first-order
  low-pass v_k = a v_{k−1} + (1 − a)(q_k − q_{k−1})/Δt_k,  a = exp(−2π f_c Δt_k),  started with q_{−1} =
  q_0, v_{−1} = 0. In simulation Δt_k is the period T; the loop passes the measured time between the two
  samples (≈ T), so that a late sample does not read as a velocity spike.  The test suite checks it against
  the sim's to 1e-12.
- Quantisation follows the sim's mid-count convention: a counter value n reads θ = h + sign·Δ·n, Δ =
  2π/(cpr·N).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..errors import InvalidInputError
from ..params import DriveParams

__all__ = ["COUNTER_BITS", "EncoderDecoder", "VelocityFilter", "unwrap_delta"]

#: Width of the s626 encoder counters.
COUNTER_BITS = 24


def unwrap_delta(raw: int, prev: int, bits: int = COUNTER_BITS) -> int:
    """Signed difference raw − prev of two ``bits``-wide counter readings, in [−2^(bits−1), 2^(bits−1))."""
    half = 1 << (bits - 1)
    return ((raw - prev + half) & ((1 << bits) - 1)) - half


class EncoderDecoder:
    """Unwraps the three counters and converts them to joint angles θ_i [rad] (mutable, per run).

    Args:
        drive: the calibration (``gear_ratio``, ``encoder_cpr``, ``home_offset``, ``encoder_sign``).
        preload: the value the counters were loaded with at the home pose (default 0).
        bits: counter width (24 on the s626).
    """

    def __init__(
        self, drive: DriveParams, preload: Sequence[int] = (0, 0, 0), bits: int = COUNTER_BITS
    ) -> None:
        if len(preload) != 3:
            raise InvalidInputError(f"preload: expected 3 counter values, got {len(preload)}")
        self.bits = int(bits)
        self.half = 1 << (self.bits - 1)
        self.mask = (1 << self.bits) - 1
        rpc = float(drive.rad_per_count)
        sign = np.asarray(drive.encoder_sign, float)
        self.scale = tuple(float(s) * rpc for s in sign)
        self.offset = tuple(float(v) for v in np.asarray(drive.home_offset, float))
        self.preload = tuple(int(v) & self.mask for v in preload)
        self.reset()

    def reset(self) -> None:
        """Forget the history: the next reading is unwrapped against the preload value."""
        self.prev = list(self.preload)
        self.count = [0, 0, 0]

    def update(self, r1: int, r2: int, r3: int) -> tuple[float, float, float]:
        """Unwrap the raw readings and return (θ1, θ2, θ3) [rad]."""
        half, mask, prev, cnt = self.half, self.mask, self.prev, self.count
        cnt[0] += ((r1 - prev[0] + half) & mask) - half
        cnt[1] += ((r2 - prev[1] + half) & mask) - half
        cnt[2] += ((r3 - prev[2] + half) & mask) - half
        prev[0] = r1
        prev[1] = r2
        prev[2] = r3
        sc, of = self.scale, self.offset
        return of[0] + sc[0] * cnt[0], of[1] + sc[1] * cnt[1], of[2] + sc[2] * cnt[2]

    def counts_for_angles(self, theta: Sequence[float]) -> tuple[int, int, int]:
        """The raw (wrapped) readings that a perfect encoder shows at joint angles ``theta`` (mid-count
        rounding, as :func:`redpar.sim.encoder_counts`): the inverse of :meth:`update`, used by the
        simulated board."""
        out = []
        for i in range(3):
            n = round((float(theta[i]) - self.offset[i]) / self.scale[i])
            out.append((self.preload[i] + n) & self.mask)
        return out[0], out[1], out[2]


class VelocityFilter:
    """Filtered difference of positions, v_k = a v_{k−1} + (1 − a)(q_k − q_{k−1})/Δt, a = exp(−2π f_c Δt).

    Args:
        cutoff_hz: the bandwidth f_c [Hz] (``math.inf``: the plain backward difference, a = 0).
    """

    def __init__(self, cutoff_hz: float) -> None:
        if not (cutoff_hz > 0.0):
            raise InvalidInputError(f"velocity filter cutoff must be > 0 Hz, got {cutoff_hz}")
        self.cutoff_hz = float(cutoff_hz)
        #: 2π f_c [rad/s]
        self.omega = 2.0 * math.pi * self.cutoff_hz
        self.reset()

    def reset(self) -> None:
        self.primed = False
        self.x = 0.0
        self.y = 0.0
        self.vx = 0.0
        self.vy = 0.0
        self._dt_cached = -1.0
        self._a = 0.0

    def update(self, x: float, y: float, dt: float) -> tuple[float, float]:
        """Feed the position (x, y) [m] sampled ``dt`` [s] after the previous one; return (v_x, v_y) [m/s].

        The first sample only primes the filter (velocity 0)."""
        if not self.primed or dt <= 0.0:
            self.primed = True
            self.x = x
            self.y = y
            return self.vx, self.vy
        if dt != self._dt_cached:
            self._dt_cached = dt
            self._a = math.exp(-self.omega * dt)  # an infinite cutoff (no filtering): exp(−∞) = 0 exactly
        a = self._a
        b = (1.0 - a) / dt
        self.vx = a * self.vx + b * (x - self.x)
        self.vy = a * self.vy + b * (y - self.y)
        self.x = x
        self.y = y
        return self.vx, self.vy
