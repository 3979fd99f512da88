"""The highway-env world: geometry = intersection-v0, scripted human, ego kinematics, no class mutation."""

import numpy as np
import pytest

from contingency.sim.world import IntersectionWorld, WorldConfig, make_intersection_network
from standins import StandInModel

TURN = 2.0  # rad/s
DT = 0.1
SPEED = 6.0


def dubins_step(x: np.ndarray, u: int) -> np.ndarray:
    """A stand-in with reach's convention: move along the held heading, then turn."""
    w = (-TURN, 0.0, TURN)[u]
    return np.array([x[0] + SPEED * DT * np.cos(x[2]), x[1] + SPEED * DT * np.sin(x[2]), x[2] + w * DT])


def _class_attributes() -> dict:
    from contingency.sim.world import highway_env_class_state

    return highway_env_class_state()


def test_network_equals_intersection_v0():
    from highway_env.envs.intersection_env import IntersectionEnv
    from highway_env.vehicle.behavior import IDMVehicle

    saved = {k: getattr(IDMVehicle, k) for k in ("DISTANCE_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN")}
    before = _class_attributes()
    try:
        env = IntersectionEnv(config={"initial_vehicle_count": 0, "spawn_probability": 0.0})
        ref = env.unwrapped.road.network
        changed = {k for k in before if _class_attributes()[k] != before[k]}
        # the snapshot sees what intersection-v0's reset does to IDMVehicle (so the isolation test can fail)
        assert {k for _, k in changed} == set(saved)
    finally:  # intersection-v0's reset rewrites IDMVehicle's class attributes; undo it
        for k, v in saved.items():
            setattr(IDMVehicle, k, v)
    assert _class_attributes() == before
    ours = make_intersection_network()
    ref_ids = {(a, b, i) for a in ref.graph for b in ref.graph[a] for i in range(len(ref.graph[a][b]))}
    our_ids = {(a, b, i) for a in ours.graph for b in ours.graph[a] for i in range(len(ours.graph[a][b]))}
    assert ref_ids == our_ids and len(our_ids) == 20
    for idx in our_ids:
        la, lb = ours.get_lane(idx), ref.get_lane(idx)
        assert la.length == pytest.approx(lb.length)
        assert la.priority == lb.priority and list(la.line_types) == list(lb.line_types)
        for s in np.linspace(0, la.length, 7):
            np.testing.assert_allclose(la.position(s, 0.5), lb.position(s, 0.5), atol=1e-9)
            assert la.heading_at(s) == pytest.approx(lb.heading_at(s))


def test_world_does_not_change_highway_env_class_attributes():
    before = _class_attributes()
    world = IntersectionWorld(WorldConfig(background_cars=3), dubins_step, SPEED)
    for seed in (0, 1):
        world.reset(seed)
        for k in range(20):
            world.advance(0.5, 0.05, k % 3)
    assert _class_attributes() == before


def test_human_moves_exactly_by_step_function_and_substeps_are_straight():
    cfg = WorldConfig(n_substeps=4)
    world = IntersectionWorld(cfg, dubins_step, SPEED)
    world.reset(0)
    x = np.array(cfg.human_start)
    actions = [1, 0, 2, 2, 1, 0]
    for u in actions:
        start = world.human.state
        world.human.command(u)
        for k in range(1, cfg.n_substeps + 1):
            world.road.act()
            world.road.step(cfg.sim_dt)
            if k < cfg.n_substeps:  # along the held heading
                d = SPEED * k * cfg.sim_dt
                np.testing.assert_allclose(world.human.position, start[:2] + d * np.array([np.cos(start[2]), np.sin(start[2])]))
        x = dubins_step(x, u)
        assert np.array_equal(world.human_state, x)  # bit-exact
        assert np.array_equal(world.human.position, x[:2]) and world.human.heading == x[2]


