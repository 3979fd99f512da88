"""The paper scene (Table I protocol): geometry, metrics, spline-search, pooling, determinism."""
from __future__ import annotations

import math

import numpy as np
import pytest

from contingency.drivers.model import DriverContext
from contingency.drivers.registry import make_driver
from contingency.episode.config import EpisodeConfig
from contingency.episode.run import run_episode
from contingency.paper.protocol import footprint_min_distance, paper_efficiency, paper_safety
from contingency.paper.table import paper_rows, split_planner
from contingency.planners.registry import available_planners
from contingency.paper.splines import (SplineSearchConfig, build_search_table, contingency_search, feasible,
                                       single_spline_search, spline)
from contingency.paper.scene import PAPER, from_highway_frame, obstacle_reward, paper_geometry, to_highway_frame
from contingency.paper.prediction import human_predictions
from contingency.sweep.store import StoredEpisode
from contingency.sweep import expand, load_spec


def test_geometry_matches_recorded_facts():
    assert PAPER.world == 7.75 and PAPER.road_half == pytest.approx(3.65)
    assert PAPER.robot_start == (-6.0, -1.83, 0.0) and PAPER.robot_goal == (1.83, 6.5, math.pi / 2)
    assert PAPER.human_start == (6.0, 1.83, math.pi)
    assert PAPER.goals == ((-6.5, 1.83, math.pi), (-1.83, -6.5, -math.pi / 2))
    assert PAPER.dt == pytest.approx(8 / 49) and len(PAPER.times) == 50
    blocks = sorted(PAPER.blocks())
    np.testing.assert_allclose(blocks, sorted([(-7.75, -7.75, -3.65, -3.65), (-7.75, 3.65, -3.65, 7.75),
                                               (3.65, -7.75, 7.75, -3.65), (3.65, 3.65, 7.75, 7.75)]), atol=1e-12)
    for b in blocks:
        assert b[2] - b[0] == pytest.approx(4.1) and b[3] - b[1] == pytest.approx(4.1)
    # blocks padded 0.25 m: depth inside, 0 on the road and at the lane centres
    assert obstacle_reward(5.0, 5.0, robot=False) == pytest.approx(-1.6)
    assert obstacle_reward(3.3, 5.0, robot=False) == 0.0
    assert obstacle_reward(np.array([-6.0, 6.0, 1.83, -1.83]), np.array([-1.83, 1.83, 6.5, -6.5]), robot=False).tolist() \
        == [0.0, 0.0, 0.0, 0.0]
    # the robot's penalty regions: east arm and the north arm's southbound lane, not its goal lane
    assert obstacle_reward(6.0, 1.83, robot=True) < 0 and obstacle_reward(-1.83, 6.0, robot=True) < 0
    assert obstacle_reward(1.83, 6.5, robot=True) == 0.0


def test_highway_frame_maps_roles_onto_highway_env_routes():
    geom = paper_geometry()
    assert geom.lane_centre == pytest.approx(1.83) and geom.outer_distance == pytest.approx(3.65)
    robot = to_highway_frame(np.array([[*PAPER.robot_start], [*PAPER.robot_goal]]))
    route = geom.robot_route()
    for x, y, _ in robot:
        _, e = route.frenet(x, y)
        assert abs(e) < 1e-9  # start and goal on the robot's left-turn lane centre
    h = to_highway_frame(np.array([PAPER.human_start, *PAPER.goals]))
    routes = geom.human_routes()
    for (x, y, _), r in zip(h, [routes["straight"], routes["straight"], routes["left"]]):
        assert abs(r.frenet(x, y)[1]) < 1e-9
    p = np.array([[1.0, 2.0, 0.3, 4.0]])
    np.testing.assert_allclose(from_highway_frame(to_highway_frame(p)), p, atol=1e-12)


