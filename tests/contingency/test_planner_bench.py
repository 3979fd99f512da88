"""The planner benchmark runs and reports what the issue asks for (timings are not asserted)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "experiments" / "benchmarks" / "planner_bench.py"


@pytest.mark.slow
def test_planner_bench_prints_one_json_object():
    out = subprocess.run([sys.executable, str(BENCH), "--steps", "17"], capture_output=True, text=True,
                         timeout=600, check=True).stdout
    d = json.loads(out)
    for key in ("solves", "median_ms", "p95_ms", "median_iterations", "success_rate", "median_ms_cold",
                "warm_start_speedup", "horizon_s", "dt", "N"):
        assert key in d
    assert d["solves"] == 51 and d["N"] == 30 and d["horizon_s"] == pytest.approx(6.0)
    assert d["success_rate"] == 1.0 and d["median_iterations"] < d["median_iterations_cold"]


def test_planner_bench_rejects_too_few_solves():
    r = subprocess.run([sys.executable, str(BENCH), "--steps", "5"], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "at least 50 solves" in r.stderr


@pytest.mark.slow
def test_planner_bench_same_run_reference_reports_ratio():
    """--ref-config: a second planner (here the original offset tree) times the same inputs."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("planner_bench", BENCH)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    d = bench.run(17, "heuristic", 30, hypotheses=bench.HYPOTHESES_3WAY, scenarios=bench.SCENARIOS_3WAY[:1],
                  ref_config={"tree_form": "offset"})
    assert d["tree_solves"] > 0 and d["success_rate_ref"] == 1.0 and d["success_rate"] == 1.0
    assert d["cpu_ratio_tree"] == pytest.approx(d["median_cpu_ms_tree"] / d["median_cpu_ms_tree_ref"], rel=0.01)
