"""The two steps of the identification loop as library functions: :func:`excite` and :func:`identify`.

- :func:`excite` designs an excitation about the start pose, builds the safety envelope (an artifact: the
  robot model, the drive calibration, the limits and the certified region), and runs the
  :class:`~redpar.identify.tracking.TrackingController` through the deploy runner
  (:func:`redpar.deploy.runner.deploy`: the same loop, watchdog, guards, run lock and log as ``redpar
  deploy``), then writes ``excitation.json`` next to the log.
- :func:`identify` loads logs / CSV files, prepares the samples, checks identifiability, estimates (weighted
  least squares and the constrained cvxpy problem), and validates on held-out data.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .._cli_common import write_json
from ..params import DriveParams, FrictionParams, RobotParams
from . import data as dat
from . import estimate as est
from . import regressor as reg
from .excitation import ExcitationSpec, design

__all__ = ["IdentificationResult", "Prior", "excite", "identify"]


class Prior(NamedTuple):
    """The parameter set the identification starts from (and keeps where it does not estimate)."""

    robot: RobotParams
    drive: DriveParams
    friction: FrictionParams

    @classmethod
    def from_sections(cls, sections: Mapping[str, Any]) -> Prior:
        """From the tables of a parameter file (:func:`redpar.params.load_toml`); defaults for missing
        ones."""
        return cls(sections.get("robot", RobotParams.paper()), sections.get("drive", DriveParams()),
                   sections.get("friction", FrictionParams()))

    @property
    def pi(self) -> np.ndarray:
        """The standard parameter vector (28,)."""
        return reg.standard_parameters(self.robot, self.drive, self.friction)


#: The certified regions computed so far, per robot (the certification is the same for every run of a robot).
_REGIONS: dict[str, Any] = {}


def excite(prior: Prior, out: str | Path, spec: ExcitationSpec = ExcitationSpec(), board: Any = None,
           start: tuple[float, float] | None = None, clock: Any = None, realtime: bool = False,
           plots: bool = True, truth: Prior | None = None, lock: Any = None) -> dict[str, Any]:
    """Design and run an excitation; write the deploy log, ``summary.json`` and ``excitation.json`` into
    ``out``.  Returns the run's summary with ``excitation`` (the design) added.

    Args:
        prior: the model the tracker's feedforward uses (and the drive calibration, the robot geometry).
        board: a configured-or-not :class:`~redpar.deploy.board.Board` (default: a
            :class:`~redpar.deploy.sim_board.SimBoard` of ``truth`` starting at rest at ``start``).
        start: the start and end pose [m] (default: the base centroid).
        truth: the simulated plant (``None``: the prior itself); recorded in ``excitation.json``.
    """
    from .. import _progress, _signals
    from ..deploy.artifact import build_rig, rig_run
    from ..deploy.loop import LoopConfig
    from ..deploy.region import certified_cells
    from ..deploy.runlock import RunLock
    from ..deploy.runner import deploy
    from .tracking import TrackingController

    robot = prior.robot
    centre = tuple(np.asarray(robot.base_positions, float).mean(axis=0).tolist()) if start is None else start
    steps = _progress.Steps()  # stage lines on stderr, inside a command
    steps.next("the certified region and the tracking controller's artifact")
    key = json.dumps(robot.to_dict(), sort_keys=True)
    region = _REGIONS.get(key)
    if region is None:
        region = _REGIONS[key] = certified_cells(robot)
    rig, warns = build_rig(robot, prior.drive, region=region, source="excite")  # the rig alone: no SMC
    art = rig_run(rig, (float(centre[0]), float(centre[1])), warnings=warns)
    steps.next(f"designing the excitation ({spec.harmonics} harmonics of {spec.base_hz:g} Hz, the smallest "
               "condition number of the regressor)")
    exc = design(robot, prior.pi, (float(centre[0]), float(centre[1])), region, art.limits.task_speed_m_s,
                 min(art.limits.torque_nm), spec)
    ctrl = TrackingController(art, exc, prior.friction)
    if board is None:
        from ..deploy.sim_board import SimBoard

        t = prior if truth is None else truth
        board = SimBoard(q0=centre, robot=t.robot, friction=t.friction, drive=t.drive, clock=clock)
    steps.next(f"the excitation run: {spec.duration_s:g} s at 1 kHz on {getattr(board, 'name', 'the board')}")
    cfg = LoopConfig(duration_s=spec.duration_s, realtime=realtime, handle_signals=clock is None)
    out = Path(out)
    # as `redpar deploy`: the folder's run lock before the board is opened, and a signal during the board's
    # configuration zeroes it and stops the run at its first tick (recorded in summary.json)
    own = lock is None
    lock = RunLock(out).acquire() if own else lock
    try:
        if not board.configured:
            try:
                with _signals.live_outputs(board.zero_outputs):
                    board.configure(art)  # a missing library or device fails here, before anything is logged
            except BaseException:
                if own:
                    lock.discard()  # nothing was written: leave the folder as it was
                raise
        summary = deploy(art, board, cfg, out_dir=out, clock=clock, plots=plots, controller=ctrl, lock=lock)
    finally:
        if own:
            lock.release()
    steps.close()
    doc = {"excitation": exc.to_dict(), "spec": {k: getattr(spec, k) for k in spec.__dataclass_fields__},
           "prior": _sections(prior), "board": getattr(board, "name", "?"),
           "tracking_gains": {"kp_n_m": ctrl.kp, "kv_n_s_m": ctrl.kv},
           "max_tracking_error_m": None}
    if truth is not None:
        doc["sim_truth"] = _sections(truth)
    try:
        from ..deploy.log import read_log

        log = read_log(out)
        doc["max_tracking_error_m"] = float(np.nanmax(np.hypot(log["s1"], log["s2"])))
    except Exception:  # noqa: BLE001 - the summary already tells why a run has no usable log
        pass
    write_json(out / "excitation.json", doc)
    summary["excitation"] = doc
    return summary


def _sections(p: Prior) -> dict[str, Any]:
    return {"robot": p.robot.to_dict(), "drive": p.drive.to_dict(), "friction": p.friction.to_dict()}


class IdentificationResult(NamedTuple):
    """What :func:`identify` found (every array NumPy).

    ``wls`` and ``constrained``: the two :class:`~redpar.identify.estimate.Estimate`; ``chosen`` the one
    written (the constrained, physically consistent one); ``links_free``: the diagnostic with the links free
    within ``link_prior_rel`` of the prior and the pseudo-inertia LMI; ``params`` (robot, drive, friction) of
    the chosen one;
    ``base``: :class:`~redpar.identify.regressor.BaseParameters` of the full regressor on the fitted data;
    ``samples`` / ``validation_samples``; ``validation``: R², RMS on the validation data (the fitted data's
    own if none), with ``r2_all_samples`` (every trimmed sample, the stiction rule not applied);
    ``prior``; ``timings_s``.
    """

    wls: est.Estimate
    constrained: est.Estimate
    chosen: est.Estimate
    links_free: est.Estimate
    params: tuple[RobotParams, DriveParams, FrictionParams]
    base: reg.BaseParameters
    samples: dat.Samples
    validation_samples: dat.Samples | None
    validation: dict[str, Any]
    prior: Prior
    timings_s: dict[str, float]


def identify(sources: Sequence[str | Path | dat.Record], prior: Prior,
             validate: Sequence[str | Path | dat.Record] = (), cutoff_hz: float = dat.DEFAULT_CUTOFF_HZ,
             min_joint_speed: float = dat.DEFAULT_MIN_JOINT_SPEED, free: tuple[str, ...] = est.DEFAULT_FREE,
             link_prior_rel: float = 0.1) -> IdentificationResult:
    """Identify ``free`` from ``sources`` (log directories, CSV files or
    :class:`~redpar.identify.data.Record`) about ``prior`` (module docstring).  Raises
    :class:`~redpar.identify.data.IdentificationError`."""
    t0 = time.perf_counter()
    recs = [s if isinstance(s, dat.Record) else dat.load(s) for s in sources]
    samples = dat.prepare(recs, prior.robot, cutoff_hz=cutoff_hz, min_joint_speed=min_joint_speed)
    t1 = time.perf_counter()
    y, force = est.stack(samples, prior.robot)
    pi0 = prior.pi
    base = reg.base_parameters(y.reshape(-1, reg.N_PARAMS), scale=est._scales(pi0, list(range(reg.N_PARAMS))))
    lags = est.hac_lags(samples.cutoff_hz, dat.SAMPLE_RATE_HZ)  # σ: the Newey–West sandwich (estimate.py)
    index = est.sample_index(samples, lags=lags)
    wls = est.least_squares(y, force, pi0, free, index=index, lags=lags)
    con = est.constrained(y, force, pi0, free, weights=wls.weights, index=index, lags=lags)
    links = est.constrained(y, force, pi0, free, link_prior_rel=link_prior_rel, weights=wls.weights,
                            index=index, lags=lags)
    t2 = time.perf_counter()
    params = reg.to_params(con.pi, prior.robot, prior.drive, prior.friction)
    vsamples = None
    if validate:
        vrecs = [s if isinstance(s, dat.Record) else dat.load(s) for s in validate]
        vsamples = dat.prepare(vrecs, prior.robot, cutoff_hz=cutoff_hz, min_joint_speed=min_joint_speed)
        yv, fv = est.stack(vsamples, prior.robot)
        everything = np.ones(vsamples.t.size, dtype=bool)
        ya, fa = est.stack(vsamples, prior.robot, rows=everything)
    else:
        yv, fv = y, force
        everything = np.ones(samples.t.size, dtype=bool)
        ya, fa = est.stack(samples, prior.robot, rows=everything)
    val = est.validate(yv, fv, con.pi)
    val_all = est.validate(ya, fa, con.pi)
    val["r2_all_samples"] = val_all["r2"]
    val["rms_all_samples_n"] = val_all["rms_n"]
    val["on"] = "validation data" if validate else "the identification data (no --validate given)"
    val["prior_r2"] = est.validate(yv, fv, pi0)["r2"]
    t3 = time.perf_counter()
    timings = {"load_prepare": t1 - t0, "estimate": t2 - t1, "validate": t3 - t2, "total": t3 - t0}
    return IdentificationResult(wls, con, con, links, params, base, samples, vsamples, val, prior, timings)
