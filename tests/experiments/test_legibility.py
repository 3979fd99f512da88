"""Legible/deceptive analysis: TTLs of the living-room model against exact enumeration."""
import numpy as np
import pytest
from tests.helpers.experiments import load_experiment
from tests.helpers.oracle import exact_ttl_steps as exact_steps

import reach


leg = load_experiment("legibility")


@pytest.mark.parametrize("goal", [0, 1])
@pytest.mark.parametrize("strategy", ["min", "max"])
def test_ttl_equals_exact_enumeration_in_living_room(goal, strategy):
    horizon = 5
    setup = leg.LegibilitySetup(steps=horizon)
    world, system, grid, _ = leg.build(setup)
    q = leg.query(setup, goal, strategy)
    sol = reach.solve(system, grid, q, horizon)
    rng = np.random.default_rng(goal)
    free = world.free_nodes()
    xy = free[rng.choice(len(free), 50, replace=False)]
    e0 = rng.uniform(-2.0, 2.0, len(xy))  # priors b(g1) in about [0.12, 0.88]
    z = np.column_stack([xy, e0])
    got = sol.ttl_steps(z)
    want = exact_steps(system, q, z, horizon)
    assert np.array_equal(got, want), np.flatnonzero(got != want)
    assert len(np.unique(want)) >= 3  # not a trivial check


def test_experiment_numbers_and_trajectories_agree():
    setup = leg.LegibilitySetup()
    res = leg.run(setup)
    for g in (0, 1):
        legible = res["runs"][(g, "min")]
        traj = legible["trajectory"]
        # the extracted control sequence realises the solved TTL with the exact learner
        assert traj.reached_step is not None
        assert traj.reached_step * setup.dt == pytest.approx(legible["ttl_s"])
        # legible data is never slower than walking the goal-optimal path
        assert legible["ttl_s"] <= res["optimal"][g]["ttl_s"] + 1e-9
        # the deceptive human delays learning beyond the legible one
        assert res["runs"][(g, "max")]["ttl_s"] > legible["ttl_s"]


def test_bad_setup_is_rejected():
    with pytest.raises(ValueError, match="threshold"):
        leg.LegibilitySetup(threshold=1.5)
    with pytest.raises(ValueError, match="stay"):
        leg.LegibilitySetup(stay="sometimes")
