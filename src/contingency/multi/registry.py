"""Planners of several humans by name: the nested-tree planners (:data:`MULTI_PLANNERS`) and plug-ins.

A plug-in module calls ``register_multi_planner("my-planner", factory)``; the scenes of several humans then
accept ``--planner my-planner`` (``contingency run|table|sweep --import my_module``; sweep workers import the
module before their episodes). The episode calls ``factory(goals=..., predictors=..., oracles=...,
config=..., **options)``:

- ``goals``: per human its goal names (tuple of tuples); ``predictors``: per human a predictor
  (``predict(pose (3,), steps, dt) -> {goal: poses (steps+1, 3)}``, world frame, m and rad);
  ``oracles``: per human its TTL oracle (``branch_time_s(pose, belief)`` s, world frame);
  ``config``: the :class:`~contingency.planners.contingency.ContingencyConfig` of
  ``planner_options["config"]`` (its ``dt`` is the control period); ``options``: the other
  ``planner_options`` (checked against the factory's signature before any episode runs).
- It returns an object with ``plan(MultiPlannerInput) -> PlannerOutput`` (acceleration m/s^2, steering rad,
  finite; ``plan``: a :class:`~contingency.multi.planner.TreePlan` for commit execution, else ``None``) and
  optionally ``config`` (``dt``, ``substeps``: the control period). A new planner is built for every episode.

A factory can return a :class:`~contingency.multi.planner.MultiHumanPlanner` with its own branch-time
policy per human (``policies=``): the nested tree, its solvers and commit execution with other branch times.
Only the built-in TTL planners report ``guarantee_held`` (nothing else is certified).
"""
from __future__ import annotations

from typing import Any, Callable

from contingency.multi.scenes import MULTI_PLANNERS

__all__ = ["register_multi_planner", "available_multi_planners", "multi_planner_factory",
           "multi_planner_description", "multi_returns_contingency_plan"]

_REGISTRY: dict[str, Callable[..., Any]] = {}
_PLANS: dict[str, bool | None] = {}
_DESCRIPTIONS: dict[str, str] = {
    "safeguard-all": "never branch: one plan clear of every goal of every human",
    "heuristic": "branch on every human at the fixed heuristic time (0.3265 s)",
    "max-ttl": "branch on each human at its own certified worst-case TTL (at the start, counted down)",
    "adaptive-ttl": "branch on each human at its own worst-case TTL, re-queried every replan",
    "joint-branch": "one branch on every human at the largest of their max-ttl times (the ablation)",
}


def register_multi_planner(name: str, factory: Callable[..., Any], *, overwrite: bool = False,
                           returns_contingency_plan: bool | None = None, description: str | None = None) -> None:
    """Make ``factory`` (module docstring) available as planner ``name`` of the several-human scenes. The
    built-in names cannot be replaced; re-registering a plug-in name needs ``overwrite=True``.
    ``returns_contingency_plan``: whether its planners return a ``TreePlan`` (``False``: commit execution is
    refused up front); ``description``: one line for ``contingency list planners``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"planner name must be a non-empty string, got {name!r}")
    if name in MULTI_PLANNERS:
        raise ValueError(f"planner {name!r} is a built-in planner of several humans and cannot be replaced")
    if not callable(factory):
        raise ValueError(f"factory for planner {name!r} must be callable, got {factory!r}")
    if returns_contingency_plan is not None and not isinstance(returns_contingency_plan, bool):
        raise ValueError(f"returns_contingency_plan must be True, False or None, got {returns_contingency_plan!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"planner {name!r} is already registered (pass overwrite=True to replace it)")
    _REGISTRY[name] = factory
    _PLANS[name] = returns_contingency_plan
    doc = " ".join((getattr(factory, "__doc__", None) or "").strip().split("\n\n", 1)[0].split())
    _DESCRIPTIONS[name] = description or doc.replace("``", "")


def available_multi_planners() -> tuple[str, ...]:
    """The planner names of the several-human scenes: the built-in ones, then the plug-ins (sorted)."""
    return MULTI_PLANNERS + tuple(sorted(_REGISTRY))


def multi_planner_factory(name: str) -> Callable[..., Any] | None:
    """The plug-in factory registered as ``name``; ``None`` for a built-in name; ValueError if unknown."""
    if name in MULTI_PLANNERS:
        return None
    if name not in _REGISTRY:
        raise ValueError(f"unknown planner {name!r} for several humans; valid: {', '.join(available_multi_planners())}")
    return _REGISTRY[name]


def multi_planner_description(name: str) -> str:
    """One line about planner ``name`` of the several-human scenes ('' if none was given)."""
    return _DESCRIPTIONS.get(name, "")


def multi_returns_contingency_plan(name: str) -> bool | None:
    """Whether planner ``name`` returns a ``TreePlan``: the built-ins do; a plug-in as declared, else its
    factory's ``returns_contingency_plan`` attribute; ``None``: not declared (commit execution then needs
    the plan at run time)."""
    if multi_planner_factory(name) is None:
        return True
    declared = _PLANS.get(name)
    if declared is not None:
        return declared
    value = getattr(_REGISTRY[name], "returns_contingency_plan", None)
    return value if isinstance(value, bool) else None
