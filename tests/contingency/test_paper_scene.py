"""The paper scene (Table I protocol): geometry, metrics, spline-search, pooling, determinism."""
from __future__ import annotations

import math

import numpy as np
import pytest

from contingency.drivers import DriverContext, make_driver
from contingency.episode import EpisodeConfig, run_episode
from contingency.paper_episode import footprint_min_distance, paper_efficiency, paper_safety
from contingency.paper_table import paper_rows, split_planner
from contingency.planners.registry import available_planners
from contingency.planners.spline_search import (SplineSearchConfig, build_search_table, contingency_search,
                                                feasible, single_spline_search, spline)
from contingency.scenes import (PAPER, from_highway_frame, human_predictions, obstacle_reward, paper_geometry,
                                to_highway_frame)
from contingency.store import StoredEpisode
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
    from contingency.scenes import paper_model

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
    assert all(len(v) == 18 for v in by_row.values()) and len(by_row) == 14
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
    from contingency.store import EpisodeStore
    from contingency.sweep import run_sweep
    from contingency.table import build_table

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
    from contingency.scenes import paper_model, paper_ttl_s
    from reach.scenarios.intersection import ttl_oracle

    for p in (0.2, 0.5, 0.8):
        assert paper_ttl_s(p)["max"] == pytest.approx(1.3362, abs=1e-4)
    exact = ttl_oracle(paper_model(), exact=True)
    from contingency.scenes import PAPER

    assert exact.branch_time_s(np.asarray(PAPER.human_start), np.array([0.5, 0.5])) == pytest.approx(1.4253, abs=1e-4)
