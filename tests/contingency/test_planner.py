"""The contingency optimiser: feasibility of its plans, the tree structure, beliefs, failures, inputs."""

import math

import numpy as np
import pytest

from contingency.planners.branching import FixedBranchTime, SafeguardAll
from contingency.road.geometry import HYPOTHESES, IntersectionGeometry
from contingency.planners import ContingencyConfig, ContingencyPlanner, PlannerInput
from contingency.road.footprints import CapsuleFootprint, DiscFootprint, collision_clearance
from contingency.road.bicycle import bicycle_step, rollout

CFG = ContingencyConfig()
N, DT = CFG.horizon_steps, CFG.dt
ROUTE = IntersectionGeometry().robot_route()


class FixedPredictor:
    """Test double: each hypothesis' human pose per step given explicitly (or stationary)."""

    def __init__(self, poses: dict):
        self.poses = poses

    def predict(self, human_state, steps, dt):
        out = {}
        for h, p in self.poses.items():
            p = np.asarray(p, float)
            out[h] = np.repeat(p[None], steps + 1, axis=0) if p.ndim == 1 else p[: steps + 1]
        return out


FAR = np.array([-60.0, -60.0, 0.0])


def route_pose(s):
    return ROUTE.pose_at(s)


def inp(state, belief=(0.5, 0.5), t=0.0, branch_time_s=None, human=(-2.0, -25.0, math.pi / 2)):
    return PlannerInput(t, np.asarray(state, float), np.asarray([human], float), np.asarray(belief, float),
                        branch_time_s)


def robot_on_route(s, v):
    x, y, h = route_pose(s)
    return np.array([x, y, h, v])


def clearance(states, human):
    """Per step, the optimiser's collision-model clearance (m) with the base margin (no growth)."""
    return collision_clearance(states, human, CFG.collision, CFG.discs, CFG.margin)


@pytest.fixture(scope="module")
def parked():
    """'straight' = a car parked on the robot's route 25 m ahead, 'left' = nobody near."""
    x0 = robot_on_route(85.0, 7.0)
    return x0, {"straight": route_pose(110.0), "left": FAR}


def test_solution_meets_dynamics_and_constraints(parked):
    x0, poses = parked
    pl = ContingencyPlanner(FixedBranchTime(0.6), FixedPredictor(poses), CFG)
    out = pl.plan(inp(x0))
    d = out.diagnostics
    assert d.success and d.fallback is None and d.status == "Solve_Succeeded"
    assert d.k_b == 3 and d.iterations > 0 and d.solve_ms > 0 and d.wall_ms >= d.solve_ms
    kb = d.k_b
    for g, h in enumerate(HYPOTHESES):
        states, controls = pl.last_tree[h]
        # dynamics: the plan is exactly what the simulator's bicycle does with these controls
        assert np.max(np.abs(rollout(x0, controls, DT, CFG.substeps) - states)) <= 1e-6
        assert np.all(states[:, 3] >= -1e-6) and np.all(states[:, 3] <= CFG.v_max + 1e-6)
        assert np.all(controls[:, 0] >= CFG.a_min - 1e-6) and np.all(controls[:, 0] <= CFG.a_max + 1e-6)
        assert np.all(np.abs(controls[:, 1]) <= CFG.steer_max + 1e-6)
        _, e = ROUTE.frenet(states[1:, 0], states[1:, 1])
        assert np.all(np.abs(e) <= 1.0 + 1e-6)
        # collisions: branch h clear of prediction h everywhere, of every prediction while shared
        preds = out.plan.predictions
        assert clearance(states[1:], preds[h][1:]).min() >= -1e-6
        for other in HYPOTHESES:
            assert clearance(states[1:kb + 1], preds[other][1:kb + 1]).min() >= -1e-6
    # every NLP constraint (dynamics equalities included), re-evaluated by CasADi at the solution
    assert pl._nlp.n_g > 0 and 0.0 <= pl.last_constraint_violation() <= 1e-6
    # the plan object mirrors the tree
    assert out.plan.shared.states.shape == (kb + 1, 4) and out.plan.shared.controls.shape == (kb, 2)
    for h in HYPOTHESES:
        br = out.plan.branches[h]
        assert np.array_equal(br.states[0], out.plan.shared.states[-1]) or np.allclose(
            br.states[0], out.plan.shared.states[-1], atol=1e-6)
        assert br.times_s[0] == pytest.approx(kb * DT) and br.states.shape == (N - kb + 1, 4)
    assert out.acceleration == out.plan.shared.controls[0, 0]


