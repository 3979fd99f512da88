"""The several-human planner's options (``EpisodeConfig.planner_options`` of a scene of several humans):
its optimiser configuration and keywords, checked before any episode runs."""
from __future__ import annotations

import inspect
from dataclasses import replace
from typing import Any, Callable


from contingency.episode.config import EpisodeConfig
from contingency.multi.planner import check_config
from contingency.multi.registry import multi_planner_factory
from contingency.planners import SET_CAPSULES, _as_config
from contingency.planners.contingency import ContingencyConfig

__all__ = ["planner_options", "PLUGIN_ARGUMENTS"]

PLUGIN_ARGUMENTS = ("goals", "predictors", "oracles", "config")  # what the episode passes every plug-in factory


def planner_options(cfg: EpisodeConfig) -> tuple[ContingencyConfig, dict]:
    """The several-human planner's optimiser configuration and keywords from ``cfg.planner_options``: ``config``
    for every planner; ``branch_time_s`` for the built-in ones, a plug-in factory's own keywords for it (bound
    to its signature); checked before any episode runs (``check_planner``). ValueError naming the field."""
    opts = dict(cfg.planner_options)
    where = f"planner_options of planner {cfg.planner!r} (scene {cfg.scene!r})"
    try:
        factory = multi_planner_factory(cfg.planner)
        config = _as_config(opts.pop("config", None))
        extra = _builtin_options(opts) if factory is None else _plugin_options(factory, opts)
        if cfg.prediction == "set" and config.set_capsules == 0:  # the single-human planners' set defaults
            config = replace(config, set_capsules=SET_CAPSULES, margin_rate=0.0)
        check_config(config)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    return config, extra


def _builtin_options(opts: dict) -> dict:
    extra = {}
    if "branch_time_s" in opts:
        extra["branch_time_s"] = float(opts.pop("branch_time_s"))
        if not extra["branch_time_s"] >= 0:  # (NaN fails too)
            raise ValueError(f"branch_time_s must be >= 0 s (inf allowed: never branch), got {extra['branch_time_s']}")
    if opts:
        raise ValueError(f"the several-human planners take config and branch_time_s, got {sorted(opts)}")
    return extra


def _plugin_options(factory: Callable[..., Any], opts: dict) -> dict:
    """``opts`` if they bind, with the episode's arguments, to the plug-in factory's signature."""
    clash = sorted(set(opts) & set(PLUGIN_ARGUMENTS))
    if clash:
        raise ValueError(f"{clash} are passed by the episode, not planner_options")
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):  # no signature to check against: the call decides
        return opts
    try:
        sig.bind(**dict.fromkeys(PLUGIN_ARGUMENTS), **opts)
    except TypeError as exc:
        raise ValueError(f"{exc}; the factory's keywords: {', '.join(sig.parameters) or 'none'} (the episode passes "
                         f"{', '.join(PLUGIN_ARGUMENTS)})") from None
    return opts
