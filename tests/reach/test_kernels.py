"""The optimised solver path against independent references.

* ``kernels.backup_plain`` on full joint stencils built from ``grid.stencil`` of the exact joint step
  (no factorisation, no compiled stencils), for every kernel branch: multilinear and nearest, one and
  two estimate axes, log-odds and probability coordinates, min and max, cells without admissible
  controls;
* the compiled tables of ``build_transitions`` against the NumPy stencils, entry for entry;
* the benchmark's NumPy + ``scipy.interpolate.RegularGridInterpolator`` baseline on a small grid;
* numba's on-disk cache: a second process loads the kernels instead of compiling them.
"""
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import reach
from reach import kernels
from tests.helpers.systems import point_goal_system, point_grid

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "experiments" / "benchmarks" / "reach_bench.py"


def _bench():
    spec = importlib.util.spec_from_file_location("reach_bench", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _three_hypotheses():
    base = point_goal_system()

    def lik(x):
        p = base.likelihood(x)
        return np.stack([p[:, :, 0], p[:, :, 1], np.full(p.shape[:2], 1 / 5)], axis=2)

    system = reach.JointSystem(base.dynamics, reach.BayesLearner(lik, 3, "logodds"), 5, 2, likelihood=lik)
    grid = reach.Grid.from_axes(point_grid(9).state_axes, [reach.Axis(-3, 3, 7), reach.Axis(-2.5, 2, 6)])
    return system, grid


def _prob_coords():
    base = point_goal_system()
    learner = reach.BayesLearner(base.likelihood, 2, "prob", clip=(0.05, 0.95))
    system = reach.JointSystem(base.dynamics, learner, 5, 2, likelihood=base.likelihood)
    return system, reach.Grid.from_axes(point_grid(11).state_axes, [reach.Axis(0, 1, 13)])


def _dubins():
    system, grid, _ = _bench().workload((9, 8, 10, 7))
    return system, grid


CASES = {
    "point-logodds": lambda: (point_goal_system(), point_grid(13, 21)),
    "point-3-hypotheses": _three_hypotheses,
    "point-prob-clip": _prob_coords,
    "dubins-periodic": _dubins,
}


def _plain_values(system, grid, query, steps, mode, out_of_grid):
    """V by the reference kernel on joint stencils of the exact joint step (independent path)."""
    z = grid.points()
    d = grid.state_dim
    n_c = 1 if mode == "nearest" else 1 << grid.ndim
    idx = np.empty((grid.states, system.n_controls, n_c), dtype=np.int64)
    w = np.empty((grid.states, system.n_controls, n_c))
    X = grid.physical_grid_points()
    adm = query.admissible(X, system)
    for u in range(system.n_controls):
        idx[:, u], w[:, u], _ = grid.stencil(system.step(z, u), mode)
        if out_of_grid == "exclude":
            _, _, outside = grid.stencil(system.next_states(X, u), mode, axes=slice(0, d))
            adm[:, u] &= ~outside
    l = query.target(z, system).astype(np.float32)
    vals = [l]
    for _ in range(steps):
        out = np.empty_like(l)
        kernels.backup_plain(vals[-1], l, out, idx, w, adm, grid.n_estimate, query.strategy == "max")
        vals.append(out)
    return np.array(vals), adm


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("mode", ["linear", "nearest"])
@pytest.mark.parametrize("strategy", ["min", "max"])
def test_solve_equals_plain_reference_kernel(case, mode, strategy):
    system, grid = CASES[case]()
    target = reach.BeliefTarget(0, 0.8)
    controls = reach.LikelyControls(0, 0.15) if strategy == "max" else reach.AllControls()
    query = reach.Query(target, controls, strategy, on_empty="most-likely")
    steps = 4
    sol = reach.solve(system, grid, query, steps, mode=mode)
    want, _ = _plain_values(system, grid, query, steps, mode, "clip")
    assert sol.values.dtype == np.float32
    np.testing.assert_allclose(sol.values, want, rtol=0, atol=2e-6)
    assert np.ptp(want[-1]) > 0 and not np.array_equal(want[-1], want[0])  # the check is not trivial


def test_cells_without_admissible_control_keep_l():
    """``out_of_grid="exclude"`` empties the admissible set at some boundary cells: they keep ``l``."""
    system, grid = point_goal_system(speed=1.5), point_grid(9, 11)
    east = reach.MaskControls(lambda x: np.tile([True, True, False, False, False], (x.shape[0], 1)), "east")
    query = reach.Query(reach.BeliefTarget(1, 0.7), east, "min")
    sol = reach.solve(system, grid, query, 3, out_of_grid="exclude")
    want, adm = _plain_values(system, grid, query, 3, "linear", "exclude")
    empty = ~adm.any(axis=1)
    assert empty.any() and sol.stats.excluded_controls > 0
    np.testing.assert_allclose(sol.values, want, rtol=0, atol=2e-6)
    keep = np.repeat(empty, grid.n_estimate)
    assert np.array_equal(sol.values[:, keep], np.broadcast_to(sol.values[0, keep], (4, int(keep.sum()))))


class _SubclassedBayes(reach.BayesLearner):
    """A log-odds Bayes learner whose update is overridden: the per-cell shift shortcut must not apply."""

    def update(self, e, x, u):
        return super().update(e, x, u)


def _function_learner():
    base = point_goal_system()
    fl = reach.FunctionLearner(lambda e, x, u: e * 0.9 + 0.2 * (u[:, None] - 2) - 0.05 * x[:, :1], 1, "affine")
    return reach.JointSystem(base.dynamics, fl, 5, 2), reach.Grid.from_axes(point_grid(9).state_axes, [reach.Axis(-1, 1, 9)])


def _subclassed():
    base = point_goal_system()
    system = reach.JointSystem(base.dynamics, _SubclassedBayes(base.likelihood), 5, 2, likelihood=base.likelihood)
    return system, point_grid(9, 15)


TABLE_CASES = {**CASES, "function-learner": _function_learner, "subclassed-bayes": _subclassed}


@pytest.mark.parametrize("case", sorted(TABLE_CASES))
@pytest.mark.parametrize("mode", ["linear", "nearest"])
def test_compiled_estimate_tables_equal_numpy_stencils(case, mode):
    system, grid = TABLE_CASES[case]()
    tr = reach.build_transitions(system, grid, mode)
    X, E = grid.physical_grid_points(), grid.estimate_grid_points()
    n_x, n_e, d = X.shape[0], E.shape[0], grid.state_dim
    xs, es = np.repeat(X, n_e, axis=0), np.tile(E, (n_x, 1))
    e_out = 0
    for u in range(system.n_controls):
        idx, w, outside = grid.stencil(system.learner.update(es, xs, u), mode, axes=slice(d, None))
        e_out += int(outside.sum())
        assert np.array_equal(tr.eidx[:, u].reshape(-1), idx[:, 0])
        assert np.array_equal(tr.ew[:, u].reshape(-1, w.shape[1]), w.astype(np.float32))
        assert np.array_equal(tr.eidx[:, u].reshape(-1)[:, None] + tr.eoff[None, :], idx)
        pidx, pw, pout = grid.stencil(system.next_states(X, u), mode, axes=slice(0, d))
        assert np.array_equal(tr.pidx[:, u], pidx) and np.array_equal(tr.pw[:, u], pw.astype(np.float32))
        assert np.array_equal(tr.physical_outside[:, u], pout)
    assert tr.estimate_outside == e_out


def test_solve_matches_scipy_regular_grid_interpolator_baseline():
    bench = _bench()
    system, grid, query = bench.workload((11, 10, 12, 9))
    steps = 4
    sol = reach.solve(system, grid, query, steps)
    base, _, _ = bench.baseline_solve(system, grid, query, steps)
    assert np.max(np.abs(sol.values - base)) < 1e-5
    assert np.ptp(base[-1] - base[0]) > 0.1  # the recurrence moved the values


def test_numba_cache_is_used_by_a_second_process():
    system, grid = point_goal_system(), point_grid(5, 5)
    reach.solve(system, grid, reach.Query(reach.BeliefTarget(0, 0.8)), 1)  # compiled (or loaded) here
    code = (
        "import json, numpy as np, sys; sys.path.insert(0, %r)\n"
        "import reach; from reach import kernels; from tests.helpers.systems import point_goal_system, point_grid\n"
        "reach.solve(point_goal_system(), point_grid(5, 5), reach.Query(reach.BeliefTarget(0, 0.8)), 1)\n"
        "f = [kernels.backup, kernels.estimate_stencils]\n"
        "print(json.dumps([[sum(k.stats.cache_hits.values()), sum(k.stats.cache_misses.values())] for k in f]))\n"
    ) % str(Path(__file__).resolve().parents[2])
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=dict(os.environ), check=True)
    stats = json.loads(res.stdout.strip().splitlines()[-1])
    assert all(hits >= 1 and misses == 0 for hits, misses in stats), stats