def test_metrics_on_hand_made_trajectories():
    t = np.linspace(0, 1, 5)
    robot = np.column_stack([t * 0, t * 0])
    human = np.column_stack([np.full(5, 3.0), 2.0 - 2 * t])  # closest at t=1: distance 3 -> 0.6 m margin
    assert paper_safety(robot, human) == pytest.approx(3.0 - 2.4)
    overlap = np.column_stack([np.full(5, 1.0), np.zeros(5)])  # 1 m apart: circles overlap by 1.4 m
    assert paper_safety(robot, overlap) == pytest.approx(-1.4)
    assert paper_efficiency(np.array([[0.0, 0.0], [1.83, 2.5]])) == pytest.approx(4.0)
    # footprints 5 x 2 m side by side, 3 m between centres: 1 m gap; nose to nose 4 m apart: overlap 1 m
    a = np.array([[0.0, 0.0, 0.0]])
    assert footprint_min_distance(a, np.array([[0.0, 3.0, 0.0]])) == pytest.approx(1.0)
    assert footprint_min_distance(a, np.array([[4.0, 0.0, math.pi]])) == pytest.approx(-1.0)


def test_spline_endpoints_speeds_and_feasibility():
    sp = spline(np.array([0.0, 0.0, 0.0, 1.0]), np.array([[10.0, 0.0, 0.0, 1.0]]), 5.0, 51)
    assert sp["x"][0, 0] == pytest.approx(0.0) and sp["x"][0, -1] == pytest.approx(10.0)
    assert sp["v"][0, 0] == pytest.approx(1.0) and sp["v"][0, -1] == pytest.approx(1.0)
    np.testing.assert_allclose(sp["y"], 0.0, atol=1e-12)
    np.testing.assert_allclose(sp["omega"], 0.0, atol=1e-12)
    assert feasible(sp, 0.1, 6.0, 1.0)[0]
    fast = spline(np.array([0.0, 0.0, 0.0, 1.0]), np.array([[40.0, 0.0, 0.0, 1.0]]), 5.0, 51)
    assert not feasible(fast, 0.1, 6.0, 1.0)[0]  # > 6 m/s on the way


def test_spline_search_finds_best_end_point_on_tiny_grid():
    """Brute force over a 3 x 3 grid by hand vs the planner's vectorised search."""
    start = np.array([*PAPER.robot_start, 1.0])
    best = single_spline_search(start, PAPER.robot_goal, PAPER, grid=3, robot=True, predictions=())
    ax = np.linspace(-PAPER.world, PAPER.world, 3)
    rewards = {}
    for x in ax:
        for y in ax:
            if obstacle_reward(x, y, True) < 0:
                continue
            s = spline(start, np.array([x, y, PAPER.robot_goal[2], 0.01]), 8.0, 50)
            s["x"], s["y"] = np.clip(s["x"], -7.75, 7.75), np.clip(s["y"], -7.75, 7.75)
            if not feasible(s, PAPER.dt, 6.0, 1.0):
                continue
            r = np.sum(obstacle_reward(s["x"], s["y"], True)) + np.sum(1 - np.hypot(s["x"] - 1.83, s["y"] - 6.5))
            rewards[(x, y)] = r
    assert rewards, "the tiny grid has a feasible end point"
    x, y = max(rewards, key=rewards.get)
    assert best[-1, 0] == pytest.approx(x) and best[-1, 1] == pytest.approx(y)


def test_contingency_search_matches_brute_force_combination():
    preds = human_predictions(1.0)
    cfg = SplineSearchConfig(branch_grid=5, shared_grid=9, shared_headings=4)
    table = build_search_table(np.array([*PAPER.robot_start, 1.0]), preds, 8, cfg)
    assert len(table.r_shared) > 0
    for b1 in (0.2, 0.8):
        res = contingency_search(table, np.array([b1, 1 - b1]))
        totals = table.r_shared + b1 * table.best["straight"] + (1 - b1) * table.best["left"]
        assert res["reward"] == pytest.approx(np.max(totals))


