"""The intersection analysis: reference reproduction, exactness, CLI."""
import json
import subprocess
import sys

import numpy as np
import pytest

from oracle import exact_first_hit_steps, exact_ttl_steps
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
    assert exact >= 5  # all but the prior-0.5 g1 case match to the step (see README)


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
    from systems import point_goal_system

    import reach

    system = point_goal_system()
    q = reach.Query(reach.BeliefTarget(0, 0.9), reach.LikelyControls(0, 0.25), "max", on_empty="most-likely")
    rng = np.random.default_rng(3)
    z0 = np.column_stack([rng.uniform(-1, 1, 30), rng.uniform(-1, 1, 30), rng.uniform(-1, 1, 30)])
    np.testing.assert_array_equal(exact_first_hit_steps(system, q, z0, 5), exact_ttl_steps(system, q, z0, 5))


@pytest.mark.slow
def test_default_preset_within_one_step_of_exact_enumeration():
    model = build_model("default")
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
    assert out["results"][0]["ttl_s"] == {"g1": None, "g2": None}
    assert out["results"][0]["branch_time_s"] is None


def test_console_script_help():
    res = subprocess.run([sys.executable, "-m", "reach.cli", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "ttl" in res.stdout


def test_reach_does_not_import_driving_or_solver_stacks():
    code = ("import sys, reach, reach.cli, reach.scenarios.intersection, reach.plots; "
            "bad = [m for m in ('casadi', 'highway_env', 'contingency') if m in sys.modules]; print(bad)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.stdout.strip() == "[]", res.stdout + res.stderr
