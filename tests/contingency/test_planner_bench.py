"""The planner benchmark runs and reports its documented keys (timings are not asserted)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "experiments" / "benchmarks" / "planner_bench.py"


@pytest.mark.slow
def test_planner_bench_prints_one_json_object():
    out = subprocess.run([sys.executable, str(BENCH), "--steps", "17"], capture_output=True, text=True,
                         timeout=600, check=True).stdout
    d = json.loads(out)
    for key in ("solves", "median_ms", "p95_ms", "median_iterations", "success_rate", "median_ms_cold",
                "warm_start_speedup", "horizon_s", "dt", "N"):
        assert key in d
    assert d["solves"] == 51 and d["N"] == 30 and d["horizon_s"] == pytest.approx(6.0)
    assert d["success_rate"] == 1.0 and d["median_iterations"] < d["median_iterations_cold"]
    for key in ("set_tree_median_ms", "set_over_path_median_ratio", "occupancy_ms_p95", "occupancy_off_centre_ms_p95"):
        assert d[key] is not None and d[key] > 0, key
    assert d["stage_qp_failures"] == 0 and d["stage_qp_fallbacks"] >= 0  # every real-time QP solved
    for key in ("two_human_tree_median_ms", "three_human_tree_median_ms", "two_human_single_ratio"):
        assert d[key] is not None and d[key] > 0, key  # the nested trees of several humans, same run
    assert d["two_human_tree_solves"] > 0 and d["three_human_tree_solves"] > 0
    assert 0 < d["two_human_tree_eval_share"] < 1 and 0 < d["three_human_tree_eval_share"] < 1
    for key in ("two_human_rti_tree_median_ms", "three_human_rti_tree_median_ms", "two_human_rti_speedup"):
        assert d[key] is not None and d[key] > 0, key  # the nested trees' real-time iterations, same inputs
    assert d["two_human_rti_tree_solves"] > 0 and d["two_human_rti_success_rate"] == 1.0


def test_multi_bench_takes_ipopt_options_as_key_value(capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("multi_bench", BENCH.parent / "multi_bench.py")
    mb = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mb)
    assert mb._option("linear_solver=spral") == ("linear_solver", "spral")
    assert mb._option("max_iter=5") == ("max_iter", 5) and mb._option("tol=1e-6") == ("tol", 1e-6)
    with pytest.raises(SystemExit) as exc:
        mb.main(["--ipopt", "linear_solver"])
    assert exc.value.code == 2 and "--ipopt takes KEY=VALUE, got 'linear_solver'" in capsys.readouterr().err


def test_planner_bench_rejects_too_few_solves():
    r = subprocess.run([sys.executable, str(BENCH), "--steps", "5"], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "at least 50 solves" in r.stderr


@pytest.mark.slow
def test_planner_bench_same_run_reference_reports_ratio():
    """--ref-config: a second planner (here the original offset tree) times the same inputs."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("planner_bench", BENCH)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    d = bench.run(17, "heuristic", 30, hypotheses=bench.HYPOTHESES_3WAY, scenarios=bench.SCENARIOS_3WAY[:1],
                  ref_config={"tree_form": "offset"})
    assert d["tree_solves"] > 0 and d["success_rate_ref"] == 1.0 and d["success_rate"] == 1.0
    assert d["cpu_ratio_tree"] == pytest.approx(d["median_cpu_ms_tree"] / d["median_cpu_ms_tree_ref"], rel=0.01)


def _load(name: str):
    import importlib.util
    spec = importlib.util.spec_from_file_location(name, BENCH.parent / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_planner_bench_peer_needs_the_package(monkeypatch, capsys):
    """--peer do-mpc without do-mpc: an argparse error naming the package (do-mpc is no dependency)."""
    bench = _load("planner_bench")
    monkeypatch.setitem(sys.modules, "do_mpc", None)  # find_spec answers None: as if not installed
    with pytest.raises(SystemExit) as exc:
        bench.main(["--peer", "do-mpc", "--steps", "17"])
    assert exc.value.code == 2 and "needs the do-mpc package" in capsys.readouterr().err


def test_planner_bench_peer_dompc_solves_the_same_problems():
    """do-mpc's multi-stage MPC (both variants) on recorded full-tree problems: its solutions are feasible for
    OUR tree NLP (every row within 1e-3), each branch clears its hypothesis' prediction (the shared segment
    both), bounds hold, and its cost is ours within 1e-3 (relative)."""
    pytest.importorskip("do_mpc")  # a third-party peer, not a dependency
    import numpy as np
    from contingency.planners.contingency import ContingencyConfig, _nlp_for
    from contingency.road.bicycle import rollout
    from contingency.road.footprints import collision_clearance
    bench, peer = _load("planner_bench"), _load("peer_dompc")
    problems = []
    bench.run(3, "heuristic", 30, scenarios=bench.SCENARIOS[:1], rti=False, record=problems)
    assert len(problems) == 3 and [p["step"] for p in problems] == [0, 1, 2]
    cfg = ContingencyConfig()
    nlp, N = _nlp_for(cfg), cfg.horizon_steps
    res = peer.solve_all(problems, cfg)
    mpc = peer.build_mpc(cfg, 2)  # the layout of every MPC with k_b = 2 (the heuristic policy's)
    for name, rs in res.items():
        for r, prob in zip(rs, problems):
            q = peer.unpack_params(prob["p"], N, 2)
            assert r["ok"] and r["viol"] <= 1e-3, (name, prob["step"], r["viol"])
            Xs, U0, Ds, _ = nlp.unpack(peer.to_tree_x(mpc, cfg, r["x"], q["kb"]))
            Us = nlp.controls(U0, Ds, (np.arange(1, N + 1) <= q["kb"]).astype(float))
            t = cfg.dt * np.arange(1, N + 1)
            for h in range(2):
                X = np.hstack([q["x0"][:, None], Xs[h]]).T  # (N+1, 4)
                clear = collision_clearance(X[1:], q["preds"][h][1:], cfg.collision, cfg.discs, cfg.margin)
                assert np.all(clear - cfg.margin_rate * t >= -1e-3), (name, h)
                assert np.allclose(rollout(q["x0"], Us[h].T, cfg.dt, cfg.substeps), X, atol=1e-3)
                assert np.all(X[1:, 3] >= -1e-3) and np.all(X[1:, 3] <= cfg.v_max + 1e-3)
                assert np.all(Us[h][0] >= cfg.a_min - 1e-3) and np.all(Us[h][0] <= cfg.a_max + 1e-3)
                assert np.all(np.abs(Us[h][1]) <= cfg.steer_max + 1e-3)
            assert np.allclose(Us[0][:, :q["kb"]], Us[1][:, :q["kb"]], atol=1e-6)  # the shared controls
    keys = peer.peer_keys(problems[:2], cfg)
    for k in ("peer_median_ms", "peer_p95_ms", "peer_success_rate", "peer_tuned_median_ms", "peer_tuned_p95_ms",
              "peer_tuned_success_rate", "speedup_vs_peer", "speedup_vs_peer_tuned", "peer_cost_gap_median",
              "peer_solves"):
        assert keys[k] is not None, k
    assert keys["peer"].startswith("do-mpc ") and keys["peer_solves"] == 2
    assert keys["peer_success_rate"] == 1.0 and keys["peer_tuned_success_rate"] == 1.0
    assert keys["peer_tuned_fixed_success_rate"] == 1.0 and keys["speedup_vs_peer_tuned_fixed"] is not None
    assert abs(keys["peer_cost_gap_median"]) <= 1e-3 and abs(keys["peer_tuned_cost_gap_median"]) <= 1e-3
