"""Gradient-learning analysis: the update against finite differences, forward reach against enumeration."""
import numpy as np
import pytest
from tests.helpers.experiments import load_experiment

import reach
from reach.scenarios.indoor import boltzmann


grad = load_experiment("gradient")


@pytest.fixture(scope="module")
def model():
    setup = grad.GradientSetup()
    return setup, grad.build(setup)


def _interp_q(learner, x, w):
    """Q(x, ., w) by direct linear interpolation between the lattice tables (independent of q_and_slope)."""
    ix, iy = learner.world.index(x[None, :])
    qs = learner.q_nodes[:, ix[0], iy[0], :]  # (M, 9)
    out = np.array([np.interp(w, learner.w_nodes, qs[:, u]) if np.all(np.isfinite(qs[:, u])) else -np.inf
                    for u in range(qs.shape[1])])
    return out


@pytest.mark.parametrize("rule", ["paper", "reference-code"])
def test_update_equals_finite_difference(model, rule):
    """paper: alpha/beta * d/dw log P(u|x;w); reference-code: alpha * d/dw [Q_u (1 - 9 P_u)]."""
    setup, (world, system, grid, _) = model
    learner = system.learner
    learner_rule = type(learner)(learner.world, learner.w_nodes, learner.q_nodes, learner.alpha, learner.beta,
                                 learner.w_range, rule=rule)
    rng = np.random.default_rng(0)
    free = world.free_nodes()
    checked = 0
    for x in free[rng.choice(len(free), 25, replace=False)]:
        for w in (0.13, 0.37, 0.71, 0.9):
            avail = np.flatnonzero(world.available(x[None, :])[0])
            for u in avail:
                eps = 1e-5

                def f(wv):
                    q = _interp_q(learner, x, wv)
                    p = boltzmann(q, setup.beta)
                    if rule == "paper":
                        return np.log(p[u]) / setup.beta
                    return q[u] * (1 - 9 * p[u])

                fd = (f(w + eps) - f(w - eps)) / (2 * eps)
                assert learner_rule.gradient(x[None, :], np.array([w]), np.array([u]))[0] == pytest.approx(
                    fd, rel=1e-4, abs=1e-7)
                got = learner_rule.update(np.array([[w]]), x[None, :], int(u))[0, 0]
                assert got == pytest.approx(np.clip(w + setup.alpha * fd, *setup.w_range), rel=1e-6, abs=1e-9)
                checked += 1
    assert checked > 200


def test_forward_reach_equals_enumeration_short_horizon(model):
    setup, (world, system, grid, _) = model
    horizon = 4
    for w0 in (0.25, 0.9):
        z0 = np.array([setup.start[0], setup.start[1], w0])
        fr = reach.forward_reachable(system, grid, z0, horizon)
        got = fr.earliest_by_estimate()
        want = np.full(grid.n_estimate, np.inf)
        z = z0[None, :]
        want[grid.nearest_index(z) % grid.n_estimate] = 0.0
        for k in range(1, horizon + 1):  # every physically possible action sequence, no merging
            m = system.available_mask(z[:, :2])
            z = np.concatenate([system.step(z[m[:, u]], u) for u in range(system.n_controls) if m[:, u].any()])
            cells = np.unique(grid.nearest_index(z) % grid.n_estimate)
            want[cells] = np.minimum(want[cells], k * setup.dt)
        assert np.array_equal(got, want), (got, want)
        assert np.isfinite(want).sum() >= 5  # several weights are reached: not a trivial check


def test_obstacle_averse_initialisation_is_slow_to_unlearn(model):
    """The paper's qualitative finding: from w0 = 0.9, w* = 0.1 is the hardest weight to reach."""
    setup = grad.GradientSetup(w0s=(0.25, 0.9), steps=12)
    res = grad.run(setup, progress=False)
    table = grad.earliest_table(setup, res)
    assert table["0.25"]["0.25"] == pytest.approx(setup.dt)  # 0.25 lies between nodes: one step away
    assert table["0.9"]["0.25"] is None  # not within 12 steps under the paper's update


def test_bad_setup_is_rejected():
    with pytest.raises(ValueError, match="w0s"):
        grad.GradientSetup(w0s=(1.2,))
    with pytest.raises(ValueError, match="q_nodes"):
        grad.GradientSetup(q_nodes="sparse")
