"""Planners for the closed-loop intersection: interface, registry, the contingency optimiser, baselines.

Registered names (``make_planner(name, **kw)``):

- ``safeguard-all``, ``heuristic``, ``max-ttl``, ``adaptive-ttl``: the contingency optimiser with each
  branch-time policy (:mod:`contingency.planners.branching`); the last two need ``oracle=`` (an object with
  ``branch_time_s(x_h, b)``, e.g. ``reach.scenarios.intersection.ttl_oracle(model)``).
  Common keywords: ``model`` (``reach``'s IntersectionModel: gives the human speed, and the predictor
  when ``prediction="boltzmann"`` or ``"set"``), ``prediction`` ("route" default | "boltzmann" | "set": the
  occupancy covers of every likely human, :class:`~contingency.human.occupancy.OccupancyPredictor`, with
  ``threshold`` the delta of ``U^t`` and ``config.set_capsules`` capsules per step: if unset, 2 and no
  lead-time margin, ``margin_rate = 0``), ``human_speed``
  (m/s, default ``model.speed`` or 6), ``config`` (:class:`ContingencyConfig` or a dict of its fields,
  e.g. ``{"horizon_steps": 25, "ipopt": {"print_level": 0}}``), ``predictor`` (any object with
  ``predict(x_h, steps, dt)``, instead of ``prediction``); ``heuristic`` also
  takes ``branch_time_s`` (default 0.3265).
- ``constant-speed``, ``stop-and-go``: rule-based baselines (:mod:`contingency.planners.baselines`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from contingency.planners.branching import (HEURISTIC_BRANCH_TIME_S, AdaptiveTTL, FixedBranchTime, MaxTTLAtStart,
                                            SafeguardAll)
from contingency.planners.base import Plan, Planner, PlannerDiagnostics, PlannerInput, PlannerOutput, Trajectory
from contingency.planners.baselines import ConstantSpeedPlanner, StopAndGoPlanner
from contingency.planners.contingency import ContingencyConfig, ContingencyPlanner, CostWeights
from contingency.planners.registry import available_planners, make_planner, register_planner
from contingency.human.occupancy import OccupancyPredictor
from contingency.human.prediction import BoltzmannDubinsPredictor, RouteFollowingPredictor

__all__ = [
    "Planner", "PlannerInput", "PlannerOutput", "PlannerDiagnostics", "Plan", "Trajectory",
    "make_planner", "register_planner", "available_planners",
    "ContingencyPlanner", "ContingencyConfig", "CostWeights", "ConstantSpeedPlanner", "StopAndGoPlanner",
]


SET_CAPSULES = 2  # capsules per hypothesis and step of prediction="set" when the config leaves it unset


def _predictor(model: Any, prediction: str, human_speed: float | None, config: ContingencyConfig,
               threshold: float = 0.27):
    speed = human_speed if human_speed is not None else float(getattr(model, "speed", 6.0) if model else 6.0)
    if prediction == "route":
        routes = config.geometry.human_routes_3way() if "right" in config.hypotheses else None  # three-way
        return RouteFollowingPredictor(speed, config.geometry, config.hypotheses, routes=routes)
    if prediction == "boltzmann":
        if model is None:
            raise ValueError('prediction="boltzmann" needs model= (reach.scenarios.intersection.build_model())')
        return BoltzmannDubinsPredictor(model, config.hypotheses)
    if prediction == "set":
        if model is None:
            raise ValueError('prediction="set" needs model= (reach.scenarios.intersection.build_model())')
        return OccupancyPredictor(model, config.hypotheses, threshold=threshold, capsules=config.set_capsules)
    raise ValueError(f"prediction must be 'route', 'boltzmann' or 'set', got {prediction!r}")


def _as_config(config: Any) -> ContingencyConfig:
    """A ContingencyConfig from None, a ContingencyConfig, or a JSON-able dict of its fields (sweeps)."""
    if config is None:
        return ContingencyConfig()
    if isinstance(config, ContingencyConfig):
        return config
    if isinstance(config, dict):
        kw = dict(config)
        if "weights" in kw and isinstance(kw["weights"], dict):
            kw["weights"] = CostWeights(**kw["weights"])
        if "ipopt" in kw and isinstance(kw["ipopt"], dict):
            kw["ipopt"] = tuple(sorted(kw["ipopt"].items()))
        if "hypotheses" in kw:
            kw["hypotheses"] = tuple(kw["hypotheses"])
        try:
            return ContingencyConfig(**kw)
        except TypeError as exc:
            raise ValueError(f"config: {exc}") from None
    raise ValueError(f"config must be a ContingencyConfig or a dict of its fields, got {type(config).__name__}")


def _contingency(policy, label: str, model, prediction, human_speed, config, predictor,
                 threshold: float = 0.27) -> ContingencyPlanner:
    config = _as_config(config)
    if prediction == "set" and config.set_capsules == 0:  # set form with its defaults: no lead-time margin (the
        # cover holds every likely human at every lead time; the fixed margin stays for motion between steps)
        config = replace(config, set_capsules=SET_CAPSULES, margin_rate=0.0)
    if predictor is None:
        predictor = _predictor(model, prediction, human_speed, config, threshold)
    return ContingencyPlanner(policy, predictor, config, label=label)


def _safeguard_all(model: Any = None, prediction: str = "route", human_speed: float | None = None,
                   config: ContingencyConfig | None = None, predictor: Any = None,
                  threshold: float = 0.27) -> ContingencyPlanner:
    return _contingency(SafeguardAll(), "safeguard-all", model, prediction, human_speed, config, predictor, threshold)


def _heuristic(model: Any = None, prediction: str = "route", human_speed: float | None = None,
               config: ContingencyConfig | None = None,
               branch_time_s: float = HEURISTIC_BRANCH_TIME_S, predictor: Any = None,
               threshold: float = 0.27) -> ContingencyPlanner:
    return _contingency(FixedBranchTime(branch_time_s), "heuristic", model, prediction, human_speed, config,
                        predictor, threshold)


def _max_ttl(oracle: Any = None, model: Any = None, prediction: str = "route", human_speed: float | None = None,
             config: ContingencyConfig | None = None, predictor: Any = None,
             threshold: float = 0.27) -> ContingencyPlanner:
    return _contingency(MaxTTLAtStart(oracle), "max-ttl", model, prediction, human_speed, config, predictor, threshold)


def _adaptive_ttl(oracle: Any = None, model: Any = None, prediction: str = "route",
                  human_speed: float | None = None, config: ContingencyConfig | None = None,
                  predictor: Any = None, threshold: float = 0.27) -> ContingencyPlanner:
    return _contingency(AdaptiveTTL(oracle), "adaptive-ttl", model, prediction, human_speed, config, predictor, threshold)


register_planner("safeguard-all", _safeguard_all, returns_contingency_plan=True,
                 description="contingency tree that never branches: safe against every goal to the horizon")
register_planner("heuristic", _heuristic, returns_contingency_plan=True,
                 description="contingency tree branching after 0.3265 s (the paper's heuristic baseline)")
register_planner("max-ttl", _max_ttl, returns_contingency_plan=True,
                 description="contingency tree branching at the worst-case TTL from the episode start, counted down")
register_planner("adaptive-ttl", _adaptive_ttl, returns_contingency_plan=True,
                 description="contingency tree branching at the worst-case TTL re-queried at every replan")
register_planner("constant-speed", ConstantSpeedPlanner,
                 description="hold a speed along the route, ignoring the human (no plan: receding execution only)")
register_planner("stop-and-go", StopAndGoPlanner,
                 description="stop before the junction until the human has cleared it (no plan: receding only)")
