"""The worst-case driver: its game tree against brute-force recursion and reach.exact_ttl_steps, and in
closed loop (max-ttl, commit) the guarantee (b >= 0.9 no later than the branch time) and its tightness
(reached within one step of the exact worst-case TTL of the true goal)."""
import json

import numpy as np
import pytest

import reach
from contingency import cli
from contingency.drivers.model import DriverContext
from contingency.drivers.registry import make_driver
from contingency.drivers.worst_case import INF_STEPS, WorstCaseTree, unique_rows
from contingency.episode.config import EpisodeConfig
from contingency.episode.run import run_episode

HEADINGS = np.array([0.0, np.pi / 4, -np.pi / 4, np.pi / 2, -np.pi / 2])
GOALS = np.array([[2.0, 2.0], [2.0, -2.0]])


def point_system(beta=2.0, speed=0.5):
    """A planar point with 5 headings, Boltzmann on -distance to two goals (exact-state likelihood)."""
    step = speed * np.stack([np.cos(HEADINGS), np.sin(HEADINGS)], axis=1)

    def dyn(x, u):
        return x + step[u]

    def lik(x):
        nxt = x[:, None, :] + step[None, :, :]
        q = -np.linalg.norm(nxt[:, :, None, :] - GOALS[None, None, :, :], axis=3)
        p = np.exp(beta * (q - q.max(axis=1, keepdims=True)))
        return p / p.sum(axis=1, keepdims=True)

    learner = reach.BayesLearner(lik, 2, "logodds")
    return reach.JointSystem(dyn, learner, 5, 2, likelihood=lik, dt=1.0, name="point")


def brute_force(system, query, z, r, tol=0.0):
    """T(z) = 0 in the target, else 1 + max over admissible u of T(f(z, u)); inf past ``r`` steps (recursive)."""
    if query.target(z[None], system)[0] <= tol:
        return 0.0
    if r == 0:
        return np.inf
    adm = query.admissible(z[None, :system.state_dim], system)[0]
    if not adm.any():
        return np.inf
    best = max(brute_force(system, query, system.step(z[None], u)[0], r - 1, tol) for u in np.flatnonzero(adm))
    return 1.0 + best if 1.0 + best <= r else np.inf


@pytest.mark.parametrize("hyp", [0, 1])
@pytest.mark.parametrize("delta", [0.2, 0.3])
def test_tree_equals_brute_force_and_exact_search(hyp, delta):
    system = point_system()
    query = reach.Query(reach.BeliefTarget(hyp, 0.9), reach.LikelyControls(hyp, delta), "max", on_empty="most-likely")
    rng = np.random.default_rng(hyp + 10 * int(delta * 100))
    z0 = np.column_stack([rng.uniform(-1, 1, 25), rng.uniform(-1.5, 1.5, 25), rng.uniform(-1.5, 1.5, 25)])
    horizon = 5
    want = np.array([brute_force(system, query, z, horizon) for z in z0])
    got = np.array([WorstCaseTree(system, query, z, horizon).ttl_steps for z in z0])
    np.testing.assert_array_equal(np.where(got >= 0, got, np.inf), want)
    np.testing.assert_array_equal(got, reach.exact_ttl_steps(system, query, z0, horizon))
    assert len(np.unique(got)) >= 3  # the test can tell answers apart


def test_following_the_tree_realises_its_value():
    """Played forward, the tree's best action lowers the remaining TTL by exactly one step each step, and
    the target is reached exactly at the tree's TTL (the max is attained)."""
    system = point_system()
    query = reach.Query(reach.BeliefTarget(0, 0.9), reach.LikelyControls(0, 0.25), "max", on_empty="most-likely")
    rng = np.random.default_rng(3)
    checked = 0
    for z0 in np.column_stack([rng.uniform(-1, 1, 30), rng.uniform(-1.5, 1.5, 30), rng.uniform(-1.5, 1.5, 30)]):
        tree = WorstCaseTree(system, query, z0, 6)
        t = tree.ttl_steps
        if t <= 0:
            continue
        z, level, row = z0, 0, 0
        for k in range(t):
            v = tree.value_steps(level, row)
            assert v == t - k
            u = tree.best_action(level, row)
            assert query.admissible(z[None, :2], system)[0, u]
            assert tree.action_values(level, row).max() == v - 1
            z = system.step(z[None], u)[0]
            nxt = tree.successor(level, row, u)
            if k < t - 1:
                assert nxt is not None and np.array_equal(tree.levels[level + 1][nxt], z)
                level, row = level + 1, nxt
        assert query.target(z[None], system)[0] <= 0 and nxt is None
        checked += 1
    assert checked >= 5


