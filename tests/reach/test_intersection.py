"""The intersection analysis: reference reproduction, exactness, CLI."""
import json
import subprocess
import sys

import numpy as np
import pytest

from tests.helpers.oracle import exact_first_hit_steps, exact_ttl_steps
from reach.cli import main
from reach.scenarios.intersection import REFERENCE_TTL_S, build_model


@pytest.fixture(scope="module")
def reference():
    return build_model("reference")


def test_reference_preset_reproduces_published_ttls(reference):
    dt = reference.dt
    sols = [reference.solve(k, "max", 0.27, 0.9) for k in (0, 1)]
    exact = 0
    for prior, want in REFERENCE_TTL_S.items():
        z = reference.joint_state(reference.config.start, prior)[None]
        for k, key in enumerate(("g1", "g2")):
            got = sols[k].ttl_steps(z)[0]
            published = round(want[key] / dt)  # published values are rounded to 4 decimals
            assert abs(published * dt - want[key]) < 1e-3
            assert abs(got - published) <= 1, (prior, key, got, published)
            exact += got == published
    assert exact >= 5  # all but the prior-0.5 g1 case match to the step (see docs/intersection.md)


def test_reference_grid_aligned_nearest_equals_enumeration(reference):
    """In nearest mode the grid solve is exact for the snapped system; check the oracle agrees there."""
    k = 1
    q = reference.query(k, "max", 0.27, 0.9)
    sol = reference.solve(k, "max", 0.27, 0.9)
    z0 = reference.joint_state(reference.config.start, 0.5)[None]
    # the snapped (grid) system: exact dynamics followed by nearest-node snapping of the joint state
    grid, system = reference.grid, reference.system
    nodes = grid.points()

    class Snapped:
        state_dim, n_controls = system.state_dim, system.n_controls

        @staticmethod
        def step(z, u):
            return nodes[grid.nearest_index(system.step(z, u))]

        def __getattr__(self, name):
            return getattr(system, name)

    z0 = nodes[grid.nearest_index(z0)]
    want = exact_first_hit_steps(Snapped(), q, z0, reference.config.steps, tol=reference.config.tol)
    assert sol.ttl_steps(z0)[0] == want[0]


def test_first_hit_oracle_equals_level_oracle():
    from tests.helpers.systems import point_goal_system

    import reach

    system = point_goal_system()
    q = reach.Query(reach.BeliefTarget(0, 0.9), reach.LikelyControls(0, 0.25), "max", on_empty="most-likely")
    rng = np.random.default_rng(3)
    z0 = np.column_stack([rng.uniform(-1, 1, 30), rng.uniform(-1, 1, 30), rng.uniform(-1, 1, 30)])
    np.testing.assert_array_equal(exact_first_hit_steps(system, q, z0, 5), exact_ttl_steps(system, q, z0, 5))


@pytest.mark.slow
def test_default_preset_within_one_step_of_exact_enumeration():
    # the grid's own game: U^t on the Q-grid nodes. With the preset's exact-state set the left-turn
    # adversary hides on slivers where P(straight | x, g2) is just above delta and is never identified
    # (exact TTL inf, asserted below): the grid, which sees U^t only at nodes, cannot know that.
    state = build_model("default")
    q = state.query(1, "max", 0.27, 0.9)
    z0 = state.joint_state(state.config.start, 0.5)[None]
    assert exact_first_hit_steps(state.system, q, z0, state.config.steps)[0] == -1
    model = build_model("default", controls_at="node")
    for k in (0, 1):
        sol = model.solve(k, "max", 0.27, 0.9)
        q = model.query(k, "max", 0.27, 0.9)
        for prior in (0.2, 0.5, 0.8):
            z0 = model.joint_state(model.config.start, prior)[None]
            want = exact_first_hit_steps(model.system, q, z0, model.config.steps)[0]
            got = sol.ttl_steps(z0)[0]
            assert want >= 0 and abs(got - want) <= 1, (k, prior, got, want)


