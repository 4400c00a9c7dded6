"""The motion profiles a task is made of, in closed form (NumPy, vectorised over time).

Every function returns ``(q, qd, qdd)``: positions (n, 2) [m], velocities (n, 2) [m/s] and accelerations
(n, 2) [m/s²] in the world frame, at local times ``tau`` (n,) [s] measured from the start of the piece and
clamped into [0, duration] (so a sample past the end holds the end at rest).

Minimum-jerk move (Flash & Hogan 1985) from p0 to p1 in T seconds, u = τ/T::

    q(τ) = p0 + (p1 − p0)·s(u),   s(u) = 10u³ − 15u⁴ + 6u⁵
    q̇(τ) = (p1 − p0)·s'(u)/T,     s'(u) = 30u²(1 − u)²           peak 1.875·d/T at u = ½
    q̈(τ) = (p1 − p0)·s''(u)/T²,   s''(u) = 60u(1 − u)(1 − 2u)     peak (10/√3)·d/T² at u = ½ ∓ √3/6

so velocity and acceleration vanish at both ends (d = ‖p1 − p0‖).  Given a peak speed v instead of T, the
duration is T = 1.875·d/v (:func:`move_duration`).

Periodic paths p(φ) of phase φ ∈ [0, 2π·n] (n repetitions), centre c, size r, rotated by the direction
angle δ, and σ = −1 for clockwise (+1 otherwise):

- ``circle``: p = c + r·(cos(δ + σφ), sin(δ + σφ)); speed r·φ̇.
- ``line``: p = c − r·cos φ·(cos δ, sin δ): back and forth between the two ends c ∓ r·(cos δ, sin δ), from
  the first end c − r·(cos δ, sin δ); peak speed r·φ̇ at the centre.
- ``figure8``: the lemniscate of Gerono, p = c + R(δ)·(r sin φ, σ·(r/2)·sin 2φ): two lobes, 2r long along δ
  and r wide across, crossing at c (its first point), peak speed √2·r·φ̇ at the crossing.

The phase runs at ω = 2π/P (P the period) with a smooth ramp in and out (:func:`phase_profile`): over the
first T_r seconds the phase rate rises as φ̇ = ω·s(τ/T_r) and over the last T_r it falls symmetrically, so
φ̇ and φ̈ are continuous and zero at both ends (the path starts and ends at rest without a jump in
acceleration).  Each ramp covers ω·T_r/2 of phase (∫₀¹ s = ½), so the path of n repetitions lasts
n·P + T_r and ends where it began.  Then q = p(φ), q̇ = p'(φ)·φ̇, q̈ = p''(φ)·φ̇² + p'(φ)·φ̈.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "MIN_JERK_PEAK_ACCEL",
    "MIN_JERK_PEAK_SPEED",
    "PATH_KINDS",
    "hold",
    "min_jerk",
    "move_duration",
    "path_motion",
    "path_point",
    "phase_profile",
]

#: Peak of s'(u) for the minimum-jerk profile: peak speed = 1.875·d/T (at u = ½).
MIN_JERK_PEAK_SPEED = 1.875
#: Peak of |s''(u)|: peak acceleration = (10/√3)·d/T² (at u = ½ ∓ √3/6).
MIN_JERK_PEAK_ACCEL = 10.0 / math.sqrt(3.0)
#: The periodic paths.
PATH_KINDS = ("circle", "line", "figure8")

Triple = tuple[np.ndarray, np.ndarray, np.ndarray]


def _s(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """s(u), s'(u), s''(u) of the minimum-jerk polynomial (Horner form: exact 0 and 1 at u = 0 and 1)."""
    s = u**3 * (10.0 + u * (-15.0 + 6.0 * u))
    w = u * (1.0 - u)
    return s, 30.0 * w * w, 60.0 * w * (1.0 - 2.0 * u)


def move_duration(distance: float, peak_speed: float) -> float:
    """The duration T [s] of a minimum-jerk move of ``distance`` [m] whose peak speed is ``peak_speed``
    [m/s]: T = 1.875·d/v."""
    return MIN_JERK_PEAK_SPEED * float(distance) / float(peak_speed)


def min_jerk(p0: Any, p1: Any, duration: float, tau: Any) -> Triple:
    """The minimum-jerk move from ``p0`` to ``p1`` (2,) [m] in ``duration`` > 0 [s] at local times ``tau``
    (n,) [s] (module docstring)."""
    p0 = np.asarray(p0, dtype=np.float64)
    d = np.asarray(p1, dtype=np.float64) - p0
    u = np.clip(np.asarray(tau, dtype=np.float64) / duration, 0.0, 1.0)
    s, s1, s2 = _s(u)
    return (p0 + s[:, None] * d, (s1 / duration)[:, None] * d, (s2 / duration**2)[:, None] * d)


