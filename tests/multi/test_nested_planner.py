"""The nested-tree planner: one human is the single-human tree exactly; with several humans every pair of
leaves shares exactly the controls non-anticipativity asks for, and every leaf keeps clear of its humans."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from contingency.human.prediction import RouteFollowingPredictor
from contingency.multi.planner import MultiHumanPlanner, MultiPlannerInput, RotatedPredictor
from contingency.planners.base import PlannerInput
from contingency.planners.branching import FixedBranchTime
from contingency.planners.contingency import ContingencyConfig, ContingencyPlanner
from contingency.road.footprints import collision_clearance
from reach.scenarios.approaches import to_approach, to_world

ROBOT = np.array([2.0, 27.14, -np.pi / 2, 6.0])


class _PerHuman:
    """A branch-time oracle answering fixed seconds per human (the planner's policies ask it once)."""

    def __init__(self, t: float) -> None:
        self.t = t

    def branch_time_s(self, x_h, b) -> float:
        return self.t


def test_one_human_is_the_single_human_compact_tree_to_the_digit():
    cfg = ContingencyConfig(tree_form="compact")
    pred = RouteFollowingPredictor(6.0, cfg.geometry, cfg.hypotheses)
    single = ContingencyPlanner(FixedBranchTime(1.0), pred, cfg)
    multi = MultiHumanPlanner("heuristic", [cfg.hypotheses], [pred], config=cfg, branch_time_s=1.0)
    xh, b = np.array([-2.0, -25.0, np.pi / 2]), np.array([0.4, 0.6])
    o1 = single.plan(PlannerInput(0.0, ROBOT, xh[None], b))
    o2 = multi.plan(MultiPlannerInput(0.0, ROBOT, xh[None], (b,)))
    assert o1.diagnostics.success and o2.diagnostics.success
    assert (o1.acceleration, o1.steering) == (o2.acceleration, o2.steering)
    for l, name in enumerate(o2.plan.names):
        states, controls = single.last_tree[name]
        assert np.array_equal(states, o2.plan.states[l]) and np.array_equal(controls, o2.plan.controls[l])


@pytest.mark.parametrize("times", [(0.4, 1.6), (1.6, 0.4), (0.8, 0.8)])
def test_two_humans_leaves_share_exactly_until_their_first_differing_branch_and_clear_their_humans(times):
    cfg = ContingencyConfig()
    preds = [RouteFollowingPredictor(6.0, cfg.geometry, cfg.hypotheses) for _ in range(2)]
    planner = MultiHumanPlanner("max-ttl", [cfg.hypotheses] * 2, preds, [_PerHuman(t) for t in times], config=cfg)
    humans = np.array([[-2.0, -15.0, np.pi / 2], [-2.0, -25.0, np.pi / 2]])
    out = planner.plan(MultiPlannerInput(0.0, ROBOT, humans, (np.array([0.5, 0.5]), np.array([0.3, 0.7]))))
    assert out.diagnostics.success, out.diagnostics.status
    plan, tree = out.plan, out.plan.tree
    assert plan.branch_times_s == times and tree.steps == tuple(int(np.ceil(t / cfg.dt - 1e-9)) for t in times)
    after = []
    for a, b in itertools.combinations(range(tree.n_leaves), 2):
        k = tree.shared_steps(a, b)
        assert np.allclose(plan.controls[a][:k], plan.controls[b][:k], atol=1e-9), (a, b, k)
        after.append(np.abs(plan.controls[a][k:] - plan.controls[b][k:]).max())
    assert max(after) > 1e-2  # and the tree does branch: some pair of leaves parts after its shared steps
    for l, leaf in enumerate(tree.leaves):  # every leaf clears each human's prediction of its goal
        for i, g in enumerate(leaf):
            p = plan.predictions[i][tree.goals[i][g]]
            c = collision_clearance(plan.states[l][1:, :3], p[1:], cfg.collision, cfg.discs)
            need = cfg.margin + cfg.margin_rate * cfg.dt * np.arange(1, cfg.horizon_steps + 1)
            assert np.all(c >= need - 1e-4), (l, i, float((c - need).min()))


def test_joint_branch_branches_on_every_human_at_the_latest_time():
    cfg = ContingencyConfig()
    preds = [RouteFollowingPredictor(6.0, cfg.geometry, cfg.hypotheses) for _ in range(2)]
    joint = MultiHumanPlanner("joint-branch", [cfg.hypotheses] * 2, preds, [_PerHuman(0.4), _PerHuman(1.6)], config=cfg)
    inp = MultiPlannerInput(0.0, ROBOT, np.array([[-2.0, -15.0, np.pi / 2], [-2.0, -25.0, np.pi / 2]]),
                            (np.array([0.5, 0.5]),) * 2)
    assert joint.branch_times(inp) == [1.6, 1.6]
    with pytest.raises(ValueError, match="valid: safeguard-all, heuristic, max-ttl, adaptive-ttl, joint-branch"):
        MultiHumanPlanner("nope", [cfg.hypotheses], preds[:1], config=cfg)


def test_a_rotated_predictor_is_the_north_one_rotated():
    cfg = ContingencyConfig()
    base = RouteFollowingPredictor(6.0, cfg.geometry, cfg.hypotheses)
    north = np.array([-2.0, -20.0, np.pi / 2])
    ref = base.predict(north, 10, 0.2)
    for k in range(4):
        got = RotatedPredictor(base, k).predict(to_world(north, k), 10, 0.2)
        for h in ref:
            back = to_approach(got[h], k)
            assert np.allclose(back[:, :2], ref[h][:, :2], atol=1e-9)
            assert np.allclose(np.cos(back[:, 2]), np.cos(ref[h][:, 2]), atol=1e-9)