def test_inf_and_stuck_states():
    system = point_system()
    free = reach.Query(reach.BeliefTarget(0, 0.9), reach.AllControls(), "max")
    tree = WorstCaseTree(system, free, np.array([0.0, 0.0, 0.0]), 3)
    assert tree.ttl_steps == -1 and tree.value_steps(0, 0) == INF_STEPS  # an unrestricted human hides
    assert reach.exact_ttl_steps(system, free, np.array([0.0, 0.0, 0.0]), 3)[0] == -1
    learnt = WorstCaseTree(system, free, np.array([0.0, 0.0, 5.0]), 3)
    assert learnt.ttl_steps == 0 and learnt.levels == []


def test_unique_rows_matches_numpy():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 4, (500, 3)).astype(float)
    u, inv = unique_rows(a)
    u2, inv2 = np.unique(a, axis=0, return_inverse=True)
    np.testing.assert_array_equal(u, u2)
    np.testing.assert_array_equal(inv, np.asarray(inv2).ravel())
    np.testing.assert_array_equal(u[inv], a)


@pytest.mark.parametrize("kw, message", [({"steps": 0}, "steps"), ({"strategy": "min"}, "'max' query"),
                                          ({"z0": [0.0, 0.0]}, "z0 must be"), ({"max_nodes": 2}, "max_nodes=2")])
def test_tree_bad_input(kw, message):
    system = point_system()
    query = reach.Query(reach.BeliefTarget(0, 0.95), reach.AllControls(), kw.get("strategy", "max"))
    with pytest.raises(ValueError, match=message):
        WorstCaseTree(system, query, np.asarray(kw.get("z0", [0.0, 0.0, 0.0])), kw.get("steps", 4),
                      max_nodes=kw.get("max_nodes", 1000))


def test_driver_needs_a_reach_model():
    class NotReach:
        goal_names = ("straight", "left")
        turn_rates = np.array([-1.0, 0.0, 1.0])

    with pytest.raises(ValueError, match="reach intersection model"):
        make_driver("worst-case", DriverContext(NotReach(), "left"))
    with pytest.raises(ValueError, match="threshold must be"):
        DriverContext(NotReach(), "left", threshold=1.5)


# ---- closed loop on the highway preset (exact-state U^t) ----------------------------------------------------
LANE = (-2.0, -25.0, np.pi / 2)
OFF_CENTRE = (-2.6, -23.5, np.pi / 2 + 0.05)
WITNESSES = [((-2.108, -22.334, 1.5355), 0.379, "left"), ((-3.109, -17.711, 1.6521), 0.283, "straight")]
CASES = ([(s, p, g) for s in (LANE, OFF_CENTRE) for g in ("straight", "left") for p in (0.2, 0.5, 0.8)]
         + WITNESSES)


@pytest.mark.parametrize("start, prior, goal", CASES)
def test_worst_case_driver_meets_the_branch_time_tightly(start, prior, goal):
    cfg = EpisodeConfig(planner="max-ttl", goal=goal, prior=prior, driver="worst-case", execution="commit",
                        human_start=start, duration_s=3.5)
    rec = run_episode(cfg)
    dt = 0.1
    assert rec.admissible == "state" and rec.ttl_true_goal_exact is True
    assert rec.ttl_true_goal_s is not None and rec.branch_time_used_s is not None
    assert rec.ttl_true_goal_s <= rec.branch_time_used_s + 1e-9  # the branch time is the max over goals
    assert rec.confidence_reached_s is not None
    assert rec.confidence_reached_s <= rec.branch_time_used_s + 1e-9 and rec.guarantee_held is True  # guarantee
    assert abs(rec.confidence_reached_s - rec.ttl_true_goal_s) <= dt + 1e-9  # tightness: the bound is attained
    assert rec.inside_ut_share == 1.0 and rec.driver_fallback_steps == 0  # a human the model calls likely
    assert isinstance(rec.ttl_bounded_answers, int) and 0 <= rec.ttl_bounded_answers <= 2  # one answer, 2 goals


def test_worst_case_is_slower_to_read_than_the_rational_human():
    """The same start: the worst case takes at least as long as a rational driver, longer for some goal."""
    slower = 0
    for goal in ("straight", "left"):
        times = {}
        for driver in ("worst-case", "rational"):
            rec = run_episode(EpisodeConfig(planner="max-ttl", goal=goal, prior=0.5, driver=driver,
                                            execution="commit", duration_s=3.0))
            times[driver] = rec.confidence_reached_s
        assert times["rational"] is not None and times["worst-case"] >= times["rational"] - 1e-9
        slower += times["worst-case"] > times["rational"] + 1e-9
    assert slower >= 1


def test_node_set_reproduces_the_old_branch_time_at_the_witness():
    """With the node-snapped set (the old analysis) the left witness' branch time is 1.4 s; the exact-state
    set's worst case takes 1.5 s there, so only the exact-state branch time covers that human."""
    start, prior, goal = WITNESSES[0]
    node = run_episode(EpisodeConfig(planner="max-ttl", goal=goal, prior=prior, driver="worst-case",
                                     execution="commit", human_start=start, duration_s=2.0, admissible="node"))
    state = run_episode(EpisodeConfig(planner="max-ttl", goal=goal, prior=prior, driver="worst-case",
                                      execution="commit", human_start=start, duration_s=2.0))
    assert node.admissible == "node" and node.config["admissible"] == "node"
    assert "admissible" not in state.config  # records of the preset's set stay as they were
    assert node.branch_time_used_s == pytest.approx(1.4) and state.branch_time_used_s == pytest.approx(1.5)
    assert state.confidence_reached_s == pytest.approx(1.5)


