"""The closed-loop intersection world on highway-env (the gymnasium view is :mod:`contingency.gym_env`).

Frame and geometry: highway-env's ``intersection-v0`` (see docs/CONTRACTS.md): x right, y down, heading
from +x towards +y; lane width 4 m, lane centres +-2 m, right-turn radius 9 m, left-turn radius 13 m,
approaches ending at |coord| = 11 m. The road network is rebuilt here with highway-env's lane classes
(same nodes ``o{k}``/``ir{k}``/``il{k}`` and lanes as ``IntersectionEnv._make_road``) without creating
that env, whose ``reset`` rewrites ``IDMVehicle`` class attributes for the whole process.

Actors: the ego (robot) is a plain highway-env ``Vehicle`` (kinematic bicycle, forward Euler) driven by
(acceleration m/s^2, steering rad); the human is a ``DubinsHumanVehicle`` moving exactly by the ``reach``
model; optional background IDM cars. Nothing here writes a highway-env class attribute.
Right-of-way rules: a plain ``Road`` (no rules) unless background cars are asked for; then a
``RegulatedRoad``, whose rules only ever stop ``ControlledVehicle``s (the IDM cars), never the scripted
human or the ego. The robot's goal is the point ``goal_exit_distance`` (10 m) into the west exit lane,
(-21, -2), on the left-turn route of :mod:`contingency.road.geometry`.
The world advances one human-model step (``model_dt``) per ``advance`` call, in ``n_substeps`` simulator
frames of ``road.act(); road.step(sim_dt)``; collisions come from highway-env's ``crashed`` flags.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, LineType, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from contingency.road.geometry import IntersectionGeometry
from contingency.road.geometry import (ACCESS_LENGTH as ACCESS_LENGTH_M, LANE_WIDTH as LANE_WIDTH_M,
                                       LEFT_TURN_RADIUS as LEFT_TURN_RADIUS_M, OUTER_DISTANCE as OUTER_DISTANCE_M,
                                       RIGHT_TURN_RADIUS as RIGHT_TURN_RADIUS_M, SPEED_LIMIT as SPEED_LIMIT_MPS)
from contingency.sim.vehicle import DubinsHumanVehicle, StepFn
from contingency.road.footprints import signed_distance

__all__ = [
    "WorldConfig",
    "WorldStep",
    "DEFAULT_ROBOT_START",
    "DEFAULT_HUMAN_START",
    "IntersectionWorld",
    "make_intersection_network",
    "highway_env_class_state",
    "model_step_fn",
    "ENV_ID",
]

ENV_ID = "contingency/Intersection-v0"

if LANE_WIDTH_M != AbstractLane.DEFAULT_WIDTH:  # pragma: no cover - guards a highway-env upgrade
    raise ImportError(f"highway-env lane width {AbstractLane.DEFAULT_WIDTH} != geometry {LANE_WIDTH_M}")


def make_intersection_network(access_length: float = ACCESS_LENGTH_M) -> RoadNetwork:
    """The four-way intersection of ``intersection-v0`` (same nodes, lanes and priorities), in metres."""
    if not (np.isfinite(access_length) and access_length > 0):
        raise ValueError(f"access_length must be > 0 m, got {access_length}")
    w = LANE_WIDTH_M
    net = RoadNetwork()
    n, c, s = LineType.NONE, LineType.CONTINUOUS, LineType.STRIPED
    for corner in range(4):
        angle = np.radians(90 * corner)
        priority = 3 if corner % 2 else 1
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        far, near = access_length + OUTER_DISTANCE_M, OUTER_DISTANCE_M
        kw = dict(priority=priority, speed_limit=SPEED_LIMIT_MPS)
        net.add_lane(f"o{corner}", f"ir{corner}",
                     StraightLane(rot @ [w / 2, far], rot @ [w / 2, near], line_types=[s, c], **kw))
        net.add_lane(f"ir{corner}", f"il{(corner - 1) % 4}",
                     CircularLane(rot @ [near, near], RIGHT_TURN_RADIUS_M, angle + np.pi, angle + 1.5 * np.pi,
                                  line_types=[n, c], **kw))
        l_center = rot @ [-LEFT_TURN_RADIUS_M + w / 2, LEFT_TURN_RADIUS_M - w / 2]
        net.add_lane(f"ir{corner}", f"il{(corner + 1) % 4}",
                     CircularLane(l_center, LEFT_TURN_RADIUS_M, angle, angle - 0.5 * np.pi, clockwise=False,
                                  line_types=[n, n], priority=priority - 1, speed_limit=SPEED_LIMIT_MPS))
        net.add_lane(f"ir{corner}", f"il{(corner + 2) % 4}",
                     StraightLane(rot @ [w / 2, near], rot @ [w / 2, -near], line_types=[s, n], **kw))
        net.add_lane(f"il{(corner - 1) % 4}", f"o{(corner - 1) % 4}",
                     StraightLane(rot @ [near, w / 2], rot @ [far, w / 2], line_types=[n, c], **kw))
    return net


def _check_pose(name: str, pose) -> tuple[float, float, float]:
    p = np.asarray(pose, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be a finite (x m, y m, heading rad), got {pose!r}")
    return (float(p[0]), float(p[1]), float(p[2]))


DEFAULT_HUMAN_START = (-2.0, -25.0, np.pi / 2)
"""The human's default start: the ``reach`` ``highway`` preset's (``IntersectionConfig.start``), 14 m
before the point where the left-turn lane leaves the straight one (y = -11 m)."""

DEFAULT_ROBOT_START = (2.0, 27.14, -np.pi / 2)
"""The robot's default start: on its approach lane, as far along its left-turn route from the conflict
point as the human's default start is along its straight lane (26.62 m each). The conflict point is where
the robot's left-turn arc crosses the human's straight lane centre (x = -2 m, y = 1.62 m, 110.48 m along
the robot route). With both cars at the same speed (6 m/s, the human's and the robot's default) and
nobody changing speed, both reach it together (after 4.44 s): the left turn and the straight path
genuinely conflict in time, as in the reference (robot and human each ~6 m from the crossing at 6 m/s).
The previous default (2, 20) reached the conflict 1.19 s before the human, so the robot simply drove
through first whatever it believed."""


@dataclass(frozen=True)
class WorldConfig:
    """Scene of one episode. Poses are (x m, y m, heading rad) in the intersection frame; the default
    starts (:data:`DEFAULT_ROBOT_START`, :data:`DEFAULT_HUMAN_START`) put both cars the same distance
    from the point where the robot's left turn crosses the human's straight path.

    ``n_substeps`` simulator frames of ``model_dt / n_substeps`` s make one human-model step.
    ``acceleration_range`` (m/s^2) and ``steering_range`` (rad) clip the ego's controls.
    """

    robot_start: tuple[float, float, float] = DEFAULT_ROBOT_START
    robot_speed: float = 6.0
    human_start: tuple[float, float, float] = DEFAULT_HUMAN_START
    model_dt: float = 0.1
    n_substeps: int = 2
    acceleration_range: tuple[float, float] = (-6.0, 3.0)
    steering_range: tuple[float, float] = (-np.pi / 4, np.pi / 4)
    background_cars: int = 0
    goal_exit_distance: float = 10.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot_start", _check_pose("robot_start", self.robot_start))
        object.__setattr__(self, "human_start", _check_pose("human_start", self.human_start))
        if not (np.isfinite(self.robot_speed) and 0 <= self.robot_speed <= SPEED_LIMIT_MPS * 2):
            raise ValueError(f"robot_speed must be in [0, {SPEED_LIMIT_MPS * 2}] m/s, got {self.robot_speed}")
        if not (np.isfinite(self.model_dt) and 0 < self.model_dt <= 1.0):
            raise ValueError(f"model_dt must be in (0, 1] s, got {self.model_dt}")
        if int(self.n_substeps) != self.n_substeps or not 1 <= self.n_substeps <= 100:
            raise ValueError(f"n_substeps must be an integer in [1, 100], got {self.n_substeps}")
        for name in ("acceleration_range", "steering_range"):
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < 0 < hi):
                raise ValueError(f"{name} must be finite (lo, hi) with lo < 0 < hi, got {(lo, hi)}")
        if int(self.background_cars) != self.background_cars or not 0 <= self.background_cars <= 20:
            raise ValueError(f"background_cars must be an integer in [0, 20], got {self.background_cars}")
        if not (np.isfinite(self.goal_exit_distance) and 0 <= self.goal_exit_distance <= ACCESS_LENGTH_M):
            raise ValueError(f"goal_exit_distance must be in [0, {ACCESS_LENGTH_M}] m, got {self.goal_exit_distance}")

    @property
    def sim_dt(self) -> float:
        """Simulator frame length (s)."""
        return self.model_dt / self.n_substeps


@dataclass(frozen=True)
class WorldStep:
    """What one ``advance`` produced: times in s, states in the intersection frame.

    ``min_distance_m`` is the smallest ego-human footprint signed distance over the step's frames.
    ``robot_state`` = (x, y, heading, speed); ``human_state`` = (x, y, phi), the exact model state.
    """

    time_s: float
    robot_state: np.ndarray
    human_state: np.ndarray
    min_distance_m: float
    crashed: bool
    applied_action: tuple[float, float]


class IntersectionWorld:
    """Ego + one scripted Dubins human (+ optional background IDM cars) on the intersection road."""

    def __init__(self, config: WorldConfig, human_step: StepFn, human_speed: float) -> None:
        if not isinstance(config, WorldConfig):
            raise ValueError(f"config must be a WorldConfig, got {type(config).__name__}")
        if not callable(human_step):
            raise ValueError("human_step must be callable (state (3,), action index) -> state (3,)")
        if not (np.isfinite(human_speed) and human_speed >= 0):
            raise ValueError(f"human_speed must be >= 0 m/s, got {human_speed}")
        self.config = config
        self.human_step = human_step
        self.human_speed = float(human_speed)
        self.network = make_intersection_network()
        self.route = IntersectionGeometry().robot_route()
        exit_start = float(self.route.offsets[-1])
        self.goal_s = exit_start + config.goal_exit_distance
        self.goal = self.route.pose_at(self.goal_s)[:2].copy()
        self.road: Road | None = None
        self.ego: Vehicle | None = None
        self.human: DubinsHumanVehicle | None = None
        self.steps = 0

    @property
    def time_s(self) -> float:
        """Simulated time since reset (s), an exact multiple of ``model_dt``."""
        return self.steps * self.config.model_dt

    def reset(self, seed: int | None = None) -> None:
        """Place the ego and the human at their starts (and background cars from ``seed``)."""
        cfg = self.config
        rng = np.random.default_rng(seed)
        road_cls = RegulatedRoad if cfg.background_cars else Road
        self.road = road_cls(network=self.network, np_random=rng, record_history=False)
        x, y, h = cfg.robot_start
        self.ego = Vehicle(self.road, [x, y], heading=h, speed=cfg.robot_speed)
        self.ego.color = (50, 200, 0)
        self.human = DubinsHumanVehicle(
            self.road, np.array(cfg.human_start), self.human_speed, self.human_step, cfg.model_dt, cfg.n_substeps
        )
        self.road.vehicles = [self.ego, self.human]
        self._spawn_background(cfg.background_cars, rng)
        self.steps = 0

    def _spawn_background(self, count: int, rng: np.random.Generator) -> None:
        """IDM cars on the east/west approaches, 25-80 m out, random exits; instance attributes only."""
        tries = 0
        while sum(isinstance(v, IDMVehicle) for v in self.road.vehicles) < count and tries < 50 * count:
            tries += 1
            origin = int(rng.choice([1, 3]))
            dest = int(rng.choice([d for d in range(4) if d != origin]))
            lane_index = (f"o{origin}", f"ir{origin}", 0)
            s = float(rng.uniform(20.0, 75.0))
            car = IDMVehicle.make_on_lane(self.road, lane_index, longitudinal=s, speed=float(rng.uniform(6, 9)))
            if any(np.linalg.norm(car.position - v.position) < 12.0 for v in self.road.vehicles):
                continue
            car.plan_route_to(f"o{dest}")
            car.randomize_behavior()
            self.road.vehicles.append(car)

    @property
    def robot_state(self) -> np.ndarray:
        """Ego (x m, y m, heading rad, speed m/s)."""
        e = self.ego
        return np.array([e.position[0], e.position[1], e.heading, e.speed], dtype=float)

    @property
    def human_state(self) -> np.ndarray:
        """Human (x m, y m, phi rad): the exact model state at the last model step."""
        return self.human.state

    def progress(self) -> tuple[float, float]:
        """Ego Frenet coordinates on its left-turn route: arc length s (m) and lateral offset e (m)."""
        s, e = self.route.frenet(self.ego.position[0], self.ego.position[1])
        return float(s), float(e)

    def goal_distance(self) -> float:
        """Euclidean distance (m) from the ego's centre to its goal point on the west exit lane."""
        return float(np.linalg.norm(self.ego.position - self.goal))

    def reached_goal(self) -> bool:
        """True once the ego has passed its goal point along its route within its lane (|e| <= 2 m)."""
        s, e = self.progress()
        return s >= self.goal_s and abs(e) <= LANE_WIDTH_M / 2

    def distance(self) -> float:
        """Signed distance (m) between the ego and human footprints now (negative = overlap)."""
        e, h = self.ego, self.human
        return signed_distance(np.array([*e.position, e.heading]), np.array([*h.position, h.heading]))

    def clip_action(self, acceleration: float, steering: float) -> tuple[float, float]:
        """Clip (m/s^2, rad) to the configured ranges; NaN is rejected."""
        if not (np.isfinite(acceleration) and np.isfinite(steering)):
            raise ValueError(f"action must be finite, got acceleration={acceleration}, steering={steering}")
        a = float(np.clip(acceleration, *self.config.acceleration_range))
        d = float(np.clip(steering, *self.config.steering_range))
        return a, d

    def advance(self, acceleration: float, steering: float, human_action) -> WorldStep:
        """Hold the ego's (acceleration, steering) and the human's action for one model step.

        ``human_action``: a model action index, or the human's pose (x, y, phi) (3,) at the end of the
        step for a driver that moves freely (not by the model's actions)."""
        if self.road is None:
            raise RuntimeError("reset() must be called before advance()")
        a, d = self.clip_action(acceleration, steering)
        if np.ndim(human_action) == 0:
            self.human.command(human_action)
        else:
            self.human.command_state(np.asarray(human_action, dtype=float))
        dmin = np.inf
        crashed = False
        for _ in range(self.config.n_substeps):
            self.road.act()
            self.ego.action = {"acceleration": a, "steering": d}
            self.road.step(self.config.sim_dt)
            dmin = min(dmin, self.distance())
            crashed = crashed or bool(self.ego.crashed)
        self.steps += 1
        return WorldStep(self.time_s, self.robot_state, self.human_state, float(dmin), crashed, (a, d))


