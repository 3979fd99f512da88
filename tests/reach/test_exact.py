"""The engine against independent answers: exact enumeration and a closed form."""
import numpy as np
import pytest

import reach
from tests.helpers.oracle import exact_ttl_steps
from tests.helpers.systems import LOG2, chain_system, point_goal_system, point_grid


@pytest.mark.parametrize("strategy", ["min", "max"])
@pytest.mark.parametrize("controls", ["all", "likely"])
def test_nearest_equals_enumeration_on_grid_aligned_system(strategy, controls):
    system, grid = chain_system()
    cset = reach.AllControls() if controls == "all" else reach.LikelyControls(0, 0.3)
    query = reach.Query(reach.BeliefTarget(0, 0.85), cset, strategy)
    horizon = 7
    sol = reach.solve(system, grid, query, horizon, mode="nearest")
    # every grid node whose belief stays inside the axis over the horizon
    z = grid.points()
    z = z[np.abs(z[:, 1]) <= 1 * LOG2 + 1e-9]
    got = sol.ttl_steps(z)
    want = exact_ttl_steps(system, query, z, horizon)
    assert np.array_equal(got, want), np.flatnonzero(got != want)
    if strategy == "max" and controls == "all":
        assert np.all(want[z[:, 1] < 3 * LOG2] == -1)  # an unrestricted adversary hides forever
    else:
        assert len(np.unique(want)) >= 3  # the check is not trivial


@pytest.mark.parametrize("strategy", ["min", "max"])
def test_linear_within_one_step_of_enumeration(strategy):
    system = point_goal_system()
    grid = point_grid()
    delta = 0.1 if strategy == "min" else 0.3
    query = reach.Query(reach.BeliefTarget(0, 0.9), reach.LikelyControls(0, delta), strategy, on_empty="most-likely")
    horizon = 5
    sol = reach.solve(system, grid, query, horizon, mode="linear")
    rng = np.random.default_rng(0)
    n = 150
    z0 = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n)])
    got = sol.ttl_steps(z0).astype(float)
    want = exact_ttl_steps(system, query, z0, horizon).astype(float)
    got[got < 0], want[want < 0] = horizon + 1, horizon + 1
    agree = np.mean(np.abs(got - want) <= 1)
    exact = np.mean(got == want)
    print(f"{strategy}: within one step {agree:.3f}, exact {exact:.3f}")
    # docs/reach.md ("How we know the numbers are right"): within one step on 100 % of the 150 states,
    # exactly equal on 99.3 % (min) and 93.3 % (max)
    assert agree == 1.0
    assert round(100 * exact, 1) == {"min": 99.3, "max": 93.3}[strategy]
    assert len(np.unique(want)) >= 3  # the check is not trivial


@pytest.mark.parametrize("prior", [0.1, 0.3, 0.5, 0.7])
@pytest.mark.parametrize("mode", ["nearest", "linear"])
def test_closed_form_constant_likelihood_ratio(prior, mode):
    """Constant ratio r per step: b(theta_0) >= eps after ceil((logit eps - logit b0) / log r) steps."""
    r = 2.0
    p0, p1 = np.array([r / (1 + r), 1 / (1 + r)]), np.array([1 / (1 + r), r / (1 + r)])

    def lik(x):
        return np.broadcast_to(np.stack([p0, p1], axis=1), (x.shape[0], 2, 2)).copy()

    learner = reach.BayesLearner(lik, 2, "logodds")
    system = reach.JointSystem(lambda x, u: x, learner, 2, 1, likelihood=lik, dt=0.1)
    grid = reach.Grid.from_axes([reach.Axis(0, 1, 2)], [reach.Axis(-12 * LOG2, 12 * LOG2, 97)])
    eps = 0.95
    query = reach.Query(reach.BeliefTarget(0, eps), reach.AllControls(), "min")
    sol = reach.solve(system, grid, query, 12, mode=mode)
    e0 = np.log(prior / (1 - prior))
    if mode == "nearest":  # nearest snapping is exact only from a node (linear is exact anywhere)
        h = grid.axes[1].spacing
        e0 = np.round(e0 / h) * h
    steps = int(np.ceil((np.log(eps / (1 - eps)) - e0) / np.log(r)))
    assert sol.ttl(np.array([[0.0, e0]]))[0] == pytest.approx(steps * 0.1)
    # adversary: always the control that favours theta_1, never learns
    qmax = reach.Query(reach.BeliefTarget(0, eps), reach.AllControls(), "max")
    assert np.isinf(reach.solve(system, grid, qmax, 12, mode=mode).ttl(np.array([[0.0, e0]]))[0])


def test_factorised_kernel_equals_plain_joint_kernel():
    from reach import kernels

    system = point_goal_system()
    grid = point_grid(n=13, n_e=21)
    query = reach.Query(reach.BeliefTarget(1, 0.8), reach.LikelyControls(1, 0.1), "max")
    sol = reach.solve(system, grid, query, 5)
    z = grid.points()
    n_e = grid.n_estimate
    idx = np.empty((grid.states, system.n_controls, 8), dtype=np.int64)
    w = np.empty((grid.states, system.n_controls, 8))
    for u in range(system.n_controls):
        idx[:, u], w[:, u], _ = grid.stencil(system.step(z, u), "linear")
    adm = query.admissible(grid.physical_grid_points(), system)
    l = query.target(z, system).astype(np.float32)
    v = l.copy()
    for k in range(1, 6):
        out = np.empty_like(v)
        kernels.backup_plain(v, l, out, idx, w, adm, n_e, True)
        v = out
        np.testing.assert_allclose(sol.values[k], v, atol=1e-5)


@pytest.mark.parametrize("strategy", ["min", "max"])
def test_three_hypotheses_nearest_equals_enumeration(strategy):
    """K = 3 goals, a 2D log-odds estimate grid; log-ratios are multiples of the spacing (grid-aligned)."""
    tables = np.array([[0.5, 0.25, 0.25], [0.25, 0.25, 0.5], [0.25, 0.5, 0.25]]).T  # (controls, hypotheses)

    def lik(x):
        return np.broadcast_to(tables, (x.shape[0], 3, 3)).copy()

    learner = reach.BayesLearner(lik, 3, "logodds")
    system = reach.JointSystem(lambda x, u: np.clip(x + (u - 1), 0, 4), learner, 3, 1, likelihood=lik)
    ax = reach.Axis(-6 * LOG2, 6 * LOG2, 13)
    grid = reach.Grid.from_axes([reach.Axis(0, 4, 5)], [ax, reach.Axis(-6 * LOG2, 6 * LOG2, 13)])
    query = reach.Query(reach.BeliefTarget(0, 0.75), reach.LikelyControls(0, 0.3), strategy)
    sol = reach.solve(system, grid, query, 6, mode="nearest")
    z = grid.points()
    z = z[(np.abs(z[:, 1]) <= 1.01 * LOG2) & (np.abs(z[:, 2]) <= 1.01 * LOG2)]
    want = exact_ttl_steps(system, query, z, 6)
    np.testing.assert_array_equal(sol.ttl_steps(z), want)
    assert len(np.unique(want)) >= 2
