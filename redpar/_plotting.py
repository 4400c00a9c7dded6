"""What every figure of redpar shares: how it is made and saved (checked), and the mechanism drawn in it.

- :func:`subplots` makes a figure without pyplot (a :class:`matplotlib.figure.Figure`, constrained layout):
  no global state, no GUI backend, nothing to close, safe from a notebook and from a thread.
- :func:`save_figure` is the one way the commands write a figure.  It checks the figure first
  (:func:`figure_problems`: every axes that draws data has a title — its own or the figure's —, an x and a
  y label — its own or that of an axes it shares the axis with —, and a legend where it draws more than
  one labelled line, or more than one line at all), records the result in the PNG's metadata (key
  :data:`CHECK_KEY`: ``"ok"`` or the problems) and, under :func:`strict`, raises
  :class:`FigureCheckError` instead of writing a figure that fails.  The test suite runs strict.
- :func:`draw_mechanism` draws the robot — the three arms from their bases through their elbows to the
  end point — at a pose, from the model's own kinematics (:func:`redpar.model_jax.inverse_kinematics`,
  :func:`~redpar.model_jax.elbow_positions`).

matplotlib (and the model, for the mechanism) is imported inside the functions that need it.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

__all__ = ["CHECK_KEY", "FigureCheckError", "SavedFigure", "check_of_png", "draw_mechanism",
           "figure_problems", "legend_outside", "mechanism_path", "mechanism_points", "point_text",
           "record_figures", "save_figure", "strict", "subplots"]

#: The PNG metadata key under which :func:`save_figure` records its check ("ok" or the problems).
CHECK_KEY = "redpar-figure-check"


class FigureCheckError(Exception):
    """A figure that :func:`figure_problems` finds incomplete, saved under :func:`strict`."""


class SavedFigure(NamedTuple):
    """One figure written by :func:`save_figure`: its path and what its check found (empty: complete)."""

    path: Path
    problems: tuple[str, ...]


_STRICT: list[bool] = []
_RECORDS: list[list[SavedFigure]] = []


@contextlib.contextmanager
def strict(on: bool = True) -> Iterator[None]:
    """Inside: :func:`save_figure` raises :class:`FigureCheckError` for a figure that fails its check."""
    _STRICT.append(bool(on))
    try:
        yield
    finally:
        _STRICT.pop()


@contextlib.contextmanager
def record_figures() -> Iterator[list[SavedFigure]]:
    """Inside: every :func:`save_figure` appends a :class:`SavedFigure` to the list this yields."""
    saved: list[SavedFigure] = []
    _RECORDS.append(saved)
    try:
        yield saved
    finally:
        _RECORDS.remove(saved)


def subplots(nrows: int = 1, ncols: int = 1, *, figsize: tuple[float, float] = (6.4, 4.8),
             layout: str | None = "constrained", **kw: Any) -> tuple[Any, Any]:
    """``(figure, axes)`` as :func:`matplotlib.pyplot.subplots` gives them (``kw``: ``sharex``, ``squeeze``,
    ``gridspec_kw``, ...), on a :class:`~matplotlib.figure.Figure` made without pyplot."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout=layout)
    return fig, fig.subplots(nrows, ncols, **kw)


def legend_outside(ax: Any, where: str = "right", *, handles: Sequence[Any] | None = None,
                   labels: Sequence[str] | None = None, ncols: int = 1, fontsize: float = 8) -> Any:
    """A legend beside (``where="right"``) or below (``"below"``, clear of the x label) the axes ``ax``,
    where it never covers a curve; ``handles``/``labels`` as :meth:`~matplotlib.axes.Axes.legend` takes
    them (default: the axes' labelled artists).  The constrained layout makes room for it."""
    if handles is None:
        handles, labels = ax.get_legend_handles_labels()
    if where == "right":
        place = {"loc": "center left", "bbox_to_anchor": (1.01, 0.5)}
    elif where == "below":  # the pad, in font sizes, clears the tick labels and the x label
        place = {"loc": "upper center", "bbox_to_anchor": (0.5, 0.0), "borderaxespad": 4.5 * 8 / fontsize}
    else:
        raise ValueError(f"where must be 'right' or 'below', got {where!r}")
    return ax.legend(handles, labels, ncols=ncols, fontsize=fontsize, frameon=False, **place)


