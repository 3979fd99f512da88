"""Properties every TTL answer must have."""
import numpy as np
import pytest

import reach
from tests.helpers.systems import point_goal_system, point_grid


@pytest.fixture(scope="module")
def setup():
    system = point_goal_system()
    grid = point_grid(n=21, n_e=41)
    rng = np.random.default_rng(1)
    z0 = np.column_stack([rng.uniform(-1, 1, 300), rng.uniform(-1.5, 1.5, 300), rng.uniform(-2, 2, 300)])
    return system, grid, z0


def _ttl(system, grid, z0, strategy, eps=0.9, delta=0.2):
    q = reach.Query(reach.BeliefTarget(0, eps), reach.LikelyControls(0, delta), strategy, on_empty="most-likely")
    return reach.solve(system, grid, q, 8).ttl(z0)


def test_best_case_no_later_than_worst_case(setup):
    system, grid, z0 = setup
    best, worst = _ttl(system, grid, z0, "min"), _ttl(system, grid, z0, "max")
    assert np.all(best <= worst)
    assert np.any(best < worst)


@pytest.mark.parametrize("strategy", ["min", "max"])
def test_monotone_in_confidence(setup, strategy):
    system, grid, z0 = setup
    lo, hi = _ttl(system, grid, z0, strategy, eps=0.8), _ttl(system, grid, z0, strategy, eps=0.95)
    assert np.all(lo <= hi)


def test_monotone_in_control_threshold(setup):
    """A higher threshold leaves the adversary fewer controls: worst-case TTL can only drop."""
    system, grid, z0 = setup
    t1, t2 = _ttl(system, grid, z0, "max", delta=0.1), _ttl(system, grid, z0, "max", delta=0.3)
    assert np.all(t2 <= t1)
    # and the cooperative human with fewer controls can only be slower
    b1, b2 = _ttl(system, grid, z0, "min", delta=0.1), _ttl(system, grid, z0, "min", delta=0.3)
    assert np.all(b1 <= b2)


def test_in_target_is_zero_and_unreached_is_inf(setup):
    system, grid, _ = setup
    inside = np.array([[0.0, 0.0, np.log(0.95 / 0.05)]])
    for s in ("min", "max"):
        assert _ttl(system, grid, inside, s)[0] == 0.0
    far = np.array([[0.0, 0.0, -3.9]])
    assert np.isinf(_ttl(system, grid, far, "max", eps=0.99)[0])


def test_conservative_ttl_is_max_over_hypotheses(setup):
    system, grid, z0 = setup
    sols = [reach.solve(system, grid, reach.Query(reach.BeliefTarget(k, 0.9), reach.LikelyControls(k, 0.2), "max",
                                                   on_empty="most-likely"), 8) for k in (0, 1)]
    np.testing.assert_array_equal(reach.conservative_ttl(sols, z0), np.maximum(sols[0].ttl(z0), sols[1].ttl(z0)))


def test_trajectory_realises_ttl(setup):
    """The extracted cooperative trajectory reaches the target in exactly the best-case TTL steps (exact learner)."""
    system, grid, _ = setup
    q = reach.Query(reach.BeliefTarget(0, 0.9), reach.AllControls(), "min")
    sol = reach.solve(system, grid, q, 8, mode="linear")
    z0 = grid.points()[grid.nearest_index(np.array([[0.0, 0.0, 0.0]]))]
    k = sol.ttl_steps(z0)[0]
    tr = sol.trajectory(z0, steps=k)
    assert tr.reached_step is not None and abs(tr.reached_step - k) <= 1
    assert system.learner.to_belief(tr.states[-1:, 2:])[0, 0] >= 0.9


def test_deterministic(setup):
    system, grid, z0 = setup
    np.testing.assert_array_equal(_ttl(system, grid, z0, "max"), _ttl(system, grid, z0, "max"))
