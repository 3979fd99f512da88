"""Geometry and robot model against highway-env's own lanes and Vehicle.step."""

import numpy as np
import pytest

from contingency.road.geometry import IntersectionGeometry, wrap_angle
from contingency.road.footprints import DiscFootprint
from contingency.road.bicycle import bicycle_step, rollout


@pytest.fixture(scope="module")
def network():
    from highway_env.envs.intersection_env import IntersectionEnv
    from highway_env.vehicle.behavior import IDMVehicle

    # intersection-v0's reset rewrites IDMVehicle class attributes for the whole process: undo it.
    # The class itself, not gym.make("intersection-v0"): gymnasium would warn that v0 is out of date
    # (v1 and v2 change the observation and action configuration, not the road).
    saved = {k: v for k, v in vars(IDMVehicle).items() if k.isupper()}
    env = IntersectionEnv()
    env.reset(seed=0)
    try:
        yield env.unwrapped.road
    finally:
        env.close()
        for k, v in saved.items():
            setattr(IDMVehicle, k, v)


def _routes():
    g = IntersectionGeometry()
    return {"robot": g.robot_route(), **g.human_routes()}


def test_routes_match_highway_env_lanes(network):
    for route in _routes().values():
        for lane_id, seg, off in zip(route.lane_ids, route.segments, route.offsets):
            lane = network.network.get_lane(lane_id)
            assert lane.length == pytest.approx(seg.length, abs=1e-9)
            for s in np.linspace(0.0, lane.length, 9):
                for lat in (0.0, 0.7, -1.3):
                    p = lane.position(s, lat)
                    pose = route.pose_at(off + s)
                    if lat == 0.0:
                        assert np.allclose(pose[:2], p, atol=1e-9)
                        assert abs(wrap_angle(pose[2] - lane.heading_at(s))) < 1e-9
                    rs, re = route.frenet(p[0], p[1])
                    assert re == pytest.approx(lat, abs=1e-9)  # same sign convention as highway-env
                    assert rs == pytest.approx(off + s, abs=1e-9 if lat == 0.0 else 2.0)


def test_frenet_is_continuous_across_joints():
    route = IntersectionGeometry().robot_route()
    for s_joint in np.cumsum([sg.length for sg in route.segments])[:-1]:
        for lat in (-1.0, 0.0, 1.0):
            pts = []
            for ds in (-1e-7, 1e-7):
                x, y, h = route.pose_at(s_joint + ds)
                pts.append(route.frenet(x - lat * np.sin(h), y + lat * np.cos(h)))
            assert np.allclose(pts[0], pts[1], atol=1e-5)
            assert pts[0][1] == pytest.approx(lat, abs=1e-6)


def test_frenet_s_is_frenet_bit_for_bit():
    """The scalar fast path (the predictor's projection) gives exactly frenet's s, on every segment and joint."""
    g = IntersectionGeometry()
    rng = np.random.default_rng(3)
    for route in [g.robot_route(), *g.human_routes_3way().values()]:
        s = np.r_[rng.uniform(-20.0, route.length + 20.0, 300), np.cumsum([sg.length for sg in route.segments])]
        for x, y, _ in route.pose_at(s) + np.c_[rng.normal(0.0, 2.0, (len(s), 2)), np.zeros(len(s))]:
            assert route.frenet_s(float(x), float(y)) == float(route.frenet(x, y)[0])


def test_conflict_point_and_on_road():
    g = IntersectionGeometry()
    cx, cy = g.conflict_point()
    assert cx == -2.0 and cy == pytest.approx(1.619, abs=1e-3)
    assert g.on_road(np.array([2.0, -2.0, 0.0, 8.0, 30.0]), np.array([50.0, -50.0, 0.0, 8.0, 30.0])).tolist() == [
        True, True, True, False, False]
    with pytest.raises(ValueError, match="lane_width"):
        IntersectionGeometry(lane_width=-1.0)


def test_bicycle_matches_vehicle_step(network):
    from highway_env.vehicle.kinematics import Vehicle

    veh = Vehicle(network, [2.0, 30.0], heading=-np.pi / 2, speed=7.0)
    rng = np.random.default_rng(0)
    state = np.array([2.0, 30.0, -np.pi / 2, 7.0])
    controls = np.column_stack([rng.uniform(-3, 3, 25), rng.uniform(-0.5, 0.5, 25)])
    for u in controls:
        for _ in range(3):  # 15 Hz simulation, 5 Hz policy
            veh.action = {"acceleration": float(u[0]), "steering": float(u[1])}
            veh.step(1 / 15)
    traj = rollout(state, controls, 0.2, substeps=3)
    assert np.allclose(traj[-1], np.r_[veh.position, veh.heading, veh.speed], atol=1e-12)
    assert np.allclose(bicycle_step(state, controls[0], 0.2, 3), traj[1])


def test_disc_footprint_covers_rectangle():
    fp = DiscFootprint(5.0, 2.0, 3)
    cs = np.array(fp.centres(0.0, 0.0, 0.0))
    xs, ys = np.meshgrid(np.linspace(-2.5, 2.5, 41), np.linspace(-1, 1, 17))
    d = np.min(np.hypot(xs[..., None] - cs[:, 0], ys[..., None] - cs[:, 1]), axis=-1)
    assert d.max() <= fp.radius + 1e-12
    with pytest.raises(ValueError, match="n"):
        DiscFootprint(n=0)
