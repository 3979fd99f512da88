"""The exact-TTL benchmark runs and prints its documented keys (timings are not asserted)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "experiments" / "benchmarks" / "exact_bench.py"


@pytest.mark.slow
def test_exact_bench_prints_one_json_object(tmp_path):
    env = dict(os.environ, REACH_CACHE_DIR=str(tmp_path))
    res = subprocess.run([sys.executable, str(BENCH), "--quick", "--repeats", "3"], capture_output=True, text=True,
                         env=env, timeout=900)
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    for key in ("exact_ttl_ms_median", "baseline_ms_median", "speedup_vs_baseline", "cases", "point_query_us"):
        assert key in out
    assert len(out["cases"]) == 6 and all(c["exact_steps"] > 0 for c in out["cases"])
    assert out["cases_with_baseline"] >= 1 and out["speedup_vs_baseline"] > 0
    assert set(out["point_query_us"]) >= {"joint_grid_solution_ttl", "margin_solution_ttl", "exact_ttl"}
    for key in ("branch_answer_ms_p95", "three_way_bound_s_max", "three_way_bound_peak_rss_mb",
                "three_way_bound_gap_steps_max"):
        assert key in out
    assert out["branch_answer_ms_p95"] > 0 and out["three_way_bound_peak_rss_mb"] > 0
    assert len(out["three_way"]) == 4
    for row in out["three_way"]:  # every goal's answer is finite (the bound never gives up)
        assert all(g["upper_steps"] > 0 for g in row["goals"].values())
        for g in row["goals"].values():  # and is sound where the exact search finished
            assert g["exact_steps"] is None or g["exact_steps"] <= g["upper_steps"]
    assert out["branch_gap_steps_max"] is not None and out["branch_gap_steps_max"] >= 0
