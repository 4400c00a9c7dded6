"""Identification data: deploy logs and the CSV format in, filtered task-space samples out.

Sources
-------
- A ``redpar deploy`` / ``redpar excite`` log directory (``log.json`` + ``log.bin``,
  :func:`redpar.deploy.read_log`): ``t_s``, ``theta1..3`` (the encoder angles) and ``tau1..3`` (the
  torque the written DAC codes stand for).
  The ``SHUTDOWN`` record and anything after a safety trip are dropped; a dry-run log (no torque applied)
  is refused.  The deploy loop reads the encoders at t_k and then writes τ_k, which the amplifier holds on
  [t_k, t_k+1) (zero-order hold), so the torque acting around t_k is (τ_k−1 + τ_k)/2: that half-sample shift
  is applied to logs.
- A CSV file with exactly the header ``t,theta1,theta2,theta3,tau1,tau2,tau3`` (:data:`CSV_COLUMNS`):
  t [s] strictly increasing at 1 kHz; θ_i [rad] the actuated joint angles as read from the encoders; τ_i [N·m]
  the joint torques applied at t (no shift).

Signal processing (:func:`prepare`)
-----------------------------------
1. End point q = FK(θ) (eqs. (3)–(5), all three encoders) per sample.
2. q is filtered by a zero-phase Butterworth filter L (order 4, ``scipy.signal.butter`` + ``sosfiltfilt``: no
   phase lag, so positions, derivatives and torques stay aligned); q̇ and q̈ by central differences
   (``numpy.gradient``) of the filtered q.
3. Parallel filtering of the two sides of the model.  The measured task force is L[Jᵀ(q)τ] (J at the filtered
   pose), the same filter applied to the applied torques.  The model's terms that are smooth in the state are
   evaluated on the filtered state (L[M̂q̈] ≈ M̂ L[q̈] while M̂ varies slowly); the one that is not — the
   Coulomb term, J_iᵀ sgn(ω_i), which jumps when a joint reverses — is filtered explicitly,
   ``coulomb`` = L[J_iᵀ sgn(ω_i)], and replaces the regressor's Coulomb columns
   (:func:`redpar.identify.estimate.stack`).  Both sides then carry the same smoothing of every jump, and the
   samples around a joint's reversal can be kept.
4. The cutoff (default :data:`DEFAULT_CUTOFF_HZ` = 8 Hz).  The excitation's content lies below its highest
   harmonic (H·f₀ ≈ 1 Hz), where a 4th-order Butterworth at 8 Hz has a gain of 1 − 1e-7: no bias.  The
   encoder quantisation (Δ = 2π/(cpr·N) = 2.5e-4 rad at the joint, ≈ 45 µm at C) is noise of variance Δ²/12
   spread to 500 Hz; differentiated twice and band-limited to f_c its standard deviation in q̈ is
   ≈ (Δ_C/√12)·(2π)²·√(2 f_c⁵ / (5 f_s)) ≈ 2e-3 m/s² at 8 Hz (and grows as f_c^2.5), against accelerations
   of 0.2–1 m/s².  8 Hz keeps that noise two orders below the signal while passing the harmonics unchanged.
5. Edges: ``trim_s`` (default 0.5 s, ≈ 4/f_c, where filtfilt's edge transients have died out) are dropped at
   both ends.
6. Samples kept for the fit (the stated stiction rule): a sample is dropped when, within ±``stick_guard_s``
   (default 50 ms, ≈ 0.4/f_c, the half-width of the filter's impulse response) of it, some joint is slower
   than ``min_joint_speed`` (default 0.05 rad/s).  In the closed chain one joint can stop while the others
   move (the motion then follows the curve on which that joint is fixed); a slow joint may therefore be
   sticking, its friction anywhere in ±τ_c,i rather than τ_c,i sgn(ω_i), and the filter spreads that model
   error over its impulse response.  (On the 20 s acceptance excitation this keeps ≈ 40 % of the samples;
   dropping only the slow samples themselves, or keeping them, biases the viscous terms by 8 % and 100 %.)
   Samples within ±1/f_c of a saturated tick are dropped too: the applied torque there is not the commanded
   one.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.signal

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from .. import model_jax as mj
from ..errors import InvalidInputError
from ..params import RobotParams
from .csv_format import CSV_COLUMNS
from .regressor import chunked

__all__ = [
    "CSV_COLUMNS",
    "DEFAULT_CUTOFF_HZ",
    "DEFAULT_MIN_JOINT_SPEED",
    "DEFAULT_STICK_GUARD_S",
    "DEFAULT_TRIM_S",
    "IdentificationError",
    "Record",
    "Samples",
    "load",
    "load_csv",
    "load_log",
    "prepare",
    "write_csv",
]

#: Default low-pass cutoff of the zero-phase filter [Hz] (module docstring).
DEFAULT_CUTOFF_HZ = 8.0
#: Default edge trim [s].
DEFAULT_TRIM_S = 0.5
#: Default stiction rule: a joint slower than this may be sticking [rad/s].
DEFAULT_MIN_JOINT_SPEED = 0.05
#: Default half-width of the window dropped around a slow joint [s].
DEFAULT_STICK_GUARD_S = 0.05
#: The sampling rate the data must have [Hz] (±1 %).
SAMPLE_RATE_HZ = 1000.0
#: Late or missed samples (intervals off 1 ms by more than half a period) are resampled on the uniform
#: grid: at most this fraction of the intervals, none longer than MAX_GAP_S (a few milliseconds of
#: interpolation are far below the filter's 8 Hz time scale).
MAX_IRREGULAR = 0.05
MAX_GAP_S = 0.01

_SATURATED = 1  # redpar.deploy.safety.SATURATED
_DRY_RUN = 512  # redpar.deploy.safety.DRY_RUN
_TRIPS = 8 | 16 | 32 | 64 | 128 | 256  # redpar.deploy.safety.TRIP_MASK
_SHUTDOWN = 1024


class IdentificationError(InvalidInputError):
    """The data cannot identify the model (too short, at rest, saturated, singular, out of the region,
    malformed); the message names what is missing.  CLI exit code 3 (invalid input)."""


class Record(NamedTuple):
    """Raw samples of one source: ``t`` (n,) s, ``theta`` (n, 3) rad, ``tau`` (n, 3) N·m applied at t,
    ``saturated`` (n,) bool, ``source`` (a name for reports)."""

    t: np.ndarray
    theta: np.ndarray
    tau: np.ndarray
    saturated: np.ndarray
    source: str


class Samples(NamedTuple):
    """Filtered task-space samples of one or more records (rows concatenated).

    ``t`` (n,) s; ``q``, ``qd``, ``qdd`` (n, 2) m, m/s, m/s²; ``omega`` (n, 3) rad/s the joint rates Jq̇;
    ``force`` (n, 2) N the measured task force L[Jᵀτ]; ``coulomb`` (n, 2, 3) the filtered Coulomb columns
    L[J_iᵀ sgn(ω_i)]; ``fit`` (n,) bool the samples the stiction/saturation rule
    keeps; ``segment`` (n,) int the index of the record each row came from; ``sources``; ``cutoff_hz``,
    ``trim_s``, ``min_joint_speed``, ``stick_guard_s``; ``dropped`` counts per reason.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    omega: np.ndarray
    force: np.ndarray
    coulomb: np.ndarray
    fit: np.ndarray
    segment: np.ndarray
    sources: tuple[str, ...]
    cutoff_hz: float
    trim_s: float
    min_joint_speed: float
    stick_guard_s: float
    dropped: dict[str, int]


