"""Confidence-aware analysis: the engine's TTLs on the bookstore model against exact enumeration."""
import numpy as np
import pytest
from tests.helpers.experiments import load_experiment
from tests.helpers.oracle import exact_ttl_steps as exact_steps

import reach


conf = load_experiment("confidence")


@pytest.mark.parametrize("prior", [0.2, 0.5])
def test_ttl_equals_exact_enumeration_on_bookstore(prior):
    horizon = 4
    setup = conf.ConfidenceSetup(steps=horizon)
    world, system, grid, _ = conf.build(setup)
    q = conf.query(setup)
    sol = reach.solve(system, grid, q, horizon)
    rng = np.random.default_rng(1)
    free = world.free_nodes()
    xy = free[rng.choice(len(free), 40, replace=False)]
    # the cluttered aisles of the lower-right stacks, where learning is slow
    xy = np.concatenate([xy, free[(free[:, 0] > 2.2) & (free[:, 1] < -1.0)][:20]])
    z = np.column_stack([xy, np.full(len(xy), conf.logodds(prior))])
    got = sol.ttl_steps(z)
    want = exact_steps(system, q, z, horizon)
    assert np.array_equal(got, want), (got, want)
    assert len(np.unique(want)) >= 2  # not a trivial check


def test_ttl_grows_for_optimistic_priors_and_map_is_large():
    setup = conf.ConfidenceSetup(steps=8, priors=(0.2, 0.5, 0.8), n_prior_states=121)
    res = conf.run(setup)
    means = [res["by_prior"][p]["mean"] for p in setup.priors]
    assert means[0] > means[1] > means[2]
    assert len(res["free"]) >= 1000
    # a 50/50 prior is at least two informative steps away from b >= 0.9 (one step cannot do it)
    assert res["ttl_min_s"] == pytest.approx(2 * setup.dt)


def test_bad_setup_is_rejected():
    with pytest.raises(ValueError, match="priors"):
        conf.ConfidenceSetup(priors=(0.0, 0.5))
    with pytest.raises(ValueError, match="betas"):
        conf.ConfidenceSetup(betas=(0.1, -1.0))
