"""The closed-loop world with several humans: the ego and one scripted Dubins car per human on highway-env's
intersection road (:func:`contingency.sim.world.make_intersection_network`). Frame: highway-env's (x right,
y down); m, s, rad. One ``advance`` = one human-model step of ``n_substeps`` simulator frames; collisions
are highway-env's ``crashed`` flags of the ego, distances the footprints' signed distances per frame."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from highway_env.road.road import Road
from highway_env.vehicle.kinematics import Vehicle

from contingency.road.footprints import signed_distance
from contingency.road.geometry import IntersectionGeometry, LANE_WIDTH
from contingency.sim.vehicle import DubinsHumanVehicle, StepFn
from contingency.sim.world import WorldConfig, make_intersection_network

__all__ = ["MultiWorld", "MultiWorldStep"]


@dataclass(frozen=True)
class MultiWorldStep:
    """One ``advance``: time (s), robot (x, y, heading, speed), human poses (H, 3), the smallest ego-human
    footprint distance per human over the step's frames, the smallest human-human distance, the ego's crash
    flag and the applied (acceleration, steering)."""

    time_s: float
    robot_state: np.ndarray
    human_states: np.ndarray
    min_distance_m: np.ndarray
    human_gap_m: float
    crashed: bool
    applied_action: tuple[float, float]


class MultiWorld:
    """Ego + one :class:`~contingency.sim.vehicle.DubinsHumanVehicle` per human (world-frame step functions)."""

    def __init__(self, config: WorldConfig, starts: Sequence[Sequence[float]], steps: Sequence[StepFn],
                 speeds: Sequence[float]) -> None:
        if not (len(starts) == len(steps) == len(speeds) >= 1):
            raise ValueError("one start, step function and speed per human")
        self.config = config
        self.starts = [np.asarray(s, dtype=float) for s in starts]
        self.human_steps, self.speeds = list(steps), [float(v) for v in speeds]
        self.network = make_intersection_network()
        self.route = IntersectionGeometry().robot_route()
        self.goal_s = float(self.route.offsets[-1]) + config.goal_exit_distance
        self.goal = self.route.pose_at(self.goal_s)[:2].copy()
        self.steps = 0

    @property
    def time_s(self) -> float:
        return self.steps * self.config.model_dt

    def reset(self, seed: int | None = None) -> None:
        cfg = self.config
        self.road = Road(network=self.network, np_random=np.random.default_rng(seed), record_history=False)
        x, y, h = cfg.robot_start
        self.ego = Vehicle(self.road, [x, y], heading=h, speed=cfg.robot_speed)
        self.humans = [DubinsHumanVehicle(self.road, s.copy(), v, f, cfg.model_dt, cfg.n_substeps)
                       for s, f, v in zip(self.starts, self.human_steps, self.speeds)]
        self.road.vehicles = [self.ego, *self.humans]
        self.steps = 0

    @property
    def robot_state(self) -> np.ndarray:
        e = self.ego
        return np.array([e.position[0], e.position[1], e.heading, e.speed], dtype=float)

    @property
    def human_states(self) -> np.ndarray:
        """(H, 3) exact model poses at the last model step."""
        return np.array([h.state for h in self.humans])

    def distances(self) -> np.ndarray:
        """Signed ego-human footprint distance (m) per human now."""
        e = np.array([*self.ego.position, self.ego.heading])
        return np.array([signed_distance(e, np.array([*h.position, h.heading])) for h in self.humans])

    def human_gap(self) -> float:
        """Smallest signed footprint distance (m) between two humans now (inf for one human)."""
        poses = [np.array([*h.position, h.heading]) for h in self.humans]
        gaps = [signed_distance(poses[i], poses[j]) for i in range(len(poses)) for j in range(i + 1, len(poses))]
        return float(min(gaps)) if gaps else float("inf")

    def progress(self) -> tuple[float, float]:
        """Ego Frenet coordinates on its left-turn route: arc length s (m) and lateral offset e (m)."""
        s, e = self.route.frenet(self.ego.position[0], self.ego.position[1])
        return float(s), float(e)

    def reached_goal(self) -> bool:
        s, e = self.route.frenet(self.ego.position[0], self.ego.position[1])
        return float(s) >= self.goal_s and abs(float(e)) <= LANE_WIDTH / 2

    def goal_distance(self) -> float:
        return float(np.linalg.norm(self.ego.position - self.goal))

    def advance(self, acceleration: float, steering: float, human_actions: Sequence) -> MultiWorldStep:
        """Hold the ego's control and each human's action (an index, or a pose (3,) for a driver that moves
        freely) for one model step."""
        cfg = self.config
        a = float(np.clip(acceleration, *cfg.acceleration_range))
        d = float(np.clip(steering, *cfg.steering_range))
        for h, u in zip(self.humans, human_actions):
            if np.ndim(u) == 0:
                h.command(int(u))
            else:
                h.command_state(np.asarray(u, dtype=float))
        dmin = np.full(len(self.humans), np.inf)
        gap, crashed = np.inf, False
        for _ in range(cfg.n_substeps):
            self.road.act()
            self.ego.action = {"acceleration": a, "steering": d}
            self.road.step(cfg.sim_dt)
            dmin = np.minimum(dmin, self.distances())
            gap = min(gap, self.human_gap())
            crashed = crashed or bool(self.ego.crashed)
        self.steps += 1
        return MultiWorldStep(self.time_s, self.robot_state, self.human_states, dmin, float(gap), crashed, (a, d))
