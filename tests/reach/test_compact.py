"""The memory-lean 3-hypothesis solver (``reach.compact``) against the generic solver and against
exact enumeration (``oracle.py``)."""
import numpy as np
import pytest

import reach
from reach.compact import solve_compact
from tests.helpers.oracle import exact_first_hit_steps
from tests.helpers.systems import point_goal_system, point_grid


def _three(n_e=(13, 11), lo=(-3.0, -2.5), hi=(3.0, 2.0), n=9):
    base = point_goal_system()

    def lik(x):
        p = base.likelihood(x)
        return np.stack([p[:, :, 0], p[:, :, 1], np.full(p.shape[:2], 1 / 5)], axis=2)

    system = reach.JointSystem(base.dynamics, reach.BayesLearner(lik, 3, "logodds"), 5, 2, likelihood=lik)
    grid = reach.Grid.from_axes(point_grid(n).state_axes,
                                [reach.Axis(lo[0], hi[0], n_e[0]), reach.Axis(lo[1], hi[1], n_e[1])])
    return system, grid


@pytest.mark.parametrize("strategy", ["min", "max"])
@pytest.mark.parametrize("goal", [0, 2])
def test_compact_equals_generic_solver(strategy, goal):
    system, grid = _three()
    ctrl = reach.LikelyControls(goal, 0.1) if strategy == "max" else reach.AllControls()
    q = reach.Query(reach.BeliefTarget(goal, 0.8), ctrl, strategy, on_empty="most-likely")
    ref = reach.solve(system, grid, q, 12)
    rng = np.random.default_rng(0)
    pts = grid.points()
    probes = pts[rng.choice(len(pts), 200, replace=False)] + rng.uniform(-0.2, 0.2, (200, grid.ndim))
    probes = np.clip(probes, [a.lo for a in grid.axes], [a.hi for a in grid.axes])
    sol = solve_compact(system, grid, q, 12, probes=probes, clamp="box")
    # node first-hit maps equal the generic solver's (float32 accumulation order aside)
    ref_k = reach.kernels.first_hit(ref.values, 0.0)
    ref_k = np.where(ref_k < 0, 255, ref_k)
    assert np.mean(ref_k == sol.hit) > 0.999
    # recorded float32 interpolated TTL at probes equals the generic solver's TTL there
    assert np.mean(sol.probe_ttl_steps == ref.ttl_steps(probes)) > 0.99
    # the corner-max point query is an upper bound (safe side) of the interpolated TTL
    k_ref = ref.ttl_steps(probes).astype(float)
    k_ref[k_ref < 0] = np.inf
    k = sol.ttl_steps(probes).astype(float)
    k[k < 0] = np.inf
    assert np.all(k >= k_ref)
    assert sol.stats.estimate_out_of_grid == ref.stats.estimate_out_of_grid


@pytest.mark.parametrize("strategy", ["min"])
def test_compact_within_one_step_of_exact_enumeration(strategy):
    system, grid = _three(n_e=(49, 41), n=17)
    goal = 1
    ctrl = reach.LikelyControls(goal, 0.1) if strategy == "max" else reach.AllControls()
    q = reach.Query(reach.BeliefTarget(goal, 0.8), ctrl, strategy, on_empty="most-likely")
    sol = solve_compact(system, grid, q, 8)
    learner = system.learner
    starts = np.array([[0.0, 0.0, *learner.from_belief([0.34, 0.33, 0.33])[0]],
                       [0.3, -0.7, *learner.from_belief([0.6, 0.2, 0.2])[0]],
                       [-1.1, 0.45, *learner.from_belief([0.2, 0.6, 0.2])[0]]])
    exact = exact_first_hit_steps(system, q, starts, 8)
    got = sol.ttl_steps(starts)
    assert np.all(exact >= 0)
    assert np.all(np.abs(got - exact) <= 1), (got, exact)


def test_compact_bad_input():
    system, grid = _three()
    q = reach.Query(reach.BeliefTarget(0, 0.8), reach.AllControls(), "min")
    with pytest.raises(ValueError, match="steps"):
        solve_compact(system, grid, q, 300)
    with pytest.raises(ValueError, match="BeliefTarget"):
        solve_compact(system, grid, reach.Query(reach.BallTarget((0.0, 0.0), 1.0), reach.AllControls(), "min"), 5)


def _starts(learner, rng, n=12):
    xs = rng.uniform([-1.5, -1.5], [1.5, 1.5], (n, 2))
    bs = rng.dirichlet([2.0, 2.0, 2.0], n)
    bs = np.clip(bs, 0.05, 0.9)
    bs /= bs.sum(axis=1, keepdims=True)
    return np.hstack([xs, learner.from_belief(bs)])


