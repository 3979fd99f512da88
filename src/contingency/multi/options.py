"""The several-human planner's options (``EpisodeConfig.planner_options`` of a scene of several humans):
its optimiser configuration and keywords, checked before any episode runs."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from contingency.episode.config import EpisodeConfig
from contingency.multi.planner import check_config
from contingency.planners import SET_CAPSULES, _as_config
from contingency.planners.contingency import ContingencyConfig

__all__ = ["planner_options"]


def planner_options(cfg: EpisodeConfig) -> tuple[ContingencyConfig, dict]:
    """The several-human planner's optimiser configuration and keywords from ``cfg.planner_options`` (``config``,
    ``branch_time_s``); checked before any episode runs (``check_planner``). ValueError naming the field."""
    opts = dict(cfg.planner_options)
    where = f"planner_options of planner {cfg.planner!r} (scene {cfg.scene!r})"
    try:
        config = _as_config(opts.pop("config", None))
        extra = {}
        if "branch_time_s" in opts:
            extra["branch_time_s"] = float(opts.pop("branch_time_s"))
            if not (np.isfinite(extra["branch_time_s"]) and extra["branch_time_s"] >= 0):
                raise ValueError(f"branch_time_s must be a finite number >= 0 s, got {extra['branch_time_s']}")
        if opts:
            raise ValueError(f"the several-human planners take config and branch_time_s, got {sorted(opts)}")
        if cfg.prediction == "set" and config.set_capsules == 0:  # the single-human planners' set defaults
            config = replace(config, set_capsules=SET_CAPSULES, margin_rate=0.0)
        check_config(config)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    return config, extra
