"""Checks on the figures a command wrote, read from the PNGs: each went through
:func:`redpar._plotting.save_figure` and passed its check (titles, axis labels, legends)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from redpar._plotting import check_of_png


def assert_figures_checked(folder: Path, expected: Iterable[str]) -> None:
    """Every PNG in ``folder`` records a passed check ("ok"), and every name of ``expected`` is among them."""
    pngs = {p.name: check_of_png(p) for p in Path(folder).glob("*.png")}
    missing = sorted(set(expected) - set(pngs))
    assert not missing, f"{folder}: no {missing}"
    bad = {name: check for name, check in pngs.items() if check != "ok"}
    # None: written around save_figure; any other text: the problems its check found
    assert not bad, f"{folder}: figures not written or not passed by save_figure: {bad}"
