"""A human on any approach: the north analysis rotated (reach.scenarios.approaches), checked against
highway-env's own road network and against a search run directly in the world frame."""
from __future__ import annotations

import json

import numpy as np
import pytest

from reach import BayesLearner, JointSystem, exact_ttl
from reach.cli import main as reach_main
from reach.scenarios.approaches import APPROACHES, ApproachModel, ApproachOracle, to_approach, to_world
from reach.scenarios.intersection import build_model, ttl_oracle
from tests.helpers.bad_input import run_main


@pytest.fixture(scope="module")
def north():
    return build_model("highway")


def _lane_offset(net, pose) -> tuple[float, float]:
    """(lateral offset m, heading error rad) of ``pose`` to highway-env's closest lane."""
    lane = net.get_lane(net.get_closest_lane_index(np.asarray(pose[:2]), pose[2]))
    lon, lat = lane.local_coordinates(np.asarray(pose[:2]))
    err = (pose[2] - lane.heading_at(lon) + np.pi) % (2 * np.pi) - np.pi
    return abs(lat), abs(err)


def test_every_approach_starts_and_ends_on_highway_envs_own_lanes(north):
    """The rotated start lies on the incoming lane of its corner, each rotated goal on an exit lane, both
    with the lane's heading: the rotation is highway-env's own."""
    import gymnasium as gym
    import highway_env  # noqa: F401 - registers intersection-v0

    env = gym.make("intersection-v0")
    env.reset(seed=0)
    net = env.unwrapped.road.network
    starts = set()
    for name in APPROACHES:
        am = ApproachModel(north, name)
        lat, err = _lane_offset(net, am.start)
        assert lat < 1e-9 and err < 1e-9, (name, lat, err)
        starts.add(net.get_closest_lane_index(np.asarray(am.start[:2]), am.start[2])[0])
        for goal, pose in am.goals.items():
            lat, err = _lane_offset(net, pose)
            assert lat < 1e-9 and err < 1e-9, (name, goal, lat, err)
    assert starts == {"o0", "o1", "o2", "o3"}  # four different corners
    env.close()


def test_quarter_turns_are_exact_and_invert():
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(-30, 30, 200), rng.uniform(-30, 30, 200), rng.uniform(0, 2 * np.pi, 200)])
    for k in range(4):
        back = to_approach(to_world(x, k), k)
        assert np.array_equal(back[:, :2], x[:, :2])  # swaps and negations: bit-exact
        assert np.max(np.abs((back[:, 2] - x[:, 2] + np.pi) % (2 * np.pi) - np.pi)) < 1e-14
    assert to_world(x, 0) is x or np.array_equal(to_world(x, 0), x)
    assert np.allclose(to_world([1.0, 0.0, 0.0], 1), [0.0, 1.0, np.pi / 2])  # +x -> +y: highway-env's matrix


@pytest.mark.parametrize("name", ["east", "south", "west"])
def test_world_dynamics_and_likelihood_are_the_north_ones_rotated(north, name):
    am = ApproachModel(north, name)
    rng = np.random.default_rng(1)
    x = np.column_stack([rng.uniform(-4, 0, 50), rng.uniform(-27, -5, 50), rng.normal(np.pi / 2, 0.2, 50)])
    xw = to_world(x, am.k)
    assert np.allclose(am.likelihood(xw), north.likelihood(x), atol=1e-12)
    for u in range(north.human.n_controls):
        nxt = to_approach(am.step(xw, u), am.k)
        ref = north.step(x, u)
        assert np.allclose(nxt[:, :2], ref[:, :2], atol=1e-9)
        assert np.allclose((nxt[:, 2] - ref[:, 2] + np.pi) % (2 * np.pi) - np.pi, 0.0, atol=1e-9)


