"""Episode set-up: the TTL oracle (one per model and settings, per process), the planner built by name,
and the belief handed to planners."""
from __future__ import annotations

import inspect
import math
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
from contingency.multi.options import planner_options
from contingency.planners.branching import FixedBranchTime
from contingency.human.model import load_human_model
from reach.exact import FrontierBudgetExceeded, exact_ttl_steps

__all__ = ["get_oracle", "build_planner", "check_planner", "planner_belief", "BELIEF_EPS", "episode_model",
           "admissible_of", "oracle_options", "true_goal_ttl_s", "bounded_answers"]

# ---- the TTL oracle (built once per model and settings, per process) -------------------------------------
_ORACLES: dict = {}


def get_oracle(model, **kw: Any):
    """``reach``'s TTL oracle for ``model`` (cached per process by model identity and keyword arguments)."""
    key = (id(model), tuple(sorted(kw.items())))
    if key not in _ORACLES:
        _ORACLES[key] = (model, ttl_oracle(model, **kw))
    return _ORACLES[key][1]


def episode_model(cfg: EpisodeConfig):
    """The ``reach`` human model of an episode: the ``highway`` preset (``highway-3way`` for three goals) at
    ``cfg.human_speed``, its ``U^t`` evaluated where ``cfg.admissible`` says (None: the preset's)."""

    preset = "highway" if len(cfg.goals) == 2 else "highway-3way"
    return load_human_model(cfg.human_speed, preset=preset, controls_at=cfg.admissible)


NODE_ORACLE_MAX_NODES = 200_000
"""``admissible="node"`` reproduces the earlier analysis: the exact search up to this many frontier states
before the oracle's bound takes over (the preset's set uses the oracle's own, smaller budget)."""


def oracle_options(cfg: EpisodeConfig) -> dict:
    """Keyword arguments of the episode's TTL oracle beyond threshold and confidence."""
    return {"max_nodes": NODE_ORACLE_MAX_NODES} if cfg.admissible == "node" else {}


def admissible_of(model) -> str | None:
    """Where the model's ``U^t`` evaluates the likelihood ("state" | "node"; None: not a reach model)."""
    return getattr(getattr(model, "config", None), "controls_at", None)


TRUE_GOAL_MAX_NODES = 200_000
"""Frontier budget of the exact search behind ``ttl_true_goal_s`` (the TTL oracle's default)."""
_TRUE_GOAL_TTL: dict = {}


def true_goal_ttl_s(model, x_h, b0, goal_index: int, *, threshold: float = 0.27,
                    confidence: float = 0.9) -> tuple[float | None, bool | None]:
    """(exact worst-case TTL (s) of the true goal from the episode's start, whether the exact search
    finished): the TTL is ``inf`` where it is not learnt within the horizon and None where the search did
    not finish within :data:`TRUE_GOAL_MAX_NODES` frontier states. Its own exact search of the true goal
    (``reach.exact_ttl_steps``, the belief read as the TTL oracle reads it; cached per process), so the
    number does not depend on the oracle's budget (the oracle may answer branch times with a bound).
    (None, None) for a model without the ``reach`` analysis."""
    if not callable(getattr(model, "query", None)):
        return None, None
    b = np.asarray(b0, dtype=float)
    if b[int(goal_index)] <= 0.0:
        return math.inf, True  # a true goal of belief 0 is never learnt
    bb = np.where(b <= 0.0, 1e-300, b)  # unclipped (exact in log-odds), as the oracle reads a belief
    z = np.asarray(model.joint_state(np.asarray(x_h, dtype=float), bb / bb.sum()), dtype=float)
    key = (id(model), z.tobytes(), int(goal_index), float(threshold), float(confidence))
    hit = _TRUE_GOAL_TTL.get(key)
    if hit is None or hit[0] is not model:
        q = model.query(int(goal_index), "max", float(threshold), float(confidence))
        try:
            k = int(exact_ttl_steps(model.system, q, z, int(model.config.steps), float(model.config.tol),
                                    max_nodes=TRUE_GOAL_MAX_NODES, witness_expansions=0)[0])
            out = (math.inf if k < 0 else k * float(model.dt), True)
        except FrontierBudgetExceeded:
            out = (None, False)
        if len(_TRUE_GOAL_TTL) > 256:
            _TRUE_GOAL_TTL.clear()
        _TRUE_GOAL_TTL[key] = hit = (model, out)
    return hit[1]


