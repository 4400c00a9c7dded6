"""Every notebook runs top to bottom (nbclient, a fresh kernel) and its .ipynb pair is in sync.

Notebooks are kept as jupytext percent scripts (``notebooks/NN_name.py``, the diffable source)
paired with ``.ipynb`` files (outputs stripped).  Each must render at least one figure.
"""

from __future__ import annotations

import os
from pathlib import Path

import jupytext
import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))


def test_there_are_notebooks():
    assert len(NOTEBOOKS) >= 1


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_ipynb_pair_matches_the_script(path):
    pair = path.with_suffix(".ipynb")
    assert pair.exists(), f"{pair.name} missing: run `jupytext --to ipynb {path}`"
    src = [c.source for c in jupytext.read(path).cells if c.cell_type == "code"]
    ipy = [c.source for c in nbformat.read(pair, as_version=4).cells if c.cell_type == "code"]
    assert src == ipy, f"{pair.name} is out of sync with {path.name}: run `jupytext --sync {path}`"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes_and_renders_figures(path, tmp_path):
    nb = jupytext.read(path)
    env_backup = dict(os.environ)
    os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    os.environ["REDPAR_NOTEBOOK_OUT"] = str(tmp_path)
    os.environ.setdefault("PYTHONPATH", str(ROOT))
    try:
        client = NotebookClient(nb, timeout=600, kernel_name="python3",
                                resources={"metadata": {"path": str(tmp_path)}})
        client.execute()
    finally:
        os.environ.clear()
        os.environ.update(env_backup)
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if "image/png" in o.get("data", {})]
    assert images, f"{path.name} rendered no figure"
