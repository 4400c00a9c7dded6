"""The figures' shared helpers (:mod:`redpar._plotting`): the check every written figure passes, the record it
leaves in the PNG, and the mechanism drawn from the model's kinematics.

Every figure a command writes goes through :func:`redpar._plotting.save_figure`, which the suite runs strict
(tests/conftest.py): the tests that run ``verify``, ``reproduce --quick``, ``tune`` (tiny, constant and
scheduled), ``deploy`` and ``identify`` therefore fail on an incomplete figure, and each of them also reads
its folder's PNGs back (:func:`tests.figure_checks.assert_figures_checked`: written by the helper, passed).
Here: that the check finds what it should (each rule fails on a figure made to break it), the deploy and
identification writers on small inputs, and the mechanism's geometry against the link lengths.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from redpar import _plotting as pl
from redpar import model_jax as mj
from redpar.deploy.plots import plot_timing, plot_tracking
from redpar.identify.report import plot_validation
from redpar.params import RobotParams
from tests.figure_checks import assert_figures_checked

ROBOT = RobotParams.paper()
CENTROID = np.asarray(ROBOT.base_positions).mean(axis=0)


def _complete() -> tuple[object, object]:
    """A figure with everything the check asks for: two labelled lines, a legend, a title, both labels."""
    fig, ax = pl.subplots()
    ax.plot([0, 1], [0, 1], label="a")
    ax.plot([0, 1], [1, 0], label="b")
    ax.set(title="t", xlabel="x [m]", ylabel="y [m]")
    ax.legend()
    return fig, ax


def test_a_complete_figure_has_no_problems():
    fig, _ = _complete()
    assert pl.figure_problems(fig) == []


@pytest.mark.parametrize(("breaks", "expected"), [
    (lambda fig, ax: ax.set_title(""), "no title"),
    (lambda fig, ax: ax.set_xlabel(""), "no x label"),
    (lambda fig, ax: ax.set_ylabel(""), "no y label"),
    (lambda fig, ax: ax.get_legend().remove(), "2 labelled artists but no legend"),
    (lambda fig, ax: ax.plot([0, 1], [0.5, 0.5]), "1 of its 3 lines have no label"),
])
def test_each_missing_part_is_a_problem(breaks, expected):
    fig, ax = _complete()
    breaks(fig, ax)
    problems = pl.figure_problems(fig)
    assert len(problems) == 1 and expected in problems[0], problems


def test_what_counts_as_labelled_elsewhere():
    # a suptitle titles every panel; stacked panels share the bottom x label; a twin's legend and title count
    # for both; a figure legend counts for every axes; an axes without data is not checked
    fig, axes = pl.subplots(2, 1, sharex=True)
    fig.suptitle("both panels")
    for ax in axes:
        ax.plot([0, 1], [0, 1], label="a")
        ax.set_ylabel("y [m]")
    axes[1].set_xlabel("t [s]")
    assert pl.figure_problems(fig) == []
    fig, ax = pl.subplots()
    ax.plot([0, 1], [0, 1], label="left")
    ax.set(title="twins", xlabel="t [s]", ylabel="a [m]")
    twin = ax.twinx()
    twin.plot([0, 1], [1, 0], label="right")
    assert any("no y label" in p for p in pl.figure_problems(fig))  # the twin's own axis needs its label
    twin.set_ylabel("b [N]")
    h = ax.get_legend_handles_labels()[0] + twin.get_legend_handles_labels()[0]
    ax.legend(handles=h)
    assert pl.figure_problems(fig) == []
    fig, axes = pl.subplots(1, 3)
    for ax in axes[:2]:
        ax.plot([0, 1], [0, 1], label="a")
        ax.plot([0, 1], [1, 0], label="b")
        ax.set(title="p", xlabel="x [m]", ylabel="y [m]")
    axes[2].set_axis_off()
    fig.legend(*axes[0].get_legend_handles_labels())
    assert pl.figure_problems(fig) == []


def test_a_colour_bar_needs_its_label():
    fig, ax = pl.subplots()
    im = ax.pcolormesh(np.arange(9.0).reshape(3, 3))
    ax.set(title="map", xlabel="x [m]", ylabel="y [m]")
    cb = fig.colorbar(im, ax=ax)
    problems = pl.figure_problems(fig)
    assert len(problems) == 1 and "colour bar without a label" in problems[0], problems
    cb.set_label("value [N]")
    assert pl.figure_problems(fig) == []


def test_save_figure_records_its_check_in_the_png_and_strict_refuses(tmp_path: Path):
    fig, ax = _complete()
    with pl.record_figures() as rec:
        path = pl.save_figure(fig, tmp_path / "good.png")
        ax.set_xlabel("")
        with pl.strict(False):
            pl.save_figure(fig, tmp_path / "lax.png")
        with pytest.raises(pl.FigureCheckError, match="strict.png: .*no x label"):
            pl.save_figure(fig, tmp_path / "strict.png")  # the suite runs strict (conftest)
    assert pl.check_of_png(path) == "ok"
    assert "no x label" in pl.check_of_png(tmp_path / "lax.png")
    assert not (tmp_path / "strict.png").exists()
    assert [(r.path.name, bool(r.problems)) for r in rec] == [("good.png", False), ("lax.png", True)]
    fig2, ax2 = pl.subplots()
    ax2.plot([0, 1])
    fig2.savefig(tmp_path / "around.png")  # not through the helper: no record in the PNG
    assert pl.check_of_png(tmp_path / "around.png") is None
    with pytest.raises(AssertionError, match="around.png"):
        assert_figures_checked(tmp_path, ["good.png"])


@pytest.mark.parametrize("mode", [(1, 1, 1), (-1, 1, -1), (-1, -1, -1)])
def test_the_mechanism_joins_bases_elbows_and_the_end_point_with_the_links(mode):
    robot = ROBOT.replace(working_mode=mode)
    q = CENTROID + np.array([0.03, -0.02])
    pts = pl.mechanism_points(robot, q)
    assert pts.shape == (3, 3, 2)
    np.testing.assert_allclose(pts[:, 0], np.asarray(robot.base_positions), atol=0)
    np.testing.assert_allclose(pts[:, 2], np.broadcast_to(q, (3, 2)), atol=0)
    # independent of the model's code: the links' lengths, and the elbow on the side the working mode says
    l1, l2 = float(robot.proximal_length), float(robot.distal_length)
    np.testing.assert_allclose(np.linalg.norm(pts[:, 1] - pts[:, 0], axis=-1), l1, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(pts[:, 2] - pts[:, 1], axis=-1), l2, rtol=1e-12)
    theta = np.asarray(mj.inverse_kinematics(robot, q)[0])
    np.testing.assert_allclose(pl.mechanism_points(robot, q, theta=theta), pts, atol=1e-15)
    # the polyline: three arms of three joints, NaN between them
    x, y = pl.mechanism_path(pts)
    assert x.shape == y.shape == (11,) and np.isnan(x[[3, 7]]).all() and np.isnan(y[[3, 7]]).all()
    fig, ax = pl.subplots()
    line = pl.draw_mechanism(ax, robot, q)
    assert line.get_label() == f"mechanism at {pl.point_text(q)} m"
    np.testing.assert_array_equal(line.get_xdata(), x)


def test_draw_mechanism_refuses_a_pose_out_of_reach():
    from redpar.errors import UnreachablePoseError

    fig, ax = pl.subplots()
    with pytest.raises(UnreachablePoseError):
        pl.draw_mechanism(ax, ROBOT, (2.0, 2.0))


def _log(n: int = 400) -> dict[str, np.ndarray]:
    """A deploy log's columns (:func:`redpar.deploy.log.read_log`) for a run settling at the target."""
    t = np.arange(n) * 1e-3
    target = np.array([0.3, 0.1])
    q = target + np.outer(np.exp(-t / 0.05), CENTROID - target)
    theta = np.array([np.asarray(mj.inverse_kinematics(ROBOT, qq)[0]) for qq in q[::50]])
    theta = np.repeat(theta, 50, axis=0)[:n]
    rng = np.random.default_rng(0)
    log = {"t_s": t, "x": q[:, 0], "y": q[:, 1], "x_d": np.full(n, target[0]), "y_d": np.full(n, target[1]),
           "flags": np.zeros(n),
           "lateness_us": rng.gamma(2.0, 5.0, n), "compute_us": rng.gamma(3.0, 3.0, n)}
    for i in (1, 2, 3):
        log[f"tau{i}"] = 0.1 * np.sin(t * i)
        log[f"theta{i}"] = theta[:, i - 1]
    return log