def hold(p: Any, n: int) -> Triple:
    """``n`` samples at rest at ``p`` (2,) [m]."""
    q = np.broadcast_to(np.asarray(p, dtype=np.float64), (n, 2)).copy()
    return q, np.zeros((n, 2)), np.zeros((n, 2))


def phase_profile(omega: float, ramp: float, total_phase: float, tau: Any) -> Triple:
    """(φ, φ̇, φ̈) (n,) each [rad, rad/s, rad/s²] of the ramped phase (module docstring): steady rate
    ``omega``, ramps of ``ramp`` seconds (0 < ramp ≤ total_phase/omega) at both ends, ``total_phase`` in
    all; the profile lasts total_phase/omega + ramp seconds."""
    duration = total_phase / omega + ramp
    tau = np.clip(np.asarray(tau, dtype=np.float64), 0.0, duration)
    phi = omega * (tau - 0.5 * ramp)
    rate = np.full_like(tau, omega)
    acc = np.zeros_like(tau)
    for end in (False, True):
        u = (duration - tau if end else tau) / ramp
        sel = u < 1.0
        uu = u[sel]
        big_s = uu**4 * (2.5 + uu * (-3.0 + uu))  # ∫₀ᵘ s
        s, s1, _ = _s(uu)
        phi[sel] = total_phase - omega * ramp * big_s if end else omega * ramp * big_s
        rate[sel] = omega * s
        acc[sel] = (-1.0 if end else 1.0) * omega / ramp * s1
    return phi, rate, acc


def _pair(x: np.ndarray, y: np.ndarray, c: float = 1.0, s: float = 0.0) -> np.ndarray:
    """(n, 2) rows (x, y) turned by the angle whose cosine and sine are c, s."""
    out = np.empty((len(x), 2))
    if s == 0.0 and c == 1.0:
        out[:, 0], out[:, 1] = x, y
    else:
        out[:, 0] = c * x - s * y
        out[:, 1] = s * x + c * y
    return out


def path_point(kind: str, centre: Any, radius: float, direction_deg: float, clockwise: bool,
               phi: Any) -> Triple:
    """p(φ), p'(φ), p''(φ) (n, 2) each [m, m/rad, m/rad²] of the path ``kind`` (module docstring) at
    phases ``phi`` (n,) [rad]."""
    phi = np.asarray(phi, dtype=np.float64)
    sig = -1.0 if clockwise else 1.0
    r = float(radius)
    cx, cy = (float(v) for v in centre)
    if kind == "circle":
        a = math.radians(direction_deg) + sig * phi
        x, y = r * np.cos(a), r * np.sin(a)
        return _pair(cx + x, cy + y), _pair(-sig * y, sig * x), _pair(-x, -y)
    c, s = math.cos(math.radians(direction_deg)), math.sin(math.radians(direction_deg))
    cphi, sphi = np.cos(phi), np.sin(phi)
    if kind == "line":  # along (c, s) only
        x, d1, d2 = -r * cphi, r * sphi, r * cphi
        return _pair(cx + c * x, cy + s * x), _pair(c * d1, s * d1), _pair(c * d2, s * d2)
    if kind == "figure8":
        s2, c2 = 2.0 * sphi * cphi, cphi * cphi - sphi * sphi
        p = _pair(r * sphi, sig * 0.5 * r * s2, c, s)
        p[:, 0] += cx
        p[:, 1] += cy
        return p, _pair(r * cphi, sig * r * c2, c, s), _pair(-r * sphi, -2.0 * sig * r * s2, c, s)
    raise ValueError(f"unknown path kind {kind!r}")


def path_motion(kind: str, centre: Any, radius: float, direction_deg: float, clockwise: bool,
                period: float, repetitions: int, ramp: float, tau: Any) -> Triple:
    """The path ``kind`` run ``repetitions`` times at ``period`` [s] per repetition with ramps of ``ramp``
    [s], at local times ``tau`` (n,) [s] (module docstring)."""
    omega = 2.0 * math.pi / period
    phi, rate, acc = phase_profile(omega, ramp, 2.0 * math.pi * repetitions, tau)
    p, d1, d2 = path_point(kind, centre, radius, direction_deg, clockwise, phi)
    d2 *= (rate * rate)[:, None]
    d2 += d1 * acc[:, None]
    d1 *= rate[:, None]
    return p, d1, d2
