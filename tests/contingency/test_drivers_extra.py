"""Drivers the analysis did not assume: seeded, deterministic, on their lanes; idm = highway-env's IDM."""

import math

import numpy as np
import pytest

from contingency.drivers.model import DriverContext
from contingency.drivers.registry import available_drivers, make_driver
from contingency.drivers.off_model import DRIFT_AMPLITUDE_RANGE, LATE_DECISION_Y_RANGE, BetaMismatchDriver
from contingency.road.geometry import IntersectionGeometry
from contingency.sim.world import highway_env_class_state

NEW = ("idm", "late-decider", "lane-drift", "beta-mismatch", "beta-mismatch-3")
MOTION = ("idm", "late-decider", "lane-drift")
START = np.array([-2.0, -25.0, np.pi / 2])
GOALS = {"straight": (-2.0, 14.0, np.pi / 2), "left": (18.0, 2.0, 0.0)}  # the highway preset's goal poses
B0 = np.array([0.5, 0.5])


class KinModel:
    """What the motion drivers read from the model: speed, dt, goal names, turn rates."""

    dt = 0.1
    speed = 6.0
    turn_rates = np.array([-6 / 13, 0.0, 6 / 13])
    goal_names = ("straight", "left")


def _roll(name, goal, seed, steps=120, robot=None):
    d = make_driver(name, DriverContext(KinModel(), goal, seed))
    xs = [START.copy()]
    for k in range(steps):
        xs.append(d.next_state(xs[-1], B0, k, robot))
    return np.array(xs), d


def _dist_to_goal(xs, goal):
    gx, gy, gh = GOALS[goal]
    dpos = np.hypot(xs[:, 0] - gx, xs[:, 1] - gy)
    dh = np.abs((xs[:, 2] - gh + np.pi) % (2 * np.pi) - np.pi)
    return dpos, dh


def test_registered():
    assert set(NEW) <= set(available_drivers())
    for name in MOTION:
        assert make_driver(name, DriverContext(KinModel(), "left", 0)).moves_freely
    with pytest.raises(ValueError, match="moves freely"):
        make_driver("late-decider", DriverContext(KinModel(), "left", 0)).act(START, B0, 0)


@pytest.mark.parametrize("name", MOTION)
@pytest.mark.parametrize("goal", ["straight", "left"])
def test_motion_drivers_seeded_deterministic_and_reach_their_goal(name, goal):
    before = highway_env_class_state()
    a, d = _roll(name, goal, seed=3)
    b, _ = _roll(name, goal, seed=3)
    assert np.array_equal(a, b)
    d.reset()  # reset restarts the same episode
    c = [START.copy()]
    for k in range(len(a) - 1):
        c.append(d.next_state(c[-1], B0, k, None))
    assert np.array_equal(a, np.array(c))
    assert highway_env_class_state() == before  # the idm writes instance attributes only
    dpos, dh = _dist_to_goal(a, goal)
    assert np.any((dpos <= 2.0) & (dh <= np.pi / 6)), (name, goal, dpos.min())  # in the goal's region
    # always inside the road, on its own side (|lateral offset| from its route's centre line <= 1.2 m)
    route = IntersectionGeometry().human_routes()[goal]
    _s, e = route.frenet(a[:, 0], a[:, 1])
    assert np.max(np.abs(e)) <= 1.2 or name == "late-decider"
    steps = np.linalg.norm(np.diff(a[:, :2], axis=0), axis=1)
    assert np.all(steps <= 1.3 * 6.0 * 0.1 + 1e-9)  # never faster than +30 % of the model's speed


@pytest.mark.parametrize("name", MOTION)
def test_seed_matters(name):
    a, _ = _roll(name, "left", seed=1)
    b, _ = _roll(name, "left", seed=2)
    assert not np.array_equal(a, b)


def test_late_decider_is_straight_until_its_decision_point():
    for seed in range(5):
        xs, d = _roll("late-decider", "left", seed)
        assert LATE_DECISION_Y_RANGE[0] <= d.decision_y <= LATE_DECISION_Y_RANGE[1]
        before = xs[:d.decided_at + 1]
        np.testing.assert_allclose(before[:, 0], -2.0, atol=1e-9)
        np.testing.assert_allclose(before[:, 2], np.pi / 2, atol=1e-9)
        assert before[-1, 1] >= d.decision_y - 1e-9 and xs[d.decided_at - 1, 1] < d.decision_y if d.decided_at else True
        assert xs[-1, 2] < 0.2 or xs[-1, 2] > 2 * np.pi - 0.2  # heading east at the end


def test_lane_drift_stays_in_its_lane_and_varies_speed_within_30_percent():
    for seed in range(4):
        xs, d = _roll("lane-drift", "straight", seed, steps=60)
        assert DRIFT_AMPLITUDE_RANGE[0] <= abs(d.amplitude) <= DRIFT_AMPLITUDE_RANGE[1]
        assert np.max(np.abs(xs[:, 0] + 2.0)) <= 1.0  # lane centre x = -2, lane 4 m wide, car 2 m
        assert np.max(np.abs(xs[:, 0] + 2.0)) >= 0.1  # it does drift
        v = np.linalg.norm(np.diff(xs[:, :2], axis=0), axis=1) / 0.1
        assert v.min() >= 0.7 * 6.0 - 1e-6 and v.max() <= 1.3 * 6.0 + 1e-6
        assert v.max() - v.min() > 0.5


