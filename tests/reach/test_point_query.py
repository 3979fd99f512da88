"""Solution.ttl's compiled point kernel gives the reference (numpy values_at) answer everywhere."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

import reach
from reach import kernels
from tests.helpers.systems import chain_system, point_goal_system, point_grid

BENCH = Path(__file__).resolve().parents[2] / "experiments" / "benchmarks" / "reach_bench.py"


def _dubins():
    spec = importlib.util.spec_from_file_location("reach_bench", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    system, grid, query = mod.workload((9, 8, 10, 7))
    return system, grid, query


def _reference_path(sol, z):
    return kernels.first_hit(np.ascontiguousarray(sol.values_at(z)), sol.tol)


@pytest.mark.parametrize("case", ["point-linear", "point-nearest", "chain-nearest", "dubins-periodic",
                                  "dubins-nearest"])
def test_point_kernel_equals_reference_path(case):
    rng = np.random.default_rng(5)
    if case.startswith("point"):
        system, grid = point_goal_system(), point_grid(n=13, n_e=21)
        query = reach.Query(reach.BeliefTarget(0, 0.8), reach.LikelyControls(0, 0.1), "max")
    elif case.startswith("chain"):
        system, grid = chain_system()
        query = reach.Query(reach.BeliefTarget(0, 0.85), reach.LikelyControls(0, 0.3), "min")
    else:
        system, grid, query = _dubins()
    mode = "nearest" if case.endswith("nearest") else "linear"
    sol = reach.solve(system, grid, query, 6, mode=mode)
    lo = np.array([a.lo for a in grid.axes])
    hi = np.array([a.hi for a in grid.axes])
    span = hi - lo
    z = rng.uniform(lo - 0.2 * span, hi + 0.2 * span, (3000, grid.ndim))  # outside, wrapped, negative angles
    z = np.concatenate([z, grid.points()[::7]])  # nodes too
    got = sol.ttl_steps(z)
    np.testing.assert_array_equal(got, _reference_path(sol, z))
    assert len(np.unique(got)) >= 2