def highway_env_class_state() -> dict:
    """Snapshot {(class, attribute): repr} of every plain class attribute of highway-env's road and
    vehicle classes, to check that nothing here (or elsewhere) rewrote them."""
    import inspect

    import highway_env.road.lane as lane
    import highway_env.road.regulation as regulation
    import highway_env.road.road as road
    import highway_env.vehicle.behavior as behavior
    import highway_env.vehicle.controller as controller
    import highway_env.vehicle.kinematics as kinematics
    import highway_env.vehicle.objects as objects

    snap = {}
    for mod in (behavior, controller, kinematics, objects, road, regulation, lane):
        for cname, cls in inspect.getmembers(mod, inspect.isclass):
            if not cls.__module__.startswith("highway_env"):
                continue
            for k, v in vars(cls).items():
                if k.startswith("__") or callable(v) or isinstance(v, (property, classmethod, staticmethod)):
                    continue
                snap[(f"{cls.__module__}.{cname}", k)] = repr(v)
    return snap


# ---- the human model (contingency.human.model) -------------------------------------------------------
from contingency.human.model import load_human_model  # noqa: E402  (its one cache; re-exported here)


def model_step_fn(model) -> StepFn:
    """Wrap the vectorised ``model.step((N,3), (N,))`` as a single-state step function."""

    def step(x: np.ndarray, u: int) -> np.ndarray:
        return np.asarray(model.step(np.asarray(x, float).reshape(1, 3), np.array([int(u)])), dtype=float)[0]

    return step


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="contingency.gym_env:IntersectionEnv")
