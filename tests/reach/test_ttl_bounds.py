"""``reach.ttl_bounds``: exact where the search finishes, otherwise sound bounds ``lower <= exact <= upper``
on random systems with budgets that force the bound path (both strategies, two and three hypotheses),
the interval extensions it relies on checked by sampling, and a search for admissible sequences that
would beat the upper bound on the highway preset."""
import math

import numpy as np
import pytest

import reach
from reach.abstraction import AbstractionUnavailable, box_vertices, interval_cos
from tests.helpers.systems import random_softmax_system


def _query(system, h, strategy, delta=0.25, conf=None):
    conf = (0.7 if system.learner.n_hypotheses == 2 else 0.55) if conf is None else conf
    return reach.Query(reach.BeliefTarget(h, conf), reach.LikelyControls(h, delta), strategy, on_empty="most-likely")


def _start(system, rng):
    k = system.learner.n_hypotheses
    b = rng.dirichlet(np.ones(k) * 3)
    b = np.clip(b, 0.05, 0.95)
    b /= b.sum()
    return np.concatenate([rng.uniform(-1.5, 1.5, 2), system.learner.from_belief(b)[0]])


def _inf(k: int) -> float:
    return math.inf if k < 0 else k


@pytest.mark.parametrize("n_hyp", [2, 3])
@pytest.mark.parametrize("strategy", ["max", "min"])
def test_bounds_contain_the_exact_ttl_on_random_systems(n_hyp, strategy):
    """lower <= exact <= upper for ttl_bounds, and the raw over-approximation alone (no beam, no exact
    prefix) is on the safe side: >= exact for max, <= exact for min."""
    from reach.abstraction import abstract_ttl_steps

    steps, bounded, raw_checked = 9, 0, 0
    for seed in range(8):
        system = random_softmax_system(seed, n_hyp=n_hyp, beta=1.5)
        rng = np.random.default_rng(100 + seed)
        for h in range(n_hyp):
            q = _query(system, h, strategy)
            for _ in range(3):
                z = _start(system, rng)
                exact = int(reach.exact_ttl_steps(system, q, z, steps)[0])
                full = reach.ttl_bounds(system, q, z, steps)
                assert full.exact and full.lower_steps == full.upper_steps == exact and full.boxes_max == 0
                ex = _inf(exact)
                for max_nodes in (1, 4):
                    for max_boxes in (3, 64):
                        b = reach.ttl_bounds(system, q, z, steps, max_nodes=max_nodes, max_boxes=max_boxes)
                        lo, hi = _inf(b.lower_steps), _inf(b.upper_steps)
                        assert lo <= ex <= hi, (seed, h, z, exact, b)
                        assert b.lower_s == (lo * system.dt if lo < math.inf else math.inf)
                        assert not b.exact or lo == hi == ex
                        bounded += b.boxes_max > 0
                if exact != 0:
                    for max_boxes in (1, 3, 64):
                        raw, _ = abstract_ttl_steps(system, q, z[None], 0, steps, 0.0, max_boxes)
                        assert (_inf(raw) >= ex) if strategy == "max" else (_inf(raw) <= ex), (seed, h, raw, exact)
                        raw_checked += 1
    assert bounded > 20 and raw_checked > 100  # the bound path was exercised


def test_bound_is_tight_on_fine_boxes():
    """With many small boxes the over-approximation is close: within 2 steps on most random starts."""
    steps, gaps = 9, []
    for seed in range(6):
        system = random_softmax_system(seed)
        rng = np.random.default_rng(seed)
        q = _query(system, 0, "max")
        for _ in range(3):
            z = _start(system, rng)
            exact = int(reach.exact_ttl_steps(system, q, z, steps)[0])
            b = reach.ttl_bounds(system, q, z, steps, max_nodes=2, max_boxes=4096)
            if exact >= 0 and b.upper_steps >= 0:
                gaps.append(b.upper_steps - exact)
    assert gaps and min(gaps) >= 0 and np.mean(np.array(gaps) <= 2) >= 0.8, gaps


