"""The paper scene (``EpisodeConfig.scene = "paper"``): the reference's own intersection ("Table I
protocol"), in the PAPER frame (x right, y up, heading from +x towards +y; m, s, rad): world
[-7.75, 7.75]^2, four 4.1 m x 4.1 m corner blocks (padded 0.25 m as obstacles), roads |x| < 3.65 and
|y| < 3.65, lane centres at +-1.83 m (lane width 3.66 m). Robot start (-6, -1.83, 0), goal
(1.83, 6.5, pi/2) (a left turn into the north arm); human start (6, 1.83, pi), g1 = "straight" to
(-6.5, 1.83, pi), g2 = "left" to (-1.83, -6.5, -pi/2). Both cars are 1.2 m circles for the paper's
metrics; plans are 8 s of 50 waypoints (dt 8/49 s).

The paper scene is not simulated in highway-env: the reference protocol is an open-loop playback of
waypoints (the human drives its predicted path, the robot its committed plan), so a simulator would
only add its own vehicle dynamics between the waypoints and change the metrics. Its road is still the
same four-way intersection as highway-env's: :func:`paper_geometry` gives the
:class:`~contingency.road.geometry.IntersectionGeometry` (highway-env's lane layout, lane width 3.66 m,
approaches ending at the blocks) that our CasADi planner plans on, and :func:`to_highway_frame` /
:func:`from_highway_frame` map the paper frame onto highway-env's (a reflection: x_h = -y_p,
y_h = -x_p, heading_h = -(heading_p + pi/2)), which puts the robot on highway-env's south approach
turning left to the west exit and the human on the north approach, exactly the ``highway`` roles.

The human's prediction per goal is the reference's spline planner path from its start to that goal
(corner blocks only, no interaction); the paper's TTL model is ``reach``'s ``reference`` preset.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from contingency.road.geometry import IntersectionGeometry

__all__ = [
    "PaperScene", "PAPER", "paper_geometry", "to_highway_frame", "from_highway_frame",
    "obstacle_reward", "human_prediction", "human_predictions", "paper_ttl_s", "PaperPredictor",
    "HighwayFramePredictor", "GOAL_NAMES",
]

GOAL_NAMES = ("straight", "left")  # = the reference's g1, g2


@dataclass(frozen=True)
class PaperScene:
    """The reference intersection's facts (paper frame, m / rad / s)."""

    world: float = 7.75  # the world is [-world, world]^2
    block: float = 4.1  # corner block side
    padding: float = 0.25  # obstacle padding of the blocks
    lane_centre: float = 1.83
    robot_start: tuple = (-6.0, -1.83, 0.0)
    robot_goal: tuple = (1.83, 6.5, math.pi / 2)
    human_start: tuple = (6.0, 1.83, math.pi)
    goals: tuple = ((-6.5, 1.83, math.pi), (-1.83, -6.5, -math.pi / 2))  # g1 straight, g2 left
    circle_radius: float = 1.2
    horizon_s: float = 8.0
    waypoints: int = 50
    v_max: float = 6.0
    omega_max: float = 1.0
    heuristic_branch_s: float = 0.3265

    @property
    def road_half(self) -> float:
        """|x| or |y| below this is road (3.65 m)."""
        return self.world - self.block

    @property
    def dt(self) -> float:
        """Waypoint spacing (s): 8 / 49."""
        return self.horizon_s / (self.waypoints - 1)

    @property
    def times(self) -> np.ndarray:
        return np.linspace(0.0, self.horizon_s, self.waypoints)

    def blocks(self) -> list[tuple[float, float, float, float]]:
        """The four corner blocks (unpadded) as (x_lo, y_lo, x_hi, y_hi)."""
        w, h = self.world, self.road_half
        return [(sx * h if sx > 0 else -w, sy * h if sy > 0 else -w, w if sx > 0 else -h, w if sy > 0 else -h)
                for sx in (-1, 1) for sy in (-1, 1)]

    def penalty_regions(self) -> list[tuple[float, float, float, float]]:
        """The robot's extra penalty regions (unpadded): the east arm ("other lane") and the north
        arm's southbound lane ("opposing lane")."""
        w, h = self.world, self.road_half
        return [(h, -w, w, w), (-h, h, 0.0, w)]


