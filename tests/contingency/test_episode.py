"""Closed loop: online belief = reach's learner, fallbacks on planner failure, determinism."""

import math

import numpy as np
import pytest

from contingency.episode.record import TIMING_FIELDS
from contingency.episode.config import EpisodeConfig
from contingency.episode.run import run_episode
from contingency.planners.base import Planner, PlannerDiagnostics, PlannerOutput
from contingency.planners.registry import available_planners, register_planner

from tests.helpers.standins import DT, SPEED, TURN, StandInModel  # noqa: F401


from tests.helpers.planners import Creep


if "test-creep" not in available_planners():
    register_planner("test-creep", Creep)


def _cfg(**kw):
    base = dict(planner="test-creep", goal="left", prior=0.5, driver="noisily-rational", seed=1, duration_s=2.0)
    base.update(kw)
    return EpisodeConfig(**base)


def test_in_loop_belief_equals_reach_learner_on_same_observations():
    model = StandInModel()
    rec = run_episode(_cfg(), model=model)
    assert rec.steps == 20 and rec.observed_actions == rec.human_actions
    e = model.learner.from_belief(np.array([0.5, 0.5]))
    xs = np.array(rec.human_states)
    want = [0.5]
    for k, u in enumerate(rec.observed_actions):
        np.testing.assert_allclose(model.step(xs[k][None], np.array([u]))[0], xs[k + 1], atol=0)
        e = model.learner.update(e, xs[k][None], np.array([u]))
        want.append(model.learner.to_belief(e)[0, 0])
    assert rec.belief == want  # bit-identical: the same learner, the same observations
    assert rec.belief[-1] < 0.5  # a left-turning human lowers b(straight)


def test_planner_failure_is_caught_recorded_and_brakes():
    model = StandInModel()
    rec = run_episode(_cfg(planner_options={"fail_at": (3, 4), "fallback_at": (7,)}), model=model)
    assert rec.steps == 20
    assert [f["time_s"] for f in rec.planner_failures] == pytest.approx([0.3, 0.4])
    assert "solver exploded" in rec.planner_failures[0]["error"]
    assert rec.fallbacks == 3 and rec.fallback_kinds == {"brake": 2, "shared-segment": 1}
    assert [(round(f["time_s"], 9), f["fallback"]) for f in rec.fallback_events] == [(0.7, "shared-segment")]
    v = [s[3] for s in rec.robot_states]
    assert v[3] == pytest.approx(6.0) and v[5] < v[3]  # braked during the two failed steps
    assert min(v) >= 0.0
    assert rec.branch_times_s[3] is None and rec.branch_time_s == pytest.approx(0.3)


def test_same_seed_same_record_and_seed_matters():
    model = StandInModel()
    a = run_episode(_cfg(seed=7), model=model).to_dict()
    b = run_episode(_cfg(seed=7), model=model).to_dict()
    c = run_episode(_cfg(seed=8), model=model).to_dict()
    for rec in (a, b, c):
        for f in TIMING_FIELDS:
            rec.pop(f)
    assert a == b
    assert a["human_actions"] != c["human_actions"]


def test_record_fields_and_json():
    import json

    model = StandInModel()
    rec = run_episode(_cfg(duration_s=1.0), model=model)
    d = json.loads(json.dumps(rec.to_dict(), allow_nan=False))
    for key in ("collision", "min_distance_m", "goal_distance_m", "confidence_reached_s", "branch_time_s",
                "solve_ms_median", "fallbacks", "time_to_goal_s", "belief", "planner_failures"):
        assert key in d
    assert d["solve_ms_median"] == pytest.approx(1.0)
    # min distance is the true footprint distance along the recorded trajectories (sampled at least as finely)
    from contingency.road.footprints import signed_distance

    sampled = min(signed_distance(np.array(r[:3]), np.array(h)) for r, h in zip(rec.robot_states, rec.human_states))
    assert rec.min_distance_m <= sampled + 1e-12
    assert math.isfinite(rec.goal_distance_m) and not rec.collision


