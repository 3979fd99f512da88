"""Three-way intent: the K = 3 contingency tree, the right-turn route and predictions,
the drivers of every goal, three-goal episodes and sweeps."""
import math

import numpy as np
import pytest

from contingency.planners.branching import FixedBranchTime
from contingency.road.geometry import HYPOTHESES_3WAY, IntersectionGeometry
from contingency.planners import ContingencyConfig, ContingencyPlanner, PlannerInput, make_planner
from contingency.human.prediction import RouteFollowingPredictor
from contingency.road.footprints import collision_clearance
from contingency.road.bicycle import rollout

CFG3 = ContingencyConfig(hypotheses=HYPOTHESES_3WAY)
GEO = IntersectionGeometry()
ROUTE = GEO.robot_route()
FAR = np.array([-60.0, -60.0, 0.0])


class FixedPredictor:
    def __init__(self, poses):
        self.poses = poses

    def predict(self, human_state, steps, dt):
        return {h: np.repeat(np.asarray(p, float)[None], steps + 1, axis=0) for h, p in self.poses.items()}


def _inp(x0, belief, t=0.0):
    return PlannerInput(t, np.asarray(x0, float), np.array([[-2.0, -25.0, math.pi / 2]]), np.asarray(belief, float))


@pytest.fixture(scope="module")
def tree3():
    """'straight': a car parked on the robot's route 25 m ahead; 'right': one parked in the west exit
    beyond the turn; 'left': nobody near."""
    x0 = np.r_[ROUTE.pose_at(85.0), 7.0]
    poses = {"straight": ROUTE.pose_at(110.0), "left": FAR, "right": ROUTE.pose_at(128.0)}
    return x0, poses


def test_three_branch_tree_shares_first_kb_controls_bit_identically(tree3):
    x0, poses = tree3
    for tb, kb in ((0.2, 1), (1.0, 5)):
        pl = ContingencyPlanner(FixedBranchTime(tb), FixedPredictor(poses), CFG3)
        out = pl.plan(_inp(x0, (0.4, 0.3, 0.3)))
        d = out.diagnostics
        assert d.success and d.k_b == kb
        assert set(pl.last_tree) == set(HYPOTHESES_3WAY) and set(out.plan.branches) == set(HYPOTHESES_3WAY)
        u0 = pl.last_tree["straight"][1]
        for h in HYPOTHESES_3WAY:
            xs, us = pl.last_tree[h]
            assert np.array_equal(us[:kb], u0[:kb])  # bit-identical shared controls
            assert np.max(np.abs(rollout(x0, us, CFG3.dt, CFG3.substeps) - xs)) <= 1e-6
            # branch h avoids prediction h; the shared segment avoids all three
            assert collision_clearance(xs[1:], out.plan.predictions[h][1:], CFG3.collision, CFG3.discs,
                                       CFG3.margin).min() >= -1e-6
            for o in HYPOTHESES_3WAY:
                assert collision_clearance(xs[1:kb + 1], out.plan.predictions[o][1:kb + 1], CFG3.collision,
                                           CFG3.discs, CFG3.margin).min() >= -1e-6
        # the obstacles make the branches differ after the branch time
        assert np.max(np.abs(pl.last_tree["straight"][1][kb:] - pl.last_tree["left"][1][kb:])) > 0.1
        assert pl.last_constraint_violation() <= 1e-6


def test_three_branch_tree_prunes_an_unlikely_goal(tree3):
    x0, poses = tree3
    pl = ContingencyPlanner(FixedBranchTime(0.6), FixedPredictor(poses), CFG3)
    out = pl.plan(_inp(x0, (0.5, 0.495, 0.005)))
    assert out.diagnostics.success and set(out.plan.branches) == {"straight", "left"}


