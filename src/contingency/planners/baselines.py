"""Simple baseline planners; ``constant-speed`` doubles as the documented plug-in example.

Plugging in a planner (this is the whole of it, 18 lines; the test suite executes it verbatim)::

    class ConstantSpeedPlanner(Planner):
        '''Hold ``speed`` (m/s) along the robot's left-turn route, ignoring the human.'''

        def __init__(self, speed: float = 6.0, gain: float = 1.0, lookahead: float = 4.0) -> None:
            self.speed, self.gain, self.lookahead = speed, gain, lookahead
            self.route = IntersectionGeometry().robot_route()

        def name(self) -> str:
            return "constant-speed"

        def compute_plan(self, inp: PlannerInput) -> PlannerOutput:
            x, y, psi, v = inp.robot_state
            s, _ = self.route.frenet(x, y)
            tx, ty, _ = self.route.pose_at(float(s) + self.lookahead)   # pure pursuit target
            alpha = np.arctan2(ty - y, tx - x) - psi
            steer = pure_pursuit_steering(alpha, self.lookahead)
            return PlannerOutput(self.gain * (self.speed - v), steer, None, PlannerDiagnostics())

    register_planner("constant-speed", ConstantSpeedPlanner)

after which ``make_planner("constant-speed", speed=5.0)`` and the sweeps (``--planner constant-speed``)
use it. Controls are (acceleration m/s^2, steering rad) for highway-env's kinematic bicycle.
"""

from __future__ import annotations

import math

import numpy as np

from contingency.road.geometry import IntersectionGeometry
from contingency.road.footprints import VEHICLE_LENGTH
from contingency.planners.base import Planner, PlannerDiagnostics, PlannerInput, PlannerOutput

STEER_LIMIT = math.pi / 4  # [rad] highway-env's ContinuousAction steering range


def pure_pursuit_steering(alpha: float, lookahead: float, length: float = VEHICLE_LENGTH) -> float:
    """Steering (rad) of the bicycle whose centre-of-gravity path has curvature 2 sin(alpha) / lookahead:
    yaw rate v sin(beta) / (L/2) = v kappa  =>  beta = asin(kappa L / 2), delta = atan(2 tan beta)."""
    kappa = 2.0 * math.sin(alpha) / lookahead
    beta = math.asin(max(-1.0, min(1.0, kappa * length / 2.0)))
    return float(np.clip(math.atan(2.0 * math.tan(beta)), -STEER_LIMIT, STEER_LIMIT))


class ConstantSpeedPlanner(Planner):
    """Hold ``speed`` (m/s) along the robot's left-turn route, ignoring the human (an unsafe baseline).

    Acceleration = gain (1/s) x speed error, clipped to [a_min, a_max]; steering by pure pursuit of the
    route point ``lookahead`` metres ahead.
    """

    def __init__(self, speed: float = 6.0, gain: float = 1.0, lookahead: float = 4.0,
                 a_min: float = -5.0, a_max: float = 3.0) -> None:
        for nm, val, lo, hi in (("speed", speed, 0.0, 40.0), ("gain", gain, 1e-6, 100.0),
                                ("lookahead", lookahead, 0.5, 100.0)):
            if not (np.isfinite(val) and lo <= val <= hi):
                raise ValueError(f"{nm} must be in [{lo}, {hi}], got {val!r}")
        if not a_min < 0 < a_max:
            raise ValueError(f"need a_min < 0 < a_max, got {a_min!r}, {a_max!r}")
        self.speed, self.gain, self.lookahead, self.a_min, self.a_max = speed, gain, lookahead, a_min, a_max
        self.route = IntersectionGeometry().robot_route()

    def name(self) -> str:
        return "constant-speed"

    def _steer(self, inp: PlannerInput) -> float:
        x, y, psi, _ = inp.robot_state
        s, _ = self.route.frenet(x, y)
        tx, ty, _ = self.route.pose_at(float(s) + self.lookahead)
        return pure_pursuit_steering(math.atan2(ty - y, tx - x) - psi, self.lookahead)

    def compute_plan(self, inp: PlannerInput) -> PlannerOutput:
        a = float(np.clip(self.gain * (self.speed - inp.robot_state[3]), self.a_min, self.a_max))
        return PlannerOutput(a, self._steer(inp), None, PlannerDiagnostics(status="ok", branch_time_s=0.0))


class StopAndGoPlanner(ConstantSpeedPlanner):
    """Constant speed, but brake to a stop before the stop line until the human has cleared the
    conflict zone (its distance to the robot route's conflict point is growing and > ``clear_m``),
    whatever its goal: a conservative rule-based baseline."""

    def __init__(self, speed: float = 6.0, clear_m: float = 8.0, stop_s: float = 96.0, **kw) -> None:
        super().__init__(speed, **kw)
        self.clear_m, self.stop_s = float(clear_m), float(stop_s)  # stop_s: route arc length of the stop
        self.conflict = np.array(IntersectionGeometry().conflict_point())

    def name(self) -> str:
        return "stop-and-go"

    def compute_plan(self, inp: PlannerInput) -> PlannerOutput:
        x, y, _, v = inp.robot_state
        s, _ = self.route.frenet(x, y)
        hist = inp.human_history
        d_now = float(np.hypot(*(hist[-1, :2] - self.conflict)))
        leaving = len(hist) >= 2 and d_now > float(np.hypot(*(hist[-2, :2] - self.conflict)))
        gap = self.stop_s - float(s)
        if (leaving and d_now > self.clear_m) or gap < 0:
            return super().compute_plan(inp)
        a = -v * v / (2 * gap) if gap > 0.5 else self.a_min  # uniform deceleration to the stop line
        a = float(np.clip(a if v > 0 else 0.0, self.a_min, self.a_max))
        return PlannerOutput(a, self._steer(inp), None, PlannerDiagnostics(status="waiting", branch_time_s=0.0))