def test_collision_ends_episode():
    class HeadOn(StandInModel):
        human_start = (2.0, -2.0, np.pi / 2)

    rec = run_episode(_cfg(goal="straight", driver="rational", duration_s=3.0), model=HeadOn())
    assert rec.collision and rec.collision_time_s is not None and rec.steps < 30
    assert rec.min_distance_m < 1.0


def test_bad_config_rejected():
    with pytest.raises(ValueError, match="prior"):
        EpisodeConfig(prior=1.0)
    with pytest.raises(ValueError, match="goal must be one of"):
        EpisodeConfig(goal="right")
    with pytest.raises(ValueError, match="valid drivers"):
        EpisodeConfig(driver="ghost")
    with pytest.raises(ValueError, match="seed"):
        EpisodeConfig(seed=-3)
    with pytest.raises(ValueError, match="valid planners"):
        run_episode(EpisodeConfig(planner="no-such-planner"), model=StandInModel())


def test_timing_follows_the_planner_period_and_frames():
    from types import SimpleNamespace

    from contingency.episode.schedule import timing

    p = SimpleNamespace(config=SimpleNamespace(dt=0.2, substeps=4))
    assert timing(p, 0.1, None) == (2, 2, True)  # 0.05 s frames: plans execute exactly
    p = SimpleNamespace(config=SimpleNamespace(dt=0.2, substeps=3))
    assert timing(p, 0.1, None) == (2, 3, False)  # 1/30 s frames divide both 0.1 s and 1/15 s
    assert timing(SimpleNamespace(), 0.1, None) == (1, 2, False)
    assert timing(SimpleNamespace(), 0.1, 5) == (1, 5, False)


class Periodic(Creep):
    class config:  # noqa: N801 - mimics ContingencyConfig's fields
        dt = 0.2
        substeps = 4

    calls = 0

    def compute_plan(self, inp):
        Periodic.calls += 1
        assert abs(inp.time_s / 0.2 - round(inp.time_s / 0.2)) < 1e-9
        return PlannerOutput(0.5, 0.0, None, PlannerDiagnostics(solve_ms=1.0))


def test_planner_called_once_per_its_period_and_control_held():
    if "test-periodic" not in available_planners():
        register_planner("test-periodic", Periodic)
    Periodic.calls = 0
    rec = run_episode(_cfg(planner="test-periodic", duration_s=1.0), model=StandInModel())
    assert Periodic.calls == 5 and rec.control_period_s == pytest.approx(0.2)
    assert rec.plan_exact_execution and rec.sim_dt_s == pytest.approx(0.05)
    v = np.array([s[3] for s in rec.robot_states])
    np.testing.assert_allclose(np.diff(v), 0.05, atol=1e-12)  # 0.5 m/s^2 held every step


# ---- with reach's real highway model (slow: the Q tables and value functions are built or loaded) -------
# The oracle's TTL is reach.exact_ttl of the model's own game (TTLOracle(exact=True), the default): an upper
# bound for every human inside U^t, so the adversary must be confident no later than it (no tolerance).
# Starts on the lane centre and half-way between the 1 m joint-grid nodes (x = -1.5 m), where the grid
# TTL used to be up to 1.6 s short.


@pytest.fixture(scope="module")
def real():
    from contingency.episode.setup import get_oracle
    from contingency.human.model import load_human_model

    model = load_human_model()
    return model, get_oracle(model)


@pytest.mark.slow
def test_real_model_human_moves_exactly_and_belief_equals_learner(real):
    model, _ = real
    rec = run_episode(_cfg(goal="left", duration_s=4.0), model=model)
    xs = np.array(rec.human_states)
    e = model.learner.from_belief(np.array([0.5, 0.5]))
    want = [0.5]
    for k, u in enumerate(rec.human_actions):
        assert np.array_equal(model.step(xs[k][None], np.array([u]))[0], xs[k + 1])  # bit-exact
        if rec.human_goal_reached_s is None or (k + 1) * model.dt <= rec.human_goal_reached_s + 1e-9:
            e = model.learner.update(e, xs[k][None], np.array([u]))
        want.append(model.learner.to_belief(e)[0, 0])
    assert rec.observed_actions == rec.human_actions
    assert rec.belief == want
    assert rec.belief[-1] < 0.1  # the left turn is learnt