def test_registry_and_path_follower():
    names = available_planners()
    for p in ("spline-search", "spline-search:safeguard-all", "spline-search:heuristic", "spline-search:max-ttl"):
        assert p in names
    from contingency.paper.prediction import paper_model

    model = paper_model()
    path = human_predictions(4.0)["left"]
    drv = make_driver("path-follower", DriverContext(model, "g2", 0, path=(PAPER.times, path)))
    np.testing.assert_allclose(drv.pose(PAPER.times[10])[:2], path[10, :2])
    straight = make_driver("path-follower", DriverContext(model, "g1", 0,
                                                          path=(PAPER.times, human_predictions(1.0)["straight"])))
    assert straight.act(straight.pose(0.0), np.array([0.5, 0.5]), 0) == 1  # turn rate 0
    with pytest.raises(ValueError, match="path"):
        make_driver("path-follower", DriverContext(model, "g1", 0))


def test_pooling_of_priors_and_row_keys():
    spec = load_spec("experiments/paper_table.toml")
    eps = expand(spec)
    by_row: dict = {}
    for e in eps:
        by_row.setdefault((e.key["planner"], e.key["prior"]), []).append(e)
    assert all(len(v) == 18 for v in by_row.values()) and len(by_row) == 20  # 2 safeguard + 6 x 3 priors
    for e in by_row[("max-ttl", "correct")]:  # correct: argmax of b(g1) is the true goal
        assert (e.params["prior"] > 0.5) == (e.params["goal"] == "straight")
        assert min(abs(e.params["prior"] - 0.2), abs(e.params["prior"] - 0.8)) < 1e-12
    for e in by_row[("max-ttl", "incorrect")]:
        assert (e.params["prior"] > 0.5) != (e.params["goal"] == "straight")
    assert {e.params["prior"] for e in by_row[("heuristic", "uniform")]} == {0.5}
    assert split_planner("spline-search:max-ttl") == ("spline-search", "max-ttl")
    assert split_planner("heuristic") == ("contingency", "heuristic")
    rows = [{"planner": "spline-search:max-ttl", "prior": "correct", "efficiency_mean_m": 3.0,
             "safety_mean_m": 0.1, "episodes": 1}]
    rec = StoredEpisode("h", {"planner": "spline-search:max-ttl", "prior": "correct"}, {}, "ok",
                        {"footprint_min_distance_m": -0.2, "plan_ms": 5.0}, None, 0.0, None)
    r = paper_rows(rows, [rec])[0]
    assert r["planner"] == "spline-search" and r["branch_policy"] == "max-ttl"
    assert r["paper_efficiency_mean_m"] == 2.33 and r["efficiency_diff_paper_std"] == pytest.approx((3 - 2.33) / 2.29)
    assert r["efficiency_agrees"] is True and r["safety_sign_agrees"] is True


@pytest.mark.slow
def test_paper_episode_deterministic_and_matches_safeguard_reference(tmp_path, monkeypatch):
    monkeypatch.setenv("REACH_CACHE_DIR", str(tmp_path))
    cfg = EpisodeConfig(scene="paper", planner="spline-search:heuristic", goal="left", prior=0.2,
                        driver="path-follower", robot_speed=1.0, human_speed=1.0, execution="commit")
    a = run_episode(cfg).to_dict(traces=True)
    b = run_episode(cfg).to_dict(traces=True)
    for k in ("goal_distance_m", "min_distance_m", "footprint_min_distance_m", "robot_states", "chosen_branch"):
        assert a[k] == b[k]
    assert a["k_b"] == 2 and a["branch_taken_s"] == pytest.approx(2 * PAPER.dt)
    # safeguard-all over the 9 speed pairs and 2 goals: the paper's 6.88 (1.14) m and 0.73 (0.95) m
    eff, saf = [], []
    for rv in (0.01, 1.0, 4.0):
        for hv in (0.01, 1.0, 4.0):
            for g in ("straight", "left"):
                r = run_episode(EpisodeConfig(scene="paper", planner="spline-search:safeguard-all", goal=g,
                                              prior=0.5, driver="path-follower", robot_speed=rv, human_speed=hv,
                                              execution="commit"))
                eff.append(r.goal_distance_m)
                saf.append(r.min_distance_m)
    assert np.mean(eff) == pytest.approx(6.88, abs=0.005) and np.std(eff, ddof=1) == pytest.approx(1.14, abs=0.005)
    assert np.mean(saf) == pytest.approx(0.73, abs=0.005) and np.std(saf, ddof=1) == pytest.approx(0.95, abs=0.005)


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="scene"):
        EpisodeConfig(scene="moon")
    with pytest.raises(ValueError, match="does not run in the paper scene"):
        run_episode(EpisodeConfig(scene="paper", planner="constant-speed", driver="path-follower",
                                  robot_speed=1.0, human_speed=1.0, execution="commit"))
    with pytest.raises(ValueError, match="branch_goal_reward"):
        SplineSearchConfig(branch_goal_reward="some")