def test_interval_extensions_contain_sampled_points():
    rng = np.random.default_rng(0)
    system = random_softmax_system(3, n_hyp=3)
    box = system.box_model
    lo = rng.uniform(-2.5, 2.0, (40, 2))
    hi = lo + rng.uniform(0, 0.9, (40, 2)) * (rng.uniform(size=(40, 1)) < 0.8)
    llo, lhi = box.log_likelihood_box(lo, hi)
    for i in range(40):
        x = lo[i] + rng.uniform(size=(300, 2)) * (hi[i] - lo[i])
        lp = np.log(system.probabilities(x))
        assert np.all(lp >= llo[i] - 1e-9) and np.all(lp <= lhi[i] + 1e-9)
    pt = lo[:5]
    plo, phi = box.log_likelihood_box(pt, pt.copy())
    np.testing.assert_allclose(plo, np.log(system.probabilities(pt)), atol=1e-9)
    np.testing.assert_allclose(phi, plo, atol=1e-12)
    # interval cosine
    a = rng.uniform(-10, 10, 500)
    b = a + rng.uniform(0, 7, 500)
    clo, chi = interval_cos(a, b)
    t = a[:, None] + (b - a)[:, None] * np.linspace(0, 1, 2001)[None]
    assert np.all(np.cos(t).min(axis=1) >= clo - 1e-12) and np.all(np.cos(t).max(axis=1) <= chi + 1e-12)
    assert np.all(np.cos(t).min(axis=1) <= clo + 1e-5) and np.all(np.cos(t).max(axis=1) >= chi - 1e-5)


def test_box_vertices_cover_box_ends_and_grid_lines():
    ax = (reach.Axis(0.0, 4.0, 5), reach.Axis(0.0, 2 * np.pi, 4, periodic=True))
    pts, off = box_vertices(ax, np.array([[0.5, 0.1], [2.0, 6.0]]), np.array([[2.5, 0.1], [2.0, 8.0]]))
    assert off.tolist() == [0, 4]
    assert sorted(set(pts[:4, 0])) == [0.5, 1.0, 2.0, 2.5] and set(pts[:4, 1]) == {0.1}
    assert sorted(pts[4:, 1]) == pytest.approx([6.0, 2 * np.pi, 2.5 * np.pi, 8.0])


@pytest.fixture(scope="module")
def highway():
    from reach.scenarios.intersection import build_model

    return build_model("highway")


def test_dubins_box_model_contains_sampled_points(highway):
    rng = np.random.default_rng(1)
    box = highway.system.box_model
    lo = np.column_stack([rng.uniform(-4, 0, 30), rng.uniform(-27, -10, 30), rng.uniform(0, 2 * np.pi, 30)])
    hi = lo + rng.uniform(0, 1, (30, 3)) * np.array([0.6, 0.6, 0.3])
    llo, lhi = box.log_likelihood_box(lo, hi)
    for i in range(30):
        x = lo[i] + rng.uniform(size=(200, 3)) * (hi[i] - lo[i])
        lp = np.log(highway.likelihood(x))
        assert np.all(lp >= llo[i] - 1e-9) and np.all(lp <= lhi[i] + 1e-9)
        for u in range(highway.human.n_controls):
            a, b = box.step_box(lo[i : i + 1], hi[i : i + 1], u)
            nx = highway.step(x, u)
            dphi = np.mod(nx[:, 2] - a[0, 2], 2 * np.pi)
            assert np.all(nx[:, :2] >= a[0, :2] - 1e-12) and np.all(nx[:, :2] <= b[0, :2] + 1e-12)
            assert np.all((dphi <= b[0, 2] - a[0, 2] + 1e-12) | (dphi >= 2 * np.pi - 1e-12))


def _survival_steps(system, query, z, steps, rng, greedy: bool) -> int:
    """First level at which one admissible sequence (random, or greedy: farthest from the target) is in the
    target (max game), ``-1`` beyond ``steps``."""
    for k in range(steps + 1):
        if query.target(z[None], system)[0] <= 0:
            return k
        if k == steps:
            return -1
        adm = np.flatnonzero(query.admissible(z[None, :3], system)[0])
        cand = np.stack([system.step(z[None], u)[0] for u in adm])
        if greedy:
            z = cand[int(np.argmax(query.target(cand, system)))]
        else:
            z = cand[rng.integers(len(cand))]
    return -1


