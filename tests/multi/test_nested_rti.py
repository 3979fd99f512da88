"""Real-time iterations of the nested tree (``solver="rti"`` for several humans): one human's chain is the
single-human chain to the digit; an Ipopt optimum of the nested tree NLP is a fixed point of the SQP step;
closed-loop replans share exactly the controls non-anticipativity asks for and keep every leaf clear."""
from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest

from contingency.human.prediction import RouteFollowingPredictor
from contingency.multi.nlp import nested_nlp_for
from contingency.multi.planner import MultiHumanPlanner, MultiPlannerInput
from contingency.multi.rti import nested_rti_for
from contingency.planners.contingency import ContingencyConfig
from contingency.planners.contingency.nlp import _nlp_for
from contingency.planners.contingency.rti import _rti_for
from contingency.road.bicycle import bicycle_step
from contingency.road.footprints import collision_clearance

ROBOT = np.array([2.0, 27.14, -np.pi / 2, 6.0])
HUMANS = np.array([[-2.0, -15.0, np.pi / 2], [-2.0, -25.0, np.pi / 2]])


class _PerHuman:
    def __init__(self, t: float) -> None:
        self.t = t

    def branch_time_s(self, x_h, b) -> float:
        return self.t


def _planner(cfg: ContingencyConfig, times=(0.4, 1.6)) -> MultiHumanPlanner:
    preds = [RouteFollowingPredictor(6.0, cfg.geometry, cfg.hypotheses) for _ in times]
    return MultiHumanPlanner("max-ttl", [cfg.hypotheses] * len(times), preds, [_PerHuman(t) for t in times], config=cfg)


def test_one_human_nested_chain_is_the_single_human_chain_to_the_digit():
    cfg = ContingencyConfig(tree_form="compact", solver="rti")
    N = cfg.horizon_steps
    single = _rti_for(cfg, _nlp_for(cfg)).chain
    nested = nested_rti_for(cfg, nested_nlp_for(cfg, (2,))).chain
    rng = np.random.default_rng(3)
    x0, u_prev = np.array([2.0, 25.0, -np.pi / 2, 6.0]), np.array([0.3, -0.05])
    preds = [np.c_[rng.uniform(-5, 5, (N + 1, 2)), rng.uniform(-3, 3, N + 1)] for _ in range(2)]
    wts = np.array([0.3, 0.7])
    shared = (np.arange(N + 1) <= 4).astype(float)
    p1 = _nlp_for(cfg).pack_params(x0, u_prev, preds, wts, shared)
    p2 = nested_nlp_for(cfg, (2,)).pack_params(x0, u_prev, preds, wts, np.vstack([np.ones(N + 1), shared]))
    assert single.n_w == nested.n_w and single.h_sp == nested.h_sp and single.a_sp == nested.a_sp
    np.testing.assert_array_equal(single.control_masks(p1)[1:], nested.control_masks(p2)[1:])  # (row 0: the root)
    w = single.from_controls(rng.uniform(-1, 1, (2, N)), [rng.uniform(-1, 1, (2, N))], p1)
    for a, b in zip(single.qp_data(w, p1), nested.qp_data(w, p2)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(single.roll(w, p1)[0], nested.roll(w, p2)[0])


def test_an_ipopt_optimum_of_the_nested_tree_is_a_fixed_point_of_the_sqp_step():
    """At a KKT point of the tree NLP the chain QP's solution is dw = 0 (whatever its convex Hessian): the
    chain linearises the NLP's very rows and cost; a perturbed point gets a step 1,000x larger."""
    cfg = ContingencyConfig(rti_backoff=0.0, ipopt=(("tol", 1e-9), ("constr_viol_tol", 1e-10),
                                                    ("acceptable_constr_viol_tol", 1e-10)))
    pl = _planner(cfg)
    inp = MultiPlannerInput(0.0, ROBOT, HUMANS, (np.array([0.5, 0.5]), np.array([0.3, 0.7])))
    _, nlp, _, _, _, p, _, _, _ = pl._problem(inp, pl.branch_times(inp))  # (before the plan moves u_prev)
    out = pl.plan(inp)
    assert out.diagnostics.success, out.diagnostics.status
    rti = nested_rti_for(replace(cfg, solver="rti"), nlp)
    ch = rti.chain
    w = rti.start_from_blocks(pl._last.U0, pl._last.Ds, p)
    dw, ok, _ = ch.direction(w, p)
    assert ok and np.abs(dw[ch.ix_ctrl]).max() < 1e-3
    bumped = pl._last.U0 + 0.05 * np.random.default_rng(0).standard_normal(pl._last.U0.shape)
    dw2, ok2, _ = ch.direction(rti.start_from_blocks(bumped, pl._last.Ds, p), p)
    assert ok2 and np.abs(dw2[ch.ix_ctrl]).max() > 1e-2


def _check_tree(plan, cfg: ContingencyConfig, tol_m: float) -> None:
    tree = plan.tree
    for a, b in itertools.combinations(range(tree.n_leaves), 2):
        k = tree.shared_steps(a, b)
        assert np.array_equal(plan.controls[a][:k], plan.controls[b][:k]), (a, b, k)
    need = cfg.margin + cfg.margin_rate * cfg.dt * np.arange(1, cfg.horizon_steps + 1)
    for l, leaf in enumerate(tree.leaves):
        for i, g in enumerate(leaf):
            c = collision_clearance(plan.states[l][1:, :3], plan.predictions[i][tree.goals[i][g]][1:],
                                    cfg.collision, cfg.discs)
            assert np.all(c >= need - tol_m), (l, i, float((c - need).min()))


def test_rti_replans_of_two_humans_share_exactly_and_keep_every_leaf_clear():
    cfg = ContingencyConfig(solver="rti")
    pl = _planner(cfg)
    x, hs = ROBOT.copy(), HUMANS.copy()
    statuses = []
    for step in range(6):
        out = pl.plan(MultiPlannerInput(step * cfg.dt, x, hs, (np.array([0.5, 0.5]), np.array([0.3, 0.7]))))
        assert out.diagnostics.success and out.plan is not None, out.diagnostics.status
        assert len(out.plan.names) == 4
        statuses.append(out.diagnostics.status)
        _check_tree(out.plan, cfg, 1e-3)
        x = np.array(bicycle_step(x, [out.acceleration, out.steering], cfg.dt, cfg.substeps))
        hs = np.array([p.predict(h, 1, cfg.dt)["straight"][1] for p, h in zip(pl.predictors, hs)])
    assert statuses[0] == "Solve_Succeeded" and statuses[1:] == ["rti"] * 5  # cold: Ipopt's; then RTI
    assert pl.rti_solves == 5 and pl.rti_fallbacks == 0


def test_a_plan_library_is_refused_for_several_humans():
    with pytest.raises(ValueError, match="rti_cold must be 'ipopt' or 'sqp' for several humans"):
        _planner(ContingencyConfig(solver="rti", rti_cold="library"))