def test_cli_run_paper_scene(capsys):
    from contingency.cli import main

    rc = main(["run", "--scene", "paper", "--planner", "spline-search:safeguard-all", "--goal", "straight",
               "--prior", "0.5", "--driver", "path-follower", "--seed", "0", "--robot-speed", "1",
               "--human-speed", "1", "--execution", "commit", "--json"])
    assert rc == 0
    import json

    rec = json.loads(capsys.readouterr().out)
    assert rec["scene"] == "paper" and rec["chosen_branch"] is None and rec["min_distance_m"] == rec["paper_safety_m"]
    assert main(["run", "--scene", "paper", "--planner", "stop-and-go", "--goal", "left", "--prior", "0.5",
                 "--driver", "path-follower", "--seed", "0", "--robot-speed", "1", "--human-speed", "1",
                 "--execution", "commit"]) == 2
    assert "does not run in the paper scene" in capsys.readouterr().err


def test_same_seeds_give_the_same_paper_table(tmp_path, monkeypatch):
    from contingency.sweep.store import EpisodeStore
    from contingency.sweep import run_sweep
    from contingency.report.table import build_table

    monkeypatch.setenv("REACH_CACHE_DIR", str(tmp_path / "cache"))
    spec = load_spec("experiments/paper_table.toml", [
        'planners=["spline-search:heuristic", "spline-search:safeguard-all", "heuristic"]',
        "levels.robot_speed={slow=1.0}", "levels.human_speed={fast=4.0}"])
    tables = []
    for i in range(2):
        with EpisodeStore(tmp_path / f"s{i}.sqlite") as store:
            rep = run_sweep(spec, store, workers=0, progress=False)
            assert rep.failed == 0 and rep.ran == 14
            eps = store.episodes(list(rep.hashes))
        rows = paper_rows(build_table(eps, spec.planners)["rows"], eps)
        tables.append([{k: v for k, v in r.items() if not k.startswith("plan_ms")} for r in rows])
    assert tables[0] == tables[1]
    assert {(r["planner"], r["branch_policy"]) for r in tables[0]} == {
        ("spline-search", "heuristic"), ("spline-search", "safeguard-all"), ("contingency", "heuristic")}


def test_paper_branch_time_is_the_papers_grid_ttl():
    """Table I's max-TTL branch time is the reference grid's 1.3362 s for every prior (the paper's own
    computation); the exact worst case of the same model is one step longer at priors 0.5 and 0.8."""
    from contingency.paper.prediction import paper_model, paper_ttl_s
    from reach.scenarios.intersection import ttl_oracle

    for p in (0.2, 0.5, 0.8):
        assert paper_ttl_s(p)["max"] == pytest.approx(1.3362, abs=1e-4)
    exact = ttl_oracle(paper_model(), exact=True)
    from contingency.paper.scene import PAPER

    assert exact.branch_time_s(np.asarray(PAPER.human_start), np.array([0.5, 0.5])) == pytest.approx(1.4253, abs=1e-4)


