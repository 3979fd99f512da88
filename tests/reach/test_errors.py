"""Bad input gets a clear error naming the field."""
import numpy as np
import pytest

import reach
from tests.helpers.systems import chain_system


def test_axis_errors():
    with pytest.raises(ValueError, match="empty or inverted"):
        reach.Axis(1.0, 1.0, 5, name="x")
    with pytest.raises(ValueError, match="empty or inverted"):
        reach.Axis(2.0, 1.0, 5, name="x")
    with pytest.raises(ValueError, match="finite"):
        reach.Axis(np.nan, 1.0, 5)
    with pytest.raises(ValueError, match="n must be"):
        reach.Axis(0.0, 1.0, 1)


def test_prior_and_threshold_ranges():
    system, _ = chain_system()
    for bad in (0.0, 1.0, 1.5, -0.2, np.nan):
        with pytest.raises(ValueError, match="open interval"):
            system.learner.from_belief([bad, 1 - bad] if np.isfinite(bad) else [bad, 0.5])
    for bad in (-0.1, 1.1, np.nan):
        with pytest.raises(ValueError, match="delta"):
            reach.LikelyControls(0, bad)
        with pytest.raises(ValueError, match="confidence"):
            reach.BeliefTarget(0, bad)


def test_horizon_and_strategy():
    system, grid = chain_system()
    q = reach.Query(reach.BeliefTarget(0, 0.9))
    for bad in (0, -3, 2.5):
        with pytest.raises(ValueError, match="horizon"):
            reach.solve(system, grid, q, bad)
    with pytest.raises(ValueError, match="strategy"):
        reach.Query(reach.BeliefTarget(0, 0.9), strategy="maybe")
    with pytest.raises(ValueError, match="interpolation mode"):
        reach.solve(system, grid, q, 3, mode="cubic")


def test_nan_initial_state():
    system, grid = chain_system()
    sol = reach.solve(system, grid, reach.Query(reach.BeliefTarget(0, 0.9)), 3)
    with pytest.raises(ValueError, match="NaN"):
        sol.ttl(np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match="shape"):
        sol.ttl(np.zeros((2, 3)))


def test_empty_control_set():
    system, grid = chain_system()
    q = reach.Query(reach.BeliefTarget(0, 0.9), reach.LikelyControls(0, 0.6), "max")
    with pytest.raises(ValueError, match="admissible control set U\\^t\\(x\\) is empty"):
        reach.solve(system, grid, q, 3)
    q2 = reach.Query(reach.BeliefTarget(0, 0.9), reach.LikelyControls(0, 0.6), "max", on_empty="most-likely")
    assert reach.solve(system, grid, q2, 3).values.shape == (4, grid.states)


def test_user_dynamics_shape_mismatch():
    system, grid = chain_system()
    bad = reach.JointSystem(lambda x, u: x[:, :0], system.learner, 3, 1, likelihood=system.likelihood)
    with pytest.raises(ValueError, match="dynamics .* must return shape"):
        reach.solve(bad, grid, reach.Query(reach.BeliefTarget(0, 0.9)), 3)
    badlik = reach.BayesLearner(lambda x: np.ones((x.shape[0], 2, 2)) / 2, 2)
    bad2 = reach.JointSystem(system.dynamics, badlik, 3, 1)
    with pytest.raises(ValueError, match="likelihood"):
        reach.solve(bad2, grid, reach.Query(reach.BeliefTarget(0, 0.9)), 3)
    with pytest.raises(ValueError, match="state_dim"):
        reach.solve(reach.JointSystem(system.dynamics, system.learner, 3, 2), grid, reach.Query(reach.BeliefTarget(0, 0.9)), 3)
