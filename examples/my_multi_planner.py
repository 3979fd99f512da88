"""Two plug-in planners for the scenes of several humans (``two-oncoming``, ``oncoming-crossing``).

Load them with ``--import my_multi_planner`` from the folder that holds this file::

    contingency list planners --import my_multi_planner
    contingency run --import my_multi_planner --scene two-oncoming --planner ttl-margin --goal straight,left \
        --driver worst-case --prior 0.5 --seed 0
    contingency run --import my_multi_planner --scene oncoming-crossing --planner creep --goal straight,left \
        --driver noisily-rational --prior 0.5 --execution receding --seed 0
    contingency table --config two-humans --quick --import my_multi_planner --planners max-ttl,ttl-margin

``ttl-margin`` is the nested contingency tree (every solver, both executions) with its own branch times:
each human's certified worst-case TTL at the start plus ``margin_s`` seconds (``planner_options`` give it:
``--set 'episode.planner_options.margin_s=0.5'``). ``creep`` returns no plan (receding execution only): it
follows the robot's route, slowing to a stop while a human is within ``stop_m`` metres. Frame: highway-env's
intersection frame (x right, y down); m, s, rad, m/s.
"""
from __future__ import annotations

import math

import numpy as np

from contingency.multi.planner import MultiHumanPlanner, MultiPlannerInput
from contingency.multi.registry import register_multi_planner
from contingency.planners.base import PlannerDiagnostics, PlannerOutput
from contingency.planners.baselines import pure_pursuit_steering
from contingency.planners.branching import MaxTTLAtStart
from contingency.road.geometry import IntersectionGeometry


class LaterThanTTL:
    """A human's branch time: its worst-case TTL at the episode start (counted down) plus ``margin_s`` s."""

    def __init__(self, oracle, margin_s: float) -> None:
        self.ttl, self.margin_s = MaxTTLAtStart(oracle), float(margin_s)

    def reset(self) -> None:
        self.ttl.reset()

    def branch_time_s(self, view) -> float:
        return self.ttl.branch_time_s(view) + self.margin_s


def ttl_margin(goals, predictors, oracles, config, margin_s: float = 0.2) -> MultiHumanPlanner:
    """The nested tree, each human branched margin_s seconds after its certified worst-case TTL."""
    if not (math.isfinite(margin_s) and margin_s >= 0.0):
        raise ValueError(f"margin_s must be a finite number >= 0 s, got {margin_s!r}")
    return MultiHumanPlanner("ttl-margin", goals, predictors, oracles, config,
                             policies=[LaterThanTTL(o, margin_s) for o in oracles])


class Creep:
    """Follow the robot's route at speed (m/s), slowing to a stop while a human is within stop_m metres."""

    returns_contingency_plan = False

    def __init__(self, config, speed: float = 4.0, stop_m: float = 20.0, lookahead_m: float = 4.0) -> None:
        self.config = config  # its dt: the control period
        self.speed, self.stop_m, self.lookahead = float(speed), float(stop_m), float(lookahead_m)
        self.route = IntersectionGeometry().robot_route()

    def plan(self, inp: MultiPlannerInput) -> PlannerOutput:
        x, y, psi, v = inp.robot_state
        near = float(np.min(np.hypot(inp.human_states[:, 0] - x, inp.human_states[:, 1] - y)))
        target = self.speed * min(1.0, max(0.0, near / self.stop_m - 0.5) * 2.0)
        s, _ = self.route.frenet(x, y)
        tx, ty, _ = self.route.pose_at(float(s) + self.lookahead)
        steer = pure_pursuit_steering(math.atan2(ty - y, tx - x) - psi, self.lookahead)
        return PlannerOutput(float(np.clip(target - v, -5.0, 3.0)), steer, None, PlannerDiagnostics(status="ok"))


register_multi_planner("ttl-margin", ttl_margin, overwrite=True,
                       description="the nested tree, each human branched margin_s after its certified worst-case TTL")
register_multi_planner("creep", lambda goals, predictors, oracles, config, **kw: Creep(config, **kw),
                       overwrite=True, returns_contingency_plan=False,
                       description="follow the robot's route, stopping while a human is near (no plan: receding only)")