def bounded_answers(oracle_box: list) -> int | None:
    """The oracle's count of branch-time answers that were bounds, not exact values (None: no oracle, or
    one that does not count them)."""
    n = getattr(oracle_box[0], "bounded_answers", None) if oracle_box[0] is not None else None
    return None if n is None else int(n)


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
    if cfg.prediction == "set":  # the occupancy covers of every likely human
        if "prediction" not in params:
            raise ValueError(f"planner {cfg.planner!r} does not take set predictions (prediction='set' is for the "
                             "built-in contingency planners, whose factories take prediction=)")
        kw["prediction"] = "set"
        if "threshold" in params:
            kw["threshold"] = cfg.threshold
        if "model" in params:
            kw["model"] = model
    if "oracle" in params and "oracle" not in kw:
        kw["oracle"] = oracle_factory()
    if "model" in params and "model" not in kw and not takes_kwargs:
        kw["model"] = model
    checked = _CHECKED.pop(cfg.planner, None)  # built by check_planner with the same keywords: not twice
    planner = checked[1] if checked is not None and checked[0] == kw else make_planner(cfg.planner, **kw)
    if cfg.execution == "commit" and getattr(planner, "returns_contingency_plan", None) is False:
        raise ValueError(COMMIT_NEEDS_PLAN.format(name=cfg.planner))
    return planner


def check_planner(cfg: EpisodeConfig) -> None:
    """Before any episode runs: ``cfg.planner_options`` bind to the planner factory's keywords (a
    built-in contingency planner's ``config`` builds, ``prediction`` is known), and a plug-in factory
    called with them returns a :class:`~contingency.planners.base.Planner` (if it fails for want of
    the model or oracle, the episode reports that). ValueError naming ``planner_options``."""
    if cfg.n_humans > 1:  # the several-human scenes: their planners' options (names: EpisodeConfig's MULTI_PLANNERS)
        planner_options(cfg)
        return
    factory = _REGISTRY.get(cfg.planner)
    if factory is None or cfg.scene != "highway":  # unknown names are refused elsewhere; the paper scene checks
        return  # its own planners (contingency.paper)
    where = f"planner_options of planner {cfg.planner!r}"
    kw = dict(cfg.planner_options)
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        return
    params = sig.parameters
    if cfg.prediction == "set" and "prediction" not in params:
        raise ValueError(f"planner {cfg.planner!r} does not take set predictions (prediction='set' is for the "
                         "built-in contingency planners, whose factories take prediction=)")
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
        if kw.get("prediction", "route") not in ("route", "boltzmann", "set"):
            raise ValueError(f"{where}: prediction must be 'route', 'boltzmann' or 'set', got {kw['prediction']!r}")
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
    if cfg.execution == "commit" and getattr(obj, "returns_contingency_plan", None) is False:
        raise ValueError(COMMIT_NEEDS_PLAN.format(name=cfg.planner))
    if "oracle" not in params and "model" not in params:  # the episode gets this very (unused) planner
        _CHECKED.clear()
        _CHECKED[cfg.planner] = (kw, obj)


_CHECKED: dict = {}  # planner name -> (factory keywords, the planner check_planner built with them)


BELIEF_EPS = 1e-9


def planner_belief(b: np.ndarray) -> np.ndarray:
    """The belief handed to planners: clipped to [BELIEF_EPS, 1 - BELIEF_EPS] and renormalised.

    Bayes updates with a zero-probability action saturate a float belief at exactly 0/1; the TTL
    oracle (log-odds coordinates) rejects that, and 1e-9 changes no planner's weighting.
    """
    return clip_belief(b, BELIEF_EPS)
