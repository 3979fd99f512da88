"""Episode set-up: the TTL oracle (one per model and settings, per process), the planner built by name,
and the belief handed to planners."""
from __future__ import annotations

import inspect
from typing import Any

import numpy as np
from reach.learners import clip_belief
from reach.scenarios.intersection import ttl_oracle

from contingency.episode.config import EpisodeConfig
from contingency.planners.registry import (_REGISTRY, COMMIT_NEEDS_PLAN, available_planners, check_execution,
                                          make_planner)
from contingency import interrupts
from contingency.planners.base import Planner
from contingency.planners import _as_config
from contingency.planners.branching import FixedBranchTime

__all__ = ["get_oracle", "build_planner", "check_planner", "planner_belief", "BELIEF_EPS"]

# ---- the TTL oracle (built once per model and settings, per process) -------------------------------------
_ORACLES: dict = {}


def get_oracle(model, **kw: Any):
    """``reach``'s TTL oracle for ``model`` (cached per process by model identity and keyword arguments)."""
    key = (id(model), tuple(sorted(kw.items())))
    if key not in _ORACLES:
        _ORACLES[key] = (model, ttl_oracle(model, **kw))
    return _ORACLES[key][1]


def build_planner(cfg: EpisodeConfig, model, oracle_factory):
    """``make_planner(cfg.planner, **options)``, adding ``oracle``/``model`` if the factory takes them."""
    if cfg.planner not in available_planners():
        raise ValueError(f"unknown planner {cfg.planner!r}; valid planners: {', '.join(available_planners())}")
    check_execution(cfg.planner, cfg.execution)
    kw = dict(cfg.planner_options)
    try:
        params = inspect.signature(_REGISTRY[cfg.planner]).parameters
    except (TypeError, ValueError):
        params = {}
    takes_kwargs = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    if len(cfg.goals) != 2 and "config" in params:  # three-way: the tree gets one branch per goal
        c = kw.get("config") or {}
        if isinstance(c, dict) and "hypotheses" not in c:
            kw["config"] = {**c, "hypotheses": list(cfg.goals)}
    if "oracle" in params and "oracle" not in kw:
        kw["oracle"] = oracle_factory()
    if "model" in params and "model" not in kw and not takes_kwargs:
        kw["model"] = model
    planner = make_planner(cfg.planner, **kw)
    if cfg.execution == "commit" and getattr(planner, "returns_contingency_plan", None) is False:
        raise ValueError(COMMIT_NEEDS_PLAN.format(name=cfg.planner))
    return planner


def check_planner(cfg: EpisodeConfig) -> None:
    """Before any episode runs: ``cfg.planner_options`` bind to the planner factory's keywords (a
    built-in contingency planner's ``config`` builds, ``prediction`` is known), and a plug-in factory
    called with them returns a :class:`~contingency.planners.base.Planner` (if it fails for want of
    the model or oracle, the episode reports that). ValueError naming ``planner_options``."""
    factory = _REGISTRY.get(cfg.planner)
    if factory is None or cfg.scene == "paper":  # unknown names are refused elsewhere; the paper scene checks its own
        return
    where = f"planner_options of planner {cfg.planner!r}"
    kw = dict(cfg.planner_options)
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        return
    params = sig.parameters
    for name in ("oracle", "model"):
        if name in params and name not in kw:
            kw[name] = None
    try:
        sig.bind(**kw)
    except TypeError as exc:
        raise ValueError(f"{where}: {exc}; accepted keywords: {', '.join(params) or 'none'}") from None
    builtin = getattr(factory, "__module__", "") == "contingency.planners"
    if builtin:
        if kw.get("config") is not None:
            c = kw["config"]
            if len(cfg.goals) != 2 and isinstance(c, dict) and "hypotheses" not in c:
                c = {**c, "hypotheses": list(cfg.goals)}
            try:
                _as_config(c)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{where}: {exc}") from None
        if kw.get("prediction", "route") not in ("route", "boltzmann"):
            raise ValueError(f"{where}: prediction must be 'route' or 'boltzmann', got {kw['prediction']!r}")
        if "branch_time_s" in kw:
            try:
                FixedBranchTime(kw["branch_time_s"])
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{where}: branch_time_s: {exc}") from None
        return
    try:  # a plug-in: build it once (cheap for a rule-based planner) to see what the factory returns
        with interrupts.running():
            obj = factory(**kw)
    except KeyboardInterrupt:
        raise
    except BaseException:  # noqa: BLE001 - it may need the real model/oracle: the episode will report it
        return
    if not isinstance(obj, Planner):
        raise ValueError(f"planner {cfg.planner!r}: its factory returned {type(obj).__name__}, not a Planner "
                         f"(subclass contingency.planners.base.Planner)")


BELIEF_EPS = 1e-9


def planner_belief(b: np.ndarray) -> np.ndarray:
    """The belief handed to planners: clipped to [BELIEF_EPS, 1 - BELIEF_EPS] and renormalised.

    Bayes updates with a zero-probability action saturate a float belief at exactly 0/1; the TTL
    oracle (log-odds coordinates) rejects that, and 1e-9 changes no planner's weighting.
    """
    return clip_belief(b, BELIEF_EPS)
