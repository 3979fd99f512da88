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

The human's predictions and the paper's TTL model are in :mod:`contingency.paper.prediction`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from contingency.planners.branching import HEURISTIC_BRANCH_TIME_S
from contingency.road.geometry import HYPOTHESES, IntersectionGeometry  # the goals g1, g2 (straight, left)

__all__ = ["PaperScene", "PAPER", "paper_geometry", "to_highway_frame", "from_highway_frame", "obstacle_reward"]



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
    heuristic_branch_s: float = HEURISTIC_BRANCH_TIME_S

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
