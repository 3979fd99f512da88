"""reach.scenarios.indoor: map parsing, grid actions and value iteration on hand-solvable maps."""
import numpy as np
import pytest

import reach
from reach.scenarios.indoor import MOVES, STAY, GridWorld, OccupancyMap, boltzmann, greedy_path

CORRIDOR = """; a 1 x 5 corridor of 1 m cells between walls
bounds: 0 5 -1 2
#####
.....
#####
"""


def corridor_world():
    occ = OccupancyMap.from_text(CORRIDOR)
    ax = reach.Axis(0.5, 4.5, 5, name="x")
    ay = reach.Axis(-0.5, 1.5, 3, name="y")
    return GridWorld.from_map(occ, ax, ay)


def test_map_parsing_and_lookup():
    occ = OccupancyMap.from_text(CORRIDOR)
    assert occ.occupied.shape == (3, 5)
    assert occ.is_occupied(np.array([[0.5, 1.5], [2.5, 0.5], [2.5, -0.5], [9.0, 0.5]])).tolist() == [True, False, True, True]
    for name in ("bookstore", "living_room"):
        m = OccupancyMap.packaged(name)
        assert m.bounds == (-6.0, 6.0, -6.0, 6.0) and 0.1 < m.occupied.mean() < 0.5


def test_bad_maps_are_rejected():
    with pytest.raises(ValueError, match="bounds"):
        OccupancyMap.from_text("...\n...")
    with pytest.raises(ValueError, match="'#'"):
        OccupancyMap.from_text("bounds: 0 1 0 1\n.x.")
    with pytest.raises(ValueError, match="unknown packaged map"):
        OccupancyMap.packaged("moon")


def test_corridor_value_iteration_closed_form():
    """Goal at the left end: V(k cells away) = -sum_{j<k} gamma^j; moves into walls unavailable."""
    w = corridor_world()
    gamma = 0.9
    q = w.q_values((0.5, 0.5), gamma)
    v = q.max(axis=2)[:, 1]
    want = [-sum(gamma ** j for j in range(k)) for k in range(5)]
    np.testing.assert_allclose(v, want, atol=1e-8)
    avail = w.node_available()
    assert avail[2, 1].tolist() == [True, True, False, False, False, True, False, False, False]
    # moving right from 2 cells away: -1 + gamma V(3 cells away)
    assert q[2, 1, 1] == pytest.approx(-1 + gamma * want[3])
    p = boltzmann(q, 1.0)
    np.testing.assert_allclose(p.sum(axis=2), 1.0)
    assert p[2, 1, 5] > p[2, 1, STAY] > p[2, 1, 1] > 0 and p[2, 1, 2] == 0
    path = greedy_path(w, q, (4.5, 0.5), 10)
    np.testing.assert_allclose(path[:, 0], [4.5, 3.5, 2.5, 1.5, 0.5])


def test_stay_mask_and_dynamics():
    w = corridor_world().with_stay_only_at([(0.5, 0.5)])
    avail = w.node_available()
    assert avail[0, 1, STAY] and not avail[3, 1, STAY]
    assert avail[0, 0, STAY]  # a node without moves keeps 'stay'
    with pytest.raises(ValueError, match="standing still"):
        w.q_values((3.5, 0.5), 0.9)
    x = np.array([[2.5, 0.5]])
    for u, d in enumerate(MOVES):
        np.testing.assert_allclose(w.dynamics(x, u), x + d)
    with pytest.raises(ValueError, match="discount"):
        w.q_values((0.5, 0.5), 1.0)