def test_the_rotated_analysis_equals_the_original_on_the_original_approach(north):
    """north is the identity (the same numbers to the digit), and on every other approach the oracle at the
    rotated pose answers exactly what the north oracle answers at the north pose."""
    oracle = ttl_oracle(north)
    rng = np.random.default_rng(2)
    poses = [tuple(north.config.start)] + [(rng.uniform(-3.5, -0.5), rng.uniform(-24, -14), np.pi / 2 + rng.normal(0, 0.05))
                                           for _ in range(3)]
    for pose in poses:
        for b in (0.2, 0.5, 0.8):
            ref = oracle.exact_ttl_s(pose, b)
            assert ApproachOracle(oracle, "north").exact_ttl_s(pose, b) == ref
            for name in ("east", "south", "west"):
                got = ApproachOracle(oracle, name).exact_ttl_s(to_world(pose, APPROACHES[name]), b)
                assert got == ref, (name, pose, b, got, ref)


def test_the_rotation_agrees_with_a_search_run_in_the_world_frame(north):
    """An independent path: the exact search over a JointSystem built from the world-frame dynamics and
    likelihood (its own Bayes learner), no rotation of the query, gives the rotated oracle's TTLs."""
    oracle = ttl_oracle(north)
    for name in ("east", "west"):
        am = ApproachModel(north, name)
        lik = am.likelihood
        system = JointSystem(am.step, BayesLearner(lik, len(am.goal_names), "logodds"), north.human.n_controls, 3,
                             likelihood=lik, dt=am.dt, name=f"intersection-{name}")
        for b in (0.3, 0.7):
            z = np.concatenate([am.start, north.estimate(b)])[None]
            world = {g: float(exact_ttl(system, north.query(k), z, north.config.steps, north.config.tol)[0])
                     for k, g in enumerate(am.goal_names)}
            assert world == ApproachOracle(oracle, name).exact_ttl_s(am.start, b), (name, b, world)


def test_reach_ttl_approach_cli(capsys):
    base = ["ttl", "intersection", "--preset", "highway", "--exact", "--no-grid", "--json", "--prior", "0.3"]
    rc, out, err = run_main(reach_main, base, capsys)
    assert rc == 0, err
    plain = json.loads(out)
    rc, out, err = run_main(reach_main, base + ["--approach", "north"], capsys)
    north_out = json.loads(out)
    assert north_out.pop("approach") == "north" and north_out.pop("quarter_turns") == 0
    assert north_out.pop("goals_world") == {"straight": [-2.0, 14.0, round(np.pi / 2, 9)], "left": [18.0, 2.0, 0.0]}
    for d in (plain, north_out):
        d.pop("wall_s")
    assert north_out == plain
    world = [float(v) for v in to_world([-2.0, -20.0, np.pi / 2], 1)]
    rc, out, err = run_main(reach_main, base + ["--approach", "east", "--state=" + ",".join(map(repr, world))], capsys)
    assert rc == 0, err
    east = json.loads(out)
    rc, out, err = run_main(reach_main, base + ["--state=-2,-20,1.5707963267948966"], capsys)
    assert east["results"][0]["ttl_exact_s"] == json.loads(out)["results"][0]["ttl_exact_s"]
    assert east["human_start"] == [25.0, -2.0, np.pi] and east["results"][0]["state"] == world


@pytest.mark.parametrize("extra, needle", [
    (["--approach", "up"], "--approach must be one of north, east, south, west, got 'up'"),
    (["--approach", "east", "--preset", "reference"], "--approach is for highway-env's intersection"),
    (["--approach", "east", "--admissible", "node"], "needs --admissible state"),
    (["--approach", "east", "--state=-2,-20,1.57"], "lies outside the model's grid"),
])
def test_bad_approaches_are_one_line(capsys, extra, needle):
    argv = ["ttl", "intersection", "--preset", "highway", "--exact", "--no-grid", "--json", "--prior", "0.3"] + extra
    rc, out, err = run_main(reach_main, argv, capsys)
    assert rc == 2 and needle in err and "Traceback" not in err, (rc, err)


def test_the_long_preset_answers_as_highway_along_the_lane(north):
    """``highway-long`` (the approach 12 m longer, the same cells) gives the exact TTLs of ``highway`` on the
    approach lane where both grids reach."""
    long = build_model("highway-long")
    a, b = ttl_oracle(north), ttl_oracle(long)
    for y in (-25.0, -21.3, -16.0):
        for prior in (0.2, 0.5, 0.8):
            pose = (-2.0, y, np.pi / 2)
            assert a.exact_ttl_s(pose, prior) == b.exact_ttl_s(pose, prior), (y, prior)
