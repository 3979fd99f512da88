"""Human predictions for the planner: route following and the Boltzmann Dubins model of reach."""

import math

import numpy as np
import pytest

from contingency.road.geometry import IntersectionGeometry, wrap_angle
from contingency.human.prediction import BoltzmannDubinsPredictor, RouteFollowingPredictor, resample_poses

ROUTES = IntersectionGeometry().human_routes()
START = np.array([-2.0, -25.0, math.pi / 2])


def test_route_predictor_follows_each_lane_at_constant_speed():
    pred = RouteFollowingPredictor(6.0).predict(START, 40, 0.2)
    assert set(pred) == {"straight", "left"}
    for h, p in pred.items():
        assert p.shape == (41, 3) and np.array_equal(p[0], START)
        step = np.hypot(*np.diff(p[:, :2], axis=0).T)
        assert np.allclose(step, 1.2, atol=2e-3)  # 6 m/s x 0.2 s (chords of the arc)
        s, e = ROUTES[h].frenet(p[:, 0], p[:, 1])
        assert np.max(np.abs(e)) < 0.15 and np.all(np.diff(s) > 1.1)
    assert np.allclose(pred["straight"][:, 0], -2.0) and pred["straight"][-1, 1] == pytest.approx(23.0)
    assert abs(pred["left"][-1, 2]) < 0.05 and pred["left"][-1, 1] == pytest.approx(2.0, abs=0.15)


def test_route_predictor_off_route_turns_back_within_its_turn_rate():
    late = np.array([-2.0, -2.0, math.pi / 2])  # already past the left turn's start, still straight
    p = RouteFollowingPredictor(6.0).predict(late, 30, 0.2)["left"]
    dpsi = np.abs(wrap_angle(np.diff(p[:, 2])))
    assert np.all(dpsi <= 1.5 * 6.0 / 13.0 * 0.2 + 1e-9)  # never faster than its turn-rate cap
    assert np.all(np.hypot(*np.diff(p[:, :2], axis=0).T) <= 1.2 + 1e-9)  # no jumps
    assert abs(ROUTES["left"].frenet(p[-1, 0], p[-1, 1])[1]) < 0.5  # back on the exit lane


def test_predictor_rejects_bad_requests():
    with pytest.raises(ValueError, match="speed"):
        RouteFollowingPredictor(-1.0)
    with pytest.raises(ValueError, match="hypotheses"):
        RouteFollowingPredictor(6.0, hypotheses=("right",))
    p = RouteFollowingPredictor(6.0)
    with pytest.raises(ValueError, match="human_state"):
        p.predict(np.array([np.nan, 0.0, 0.0]), 5, 0.2)
    with pytest.raises(ValueError, match="steps"):
        p.predict(START, 0, 0.2)
    with pytest.raises(ValueError, match="dt"):
        p.predict(START, 5, -0.2)


def test_resample_poses_interpolates_in_time_and_unwraps_heading():
    src = np.array([[0.0, 0.0, 3.0], [1.0, 0.0, -3.0], [2.0, 0.0, -2.8]])  # heading crosses +-pi
    out = resample_poses(src, 0.1, 0.05, 5)
    assert np.allclose(out[:, 0], [0.0, 0.5, 1.0, 1.5, 2.0, 2.0])
    assert out[1, 2] == pytest.approx(wrap_angle(3.0 + (2 * math.pi - 6.0) / 2))


class ToyModel:
    """Dubins car at 5 m/s, dt 0.1 s, turn rates (-1, 0, 1); goal 0 prefers 0, goal 1 prefers +1."""

    dt, speed, goal_names = 0.1, 5.0, ("straight", "left")
    turn_rates = np.array([-1.0, 0.0, 1.0])

    def step(self, x, u):
        w = self.turn_rates[np.asarray(u)]
        return np.column_stack([x[:, 0] + self.speed * self.dt * np.cos(x[:, 2]),
                                x[:, 1] + self.speed * self.dt * np.sin(x[:, 2]), x[:, 2] + w * self.dt])

    def likelihood(self, x):
        p = np.zeros((len(x), 3, 2))
        p[:, :, 0] = (0.2, 0.6, 0.2)
        p[:, :, 1] = (0.1, 0.3, 0.6)
        return p