# --------------------------------------------------------------------------- the check


def _labelled(artists: Sequence[Any]) -> list[Any]:
    return [a for a in artists if a.get_label() and not str(a.get_label()).startswith("_")]


def _has_legend(ax: Any, fig: Any) -> bool:
    return bool(fig.legends) or any(a.get_legend() is not None for a in {ax, *_twin_set(ax)})


def _twin_set(ax: Any) -> list[Any]:
    """The twins of ``ax`` (twinx/twiny: the same place in the figure, one axis shared)."""
    pos = ax.get_position().bounds
    sib = set(ax.get_shared_x_axes().get_siblings(ax)) | set(ax.get_shared_y_axes().get_siblings(ax))
    return [s for s in sib if s is not ax and np.allclose(s.get_position().bounds, pos)]


def _label_on_shared(ax: Any, axis: str) -> bool:
    shared = ax.get_shared_x_axes() if axis == "x" else ax.get_shared_y_axes()
    get = "get_xlabel" if axis == "x" else "get_ylabel"
    return any(getattr(s, get)().strip() for s in shared.get_siblings(ax))


def figure_problems(fig: Any) -> list[str]:
    """What the figure lacks (empty: nothing), read from matplotlib's own objects, one sentence each.

    Checked on every axes that is shown and draws data (colour bars excepted, whose label is checked
    instead): a title (its own, or the figure's ``suptitle``); an x label and a y label (its own, or that of
    an axes sharing that axis — stacked panels label the bottom one); a legend (its own, its twin's or the
    figure's) where it draws more than one labelled artist; and a label on every line it draws when it draws
    more than one line of two or more points (unlabelled lines cannot be told apart).
    """
    problems: list[str] = []
    suptitle = fig._suptitle.get_text().strip() if getattr(fig, "_suptitle", None) is not None else ""
    for k, ax in enumerate(fig.axes):
        if not ax.get_visible() or not ax.axison:
            continue
        name = ax.get_title().strip() or suptitle or f"axes {k}"
        if ax.get_label() == "<colorbar>":
            label = ax.get_ylabel() if ax.get_ylabel().strip() else ax.get_xlabel()
            if not label.strip():
                problems.append(f"{name!r}: colour bar without a label")
            continue
        if not ax.has_data():
            continue
        titled = [a for a in (ax, *_twin_set(ax)) if a.get_title().strip() or a.get_title(loc="left").strip()]
        if not (titled or suptitle):
            problems.append(f"axes {k}: no title (neither its own, its twin's nor the figure's)")
        for axis in ("x", "y"):
            if not _label_on_shared(ax, axis):
                problems.append(f"{name!r}: no {axis} label")
        lines = [ln for ln in ax.get_lines() if np.size(ln.get_xdata()) >= 2]
        unlabelled = [ln for ln in lines if ln not in _labelled(lines)]
        if len(lines) > 1 and unlabelled:
            problems.append(f"{name!r}: {len(unlabelled)} of its {len(lines)} lines have no label")
        drawn = _labelled([*ax.get_lines(), *ax.collections, *ax.patches])
        if len({a.get_label() for a in drawn}) > 1 and not _has_legend(ax, fig):
            problems.append(f"{name!r}: {len(drawn)} labelled artists but no legend")
    return problems


