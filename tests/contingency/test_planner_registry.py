"""Planner registry, the plug-in example (constant-speed) and the base class's timing."""

import math

import numpy as np
import pytest

from contingency.planners import (Planner, PlannerDiagnostics, PlannerInput, PlannerOutput, available_planners,
                                  make_planner, register_planner)
from contingency.planners.registry import _REGISTRY
from contingency.road.bicycle import rollout


def inp(state, t=0.0, hist=((-2.0, -25.0, math.pi / 2),)):
    return PlannerInput(t, np.asarray(state, float), np.asarray(hist, float), np.array([0.5, 0.5]))


def test_contract_names_are_registered():
    names = available_planners()
    for n in ("safeguard-all", "heuristic", "max-ttl", "adaptive-ttl", "constant-speed", "stop-and-go"):
        assert n in names
    with pytest.raises(ValueError, match="valid names: ") as err:
        make_planner("no-such-planner")
    listed = str(err.value).split("valid names: ", 1)[1].split(", ")
    assert listed == sorted(listed) and {"adaptive-ttl", "constant-speed", "max-ttl"} <= set(listed)
    with pytest.raises(ValueError, match="accepted keywords: .*branch_time_s"):
        make_planner("heuristic", branch_time=1.0)  # a typo is an error, not ignored


def test_register_a_new_planner_by_name():
    class Still(Planner):
        def name(self):
            return "still"

        def compute_plan(self, inp):
            return PlannerOutput(-1.0, 0.0, None, PlannerDiagnostics(status="ok"))

    try:
        register_planner("test-still", Still)
        with pytest.raises(ValueError, match="already registered"):
            register_planner("test-still", Still)
        out = make_planner("test-still").plan(inp([2.0, 30.0, -math.pi / 2, 5.0]))
        assert out.acceleration == -1.0 and out.diagnostics.wall_ms > 0  # timed by the base class
        with pytest.raises(ValueError, match="PlannerInput"):
            make_planner("test-still").plan({"time_s": 0.0})
    finally:
        _REGISTRY.pop("test-still", None)
    with pytest.raises(ValueError, match="callable"):
        register_planner("x", 3)


def test_constant_speed_baseline_follows_the_left_turn():
    pl = make_planner("constant-speed", speed=6.0)
    x = np.array([2.0, 30.0, -math.pi / 2, 4.0])
    from contingency.road.geometry import IntersectionGeometry
    route = IntersectionGeometry().robot_route()
    for k in range(60):
        out = pl.plan(inp(x, t=0.2 * k))
        x = rollout(x, [out.control], 0.2, 2)[-1]
        assert abs(route.frenet(x[0], x[1])[1]) < 1.0  # its 2 m wide body stays in the 4 m lane
    assert x[0] < -15.0 and abs(x[1] + 2.0) < 0.3 and x[3] == pytest.approx(6.0, abs=0.05)


def test_stop_and_go_waits_for_the_human():
    pl = make_planner("stop-and-go")
    x = np.array([2.0, 20.0, -math.pi / 2, 6.0])
    hist = [(-2.0, -12.0, math.pi / 2)]
    for k in range(25):
        out = pl.plan(inp(x, t=0.2 * k, hist=hist))
        x = rollout(x, [out.control], 0.2, 2)[-1]
        x[3] = max(x[3], 0.0)
        hist.append((-2.0, hist[-1][1] + 1.2, math.pi / 2))
        if k == 8:
            assert x[1] > 11.0 + 2.4  # stopped before the stop line while the human approaches
    assert x[1] < 11.0  # and went once it had passed


def test_the_documented_plugin_example_runs_as_written():
    """The example in contingency.planners.baselines' docstring, executed verbatim (name changed)."""
    import textwrap

    import contingency.planners.baselines as baselines
    from contingency.road.geometry import IntersectionGeometry
    from contingency.planners.baselines import pure_pursuit_steering

    doc = baselines.__doc__
    code = textwrap.dedent(doc.split("::\n")[1].split("\nafter which")[0])
    assert len([ln for ln in code.strip().splitlines()]) < 30
    code = code.replace('"constant-speed"', '"doc-example"')
    ns = dict(Planner=Planner, PlannerInput=PlannerInput, PlannerOutput=PlannerOutput,
              PlannerDiagnostics=PlannerDiagnostics, IntersectionGeometry=IntersectionGeometry, np=np,
              pure_pursuit_steering=pure_pursuit_steering, register_planner=register_planner)
    try:
        exec(compile(code, "baselines-docstring", "exec"), ns)
        out = make_planner("doc-example", speed=5.0).plan(inp([2.0, 30.0, -math.pi / 2, 4.0]))
        assert out.acceleration == pytest.approx(1.0) and abs(out.steering) < 1e-9
    finally:
        _REGISTRY.pop("doc-example", None)


def test_config_overrides_by_dict_for_sweeps():
    pl = make_planner("heuristic", config={"horizon_steps": 20, "weights": {"speed": 0.3}, "ipopt": {"max_cpu_time": 5.0}})
    assert pl.config.horizon_steps == 20 and pl.config.weights.speed == 0.3
    assert pl.plan(inp([2.0, 30.0, -math.pi / 2, 5.0])).diagnostics.success
    with pytest.raises(ValueError, match="config"):
        make_planner("heuristic", config={"horizon": 20})
