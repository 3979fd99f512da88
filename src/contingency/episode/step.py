"""One closed-loop step, the same for :func:`contingency.episode.run.run_episode` and the gymnasium env:
the driver picks the human's move, the world advances with the robot's control, the robot observes the
human's new state and updates its belief, and the human's goal region is checked.

Once the human is inside its true goal's region (``model.human.in_goal``) the analysed model has ended:
the human keeps its lane (the zero turn rate) and the belief is no longer updated (the observed step
is only matched to the nearest model action). Frame: highway-env's intersection frame; m, s, rad.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contingency.drivers.model import Driver
from contingency.human.belief import BeliefTracker
from contingency.human.model import HumanModel, in_goal
from contingency.sim.world import IntersectionWorld, WorldStep

__all__ = ["ClosedLoop", "LoopStep"]


@dataclass(frozen=True)
class LoopStep:
    """What one step did: the world's step, the driver's action (-1 for a driver that moves freely:
    it answers a pose), the model action the robot inferred from the motion."""

    world: WorldStep
    human_action: int
    observed_action: int


class ClosedLoop:
    """The world, the simulated human and the robot's belief, stepped together (see module docstring).

    ``human_goal_time_s`` is the time the human first entered its true goal's region (None before).
    """

    def __init__(self, world: IntersectionWorld, driver: Driver, tracker: BeliefTracker, model: HumanModel,
                 goal_index: int) -> None:
        self.world, self.driver, self.tracker, self.model = world, driver, tracker, model
        self.goal_index = int(goal_index)
        self.moves_freely = bool(getattr(driver, "moves_freely", False))
        self.keep_lane = int(np.argmin(np.abs(np.asarray(model.turn_rates, dtype=float))))
        self.human_goal_time_s: float | None = None

    def step(self, acceleration: float, steering: float) -> LoopStep:
        """Advance one model step with the robot's (acceleration m/s^2, steering rad)."""
        world, k = self.world, self.world.steps
        x_h, b = world.human_state, self.tracker.belief
        if self.moves_freely:  # a pose one step ahead (it keeps following its lane past its goal)
            u = self.driver.next_state(x_h, b, k, world.robot_state)
        else:
            u = self.driver.act(x_h, b, k) if self.human_goal_time_s is None else self.keep_lane
        step = world.advance(acceleration, steering, u)
        if self.human_goal_time_s is None:
            seen = self.tracker.observe(x_h, step.human_state).action
            if in_goal(self.model, step.human_state, self.goal_index):
                self.human_goal_time_s = step.time_s
        else:
            seen = self.tracker.nearest_action(x_h, step.human_state)
        return LoopStep(step, -1 if self.moves_freely else int(u), int(seen))
