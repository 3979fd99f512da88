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
from contingency.sim.vehicle import DubinsHumanVehicle, StepFn
from contingency.sim.world import IntersectionWorld, WorldConfig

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


class MultiWorld(IntersectionWorld):
    """Ego + one :class:`~contingency.sim.vehicle.DubinsHumanVehicle` per human (world-frame step functions).

    The ego's side (its state, route progress, goal, control clipping, time) is
    :class:`~contingency.sim.world.IntersectionWorld`'s; the humans are a list (no background cars)."""

    def __init__(self, config: WorldConfig, starts: Sequence[Sequence[float]], steps: Sequence[StepFn],
                 speeds: Sequence[float]) -> None:
        if not (len(starts) == len(steps) == len(speeds) >= 1):
            raise ValueError("one start, step function and speed per human")
        super().__init__(config, steps[0], speeds[0])
        self.starts = [np.asarray(s, dtype=float) for s in starts]
        self.human_steps, self.speeds = list(steps), [float(v) for v in speeds]
        self.humans: list[DubinsHumanVehicle] = []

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

    def advance(self, acceleration: float, steering: float, human_actions: Sequence) -> MultiWorldStep:
        """Hold the ego's control and each human's action (an index, or a pose (3,) for a driver that moves
        freely) for one model step."""
        cfg = self.config
        a, d = self.clip_action(acceleration, steering)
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