def test_boltzmann_predictor_rolls_out_the_most_likely_action_per_goal():
    model = ToyModel()
    pred = BoltzmannDubinsPredictor(model).predict(np.array([0.0, 0.0, 0.0]), 4, 0.2)
    x = np.array([[0.0, 0.0, 0.0]])
    exact = [x[0]]
    for _ in range(8):
        x = model.step(x, np.array([2]))
        exact.append(x[0])
    assert np.allclose(pred["left"], np.array(exact)[::2], atol=1e-12)
    assert np.allclose(pred["straight"][:, 0], np.arange(5) * 1.0) and np.allclose(pred["straight"][:, 1:], 0)
    with pytest.raises(ValueError, match="model must provide"):
        BoltzmannDubinsPredictor(object())


@pytest.mark.slow
def test_boltzmann_predictor_with_reach_highway_model_plans():
    from contingency.planners import PlannerInput, make_planner
    from reach.scenarios import intersection

    model = intersection.build_model("highway")
    pred = BoltzmannDubinsPredictor(model).predict(START, 30, 0.2)
    assert np.allclose(pred["straight"][:, 0], -2.0) and np.allclose(np.diff(pred["straight"][:, 1]), 1.2)
    assert pred["left"][-1, 0] > 10.0 and abs(pred["left"][-1, 2]) < 0.6  # turned towards the east exit
    pl = make_planner("heuristic", model=model, prediction="boltzmann")
    out = pl.plan(PlannerInput(0.0, np.array([2.0, 30.0, -math.pi / 2, 6.0]), START[None], np.array([0.5, 0.5])))
    assert out.diagnostics.success
    assert np.allclose(out.plan.predictions["left"], pred["left"])


def _numpy_route_prediction(pred, x0, steps, dt):
    """The route follower as first written (numpy window search): the reference for the plain-float loop."""
    out, h = {}, dt / pred.substeps
    ahead = int(round(pred.lookahead / pred._res))
    window = int(np.ceil(pred.speed * h / pred._res)) + 3
    for name, route in pred.routes.items():
        pts = pred._pts[name]
        n = len(pts)
        s0, _ = route.frenet(x0[0], x0[1])
        i = int(np.clip(round(float(s0) / pred._res), 0, n - 1))
        traj = np.empty((steps + 1, 3))
        traj[0] = x0
        x, y, psi = float(x0[0]), float(x0[1]), float(x0[2])
        for k in range(steps):
            for _ in range(pred.substeps):
                lo, hi = max(i - 3, 0), min(i + window, n)
                seg = pts[lo:hi]
                i = lo + int(np.argmin((seg[:, 0] - x) ** 2 + (seg[:, 1] - y) ** 2))
                tx, ty = pts[min(i + ahead, n - 1)]
                alpha = math.atan2(ty - y, tx - x) - psi
                omega = min(max(2.0 * pred.speed * math.sin(alpha) / pred.lookahead, -pred.max_turn_rate),
                            pred.max_turn_rate)
                mid = psi + 0.5 * omega * h
                x, y, psi = x + pred.speed * math.cos(mid) * h, y + pred.speed * math.sin(mid) * h, psi + omega * h
            traj[k + 1] = (x, y, math.atan2(math.sin(psi), math.cos(psi)))
        out[name] = traj
    return out


@pytest.mark.parametrize("substeps", [1, 2])
def test_route_predictor_is_bit_identical_to_the_numpy_reference(substeps):
    routes = IntersectionGeometry().human_routes_3way()
    pred = RouteFollowingPredictor(6.0, hypotheses=tuple(routes), routes=routes, substeps=substeps)
    rng = np.random.default_rng(7)
    for _ in range(40):
        x0 = np.array([rng.uniform(-5, 5), rng.uniform(-40, 15), rng.uniform(-math.pi, math.pi)])
        got, ref = pred.predict(x0, 30, 0.2), _numpy_route_prediction(pred, x0, 30, 0.2)
        for h in routes:
            assert np.array_equal(got[h], ref[h])