# --------------------------------------------------------------------------- loading


def load_log(directory: str | Path) -> Record:
    """A deploy log directory as a :class:`Record` (module docstring).  Raises IdentificationError."""
    from ..deploy.log import read_log

    d = Path(directory)
    if not d.is_dir():
        raise IdentificationError(f"{d}: no such log directory")
    log = read_log(d)
    flags = np.asarray(log["flags"], dtype=np.int64)
    keep = (flags & _SHUTDOWN) == 0
    trips = np.flatnonzero(keep & ((flags & _TRIPS) != 0))
    if trips.size:
        keep[trips[0]:] = False  # the motion after a trip is the robot coasting with zero torque
    if np.any(flags[keep] & _DRY_RUN):
        raise IdentificationError(f"{d}: a dry-run log (outputs disabled): no torque was applied")
    t = np.asarray(log["t_s"], float)[keep]
    theta = np.stack([np.asarray(log[f"theta{i}"], float)[keep] for i in (1, 2, 3)], axis=1)
    tau = np.stack([np.asarray(log[f"tau{i}"], float)[keep] for i in (1, 2, 3)], axis=1)
    # τ_k is held on [t_k, t_k+1): the torque acting around t_k is the mean of τ_k−1 and τ_k
    tau_c = tau.copy()
    tau_c[1:] = 0.5 * (tau[1:] + tau[:-1])
    sat = (flags[keep] & _SATURATED) != 0
    return _checked(Record(t, theta, tau_c, sat, str(d)))