def test_right_route_matches_highway_env_lane():
    from highway_env.envs.intersection_env import IntersectionEnv
    from highway_env.vehicle.behavior import IDMVehicle

    saved = {k: getattr(IDMVehicle, k) for k in ("DISTANCE_WANTED", "TIME_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN")
             if hasattr(IDMVehicle, k)}
    env = IntersectionEnv()
    try:
        env.reset(seed=0)
        net = env.unwrapped.road.network
        route = GEO.human_routes_3way()["right"]
        for lane_id, seg, off in zip(route.lane_ids, route.segments, route.offsets):
            lane = net.get_lane(lane_id)
            assert lane.length == pytest.approx(seg.length, abs=1e-9)
            for s in np.linspace(0.0, lane.length, 9):
                assert np.allclose(route.pose_at(off + s)[:2], lane.position(s, 0.0), atol=1e-9)
    finally:
        env.close()
        for k, v in saved.items():
            setattr(IDMVehicle, k, v)


def test_route_predictor_follows_the_right_turn():
    p = RouteFollowingPredictor(6.0, GEO, HYPOTHESES_3WAY, routes=GEO.human_routes_3way())
    pred = p.predict(np.array([-2.0, -25.0, math.pi / 2]), 30, 0.2)
    assert set(pred) == set(HYPOTHESES_3WAY)
    r = pred["right"]
    # ends in the west exit lane (y = -2), heading west, at constant speed
    assert abs(r[-1, 1] + 2.0) < 0.3 and abs(math.cos(r[-1, 2]) + 1.0) < 1e-2 and r[-1, 0] < -11
    steps = np.hypot(*np.diff(r[:, :2], axis=0).T)
    assert np.allclose(steps, 1.2, atol=0.05)
    pl = make_planner("heuristic", config={"hypotheses": list(HYPOTHESES_3WAY)})
    assert set(pl.predictor.predict(np.array([-2.0, -25.0, math.pi / 2]), 5, 0.2)) == set(HYPOTHESES_3WAY)


def test_three_goal_episode_config_and_sweep_switch():
    from contingency.episode.config import EpisodeConfig
    from contingency.sweep import SweepSpec, expand

    c = EpisodeConfig(goal="right", goals=("straight", "left", "right"), belief0=(0.2, 0.2, 0.6))
    assert c.prior == pytest.approx(0.2) and np.allclose(c.initial_belief(), [0.2, 0.2, 0.6])
    assert EpisodeConfig(goals=("straight", "left", "right"), prior=0.4).initial_belief() == pytest.approx([0.4, 0.3, 0.3])
    assert "goals" not in EpisodeConfig().to_dict()  # two-goal records unchanged
    with pytest.raises(ValueError, match="goal must be"):
        EpisodeConfig(goal="right")
    with pytest.raises(ValueError, match="belief0"):
        EpisodeConfig(goals=("straight", "left", "right"), belief0=(0.5, 0.5))
    with pytest.raises(ValueError, match="goals"):
        EpisodeConfig(goals=("left", "right"))
    spec = SweepSpec.from_dict({"planners": ["heuristic", "safeguard-all"], "drivers": ["rational"],
                                "priors": {"correct": 0.8}, "scene": {"goals": ["straight", "left", "right"]}})
    eps = expand(spec)
    assert {e.key["goal"] for e in eps} == set(HYPOTHESES_3WAY)
    for e in eps:
        assert e.params["goals"] == list(HYPOTHESES_3WAY)
        b = dict(zip(HYPOTHESES_3WAY, e.params["belief0"]))
        if e.key["prior"] == "correct":
            assert b[e.key["goal"]] == pytest.approx(0.8) and sum(b.values()) == pytest.approx(1.0)
        else:
            assert np.allclose(e.params["belief0"], 1 / 3)
    with pytest.raises(ValueError, match="scene.goals"):
        SweepSpec.from_dict({"planners": ["heuristic"], "drivers": ["rational"], "scene": {"goals": ["left", "right"]}})