def test_branches_share_first_kb_controls_exactly_then_differ(parked):
    x0, poses = parked
    for tb, kb in ((0.2, 1), (0.3265, 2), (1.0, 5)):
        pl = ContingencyPlanner(FixedBranchTime(tb), FixedPredictor(poses), CFG)
        d = pl.plan(inp(x0)).diagnostics
        assert d.success and d.k_b == kb and d.branch_time_s == tb
        (xs, us), (xl, ul) = pl.last_tree["straight"], pl.last_tree["left"]
        assert np.array_equal(us[:kb], ul[:kb])  # bit-identical shared controls
        assert np.max(np.abs(xs[: kb + 1] - xl[: kb + 1])) <= 1e-6
        assert np.max(np.abs(us[kb:] - ul[kb:])) > 0.1  # the parked car makes the branches differ


NO_PRUNE = ContingencyConfig(prune_belief=0.0)


def test_belief_one_ignores_other_hypothesis_after_kb(parked):
    x0, poses = parked
    pl = ContingencyPlanner(FixedBranchTime(0.3265), FixedPredictor(poses), NO_PRUNE)
    out = pl.plan(inp(x0, belief=(0.0, 1.0)))
    assert out.diagnostics.success
    left_states = pl.last_tree["left"][0]
    straight_obstacle = out.plan.predictions["straight"]
    kb = out.diagnostics.k_b
    # the committed 'left' branch drives through where the 'straight' car would be...
    assert clearance(left_states[kb + 1:], straight_obstacle[kb + 1:]).min() < -1.0
    # ... exactly as if that car were not there at all
    ref = ContingencyPlanner(FixedBranchTime(0.3265), FixedPredictor({"straight": FAR, "left": FAR}), NO_PRUNE)
    ref.plan(inp(x0, belief=(0.0, 1.0)))
    assert np.max(np.abs(ref.last_tree["left"][0] - left_states)) < 1e-2
    # and it is the control applied now: the robot keeps going (no braking for the parked car)
    assert out.acceleration > -0.5
    # the 'straight' branch still stops short of the parked car, and so does the shared segment
    assert clearance(pl.last_tree["straight"][0][1:], straight_obstacle[1:]).min() >= -1e-6
    # with b(straight) = 1 instead, the applied control brakes for it
    out2 = ContingencyPlanner(FixedBranchTime(0.3265), FixedPredictor(poses), NO_PRUNE).plan(
        inp(x0, belief=(1.0, 0.0)))
    assert out2.diagnostics.success and out2.acceleration < out.acceleration - 0.5


def test_default_prunes_hypotheses_the_belief_rules_out(parked):
    x0, poses = parked
    assert CFG.prune_belief == pytest.approx(1e-2)
    pl = ContingencyPlanner(FixedBranchTime(0.3265), FixedPredictor(poses), CFG)
    out = pl.plan(inp(x0, belief=(5e-3, 1 - 5e-3)))
    assert out.diagnostics.success
    # not planned against at all: a single 'left' trajectory that drives through the parked car
    assert set(pl.last_tree) == {"left"} and set(out.plan.branches) == {"left"}
    assert set(out.plan.predictions) == {"straight", "left"}
    assert clearance(pl.last_tree["left"][0][1:], out.plan.predictions["straight"][1:]).min() < -1.0
    # the next replan, with the hypothesis back in play, warm-starts across the change of tree
    kept = pl.plan(inp(out.plan.shared.states[1], belief=(2e-2, 1 - 2e-2), t=DT))
    assert kept.diagnostics.success and set(pl.last_tree) == {"straight", "left"}
    assert clearance(pl.last_tree["straight"][0][1:], kept.plan.predictions["straight"][1:]).min() >= -1e-6
    back = pl.plan(inp(kept.plan.shared.states[1], belief=(5e-3, 1 - 5e-3), t=2 * DT))
    assert back.diagnostics.success and set(pl.last_tree) == {"left"}


def test_safeguard_all_avoids_every_hypothesis_over_the_horizon(parked):
    x0, poses = parked
    pl = ContingencyPlanner(SafeguardAll(), FixedPredictor(poses), CFG)
    out = pl.plan(inp(x0, belief=(0.1, 0.9)))
    assert out.diagnostics.success and out.diagnostics.k_b == N
    assert out.plan.shared.states.shape == (N + 1, 4)
    assert clearance(out.plan.shared.states[1:], out.plan.predictions["straight"][1:]).min() >= -1e-6
    assert out.acceleration < 0  # it has to brake for the parked car