@pytest.mark.slow
@pytest.mark.parametrize("xh, y0", [(-2.0, -25.0), (-2.0, -19.0), (-1.5, -25.0), (-1.5, -20.5)])
def test_adversary_with_max_ttl_learns_within_worst_case_ttl(real, xh, y0):
    model, oracle = real
    gidx = {g: i for i, g in enumerate(model.goal_names)}
    for goal in ("straight", "left"):
        for prior in (0.2, 0.5, 0.8):
            x0 = np.array([xh, y0, np.pi / 2])
            ttl = oracle.ttl_s(x0, prior)[goal]
            assert math.isfinite(ttl)
            rec = run_episode(EpisodeConfig(planner="max-ttl", driver="adversarial", goal=goal, prior=prior,
                                            seed=0, duration_s=4.0, human_start=tuple(x0)),
                              model=model, oracle=oracle)
            assert rec.branch_time_s == pytest.approx(oracle.branch_time_s(x0, prior))
            assert rec.planner_failures == []
            assert rec.confidence_reached_s is not None, (goal, prior)
            assert rec.confidence_reached_s <= ttl + 1e-9, (goal, prior, ttl)
            assert ttl <= rec.branch_time_s + 1e-9
            # the adversary stayed legal: every action in U^t = {u : P(u | x, g*) >= 0.27}
            xs = np.array(rec.human_states[:-1])
            p = model.likelihood(xs)[np.arange(len(xs)), np.array(rec.human_actions), gidx[goal]]
            assert np.all(p >= 0.27 - 1e-12)


@pytest.mark.slow
def test_real_planner_same_seed_same_record_and_no_class_mutation(real):
    from contingency.sim.world import highway_env_class_state as _class_attributes

    model, oracle = real
    before = _class_attributes()
    cfg = EpisodeConfig(planner="max-ttl", goal="straight", prior=0.2, driver="noisily-rational", seed=4,
                        duration_s=3.0)
    a = run_episode(cfg, model=model, oracle=oracle).to_dict()
    b = run_episode(cfg, model=model, oracle=oracle).to_dict()
    assert _class_attributes() == before
    for rec in (a, b):
        for f in TIMING_FIELDS:
            rec.pop(f)
    assert a == b


@pytest.mark.slow
def test_real_planner_failure_is_a_recorded_fallback(real):
    model, oracle = real
    # robot put nose to nose with the oncoming human: the optimiser cannot start collision-free
    cfg = EpisodeConfig(planner="safeguard-all", goal="straight", prior=0.5, driver="rational", seed=0,
                        duration_s=1.0, robot_start=(-2.0, -17.5, -np.pi / 2), robot_speed=0.0)
    rec = run_episode(cfg, model=model, oracle=oracle)
    assert rec.fallbacks >= 1 and rec.fallback_kinds
    assert rec.collision and rec.min_distance_m < 0.5


@pytest.mark.slow
def test_plans_execute_in_the_simulator_as_the_planner_predicted(real):
    from contingency.episode.schedule import timing
    from contingency.planners import PlannerInput, make_planner
    from contingency.sim.world import IntersectionWorld, WorldConfig, model_step_fn

    model, _ = real
    planner = make_planner("safeguard-all", model=model)
    period, n_sub, exact = timing(planner, model.dt, None)
    assert exact, "planner frames should coincide with the simulator's"
    world = IntersectionWorld(WorldConfig(model_dt=model.dt, n_substeps=n_sub, human_start=model.config.start),
                              model_step_fn(model), model.speed)
    world.reset(0)
    for _ in range(3):
        out = planner.plan(PlannerInput(time_s=world.time_s, robot_state=world.robot_state,
                                        human_history=world.human_state[None], belief=np.array([0.5, 0.5])))
        assert out.diagnostics.success
        for _ in range(period):
            world.advance(out.acceleration, out.steering, 1)
        np.testing.assert_allclose(world.robot_state, out.plan.shared.states[1], atol=1e-9)


