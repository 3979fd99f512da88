"""Branch-time policies: their answers, their use of the oracle, and how the optimiser applies them."""

import math

import numpy as np
import pytest

from contingency.planners.branching import (HEURISTIC_BRANCH_TIME_S, AdaptiveTTL, FixedBranchTime, MaxTTLAtStart,
                                            SafeguardAll, make_policy, steps_from_branch_time)
from contingency.planners import ContingencyConfig, PlannerInput, make_planner


class StubOracle:
    """Returns ``value`` (or value(x_h, b) if callable) and records every query."""

    def __init__(self, value):
        self.value, self.calls = value, []

    def branch_time_s(self, x_h, b):
        self.calls.append((np.array(x_h), np.array(b)))
        return self.value(x_h, b) if callable(self.value) else self.value


def inp(t=0.0, human=(-2.0, -25.0, math.pi / 2), b=(0.5, 0.5)):
    return PlannerInput(t, np.array([2.0, 30.0, -math.pi / 2, 6.0]), np.array([human]), np.array(b))


def test_fixed_policies():
    assert SafeguardAll().branch_time_s(inp()) == math.inf
    assert FixedBranchTime().branch_time_s(inp(3.0)) == HEURISTIC_BRANCH_TIME_S == 0.3265
    assert make_policy("heuristic", seconds=0.5).branch_time_s(inp()) == 0.5
    with pytest.raises(ValueError, match="seconds"):
        FixedBranchTime(-1.0)


def test_max_ttl_queries_once_at_episode_start_and_counts_down():
    oracle = StubOracle(1.5)
    pol = MaxTTLAtStart(oracle)
    assert pol.branch_time_s(inp(2.0)) == 1.5
    oracle.value = 99.0  # later answers are not asked for
    assert pol.branch_time_s(inp(2.6)) == pytest.approx(0.9)
    assert pol.branch_time_s(inp(5.0)) == 0.0
    assert len(oracle.calls) == 1
    np.testing.assert_array_equal(oracle.calls[0][1], [0.5, 0.5])
    pol.reset()
    assert pol.branch_time_s(inp(0.0)) == 99.0 and len(oracle.calls) == 2
    assert MaxTTLAtStart(StubOracle(math.inf)).branch_time_s(inp()) == math.inf


def test_adaptive_ttl_requeries_with_current_state_and_belief():
    oracle = StubOracle(lambda x, b: 2.0 * b[1])
    pol = AdaptiveTTL(oracle)
    assert pol.branch_time_s(inp(0.0, b=(0.5, 0.5))) == 1.0
    assert pol.branch_time_s(inp(0.2, human=(-2.0, -24.0, 1.5), b=(0.9, 0.1))) == pytest.approx(0.2)
    assert len(oracle.calls) == 2
    np.testing.assert_array_equal(oracle.calls[1][0], [-2.0, -24.0, 1.5])


def test_oracle_is_required_and_checked():
    for name in ("max-ttl", "adaptive-ttl"):
        with pytest.raises(ValueError, match="oracle"):
            make_policy(name)
    with pytest.raises(ValueError, match="unknown branch policy"):
        make_policy("sometimes")
    with pytest.raises(ValueError, match="oracle"):
        AdaptiveTTL(StubOracle(float("nan"))).branch_time_s(inp())


def test_steps_from_branch_time():
    assert steps_from_branch_time(math.inf, 0.2, 30) == 30
    assert steps_from_branch_time(0.0, 0.2, 30) == 1  # the control applied now is always shared
    assert steps_from_branch_time(0.3265, 0.2, 30) == 2
    assert steps_from_branch_time(0.4, 0.2, 30) == 2  # exact multiple: no extra step from round-off
    assert steps_from_branch_time(100.0, 0.2, 30) == 30
    with pytest.raises(ValueError):
        steps_from_branch_time(-0.1, 0.2, 30)


def test_policies_drive_the_optimiser_by_name():
    cfg = ContingencyConfig()
    oracle = StubOracle(lambda x, b: 1.0 if b[0] < 0.9 else 0.0)
    for name, kw, want_kb in (("safeguard-all", {}, cfg.horizon_steps), ("heuristic", {}, 2),
                              ("max-ttl", {"oracle": oracle}, 5), ("adaptive-ttl", {"oracle": oracle}, 5)):
        pl = make_planner(name, config=cfg, **kw)
        assert pl.name() == name
        out = pl.plan(inp())
        assert out.diagnostics.success, (name, out.diagnostics)
        assert out.diagnostics.k_b == want_kb
        assert out.plan.shared.states.shape[0] == want_kb + 1
    # adaptive follows the belief at the next replan; max-ttl keeps its start value (counted down)
    confident = inp(0.2, b=(0.95, 0.05))
    ad, mx = make_planner("adaptive-ttl", oracle=oracle), make_planner("max-ttl", oracle=oracle)
    ad.plan(inp()), mx.plan(inp())
    assert ad.plan(confident).diagnostics.k_b == 1
    assert mx.plan(confident).diagnostics.branch_time_s == pytest.approx(0.8)
    # an explicit branch time in the input overrides the policy
    explicit = PlannerInput(0.0, confident.robot_state, confident.human_history, confident.belief, 0.6)
    assert make_planner("safeguard-all").plan(explicit).diagnostics.k_b == 3


class BoundedOracle(StubOracle):
    """An oracle with a budgeted exact query: None (over budget) for beliefs above 0.6."""

    def branch_time_bounded_s(self, x_h, b, max_nodes):
        self.bounded_calls = getattr(self, "bounded_calls", 0) + 1
        return None if b[0] > 0.6 else 0.3


def test_adaptive_ttl_uses_bounded_exact_queries_and_counts_down_when_over_budget():
    oracle = BoundedOracle(2.0)
    pol = AdaptiveTTL(oracle, replan_max_nodes=50)
    assert pol.branch_time_s(inp(0.0, b=(0.5, 0.5))) == 2.0  # first call: the full query
    assert pol.branch_time_s(inp(0.2, b=(0.5, 0.5))) == 0.3  # cheap exact answer
    assert pol.branch_time_s(inp(0.6, b=(0.9, 0.1))) == pytest.approx(1.4)  # over budget: 2.0 - 0.6
    assert pol.countdown_replans == 1 and oracle.bounded_calls == 2 and len(oracle.calls) == 1
    pol.reset()
    assert pol.branch_time_s(inp(1.0, b=(0.9, 0.1))) == 2.0 and pol.countdown_replans == 0
    with pytest.raises(ValueError, match="replan_max_nodes"):
        AdaptiveTTL(oracle, replan_max_nodes=0)