def test_idm_stops_for_a_robot_standing_in_its_lane():
    robot = np.array([-2.0, -8.0, 0.0, 0.0])  # across the human's lane, 17 m ahead
    before = highway_env_class_state()
    xs, d = _roll("idm", "straight", seed=0, steps=100, robot=robot)
    assert highway_env_class_state() == before
    front = robot[1] - 2.5 - 1.0  # the robot's body (2 m wide, across the lane) minus the human's half length
    assert xs[:, 1].max() < front, xs[:, 1].max()
    v = np.linalg.norm(np.diff(xs[-10:, :2], axis=0), axis=1) / 0.1
    assert v.max() < 0.2  # it stopped
    # and it drives on once the lane is clear
    xs2 = [xs[-1]]
    for k in range(100, 160):
        xs2.append(d.next_state(xs2[-1], B0, k, np.array([30.0, 30.0, 0.0, 0.0])))
    assert xs2[-1][1] > xs[-1][1] + 5.0


def test_idm_parameters_drawn_per_seed_from_the_documented_ranges():
    from contingency.drivers.off_model import IDM_PARAMETER_RANGES

    ps = [make_driver("idm", DriverContext(KinModel(), "left", s)).params for s in range(6)]
    for p in ps:
        for k, (lo, hi) in IDM_PARAMETER_RANGES.items():
            assert lo <= p[k] <= hi
    assert len({p["TIME_WANTED"] for p in ps}) == 6
    _xs, d = _roll("idm", "left", 4, steps=2)
    from highway_env.vehicle.behavior import IDMVehicle

    assert d.vehicle.TIME_WANTED == d.params["TIME_WANTED"] != IDMVehicle.TIME_WANTED


P_S = np.array([0.2, 0.7, 0.1])
P_L = np.array([0.6, 0.3, 0.1])


class BoltzModel(KinModel):
    def likelihood(self, x):
        x = np.atleast_2d(x)
        return np.broadcast_to(np.stack([P_S, P_L], axis=1), (x.shape[0], 3, 2)).copy()


@pytest.mark.parametrize("name,beta", [("beta-mismatch", 0.3), ("beta-mismatch-3", 3.0)])
def test_beta_mismatch_samples_the_tempered_likelihood_and_is_seeded(name, beta):
    d = make_driver(name, DriverContext(BoltzModel(), "straight", seed=5))
    assert isinstance(d, BetaMismatchDriver) and d.human_beta == beta
    want = P_S**beta / np.sum(P_S**beta)  # exp(beta_h Q) with P = exp(1 * Q) / Z
    np.testing.assert_allclose(d.probabilities_h(START), want, rtol=1e-12)
    seq = [d.act(START, B0, k) for k in range(4000)]
    np.testing.assert_allclose(np.bincount(seq, minlength=3) / 4000, want, atol=0.03)
    d.reset()
    assert [d.act(START, B0, k) for k in range(50)] == seq[:50]
    other = make_driver(name, DriverContext(BoltzModel(), "straight", seed=6))
    assert [other.act(START, B0, k) for k in range(50)] != seq[:50]


# ---- closed loop with reach's real highway model --------------------------------------------------------
@pytest.fixture(scope="module")
def real():
    from contingency.episode import get_oracle
    from contingency.human.model import load_human_model

    model = load_human_model()
    return model, get_oracle(model)


@pytest.mark.slow
@pytest.mark.parametrize("driver", ["idm", "lane-drift"])
@pytest.mark.parametrize("goal", ["straight", "left"])
def test_belief_from_observed_motion_moves_towards_the_true_goal(real, driver, goal):
    from contingency.episode import EpisodeConfig, run_episode

    model, oracle = real
    before = highway_env_class_state()
    rec = run_episode(EpisodeConfig(planner="safeguard-all", driver=driver, goal=goal, prior=0.5, seed=1,
                                    robot_speed=0.0, duration_s=8.0), model=model, oracle=oracle)
    assert highway_env_class_state() == before
    b_true = np.array(rec.belief) if goal == "straight" else 1.0 - np.array(rec.belief)
    assert b_true[-1] > 0.9 and rec.confidence_reached_s is not None
    assert rec.observed_exact_share < 0.5  # it is not the model: the generalised update did the work
    assert rec.observation_residual_max_m > 0
    if driver == "idm":
        assert rec.human_goal_reached_s is not None  # the IDM car reaches its goal's exit
    assert rec.human_actions == [-1] * rec.steps


