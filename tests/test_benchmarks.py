"""The benchmark harness itself: ``python -m benchmarks compare`` (its checks and its table) and the JSON
records.  The timings are not tested (they are the benchmarks' result); what is tested is that a bad request
fails cleanly, that the table says what the record holds, and that both trees time the same points."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks import _record, compare
from benchmarks.__main__ import available
from benchmarks.__main__ import main as bench_main
from benchmarks.bench_model import workspace_points

ROOT = Path(__file__).resolve().parents[1]


def test_compare_refuses_an_unknown_benchmark_and_a_bad_revision(tmp_path, capsys):
    assert compare.main(["HEAD", "--only", "model,nope", "--out", str(tmp_path / "c.json")]) == 2
    assert "nope" in capsys.readouterr().err
    assert compare.main(["HEAD", "--repeats", "0"]) == 2
    # a revision git does not know: exit 2 before any worktree or worker is made
    before = subprocess.run(["git", "worktree", "list"], cwd=ROOT, capture_output=True, text=True).stdout
    assert compare.main(["no-such-revision-xyz", "--out", str(tmp_path / "c.json")]) == 2
    assert "failed" in capsys.readouterr().err
    after = subprocess.run(["git", "worktree", "list"], cwd=ROOT, capture_output=True, text=True).stdout
    assert after == before and not (tmp_path / "c.json").exists()


def test_compare_is_reached_through_python_m_benchmarks(capsys):
    assert bench_main(["compare", "HEAD", "--only", "bogus"]) == 2
    assert "bogus" in capsys.readouterr().err


def test_compare_table_states_the_record():
    rec = {"rev": "HEAD~1", "rev_commit": "0123456789abcdef", "tolerance": 0.1, "results": {
        "model": {"unit": "points/s", "median": {"rev": 2.0e6, "this": 1.7e6}, "ratio_this_over_rev": 0.85,
                  "within_tolerance_or_better": False, "ratio_per_cpu_s": 0.97},
        "tick": {"unit": "ticks/s", "error": "worker ended"},
    }}
    lines = compare.table(rec).splitlines()
    assert lines[0].startswith("| benchmark | unit | HEAD~1 (0123456789) | working tree | ratio |")
    assert "within 10% |" in lines[0]
    assert lines[2] == "| model | points/s | 2e+06 | 1.7e+06 | 0.850 | NO | 0.970 |"
    assert lines[3] == "| tick | ticks/s | failed | failed | – | NO | – |"


def test_both_trees_time_the_same_points():
    # the worker carries its own copy of the point generator (it must not import this tree's benchmarks
    # from the other tree); it has to draw exactly the points bench_model times
    a, ad = compare._workspace_points(1000, seed=0)
    b, bd = workspace_points(1000, seed=0)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ad, bd)


def test_record_is_dated_json(tmp_path):
    path = _record.write(tmp_path / "sub" / "r.json", {**_record.stamp("x"), "value": 1.5})
    doc = json.loads(path.read_text())
    assert doc["benchmark"] == "x" and doc["value"] == 1.5
    assert doc["date_utc"].endswith("+00:00") and len(doc["load_average"]) == 3


@pytest.mark.parametrize("name", available())
def test_every_benchmark_has_help(name):
    assert {"model", "sim", "verify", "tuning", "deploy"} <= set(available())
    # each benchmark parses its options (argparse exits 0 on --help) without running
    out = subprocess.run([sys.executable, "-m", f"benchmarks.bench_{name}", "--help"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-1000:]
    assert "usage" in out.stdout.lower()


def test_model_benchmark_record_small():
    # the benchmark's own run at a tiny size: both sides timed, the agreement gate computed on every output
    from benchmarks.bench_model import AGREEMENT, run

    rec = run(points=512, repeats=2, chunk=100)
    assert rec["points"] == 512 and len(rec["jax"]["wall_s"]) == 2 and len(rec["numpy"]["wall_s"]) == 2
    assert rec["max_relative_difference"] < AGREEMENT  # rounding only (≈1e-13), see test_model_batch
    assert rec["ratio_jax_over_numpy"] == pytest.approx(rec["numpy"]["median_s"] / rec["jax"]["median_s"])
    assert rec["targets"]["ratio_met"] == (rec["ratio_jax_over_numpy"] >= 4.0)


def _seed_record(seed: int, reached: dict[str, float | None], slope: float, ratio: float) -> dict:
    rec: dict = {"seed": seed,
                 "slope_check": {"reference": {"slope_over_gradient": {"0.001": 1.0, "0.01": slope}}}}
    for m in ("gradient", "other_gradient", "cma_es", "nm_restarts"):
        t = reached.get(m)
        rec[m] = {"to_target": {"evals": None if t is None else 10, "t_s": t}, "gap_pct": 0.0 if t else 2.0,
                  "compile_s": 1.0, "rejected": 0, "grad_norm_max_over_median": ratio}
    return rec


def test_baselines_summary_counts_medians_and_checks():
    from benchmarks.bench_baselines import summarise

    seeds = [_seed_record(0, {"gradient": 2.0, "cma_es": 4.0, "nm_restarts": None}, 1.1, 50.0),
             _seed_record(1, {"gradient": 3.0, "cma_es": 6.0, "nm_restarts": 5.0}, 0.9, 80.0),
             _seed_record(2, {"gradient": None, "cma_es": 5.0, "nm_restarts": None}, 1.5, 120.0)]
    s = summarise(seeds)
    assert s["gradient"]["reached"] == 2 and s["cma_es"]["reached"] == 3
    assert s["nm_restarts"]["reached"] == 1
    # a seed not reached counts as +inf: the gradient's median over (2, 3, inf) is 3, NM's inf
    assert s["gradient"]["median_t_s"] == 3.0 and s["nm_restarts"]["median_t_s"] == float("inf")
    assert s["gradient_time_over_best_baseline"] == pytest.approx(3.0 / 5.0)
    assert s["gradient_reached_every_seed"] is False
    assert s["slope_over_gradient_range"] == [0.9, 1.5] and s["slope_within_20pct"] is False
    assert s["gradient_norm_max_over_median_worst"] == 120.0 and s["gradient_rejected_total"] == 0


def test_schedule_summary_ratios_and_criteria():
    from benchmarks.bench_schedule import summarise

    def space(sse: float, tv: float, torque: float) -> dict:
        return {"steady_state_error_m": sse, "loss": 1.0, "torque_variation_end_median_nm_per_s": tv,
                "torque_variation_end_max_nm_per_s": tv, "max_torque_ratio": torque, "wall_s": 1.0}

    seeds = [{"constant": space(3e-5, 5.0, 0.5), "scheduled": space(1e-5, 4.0, 0.6),
              "sse_ratio_constant_over_scheduled": 3.0, "loss_ratio_constant_over_scheduled": 1.2},
             {"constant": space(2e-5, 5.0, 0.5), "scheduled": space(2e-5, 6.0, 1.1),
              "sse_ratio_constant_over_scheduled": 1.0, "loss_ratio_constant_over_scheduled": 1.0}]
    s = summarise(seeds)
    assert s["median"]["sse_ratio_constant_over_scheduled"] == 2.0 and s["sse_target_1_5x_met"] is True
    assert s["no_more_chattering"] is False and s["within_torque_limits"] is False
    assert s["scheduled"]["steady_state_error_m"] == pytest.approx(1.5e-5)