def test_ego_follows_highway_env_bicycle_and_robot_model():
    from contingency.road.bicycle import rollout

    cfg = WorldConfig(n_substeps=2)
    world = IntersectionWorld(cfg, dubins_step, SPEED)
    world.reset(0)
    controls = np.array([[1.0, 0.0], [0.5, -0.2], [-1.0, -0.3], [0.0, 0.1]])
    states = [world.robot_state]
    for a, d in controls:
        step = world.advance(a, d, 1)
        states.append(step.robot_state)
        assert step.time_s == pytest.approx((len(states) - 1) * DT)
    want = rollout(states[0], controls, cfg.model_dt, substeps=cfg.n_substeps)
    np.testing.assert_allclose(np.array(states), want, atol=1e-12)
    assert world.time_s == pytest.approx(0.4)


def test_collision_flag_and_signed_distance():
    # human placed right in front of the ego, driving at it
    cfg = WorldConfig(robot_start=(2.0, 10.0, -np.pi / 2), human_start=(2.0, -1.0, np.pi / 2))
    world = IntersectionWorld(cfg, dubins_step, SPEED)
    world.reset(0)
    assert world.distance() == pytest.approx(6.0)
    crashed = False
    for _ in range(10):
        crashed = world.advance(0.0, 0.0, 1).crashed
        if crashed:
            break
    assert crashed and world.ego.crashed and world.human.crashed


def test_bad_config_rejected():
    with pytest.raises(ValueError, match="n_substeps"):
        WorldConfig(n_substeps=0)
    with pytest.raises(ValueError, match="robot_start"):
        WorldConfig(robot_start=(0.0, np.nan, 0.0))
    with pytest.raises(ValueError, match="steering_range"):
        WorldConfig(steering_range=(0.1, 0.2))
    world = IntersectionWorld(WorldConfig(), dubins_step, SPEED)
    with pytest.raises(RuntimeError, match="reset"):
        world.advance(0, 0, 1)
    world.reset(0)
    with pytest.raises(ValueError, match="finite"):
        world.advance(np.nan, 0, 1)


def test_gymnasium_env_passes_check_env_and_is_registered():
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    from contingency.gym_env import IntersectionEnv
    from contingency.sim.world import ENV_ID

    env = IntersectionEnv(goal="left", model=StandInModel(), duration_s=3.0)
    check_env(env, skip_render_check=True)
    # "module:id" makes gymnasium import contingency.sim.world (which registers the id) by itself
    env2 = gymnasium.make(f"contingency.sim.world:{ENV_ID}", model=StandInModel(), duration_s=2.0)
    obs, info = env2.reset(seed=5)
    assert env2.observation_space.contains(obs) and info["true_goal"] in ("straight", "left")
    total = 0
    for _ in range(20):
        obs, r, term, trunc, info = env2.step(np.array([0.0, 0.0], dtype=np.float32))
        total += 1
        if term or trunc:
            break
    assert trunc and total == 20  # 2 s at 0.1 s per step
    # the belief in the observation moved from the prior
    assert obs[10] != pytest.approx(0.5)
    with pytest.raises(ValueError, match="valid drivers"):
        IntersectionEnv(model=StandInModel(), driver="nobody")
    with pytest.raises(ValueError, match="prior"):
        IntersectionEnv(model=StandInModel(), prior=1.0)


def test_stop_action_keeps_the_human_in_place():
    def step_with_stop(x, u):
        return x.copy() if u == 3 else dubins_step(x, u)

    cfg = WorldConfig(n_substeps=3)
    world = IntersectionWorld(cfg, step_with_stop, SPEED)
    world.reset(0)
    x0 = world.human_state
    world.human.command(3)
    assert world.human.speed == 0.0
    for _ in range(3):
        world.road.act()
        world.road.step(cfg.sim_dt)
        np.testing.assert_array_equal(world.human.position, x0[:2])
    world.advance(0.0, 0.0, 1)
    assert world.human.speed == pytest.approx(SPEED)