def test_timing_period_three_model_steps():
    from types import SimpleNamespace

    from contingency.episode.schedule import timing

    assert timing(SimpleNamespace(config=SimpleNamespace(dt=0.3, substeps=3)), 0.1, None) == (3, 1, True)


@pytest.mark.parametrize("dt", [0, -0.2, 0.15, float("nan"), float("inf"), "0.2", True, 0.05])
def test_a_planner_period_that_is_no_whole_number_of_model_steps_is_refused(dt):
    """A plug-in's config.dt of 0, -0.2 or 0.15 s used to become the model's 0.1 s silently."""
    from types import SimpleNamespace

    from contingency.episode.schedule import timing

    with pytest.raises(ValueError, match=r"planner config\.dt must be a positive multiple of the model step 0\.1 s"):
        timing(SimpleNamespace(config=SimpleNamespace(dt=dt, substeps=2)), 0.1, None)
    with pytest.raises(ValueError, match="config.substeps"):
        timing(SimpleNamespace(config=SimpleNamespace(dt=0.2, substeps=0)), 0.1, None)


# ---- commit execution (plan once, shared segment, argmax-belief branch, open loop) ------------------------
class TreeOnce(Planner):
    """Returns a fixed contingency tree (controls per hypothesis differ) with a 0.2 s period."""

    class config:  # noqa: N801 - mimics ContingencyConfig's fields
        dt = 0.2
        substeps = 4

    calls = 0
    N = 8

    def __init__(self, kb=3):
        self.kb = kb

    def name(self):
        return "test-tree"

    def compute_plan(self, inp):
        from contingency.planners.base import Plan, Trajectory

        TreeOnce.calls += 1
        kb, n = self.kb, self.N
        t = inp.time_s + 0.2 * np.arange(n + 1)
        shared_u = np.column_stack([0.1 * np.arange(1, kb + 1), np.zeros(kb)])  # 0.1, 0.2, 0.3 m/s^2
        branch_u = {"straight": np.column_stack([-np.ones(n - kb), np.zeros(n - kb)]),  # brake to yield
                    "left": np.column_stack([np.full(n - kb, 0.5), np.full(n - kb, 0.05)])}
        dummy = np.zeros((n + 1, 4))
        plan = Plan(shared=Trajectory(t[:kb + 1], dummy[:kb + 1], shared_u),
                    branches={h: Trajectory(t[kb:], dummy[kb:], u) for h, u in branch_u.items()})
        return PlannerOutput(float(shared_u[0, 0]), 0.0, plan,
                             PlannerDiagnostics(solve_ms=1.0, branch_time_s=0.5, k_b=kb))


if "test-tree" not in available_planners():
    register_planner("test-tree", TreeOnce)


class NearFork(StandInModel):
    human_start = (-2.0, -14.0, np.pi / 2)  # the left-turner turns after 0.33 s: informative by 0.6 s


@pytest.mark.parametrize("goal,prior,kb,want", [
    ("left", 0.95, 2, "straight"), ("straight", 0.2, 2, "left"),  # 0.4 s: nothing learnt, the prior decides
    ("left", 0.95, 4, "left"), ("straight", 0.2, 4, "straight"),  # 0.8 s: the turn (or not) has been seen
    ("left", 0.5, 3, "left")])