def test_deploy_figures_from_a_log(tmp_path: Path):
    log = _log()
    with pl.record_figures() as rec:
        plot_timing(log, tmp_path / "timing.png")
        plot_tracking(log, (0.3, 0.1), tmp_path / "tracking.png", robot=ROBOT)
        plot_tracking(log, (0.3, 0.1), tmp_path / "tracking_no_robot.png")  # a log read without its artifact
    assert [r.problems for r in rec] == [(), (), ()]
    assert_figures_checked(tmp_path, ["timing.png", "tracking.png", "tracking_no_robot.png"])


def test_identification_figure_shows_measurement_prediction_and_residual(tmp_path: Path, monkeypatch):
    t = np.arange(3000) * 1e-3
    fit = np.ones(t.size, bool)
    fit[1000:1200] = False  # a gap the stiction rule left
    tf = t[fit]
    meas = np.column_stack([np.sin(2 * math.pi * tf), np.cos(2 * math.pi * tf)])
    pred = meas + 0.01 * np.column_stack([np.sin(9 * tf), np.cos(7 * tf)])
    samples = SimpleNamespace(t=t, fit=fit)
    validation = {"measured": meas, "predicted": pred, "r2": 0.9999, "r2_axis": [0.9999] * 2, "rms_n": 0.007,
                  "on": "validation data"}
    res = SimpleNamespace(validation=validation, validation_samples=samples, samples=samples)
    drawn = []  # the figure itself, to read what was drawn from matplotlib's objects
    save = pl.save_figure

    def keep(fig, path, **kw):
        drawn.append(fig)
        return save(fig, path, **kw)

    monkeypatch.setattr(pl, "save_figure", keep)
    with pl.record_figures() as rec:
        plot_validation(res, tmp_path / "identify_validation.png")
    assert rec[0].problems == ()
    assert_figures_checked(tmp_path, ["identify_validation.png"])
    axes = [a for a in drawn[0].axes if a.get_label() != "<colorbar>"]
    assert len(axes) == 6  # F_x, F_y, the residual (rows); the whole run, a window (columns)
    lines = axes[0].get_lines()
    assert [ln.get_label() for ln in lines[:2]] == ["measured Jᵀτ", "predicted (identified model)"]
    assert lines[0].get_linewidth() > 2 * lines[1].get_linewidth()  # wide under thin: both visible
    residual = axes[4].get_lines()[0].get_ydata()
    np.testing.assert_allclose(residual[np.isfinite(residual)], (meas - pred)[:, 0], atol=1e-15)
    assert np.isnan(residual).sum() == 1  # the gap is not bridged by a line