# ---------------------------------------------------------------- the reference's per-row set-up
def test_reward_grid_interpolates_node_values_bilinearly():
    """The reference's eval_u: node values exact, the midpoint of two nodes their mean, and an
    obstacle's penalty leaking onto the road up to one node spacing."""
    from contingency.paper.splines import Rewards

    rw = Rewards(3, robot=False)  # nodes at -7.75, 0, 7.75
    assert rw.obstacle(np.array(-7.75), np.array(-7.75)) == pytest.approx(obstacle_reward(-7.75, -7.75, False))
    assert rw.obstacle(np.array(0.0), np.array(0.0)) == 0.0
    # the corner node (-7.75, -7.75) is 0.25 m inside the padded block [-8, -3.4]^2 (depth -0.25), the
    # node (0, -7.75) on the road (0): halfway between them -0.125, although the exact depth there is -0.25
    assert obstacle_reward(-7.75, -7.75, False) == pytest.approx(-0.25)
    assert rw.obstacle(np.array(-3.875), np.array(-7.75)) == pytest.approx(-0.125)
    assert obstacle_reward(-3.875, -7.75, False) == pytest.approx(-0.25)
    # on the road (x = -3.0, free) the interpolated penalty is still negative: it leaks
    assert obstacle_reward(-3.0, -7.75, False) == 0.0
    assert rw.obstacle(np.array(-3.0), np.array(-7.75)) == pytest.approx(-0.25 * (1 - 4.75 / 7.75))
    g = rw.goal(np.array([0.0, 3.875]), np.array([0.0, 0.0]), (7.75, 0.0))
    np.testing.assert_allclose(g, [1 - 7.75, 1 - 7.75 / 2])  # the cone is linear along the row of nodes
    assert Rewards(0).obstacle(np.array(5.0), np.array(5.0)) == pytest.approx(obstacle_reward(5.0, 5.0))


def test_unwrapped_heading_check_rejects_a_crossing_of_pi():
    sp = {"th": np.array([[3.10, -3.10]]), "v": np.array([[1.0, 1.0]]), "omega": np.zeros((1, 2))}
    assert feasible(sp, 0.5, 6.0, 1.0)[0]  # wrapped: 0.083 rad in 0.5 s
    assert not feasible(sp, 0.5, 6.0, 1.0, wrap=False)[0]  # the reference's raw difference: 6.2 rad


def test_shared_grid_is_the_references_world_grid_with_periodic_headings():
    from contingency.paper.splines import shared_end_states

    cfg = SplineSearchConfig(shared_grid=30, shared_anchor="world")
    ends = shared_end_states(np.array([*PAPER.robot_start, 1.0]), 2, cfg)
    hs = np.unique(ends[:, 2])
    np.testing.assert_allclose(hs, -np.pi + 0.01 + (2 * np.pi - 0.01) / 20 * np.arange(20))
    assert np.min(np.abs(hs)) == pytest.approx(0.005)  # nearly straight ahead: short segments exist
    nodes = np.linspace(-7.75, 7.75, 30)
    # x on the world's nodes (those east of the padded east-arm penalty region x > 3.4 are dropped)
    np.testing.assert_allclose(np.unique(ends[:, 0]), nodes[nodes < 3.4])
    np.testing.assert_allclose(np.unique(ends[:, 1]), nodes)
    assert np.unique(ends[:, 3]).tolist() == [0.01, 1.01, 2.01, 3.01, 4.01, 5.01]


def test_short_shared_segment_from_4_m_s_is_feasible_at_the_waypoints():
    """The reference checks speed at the waypoints only: from 4 m/s the 0.33 s (3-waypoint) shared
    segment has feasible end points 2.5-3.1 m ahead (a prefilter at v_max x 0.33 s = 1.96 m, the old
    default, left none, and the heuristic branched late)."""
    from contingency.paper.splines import shared_end_states

    start = np.array([*PAPER.robot_start, 4.0])
    cfg = SplineSearchConfig(shared_grid=30, shared_anchor="world", heading_check="unwrapped")
    ends = shared_end_states(start, 2, cfg)
    sp = spline(start[None], ends, PAPER.times[2], 3)
    ok = feasible(sp, PAPER.dt, 6.0, 1.0, wrap=False)
    assert ok.sum() == 10
    chord = np.hypot(ends[ok, 0] - start[0], ends[ok, 1] - start[1])
    assert np.all(chord > 6.0 * PAPER.times[2]) and np.all(sp["v"][ok] <= 6.0)
    from contingency.paper.splines import _shared_candidates

    assert len(_shared_candidates(start, 2, cfg, PAPER)[0]["x"]) == 10
    assert len(_shared_candidates(start, 2, SplineSearchConfig(shared_grid=30, shared_anchor="world",
                                                               reach_prefilter=True), PAPER)[0]["x"]) == 0


