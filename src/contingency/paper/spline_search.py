"""``spline-search``: the reference's own planner (brute force over cubic splines, :mod:`contingency.paper.splines`)
as a plug-in.

Frame: the PAPER frame of :mod:`contingency.paper.scene` (x right, y up), m, s, rad; it plans in the
``paper`` scene only. Default predictions: the scene's reference predictions (:mod:`contingency.paper.prediction`).

Registered (public registry only): ``spline-search`` (keyword ``branch_policy``: "safeguard-all",
"heuristic" or "max-ttl") and, for sweeps, ``spline-search:<policy>`` for each policy.
"""
from __future__ import annotations

import math
import time
from typing import Any, Mapping

import numpy as np

from contingency.paper.prediction import PaperPredictor
from contingency.road.geometry import HYPOTHESES
from contingency.paper.scene import PAPER, PaperScene
from contingency.paper.splines import (SearchTable, SplineSearchConfig, build_search_table, contingency_search,
                                       single_spline_search)
from contingency.planners.base import Plan, Planner, PlannerDiagnostics, PlannerInput, PlannerOutput, Trajectory
from contingency.planners.registry import register_planner

__all__ = ["SplineSearchPlanner", "BRANCH_POLICIES"]

BRANCH_POLICIES = ("safeguard-all", "heuristic", "max-ttl", "max-ttl-exact")


# ------------------------------------------------------------------------------------ planner
_TABLES: dict = {}


def _trajectory(traj: np.ndarray, t0: float, dt: float) -> Trajectory:
    """A base Trajectory from spline waypoints (n, 4); controls = (acceleration, turn rate) between them."""
    n = len(traj)
    times = t0 + dt * np.arange(n)
    acc = np.diff(traj[:, 3]) / dt
    om = ((np.diff(traj[:, 2]) + np.pi) % (2 * np.pi) - np.pi) / dt
    return Trajectory(times, traj.copy(), np.column_stack([acc, om]))