def test_three_goal_commit_episode_takes_one_of_three_branches():
    """A real three-goal episode (heuristic branch time: no TTL solve needed) with a rational right-turner."""
    from contingency.episode.config import EpisodeConfig
    from contingency.episode.run import run_episode

    rec = run_episode(EpisodeConfig(planner="heuristic", goal="right", goals=HYPOTHESES_3WAY, driver="rational",
                                    belief0=(0.4, 0.3, 0.3), execution="commit", seed=0, duration_s=6.0))
    assert not rec.planner_failures and rec.chosen_branch in HYPOTHESES_3WAY
    assert tuple(rec.config["goals"]) == HYPOTHESES_3WAY and rec.belief[0] == pytest.approx(0.4)
    assert rec.human_goal_reached_s is not None  # the rational right-turner reaches the west exit


def test_three_way_sweep_spec_file_expands_over_three_true_goals():
    from pathlib import Path

    from contingency.sweep import expand, load_spec

    spec = load_spec(Path(__file__).resolve().parents[2] / "experiments" / "driving_table_3way.toml")
    eps = expand(spec)
    assert {e.key["goal"] for e in eps} == set(HYPOTHESES_3WAY) and len(eps) == 3 * 8 * 10
    quick = load_spec(Path(__file__).resolve().parents[2] / "experiments" / "driving_table_quick.toml",
                      ['scene.goals=["straight","left","right"]'])
    assert quick.goals == HYPOTHESES_3WAY and quick.episode["goals"] == list(HYPOTHESES_3WAY)


@pytest.mark.parametrize("tb", [0.2, 1.0, 6.0])
def test_compact_tree_has_the_offset_trees_optimum(tree3, tb):
    """The compact three-branch NLP (default for >= 3 goals: branch controls m U0 + (1 - m) V_g with
    simple bounds, collisions on each branch's own states, shared copies merged afterwards) solves the
    same problem as the original offset form U0 + (1 - m) D_g: the same tree within 1e-3, and its
    shared segment (states and controls) is bit-identical across branches."""
    x0, poses = tree3
    trees = {}
    for form in ("offset", "compact"):
        cfg = ContingencyConfig(hypotheses=HYPOTHESES_3WAY, tree_form=form)
        pl = ContingencyPlanner(FixedBranchTime(tb), FixedPredictor(poses), cfg)
        assert pl._nlp.compact == (form == "compact")
        out = pl.plan(_inp(x0, (0.4, 0.3, 0.3)))
        assert out.diagnostics.success and pl.last_constraint_violation() <= 1e-6
        trees[form] = (pl.last_tree, out.diagnostics.k_b)
    (old, kb), (new, kb2) = trees["offset"], trees["compact"]
    assert kb == kb2
    for h in HYPOTHESES_3WAY:
        assert np.max(np.abs(old[h][0] - new[h][0])) <= 1e-3 and np.max(np.abs(old[h][1] - new[h][1])) <= 1e-3
        assert np.array_equal(new[h][0][:kb + 1], new["straight"][0][:kb + 1])
        assert np.array_equal(new[h][1][:kb], new["straight"][1][:kb])


def test_tree_form_default_and_validation():
    from contingency.planners.contingency import _nlp_for
    assert _nlp_for(CFG3).compact  # "auto": compact for three hypotheses
    assert not _nlp_for(ContingencyConfig()).compact  # ... the original form for two (documented tables)
    assert not _nlp_for(ContingencyConfig(hypotheses=HYPOTHESES_3WAY, tree_form="offset")).compact
    with pytest.raises(ValueError, match="tree_form"):
        ContingencyConfig(tree_form="dense")


