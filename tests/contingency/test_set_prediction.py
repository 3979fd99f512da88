"""Set predictions and the certified minimum distance: the covers hold every likely human's footprint, a
committed set plan survives a witness search for a colliding likely human over the whole plan, the
certificate is a lower bound of what likely humans really achieve, and the branch-instant argument is
checked against exact enumeration."""
from __future__ import annotations

import math

import numpy as np
import pytest

from contingency.episode.certify import possible_branches, robot_rollout
from contingency.episode.config import EpisodeConfig
from contingency.episode.run import run_episode
from contingency.human.occupancy import OccupancyPredictor, boxes_clearance, capsule_cover
from contingency.road.footprints import CapsuleFootprint, footprint, polygon_signed_distance, signed_distance

DELTA = 0.27
OFF_CENTRE = (-1.679, -22.653, 1.4444)  # the start at which a likely human hits the path-based plans


@pytest.fixture(scope="module")
def model():
    from contingency.human.model import load_human_model

    return load_human_model(preset="highway")


def _likely(model, x, g):
    return model.likelihood(x)[:, :, g] >= DELTA


def test_capsule_covers_hold_every_footprint_of_their_boxes():
    """Random poses inside random boxes: every corner of each footprint lies in its cover's capsule grown by rho."""
    rng = np.random.default_rng(0)
    cap = CapsuleFootprint()
    for _ in range(200):
        n = int(rng.integers(1, 12))
        c = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-np.pi, np.pi, n)])
        w = np.column_stack([rng.uniform(0, 1.5, n), rng.uniform(0, 1.5, n), rng.uniform(0, 1.0, n)])
        boxes = np.stack([c - w, c + w], axis=1)
        for m in (1, 3):
            poses, rho = capsule_cover(boxes, m)
            for i in range(n):
                for _ in range(5):
                    p = boxes[i, 0] + rng.uniform(0, 1, 3) * (boxes[i, 1] - boxes[i, 0])
                    corners = footprint(*p)
                    ok = False
                    for j in range(m):
                        d2 = cap.distance2(corners[:, 0], corners[:, 1], *poses[j])
                        ok |= bool(np.all(np.sqrt(d2) <= cap.radius + rho[j] + 1e-9))
                    assert ok, (boxes[i], p)


def test_boxes_clearance_is_a_lower_bound_of_the_footprint_distance():
    """Where the bound is >= 0 (a certificate), every pose in the box is at least that far from the robot
    (a negative bound certifies nothing: it is not a penetration depth)."""
    rng = np.random.default_rng(1)
    certified = 0
    for _ in range(600):
        robot = np.array([rng.uniform(-6, 6), rng.uniform(-6, 6), rng.uniform(-np.pi, np.pi)])
        c = np.array([rng.uniform(-6, 6), rng.uniform(-6, 6), rng.uniform(-np.pi, np.pi)])
        w = np.array([rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0, 0.6)])
        bound = boxes_clearance(robot, np.stack([c - w, c + w])[None])
        for _ in range(8):
            p = c - w + rng.uniform(0, 1, 3) * 2 * w
            if bound >= 0:
                assert signed_distance(robot, p) >= bound - 1e-9
        certified += bound >= 0
    assert certified > 100


def test_possible_branches_agrees_with_exact_enumeration(model):
    """Where the exact enumeration fits, the branch set is the argmax set of the enumerated beliefs; with a
    budget forcing the box abstraction after one level, the answer is the same or more branches (sound)."""
    names = tuple(model.goal_names)
    for x0, steps in (((-2.0, -25.0, math.pi / 2), 12), (OFF_CENTRE, 10), ((-0.5, -26.0, 1.42), 14)):
        exact = possible_branches(model, np.array(x0), np.array([0.5, 0.5]), 0, DELTA, steps, names,
                                  budget=10**7)
        z = [np.array(x0)]
        e = [model.learner.from_belief(np.array([[0.5, 0.5]]))[0]]
        zs = np.concatenate([z[0], e[0]])[None]
        q = model.query(0, "max", DELTA)
        for _ in range(steps):
            adm = q.admissible(zs[:, :3], model.system)
            zs = np.concatenate([model.system.step(zs[adm[:, u]], u) for u in range(3) if adm[:, u].any()])
        truth = {names[i] for i in np.argmax(model.learner.to_belief(zs[:, 3:]), axis=1)}
        assert set(exact) == truth
        boxed = possible_branches(model, np.array(x0), np.array([0.5, 0.5]), 0, DELTA, steps, names, budget=1)
        assert set(boxed) >= truth


def _plan_episode(planner: str, prediction: str, driver: str = "worst-case", goal: str = "straight",
                  start=OFF_CENTRE, prior: float = 0.74):
    cfg = EpisodeConfig(planner=planner, goal=goal, prior=prior, driver=driver, seed=0, human_start=start,
                        execution="commit", prediction=prediction)
    return cfg, run_episode(cfg)


@pytest.mark.slow
def test_the_reported_off_centre_collision_is_gone_with_set_predictions():
    """The start where a likely human hits safeguard-all and max-ttl with path predictions: with sets no
    collision, and the certificate is positive; with paths the certificate fails (it must: a likely human
    does hit the plan)."""
    for planner in ("safeguard-all", "max-ttl"):
        _, path = _plan_episode(planner, "path")
        _, sets = _plan_episode(planner, "set")
        assert path.collision and path.certified_min_distance_m < 0
        assert not sets.collision and sets.certified_min_distance_m >= 0, planner
        assert sets.inside_ut_share == 1.0