def load_csv(path: str | Path) -> Record:
    """A CSV file (header exactly :data:`CSV_COLUMNS`) as a :class:`Record`.  Raises IdentificationError."""
    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8") as fh:
            header = next(csv.reader(fh), None)
    except FileNotFoundError as exc:
        raise IdentificationError(f"{p}: no such CSV file") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise IdentificationError(f"{p}: cannot read: {exc}") from exc
    if header is None or tuple(h.strip() for h in header) != CSV_COLUMNS:
        raise IdentificationError(
            f"{p}: the header must be exactly {','.join(CSV_COLUMNS)}, got {','.join(header or [])!r}")
    try:
        data = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2, dtype=float)
    except ValueError as exc:
        raise IdentificationError(f"{p}: not numeric CSV data: {exc}") from exc
    if data.shape[1] != len(CSV_COLUMNS) or data.shape[0] == 0:
        raise IdentificationError(f"{p}: expected rows of {len(CSV_COLUMNS)} numbers, got shape {data.shape}")
    bad = ~np.all(np.isfinite(data), axis=1)
    if bad.any():
        raise IdentificationError(f"{p}: non-finite values in row {int(np.flatnonzero(bad)[0]) + 2}")
    return _checked(Record(data[:, 0], data[:, 1:4], data[:, 4:7], np.zeros(len(data), bool), str(p)))


def write_csv(path: str | Path, record: Record) -> Path:
    """Write ``record`` in the CSV format (for data exchange with other rigs)."""
    p = Path(path)
    arr = np.column_stack([record.t, record.theta, record.tau])
    np.savetxt(p, arr, delimiter=",", header=",".join(CSV_COLUMNS), comments="", fmt="%.10g")
    return p


def load(path: str | Path) -> Record:
    """A log directory or a CSV file, by what ``path`` is."""
    p = Path(path)
    return load_log(p) if p.is_dir() else load_csv(p)