class SplineSearchPlanner(Planner):
    """The reference's brute-force spline planner (see module docstring), paper frame.

    branch_policy: "safeguard-all" | "heuristic" | "max-ttl" | "max-ttl-exact" (max-ttl with the exact
    worst-case TTL as branch time); branch_time_s: the branch time (s) of
    the contingency policies (heuristic default 0.3265 s; max-ttl(-exact): required, e.g. from
    :func:`contingency.paper.prediction.paper_ttl_s`, or give ``oracle`` with ``branch_time_s(x_h, b)``);
    predictor: ``predict(x_h, steps, dt) -> {goal: poses}`` (default the scene's reference
    predictions at ``human_speed`` m/s). The belief inside the plan is the input belief (the prior).
    """

    returns_contingency_plan = True

    def __init__(self, branch_policy: str = "max-ttl", branch_time_s: float | None = None, oracle: Any = None,
                 predictor: Any = None, human_speed: float | None = None,
                 config: SplineSearchConfig | Mapping | None = None, scene: PaperScene = PAPER) -> None:
        if branch_policy not in BRANCH_POLICIES:
            raise ValueError(f"branch_policy must be one of {BRANCH_POLICIES}, got {branch_policy!r}")
        if isinstance(config, Mapping):
            config = SplineSearchConfig(**config)
        self.cfg = config or SplineSearchConfig()
        self.scene = scene
        self.policy = branch_policy
        if branch_policy == "heuristic" and branch_time_s is None:
            branch_time_s = scene.heuristic_branch_s
        if branch_time_s is not None:
            tb = float(branch_time_s)
            if not (tb > 0 and math.isfinite(tb)):
                raise ValueError(f"branch_time_s must be a finite time > 0 s, got {branch_time_s!r}")
        self.branch_time = branch_time_s
        self.oracle = oracle
        if branch_policy.startswith("max-ttl") and branch_time_s is None and oracle is None:
            raise ValueError(f"spline-search with branch_policy={branch_policy!r} needs branch_time_s= or oracle=")
        if predictor is None:
            predictor = PaperPredictor(0.01 if human_speed is None else human_speed, self.cfg.prediction_grid)
        self.predictor = predictor

    def name(self) -> str:
        return f"spline-search:{self.policy}"

    def k_b(self, inp: PlannerInput) -> int | None:
        """Branch waypoint (nearest to the branch time), None for safeguard-all."""
        if self.policy == "safeguard-all":
            return None
        tb = self.branch_time
        if tb is None:
            tb = float(self.oracle.branch_time_s(np.asarray(inp.human_state), np.asarray(inp.belief)))
        if not math.isfinite(tb):
            return None
        k = int(np.argmin(np.abs(self.scene.times - tb)))
        return int(np.clip(k, 1, self.scene.waypoints - 2))

    def compute_plan(self, inp: PlannerInput) -> PlannerOutput:
        sc, cfg = self.scene, self.cfg
        t0 = time.perf_counter()
        preds = self.predictor.predict(np.asarray(inp.human_state), sc.waypoints - 1, sc.dt)
        start = np.array(inp.robot_state, float)
        kb = self.k_b(inp)
        status = "ok"
        self.last_cache_hit = False
        if kb is None:
            traj = single_spline_search(start, sc.robot_goal, sc, cfg.safeguard_grid, True,
                                        [preds[g] for g in HYPOTHESES], cfg.reward_grid,
                                        cfg.heading_check == "wrapped")
            if traj is None:
                return self._brake(inp, "no feasible spline", t0)
            shared = _trajectory(traj, inp.time_s, sc.dt)
            tree = Plan(shared=shared, branches={g: _trajectory(traj[-1:], inp.time_s + sc.horizon_s, sc.dt)
                                                 for g in HYPOTHESES}, predictions=preds)
            tb = math.inf
        else:
            kb0, res = kb, None
            # no feasible shared segment at k_b (the spline family cannot drive a fast start for
            # 0.33 s: its tangent length v0 + chord makes short segments loop back): the next waypoint
            while res is None and kb <= sc.waypoints - 2:
                table = self._table(start, preds, kb)
                res = contingency_search(table, inp.belief, sc)
                kb += 0 if res is not None else 1
            if res is None:
                return self._brake(inp, "no feasible contingency plan", t0)
            shared = _trajectory(res["shared"], inp.time_s, sc.dt)
            tb = float(sc.times[kb])
            tree = Plan(shared=shared,
                        branches={g: _trajectory(res[g], inp.time_s + tb, sc.dt) for g in HYPOTHESES},
                        predictions=preds)
            status = f"ok ({table.candidates} shared candidates, {len(table.r_shared)} feasible)"
            if kb != kb0:
                status += f"; branch moved from waypoint {kb0} to {kb} (no feasible shared segment)"
        ms = (time.perf_counter() - t0) * 1e3
        a, w = shared.controls[0] if len(shared.controls) else (0.0, 0.0)
        return PlannerOutput(float(a), float(w), tree, PlannerDiagnostics(
            solve_ms=ms, status=status, success=True, branch_time_s=tb, k_b=len(shared.times_s) - 1))

    def _table(self, start: np.ndarray, preds: Mapping, kb: int) -> SearchTable:
        """The search table, cached per process (it does not depend on the belief)."""
        key = (tuple(np.round(start, 9)), kb, self.cfg, self.scene,
               tuple(np.asarray(preds[g]).round(9).tobytes() for g in HYPOTHESES))
        table = _TABLES.get(key)
        self.last_cache_hit = table is not None
        if table is None:
            table = build_search_table(start, preds, kb, self.cfg, self.scene)
            if len(_TABLES) > 64:
                _TABLES.clear()
            _TABLES[key] = table
        return table

    def _brake(self, inp: PlannerInput, status: str, t0: float) -> PlannerOutput:
        ms = (time.perf_counter() - t0) * 1e3
        return PlannerOutput(0.0, 0.0, None, PlannerDiagnostics(solve_ms=ms, status=status, success=False,
                                                                fallback="brake"))


def _factory(policy: str):
    def make(branch_time_s: float | None = None, oracle: Any = None, predictor: Any = None,
             human_speed: float | None = None, config: Any = None) -> SplineSearchPlanner:
        return SplineSearchPlanner(policy, branch_time_s, oracle, predictor, human_speed, config)
    make.__name__ = f"spline_search_{policy.replace('-', '_')}"
    return make


def _spline_search(branch_policy: str = "max-ttl", branch_time_s: float | None = None, oracle: Any = None,
                   predictor: Any = None, human_speed: float | None = None, config: Any = None) -> SplineSearchPlanner:
    return SplineSearchPlanner(branch_policy, branch_time_s, oracle, predictor, human_speed, config)


register_planner("spline-search", _spline_search, returns_contingency_plan=True,
                 description="the paper's brute-force spline search (paper scene; branch policy as an option)")
for _p in BRANCH_POLICIES:
    register_planner(f"spline-search:{_p}", _factory(_p), returns_contingency_plan=True,
                     description=f"the paper's spline search with the {_p} branch time (paper scene)")


def _paper_scene_only(**_kw: Any):
    raise ValueError("planner 'max-ttl-exact' is a row of the paper scene (scene = \"paper\"); in the highway "
                     "scene max-ttl's branch time is already the exact worst case")


# our optimiser with the exact worst-case TTL of the reference model as branch time (paper scene only:
# contingency.paper.protocol builds it; the registry entry makes the name known to sweeps and the CLI)
register_planner("max-ttl-exact", _paper_scene_only, returns_contingency_plan=True,
                 description="max-ttl with the exact worst case of the reference model (paper scene only)")
