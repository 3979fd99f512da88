"""Beliefs at the extremes err on the safe side: a branch time is never shorter than the exact worst-case TTL
at the unclipped belief, a goal of belief 0 is never learnt (inf), and priors outside (0, 1) are refused."""
from __future__ import annotations

import math

import numpy as np
import pytest

import reach
from contingency.episode.config import EpisodeConfig
from contingency.episode.run import run_episode

START = (-2.0, -20.0, math.pi / 2)
PRIORS = (1e-300, 1e-15, 1e-11, 1 - 1e-16)


@pytest.fixture(scope="module")
def model():
    from contingency.human.model import load_human_model

    return load_human_model(preset="highway")


@pytest.fixture(scope="module")
def oracle(model):
    from reach.scenarios.intersection import ttl_oracle

    return ttl_oracle(model, threshold=0.27, confidence=0.9)


def _exact(model, prior: float, goal: int) -> float:
    """reach.exact_ttl from the joint state built here, in log-odds, at the unclipped belief."""
    e = model.learner.from_belief(np.array([[prior, 1.0 - prior]]))[0]
    z = np.concatenate([np.array(START), e])[None]
    q = model.query(goal, "max", 0.27, 0.9)
    try:
        return float(reach.exact_ttl(model.system, q, z, model.config.steps, model.config.tol, max_nodes=300_000)[0])
    except reach.FrontierBudgetExceeded:
        return math.nan


@pytest.mark.parametrize("prior", PRIORS)
def test_the_oracle_is_never_shorter_than_the_exact_ttl_at_the_unclipped_belief(model, oracle, prior):
    got = oracle.ttl_s(np.array(START), np.array([prior, 1.0 - prior]))
    for g, name in enumerate(model.goal_names):
        want = _exact(model, prior, g)
        if not math.isnan(want):
            assert got[name] >= want - 1e-9, (prior, name, got[name], want)
            if math.isfinite(want):  # a multiple of the model step, as every TTL
                assert abs(want / model.dt - round(want / model.dt)) < 1e-9


def test_a_goal_of_belief_zero_is_never_learnt(oracle):
    for b, never, at_once in (([0.0, 1.0], "straight", "left"), ([1.0, 0.0], "left", "straight")):
        got = oracle.ttl_s(np.array(START), np.array(b))
        assert got[never] == math.inf and got[at_once] == 0.0
        assert oracle.branch_time_s(np.array(START), np.array(b)) == math.inf
        assert oracle.branch_time_bounded_s(np.array(START), np.array(b), 500) == math.inf


def test_priors_outside_the_open_interval_are_refused():
    for p in (0.0, 1.0, -1e-9, 1.0 + 1e-9, math.nan):
        with pytest.raises(ValueError, match="prior"):
            EpisodeConfig(prior=p)


@pytest.mark.slow
def test_a_tiny_prior_on_the_true_goal_keeps_the_guarantee():
    """The reported case: prior 1e-11 on the true goal. The branch time is the TTL of the belief the robot
    holds (not of 1e-9), so the worst-case human is learnt no later than the branch time."""
    rec = run_episode(EpisodeConfig(planner="max-ttl", driver="worst-case", goal="straight", prior=1e-11,
                                    human_start=START, execution="commit", seed=0))
    assert rec.guarantee_held is not False, (rec.branch_time_used_s, rec.confidence_reached_s)
    if rec.confidence_reached_s is not None:
        assert rec.branch_time_used_s is None or rec.confidence_reached_s <= rec.branch_time_used_s + 1e-9
    if rec.ttl_true_goal_s is not None and rec.branch_time_used_s is not None:
        assert rec.branch_time_used_s >= rec.ttl_true_goal_s - 1e-9
