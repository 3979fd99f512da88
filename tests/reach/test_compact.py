"""The memory-lean 3-hypothesis solver (``reach.compact``) against the generic solver and against
exact enumeration (``oracle.py``)."""
import numpy as np
import pytest

import reach
from reach.compact import solve_compact
from oracle import exact_first_hit_steps
from systems import point_goal_system, point_grid


def _three(n_e=(13, 11), lo=(-3.0, -2.5), hi=(3.0, 2.0), n=9):
    base = point_goal_system()

    def lik(x):
        p = base.likelihood(x)
        return np.stack([p[:, :, 0], p[:, :, 1], np.full(p.shape[:2], 1 / 5)], axis=2)

    system = reach.JointSystem(base.dynamics, reach.BayesLearner(lik, 3, "logodds"), 5, 2, likelihood=lik)
    grid = reach.Grid.from_axes(point_grid(n).state_axes,
                                [reach.Axis(lo[0], hi[0], n_e[0]), reach.Axis(lo[1], hi[1], n_e[1])])
    return system, grid


@pytest.mark.parametrize("strategy", ["min", "max"])
@pytest.mark.parametrize("goal", [0, 2])
def test_compact_equals_generic_solver(strategy, goal):
    system, grid = _three()
    ctrl = reach.LikelyControls(goal, 0.1) if strategy == "max" else reach.AllControls()
    q = reach.Query(reach.BeliefTarget(goal, 0.8), ctrl, strategy, on_empty="most-likely")
    ref = reach.solve(system, grid, q, 12)
    rng = np.random.default_rng(0)
    pts = grid.points()
    probes = pts[rng.choice(len(pts), 200, replace=False)] + rng.uniform(-0.2, 0.2, (200, grid.ndim))
    probes = np.clip(probes, [a.lo for a in grid.axes], [a.hi for a in grid.axes])
    sol = solve_compact(system, grid, q, 12, probes=probes, clamp="box")
    # node first-hit maps equal the generic solver's (float32 accumulation order aside)
    ref_k = reach.kernels.first_hit(ref.values, 0.0)
    ref_k = np.where(ref_k < 0, 255, ref_k)
    assert np.mean(ref_k == sol.hit) > 0.999
    # recorded float32 interpolated TTL at probes equals the generic solver's TTL there
    assert np.mean(sol.probe_ttl_steps == ref.ttl_steps(probes)) > 0.99
    # the corner-max point query is an upper bound (safe side) of the interpolated TTL
    k_ref = ref.ttl_steps(probes).astype(float)
    k_ref[k_ref < 0] = np.inf
    k = sol.ttl_steps(probes).astype(float)
    k[k < 0] = np.inf
    assert np.all(k >= k_ref)
    assert sol.stats.estimate_out_of_grid == ref.stats.estimate_out_of_grid


@pytest.mark.parametrize("strategy", ["min"])
def test_compact_within_one_step_of_exact_enumeration(strategy):
    system, grid = _three(n_e=(49, 41), n=17)
    goal = 1
    ctrl = reach.LikelyControls(goal, 0.1) if strategy == "max" else reach.AllControls()
    q = reach.Query(reach.BeliefTarget(goal, 0.8), ctrl, strategy, on_empty="most-likely")
    sol = solve_compact(system, grid, q, 8)
    learner = system.learner
    starts = np.array([[0.0, 0.0, *learner.from_belief([0.34, 0.33, 0.33])[0]],
                       [0.3, -0.7, *learner.from_belief([0.6, 0.2, 0.2])[0]],
                       [-1.1, 0.45, *learner.from_belief([0.2, 0.6, 0.2])[0]]])
    exact = exact_first_hit_steps(system, q, starts, 8)
    got = sol.ttl_steps(starts)
    assert np.all(exact >= 0)
    assert np.all(np.abs(got - exact) <= 1), (got, exact)


def test_compact_bad_input():
    system, grid = _three()
    q = reach.Query(reach.BeliefTarget(0, 0.8), reach.AllControls(), "min")
    with pytest.raises(ValueError, match="steps"):
        solve_compact(system, grid, q, 300)
    with pytest.raises(ValueError, match="BeliefTarget"):
        solve_compact(system, grid, reach.Query(reach.BallTarget((0.0, 0.0), 1.0), reach.AllControls(), "min"), 5)
