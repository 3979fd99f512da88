"""reach.exact_ttl (forward frontier search) against the independent enumeration of oracle.py."""
import numpy as np
import pytest

import reach
from tests.helpers.oracle import exact_first_hit_steps, exact_ttl_steps as oracle_steps
from tests.helpers.systems import LOG2, chain_system, point_goal_system


@pytest.mark.parametrize("strategy", ["min", "max"])
@pytest.mark.parametrize("controls", ["all", "likely"])
def test_equals_oracle_on_chain(strategy, controls):
    system, grid = chain_system()
    cset = reach.AllControls() if controls == "all" else reach.LikelyControls(0, 0.3)
    query = reach.Query(reach.BeliefTarget(0, 0.85), cset, strategy)
    z = grid.points()[::3]
    want = oracle_steps(system, query, z, 7)
    got = reach.exact_ttl_steps(system, query, z, 7)
    np.testing.assert_array_equal(got, want)
    assert len(np.unique(want)) >= (2 if (strategy, controls) == ("max", "all") else 3)
    np.testing.assert_array_equal(reach.exact_ttl(system, query, z, 7),
                                  np.where(want >= 0, want * system.dt, np.inf))


@pytest.mark.parametrize("strategy", ["min", "max"])
@pytest.mark.parametrize("hyp", [0, 1])
def test_equals_oracle_off_grid_point_system(strategy, hyp):
    system = point_goal_system()
    delta = 0.1 if strategy == "min" else 0.3
    query = reach.Query(reach.BeliefTarget(hyp, 0.9), reach.LikelyControls(hyp, delta), strategy, on_empty="most-likely")
    rng = np.random.default_rng(1)
    n = 40
    z0 = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n)])
    want = exact_first_hit_steps(system, query, z0, 5)
    np.testing.assert_array_equal(want, oracle_steps(system, query, z0, 5))
    st = reach.ExactStats([])
    got = reach.exact_ttl_steps(system, query, z0, 5, stats=st)
    np.testing.assert_array_equal(got, want)
    assert len(np.unique(want)) >= 3
    assert len(st.frontier_sizes) == n and st.max_frontier >= 1


def test_tol_and_snapped_controls_follow_the_query():
    system = point_goal_system()
    axes = (reach.Axis(-3, 5, 9), reach.Axis(-4, 4, 9))
    query = reach.Query(reach.BeliefTarget(0, 0.8), reach.LikelyControls(0, 0.2, inclusive=False, snap_axes=axes), "max",
                        on_empty="most-likely")
    z0 = np.array([[0.1, 0.3, 0.2], [0.7, -0.4, -0.5], [-0.6, 0.9, 1.0]])
    for tol in (0.0, 0.3):
        np.testing.assert_array_equal(reach.exact_ttl_steps(system, query, z0, 5, tol),
                                      oracle_steps(system, query, z0, 5, tol))


def test_three_hypotheses():
    tables = np.array([[0.5, 0.25, 0.25], [0.25, 0.25, 0.5], [0.25, 0.5, 0.25]]).T

    def lik(x):
        return np.broadcast_to(tables, (x.shape[0], 3, 3)).copy()

    learner = reach.BayesLearner(lik, 3, "logodds")
    system = reach.JointSystem(lambda x, u: np.clip(x + (u - 1), 0, 4), learner, 3, 1, likelihood=lik)
    for strategy in ("min", "max"):
        query = reach.Query(reach.BeliefTarget(0, 0.75), reach.LikelyControls(0, 0.3), strategy)
        z = np.array([[0.0, 0.0, 0.0], [2.0, 0.3, -0.4], [4.0, -LOG2, LOG2]])
        np.testing.assert_array_equal(reach.exact_ttl_steps(system, query, z, 6), oracle_steps(system, query, z, 6))


def test_witness_proves_inf_beyond_the_budget():
    """An unrestricted adversary hides forever: the frontier outgrows max_nodes, a witness proves inf."""
    system = point_goal_system()
    query = reach.Query(reach.BeliefTarget(0, 0.9), reach.AllControls(), "max")
    z0 = np.array([[0.0, 0.0, 0.0]])
    assert oracle_steps(system, query, z0, 4)[0] == -1
    assert reach.exact_ttl_steps(system, query, z0, 12, max_nodes=50)[0] == -1


def test_budget_is_a_clear_error_not_a_hang():
    system = point_goal_system()
    query = reach.Query(reach.BeliefTarget(0, 0.999999), reach.AllControls(), "min")
    with pytest.raises(reach.FrontierBudgetExceeded, match="max_nodes=100"):
        reach.exact_ttl(system, query, np.zeros(3), 30, max_nodes=100)


@pytest.mark.parametrize("bad, match", [
    (dict(z0=np.array([np.nan, 0.0, 0.0])), "NaN"),
    (dict(z0=np.zeros(2)), "shape"),
    (dict(steps=0), "positive integer"),
    (dict(steps=2.5), "positive integer"),
    (dict(max_nodes=0), "max_nodes"),
    (dict(tol=np.inf), "tol"),
])
def test_bad_input(bad, match):
    system = point_goal_system()
    query = reach.Query(reach.BeliefTarget(0, 0.9), reach.LikelyControls(0, 0.3), "max", on_empty="most-likely")
    kw = dict(z0=np.zeros(3), steps=3, tol=0.0, max_nodes=10)
    kw.update(bad)
    with pytest.raises(ValueError, match=match):
        reach.exact_ttl(system, query, kw["z0"], kw["steps"], kw["tol"], max_nodes=kw["max_nodes"])


def test_merge_keeps_exactly_the_distinct_rows():
    from reach.exact import _merge

    rng = np.random.default_rng(0)
    base = rng.integers(0, 3, (400, 3)).astype(float)  # many repeated first columns and rows
    got = _merge(base)
    want = np.unique(base, axis=0)
    assert got.shape == want.shape
    np.testing.assert_array_equal(np.unique(got, axis=0), want)
    np.testing.assert_array_equal(_merge(np.arange(6.0).reshape(3, 2)), np.arange(6.0).reshape(3, 2))