def _witness_min_distance(model, g: int, x0, robot: np.ndarray, beam: int = 256) -> float:
    """Beam search over likely sequences (keep-lane in the goal region, as in the closed loop) minimising the
    footprint distance to the robot's states ``robot`` (one per model step): the strongest likely human we
    can construct against a committed plan. Returns the smallest signed distance it reaches."""
    keep = int(np.argmin(np.abs(np.asarray(model.turn_rates))))
    front = np.array([x0], dtype=float)
    score = np.array([signed_distance(robot[0, :3], front[0])])
    best = float(score[0]) if np.hypot(*(front[0, :2] - robot[0, :2])) < 8.0 else math.inf
    for j in range(1, len(robot)):
        ok = _likely(model, front, g)
        ok[model.human.in_goal(front, g), keep] = True
        rows, us = np.nonzero(ok)
        nxt = model.step(front[rows], us)
        # exact rectangles where the cars may be close; farther, the centre distance minus both half
        # diagonals (2.69 m each), a lower bound that is positive there (only the close ones decide)
        centre = np.hypot(nxt[:, 0] - robot[j, 0], nxt[:, 1] - robot[j, 1])
        d = centre - 2 * math.hypot(2.5, 1.0)
        rect = footprint(*robot[j, :3])
        close = np.flatnonzero(centre < 8.0)
        for i in close:
            d[i] = polygon_signed_distance(rect, footprint(*nxt[i]))
        score = np.minimum(score[rows], d)
        if close.size:  # the smallest exact distance reached (the far ones are only a bound)
            best = min(best, float(d[close].min()))
        front = nxt
        if front.shape[0] > beam:
            keep_rows = np.argsort(score, kind="stable")[:beam]
            front, score = front[keep_rows], score[keep_rows]
    return best


@pytest.mark.slow
@pytest.mark.parametrize("planner", ["safeguard-all", "max-ttl"])
def test_a_witness_search_finds_no_likely_human_that_hits_a_committed_set_plan(model, planner):
    """The committed set plan's robot path (rolled out as the simulator executes it) against a 256-wide beam
    search over likely human sequences of the true goal that steers towards it: no overlap at any model step,
    and the certificate is below what the search reaches (it is a lower bound)."""
    for goal in ("straight", "left"):
        cfg, rec = _plan_episode(planner, "set", goal=goal)
        robot = np.asarray(rec.robot_states)
        g = list(model.goal_names).index(goal)
        found = _witness_min_distance(model, g, np.asarray(rec.human_states[0]), robot)
        assert found > 0.0, (planner, goal, found)
        assert 0.0 <= rec.certified_min_distance_m <= found + 1e-9


@pytest.mark.slow
def test_the_certificate_bounds_what_likely_drivers_reach_and_the_rollout_is_the_trace(model):
    """For likely drivers (every action in U^t) the certified distance is <= the footprint distance they
    really reach at every model step; the certificate's robot rollout equals the executed trace."""
    for driver in ("worst-case", "collision-seeking", "adversarial"):
        for prediction in ("path", "set"):
            cfg, rec = _plan_episode("max-ttl", prediction, driver=driver, goal="left", start=(-2.0, -21.0, 1.72))
            assert rec.inside_ut_share == 1.0
            real = min(signed_distance(np.asarray(r)[:3], np.asarray(h)) for r, h in
                       zip(rec.robot_states, rec.human_states))
            if rec.certified_min_distance_m >= 0:  # a certificate: every likely human stays at least this far
                assert rec.certified_min_distance_m <= real + 1e-9, (driver, prediction)
    _, rec = _plan_episode("safeguard-all", "set", driver="worst-case")
    robot = np.asarray(rec.robot_states)
    applied = np.asarray(rec.applied_controls)
    roll = robot_rollout(robot[0], applied[::2], 2, 0.1, 1)
    n = min(len(roll), len(robot))
    assert np.max(np.abs(roll[:n, :2] - robot[:n, :2])) < 1e-6


def test_set_predictions_are_refused_where_they_cannot_apply():
    from contingency.planners import ContingencyConfig, make_planner

    with pytest.raises(ValueError, match="set predictions"):
        ContingencyConfig(set_capsules=2, solver="rti")
    with pytest.raises(ValueError, match="prediction"):
        EpisodeConfig(prediction="cloud")
    with pytest.raises(ValueError, match="highway scene"):
        EpisodeConfig(prediction="set", scene="paper", driver="path-follower")
    with pytest.raises(ValueError, match="needs model"):
        make_planner("safeguard-all", prediction="set")
    cfg = EpisodeConfig(planner="constant-speed", prediction="set", execution="receding")
    with pytest.raises(ValueError, match="does not take set predictions"):
        run_episode(cfg)


def test_set_prediction_covers_hold_every_enumerated_likely_state(model):
    """The planner's covers at planner steps (0.2 s) against 8 model steps of exact enumeration."""
    pred = OccupancyPredictor(model, capsules=2)
    sets = pred.predict_sets(np.array(OFF_CENTRE), 4, 0.2)
    cap = CapsuleFootprint()
    for g, h in enumerate(model.goal_names):
        levels = [np.array([OFF_CENTRE])]
        for _ in range(9):
            x = levels[-1]
            ok = _likely(model, x, g)
            levels.append(np.concatenate([model.step(x[ok[:, u]], u) for u in range(3) if ok[:, u].any()]))
        sp = sets[h]
        for k in range(5):
            for j in (2 * k - 1, 2 * k, 2 * k + 1):
                if j < 0:
                    continue
                for p in levels[j]:
                    corners = footprint(*p)
                    inside = [np.all(np.sqrt(cap.distance2(corners[:, 0], corners[:, 1], *sp.poses[m, k]))
                                     <= cap.radius + sp.inflation[m, k] + 1e-9) for m in range(2)]
                    assert any(inside), (h, k, j, p)