def test_cli_human_start(capsys):
    base = ["run", "--planner", "max-ttl", "--goal", "left", "--prior", "0.379", "--driver", "worst-case",
            "--seed", "0", "--execution", "commit", "--duration", "2.0"]
    assert cli.main(base + ["--human-start=-2.108,-22.334,1.5355", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["config"]["human_start"] == [-2.108, -22.334, 1.5355]
    assert d["ttl_true_goal_s"] == pytest.approx(1.5) and d["confidence_reached_s"] == pytest.approx(1.5)
    for bad, message in (("-2,abc,1", "three finite numbers"), ("-2,-20", "three finite numbers"),
                         ("-2,-20,nan", "three finite numbers"), ("-2,-40,1.57", "y must be in [-28, 16]"),
                         ("30,-20,1.57", "x must be in [-12, 20]")):
        assert cli.main(base + [f"--human-start={bad}"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: --human-start") and message in err and "Traceback" not in err
    assert cli.main(base + ["--human-start=-2,-20,1", "--scene", "paper"]) == 2
    assert "for the highway scene" in capsys.readouterr().err


def test_admissible_config_field():
    assert EpisodeConfig(admissible="node").to_dict()["admissible"] == "node"
    assert "admissible" not in EpisodeConfig().to_dict()
    with pytest.raises(ValueError, match="admissible must be one of"):
        EpisodeConfig(admissible="grid")


def test_driver_over_budget_plays_the_most_likely_action(monkeypatch):
    """A tree that outgrows max_nodes: the most likely action, counted, retried after 1, 2, 4 ... steps."""
    from contingency.drivers import worst_case
    from contingency.human.model import load_human_model

    model = load_human_model(None)
    monkeypatch.setattr(worst_case.WorstCaseDriver, "max_nodes", 3)
    monkeypatch.setattr(worst_case, "_TREES", {})
    d = make_driver("worst-case", DriverContext(model, "left", threshold=0.27, confidence=0.9))
    x, b = np.array(LANE), np.array([0.8, 0.2])
    p = np.asarray(model.likelihood(x[None]))[0, :, 1]
    assert d.act(x, b, 0) == int(np.argmax(p)) and d.fallback_steps == 1 and d.tree_builds == 0
    assert len(worst_case._TREES) == 1  # the overflow is remembered for this start
    monkeypatch.setattr(worst_case.WorstCaseDriver, "max_nodes", 10**6)
    d.reset()
    u = d.act(x, b, 0)
    assert d.fallback_steps == 0 and d.tree_builds == 1 and d.tree_states > 1000
    assert p[u] >= 0.27  # inside the exact-state U^t


def test_true_goal_ttl_does_not_depend_on_the_planner():
    """ttl_true_goal_s is the true goal's own exact search, whatever the planner (max-ttl asks the TTL
    oracle, which may answer with a bound; the heuristic asks nothing) and equals reach.exact_ttl."""
    from contingency.human.model import load_human_model

    model = load_human_model(None)
    for goal, prior in (("left", 0.8), ("straight", 0.2)):
        kw = dict(goal=goal, prior=prior, driver="rational", execution="commit", duration_s=0.5)
        a = run_episode(EpisodeConfig(planner="max-ttl", **kw))
        b = run_episode(EpisodeConfig(planner="heuristic", **kw))
        assert a.ttl_true_goal_exact and b.ttl_true_goal_exact
        assert a.ttl_true_goal_s == b.ttl_true_goal_s and a.ttl_true_goal_s > 0
        g = ("straight", "left").index(goal)
        want = reach.exact_ttl(model.system, model.query(g, "max", 0.27, 0.9), model.joint_state(LANE, prior), 40)
        assert a.ttl_true_goal_s == pytest.approx(float(want[0]))
        assert b.ttl_bounded_answers is None and isinstance(a.ttl_bounded_answers, int)  # no oracle / one


def test_bounded_answers_count_this_episode_only():
    """ttl_bounded_answers counts the branch-time answers of the episode, not the shared oracle's history:
    an episode whose planner asks nothing (the adversarial driver builds the oracle) counts 0."""
    kw = dict(goal="left", prior=0.8, execution="commit", duration_s=0.3)
    first = run_episode(EpisodeConfig(planner="max-ttl", driver="rational", **kw))
    again = run_episode(EpisodeConfig(planner="max-ttl", driver="rational", **kw))
    assert first.ttl_bounded_answers == again.ttl_bounded_answers  # cached answers count again, per episode
    assert run_episode(EpisodeConfig(planner="heuristic", driver="adversarial", **kw)).ttl_bounded_answers == 0

