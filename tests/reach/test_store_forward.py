"""Storage round trip and forward reachability against enumeration."""
import itertools

import numpy as np

import reach
from tests.helpers.systems import chain_system


def test_save_load_roundtrip(tmp_path):
    system, grid = chain_system()
    q = reach.Query(reach.BeliefTarget(0, 0.85), reach.LikelyControls(0, 0.3), "max")
    sol = reach.solve(system, grid, q, 6, mode="nearest", config={"note": "test"})
    path = tmp_path / "v.npz"
    sol.save(path)
    back = reach.Solution.load(path)
    z = grid.points()
    np.testing.assert_array_equal(back.ttl(z), sol.ttl(z))
    assert back.config["user"] == {"note": "test"} and back.mode == "nearest" and back.strategy == "max"
    assert back.config["query"]["controls"]["delta"] == 0.3
    # actions need the model back
    back2 = reach.Solution.load(path, system=system, query=q)
    np.testing.assert_array_equal(back2.optimal_action(z[:5], 3), sol.optimal_action(z[:5], 3))


def test_forward_reachable_matches_enumeration():
    system, grid = chain_system()
    z0 = np.array([4.0, 0.0])
    steps = 4
    fr = reach.forward_reachable(system, grid, z0, steps)
    want = np.full(grid.states, -1)
    want[grid.nearest_index(z0[None])] = 0
    for k in range(1, steps + 1):
        for seq in itertools.product(range(3), repeat=k):
            z = z0[None].copy()
            for u in seq:
                z = system.step(z, u)
            i = grid.nearest_index(z)[0]
            if want[i] < 0:
                want[i] = k
    np.testing.assert_array_equal(fr.earliest, want)
    assert fr.earliest_by_estimate().shape == (grid.n_estimate,)
