"""LikelyControls against hand-computed answers: the strict threshold (``inclusive=False``) and the
node snapping of ``snap_axes`` (bounded and periodic axes), each checked independently of the solver."""
import numpy as np
import pytest

import reach

P_TIE = np.array([0.5, 0.25, 0.25])  # two controls sit exactly at the threshold 0.25


def _system(lik, available=None):
    learner = reach.BayesLearner(lik, 2, "logodds")
    return reach.JointSystem(lambda x, u: x, learner, 3, 1, likelihood=lik, available=available, name="tie")


def _tie_lik(x):
    x = np.atleast_2d(x)
    p = np.empty((x.shape[0], 3, 2))
    p[:, :, 0] = P_TIE
    p[:, :, 1] = P_TIE[::-1]
    return p


@pytest.mark.parametrize("delta, inclusive, want", [
    (0.25, True, [True, True, True]),    # >= 0.25: all three
    (0.25, False, [True, False, False]),  # > 0.25: the ties drop out
    (0.5, True, [True, False, False]),
    (0.5, False, [False, False, False]),  # nothing strictly above the largest probability
    (0.0, False, [True, True, True]),
])
def test_threshold_inclusive_and_strict(delta, inclusive, want):
    system = _system(_tie_lik)
    x = np.zeros((2, 1))
    m = reach.LikelyControls(0, delta, inclusive=inclusive).mask(x, system)
    assert m.tolist() == [want, want]
    # hypothesis 1 sees the reversed table: the same rule, mirrored
    m1 = reach.LikelyControls(1, delta, inclusive=inclusive).mask(x, system)
    assert m1.tolist() == [want[::-1]] * 2


def test_strict_threshold_respects_the_available_mask():
    system = _system(_tie_lik, available=lambda x: np.tile([False, True, True], (x.shape[0], 1)))
    assert reach.LikelyControls(0, 0.25, inclusive=False).mask(np.zeros((1, 1)), system).tolist() == [[False] * 3]
    assert reach.LikelyControls(0, 0.25, inclusive=True).mask(np.zeros((1, 1)), system).tolist() == [[False, True, True]]


def _ramp_lik(x):
    """P(u=0 | x) rises linearly with x[:, 0] over [0, 4]; a step in heading x[:, 1] at pi."""
    x = np.atleast_2d(x)
    a = np.clip(x[:, 0] / 4.0, 0.0, 1.0) * 0.8 + 0.1 * (x[:, 1] < np.pi)
    p = np.empty((x.shape[0], 3, 2))
    p[:, 0, 0], p[:, 1, 0], p[:, 2, 0] = a, (1 - a) / 2, (1 - a) / 2
    p[:, :, 1] = p[:, ::-1, 0]
    return p


def test_snap_axes_evaluates_at_the_nearest_node():
    learner = reach.BayesLearner(_ramp_lik, 2, "logodds")
    system = reach.JointSystem(lambda x, u: x, learner, 3, 2, likelihood=_ramp_lik, name="ramp")
    axes = (reach.Axis(0.0, 4.0, 5, name="x"), reach.Axis(0.0, 2 * np.pi, 8, periodic=True, name="phi"))
    x = np.array([[1.4, 0.1], [1.6, 0.1], [3.9, 0.1], [5.0, 0.1], [-0.7, 0.1],  # bounded: round, clamp
                  [2.0, 2 * np.pi - 0.1], [2.0, 2.5], [2.0, 3.3]])  # periodic: wraps to node 0; 2.5 -> 3 pi/4
    # the nodes, by hand: x to the nearest of 0..4 (clamped), phi to the nearest multiple of pi/4 (mod 2 pi)
    nodes = np.array([[1.0, 0.0], [2.0, 0.0], [4.0, 0.0], [4.0, 0.0], [0.0, 0.0],
                      [2.0, 0.0], [2.0, 3 * np.pi / 4], [2.0, np.pi]])
    for delta in (0.3, 0.45, 0.6):
        snapped = reach.LikelyControls(0, delta, snap_axes=axes).mask(x, system)
        at_nodes = reach.LikelyControls(0, delta).mask(nodes, system)
        assert np.array_equal(snapped, at_nodes), delta
    # and it differs from the unsnapped set inside a cell: at x = 1.3, P(u=0) = 0.36 but 0.30 at node 1
    d = 0.35
    at = np.array([[1.3, 0.1], [1.7, 0.1]])  # node 2: P(u=0) = 0.5
    assert reach.LikelyControls(0, d).mask(at, system)[:, 0].tolist() == [True, True]
    assert reach.LikelyControls(0, d, snap_axes=axes).mask(at, system)[:, 0].tolist() == [False, True]
    with pytest.raises(ValueError, match="snap_axes has 2 axes but x has 1 columns"):
        reach.LikelyControls(0, 0.3, snap_axes=axes).mask(np.zeros((1, 1)), system)


def test_clip_belief_is_inside_the_open_simplex_and_renormalised():
    from reach.learners import clip_belief

    b = clip_belief(np.array([[1.0, 0.0], [0.3, 0.7], [0.0, 1.0]]), 1e-9)
    assert np.all(b > 0) and np.all(b < 1) and np.allclose(b.sum(axis=1), 1.0)
    np.testing.assert_array_equal(b[1], [0.3, 0.7])  # an interior belief is unchanged
    np.testing.assert_allclose(b[0], np.array([1 - 1e-9, 1e-9]) / 1.0)
    only_low = clip_belief(np.array([1.0, 0.0, 0.0]), 1e-12, 1.0)  # clip from below only, as the adversary does
    np.testing.assert_allclose(only_low, np.array([1.0, 1e-12, 1e-12]) / (1 + 2e-12))
    with pytest.raises(ValueError, match="0 < lo < hi <= 1"):
        clip_belief(np.array([0.5, 0.5]), 0.6)
