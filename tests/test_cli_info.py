"""`redpar info` and the CLI's error handling."""

from __future__ import annotations

import json

import numpy as np
import pytest

from redpar.cli import main


def test_info_prints_the_table(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "smc_target" in out and "pd_target" in out and "0.3074" in out


def test_info_json(capsys):
    assert main(["info", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    cen = data["model"]["centroid"]
    assert cen["cond_j"] == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(data["model"]["smc_target"]["q_m"], [0.3, 0.1])
    assert data["robot"]["working_mode"] == [1.0, 1.0, 1.0]


def test_info_other_mode_and_params_file(tmp_path, capsys):
    f = tmp_path / "p.toml"
    f.write_text("[robot]\nend_effector_mass = 0.5\n")
    assert main(["info", "--params", str(f), "--mode=-1,-1,-1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["robot"]["working_mode"] == [-1.0, -1.0, -1.0]
    assert min(data["model"]["centroid"]["mass_eigenvalues_kg"]) == pytest.approx(0.8074, abs=1e-3)


@pytest.mark.parametrize(
    ("args", "code", "msg"),
    [
        (["info", "--mode", "1,2,3"], 3, "--mode must be"),
        (["info", "--params", "/nonexistent/x.toml"], 3, "no such parameter file"),
        (["nosuchcommand"], 2, "No such command"),
        (["info", "--bogus"], 2, "No such option"),
    ],
)
def test_bad_arguments_exit_cleanly(args, code, msg, capsys):
    assert main(args) == code
    err = capsys.readouterr().err
    assert msg in err
    assert "Traceback" not in err