def save_figure(fig: Any, path: str | Path, *, dpi: int = 110, **savefig_kw: Any) -> Path:
    """Check ``fig`` (:func:`figure_problems`), then write it to ``path`` (PNG) with the check's result in its
    metadata (:data:`CHECK_KEY`); under :func:`strict` a figure with problems raises
    :class:`FigureCheckError` and is not written.  ``savefig_kw`` (e.g. ``bbox_inches="tight"``) go to
    :meth:`~matplotlib.figure.Figure.savefig`.  Returns the path."""
    path = Path(path)
    problems = tuple(figure_problems(fig))
    if problems and _STRICT and _STRICT[-1]:
        raise FigureCheckError(f"{path.name}: " + "; ".join(problems))
    fig.savefig(path, dpi=dpi, metadata={CHECK_KEY: "; ".join(problems) or "ok"}, **savefig_kw)
    for rec in _RECORDS:
        rec.append(SavedFigure(path, problems))
    return path


def check_of_png(path: str | Path) -> str | None:
    """The check :func:`save_figure` recorded in a PNG ("ok" or its problems); None for a PNG it did not
    write."""
    from PIL import Image

    with Image.open(path) as im:
        value = getattr(im, "text", {}).get(CHECK_KEY)
    return None if value is None else str(value)


# --------------------------------------------------------------------------- the mechanism


def mechanism_points(robot: Any, q: Sequence[float], theta: Sequence[float] | None = None) -> np.ndarray:
    """The joints of the three arms at the end point ``q`` (2,) [m]: (3, 3, 2), arm i's base A_i, elbow B_i
    and the end point C, world frame [m].  The base angles θ (3,) [rad] are those of ``robot``'s working
    mode at ``q`` (:func:`redpar.model_jax.inverse_kinematics`), or ``theta`` when given (e.g. as measured);
    raises :class:`~redpar.errors.UnreachablePoseError` for a ``q`` out of reach."""
    from . import model_jax as mj

    c = np.asarray(q, dtype=np.float64).reshape(2)
    if theta is None:
        theta = mj.inverse_kinematics(robot, c)[0]
    elbows = np.asarray(mj.elbow_positions(robot, np.asarray(theta, dtype=np.float64)))
    bases = np.asarray(robot.base_positions, dtype=np.float64)
    return np.stack([bases, elbows, np.broadcast_to(c, (3, 2))], axis=1)


def mechanism_path(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x and y [m] of one polyline through the three arms of ``points`` (3, 3, 2), NaN between arms: the
    data of the line :func:`draw_mechanism` draws (``line.set_data(*mechanism_path(p))`` moves it)."""
    pts = np.concatenate([np.asarray(points, float), np.full((3, 1, 2), np.nan)], axis=1).reshape(-1, 2)
    return pts[:-1, 0], pts[:-1, 1]


def point_text(q: Sequence[float]) -> str:
    """A point (x, y) [m] for a title or a label: ``"(0.205, 0.118)"`` (three significant digits)."""
    c = np.asarray(q, dtype=float).reshape(2)
    return f"({c[0]:.3g}, {c[1]:.3g})"


def draw_mechanism(ax: Any, robot: Any, q: Sequence[float], *, theta: Sequence[float] | None = None,
                   label: str | None = None, color: str = "0.15", alpha: float = 0.9, lw: float = 1.6,
                   zorder: float = 4.0) -> Any:
    """Draw the mechanism at the end point ``q`` (2,) [m] on ``ax``: each arm's base, elbow and the end point
    joined by its two links, joints as dots (:func:`mechanism_points`; ``theta`` as there).  One labelled
    line (default label: "mechanism at (x, y) m"), returned, so a legend has one entry for it and an
    animation moves it with :func:`mechanism_path`."""
    x, y = mechanism_path(mechanism_points(robot, q, theta))
    text = label if label is not None else f"mechanism at {point_text(q)} m"
    (line,) = ax.plot(x, y, "-o", color=color, alpha=alpha, lw=lw, ms=3.5, zorder=zorder, label=text,
                      solid_capstyle="round")
    return line
