"""The nested chain's QP on its scenario tree (contingency.multi.tree_qp) against the chain's own QP solver
(the stage-wise Riccati interior point, itself checked against qpOASES and HPIPM): the same step on random
nested trees, branch steps and linearisation points; a QP the tree's interior point cannot finish goes to
the chain's solver."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from contingency.multi.nlp import nested_nlp_for
from contingency.multi.rti import nested_rti_for
from contingency.multi.tree import nested_tree
from contingency.multi.tree_qp import TreeQP
from contingency.planners.contingency import ContingencyConfig
from contingency.planners.contingency.ocp_qp import StageQP

CFG = ContingencyConfig(solver="rti")
ROBOT = np.array([2.0, 27.14, -np.pi / 2, 6.0])


def _problem(shape, steps, rng):
    """A nested chain, a parameter vector with the masks of ``steps`` and a linearisation point: the humans'
    predictions up the oncoming lane (one per goal, random starts and speeds), the robot's controls random
    around braking before the junction (every leaf its own)."""
    N = CFG.horizon_steps
    nlp = nested_nlp_for(CFG, shape)
    rti = nested_rti_for(CFG, nlp)
    goals = [[f"g{i}{g}" for g in range(k)] for i, k in enumerate(shape)]
    tree = nested_tree(goals, steps)
    masks = np.ones((tree.n_leaves, N + 1))
    for l in range(1, tree.n_leaves):
        masks[l] = (np.arange(N + 1) <= tree.share[l]).astype(float)
    t = CFG.dt * np.arange(N + 1)
    preds = []
    for _ in range(sum(shape)):
        y0, v = rng.uniform(-30, -15), rng.uniform(3, 7)  # up the oncoming lane
        preds.append(np.c_[np.full(N + 1, -2.0), y0 + v * t, np.full(N + 1, np.pi / 2)])
    wts = rng.dirichlet(np.ones(tree.n_leaves))
    p = nlp.pack_params(ROBOT, np.array([0.0, 0.0]), preds, wts, masks)
    ch = rti.chain
    U0 = np.c_[rng.uniform(-3, -1, N), rng.uniform(-0.02, 0.02, N)].T  # braking before the junction
    Vs = [U0 + rng.normal(0, 0.1, U0.shape) * [[1.0], [0.1]] for _ in range(tree.n_leaves - 1)]
    w = ch.from_controls(U0, Vs, p)
    return ch, w, p


def _qp(ch, w, p):
    H, grad, A, g = (a.copy() for a in ch.qp_data(w, p))
    lbx, ubx = ch.lbw - w, ch.ubw - w
    z0 = ch._z(0)
    lbx[z0] = 0.0
    ubx[z0] = 0.0
    return H, grad, A, ch.lbg - g, ch.ubg - g, lbx, ubx


@pytest.mark.parametrize("shape, seeds", [((2, 2), range(4)), ((2, 3), range(2)), ((1, 1), range(1))])
def test_the_tree_qp_takes_the_chain_qps_step(shape, seeds):
    """Both at tolerance 1e-9 (the chain solver with its HPIPM fallback, for the few QPs in a hundred its interior
    point stalls on at that tolerance): the same objective (to 1e-6 relative), the same states and
    applied controls (to 2e-3 of the step: the QP is flat along some controls, where the two stop at
    different points within their tolerance), and the tree's step meets the chain's rows. (A masked leaf's
    own block, which only its regulariser sees, is left out: the tree fixes it to its parent's control.)"""
    for seed in seeds:
        rng = np.random.default_rng(seed)
        steps = [int(k) for k in rng.integers(1, 12, len(shape))]
        ch, w, p = _problem(shape, steps, rng)
        qp = _qp(ch, w, p)
        chain = StageQP(ch.h_sp, ch.a_sp, ch.N, ch.nz, ch.nc, ch._row_stages(), ch.lbw, ch.ubw, tol=1e-9)
        ref = chain(*qp)[0].copy()
        assert chain.stats()["success"], (shape, seed)
        tree = TreeQP(ch, tol=1e-9)
        dw, status, _ = tree.solve(*qp, w, ch.control_masks(p))
        assert status == 0, (shape, seed, steps)
        H, grad, A, lba, uba, _, _ = qp
        own = tree._map(np.ascontiguousarray(ch.control_masks(p)))["own"]
        scale = max(1.0, float(np.abs(ref).max()))
        assert np.abs(dw - ref)[own].max() <= 2e-3 * scale, (shape, seed, steps, float(np.abs(dw - ref)[own].max()))
        Hd, Ad = np.array(ca.DM(ch.h_sp, H)), np.array(ca.DM(ch.a_sp, A))
        obj = [0.5 * d @ Hd @ d + grad @ d for d in (ref, dw)]
        assert obj[1] == pytest.approx(obj[0], rel=1e-6, abs=1e-9)
        rows = Ad @ dw  # dynamics to 1e-9, inequalities to 1e-7
        gap = ch._row_stages()[:, 1] == 0
        assert np.abs(rows[gap] - lba[gap]).max() < 1e-9
        assert np.all(rows[~gap] >= lba[~gap] - 1e-7) and np.all(rows[~gap] <= uba[~gap] + 1e-7)


def test_a_qp_the_tree_interior_point_cannot_finish_goes_to_the_chain_solver():
    ch, w, p = _problem((2, 2), (2, 5), np.random.default_rng(7))
    ref = ch.direction(w, p)
    assert ref[1] and ch.tree_qp_fallbacks == 0
    ch._tree_qp.iter_max = 1  # one interior-point iteration: not converged
    try:
        dw, ok, _ = ch.direction(w, p)
    finally:
        ch._tree_qp.iter_max = 50
    assert ok and ch.tree_qp_fallbacks == 1
    H, grad, *_ = _qp(ch, w, p)
    Hd = np.array(ca.DM(ch.h_sp, H))
    obj = [0.5 * d @ Hd @ d + grad @ d for d in (ref[0], dw)]  # the chain solver's step: the same optimum
    assert obj[1] == pytest.approx(obj[0], rel=1e-6)