def _checked(rec: Record) -> Record:
    t = rec.t
    if t.size < 3:
        raise IdentificationError(f"{rec.source}: too short: {t.size} samples")
    dt = np.diff(t)
    if not np.all(dt > 0):
        raise IdentificationError(f"{rec.source}: time stamps must increase strictly "
                                  f"(row {int(np.flatnonzero(dt <= 0)[0]) + 1})")
    period = 1.0 / SAMPLE_RATE_HZ
    med = float(np.median(dt))
    if abs(med - period) > 0.01 * period:
        raise IdentificationError(f"{rec.source}: sampled at {1.0 / med:.4g} Hz; the data must be at "
                                  f"{SAMPLE_RATE_HZ:g} Hz")
    irregular = np.abs(dt - period) > 0.5 * period
    if irregular.mean() > MAX_IRREGULAR or dt.max() > MAX_GAP_S:
        raise IdentificationError(
            f"{rec.source}: {int(irregular.sum())} of {dt.size} sampling intervals deviate from 1 ms by more "
            f"than half a period, the longest {dt.max() * 1e3:.3g} ms (missed deadlines?); at most "
            f"{100 * MAX_IRREGULAR:g} % and {MAX_GAP_S * 1e3:g} ms can be resampled")
    if irregular.any():  # late ticks: resample on the uniform grid (linear interpolation)
        grid = t[0] + period * np.arange(int(round((t[-1] - t[0]) / period)) + 1)
        theta = np.column_stack([np.interp(grid, t, rec.theta[:, i]) for i in range(3)])
        tau = np.column_stack([np.interp(grid, t, rec.tau[:, i]) for i in range(3)])
        sat = np.interp(grid, t, rec.saturated.astype(float)) > 0
        rec = Record(grid, theta, tau, sat, rec.source)
    return rec


# --------------------------------------------------------------------------- processing


_FK: dict[str, Any] = {}


def _fk_batch(robot: RobotParams, theta: np.ndarray) -> np.ndarray:
    fn = _FK.get("fk")
    if fn is None:
        fn = _FK["fk"] = jax.jit(jax.vmap(lambda r, th: mj.forward_kinematics(r, th), in_axes=(None, 0)))
    return chunked(lambda th: fn(robot, th), theta)