PAPER = PaperScene()


def _rect_depth(x: np.ndarray, y: np.ndarray, rect: tuple, pad: float) -> np.ndarray:
    """Signed distance to the padded rectangle where inside (<= 0), 0 outside (the reference's
    "bump distance")."""
    x0, y0, x1, y1 = rect[0] - pad, rect[1] - pad, rect[2] + pad, rect[3] + pad
    inside_d = np.minimum(np.minimum(x - x0, x1 - x), np.minimum(y - y0, y1 - y))
    return -np.maximum(inside_d, 0.0)


def obstacle_reward(x: np.ndarray, y: np.ndarray, robot: bool = True, scene: PaperScene = PAPER) -> np.ndarray:
    """The reference's obstacle term at points (m): minus the depth inside the padded corner blocks
    and (``robot=True``) inside the padded penalty regions; 0 on the free road."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    r = np.zeros(np.broadcast(x, y).shape)
    regions = scene.blocks() + (scene.penalty_regions() if robot else [])
    for rect in regions:
        r = np.minimum(r, _rect_depth(x, y, rect, scene.padding))
    return r


def paper_geometry(scene: PaperScene = PAPER) -> IntersectionGeometry:
    """highway-env's intersection layout with the paper's dimensions, in highway-env's frame: lane
    width 3.66 m, approaches ending at the blocks (3.65 m), right-turn radius 1.82 m, left-turn
    radius 5.48 m, arms 4.1 m long (to the world edge)."""
    lane = 2 * scene.lane_centre
    right = scene.road_half - lane / 2
    return IntersectionGeometry(lane_width=lane, right_turn_radius=right, left_turn_radius=right + lane,
                                access_length=scene.block, speed_limit=scene.v_max)


def to_highway_frame(poses: np.ndarray) -> np.ndarray:
    """Paper-frame poses (..., >=3) [x, y, heading, ...] to highway-env's frame (y down); extra
    columns (speed) are kept. A reflection: distances are preserved."""
    p = np.array(poses, dtype=float, copy=True)
    x, y, h = p[..., 0].copy(), p[..., 1].copy(), p[..., 2].copy()
    p[..., 0], p[..., 1], p[..., 2] = -y, -x, -(h + np.pi / 2)
    return p


def from_highway_frame(poses: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_highway_frame` (the reflection is its own inverse up to the heading)."""
    p = np.array(poses, dtype=float, copy=True)
    x, y, h = p[..., 0].copy(), p[..., 1].copy(), p[..., 2].copy()
    p[..., 0], p[..., 1], p[..., 2] = -y, -x, -h - np.pi / 2
    return p


# ---------------------------------------------------------------------------- predictions and TTL
@functools.lru_cache(maxsize=64)
def _prediction(goal: str, human_speed: float, grid: int) -> np.ndarray:
    from contingency.paper.spline_search import single_spline_search

    if goal not in GOAL_NAMES:
        raise ValueError(f"goal must be one of {GOAL_NAMES}, got {goal!r}")
    g = PAPER.goals[GOAL_NAMES.index(goal)]
    start = np.array([*PAPER.human_start, human_speed])
    traj = single_spline_search(start, g, PAPER, grid=grid, robot=False, predictions=())
    if traj is None:
        raise ValueError(f"no feasible spline from the human start to goal {goal!r} at {human_speed} m/s")
    traj.setflags(write=False)
    return traj


def human_prediction(goal: str, human_speed: float, grid: int = 15) -> np.ndarray:
    """The reference's prediction of the human for ``goal``: the spline planner's path (50, 4)
    [x, y, heading, speed] at the scene's waypoint times, from the human start at ``human_speed``
    m/s to the goal (``grid`` x ``grid`` end points over the world, final heading = the goal's,
    final speed 0.01; corner blocks only, no interaction). Cached per process."""
    v = float(human_speed)
    if not (np.isfinite(v) and 0.0 <= v <= PAPER.v_max):
        raise ValueError(f"human_speed must be in [0, {PAPER.v_max}] m/s, got {human_speed!r}")
    return _prediction(goal, round(v, 9), int(grid))


