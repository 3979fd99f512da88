"""BeliefTracker: today's update bit for bit on model actions; the observed-motion likelihood otherwise."""

import numpy as np
import pytest

from contingency.human.belief import BeliefTracker, ObservationNoise
from contingency.sim.vehicle import observed_action

from standins import DT, SPEED, TURN, StandInModel  # noqa: F401


def _trajectory(model, x0, actions):
    xs = [np.asarray(x0, float)]
    for u in actions:
        xs.append(model.step(xs[-1][None], np.array([u]))[0])
    return np.array(xs)


def test_scripted_human_update_is_todays_update_bit_for_bit():
    model = StandInModel()
    rng = np.random.default_rng(0)
    acts = rng.integers(0, 3, 40)
    xs = _trajectory(model, model.human_start, acts)
    tr = BeliefTracker(model, [0.3, 0.7], true_goal=1, threshold=0.27)
    e = model.learner.from_belief(np.array([0.3, 0.7]))
    for k in range(len(acts)):
        obs = tr.observe(xs[k], xs[k + 1])
        u = observed_action(model, xs[k], xs[k + 1])  # the update the episode loop always did
        e = model.learner.update(e, xs[k][None], np.array([u]))
        assert obs.exact and obs.action == u == acts[k]
        assert np.array_equal(tr.e, e)
        assert obs.residual_position_m == 0.0
    s = tr.summary()
    assert s["observed_exact_share"] == 1.0 and s["observation_residual_max_m"] == 0.0
    p = model.likelihood(xs[:-1])[np.arange(len(acts)), acts, 1]
    assert s["observed_action_likelihoods"] == [float(v) for v in p]
    assert s["inside_ut_share"] == pytest.approx(np.mean(p >= 0.27))


def test_off_model_observation_is_the_mixture_likelihood():
    """A move between two successors: the Bayes step with sum_u w_u P(u | x, g), w from the Gaussian."""
    model = StandInModel()
    x0 = np.array([-2.0, -5.0, np.pi / 2])
    v = 0.5 * SPEED  # half the model's speed: the successors' heading changes shrink with it
    dphi = 0.7 * (TURN / SPEED) * v * DT  # 70 % of the way from "straight" to "turn +"
    x1 = np.array([x0[0] + v * DT * np.cos(x0[2]), x0[1] + v * DT * np.sin(x0[2]), x0[2] + dphi])
    noise = ObservationNoise(heading_std_rad=0.02)
    tr = BeliefTracker(model, 0.5, true_goal=0, noise=noise)
    obs = tr.observe(x0, x1)
    succ = (TURN / SPEED) * v * DT * np.array([-1.0, 0.0, 1.0])
    w = np.exp(-0.5 * ((dphi - succ) / 0.02) ** 2)
    w /= w.sum()
    np.testing.assert_allclose(obs.weights, w, rtol=1e-12)
    p = model.likelihood(x0[None])[0]
    pu = w @ p
    want = np.log(pu[0]) - np.log(pu[1])  # log-odds learner, prior 0.5
    np.testing.assert_allclose(tr.e[0, 0], want, rtol=1e-12)
    assert not obs.exact and obs.action == 2
    assert obs.observed_speed == pytest.approx(v)
    # the nearest model successor (at the model's speed) is ~0.3 m ahead
    assert obs.residual_position_m == pytest.approx(SPEED * DT - v * DT, abs=1e-9)


def test_a_stopped_car_reveals_nothing():
    model = StandInModel()
    x0 = np.array([-2.0, -5.0, np.pi / 2])
    tr = BeliefTracker(model, 0.3, true_goal=1)
    tr.observe(x0, x0)
    np.testing.assert_allclose(tr.belief, [0.3, 0.7], rtol=1e-12)


def test_bad_input():
    model = StandInModel()
    with pytest.raises(ValueError, match="heading_std_rad"):
        ObservationNoise(heading_std_rad=0.0)
    with pytest.raises(ValueError, match="true_goal"):
        BeliefTracker(model, 0.5, true_goal=2)
    with pytest.raises(ValueError, match="threshold"):
        BeliefTracker(model, 0.5, threshold=1.5)
    with pytest.raises(ValueError, match="finite"):
        BeliefTracker(model, 0.5).observe([0, 0, np.nan], [0, 0, 0])