def test_logodds_shift_shortcut_applies_only_to_the_plain_bayes_learner():
    import importlib

    solve_mod = importlib.import_module("reach.solve")

    system, grid = point_goal_system(), point_grid(7, 9)
    X, E = grid.physical_grid_points(), grid.estimate_grid_points()
    assert solve_mod._logodds_shifts(system.learner, X, E, system.n_controls) is not None
    sub, _ = _subclassed()
    assert solve_mod._logodds_shifts(sub.learner, X, E, sub.n_controls) is None
    prob, _ = _prob_coords()
    assert solve_mod._logodds_shifts(prob.learner, X, E[:, :1] * 0 + 0.5, prob.n_controls) is None


def _peer_hj():
    spec = importlib.util.spec_from_file_location("peer_hj", BENCH.with_name("peer_hj.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bench_peer_hj_without_the_package_is_a_clear_usage_error(monkeypatch, capsys):
    bench = _bench()
    real = importlib.util.find_spec
    monkeypatch.setattr(bench.importlib.util, "find_spec",
                        lambda name, *a: None if name == "hj_reachability" else real(name, *a))
    with pytest.raises(SystemExit) as exc:
        bench._args(["--peer", "hj"])
    assert exc.value.code == 2
    assert "--peer hj needs the hj_reachability package" in capsys.readouterr().err


def test_bench_peer_hj_agrees_with_reach_on_a_tiny_grid():
    """The hj_reachability peer (a different discretisation: continuous-time PDE) on reach's grid: its
    tube and reach's finite worst-case TTLs agree at most nodes, for both solver settings. Measured on
    this grid and horizon (hj's tube: 67 % of the nodes): 0.945 cheapest / 0.927 default; with the
    peer's control choosing the minimiser instead (the human helping, a sign slip) 0.884 / 0.871."""
    pytest.importorskip("hj_reachability")
    bench, peer = _bench(), _peer_hj()
    shape, steps = (9, 8, 10, 7), 3
    system, grid, query = bench.workload(shape)
    sol = reach.solve(system, grid, query, steps)
    out = {"solve_s_warm": 0.01, "backups": 100, "backups_per_cpu_s_incl_precompute": 1e4}  # reach: 0.01 CPU s
    peer.add_to(out, shape, steps, bench.DELTA, sol.values)
    for key in ("peer", "peer_solve_s", "peer_solve_s_default", "peer_compile_s", "speedup_vs_peer",
                "speedup_vs_peer_default", "peer_peak_rss_mb", "peer_agreement_share", "peer_agreement_share_default"):
        assert key in out, key
    assert out["peer"].startswith("hj_reachability ")
    assert out["peer_solve_s"] > 0 and out["speedup_vs_peer"] == out["peer_solve_s"] / 0.01
    assert out["speedup_vs_peer_per_cpu_s_default"] == pytest.approx(out["peer_cpu_s_default"] / 0.01)
    for key in ("", "_default"):
        assert 0.0 <= out[f"peer_agreement_share{key}"] <= 1.0
        assert out[f"peer_agreement_share{key}"] > 0.9, out
        assert 0.5 < out[f"peer_tube_share{key}"] < 0.9, out  # not trivially all-in or all-out