def test_start_in_collision_falls_back_without_raising():
    x0 = robot_on_route(85.0, 5.0)
    on_top = {"straight": x0[:3], "left": FAR}
    pl = ContingencyPlanner(FixedBranchTime(0.3265), FixedPredictor(on_top), CFG)
    out = pl.plan(inp(x0))
    d = out.diagnostics
    assert not d.success and d.status == "start-in-collision" and d.fallback == "brake"
    assert out.plan is None and out.acceleration == pytest.approx(CFG.a_min) and math.isfinite(out.steering)
    # after a good plan, a failure executes the rest of that plan's shared segment
    pl2 = ContingencyPlanner(FixedBranchTime(1.0), FixedPredictor({"straight": FAR, "left": FAR}), CFG)
    good = pl2.plan(inp(x0))
    assert good.diagnostics.success
    pl2.predictor = FixedPredictor({"straight": robot_on_route(85.0 + 5.0 * DT, 0.0)[:3], "left": FAR})
    nxt = pl2.plan(inp(good.plan.shared.states[1], t=DT))
    assert nxt.diagnostics.fallback == "shared-segment" and not nxt.diagnostics.success
    assert np.array_equal(nxt.control, good.plan.shared.controls[1])


def test_infeasible_problem_falls_back_and_records_it():
    x0 = robot_on_route(85.0, 10.0)  # 10 m/s, a car parked 7 m ahead: cannot stop in time
    wall = {"straight": route_pose(92.0), "left": route_pose(92.0)}
    pl = ContingencyPlanner(FixedBranchTime(0.3265), FixedPredictor(wall), CFG)
    out = pl.plan(inp(x0))
    d = out.diagnostics
    assert not d.success and d.fallback == "brake" and "infeasible" in d.status.lower()
    assert out.acceleration == pytest.approx(CFG.a_min) and out.plan is None
    assert pl._last is None and pl.last_tree == {}  # an infeasible plan is never kept as a good one


@pytest.mark.parametrize("field,kwargs,match", [
    ("robot_state", dict(state=[np.nan, 0, 0, 1]), "robot_state"),
    ("robot_state", dict(state=[2, 20, 0, -3.0]), "speed"),
    ("robot_state", dict(state=[2, 20, 0]), "robot_state"),
    ("robot_state", dict(state=[2e5, 20, 0, 1]), "robot_state"),
    ("belief", dict(belief=[0.7, 0.7]), "belief"),
    ("belief", dict(belief=[np.nan, 1.0]), "belief"),
    ("human_history", dict(human=[np.inf, 0.0, 0.0]), "human_history"),
    ("time_s", dict(t=-1.0), "time_s"),
    ("branch_time_s", dict(branch_time_s=float("nan")), "branch_time_s"),
])
def test_bad_inputs_are_rejected_with_the_field_named(field, kwargs, match):
    kw = dict(state=[2.0, 20.0, -math.pi / 2, 5.0])
    kw.update(kwargs)
    state = kw.pop("state")
    with pytest.raises(ValueError, match=match):
        inp(state, **kw)


def test_bad_configuration_and_belief_size_rejected():
    with pytest.raises(ValueError, match="horizon_steps"):
        ContingencyConfig(horizon_steps=1)
    with pytest.raises(ValueError, match="dt"):
        ContingencyConfig(dt=float("nan"))
    with pytest.raises(ValueError, match="a_min"):
        ContingencyConfig(a_min=1.0)
    with pytest.raises(ValueError, match="no_such_option"):
        ContingencyPlanner(SafeguardAll(), FixedPredictor({"straight": FAR, "left": FAR}),
                           ContingencyConfig(ipopt=(("no_such_option", 1),)))
    pl = ContingencyPlanner(SafeguardAll(), FixedPredictor({"straight": FAR, "left": FAR}), CFG)
    with pytest.raises(ValueError, match="belief"):
        pl.plan(PlannerInput(0.0, robot_on_route(85.0, 5.0), np.array([FAR]), np.array([0.2, 0.3, 0.5])))
    bad = ContingencyPlanner(SafeguardAll(), FixedPredictor({"straight": [np.nan, 0, 0], "left": FAR}), CFG)
    with pytest.raises(ValueError, match="prediction"):
        bad.plan(inp(robot_on_route(85.0, 5.0)))