def test_commit_executes_shared_segment_then_argmax_branch_open_loop(goal, prior, kb, want):
    TreeOnce.calls = 0
    rec = run_episode(_cfg(planner="test-tree", goal=goal, prior=prior, duration_s=5.0, execution="commit",
                           planner_options={"kb": kb}), model=NearFork())
    assert TreeOnce.calls == 1  # planned once, at t = 0
    n, period = TreeOnce.N, 2
    assert rec.end_reason == "plan-end" and rec.steps == n * period  # stops at the plan's end (1.6 s)
    assert rec.branch_taken_s == pytest.approx(kb * 0.2)
    k_b = kb * period
    # the chosen branch is the argmax of the belief learnt by the branch instant (b(straight) at step k_b)
    assert rec.belief_at_branch == rec.belief[k_b]
    assert rec.chosen_branch == ("straight" if rec.belief[k_b] >= 0.5 else "left") == want
    shared = [[0.1 * (k // period + 1), 0.0] for k in range(k_b)]
    branch = {"straight": [-1.0, 0.0], "left": [0.5, 0.05]}[want]
    np.testing.assert_allclose(rec.applied_controls[:k_b], shared, atol=1e-12)
    np.testing.assert_allclose(rec.applied_controls[k_b:], [branch] * (len(rec.applied_controls) - k_b),
                               atol=1e-12)


def test_commit_with_a_planless_planner_records_a_failure_and_brakes():
    rec = run_episode(_cfg(execution="commit", duration_s=1.0), model=StandInModel())  # test-creep: no plan
    assert len(rec.planner_failures) == 1 and "contingency plan" in rec.planner_failures[0]["error"]
    assert rec.chosen_branch is None and rec.end_reason == "duration"
    v = [s[3] for s in rec.robot_states]
    assert v[-1] == pytest.approx(0.0) and all(b <= a + 1e-12 for a, b in zip(v, v[1:]))


def test_receding_records_no_branch_choice_and_execution_is_validated():
    rec = run_episode(_cfg(duration_s=0.5), model=StandInModel())
    assert rec.execution == "receding" and rec.chosen_branch is None and rec.belief_at_branch is None
    assert len(rec.applied_controls) == rec.steps
    with pytest.raises(ValueError, match="execution"):
        EpisodeConfig(execution="open-loop")


@pytest.mark.slow
def test_real_planner_commit_executes_the_planned_tree(real):
    """Commit mode with the real optimiser: the simulator reproduces the t = 0 plan's shared segment and
    then the chosen branch's states (plans execute exactly), and the choice is the argmax belief."""
    from contingency.planners import ContingencyConfig, PlannerInput, make_planner
    from contingency.sim.world import DEFAULT_ROBOT_START

    model, oracle = real
    ccfg = ContingencyConfig(max_wall_s=60.0)  # the single t = 0 solve must not depend on machine load
    cfg = EpisodeConfig(planner="heuristic", goal="straight", prior=0.2, driver="rational", seed=0,
                        execution="commit", planner_options={"config": ccfg})
    rec = run_episode(cfg, model=model, oracle=oracle)
    planner = make_planner("heuristic", model=model, config=ccfg)
    out = planner.plan(PlannerInput(time_s=0.0, robot_state=np.array([*DEFAULT_ROBOT_START, 6.0]),
                                    human_history=np.array([model.config.start]), belief=np.array([0.2, 0.8])))
    assert out.diagnostics.success and rec.fallbacks == 0 and rec.planner_failures == []
    plan, kb, period = out.plan, out.diagnostics.k_b, 2
    assert rec.branch_taken_s == pytest.approx(kb * 0.2)
    assert rec.chosen_branch == ("straight" if rec.belief[kb * period] >= 0.5 else "left")
    want = np.vstack([plan.shared.states, plan.branches[rec.chosen_branch].states[1:]])
    got = np.array(rec.robot_states)[::period]
    n = min(len(got), len(want))
    assert n > kb + 3
    np.testing.assert_allclose(got[:n], want[:n], atol=1e-6)


def test_adaptive_ttl_countdown_replans_are_recorded():
    """adaptive-ttl's replans answered by the counted-down start TTL (the exact re-query outgrew its
    budget) are counted in the record; other planners record None."""

    class OverBudget:  # full query: 1.5 s; every budgeted re-query: over budget
        calls = 0

        def branch_time_s(self, x_h, b):
            return 1.5

        def branch_time_bounded_s(self, x_h, b, max_nodes):
            OverBudget.calls += 1
            return None

    rec = run_episode(_cfg(planner="adaptive-ttl", duration_s=1.0, execution="receding"), model=StandInModel(),
                      oracle=OverBudget())
    assert OverBudget.calls > 0 and rec.ttl_countdown_replans == OverBudget.calls
    assert run_episode(_cfg(duration_s=0.5), model=StandInModel()).ttl_countdown_replans is None