@pytest.mark.slow
def test_gymnasium_env_with_reach_model_and_adversary():
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    from contingency.sim.world import ENV_ID

    env = gymnasium.make(ENV_ID, driver="adversarial", goal="left", duration_s=4.0)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    beliefs = []
    for _ in range(40):
        obs, r, term, trunc, info = env.step(np.zeros(2, dtype=np.float32))
        beliefs.append(obs[10])
        if term or trunc:
            break
    assert beliefs[-1] < 0.1  # b("straight") falls: the left turn is learnt online


def test_background_cars_are_idm_and_seeded():
    from highway_env.vehicle.behavior import IDMVehicle

    world = IntersectionWorld(WorldConfig(background_cars=4), dubins_step, SPEED)
    world.reset(3)
    cars = [v for v in world.road.vehicles if isinstance(v, IDMVehicle)]
    assert len(cars) == 4
    pos = [c.position.copy() for c in cars]
    world.reset(3)
    cars = [v for v in world.road.vehicles if isinstance(v, IDMVehicle)]
    assert all(np.array_equal(a, c.position) for a, c in zip(pos, cars))  # same seed, same scene
    for _ in range(10):
        world.advance(0.0, 0.0, 1)
    assert all(np.linalg.norm(c.position - a) > 1.0 for a, c in zip(pos, cars))  # IDM drives them


def test_env_render_rgb_array():
    from contingency.gym_env import IntersectionEnv

    env = IntersectionEnv(goal="straight", model=StandInModel(), render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.float32))
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and np.std(img) > 10
    assert IntersectionEnv(model=StandInModel()).render() is None  # no render_mode: nothing drawn


def test_default_starts_conflict_in_time():
    """Robot and human start equally far (along their paths) from where the robot's left turn crosses the
    human's straight lane, so at equal speeds they arrive together; the human starts where the model does."""
    from reach.scenarios.intersection import preset_config

    from contingency.road.geometry import IntersectionGeometry
    from contingency.sim.world import DEFAULT_HUMAN_START, DEFAULT_ROBOT_START

    assert np.allclose(DEFAULT_HUMAN_START, preset_config("highway").start)
    cfg = WorldConfig()
    assert cfg.robot_start == DEFAULT_ROBOT_START and cfg.human_start == DEFAULT_HUMAN_START
    route = IntersectionGeometry().robot_route()
    s = np.linspace(route.offsets[1], route.offsets[2], 200001)  # the left-turn arc
    xy = route.pose_at(s)[:, :2]
    i = int(np.argmin(np.abs(xy[:, 0] - DEFAULT_HUMAN_START[0])))  # crossing of the human's lane centre x = -2
    human_to_conflict = xy[i, 1] - DEFAULT_HUMAN_START[1]
    robot_to_conflict = s[i] - route.frenet(*DEFAULT_ROBOT_START[:2])[0]
    assert human_to_conflict == pytest.approx(26.62, abs=0.01)
    assert robot_to_conflict == pytest.approx(human_to_conflict, abs=0.01)


def test_env_stops_learning_once_the_human_reached_its_goal():
    """The gym env follows run_episode's rule (one BeliefTracker, contingency.human.belief): the belief is not
    updated once the human is inside its true goal's region; before that it is."""
    from contingency.gym_env import IntersectionEnv

    class GoalModel(StandInModel):
        def in_goal(self, x, k):  # "reached" once past y = -9 m (after the fork at y = -12 m)
            return np.asarray(x)[:, 1] > -9.0

    env = IntersectionEnv(goal="left", driver="rational", model=GoalModel(), duration_s=5.0)
    obs, _ = env.reset(seed=0)
    beliefs, ys = [float(obs[10])], [float(obs[6])]
    for _ in range(40):
        obs, *_ = env.step(np.zeros(2, dtype=np.float32))
        beliefs.append(float(obs[10]))
        ys.append(float(obs[6]))
    first_in = next(i for i, y in enumerate(ys) if y > -9.0)
    assert beliefs[first_in] != beliefs[0]  # learning before the goal
    assert len(set(beliefs[first_in:])) == 1 and len(beliefs) - first_in > 5  # frozen after it
