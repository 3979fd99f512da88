"""reach.solve_margin (belief-free evidence margin) against exact enumeration; reach.validate."""
import numpy as np
import pytest

import reach
from tests.helpers.oracle import exact_ttl_steps as oracle_steps
from tests.helpers.systems import LOG2, chain_system, point_goal_system


@pytest.mark.parametrize("strategy", ["min", "max"])
@pytest.mark.parametrize("hyp", [0, 1])
def test_equals_enumeration_on_grid_aligned_chain(strategy, hyp):
    """Next states are nodes: the margin recursion is exact at every node, for any (off-grid) belief."""
    system, grid = chain_system()
    query = reach.Query(reach.BeliefTarget(hyp, 0.85), reach.LikelyControls(hyp, 0.3), strategy)
    sol = reach.solve_margin(system, grid.state_axes, query, 7)
    rng = np.random.default_rng(0)
    x = grid.state_axes[0].nodes
    z = np.column_stack([np.repeat(x, 7), rng.uniform(-3, 3, 7 * len(x))])
    want = oracle_steps(system, query, z, 7)
    np.testing.assert_array_equal(sol.ttl_steps(z), want)
    assert len(np.unique(want)) >= 3


@pytest.mark.parametrize("strategy", ["min", "max"])
def test_within_one_step_off_grid(strategy):
    system = point_goal_system()
    delta = 0.1 if strategy == "min" else 0.3
    query = reach.Query(reach.BeliefTarget(0, 0.9), reach.LikelyControls(0, delta), strategy, on_empty="most-likely")
    axes = (reach.Axis(-3, 5, 81), reach.Axis(-4, 4, 81))
    sol = reach.solve_margin(system, axes, query, 5)
    rng = np.random.default_rng(0)
    n = 150
    z0 = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n)])
    v = reach.validate(sol, z0)
    s = v.summary()
    assert s["samples"] == n and s["within1"] >= 0.95, s
    assert len(np.unique(v.exact_steps)) >= 3


def test_corner_min_is_never_earlier_for_the_adversary():
    system = point_goal_system()
    query = reach.Query(reach.BeliefTarget(0, 0.9), reach.LikelyControls(0, 0.3), "max", on_empty="most-likely")
    axes = (reach.Axis(-3, 5, 41), reach.Axis(-4, 4, 41))
    lin = reach.solve_margin(system, axes, query, 5)
    cm = reach.solve_margin(system, axes, query, 5, corner_min=True)
    z = np.random.default_rng(2).uniform(-1, 1, (200, 3))
    a, b = lin.ttl_steps(z), cm.ttl_steps(z)
    a, b = np.where(a < 0, 99, a), np.where(b < 0, 99, b)
    assert np.all(b >= a)


def test_trajectory_realises_ttl_and_save_load(tmp_path):
    system, grid = chain_system()
    query = reach.Query(reach.BeliefTarget(0, 0.85), reach.LikelyControls(0, 0.3), "max")
    sol = reach.solve_margin(system, grid.state_axes, query, 7)
    z = np.column_stack([np.repeat(np.arange(9.0), 5), np.tile(np.linspace(-1.0, 1.5, 5), 9)])
    ks = sol.ttl_steps(z)
    i = int(np.argmax(ks))
    z0, k = z[i : i + 1], int(ks[i])
    assert k >= 2
    tr = sol.trajectory(z0)
    assert tr.reached_step == k
    sol.save(tmp_path / "m.npz")
    back = reach.MarginSolution.load(tmp_path / "m.npz")
    np.testing.assert_array_equal(back.values, sol.values)
    assert back.ttl(z0)[0] == pytest.approx(k * system.dt)
    assert sol.ttl_map([0.0, 0.2]).shape == (9, 2)
    assert sol.ttl_map([z0[0, 1]])[int(z0[0, 0]), 0] == pytest.approx(k * system.dt)


def test_refuses_systems_it_does_not_apply_to():
    system, grid = chain_system()
    prob = reach.JointSystem(system.dynamics, reach.BayesLearner(system.likelihood, 2, "prob"), 3, 1,
                             likelihood=system.likelihood)
    q = reach.Query(reach.BeliefTarget(0, 0.85), reach.AllControls(), "max")
    with pytest.raises(ValueError, match="logodds"):
        reach.solve_margin(prob, grid.state_axes, q, 3)
    with pytest.raises(ValueError, match="BeliefTarget"):
        reach.solve_margin(system, grid.state_axes, reach.Query(reach.BallTarget((0.0,), 1.0)), 3)
    with pytest.raises(ValueError, match="positive integer"):
        reach.solve_margin(system, grid.state_axes, q, 0)
    sol = reach.solve_margin(system, grid.state_axes, q, 3)
    with pytest.raises(ValueError, match="NaN"):
        sol.ttl(np.array([[np.nan, 0.0]]))


def test_validate_known_answer():
    """Nearest mode is exact on the grid-aligned chain: validate reports 100 % equality; the
    summary of known errors is what it should be."""
    system, grid = chain_system()
    query = reach.Query(reach.BeliefTarget(0, 0.85), reach.LikelyControls(0, 0.3), "max")
    sol = reach.solve(system, grid, query, 7, mode="nearest")
    z = grid.points()
    z = z[np.abs(z[:, 1]) <= LOG2 + 1e-9]
    s = reach.validate(sol, z).summary()
    assert s == {"samples": len(z), "exact_equal": 1.0, "within1": 1.0, "optimistic_by_2plus": 0.0,
                 "max_optimistic_steps": 0, "max_pessimistic_steps": 0, "undetermined": 0}
    tiny = reach.validate(reach.solve(system, grid, reach.Query(reach.BeliefTarget(0, 0.999999), reach.AllControls(), "min"),
                                      7), z[:2], max_nodes=1)
    assert tiny.summary()["undetermined"] == 2 and tiny.summary()["samples"] == 0
    from reach.validate import summarize

    assert summarize(np.array([0, -1, -3, 2])) == {"samples": 4, "exact_equal": 0.25, "within1": 0.5,
                                                   "optimistic_by_2plus": 0.25, "max_optimistic_steps": 3,
                                                   "max_pessimistic_steps": 2}
    with pytest.raises(ValueError, match="NaN"):
        reach.validate(sol, np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match="shape"):
        reach.validate(sol, np.zeros((3, 5)))
    with pytest.raises(ValueError, match="max_nodes must be a positive integer"):
        reach.validate(sol, z[:2], max_nodes=0)


def test_evidence_shifts_are_the_learners_update():
    from reach.margin import evidence_shifts

    system = point_goal_system()
    x = np.random.default_rng(3).uniform(-2, 2, (50, 2))
    s = evidence_shifts(system, x, -1)
    for u in range(system.n_controls):
        for e in (0.0, 1.7):
            np.testing.assert_allclose(system.learner.update(np.full((50, 1), e), x, u)[:, 0] - e, -s[:, u],
                                       rtol=0, atol=1e-12)