@pytest.mark.parametrize("hyps", [("straight", "left"), HYPOTHESES_3WAY])
def test_parameter_packing_and_dual_shift_match_their_references(hyps):
    """pack_params (numpy) equals CasADi's pack_p; shift_duals' gather index equals shifting every
    (rows, N) block by j columns with the last column repeated."""
    from contingency.planners.contingency import _nlp_for
    rng = np.random.default_rng(3)
    nlp = _nlp_for(ContingencyConfig(hypotheses=hyps))
    N, K = nlp.N, nlp.K
    x0, up, w = rng.normal(size=4), rng.normal(size=2), rng.random(K)
    preds, shared = [rng.normal(size=(N + 1, 3)) for _ in range(K)], (np.arange(N + 1) <= 4).astype(float)
    ref = np.array(nlp.pack_p(x0, up, *[q.T for q in preds], w, shared[None, :])).ravel()
    assert np.array_equal(nlp.pack_params(x0, up, preds, w, shared), ref)

    def shifted(vec, rows, j):
        out, a = [], 0
        for r in rows:
            B = vec[a:a + r * N].reshape((r, N), order="F")
            out.append(np.hstack([B[:, j:], np.repeat(B[:, -1:], j, axis=1)]).ravel(order="F"))
            a += r * N
        return np.concatenate(out)
    lg, lx = rng.normal(size=nlp.n_g), rng.normal(size=nlp.n_x)
    for j in (1, 3, N - 1):
        g2, x2 = nlp.shift_duals(lg, lx, j)
        assert np.array_equal(g2, shifted(lg, nlp.g_blocks, j))
        assert np.array_equal(x2, shifted(lx, [r for r, _ in nlp.var_shapes], j))


@pytest.mark.parametrize("hyps", [("straight", "left"), HYPOTHESES_3WAY])
def test_buffered_solver_and_constraint_calls_equal_casadis_dict_calls(hyps, tree3):
    """The planner calls Ipopt and the constraint check through CasADi's zero-copy buffers
    (_Evaluator); the numbers must equal the plain ``Function(**kw)`` calls bit for bit, inputs left out
    must take the Function's defaults, and the stats must be the buffered call's."""
    import casadi as ca
    from contingency.planners.contingency import _nlp_for
    from contingency.planners.contingency.nlp import _Evaluator
    nlp = _nlp_for(ContingencyConfig(hypotheses=hyps))
    x0, poses = tree3
    preds = [np.repeat(np.asarray(poses[h], float)[None], nlp.N + 1, axis=0) for h in hyps]
    shared = (np.arange(nlp.N + 1) <= 3).astype(float)
    p = nlp.pack_params(x0, np.zeros(2), preds, np.full(nlp.K, 1.0 / nlp.K), shared)
    X = rollout(x0, np.zeros((nlp.N, 2)), 0.2, 2)[1:].T
    guess = nlp.pack([X] * nlp.K, np.zeros((2, nlp.N)), [np.zeros((2, nlp.N))] * (nlp.K - 1))
    got = nlp.cold(x0=guess, p=p, lbg=nlp.lbg, ubg=nlp.ubg)
    ref = {k: np.array(v).ravel() for k, v in nlp.solver(x0=guess, p=p, lbg=nlp.lbg, ubg=nlp.ubg).items()}
    assert nlp.cold.stats()["success"] and nlp.cold.stats()["iter_count"] == nlp.solver.stats()["iter_count"]
    for k in ("x", "f", "g", "lam_g", "lam_x"):
        assert np.array_equal(got[k], ref[k]), k
    warm = nlp.warm(x0=got["x"], p=p, lbg=nlp.lbg, ubg=nlp.ubg, lam_g0=got["lam_g"], lam_x0=got["lam_x"])
    wref = nlp.warm_solver(x0=got["x"], p=p, lbg=nlp.lbg, ubg=nlp.ubg, lam_g0=got["lam_g"], lam_x0=got["lam_x"])
    assert np.array_equal(warm["x"], np.array(wref["x"]).ravel())
    assert np.array_equal(nlp.constraints(got["x"], p), np.array(nlp.g_fun(got["x"], p)).ravel())
    # a port left out takes the default (here lbx = -inf, ubx = +inf: the NLP has no variable bounds)
    a, b = ca.SX.sym("a", 2), ca.SX.sym("b", 2)
    f = ca.Function("f", [a, b], [a * b + 1], ["a", "b"], ["c"], {"default_in": [0.0, 3.0]})
    ev = _Evaluator(f)
    assert np.array_equal(ev(a=np.array([1.0, 2.0]))["c"], [4.0, 7.0])
    assert np.array_equal(ev(a=np.array([1.0, 2.0]), b=np.array([0.5, 0.5]))["c"], [1.5, 2.0])
