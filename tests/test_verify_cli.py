"""`redpar verify`: files, report.json keys, exit status (0 pass, 1 a check failed, 3 bad input)."""

from __future__ import annotations

import json

import pytest

from redpar.cli import main
from redpar.errors import EXIT_CODES
from tests.figure_checks import assert_figures_checked


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("verify")
    rc = main(["verify", "--out", str(out)])
    return rc, out, json.loads((out / "report.json").read_text())


def test_verify_passes_and_writes_everything(report):
    rc, out, data = report
    assert rc == EXIT_CODES["ok"]
    for name in ("report.md", "report.json", "margins_modes.png", "certified_region.png", "redundancy.png",
                 "force_map.png", "beta_max.png"):
        assert (out / name).stat().st_size > 1000, name
    assert_figures_checked(out, ["margins_modes.png", "certified_region.png", "redundancy.png",
                                 "force_map.png", "beta_max.png"])
    assert data["all_passed"] is True
    names = {c["name"] for c in data["checks"]}
    assert {"mass_matrix_spd", "skew_symmetry", "lyapunov_eq26", "erratum_28_detected", "energy_balance",
            "friction_gain", "force_lp_vs_closed_form", "beta_max_bracket", "pd_loop_stable",
            "smc_gains_in_envelope"} <= names
    for c in data["checks"]:
        assert set(c) >= {"name", "passed", "worst_residual", "samples"} and c["samples"] > 0
    by = {c["name"]: c for c in data["checks"]}
    assert by["skew_symmetry"]["worst_residual"] < 1e-10
    assert by["lyapunov_eq26"]["worst_residual"] < 1e-10
    assert data["erratum_28_detected"] is True
    # the β limit every command reports (redpar.envelope.beta_limit): the paper's gains on the default export
    # region with the nominal N²J_m, no delay, the 100 Hz estimator; 53.5 s/m with the 0.1 margin
    b = data["beta_limit"]
    assert b["beta_max_s_per_m"] == pytest.approx([59.47, 59.47], rel=1e-3)
    assert b["beta_limit_assumptions"]["computation_delay_samples"] == 0
    assert b["beta_limit_assumptions"]["velocity_cutoff_hz"] == 100.0
    assert data["envelope"]["violations"] == []
    cr = data["certified_region"]
    assert 0.09 < cr["area_m2"] < cr["reachable_area_m2"] and cr["description"]
    assert cr["contains_paper_targets"] == {"pd": True, "smc": True}
    rows = {r["arms"]: r for r in data["redundancy"]}
    assert set(rows) == {"1-2-3", "1-2", "1-3", "2-3"}
    full = rows["1-2-3"]["certified_fraction"]
    assert all(full > rows[k]["certified_fraction"] for k in ("1-2", "1-3", "2-3"))
    md = (out / "report.md").read_text()
    for key in data["settings"]:  # every threshold is printed
        assert f"| {key} |" in md
    # the force map's minimum (its own, finer grid) is given in the report beside the table's
    tf = data["torque_feasible"]
    fm = tf["map"]
    assert fm["grid_m"] < tf["grid_m"] and fm["points"] > tf["points"]
    assert f"force_map.png (three arms: min {fm['min_N']['1-2-3']:.3f} N)" in md


def test_failing_check_exits_1(tmp_path, report):
    params = tmp_path / "p.toml"
    params.write_text("[pd]\nkp = 1.0e6\nkv = 5.0\n")  # K_p T²/m̂ ≫ 1: the sampled PD loop is unstable
    rc = main(["verify", "--out", str(tmp_path / "o"), "--params", str(params)])
    assert rc == EXIT_CODES["check_failed"]
    data = json.loads((tmp_path / "o" / "report.json").read_text())
    failed = [c["name"] for c in data["checks"] if not c["passed"]]
    assert failed == ["pd_loop_stable"]


def test_smc_gains_outside_the_envelope_fail_naming_the_gain_and_bound(tmp_path, capsys, report):
    """The [smc] table of --params beyond the β limit (β = 100 s/m > the bound 53.5 s/m) and the Λ bound:
    exit 1, the gain and its bound named on stderr and in report.md, not a False inside a PASS."""
    params = tmp_path / "p.toml"
    params.write_text("[smc]\nlam = 120.0\nk = 8.0\nbeta = 100.0\n")
    out = tmp_path / "o"
    rc = main(["verify", "--out", str(out), "--params", str(params)])
    err = capsys.readouterr().err
    assert rc == EXIT_CODES["check_failed"]
    assert "smc_gains_in_envelope" in err and "beta: β = [100, 100] s/m > (1 − 0.1)·β_max" in err
    assert "lam: Λ = [120, 120] 1/s > 100 1/s" in err
    assert len(err.strip().splitlines()) == 1
    data = json.loads((out / "report.json").read_text())
    assert [c["name"] for c in data["checks"] if not c["passed"]] == ["smc_gains_in_envelope"]
    assert data["all_passed"] is False and "**FAIL**" in (out / "report.md").read_text()


def test_bad_mode_is_a_one_line_error(tmp_path, capsys):
    rc = main(["verify", "--out", str(tmp_path), "--mode", "1,2,1"])
    assert rc == EXIT_CODES["invalid_input"]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--mode" in err[0]
