"""The three-way intersection (preset ``highway-3way``): lanes, goals, drivers, and the 5-D TTL against
exact enumeration of every admissible action sequence (``oracle.py``) on a small grid."""
import json
import subprocess
import sys

import numpy as np
import pytest

from oracle import exact_first_hit_steps
from reach.scenarios.intersection import PRESETS, build_model, preset_config
from reach.scenarios.intersection_3way import parse_belief, three_way_turn_rates


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The preset's scene on a coarse grid (Q tables on the joint grid), horizon 12 steps."""
    import os

    old = os.environ.get("REACH_CACHE_DIR")
    os.environ["REACH_CACHE_DIR"] = str(tmp_path_factory.mktemp("cache3"))
    try:
        yield build_model("highway-3way", n_heading=36, q_n_xy=None, q_n_heading=None, n_belief=15, steps=12)
    finally:
        if old is None:
            os.environ.pop("REACH_CACHE_DIR")
        else:
            os.environ["REACH_CACHE_DIR"] = old


def test_preset_controls_trace_highway_env_lanes(small):
    c = preset_config("highway-3way")
    assert "highway-3way" in PRESETS and [g.name for g in c.goals] == ["straight", "left", "right"]
    assert np.allclose(c.turn_rates, (-6 / 13, 0.0, 6 / 9))
    assert np.allclose(preset_config("highway-3way", speed=4.0).turn_rates, three_way_turn_rates(4.0))
    # holding -v/13 from (-2, -11) heading south traces the left lane (radius 13 around (11, -11)),
    # +v/9 the right lane (radius 9 around (-11, -11)), 0 the straight lane
    m = small
    for u, centre, radius in ((0, (11.0, -11.0), 13.0), (2, (-11.0, -11.0), 9.0)):
        x = np.array([[-2.0, -11.0, np.pi / 2]])
        for _ in range(20):
            x = m.step(x, u)
            # the Euler step moves along the old heading before turning: its vertices lie on a circle shifted by half a step (0.3 m)
            assert abs(np.hypot(x[0, 0] - centre[0], x[0, 1] - centre[1]) - radius) < 0.4
    x = np.array([[-2.0, -11.0, np.pi / 2]])
    for _ in range(20):
        x = m.step(x, 1)
    assert x[0, 0] == pytest.approx(-2.0) and x[0, 1] == pytest.approx(1.0)


def test_each_goals_rational_driver_reaches_its_exit(small):
    from contingency.drivers.model import DriverContext
    from contingency.drivers.registry import make_driver

    for k, name in enumerate(small.goal_names):
        drv = make_driver("rational", DriverContext(small, name, 0))
        x = np.array(small.config.start)
        reached = None
        for step in range(90):
            x = small.step(x[None], drv.act(x, np.full(3, 1 / 3), step))[0]
            if small.human.in_goal(x[None], k)[0]:
                reached = step
                break
        assert reached is not None, name
        for j in range(3):  # and no other goal's region on the way
            if j != k:
                assert not small.human.in_goal(x[None], j)[0]


@pytest.mark.slow
def test_three_goal_worst_case_ttl_against_exact_enumeration():
    """The preset's grid and solver (horizon cut to 16 steps so that enumeration is cheap) from lane-centre
    starts before the junction: every goal within one step of exact enumeration.

    Evidence that this can fail: the first version (``solver="compact-value"``, 21 x 21 log-odds nodes)
    gave straight 9 / 5 / 4, left 5 / 3 / 3, right 14 / 11 / 5 against exact 9 / 5 / 3, 4 / 3 / 2,
    11 / 9 / 3 (the right turn 3 steps late); the arrival-time solve on 31 x 31 gives 9 / 5 / 3,
    4 / 3 / 2, 12 / 9 / 4. From the lane start (-2, -25) with the full horizon (40 steps; exact search,
    ``python experiments/three_way_accuracy.py``) it is within one step too (README, "Three-way intent").
    """
    m = build_model("highway-3way", steps=16)
    assert m.config.solver == "compact" and m.config.n_belief == 31
    starts = [((-2.0, -16.0, np.pi / 2), (0.34, 0.33, 0.33)), ((-2.0, -14.0, np.pi / 2), (0.6, 0.2, 0.2)),
              ((-2.0, -12.0, np.pi / 2), (0.2, 0.2, 0.6))]
    z = np.array([m.joint_state(x, np.array(b)) for x, b in starts])
    for g, name in enumerate(m.goal_names):
        sol = m.solve(g)
        assert sol.point_query == "arrival"
        grid = sol.ttl_steps(z)
        exact = exact_first_hit_steps(m.system, m.query(g), z, m.config.steps)
        assert np.all(exact >= 0) and np.all(grid >= 0), (name, grid, exact)
        assert np.all(np.abs(grid - exact) <= 1), (name, grid, exact)


def test_parse_belief_and_cli_errors():
    assert parse_belief("0.6,0.2,0.2", 3) == pytest.approx([0.6, 0.2, 0.2])
    for bad in ("0.6,0.4", "0.6,0.2,x", "1.2,-0.1,-0.1", "0.5,0.3,0.3"):
        with pytest.raises(ValueError, match="--belief"):
            parse_belief(bad, 3)
    r = subprocess.run([sys.executable, "-m", "reach.cli", "ttl", "intersection", "--preset", "highway-3way",
                        "--belief", "0.5,0.5", "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--belief needs 3 entries" in r.stderr
    r = subprocess.run([sys.executable, "-m", "reach.cli", "ttl", "intersection", "--preset", "highway-3way",
                        "--prior", "0.5"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--belief" in r.stderr


def test_exact_search_in_chunks_equals_one_piece(small, monkeypatch):
    """reach.exact expands frontiers above SUCCESSOR_CHUNK rows chunk by chunk: same TTL and frontiers."""
    import reach.exact as ex

    z = small.joint_state((-2.0, -14.0, np.pi / 2), np.array([0.4, 0.3, 0.3]))[None]
    ref_stats, chk_stats = ex.ExactStats([]), ex.ExactStats([])
    for g in range(3):
        ref = ex.exact_ttl_steps(small.system, small.query(g), z, 12, stats=ref_stats)
        monkeypatch.setattr(ex, "SUCCESSOR_CHUNK", 3)
        got = ex.exact_ttl_steps(small.system, small.query(g), z, 12, stats=chk_stats)
        monkeypatch.setattr(ex, "SUCCESSOR_CHUNK", 262_144)
        assert np.array_equal(ref, got)
    assert ref_stats.frontier_sizes == chk_stats.frontier_sizes and max(map(max, ref_stats.frontier_sizes)) > 3