def human_predictions(human_speed: float, grid: int = 15) -> dict[str, np.ndarray]:
    """Both goals' predictions (see :func:`human_prediction`)."""
    return {g: human_prediction(g, human_speed, grid) for g in GOAL_NAMES}


def _resample(path: np.ndarray, steps: int, dt: float) -> np.ndarray:
    """Poses (steps+1, 3) at times k*dt from a path at the scene's waypoint times (held at the end)."""
    t = dt * np.arange(steps + 1)
    if steps == PAPER.waypoints - 1 and abs(dt - PAPER.dt) < 1e-9:
        return np.array(path[:, :3])
    h = np.unwrap(path[:, 2])
    return np.stack([np.interp(t, PAPER.times, path[:, 0]), np.interp(t, PAPER.times, path[:, 1]),
                     np.interp(t, PAPER.times, h)], axis=-1)


class PaperPredictor:
    """The scene's predictor in the paper frame: ``predict(x_h, steps, dt)`` -> {goal: (steps+1, 3)}
    = the reference prediction paths at ``human_speed`` (the observed pose must be the human start:
    the protocol plans once, at t = 0)."""

    def __init__(self, human_speed: float, grid: int = 15) -> None:
        self.paths = human_predictions(human_speed, grid)

    def predict(self, human_state: np.ndarray, steps: int, dt: float) -> dict[str, np.ndarray]:
        x = np.asarray(human_state, float)
        if np.hypot(*(x[:2] - np.asarray(PAPER.human_start[:2]))) > 1e-6:
            raise ValueError("PaperPredictor predicts from the human start only (plan-once protocol)")
        return {g: _resample(p, steps, dt) for g, p in self.paths.items()}


class HighwayFramePredictor:
    """A paper-frame predictor seen from highway-env's frame (for planners that plan there)."""

    def __init__(self, inner: PaperPredictor) -> None:
        self.inner = inner

    def predict(self, human_state: np.ndarray, steps: int, dt: float) -> dict[str, np.ndarray]:
        x = from_highway_frame(np.asarray(human_state, float)[None])[0]
        out = self.inner.predict(x, steps, dt)
        res = {}
        for g, p in out.items():
            q = to_highway_frame(p)
            q[:, 2] = np.unwrap(q[:, 2])
            res[g] = q
        return res


_MODELS: dict = {}


def paper_model():
    """``reach``'s ``reference`` intersection model (paper frame), built once per process."""
    from contingency.human.model import load_human_model

    return load_human_model(None, preset="reference")


def paper_ttl_s(prior: float, threshold: float = 0.27, confidence: float = 0.9,
                exact: bool = False) -> dict[str, float]:
    """Worst-case TTL (s) per goal at the human start for prior b(g1) = ``prior``, from ``reach``'s
    ``reference`` preset (``ttl_oracle``); keys "g1", "g2" and "max" (the max-TTL branch time:
    1.3362 s at threshold 0.27 for every prior of Table I).

    This is the paper's own computation, the reference grid (``exact=False``): Table I's protocol. The
    exact worst case of the same model (``reach ttl intersection --preset reference --exact``) is one
    step longer for priors 0.5 and 0.8 (1.4253 s): the paper's grid was one step optimistic there.
    ``exact=True`` answers with that exact worst case (the ``max-ttl-exact`` rows)."""
    key = ("oracle", float(threshold), float(confidence), bool(exact))
    if key not in _MODELS:
        from reach.scenarios.intersection import ttl_oracle

        _MODELS[key] = ttl_oracle(paper_model(), threshold=threshold, confidence=confidence, exact=bool(exact))
    o = _MODELS[key]
    ttl = o.ttl_s(np.asarray(PAPER.human_start), np.array([prior, 1.0 - prior]))
    return {**ttl, "max": max(ttl.values())}