def test_warm_start_reuses_the_shifted_plan():
    x0 = robot_on_route(85.0, 7.0)
    pred = FixedPredictor({"straight": route_pose(110.0), "left": FAR})
    pl = ContingencyPlanner(FixedBranchTime(0.3265), pred, CFG)
    first = pl.plan(inp(x0))
    second = pl.plan(inp(first.plan.shared.states[1], t=DT))
    assert first.diagnostics.success and second.diagnostics.success
    assert second.diagnostics.iterations < first.diagnostics.iterations
    pl.reset()
    assert pl.last_tree == {} and pl._last is None


def test_collision_models_cover_the_car_rectangles():
    """Both shapes contain the 5 x 2 m rectangle, so clearance >= 0 implies no footprint overlap."""
    rng = np.random.default_rng(3)
    cap, fp = CapsuleFootprint(), DiscFootprint(5.0, 2.0, 3)
    pts = np.column_stack([rng.uniform(-2.5, 2.5, 2000), rng.uniform(-1.0, 1.0, 2000)])
    assert np.all(cap.distance2(pts[:, 0], pts[:, 1], 0.0, 0.0, 0.0) <= cap.radius**2 + 1e-12)
    assert cap.radius == pytest.approx(np.hypot(0.5, 1.0))
    for model in ("capsule", "pairs"):
        # side by side in the two lanes (4 m apart): clear; nose to tail 0.5 m apart: not
        side = collision_clearance(np.array([[2.0, 0.0, math.pi / 2]]), np.array([[-2.0, 0.0, math.pi / 2]]), model)
        tail = collision_clearance(np.array([[0.0, 0.0, 0.0]]), np.array([[5.5, 0.0, 0.0]]), model)
        assert side[0] > 0 and tail[0] < 0
    with pytest.raises(ValueError, match="model"):
        collision_clearance(np.zeros((1, 3)), np.zeros((1, 3)), "boxes")


@pytest.mark.parametrize("collision,discs", [("capsule", 3), ("pairs", 2), ("softmin", 4)])
def test_start_in_collision_screen_agrees_with_the_collision_model(collision, discs):
    """The centre-distance screen only skips the model where it is clear anyway: same answers as the model."""
    cfg = ContingencyConfig(collision=collision, discs=discs)
    pl = ContingencyPlanner(SafeguardAll(), FixedPredictor({"straight": FAR, "left": FAR}), cfg)
    rng = np.random.default_rng(5)
    x0 = np.array([2.0, 20.0, -math.pi / 2, 5.0])
    for d in np.r_[np.linspace(0.0, pl._screen + 2.0, 400), rng.uniform(0.0, 20.0, 400)]:
        a = rng.uniform(-math.pi, math.pi, 2)
        preds = [np.array([[x0[0] + d * math.cos(a[0]), x0[1] + d * math.sin(a[0]), a[1]]]), FAR[None]]
        model = bool(np.any(collision_clearance(np.array([x0[:3]]), preds[0][:1], collision, discs) < 0))
        assert pl._start_in_collision(x0, preds) == model


def test_warm_guess_states_are_the_shifted_rollout(parked):
    """The lazily rolled-out warm-start states: the last plan's states shifted one step, the freed column by
    the bicycle with the shifted steering, headings unwrapped to the robot's, speeds clipped."""
    x0, poses = parked
    pl = ContingencyPlanner(FixedBranchTime(0.3265), FixedPredictor(poses), CFG)
    first = pl.plan(inp(x0))
    nxt = inp(first.plan.shared.states[1], t=DT)
    (Xs, U0, Ds), j, same = pl._warm_guess(nxt, HYPOTHESES)
    assert j == 1 and same and len(Xs) == 2
    for g, X in enumerate(Xs):
        old = pl._last.Xs[g]
        ref = np.hstack([old[:, 1:], old[:, -1:]])
        ref[:, -1] = bicycle_step(ref[:, -2], [0.0, U0[1, -1]], DT, CFG.substeps)
        ref[2] += 2 * np.pi * np.round((nxt.robot_state[2] - ref[2, 0]) / (2 * np.pi))
        ref[3] = np.clip(ref[3], 0.0, CFG.v_max)
        assert np.array_equal(X, ref)
    assert np.array_equal(U0, np.hstack([pl._last.U0[:, 1:], pl._last.U0[:, -1:]]))