def _jacobians(robot: RobotParams, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """J (n, 3, 2) and the validity margins min_i |sin α_i|, σ_min(U) (n, 2) at the poses ``q``."""
    fn = _FK.get("jac")
    if fn is None:
        def one(r: RobotParams, qq: Any) -> Any:
            m = mj.singularity_margins(r, qq)
            ok = mj.reachable(r, qq)
            return (mj.jacobian_active(r, qq),
                    jnp.where(ok, jnp.stack([jnp.min(m.sin_alpha), m.sigma_min_u]), 0.0))
        fn = _FK["jac"] = jax.jit(jax.vmap(one, in_axes=(None, 0)))
    both = chunked(lambda x: jnp.concatenate([a.reshape(a.shape[0], -1) for a in fn(robot, x)], axis=1), q)
    return both[:, :6].reshape(-1, 3, 2), both[:, 6:]


def prepare(records: list[Record], robot: RobotParams, cutoff_hz: float = DEFAULT_CUTOFF_HZ,
            trim_s: float = DEFAULT_TRIM_S, min_joint_speed: float = DEFAULT_MIN_JOINT_SPEED,
            stick_guard_s: float = DEFAULT_STICK_GUARD_S, min_margin: float = 0.1,
            min_duration_s: float = 2.0) -> Samples:
    """Filter, differentiate, trim and select the samples of ``records`` (module docstring).

    Raises :class:`IdentificationError` when a record is shorter than ``min_duration_s`` after trimming,
    leaves the singularity-free region (min_i |sin α_i| or σ_min(U) below ``min_margin``, or unreachable), or
    when no sample passes the stiction/saturation rule.
    """
    if not (0.0 < cutoff_hz < 0.5 * SAMPLE_RATE_HZ):
        raise IdentificationError(f"cutoff_hz must be in (0, {0.5 * SAMPLE_RATE_HZ:g}) Hz, got {cutoff_hz}")
    for name, v in (("trim_s", trim_s), ("min_joint_speed", min_joint_speed),
                    ("stick_guard_s", stick_guard_s)):
        if not (v >= 0 and math.isfinite(v)):
            raise IdentificationError(f"{name} must be a finite number >= 0, got {v}")
    if not records:
        raise IdentificationError("no data: give at least one log or CSV file")
    sos = scipy.signal.butter(4, cutoff_hz, fs=SAMPLE_RATE_HZ, output="sos")
    h = 1.0 / SAMPLE_RATE_HZ
    n_trim = int(round(trim_s * SAMPLE_RATE_HZ))
    n_guard = int(math.ceil(SAMPLE_RATE_HZ / cutoff_hz))
    keys = ("t", "q", "qd", "qdd", "omega", "force", "coulomb", "fit", "seg")
    parts: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    dropped = {"stiction": 0, "saturation": 0}
    for k, rec in enumerate(records):
        n = rec.t.size
        if n - 2 * n_trim < min_duration_s * SAMPLE_RATE_HZ:
            raise IdentificationError(
                f"{rec.source}: too short: {n / SAMPLE_RATE_HZ:.3g} s; need at least "
                f"{min_duration_s + 2 * trim_s:.3g} s ({min_duration_s:g} s after trimming {trim_s:g} s at "
                f"each end)")
        q_raw = _fk_batch(robot, rec.theta)
        if not np.all(np.isfinite(q_raw)):
            raise IdentificationError(f"{rec.source}: the encoder angles give no end point "
                                      "(collinear elbows)")
        padlen = min(3 * n_guard, n - 1)
        q = scipy.signal.sosfiltfilt(sos, q_raw, axis=0, padlen=padlen)
        qd = np.gradient(q, h, axis=0)
        qdd = np.gradient(qd, h, axis=0)
        jac, marg = _jacobians(robot, q)
        omega = np.einsum("nij,nj->ni", jac, qd)
        force = scipy.signal.sosfiltfilt(sos, np.einsum("nij,ni->nj", jac, rec.tau), axis=0, padlen=padlen)
        coulomb = scipy.signal.sosfiltfilt(sos, jac * np.sign(omega)[:, :, None], axis=0,
                                           padlen=padlen).transpose(0, 2, 1)  # (n, 2, 3)
        n_stick = int(round(stick_guard_s * SAMPLE_RATE_HZ))
        slow = np.any(np.abs(omega) < min_joint_speed, axis=1).astype(float)
        rest = np.convolve(slow, np.ones(2 * n_stick + 1), mode="same") > 0
        sat = np.convolve(rec.saturated.astype(float), np.ones(2 * n_guard + 1), mode="same") > 0
        sl = slice(n_trim, n - n_trim)
        q, qd, qdd, omega, force, coulomb, jac, marg = (v[sl] for v in (q, qd, qdd, omega, force, coulomb,
                                                                         jac, marg))
        rest, sat = rest[sl], sat[sl]
        bad = np.flatnonzero((marg[:, 0] < min_margin) | (marg[:, 1] < min_margin))
        if bad.size:
            i = int(bad[0])
            raise IdentificationError(
                f"{rec.source}: out of the region: {bad.size} samples (first at t = {rec.t[sl][i]:.3f} s, "
                f"q = ({q[i, 0]:.4f}, {q[i, 1]:.4f}) m) are unreachable or within the singularity margin "
                f"(min|sin α| or σ_min(U) < {min_margin:g})")
        fit = ~rest & ~sat
        dropped["stiction"] += int(np.sum(rest))
        dropped["saturation"] += int(np.sum(~rest & sat))
        for key, v in (("t", rec.t[sl]), ("q", q), ("qd", qd), ("qdd", qdd), ("omega", omega),
                       ("force", force), ("coulomb", coulomb), ("fit", fit), ("seg", np.full(q.shape[0], k))):
            parts[key].append(v)
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return Samples(cat["t"], cat["q"], cat["qd"], cat["qdd"], cat["omega"], cat["force"], cat["coulomb"],
                   cat["fit"],
                   cat["seg"], tuple(r.source for r in records), float(cutoff_hz), float(trim_s),
                   float(min_joint_speed), float(stick_guard_s), dropped)