@pytest.mark.parametrize("strategy", ["min", "max"])
@pytest.mark.parametrize("goal", [0, 1, 2])
def test_arrival_scheme_within_one_step_of_exact_enumeration(strategy, goal):
    """``scheme="arrival"`` (interpolated arrival times) against enumeration of every admissible control
    sequence at random starts off the nodes: within one step everywhere ("never" counts as horizon + 1),
    with ``extra_steps`` so that states learned just beyond the horizon enter the interpolation with
    their arrival time, not the cap; and no worse in total than the value scheme on the same grid."""
    system, grid = _three(n_e=(25, 25), lo=(-4.0, -4.0), hi=(4.0, 4.0), n=17)
    ctrl = reach.LikelyControls(goal, 0.3) if strategy == "max" else reach.AllControls()
    q = reach.Query(reach.BeliefTarget(goal, 0.8), ctrl, strategy, on_empty="most-likely")
    steps = 7
    z = _starts(system.learner, np.random.default_rng(goal + 10 * (strategy == "max")))
    never = lambda k: np.where(k < 0, steps + 1, k)
    exact = never(exact_first_hit_steps(system, q, z, steps))
    arr = solve_compact(system, grid, q, steps, scheme="arrival", extra_steps=steps)
    assert arr.point_query == "arrival" and arr.config["scheme"] == "arrival"
    got = never(arr.ttl_steps(z))
    val = never(solve_compact(system, grid, q, steps).ttl_steps(z))
    assert (exact <= steps).sum() >= 2, exact
    assert np.all(np.abs(got - exact) <= 1), (got, exact)
    assert np.abs(got - exact).sum() <= np.abs(val - exact).sum(), (got, val, exact)


def test_arrival_maps_and_node_semantics(tmp_path):
    """Target nodes arrive at 0; hit = ceil(arrival); a node whose arrival is within (0, 1] (min: some
    control lands in the target) really has such a control; the maps survive save/load."""
    system, grid = _three()
    q = reach.Query(reach.BeliefTarget(0, 0.8), reach.AllControls(), "min")
    sol = solve_compact(system, grid, q, 6, scheme="arrival")
    l = q.target(grid.points(), system)
    assert np.all(sol.hit[l <= 0] == 0) and np.all(sol.hit[l > 0] >= 1)
    fin = sol.hit < 255
    assert np.all(np.ceil(sol.arrival[fin] / 256.0 - 1e-6).astype(int)[l[fin] > 0] == sol.hit[fin][l[fin] > 0])
    pts = grid.points()
    one = np.flatnonzero(sol.hit == 1)
    assert one.size > 0
    for s in one[:50]:  # exact one-step check: some successor is in the target
        nxt = np.array([system.step(pts[s : s + 1], u)[0] for u in range(system.n_controls)])
        assert np.any(q.target(nxt, system) <= 0)
    sol.save(tmp_path / "a.npz")
    back = type(sol).load(tmp_path / "a.npz")
    assert back.point_query == "arrival" and np.array_equal(back.arrival, sol.arrival)
    z = pts[::97] + 0.01
    assert np.array_equal(back.ttl_steps(z), sol.ttl_steps(z))


def test_arrival_scheme_bad_input():
    system, grid = _three()
    q = reach.Query(reach.BeliefTarget(0, 0.8), reach.AllControls(), "min")
    with pytest.raises(ValueError, match="scheme"):
        solve_compact(system, grid, q, 5, scheme="spline")
    with pytest.raises(ValueError, match="cap"):
        solve_compact(system, grid, q, 5, scheme="arrival", cap=3.0)
    with pytest.raises(ValueError, match="extra_steps"):
        solve_compact(system, grid, q, 5, scheme="arrival", extra_steps=-1)
    with pytest.raises(ValueError, match="probes"):
        solve_compact(system, grid, q, 5, scheme="arrival", probes=grid.points()[:3])


def test_a_saved_first_hit_map_that_does_not_answer_is_refused(tmp_path):
    """Configuration hash, array checksums and the query are checked on load (a wrong file never answers)."""
    import json

    from reach.solve import SolutionFileError

    system, grid = _three()
    q = reach.Query(reach.BeliefTarget(0, 0.8), reach.AllControls(), "min")
    path = tmp_path / "c.npz"
    solve_compact(system, grid, q, 4).save(path)
    reach.compact.CompactSolution.load(path, query=q)  # the honest file loads
    with pytest.raises(SolutionFileError, match=r"stored query does not match the requested one \(query.target.hypothesis"):
        reach.compact.CompactSolution.load(path, query=reach.Query(reach.BeliefTarget(1, 0.8), reach.AllControls(), "min"))
    with np.load(path) as d:
        arrays = {k: d[k].copy() for k in d.files}
    arrays["hit"].flat[0] ^= 1
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    with pytest.raises(SolutionFileError, match="arrays do not match their checksums"):
        reach.compact.CompactSolution.load(path, query=q)
    meta = json.loads(str(arrays["meta"]))
    meta["steps"] = 5
    arrays["meta"] = np.array(json.dumps(meta))
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    with pytest.raises(SolutionFileError, match="configuration does not match its hash"):
        reach.compact.CompactSolution.load(path)
    path.write_bytes(b"")
    with pytest.raises(SolutionFileError, match="damaged"):
        reach.compact.CompactSolution.load(path)
