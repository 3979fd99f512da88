"""The paper scene's plan library (``rti_cold = "library"``, :mod:`contingency.planners.contingency.library`):
Ipopt's cold plans of the Table I protocol's first plan (robot and human at their fixed starts, the prior as
the belief, the policy's branch time at that prior) on a grid of robot speed x human speed x prior that
avoids the table's own values (0.01, 1, 4 m/s; priors 0.2, 0.5, 0.8). Built once per process per
(policy, configuration changes, grid)."""
from __future__ import annotations

from typing import Any

import numpy as np

from contingency.episode.config import EpisodeConfig
from contingency.paper.protocol import _branch_time, _planner
from contingency.paper.scene import PAPER, to_highway_frame
from contingency.planners.base import PlannerInput
from contingency.planners.contingency.library import PlanLibrary, build_plan_library

__all__ = ["DEFAULT_GRID", "paper_plan_library"]

#: robot speeds, human speeds (m/s), priors of hypothesis 0: away from the table's (0.01, 1, 4) and (0.2, 0.5, 0.8)
#: (the coarser {0, 2, 3, 5} x {0.25, 2, 3, 5} grid: 20 entries, worst cost gaps +40-54 %, medians 7-12 ms)
DEFAULT_GRID = ((0.0, 1.5, 2.5, 3.5, 4.5), (0.25, 1.5, 2.5, 3.5, 5.0), (0.35, 0.65))  # human speed must be > 0

_LIBRARIES: dict = {}


def _case(policy: str, config: dict, rv: float, hv: float, prior: float) -> tuple[Any, PlannerInput]:
    """(planner, input) of the protocol's first plan at this grid point (as paper_planner_bench plans it)."""
    cfg = EpisodeConfig(scene="paper", planner=policy, prior=prior, driver="path-follower", robot_speed=rv,
                        human_speed=hv, execution="commit")
    planner, frame = _planner(cfg, hv, _branch_time(cfg, {}), {"config": dict(config)})
    start = np.array([*PAPER.robot_start, rv])
    h0 = np.asarray(PAPER.human_start, float)
    b = np.array([prior, 1 - prior])
    if frame != "highway":
        raise ValueError(f"paper_plan_library: policy {policy!r} is not one of our optimiser's")
    return planner, PlannerInput(0.0, to_highway_frame(start[None])[0], to_highway_frame(h0[None]), b)


def paper_plan_library(policy: str, config: dict | None = None, grid: tuple = DEFAULT_GRID) -> PlanLibrary:
    """The plan library of our optimiser under branch policy ``policy`` ("safeguard-all", "heuristic",
    "max-ttl", "max-ttl-exact") with ContingencyConfig changes ``config`` (those of the planners it will
    serve: the same NLP) on ``grid`` = (robot speeds, human speeds, priors); cached per process."""
    config = dict(config or {})
    speeds_r, speeds_h, priors = (tuple(float(v) for v in g) for g in grid)
    if not (speeds_r and speeds_h and priors):
        raise ValueError(f"paper_plan_library: grid must have robot speeds, human speeds and priors, got {grid!r}")
    if any(not 0.0 < q < 1.0 for q in priors):
        raise ValueError(f"paper_plan_library: grid priors must be in (0, 1), got {priors!r}")
    key = (policy, tuple(sorted((k, repr(v)) for k, v in config.items())), speeds_r, speeds_h, priors)
    lib = _LIBRARIES.get(key)
    if lib is None:
        lib = _LIBRARIES[key] = build_plan_library(
            _case(policy, config, rv, hv, q) for rv in speeds_r for hv in speeds_h for q in priors)
    return lib
