"""A complete plug-in planner: ``crawl`` drives the robot's left turn at a walking pace.

Load it with ``--import my_planner`` from the folder that holds this file::

    contingency list planners --import my_planner
    contingency run --import my_planner --planner crawl --goal left --prior 0.5 --driver noisily-rational --seed 0
    contingency table --quick --import my_planner --planners max-ttl,crawl

It returns a contingency plan (a shared segment, then one branch per hypothesis about the human's
goal), so it runs under the default commit execution too: the robot drives the shared segment, then
the branch of the most likely goal. Here every branch is the same crawl; a real planner would make the
branches differ. Frame: highway-env's intersection frame (x right, y down); m, s, rad, m/s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from contingency.planners import Planner, register_planner
from contingency.planners.base import Plan, PlannerDiagnostics, PlannerInput, PlannerOutput, Trajectory
from contingency.planners.baselines import pure_pursuit_steering
from contingency.road.bicycle import bicycle_step
from contingency.road.geometry import HYPOTHESES_3WAY, IntersectionGeometry



@dataclass(frozen=True)
class CrawlConfig:
    """The closed loop reads ``config.dt`` and ``config.substeps`` of a planner: it calls the planner (and
    commit execution applies the plan's controls) every ``dt`` s, and the simulator advances in frames of
    ``dt / substeps`` s, the same Euler frames as :func:`bicycle_step` here, so plans execute exactly."""

    dt: float = 0.2      # s, a whole number of the human model's 0.1 s steps
    substeps: int = 2


class CrawlPlanner(Planner):
    """Follow the robot's route at ``speed`` (m/s) by pure pursuit, ignoring the human.

    The plan covers ``horizon_s`` seconds; the first ``branch_s`` seconds are the shared segment."""

    returns_contingency_plan = True   # compute_plan returns a Plan: commit execution may use it

    def __init__(self, speed: float = 2.0, horizon_s: float = 6.0, branch_s: float = 1.0,
                 lookahead_m: float = 4.0) -> None:
        if not (0.0 < speed <= 10.0):
            raise ValueError(f"speed must be in (0, 10] m/s, got {speed!r}")
        self.config = CrawlConfig()
        self.speed, self.lookahead = float(speed), float(lookahead_m)
        self.n = int(round(horizon_s / self.config.dt))
        self.k_b = min(self.n - 1, int(round(branch_s / self.config.dt)))
        self.route = IntersectionGeometry().robot_route()

    def name(self) -> str:
        return "crawl"

    def _control(self, state) -> tuple[float, float]:
        """(acceleration m/s^2, steering rad) towards ``speed`` along the route."""
        x, y, psi, v = state
        s, _ = self.route.frenet(x, y)
        tx, ty, _ = self.route.pose_at(float(s) + self.lookahead)
        steer = pure_pursuit_steering(math.atan2(ty - y, tx - x) - psi, self.lookahead)
        return float(np.clip(self.speed - v, -5.0, 3.0)), steer

    def compute_plan(self, inp: PlannerInput) -> PlannerOutput:
        dt, substeps = self.config.dt, self.config.substeps
        states, controls = [np.asarray(inp.robot_state, dtype=float)], []
        for _ in range(self.n):  # roll the bicycle model forward under its own controls
            u = self._control(states[-1])
            controls.append(u)
            states.append(np.array(bicycle_step(states[-1], u, dt, substeps)))
        states, controls = np.array(states), np.array(controls)
        times = inp.time_s + dt * np.arange(self.n + 1)
        k = self.k_b
        shared = Trajectory(times[:k + 1], states[:k + 1], controls[:k])
        branch = Trajectory(times[k:], states[k:], controls[k:])
        hypotheses = HYPOTHESES_3WAY[:len(inp.belief)]  # ("straight", "left"[, "right"])
        plan = Plan(shared=shared, branches={h: branch for h in hypotheses})
        diag = PlannerDiagnostics(status="ok", branch_time_s=k * dt, k_b=k)
        return PlannerOutput(float(controls[0, 0]), float(controls[0, 1]), plan, diag)


register_planner("crawl", CrawlPlanner, overwrite=True)