@pytest.mark.slow
@pytest.mark.parametrize("goal", ["straight", "left"])
def test_adversary_is_always_inside_ut_and_guarantee_fields(real, goal):
    from contingency.episode import EpisodeConfig, run_episode

    model, oracle = real
    rec = run_episode(EpisodeConfig(planner="max-ttl", driver="adversarial", goal=goal, prior=0.2, seed=0,
                                    duration_s=4.0), model=model, oracle=oracle)
    assert rec.inside_ut_share == 1.0
    assert rec.observed_exact_share == 1.0 and rec.observation_residual_max_m == 0.0
    assert rec.branch_time_used_s == pytest.approx(oracle.branch_time_s(np.array(model.config.start), 0.2))
    assert rec.guarantee_held is (rec.confidence_reached_s is not None
                                  and rec.confidence_reached_s <= rec.branch_time_used_s + 1e-9)
    assert len(rec.observed_action_likelihoods) == rec.steps
    assert min(rec.observed_action_likelihoods) >= 0.27 - 1e-12
    d = rec.to_dict(traces=False)
    assert {"inside_ut_share", "guarantee_held", "branch_time_used_s", "observed_action_likelihoods"} <= set(d)
    assert math.isfinite(d["branch_time_used_s"])


@pytest.mark.slow
def test_non_ttl_planner_has_no_guarantee_and_noisy_human_leaves_ut(real):
    from contingency.episode import EpisodeConfig, run_episode

    model, oracle = real
    rec = run_episode(EpisodeConfig(planner="safeguard-all", driver="beta-mismatch", goal="left", prior=0.5,
                                    seed=2, duration_s=4.0), model=model, oracle=oracle)
    assert rec.branch_time_used_s is None and rec.guarantee_held is None
    assert rec.inside_ut_share < 1.0


@pytest.mark.slow
def test_gym_env_drives_a_motion_driver_and_learns_from_its_motion():
    import gymnasium as gym

    import contingency.sim.world  # noqa: F401 - registers the env

    env = gym.make("contingency/Intersection-v0", driver="lane-drift", goal="left", prior=0.5)
    obs, _ = env.reset(seed=3)
    for _ in range(50):
        obs, _r, term, trunc, info = env.step(np.array([-1.0, 0.5], dtype=np.float32))
        if term or trunc:
            break
    assert info["human_action"] == -1
    assert obs[10] < 0.1  # b("straight") fell: the left turn was learnt from the observed motion


def test_sweep_threshold_reaches_the_oracle(monkeypatch):
    """``episode.threshold`` of a sweep config is the oracle's delta (and the driver's U^t)."""
    import contingency.episode as ep
    from contingency.planners.registry import available_planners, register_planner
    from contingency.sweep import SweepSpec, apply_overrides, expand

    from standins import StandInModel
    from test_episode import Creep

    seen = {}

    class Probe(Creep):
        def name(self):
            return "test-oracle-probe"

    def probe(oracle):
        seen["oracle"] = oracle
        return Probe()

    if "test-oracle-probe" not in available_planners():
        register_planner("test-oracle-probe", probe)
    import contingency.episode.run as ep_run

    monkeypatch.setattr(ep_run, "get_oracle", lambda model, **kw: dict(kw))  # where run_episode looks it up
    raw = {"planners": ["test-oracle-probe"], "drivers": ["noisily-rational"], "goals": ["left"],
           "priors": {"uniform": 0.5}, "episode": {"duration_s": 0.5}}
    spec = SweepSpec.from_dict(apply_overrides(raw, ["episode.threshold=0.11"]))
    (e,) = expand(spec)
    assert e.params["threshold"] == 0.11
    ep.run_episode(ep.EpisodeConfig(**e.params), model=StandInModel())
    assert seen["oracle"] == {"threshold": 0.11, "confidence": 0.9}


def test_world_plays_back_a_pose_exactly():
    from contingency.sim.world import IntersectionWorld, WorldConfig

    from standins import StandInModel

    model = StandInModel()
    world = IntersectionWorld(WorldConfig(n_substeps=4), lambda x, u: model.step(x[None], u)[0], 6.0)
    world.reset(0)
    x0 = world.human_state
    target = x0 + np.array([0.13, 0.55, -0.02])
    world.human.command_state(target)
    world.road.act()
    world.road.step(world.config.sim_dt)
    np.testing.assert_allclose(world.human.position, x0[:2] + 0.25 * (target[:2] - x0[:2]), atol=1e-12)
    assert world.human.heading == x0[2]  # held until the end of the model step, as for model actions
    with pytest.raises(RuntimeError, match="previous model step"):
        world.human.command_state(target)
    for _ in range(3):
        world.road.act()
        world.road.step(world.config.sim_dt)
    assert np.array_equal(world.human_state, target)
    step = world.advance(0.0, 0.0, target + np.array([0.0, 0.6, 0.0]))  # advance() takes a pose too
    assert np.array_equal(step.human_state, target + np.array([0.0, 0.6, 0.0]))
    with pytest.raises(ValueError, match="finite"):
        world.advance(0.0, 0.0, np.array([np.nan, 0.0, 0.0]))
