"""planner_bench's same-run RTI keys (timings are not asserted, their definitions are)."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[2] / "experiments" / "benchmarks" / "planner_bench.py"


def _bench():
    spec = importlib.util.spec_from_file_location("planner_bench", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_planner_bench_reports_rti_keys_on_the_same_problems():
    bench = _bench()
    d = bench.run(17, "heuristic", 30, scenarios=bench.SCENARIOS[1:2])
    for key in ("rti_tree_median_ms", "rti_tree_p95_ms", "rti_fallback_rate", "rti_cost_gap_median",
                "speedup_vs_ipopt_tree", "rti_tree_cost_gap_median"):
        assert d[key] is not None, key
    assert d["rti_tree_solves"] == d["tree_solves"]  # same beliefs, same pruning: the same recorded problems
    # the ratio of the two replays (Ipopt alone, then RTI alone, on the same recorded inputs)
    assert d["speedup_vs_ipopt_tree"] == pytest.approx(d["median_ms_tree_replay"] / d["rti_tree_median_ms"], rel=0.02)
    assert d["rti_cold_plans"] == 1  # one scenario: one cold plan, every other plan shifts the previous one
    assert 0.0 <= d["rti_fallback_rate"] <= 1.0 and d["rti_success_rate"] == 1.0
    assert -1e-4 <= d["rti_cost_gap_median"] <= 0.05
    # the same inputs replayed with the SQP's cold plans (rti_cold="sqp"): its one cold plan and the ratio
    assert d["rti_sqp_cold_plans"] == 1 and d["rti_sqp_cold_from_sqp"] == 1
    assert d["cold_speedup_sqp_vs_ipopt"] == pytest.approx(d["rti_cold_median_ms"] / d["rti_sqp_cold_median_ms"],
                                                           rel=0.02)
    assert -1e-4 <= d["rti_sqp_cold_cost_gap_max"] <= 0.02
    assert d["rti_sqp_tree_median_ms"] > 0 and 0.0 <= d["rti_sqp_fallback_rate"] <= 1.0


def test_cost_gap_is_measured_against_ipopts_optimum_of_the_same_problem():
    """_cost_gap_of re-solves the planner's last problem with Ipopt from its plan: for a plan that already is
    Ipopt's optimum the gap is (close to) zero, and it is (f_plan - f_opt) / max(|f_opt|, 1)."""
    import math

    from contingency.planners.base import PlannerInput
    from contingency.planners.contingency import ContingencyConfig, ContingencyPlanner

    bench = _bench()
    pl = ContingencyPlanner(config=ContingencyConfig())
    pl.plan(PlannerInput(0.0, np.array([2.0, 30.0, -math.pi / 2, 7.0]), np.array([[-2.0, -25.0, math.pi / 2]]),
                         np.array([0.5, 0.5])))
    rel, ab = bench._cost_gap_of(pl, pl._last)
    f_plan = float(pl._nlp_for(pl._last.hyps).f_fun(pl._last.x, pl._last.p))
    assert abs(rel) <= 1e-5 and rel == pytest.approx(ab / max(abs(f_plan - ab), 1.0), rel=1e-9, abs=1e-12)


def test_qp_bench_times_both_solvers_on_the_same_qp():
    """qp_bench: both solvers solve the same chain QP (same solution), speedup is the ratio of the medians."""
    spec = importlib.util.spec_from_file_location("qp_bench", BENCH.parent / "qp_bench.py")
    qb = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(qb)
    d = qb.case(("straight", "left"), 10)
    assert d["success_ours"] and d["success_hpipm"]
    assert d["max_abs_solution_difference"] <= 1e-4
    assert d["speedup"] == pytest.approx(d["median_ms_hpipm"] / d["median_ms_ours"], rel=0.02)
    assert (d["states"], d["controls"], d["stages"]) == (12, 4, 30)