def test_cli_json_and_errors(capsys):
    assert main(["ttl", "intersection", "--preset", "reference", "--prior", "0.2", "0.8", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["preset"] == "reference" and out["steps"] == 20 and abs(out["dt_s"] - 0.0891) < 1e-4
    assert [r["prior"] for r in out["results"]] == [0.2, 0.8]
    r = out["results"][0]
    assert r["branch_time_s"] == max(r["ttl_s"].values())
    assert main(["ttl", "intersection", "--prior", "1.5"]) == 2
    assert "--prior must lie in the open interval (0, 1)" in capsys.readouterr().err
    assert main(["ttl", "intersection", "--preset", "nope"]) == 2
    assert "unknown preset" in capsys.readouterr().err
    assert main(["ttl", "intersection", "--threshold", "0.6"]) == 2
    assert "admissible control set" in capsys.readouterr().err


def test_unreached_ttl_is_null_in_json(capsys):
    # the reference clips b(g1) to [1/19, 18/19] = [0.053, 0.947]; at confidence 0.985 its band target
    # is b(g1) in [0.99, 0.995] (b(g2) likewise): unreachable for both goals, so the TTLs are null
    reference = build_model("reference")
    assert reference.config.belief_clip[1] < 0.99
    assert main(["ttl", "intersection", "--preset", "reference", "--prior", "0.2", "--confidence", "0.985",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["results"][0]["ttl_s"] == {"g1": None, "g2": None}  # the reference preset's goals are g1, g2
    assert out["results"][0]["branch_time_s"] is None


def test_console_script_help():
    res = subprocess.run([sys.executable, "-m", "reach.cli", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "ttl" in res.stdout


def test_reach_does_not_import_driving_or_solver_stacks():
    code = ("import sys, reach, reach.cli, reach.scenarios.intersection, reach.plots; "
            "bad = [m for m in ('casadi', 'highway_env', 'contingency') if m in sys.modules]; print(bad)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.stdout.strip() == "[]", res.stdout + res.stderr


def test_cli_exact_adds_exact_ttls_and_branch_time_is_their_max(capsys, reference):
    assert main(["ttl", "intersection", "--preset", "reference", "--prior", "0.2", "0.8", "--exact", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    import reach

    for r in out["results"]:
        assert set(r["ttl_s"]) == {"g1", "g2"}
        assert set(r["ttl_exact_s"]) == set(r["ttl_upper_s"]) == set(r["ttl_lower_s"]) == set(reference.goal_names)
        assert r["state"] == list(reference.config.start)
        z = reference.joint_state(reference.config.start, r["prior"])[None]
        for k, key in enumerate(reference.goal_names):
            want = reach.exact_ttl(reference.system, reference.query(k), z, reference.config.steps,
                                   reference.config.tol)[0]
            got = r["ttl_exact_s"][key]
            assert (got is None and np.isinf(want)) or got == pytest.approx(want)
        assert all(r["exact"].values())
        vals = [np.inf if v is None else v for v in r["ttl_upper_s"].values()]
        assert (r["branch_time_s"] is None and np.isinf(max(vals))) or r["branch_time_s"] == pytest.approx(max(vals))


def test_cli_validate_json_keys_and_figure(capsys, tmp_path):
    assert main(["validate", "intersection", "--preset", "reference", "--samples", "6", "--seed", "1",
                 "--goal", "g1", "--json", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    keys = {"preset", "samples", "exact_equal", "within1", "optimistic_by_2plus", "max_optimistic_steps",
            "max_pessimistic_steps", "by_goal"}
    assert keys <= set(out)
    assert out["preset"] == "reference" and list(out["by_goal"]) == ["g1"]
    g = out["by_goal"]["g1"]
    assert g["samples"] + g["undetermined"] == 6
    for s in (out, g):
        assert all(0.0 <= s[k] <= 1.0 for k in ("exact_equal", "within1", "optimistic_by_2plus"))
        assert s["exact_equal"] <= s["within1"]
        assert isinstance(s["max_optimistic_steps"], int) and isinstance(s["max_pessimistic_steps"], int)
    assert (tmp_path / "validation_reference.png").stat().st_size > 0
    assert main(["validate", "intersection", "--preset", "reference", "--goal", "nope"]) == 2
    assert "--goal must be one of" in capsys.readouterr().err
    assert main(["validate", "intersection", "--preset", "reference", "--samples", "0"]) == 2
    assert "--samples" in capsys.readouterr().err


def test_exact_oracle_is_exact_and_cached(reference):
    import reach
    from reach.scenarios.intersection import ttl_oracle

    oracle = ttl_oracle(reference)
    x0 = np.array(reference.config.start)
    got = oracle.ttl_s(x0, 0.2)
    z = reference.joint_state(x0, 0.2)[None]
    for k, name in enumerate(reference.goal_names):
        want = reach.exact_ttl(reference.system, reference.query(k), z, reference.config.steps, reference.config.tol)[0]
        assert got[name] == want
    assert oracle.branch_time_s(x0, 0.2) == max(got.values())
    assert len(oracle._bounds_memo) == 1 and oracle._solutions is None  # no grid solve needed for exact answers
    oracle.ttl_s(x0, 0.2)
    assert len(oracle._bounds_memo) == 1 and oracle.bounded_answers == 0


@pytest.mark.slow
def test_highway_exact_ttl_from_the_lane_start():
    """The documented exact worst-case TTLs (docs/intersection.md) of the highway preset (steps of 0.1 s), from the lane start
    and half-way between joint-grid nodes; the independent recursion agrees on the cheap cases."""
    import reach

    model = build_model("highway")
    c = model.config
    want = {0: (14, 10, 4), 1: (19, 22, 23)}  # U^t at the exact state (node snapping: left 21 / 23 / 24)
    for k in (0, 1):
        q = model.query(k, "max")
        z = np.stack([model.joint_state(c.start, p) for p in (0.2, 0.5, 0.8)])
        got = reach.exact_ttl_steps(model.system, q, z, c.steps, c.tol)
        assert tuple(got) == want[k]
    q = model.query(0, "max")
    z = np.stack([model.joint_state((-1.5, -25.0, np.pi / 2), p) for p in (0.2, 0.8)])
    np.testing.assert_array_equal(reach.exact_ttl_steps(model.system, q, z, c.steps, c.tol),
                                  exact_first_hit_steps(model.system, q, z, c.steps, c.tol))


def test_concurrent_cache_writes_do_not_collide(tmp_path):
    """Two processes that compute the same cache entries at once (a sweep's workers) both succeed: each
    writes its own temporary file and publishes it atomically (a shared '.tmp' name made one of them
    fail with FileNotFoundError)."""
    import os
    import subprocess
    import sys

    code = ("from reach.scenarios.intersection import build_model\n"
            "m = build_model('reference')\n"
            "for k in (0, 1):\n"
            "    m.solve(k)\n")
    env = {**os.environ, "REACH_CACHE_DIR": str(tmp_path)}
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stderr=subprocess.PIPE, text=True)
             for _ in range(3)]
    errs = [p.communicate(timeout=600)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], errs
    assert not list(tmp_path.glob("*.tmp")), "temporary files left behind"
    assert len(list(tmp_path.glob("intersection-V-*.npz"))) == 2
