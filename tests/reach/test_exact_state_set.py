"""One admissible set everywhere: ``U^t`` with ``P`` at the exact state on the highway-like presets, the
``--admissible`` switch, ``--state`` and the certified TTL keys of ``reach ttl --exact``, checked against
a brute-force enumeration that shares nothing with :mod:`reach.exact` (own admissible test, own Bayes
update in log-odds, no merging of states)."""
import json

import numpy as np
import pytest

from reach.cli import main
from reach.scenarios.intersection import build_model, preset_config

LOGIT_09 = float(np.log(0.9 / 0.1))


def brute_force_ttl_steps(human, goal: int, x0, b_goal: float, steps: int, delta: float = 0.27) -> int:
    """Worst-case TTL (steps, -1 = not within ``steps``) of ``goal`` for two goals: every sequence of
    controls with ``P(u | x; goal) >= delta`` at the exact state, one row per sequence (no merging);
    ``r = log b(other) - log b(goal)``, learned when ``b(goal) >= 0.9``, i.e. ``r <= -logit(0.9)``."""
    x = np.atleast_2d(np.asarray(x0, dtype=float))
    r = np.array([np.log1p(-b_goal) - np.log(b_goal)])
    for k in range(steps + 1):
        alive = r > -LOGIT_09
        x, r = x[alive], r[alive]
        if x.shape[0] == 0:
            return k
        if k == steps:
            return -1
        p = human.likelihood(x)
        xs, rs = [], []
        for u in range(p.shape[1]):
            ok = p[:, u, goal] >= delta
            xs.append(human.step(x[ok], u))
            rs.append(r[ok] + np.log(p[ok, u, 1 - goal]) - np.log(p[ok, u, goal]))
        x, r = np.concatenate(xs), np.concatenate(rs)
        assert x.shape[0] < 200_000, "brute force too large for a test"
    return -1


def test_presets_define_the_set_at_the_exact_state():
    assert preset_config("highway").controls_at == "state"
    assert preset_config("default").controls_at == "state"
    assert preset_config("highway-3way").controls_at == "state"
    assert preset_config("reference").controls_at == "node"
    m = build_model("highway")
    assert m.query(0).controls.snap_axes is None
    assert build_model("highway", controls_at="node").query(0).controls.snap_axes is not None


@pytest.fixture(scope="module")
def highway():
    return build_model("highway")


def test_cli_state_exact_equals_brute_force_with_exact_state_set(capsys, highway):
    x = [-2.108, -22.334, 1.5355]
    assert main(["ttl", "intersection", "--preset", "highway", "--state=-2.108,-22.334,1.5355", "--prior", "0.379",
                 "--exact", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["admissible"] == "state"
    (r,) = out["results"]
    assert r["state"] == x and r["prior"] == 0.379
    c = highway.config
    for g, name in enumerate(highway.goal_names):
        b_goal = 0.379 if g == 0 else 1 - 0.379
        want = brute_force_ttl_steps(highway.human, g, x, b_goal, c.steps)
        assert want > 0
        assert r["ttl_exact_s"][name] == pytest.approx(want * c.dt)
        assert r["ttl_upper_s"][name] == r["ttl_lower_s"][name] == r["ttl_exact_s"][name] and r["exact"][name]
    assert r["branch_time_s"] == pytest.approx(max(r["ttl_upper_s"].values()))
    # the left turn from this start: 15 steps with the exact-state set (the snapped set said 14)
    assert r["ttl_exact_s"]["left"] == pytest.approx(1.5)


def test_no_grid_answers_from_the_certified_bounds_alone(capsys, highway):
    args = ["ttl", "intersection", "--preset", "highway", "--state=-2.108,-22.334,1.5355", "--prior", "0.379", "--exact",
            "--json"]
    assert main(args) == 0
    full = json.loads(capsys.readouterr().out)["results"][0]
    assert main(args + ["--no-grid"]) == 0
    out = json.loads(capsys.readouterr().out)
    (r,) = out["results"]
    # one key scheme: ttl_s and out_of_grid keyed by goal name, as ttl_exact_s
    assert r["ttl_s"] == {"straight": None, "left": None} and out["out_of_grid"] == {"straight": None, "left": None}
    assert set(r["ttl_exact_s"]) == set(r["ttl_s"])
    for key in ("ttl_exact_s", "ttl_upper_s", "ttl_lower_s", "exact", "branch_time_s"):
        assert r[key] == full[key]
    assert main(["ttl", "intersection", "--preset", "highway", "--no-grid"]) == 2
    assert "--no-grid needs --exact" in capsys.readouterr().err


def test_admissible_switch_reproduces_the_node_set(capsys, highway):
    args = ["ttl", "intersection", "--preset", "highway", "--state=-2.108,-22.334,1.5355", "--prior", "0.379",
            "--exact", "--json", "--admissible"]
    assert main(args + ["node"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["admissible"] == "node"
    node = build_model("highway", controls_at="node")
    import reach

    z = node.joint_state([-2.108, -22.334, 1.5355], 0.379)[None]
    for g, name in enumerate(node.goal_names):
        want = reach.exact_ttl(node.system, node.query(g), z, node.config.steps, node.config.tol)[0]
        assert out["results"][0]["ttl_exact_s"][name] == pytest.approx(want)


def test_state_flag_is_repeatable_and_checked(capsys):
    assert main(["ttl", "intersection", "--preset", "reference", "--state=6,1.83,3.14159", "--state=5.5,1.5,3.1",
                 "--prior", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["state"] for r in out["results"]] == [[6.0, 1.83, 3.14159], [5.5, 1.5, 3.1]]
    assert "reference_ttl_s" not in out["results"][0]
    assert main(["ttl", "intersection", "--preset", "reference", "--state", "-5.5,1.5,3.1", "--prior", "0.5",
                 "--json"]) == 0  # a negative X after a space is read as the value, not as a flag
    assert json.loads(capsys.readouterr().out)["results"][0]["state"] == [-5.5, 1.5, 3.1]
    assert main(["ttl", "intersection", "--preset", "reference", "--state=1,2"]) == 2
    assert "--state must be X,Y,HEADING" in capsys.readouterr().err
    assert main(["ttl", "intersection", "--preset", "reference", "--state=1,2,nan"]) == 2
    assert "--state must be X,Y,HEADING" in capsys.readouterr().err
    assert main(["ttl", "intersection", "--preset", "reference", "--state=100,0,0"]) == 2
    assert "X = 100 m lies outside the model's grid" in capsys.readouterr().err
    assert main(["ttl", "intersection", "--preset", "reference", "--exact", "--time-budget", "0"]) == 2
    assert "--time-budget must be a positive number" in capsys.readouterr().err
