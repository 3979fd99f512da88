"""``spline-search``: the reference's own planner (brute force over cubic splines) as a plug-in.

A specification-level reimplementation of the planner behind the paper's Table I (see
``shared/reference-setups.md``, "Table I protocol"), vectorised with NumPy. Frame: the PAPER frame of
:mod:`contingency.paper.scene` (x right, y up), m, s, rad; it plans in the ``paper`` scene only.

Spline (start (x0, y0, th0, v0) -> end (xg, yg, thg, vg) over ``T`` s, ``n`` waypoints): a cubic
Hermite curve in x and y over p in [0, 1] with both tangent lengths f = v0 + |end - start|, and a cubic
time law p(t/T) with p(0) = 0, p(1) = 1, dp/dt = v0/f at 0 and vg/f at T. Speed v = |dP/dp| dp/dt,
turn rate omega = curvature x v, heading = atan2(dy/dp, dx/dp). Positions are clamped to the world.
Feasible: max v <= v_max (6 m/s), max |omega| <= omega_max (1 rad/s), also for the heading change
between waypoints / dt (the reference's finite-difference check; ``heading_check="unwrapped"``: as the
reference computes it, on the raw atan2 headings). All checks are at the waypoints only, as the
reference's: a 3-waypoint shared segment may cover more than v_max x its time.

Rewards (summed over waypoints): the obstacle term (minus the depth inside the padded corner blocks
and the two penalty regions), the goal term 1 - |p - goal| and -100 per waypoint at which the centre
distance to a prediction at the same time minus 2 x 1.2 m is <= 0. End points inside an obstacle are
skipped. ``reward_grid=N``: the obstacle and goal terms bilinearly interpolated from their values at the
nodes of an N x N grid over the world (the reference's ``eval_u`` on its grid; 0 = exact).

- ``safeguard-all``: one spline over the whole horizon, end points on a 15 x 15 grid over the world,
  end heading = the goal's, end speed 0.01, goal term on every waypoint, collisions with both
  predictions.
- contingency (``heuristic``, ``max-ttl``): the branch time is snapped to the nearest waypoint k_b;
  the shared segment (waypoints 0..k_b) ends on a grid x(n) x y(n) x 20 headings x v in
  {0.01, 1.01, ..., 5.01} (:func:`shared_end_states`: the reference's grid over the world with its
  periodic heading axis, ``shared_anchor="world"``, or the same spacings anchored at the start pose,
  ``"start"``; infeasible ones dropped) and is checked against both predictions; from each shared end
  state, per goal g, the branch (waypoints k_b..49) is searched over an n x n end-point grid, checked
  against g's prediction only; the plan maximises R_shared + sum_g b_g R_g with b = the prior. The goal
  term (``branch_goal_reward``): "all" = on every waypoint of the shared segment and of the branch
  (the reference's commit 23bdb1d), the branch chosen by its own total; "last2" = on the branch's last 2
  waypoints, inside the branch's own choice; "outer-last2" = the reference's "NEWCOSTFUN" (commit
  63288ba, its Table I data): the branch is chosen on obstacles and collisions only (the first best end
  point in the grid's order, x slowest, y fastest, as the reference scans them) and the goal term on its
  last 2 waypoints enters the plan's total only. If no contingency plan is feasible at k_b, the branch
  moves to the next waypoint (recorded in the status; the reference would stop with an error).
  ``contingency table --scene paper`` runs the contingency rows on 30 x 30 grids with "outer-last2",
  as the reference did (``paper_table.toml``, ``row_config``).

Registered (public registry only): ``spline-search`` (keyword ``branch_policy``: "safeguard-all",
"heuristic" or "max-ttl") and, for sweeps, ``spline-search:<policy>`` for each policy.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from contingency.paper.scene import GOAL_NAMES, PAPER, PaperScene, obstacle_reward
from contingency.planners.base import Plan, Planner, PlannerDiagnostics, PlannerInput, PlannerOutput, Trajectory
from contingency.planners.registry import register_planner

__all__ = ["SplineSearchConfig", "SplineSearchPlanner", "spline", "feasible", "single_spline_search",
           "contingency_search", "shared_end_states", "Rewards", "BRANCH_POLICIES", "GOAL_REWARDS"]

BRANCH_POLICIES = ("safeguard-all", "heuristic", "max-ttl", "max-ttl-exact")
GOAL_REWARDS = ("all", "last2", "outer-last2")
COLLISION_REWARD = -100.0
END_SPEED = 0.01
_EPS = 1e-12


@dataclass(frozen=True)
class SplineSearchConfig:
    """Candidate grids and reward options (defaults = the reference's Table I set-up)."""

    safeguard_grid: int = 15  # end points per axis of the single-spline search
    branch_grid: int = 25  # end points per axis of each branch search
    shared_grid: int = 25  # shared-segment end points per axis
    shared_headings: int = 20
    shared_speeds: tuple = (0.01, 1.01, 2.01, 3.01, 4.01, 5.01)
    branch_goal_reward: str = "all"  # "all": goal term on every waypoint (repository commit 23bdb1d, and
    #                                  what reproduces Table I's max-TTL rows, see README) | "last2": branches'
    #                                  last 2 only | "outer-last2": the reference's "NEWCOSTFUN" (commit 63288ba)
    shared_anchor: str = "start"  # shared grid anchored at the start pose | "world" (linspace over the world)
    prediction_grid: int = 15  # grid of the human predictions (scene predictor)
    heading_check: str = "wrapped"  # finite-difference heading rate: "wrapped" | "unwrapped" (the reference's raw
    #                                 atan2 differences: a heading crossing +-pi is infeasible)
    reward_grid: int = 0  # 0: exact rewards | N >= 2: obstacle and goal terms bilinearly interpolated from an
    #                       N x N node grid over the world (the reference's eval_u on its g2d grid)
    reach_prefilter: bool = False  # drop shared end points farther than v_max x the shared time (NOT the
    #                                reference's: it checks the speed at the waypoints only, so a 3-waypoint
    #                                shared segment may cover more than v_max x its time; True = the old default)
    chunk_points: int = 2_000_000  # waypoints evaluated per NumPy chunk (memory bound)

    def __post_init__(self) -> None:
        for name in ("safeguard_grid", "branch_grid", "shared_grid", "shared_headings"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 2 <= v <= 200):
                raise ValueError(f"{name} must be an integer in [2, 200], got {v!r}")
        if self.shared_anchor not in ("start", "world"):
            raise ValueError(f"shared_anchor must be 'start' or 'world', got {self.shared_anchor!r}")
        if self.branch_goal_reward not in GOAL_REWARDS:
            raise ValueError(f"branch_goal_reward must be one of {GOAL_REWARDS}, got {self.branch_goal_reward!r}")
        if self.heading_check not in ("wrapped", "unwrapped"):
            raise ValueError(f"heading_check must be 'wrapped' or 'unwrapped', got {self.heading_check!r}")
        if not (isinstance(self.prediction_grid, int) and 2 <= self.prediction_grid <= 200):
            raise ValueError(f"prediction_grid must be an integer in [2, 200], got {self.prediction_grid!r}")
        if not (isinstance(self.reward_grid, int) and (self.reward_grid == 0 or 2 <= self.reward_grid <= 400)):
            raise ValueError(f"reward_grid must be 0 (exact rewards) or an integer in [2, 400], got {self.reward_grid!r}")
        if not isinstance(self.reach_prefilter, bool):
            raise ValueError(f"reach_prefilter must be true or false, got {self.reach_prefilter!r}")
        sp = tuple(float(v) for v in self.shared_speeds)
        if not sp or any(not (0.0 <= v <= 40.0) for v in sp):
            raise ValueError(f"shared_speeds must be speeds in [0, 40] m/s, got {self.shared_speeds!r}")
        object.__setattr__(self, "shared_speeds", sp)


# ------------------------------------------------------------------------------------ splines
def spline(start: np.ndarray, end: np.ndarray, T: float, n: int) -> dict[str, np.ndarray]:
    """Cubic splines from ``start`` (..., 4) to ``end`` (..., 4) [x, y, heading, speed] (broadcast),
    ``T`` s, ``n`` waypoints at times linspace(0, T, n). Returns arrays (..., n): x, y, v (m/s),
    omega (rad/s), th (rad)."""
    s = np.asarray(start, float)
    e = np.asarray(end, float)
    x0, y0, t0, v0 = (s[..., i][..., None] for i in range(4))
    xg, yg, tg, vg = (e[..., i][..., None] for i in range(4))
    f = v0 + np.hypot(xg - x0, yg - y0)
    f = np.maximum(f, _EPS)
    c1, c2 = f * np.cos(t0), f * np.sin(t0)
    a1 = f * np.cos(tg) - 2.0 * xg + c1 + 2.0 * x0
    b1 = 3.0 * xg - f * np.cos(tg) - 2.0 * c1 - 3.0 * x0
    a2 = f * np.sin(tg) - 2.0 * yg + c2 + 2.0 * y0
    b2 = 3.0 * yg - f * np.sin(tg) - 2.0 * c2 - 3.0 * y0
    c3 = T * v0 / f
    a3 = T * vg / f + c3 - 2.0
    b3 = 1.0 - a3 - c3
    tn = np.linspace(0.0, 1.0, n)
    p = ((a3 * tn + b3) * tn + c3) * tn
    pd = (3.0 * a3 * tn + 2.0 * b3) * tn + c3
    x = ((a1 * p + b1) * p + c1) * p + x0
    y = ((a2 * p + b2) * p + c2) * p + y0
    xd = (3.0 * a1 * p + 2.0 * b1) * p + c1
    yd = (3.0 * a2 * p + 2.0 * b2) * p + c2
    xdd = 6.0 * a1 * p + 2.0 * b1
    ydd = 6.0 * a2 * p + 2.0 * b2
    sp2 = np.maximum(xd * xd + yd * yd, _EPS)
    v = np.sqrt(sp2) * pd / T
    w = (xd * ydd - yd * xdd) / sp2 * pd / T
    return {"x": x, "y": y, "v": v, "omega": w, "th": np.arctan2(yd, xd)}


def feasible(sp: Mapping[str, np.ndarray], dt: float, v_max: float, omega_max: float,
             wrap: bool = True) -> np.ndarray:
    """(...,) bool: max v <= v_max, max |omega| <= omega_max and max |wrapped heading change| / dt
    <= omega_max (``wrap=False``: the raw difference of the atan2 headings, as the reference computes
    it, so that a heading crossing +-pi counts as a 2 pi jump)."""
    th = sp["th"]
    d = np.diff(th, axis=-1)
    dth = np.abs((d + np.pi) % (2 * np.pi) - np.pi if wrap else d) / dt
    ok = (np.max(sp["v"], axis=-1) <= v_max) & (np.max(np.abs(sp["omega"]), axis=-1) <= omega_max)
    if th.shape[-1] > 1:
        ok &= np.max(dth, axis=-1) <= omega_max
    return ok


def _clamp(sp: dict, scene: PaperScene) -> dict:
    w = scene.world
    sp["x"] = np.clip(sp["x"], -w, w)
    sp["y"] = np.clip(sp["y"], -w, w)
    return sp


def _collisions(x: np.ndarray, y: np.ndarray, pred: np.ndarray, scene: PaperScene) -> np.ndarray:
    """-100 per waypoint where centre distance - 2 r <= 0 (pred (n, >=2) aligned with the last axis)."""
    d = np.hypot(x - pred[:, 0], y - pred[:, 1]) - 2.0 * scene.circle_radius
    return np.sum(np.where(d <= 0.0, COLLISION_REWARD, 0.0), axis=-1)


def _goal_term(x: np.ndarray, y: np.ndarray, goal: tuple, last: int | None, rewards: "Rewards | None" = None) -> np.ndarray:
    g = (1.0 - np.hypot(x - goal[0], y - goal[1])) if rewards is None else rewards.goal(x, y, goal)
    return np.sum(g if last is None else g[..., -last:], axis=-1)


class Rewards:
    """The obstacle and goal terms at points: exact (``grid=0``) or, as the reference's ``eval_u``,
    bilinearly interpolated from their values at the nodes of a ``grid`` x ``grid`` grid over the world
    (an obstacle's penalty then leaks up to one node spacing onto the road, and the goal cone's tip is
    flattened)."""

    def __init__(self, grid: int = 0, robot: bool = True, scene: PaperScene = PAPER) -> None:
        self.grid, self.robot, self.scene = int(grid), robot, scene
        self._goal_nodes: dict = {}
        if self.grid:
            self.ax = np.linspace(-scene.world, scene.world, self.grid)
            X, Y = np.meshgrid(self.ax, self.ax, indexing="ij")
            self.X, self.Y = X, Y
            self._obs_nodes = obstacle_reward(X, Y, robot, scene)

    def _interp(self, nodes: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        w, n = self.scene.world, self.grid
        h = 2 * w / (n - 1)
        fx = (np.clip(x, -w, w) + w) / h
        fy = (np.clip(y, -w, w) + w) / h
        i = np.clip(np.floor(fx).astype(np.int64), 0, n - 2)
        j = np.clip(np.floor(fy).astype(np.int64), 0, n - 2)
        tx, ty = fx - i, fy - j
        return ((1 - tx) * (1 - ty) * nodes[i, j] + tx * (1 - ty) * nodes[i + 1, j]
                + (1 - tx) * ty * nodes[i, j + 1] + tx * ty * nodes[i + 1, j + 1])

    def obstacle(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        if not self.grid:
            return obstacle_reward(x, y, self.robot, self.scene)
        return self._interp(self._obs_nodes, np.asarray(x, float), np.asarray(y, float))

    def goal(self, x: np.ndarray, y: np.ndarray, goal: tuple) -> np.ndarray:
        """1 - distance to ``goal`` (m)."""
        if not self.grid:
            return 1.0 - np.hypot(x - goal[0], y - goal[1])
        key = (float(goal[0]), float(goal[1]))
        if key not in self._goal_nodes:
            self._goal_nodes[key] = 1.0 - np.hypot(self.X - key[0], self.Y - key[1])
        return self._interp(self._goal_nodes[key], np.asarray(x, float), np.asarray(y, float))


def end_grid(n: int, scene: PaperScene = PAPER, robot: bool = True) -> np.ndarray:
    """(m, 2) end points of an n x n grid over the world, those inside an obstacle dropped."""
    ax = np.linspace(-scene.world, scene.world, n)
    X, Y = np.meshgrid(ax, ax, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel()], axis=-1)
    return pts[obstacle_reward(pts[:, 0], pts[:, 1], robot, scene) >= 0.0]


def _as_traj(sp: dict, idx: Any = ...) -> np.ndarray:
    return np.stack([sp["x"][idx], sp["y"][idx], sp["th"][idx], sp["v"][idx]], axis=-1)


def single_spline_search(start: np.ndarray, goal: tuple, scene: PaperScene = PAPER, grid: int = 15,
                         robot: bool = True, predictions: Any = (), reward_grid: int = 0,
                         wrap: bool = True) -> np.ndarray | None:
    """Best single spline over the horizon (see module docstring): (waypoints, 4) [x, y, th, v] or
    None if no end point is feasible. ``predictions``: poses (waypoints, >=2) to avoid;
    ``robot=False``: corner blocks only (the human's predictor); ``reward_grid``, ``wrap``: see
    :class:`SplineSearchConfig` (``reward_grid``, ``heading_check``)."""
    n, T = scene.waypoints, scene.horizon_s
    rw = Rewards(reward_grid, robot, scene)
    pts = end_grid(grid, scene, robot)
    ends = np.column_stack([pts, np.full(len(pts), goal[2]), np.full(len(pts), END_SPEED)])
    sp = _clamp(spline(np.asarray(start, float)[None], ends, T, n), scene)
    ok = feasible(sp, scene.dt, scene.v_max, scene.omega_max, wrap)
    if not np.any(ok):
        return None
    r = np.sum(rw.obstacle(sp["x"], sp["y"]), axis=-1) + _goal_term(sp["x"], sp["y"], goal, None, rw)
    for pred in predictions:
        r = r + _collisions(sp["x"], sp["y"], np.asarray(pred), scene)
    r = np.where(ok, r, -np.inf)
    return _as_traj(sp, int(np.argmax(r)))


@dataclass
class SearchTable:
    """Per feasible shared candidate: its reward and, per goal, the best branch's reward and index
    (the belief-independent part of a contingency search; the prior only reweights it)."""

    shared: dict  # spline arrays of the feasible shared candidates (F, k_b + 1)
    r_shared: np.ndarray  # (F,)
    best: dict  # goal -> (F,) best branch reward (-inf: no feasible branch)
    arg: dict  # goal -> (F,) index into the branch end points
    ends: np.ndarray  # (E, 2) branch end points
    k_b: int
    candidates: int


def shared_end_states(start: np.ndarray, k_b: int, cfg: SplineSearchConfig, scene: PaperScene = PAPER) -> np.ndarray:
    """(m, 4) candidate end states [x, y, heading, speed] of the shared segment (waypoints 0..k_b),
    those inside an obstacle dropped (and, with ``cfg.reach_prefilter``, those farther than v_max x the
    shared time). ``shared_anchor="world"``: the reference's grid, x and y on ``shared_grid`` nodes over
    the world, headings on the periodic axis -pi + 0.01 + k (2 pi - 0.01) / ``shared_headings`` (helperOC's
    ``createGrid`` drops the end that duplicates the start, so one node is 0.005 rad, nearly straight
    ahead); ``"start"``: the same spacings anchored at the start pose."""
    w = scene.world
    start = np.asarray(start, float)
    if cfg.shared_anchor == "world":
        ax_x = ax_y = np.linspace(-w, w, cfg.shared_grid)
        hs = -np.pi + 0.01 + (2 * np.pi - 0.01) / cfg.shared_headings * np.arange(cfg.shared_headings)
    else:
        step = 2 * w / (cfg.shared_grid - 1)
        ax_x = start[0] + step * np.arange(-math.floor((start[0] + w) / step), math.floor((w - start[0]) / step) + 1)
        ax_y = start[1] + step * np.arange(-math.floor((start[1] + w) / step), math.floor((w - start[1]) / step) + 1)
        hs = start[2] + 2 * np.pi / cfg.shared_headings * np.arange(cfg.shared_headings)
        hs = (hs + np.pi) % (2 * np.pi) - np.pi
    X, Y, H, V = np.meshgrid(ax_x, ax_y, hs, np.asarray(cfg.shared_speeds), indexing="ij")
    ends = np.stack([X.ravel(), Y.ravel(), H.ravel(), V.ravel()], axis=-1)
    ends = ends[obstacle_reward(ends[:, 0], ends[:, 1], True, scene) >= 0.0]
    if cfg.reach_prefilter:  # the end point reachable at v_max within the shared time (not the reference's)
        reach = np.hypot(ends[:, 0] - start[0], ends[:, 1] - start[1]) <= scene.v_max * scene.times[k_b] + 1e-9
        ends = ends[reach]
    return ends


def _shared_candidates(start: np.ndarray, k_b: int, cfg: SplineSearchConfig, scene: PaperScene) -> tuple[dict, int]:
    """The feasible shared segments (spline arrays) and the number of candidates tried."""
    ends = shared_end_states(start, k_b, cfg, scene)
    sp = _clamp(spline(np.asarray(start, float)[None], ends, scene.times[k_b], k_b + 1), scene)
    ok = feasible(sp, scene.dt, scene.v_max, scene.omega_max, cfg.heading_check == "wrapped")
    return {k: v[ok] for k, v in sp.items()}, len(ok)


def build_search_table(start: np.ndarray, preds: Mapping[str, np.ndarray], k_b: int,
                       cfg: SplineSearchConfig = SplineSearchConfig(), scene: PaperScene = PAPER) -> SearchTable:
    """The belief-independent part of the contingency search from ``start`` (4,) with branch
    waypoint ``k_b`` (1 <= k_b < waypoints - 1) against ``preds`` {goal: (waypoints, >=2)}."""
    n = scene.waypoints
    if not 1 <= k_b <= n - 2:
        raise ValueError(f"k_b must be in [1, {n - 2}], got {k_b}")
    start = np.asarray(start, float)
    sh, n_cand = _shared_candidates(start, k_b, cfg, scene)
    F = len(sh["x"])
    goal = scene.robot_goal
    rw = Rewards(cfg.reward_grid, True, scene)
    wrap = cfg.heading_check == "wrapped"
    r_sh = np.sum(rw.obstacle(sh["x"], sh["y"]), axis=-1)
    if cfg.branch_goal_reward == "all":
        r_sh = r_sh + _goal_term(sh["x"], sh["y"], goal, None, rw)
    for g in GOAL_NAMES:
        r_sh = r_sh + _collisions(sh["x"], sh["y"], np.asarray(preds[g])[: k_b + 1], scene)
    pts = end_grid(cfg.branch_grid, scene, True)
    E = len(pts)
    ends = np.column_stack([pts, np.full(E, goal[2]), np.full(E, END_SPEED)])
    nb = n - k_b
    Tb = scene.horizon_s - scene.times[k_b]
    starts = np.stack([sh["x"][:, -1], sh["y"][:, -1], sh["th"][:, -1], sh["v"][:, -1]], axis=-1)
    best = {g: np.full(F, -np.inf) for g in GOAL_NAMES}
    arg = {g: np.zeros(F, dtype=np.int64) for g in GOAL_NAMES}
    last = {"all": None, "last2": 2, "outer-last2": 2}[cfg.branch_goal_reward]
    outer = cfg.branch_goal_reward == "outer-last2"
    chunk = max(1, cfg.chunk_points // max(1, E * nb))
    for a in range(0, F, chunk):
        b = min(F, a + chunk)
        sp = _clamp(spline(starts[a:b, None, :], ends[None, :, :], Tb, nb), scene)
        ok = feasible(sp, scene.dt, scene.v_max, scene.omega_max, wrap)
        # rewards of the feasible (shared, branch) pairs only (most branch splines are infeasible)
        fi, fj = np.nonzero(ok)
        x, y = sp["x"][fi, fj], sp["y"][fi, fj]
        base = np.sum(rw.obstacle(x, y), axis=-1)
        goal_r = _goal_term(x, y, goal, last, rw)
        if not outer:
            base = base + goal_r
        rows = np.arange(b - a)
        for g in GOAL_NAMES:
            r = np.full(ok.shape, -np.inf)
            r[fi, fj] = base + _collisions(x, y, np.asarray(preds[g])[k_b:], scene)
            # the first best end point in the grid's order (x slowest, y fastest: the reference's scan
            # order); with "outer-last2" the branch is chosen without the goal term (a tie among the
            # collision-free end points is common), which then enters the plan's total only
            i = np.argmax(r, axis=1)
            best[g][a:b] = r[rows, i]
            if outer:
                gr = np.zeros(ok.shape)
                gr[fi, fj] = goal_r
                best[g][a:b] += gr[rows, i]
            arg[g][a:b] = i
    return SearchTable(sh, r_sh, best, arg, pts, k_b, n_cand)


def contingency_search(table: SearchTable, belief: np.ndarray, scene: PaperScene = PAPER) -> dict | None:
    """The plan maximising R_shared + sum_g b_g R_g over ``table``: {"shared": (k_b+1, 4),
    goal: (waypoints - k_b, 4) per goal, "reward": float}; None if no candidate has feasible branches."""
    b = np.asarray(belief, float)
    total = table.r_shared + sum(b[i] * table.best[g] for i, g in enumerate(GOAL_NAMES))
    if len(total) == 0 or not np.any(np.isfinite(total)):
        return None
    i = int(np.argmax(np.where(np.isfinite(total), total, -np.inf)))
    sh = {k: v[i] for k, v in table.shared.items()}
    out = {"shared": _as_traj(sh), "reward": float(total[i])}
    start = out["shared"][-1]
    nb = scene.waypoints - table.k_b
    Tb = scene.horizon_s - scene.times[table.k_b]
    for g in GOAL_NAMES:
        e = table.ends[table.arg[g][i]]
        sp = _clamp(spline(start, np.array([e[0], e[1], scene.robot_goal[2], END_SPEED]), Tb, nb), scene)
        out[g] = _as_traj(sp)
    return out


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
    :func:`contingency.paper.scene.paper_ttl_s`, or give ``oracle`` with ``branch_time_s(x_h, b)``);
    predictor: ``predict(x_h, steps, dt) -> {goal: poses}`` (default the scene's reference
    predictions at ``human_speed`` m/s). The belief inside the plan is the input belief (the prior).
    """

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
            from contingency.paper.scene import PaperPredictor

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
                                        [preds[g] for g in GOAL_NAMES], cfg.reward_grid,
                                        cfg.heading_check == "wrapped")
            if traj is None:
                return self._brake(inp, "no feasible spline", t0)
            shared = _trajectory(traj, inp.time_s, sc.dt)
            tree = Plan(shared=shared, branches={g: _trajectory(traj[-1:], inp.time_s + sc.horizon_s, sc.dt)
                                                 for g in GOAL_NAMES}, predictions=preds)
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
                        branches={g: _trajectory(res[g], inp.time_s + tb, sc.dt) for g in GOAL_NAMES},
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
               tuple(np.asarray(preds[g]).round(9).tobytes() for g in GOAL_NAMES))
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


register_planner("spline-search", _spline_search)
for _p in BRANCH_POLICIES:
    register_planner(f"spline-search:{_p}", _factory(_p))


def _paper_scene_only(**_kw: Any):
    raise ValueError("planner 'max-ttl-exact' is a row of the paper scene (scene = \"paper\"); in the highway "
                     "scene max-ttl's branch time is already the exact worst case")


# our optimiser with the exact worst-case TTL of the reference model as branch time (paper scene only:
# contingency.paper.protocol builds it; the registry entry makes the name known to sweeps and the CLI)
register_planner("max-ttl-exact", _paper_scene_only)