def test_outer_last2_branch_is_the_first_collision_free_end_point_goal_added_after():
    """NEWCOSTFUN: per shared end state the branch is the FIRST end point (x slowest, y fastest) of
    the best obstacle + collision reward, by brute force here; its goal term (last 2 waypoints) is added
    to the branch's value afterwards."""
    from contingency.paper.splines import end_grid

    far = np.full((50, 2), 100.0)  # predictions outside the world: no collisions
    cfg = SplineSearchConfig(branch_grid=6, shared_grid=9, shared_headings=4, branch_goal_reward="outer-last2")
    start = np.array([*PAPER.robot_start, 1.0])
    table = build_search_table(start, {"straight": far, "left": far}, 8, cfg)
    assert len(table.r_shared) > 0
    pts = end_grid(6, PAPER, True)
    assert pts[0, 0] <= pts[-1, 0] and pts[0, 1] < pts[1, 1]  # scan order: y fastest
    nb, Tb = PAPER.waypoints - 8, PAPER.horizon_s - PAPER.times[8]
    for i in range(0, len(table.r_shared), max(1, len(table.r_shared) // 5)):
        s0 = np.array([table.shared[k][i, -1] for k in ("x", "y", "th", "v")])
        vals = []
        for p in pts:
            sp = spline(s0, np.array([p[0], p[1], PAPER.robot_goal[2], 0.01]), Tb, nb)
            sp["x"], sp["y"] = np.clip(sp["x"], -7.75, 7.75), np.clip(sp["y"], -7.75, 7.75)
            ok = feasible(sp, PAPER.dt, 6.0, 1.0)
            vals.append((np.sum(obstacle_reward(sp["x"], sp["y"], True)) if ok else -np.inf,
                         np.sum(1 - np.hypot(sp["x"][-2:] - 1.83, sp["y"][-2:] - 6.5))))
        r = np.array([v[0] for v in vals])
        j = int(np.flatnonzero(r == r.max())[0])
        assert table.arg["straight"][i] == j
        assert table.best["straight"][i] == pytest.approx(r[j] + vals[j][1])


def test_paper_table_rows_carry_the_references_per_row_setup():
    """paper_table.toml: heuristic and max-TTL rows on the reference's 30 x 30 grids with NEWCOSTFUN;
    safeguard on the planner's defaults (15 x 15); `config` overrides a field for every row."""
    from contingency.paper.protocol import spline_config
    from contingency.paper.table import default_paper_config

    opts = load_spec(default_paper_config()).episode["planner_options"]
    h, m = spline_config("spline-search:heuristic", opts), spline_config("spline-search:max-ttl", opts)
    assert (h.shared_grid, h.branch_grid, h.prediction_grid, h.reward_grid) == (30, 30, 30, 30)
    assert (m.shared_grid, m.branch_grid, m.prediction_grid, m.reward_grid) == (30, 30, 30, 30)
    for c in (h, m):
        assert (c.branch_goal_reward, c.shared_anchor, c.heading_check, c.shared_headings) == \
            ("outer-last2", "world", "unwrapped", 20)
    assert spline_config("spline-search:safeguard-all", opts) == SplineSearchConfig()
    assert spline_config("spline-search:heuristic", {**opts, "config": {"branch_grid": 15}}).branch_grid == 15
    with pytest.raises(ValueError, match="row_config"):
        spline_config("spline-search:heuristic", {"row_config": {"fast": {}}})
    with pytest.raises(ValueError, match="row_config.heuristic"):
        spline_config("spline-search:heuristic", {"row_config": {"heuristic": {"grid": 3}}})


@pytest.mark.slow
def test_heuristic_row_episode_follows_the_reference(tmp_path, monkeypatch):
    """With the reference's heuristic set-up a 4 m/s start branches at waypoint 2 (0.33 s) as the
    reference did, and the human drives the 30 x 30 grid's prediction."""
    from contingency.paper.table import default_paper_config

    monkeypatch.setenv("REACH_CACHE_DIR", str(tmp_path))
    opts = load_spec(default_paper_config()).episode["planner_options"]
    cfg = EpisodeConfig(scene="paper", planner="spline-search:heuristic", goal="straight", prior=0.8,
                        driver="path-follower", robot_speed=4.0, human_speed=1.0, execution="commit",
                        planner_options=opts)
    rec = run_episode(cfg).to_dict(traces=True)
    assert rec["k_b"] == 2 and "moved" not in rec["planner_status"]
    np.testing.assert_allclose(np.asarray(rec["human_states"])[:, :2], human_predictions(1.0, 30)["straight"][:, :2])
    assert not np.allclose(human_predictions(1.0, 30)["straight"][:, :2], human_predictions(1.0)["straight"][:, :2])


def test_reference_inverse_dynamics_and_waypoint_belief():
    """The reference's compute_posterior: k_b - 1 updates from the path's waypoints, the control by
    its inv_dyn (no change: STOP; heading unchanged: straight; any heading change: the full turn of
    its sign, the raw atan2 difference). A left-turning human is then identified by the max-TTL branch
    (1.3 s), which the model-step observations of a smooth path were not (every step read as straight)."""
    from contingency.paper.protocol import _belief_from_waypoints, _belief_at, inverse_dynamics
    from contingency.paper.prediction import paper_model

    m = paper_model()
    rates = np.asarray(m.turn_rates)
    a = np.array([0.0, 0.0, 3.0])
    assert inverse_dynamics(m, a, a) == 3  # STOP (the model's fourth control)
    assert rates[inverse_dynamics(m, a, a + [0.1, 0.0, 0.0])] == 0.0
    assert rates[inverse_dynamics(m, a, a + [0.1, 0.0, 2e-4])] > 0  # a tiny left change: a full left turn
    assert rates[inverse_dynamics(m, a, a + [0.1, 0.0, -2e-4])] < 0
    assert rates[inverse_dynamics(m, np.array([0, 0, 3.14]), np.array([0.1, 0, -3.14]))] < 0  # not wrapped
    # the update count and the Bayes product by hand
    path = human_predictions(1.0, 25)["left"]
    e0 = m.learner.from_belief(np.array([0.8, 0.2]))
    b = np.array([0.8, 0.2])
    for i in range(1, 8):
        x = np.array([path[i - 1, 0], path[i - 1, 1], path[i - 1, 2] % (2 * np.pi)])
        pu = m.learner.likelihood(x[None])[0, inverse_dynamics(m, path[i - 1], path[i])]
        b = pu * b / np.sum(pu * b)
        b0 = np.clip(b[0], 1 / 19, 18 / 19)  # the reference's belief axis is clipped to [1/19, 18/19]
        b = np.array([b0, 1 - b0])
    assert tuple(m.learner.clip) == pytest.approx((1 / 19, 18 / 19))
    post = _belief_from_waypoints(m, e0, path, 1.3362)
    np.testing.assert_allclose(post, b, atol=1e-6)
    assert post[1] > 0.9  # g2 identified by waypoint 8 from a prior of 0.2
    assert _belief_from_waypoints(m, e0, path, 2 * PAPER.dt)[1] < 0.5  # the heuristic's one update: not yet

    class Cfg:
        prior, goal, seed = 0.8, "left", 0
    assert _belief_at(Cfg, path, float(PAPER.times[8]), "model-steps")[0][0] > 0.5  # the old default: wrong
    assert _belief_at(Cfg, path, float(PAPER.times[8]), "waypoints") == (pytest.approx(post), 7)