def test_no_admissible_sequence_beats_the_upper_bound_on_the_highway(highway):
    """A search for a witness against soundness: greedy and random admissible sequences from lane starts
    never stay outside the target longer than the bound says, with budgets that force the bound path."""
    c = highway.config
    rng = np.random.default_rng(7)
    bounded = 0
    for x0 in ((-2.0, -25.0, np.pi / 2), (-1.2, -24.0, np.pi / 2 + 0.08), (-2.6, -22.0, np.pi / 2 - 0.05)):
        for prior in (0.2, 0.5, 0.8):
            z = highway.joint_state(x0, prior)
            for g in range(2):
                q = highway.query(g, "max")
                b = reach.ttl_bounds(highway.system, q, z, c.steps, c.tol, max_nodes=30, max_boxes=512)
                bounded += not b.exact
                hi = math.inf if b.upper_steps < 0 else b.upper_steps
                lo = math.inf if b.lower_steps < 0 else b.lower_steps
                assert lo <= hi
                for i in range(25):
                    s = _survival_steps(highway.system, q, z, c.steps, rng, greedy=(i == 0))
                    assert (math.inf if s < 0 else s) <= hi, (x0, prior, g, s, b)
    assert bounded >= 4


def test_highway_bounds_contain_exact_from_lane_starts(highway):
    c = highway.config
    q = highway.query(1, "max")
    for prior in (0.2, 0.8):
        z = highway.joint_state((-1.5, -25.0, np.pi / 2), prior)
        exact = int(reach.exact_ttl_steps(highway.system, q, z, c.steps, c.tol)[0])
        b = reach.ttl_bounds(highway.system, q, z, c.steps, c.tol, max_nodes=20)
        assert not b.exact or b.exact_levels > 0
        assert b.lower_steps <= exact <= b.upper_steps and b.upper_steps - exact <= 2, (prior, exact, b)


def test_unavailable_bound_path_is_safe_and_errors_are_clear(monkeypatch):
    import dataclasses

    import reach.bounds as rb

    system = dataclasses.replace(random_softmax_system(0, beta=1.5), box_model=None)
    q = _query(system, 0, "max")
    z = np.array([-0.3307046019714597, -1.1050548132202302, -0.0914705984976788])
    exact = int(reach.exact_ttl_steps(system, q, z, 12)[0])
    assert exact > 2
    b = reach.ttl_bounds(system, q, z, 12, max_nodes=1)  # no box model: the exact search goes on
    assert b.exact and b.upper_steps == exact
    monkeypatch.setattr(rb, "UNBOUNDED_MAX_NODES", 1)
    b = reach.ttl_bounds(system, q, z, 12, max_nodes=1)  # ... up to its floor; then the unproven side is inf
    assert not b.exact and b.upper_s == math.inf and b.lower_steps <= exact
    monkeypatch.undo()
    with pytest.raises(ValueError, match="time_budget_s must be a positive"):
        reach.ttl_bounds(system, q, z, 12, time_budget_s=0)
    with pytest.raises(ValueError, match="one joint state"):
        reach.ttl_bounds(system, q, np.zeros((2, 3)), 12)
    with pytest.raises(ValueError, match="max_boxes must be an integer >= 1"):
        reach.ttl_bounds(system, q, z, 12, max_boxes=0)
    with pytest.raises(AbstractionUnavailable):
        from reach.abstraction import abstract_ttl_steps

        abstract_ttl_steps(system, q, z[None], 0, 12, 0.0, 10)


def test_time_budget_switches_to_the_bound(highway):
    c = highway.config
    q = highway.query(1, "max")
    z = highway.joint_state(c.start, 0.8)
    b = reach.ttl_bounds(highway.system, q, z, c.steps, c.tol, time_budget_s=1e-6)
    assert not b.exact and b.exact_levels == 1 and b.lower_steps <= 23 <= b.upper_steps


def test_oracle_answers_upper_bounds_and_counts_them(highway):
    from reach.scenarios.intersection import ttl_oracle

    o = ttl_oracle(highway, max_nodes=20)
    x0 = highway.config.start
    got = o.ttl_s(x0, 0.8)
    z = highway.joint_state(x0, 0.8)
    for k, name in enumerate(highway.goal_names):
        b = reach.ttl_bounds(highway.system, highway.query(k), z, highway.config.steps, max_nodes=20)
        assert got[name] == b.upper_s
    n = o.bounded_answers
    assert n >= 1 and o.exact_overflows == 1
    assert o.branch_time_s(x0, 0.8) == max(got.values())
    assert o.bounded_answers == 2 * n  # every answer served counts, cached or not
