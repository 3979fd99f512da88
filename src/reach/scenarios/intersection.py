"""The unsignalized-intersection analysis: worst-case TTL of an oncoming Dubins car's goal.

Presets (see :data:`PRESETS`):

* ``reference`` — the paper's MATLAB setup exactly (paper frame: x right, y up): 30x30x20 physical
  grid over [-7.75, 7.75]^2 x [0, 2 pi), belief b(g1) on 20 nodes in [0, 1] clipped to
  [1/19, 18/19], dt 0.0891 s, 20 steps, turn rate (2 pi/20)/dt, STOP only at the goal node, nearest
  snapping, target b within 0.95 +- 0.045 (g1) or 0.05 +- 0.045 (g2), ``V <= 1e-4`` counts as reached.
* ``default`` — the same physical scene with accurate numerics: multilinear interpolation, a finer
  grid, log-odds belief coordinates (the Bayes update is then an exact shift), goal regions of one
  reference cell instead of a single node, target b >= confidence.
* ``highway`` — highway-env ``intersection-v0`` geometry in its frame (x right, y down, heading
  clockwise on screen): lanes 4 m wide at +-2 m, corner fillets of radius 7 m around (+-11, +-11).
  The human comes from the north (x = -2, heading +pi/2); g1 = straight to the south exit, g2 = left
  turn to the east exit. Turn rate = speed / 13 m, so holding it traces highway-env's left-turn lane
  (radius 13 m) and holding 0 traces the straight lane; dt 0.1 s (the simulator's observation rate).

``U^t = {u : P(u | x; g*) >= delta}`` is evaluated with ``P`` at the exact state (``controls_at="state"``,
the likelihood the robot's Bayes learner uses) in ``default``, ``highway`` and ``highway-3way``;
``reference`` keeps the nearest-node evaluation (``"node"``), as its likelihood is snapped anyway.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from ..grid import Axis, Grid
from ..learners import BayesLearner
from ..query import BeliefTarget, FunctionTarget, LikelyControls, Query
from ..solve import Solution, SolutionFileError, solve
from ..system import JointSystem
from .cache import cache_dir, publish, q_table_checksum, unique_tmp
from .dubins import DubinsHuman, Goal
from .intersection_3way import LEFT_RADIUS_M, compact_solve, three_way_turn_rates

def _code_version() -> str:
    """Hash of the source that determines cached results (the engine and this scenario), so that a
    changed model or solver never answers from a stale cache entry."""
    root = Path(__file__).resolve().parent.parent
    files = sorted(root.glob("*.py")) + [root / "scenarios" / "dubins.py", root / "scenarios" / "intersection.py"]
    h = hashlib.sha256()
    for f in files:
        if f.name not in ("cli.py", "plots.py", "bounds.py", "abstraction.py"):  # these never change cached results
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


CACHE_VERSION = _code_version()

# Published worst-case TTLs (s) of the reference code, uThresh 0.27 (docs/reference.md).
REFERENCE_TTL_S = {0.2: {"g1": 0.7126, "g2": 1.3362}, 0.5: {"g1": 0.5345, "g2": 1.3362},
                   0.8: {"g1": 0.2672, "g2": 1.3362}}


@dataclass(frozen=True)
class IntersectionConfig:
    """Everything that defines one intersection analysis (hashed for the on-disk cache)."""

    frame: str  # "paper" (y up) or "highway-env" (y down)
    x_range: tuple[float, float]
    y_range: tuple[float, float]
    n_xy: tuple[int, int]
    n_heading: int
    speed: float  # m/s
    dt: float  # s
    steps: int
    turn_rate: float  # rad/s; controls are (-turn_rate, 0, +turn_rate) (+ STOP)
    goals: tuple[Goal, ...]
    start: tuple[float, float, float]
    road: str  # "blocks" (square corner blocks) or "fillets" (highway-env rounded corners)
    block: float  # corner block side (m) for "blocks"; fillet radius (m) for "fillets"
    half_road: float  # half width of each road (m)
    stop_action: bool
    mode: str  # "nearest" | "linear"
    belief_coords: str  # "prob" | "logodds"
    n_belief: int
    belief_range: tuple[float, float]
    belief_clip: Optional[tuple[float, float]]
    target: str  # "band" (reference) | "threshold"
    tol: float
    gamma: float = 0.98
    beta: float = 1.0
    off_road_on_node: bool = False
    controls_at: str = "node"  # U^t evaluated at the nearest physical "node" or at the exact "state"
    off_road_reward: float = -1e9  # terminal reward for leaving the road or the grid
    q_n_xy: Optional[tuple[int, int]] = None  # physical grid of the Q tables (None: the joint grid's)
    q_n_heading: Optional[int] = None
    q_mode: Optional[str] = None  # interpolation of the Q tables (None: ``mode``)
    turn_rates: Optional[tuple[float, ...]] = None  # rad/s: explicit controls (None: (-turn_rate, 0, +turn_rate))
    solver: str = "generic"  # "generic" (reach.solve, all layers) | "compact" (3 goals: arrival-time maps) | "compact-value"

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["goals"] = [dataclasses.asdict(g) for g in self.goals]
        return d

    def key(self) -> str:
        blob = json.dumps({"v": CACHE_VERSION, **self.to_dict()}, sort_keys=True, default=float)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _reference() -> IntersectionConfig:
    dt = (15.5 / 29) / 6.0
    return IntersectionConfig(
        frame="paper", x_range=(-7.75, 7.75), y_range=(-7.75, 7.75), n_xy=(30, 30), n_heading=20,
        speed=6.0, dt=dt, steps=20, turn_rate=(2 * np.pi / 20) / dt,
        goals=(Goal("g1", -6.5, 1.83, np.pi), Goal("g2", -1.83, -6.5, 3 * np.pi / 2)),
        start=(6.0, 1.83, np.pi), road="blocks", block=4.1, half_road=3.66, stop_action=True,
        mode="nearest", belief_coords="prob", n_belief=20, belief_range=(0.0, 1.0),
        belief_clip=(1 / 19, 18 / 19), target="band", tol=1e-4)


def _default() -> IntersectionConfig:
    ref = _reference()
    cell = 15.5 / 29
    return dataclasses.replace(
        ref, n_xy=(59, 59), n_heading=40, mode="linear", belief_coords="logodds", n_belief=61,
        belief_range=(-6.0, 6.0), belief_clip=None, target="threshold", tol=0.0, controls_at="state",
        goals=tuple(dataclasses.replace(g, radius=cell, heading_tol=np.pi / 10) for g in ref.goals))


def _highway() -> IntersectionConfig:
    speed = 6.0
    return IntersectionConfig(
        frame="highway-env", x_range=(-12.0, 20.0), y_range=(-28.0, 16.0), n_xy=(33, 45), n_heading=36,
        speed=speed, dt=0.1, steps=40, turn_rate=speed / 13.0,
        goals=(Goal("straight", -2.0, 14.0, np.pi / 2, radius=2.0, heading_tol=np.pi / 6),
               Goal("left", 18.0, 2.0, 0.0, radius=2.0, heading_tol=np.pi / 6)),
        start=(-2.0, -25.0, np.pi / 2), road="fillets", block=7.0, half_road=4.0, stop_action=False,
        mode="linear", belief_coords="logodds", n_belief=41, belief_range=(-8.0, 8.0), belief_clip=None,
        target="threshold", tol=0.0, controls_at="state",
        # Q on a finer grid (0.5 m, 5 deg) than the joint grid, and a bounded off-road reward: with
        # multilinear interpolation a -1e9 reward leaks into every stencil that touches a dead end
        # and makes the likelihood degenerate (all-or-nothing). It must still beat discounting: a
        # crash k steps ahead costs 300 * 0.98^k, which stays above the cost of any route to the
        # goal (< 50) for the ~70 steps a 4 m/s car needs to leave the grid after missing its turn
        # (with -100, "crash late" beat "reach the goal" and a 4 m/s left-turner was never learned).
        off_road_reward=-300.0, q_n_xy=(65, 89), q_n_heading=72)


def _highway_3way() -> IntersectionConfig:
    """The ``highway-3way`` preset (:mod:`reach.scenarios.intersection_3way`)."""
    speed = 6.0
    return IntersectionConfig(
        frame="highway-env", x_range=(-20.0, 20.0), y_range=(-28.0, 16.0), n_xy=(41, 45), n_heading=72,
        speed=speed, dt=0.1, steps=40, turn_rate=speed / LEFT_RADIUS_M,
        goals=(Goal("straight", -2.0, 14.0, np.pi / 2, radius=2.0, heading_tol=np.pi / 6),
               Goal("left", 18.0, 2.0, 0.0, radius=2.0, heading_tol=np.pi / 6),
               Goal("right", -18.0, -2.0, np.pi, radius=2.0, heading_tol=np.pi / 6)),
        start=(-2.0, -25.0, np.pi / 2), road="fillets", block=7.0, half_road=4.0, stop_action=False,
        mode="linear", belief_coords="logodds", n_belief=31, belief_range=(-6.0, 6.0), belief_clip=None,
        target="threshold", tol=0.0, off_road_reward=-300.0, q_n_xy=(81, 89), q_n_heading=72,
        turn_rates=three_way_turn_rates(speed), solver="compact", controls_at="state")


def _highway_long() -> IntersectionConfig:
    """``highway`` with the north approach 12 m longer (y from -40 m: room for a platoon's follower 10 m behind
    a car at the usual start); the same cells (1 m joint, 0.5 m Q grid), so the analysis is the same where both
    grids reach."""
    return dataclasses.replace(_highway(), y_range=(-40.0, 16.0), n_xy=(33, 57), q_n_xy=(65, 113))


PRESETS = {"reference": _reference, "default": _default, "highway": _highway, "highway-3way": _highway_3way,
           "highway-long": _highway_long}


def preset_config(preset: str = "highway", **overrides) -> IntersectionConfig:
    """The named preset with field overrides (unknown field names are errors)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    cfg = PRESETS[preset]()
    bad = set(overrides) - {f.name for f in dataclasses.fields(IntersectionConfig)}
    if bad:
        raise ValueError(f"unknown intersection setting(s) {sorted(bad)}")
    if "speed" in overrides and "turn_rate" not in overrides and preset in ("highway", "highway-long"):
        overrides["turn_rate"] = float(overrides["speed"]) / 13.0
    if "speed" in overrides and "turn_rates" not in overrides and preset == "highway-3way":
        overrides["turn_rates"] = three_way_turn_rates(float(overrides["speed"]))
    cfg = dataclasses.replace(cfg, **overrides)
    _validate(cfg)
    return cfg


def _validate(c: IntersectionConfig) -> None:
    if isinstance(c.speed, bool) or not isinstance(c.speed, (int, float, np.number)) or not (np.isfinite(c.speed) and c.speed > 0):
        raise ValueError(f"speed must be > 0 m/s (the Dubins human never stops), got {c.speed}")
    if not (np.isfinite(c.dt) and c.dt > 0):
        raise ValueError(f"dt must be > 0 s, got {c.dt}")
    if c.controls_at not in ("node", "state"):
        raise ValueError(f"controls_at must be 'node' or 'state', got {c.controls_at!r}")
    if isinstance(c.steps, bool) or not isinstance(c.steps, (int, np.integer)) or c.steps <= 0:
        raise ValueError(f"steps (horizon) must be a positive integer, got {c.steps!r}")


def off_road_fn(c: IntersectionConfig):
    """``off_road(px, py) -> bool`` of the configuration's road shape."""
    if c.road == "blocks":
        inner_x = c.x_range[1] - c.block

        def off(px, py):
            return (np.abs(px) >= inner_x - 1e-9) & (np.abs(py) >= inner_x - 1e-9)
        return off
    if c.road == "fillets":
        corner = c.half_road + c.block  # centre of each fillet at (+-corner, +-corner)

        def off(px, py):
            # beyond both roads' edges and not on a right-turn lane: the corner squares
            # [half_road, corner]^2 are road outside the fillet disc of radius ``block``
            ax, ay = np.abs(px), np.abs(py)
            in_corner = (ax > c.half_road) & (ay > c.half_road)
            return in_corner & ((ax > corner) | (ay > corner) | (np.hypot(ax - corner, ay - corner) < c.block))
        return off
    raise ValueError(f"road must be 'blocks' or 'fillets', got {c.road!r}")


class IntersectionModel:
    """The oncoming human as a Dubins car, its Boltzmann likelihood, and the robot's Bayes learner."""

    def __init__(self, config: IntersectionConfig, cache: bool = True):
        from ..grid import check_grid_size

        self.config = c = config
        n_e = len(c.goals) - 1  # sizes refused before the Q tables or the grid are allocated
        check_grid_size((*c.n_xy, c.n_heading, *([c.n_belief] * n_e)), "intersection grid (n_xy, n_heading, n_belief)")
        check_grid_size((*(c.q_n_xy or c.n_xy), c.q_n_heading or c.n_heading, 3 * len(c.goals)),
                        "Q-table grid (q_n_xy, q_n_heading, controls x goals)")
        ax = (Axis(c.x_range[0], c.x_range[1], c.n_xy[0], name="x"),
              Axis(c.y_range[0], c.y_range[1], c.n_xy[1], name="y"),
              Axis(0.0, 2 * np.pi, c.n_heading, periodic=True, name="heading"))
        q_ax = (Axis(c.x_range[0], c.x_range[1], (c.q_n_xy or c.n_xy)[0], name="x"),
                Axis(c.y_range[0], c.y_range[1], (c.q_n_xy or c.n_xy)[1], name="y"),
                Axis(0.0, 2 * np.pi, c.q_n_heading or c.n_heading, periodic=True, name="heading"))
        self.human = _cached_human(c, q_ax, cache)
        self.learner = BayesLearner(self.human.likelihood, len(c.goals), c.belief_coords,
                                    clip=c.belief_clip)
        if len(c.goals) != 2 and c.belief_coords == "prob":
            raise ValueError("prob belief coordinates are implemented for two goals; use logodds")
        est_axes = [Axis(c.belief_range[0], c.belief_range[1], c.n_belief, name=f"e{k}")
                    for k in range(len(c.goals) - 1)]
        self.grid = Grid.from_axes(ax, est_axes)
        self.system = JointSystem(self.human.step, self.learner, self.human.n_controls, 3,
                                  likelihood=self.human.likelihood, available=self.human.available,
                                  control_values=self.turn_rates, dt=c.dt, name="intersection",
                                  box_model=None if c.stop_action else self.human.box_model())

    # ---- the contract used by the driving side ----------------------------------------------------
    @property
    def dt(self) -> float:
        return self.config.dt

    @property
    def speed(self) -> float:
        return self.config.speed

    @property
    def turn_rates(self) -> np.ndarray:
        return np.array(self.human.turn_rates)

    @property
    def goal_names(self) -> tuple[str, ...]:
        return self.human.goal_names

    def step(self, x: np.ndarray, u) -> np.ndarray:
        return self.human.step(x, u)

    def likelihood(self, x: np.ndarray) -> np.ndarray:
        return self.human.likelihood(x)

    # ---- queries ----------------------------------------------------------------------------------
    def estimate(self, prior: float | Sequence[float]) -> np.ndarray:
        """Estimate coordinates of a prior: a float is b(g1) (two goals), else the full belief."""
        b = np.atleast_1d(np.asarray(prior, dtype=float))
        if b.size == 1:
            if len(self.config.goals) != 2:
                raise ValueError("a scalar prior needs exactly two goals; pass the full belief")
            b = np.array([b[0], 1.0 - b[0]])
        if not (np.all(np.isfinite(b)) and np.all(b > 0) and np.all(b <= 1)):  # 1 - 1e-300 rounds to 1.0: allowed
            raise ValueError(f"prior must lie in the open interval (0, 1) (every goal's belief > 0), got {b.tolist()}")
        return self.learner.from_belief(b)[0]

    def query(self, goal: int, strategy: str = "max", threshold: float = 0.27, confidence: float = 0.9) -> Query:
        c = self.config
        if not 0 <= goal < len(c.goals):
            raise ValueError(f"goal index must be in [0, {len(c.goals) - 1}], got {goal}")
        # U^t = {u : P(u | x; g*) >= delta} with P at the exact state (controls_at="state": the likelihood
        # the robot's learner uses) or at the nearest node of the human model's Q grid ("node": piecewise
        # constant over its cells, the reference's node-only computation; see LikelyControls.snap_axes)
        controls = LikelyControls(goal, threshold, inclusive=True,
                                  snap_axes=self.human.axes if c.controls_at == "node" else None)
        if c.target == "band":
            if len(c.goals) != 2 or c.belief_coords != "prob":
                raise ValueError("the reference 'band' target needs two goals and prob coordinates")
            # b(g*) in [confidence + 0.005, 0.995] (0.95 +- 0.045 at confidence 0.9), as the reference
            half = (0.99 - confidence) / 2
            centre = (confidence + 1.0) / 2 if goal == 0 else 1.0 - (confidence + 1.0) / 2
            if half <= 0:
                raise ValueError(f"confidence must be < 0.99 for the reference band target, got {confidence}")
            target = FunctionTarget(lambda z, c0=centre, h=half: np.abs(z[:, 3] - c0) - h, name=f"band{centre}")
        else:
            target = BeliefTarget(goal, confidence)
        return Query(target, controls, strategy)

    def solve(self, goal: int, strategy: str = "max", threshold: float = 0.27, confidence: float = 0.9,
              cache: bool = True) -> Solution:
        """Backward solve for one goal, cached on disk by the full configuration."""
        if self.config.solver in ("compact", "compact-value"):  # three goals: the memory-lean 5-D solve
            return compact_solve(self, goal, strategy, threshold, confidence, cache)
        q = self.query(goal, strategy, threshold, confidence)
        key = hashlib.sha256(json.dumps([self.config.key(), goal, strategy, float(threshold), float(confidence)])
                             .encode()).hexdigest()[:20]
        path = cache_dir() / f"intersection-V-{key}.npz"
        user = {"intersection": self.config.to_dict(), "goal": goal, "threshold": float(threshold),
                "confidence": float(confidence)}
        if cache and path.is_dir():
            raise ValueError(f"cache entry {path} is a directory; remove it (cache folder: $REACH_CACHE_DIR)")
        if cache and path.exists():
            try:  # the file must be the solution of exactly this configuration, undamaged
                return Solution.load(path, system=self.system, query=q,
                                     expect={"user": user, "strategy": strategy, "steps": int(self.config.steps),
                                             "mode": self.config.mode, "tol": float(self.config.tol)})
            except SolutionFileError as e:
                warnings.warn(f"{e}; recomputing it", stacklevel=2)
        sol = solve(self.system, self.grid, q, self.config.steps, mode=self.config.mode, tol=self.config.tol,
                    config=user)
        if cache:
            publish(sol, path)
        return sol

    def joint_state(self, x_h: Sequence[float], prior) -> np.ndarray:
        return np.concatenate([np.asarray(x_h, dtype=float), self.estimate(prior)])


def _load_q(path: Path, config_hash: str) -> np.ndarray:
    """A cached Q table, checked: the configuration hash it was computed for and its content checksum
    (ValueError naming what is wrong: another configuration's table, edited or truncated content)."""
    with np.load(path, allow_pickle=False) as data:
        if "q" not in data.files or "meta" not in data.files:
            raise ValueError("lacks the table or its metadata")
        meta = json.loads(str(data["meta"]))
        q = data["q"]
    if meta.get("config_hash") != config_hash:
        raise ValueError("computed for another configuration")
    if q.dtype.kind != "f" or q.ndim != 3 or np.isnan(q).any():  # -inf marks unavailable controls
        raise ValueError(f"a {q.dtype} array of shape {q.shape} with NaNs or not a Q table")
    if q_table_checksum(q) != meta.get("sha256"):
        raise ValueError("content does not match its checksum")
    return q


def _cached_human(c: IntersectionConfig, axes, cache: bool = True) -> DubinsHuman:
    """The Dubins human; its Q tables (value iteration) are cached on disk by the physical config, with
    that configuration's hash and a content checksum (an entry that fails either is recomputed with a
    warning). ``cache=False``: neither read nor written."""
    rates = tuple(c.turn_rates) if c.turn_rates is not None else (-c.turn_rate, 0.0, c.turn_rate)
    kw = dict(axes=axes, speed=c.speed, turn_rates=rates, dt=c.dt, goals=c.goals,
              off_road=off_road_fn(c), stop_action=c.stop_action, beta=c.beta, gamma=c.gamma, mode=c.q_mode or c.mode,
              off_road_on_node=c.off_road_on_node, off_road_reward=c.off_road_reward)
    phys = {k: v for k, v in c.to_dict().items()
            if k not in ("n_xy", "n_heading") or (c.q_n_xy is None and c.q_n_heading is None)}
    if c.q_mode is not None:
        phys.pop("mode", None)
    phys = {k: v for k, v in phys.items()
            if k not in ("steps", "belief_coords", "n_belief", "belief_range", "belief_clip", "target", "tol", "start")}
    full = hashlib.sha256(json.dumps({"v": CACHE_VERSION, **phys}, sort_keys=True, default=float).encode()).hexdigest()
    if not cache:
        return DubinsHuman(**kw)
    path = cache_dir() / f"intersection-Q-{full[:20]}.npz"
    q = None
    if path.is_dir():
        raise ValueError(f"cache entry {path} is a directory; remove it (cache folder: $REACH_CACHE_DIR)")
    if path.exists():
        try:
            q = _load_q(path, full)
        except Exception as e:  # noqa: BLE001 - damaged or swapped entry (truncated, edited, another config): recompute
            warnings.warn(f"Q-table cache entry {path} is damaged ({type(e).__name__}: {e}); recomputing it",
                          stacklevel=2)
            q = None
    human = DubinsHuman(**kw, q_table=q)
    if q is not None and human.q is not q:  # wrong shape: DubinsHuman re-solved it
        warnings.warn(f"Q-table cache entry {path} has shape {q.shape}, expected {human.q.shape}; recomputed it",
                      stacklevel=2)
        q = None
    if q is None:
        meta = {"config_hash": full, "sha256": q_table_checksum(human.q), "shape": list(human.q.shape)}
        tmp = unique_tmp(path)
        try:
            with open(tmp, "wb") as fh:
                np.savez(fh, q=human.q, meta=np.array(json.dumps(meta)))
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    return human


def build_model(preset: str = "highway", human_speed: Optional[float] = None, cache: bool = True,
                **overrides) -> IntersectionModel:
    """An :class:`IntersectionModel` of a preset (``human_speed`` in m/s overrides the Dubins speed;
    ``cache=False``: the Q tables are neither read from nor written to the on-disk cache)."""
    if human_speed is not None:
        overrides["speed"] = float(human_speed)
    return IntersectionModel(preset_config(preset, **overrides), cache=cache)


ORACLE_MAX_NODES = 500
"""Largest exact frontier of a branch-time answer before the sound bound takes over: from the highway lane
starts the bound is then within one step of the exact TTL (README, "Certified bounds"; 2,000 gave the same
answers, 20 % slower); a node count, not a time budget, so that answers do not depend on the machine's load."""


@dataclass
class TTLOracle:
    """Worst-case (or best-case) TTL per goal, for branch times.

    ``exact=True`` (default): :func:`reach.ttl_bounds` of the model's own game at the queried state
    (exact dynamics, learner and admissible sets, the preset's ``U^t``; cached by state and belief): the
    exact TTL where the search finishes within ``max_nodes`` frontier states (and ``time_budget_s``),
    otherwise a sound upper bound (``max``; a lower bound for ``min``) that covers every admissible
    sequence. So a ``max`` branch time is never shorter than the time an adversary inside ``U^t`` can
    keep the goal ambiguous. ``bounded_answers`` counts the per-goal answers served that were bounds, not
    exact values (each call counts, cached or not); ``exact_overflows`` the calls with at least one.
    ``exact=False``: the stored grid value functions. The grid solutions are built on first use
    (``best_action``, or ``exact=False``).
    """

    model: IntersectionModel
    strategy: str = "max"
    threshold: float = 0.27
    confidence: float = 0.9
    cache: bool = True
    exact: bool = True
    max_nodes: int = ORACLE_MAX_NODES
    time_budget_s: Optional[float] = None
    beam_width: int = 0
    exact_overflows: int = field(init=False, default=0)
    bounded_answers: int = field(init=False, default=0)
    _solutions: Optional[list] = field(init=False, default=None, repr=False)
    _memo: dict = field(init=False, default_factory=dict, repr=False)
    _bounds_memo: dict = field(init=False, default_factory=dict, repr=False)

    @property
    def solutions(self) -> list:
        """The grid solutions per goal (solved or loaded from the cache on first use)."""
        if self._solutions is None:
            self._solutions = [self.model.solve(k, self.strategy, self.threshold, self.confidence, self.cache)
                               for k in range(len(self.model.goal_names))]
        return self._solutions

    def _full(self, b) -> np.ndarray:
        """The belief (K,) of ``b`` (b(g1) for two goals, or the full vector), checked."""
        bb = np.atleast_1d(np.asarray(b, dtype=float))
        if bb.size == 1:
            bb = np.array([bb[0], 1.0 - bb[0]])
        if bb.size != len(self.model.goal_names) or not np.all(np.isfinite(bb)) or np.any(bb < 0) \
                or abs(bb.sum() - 1.0) > 1e-6:
            raise ValueError(f"belief must be {len(self.model.goal_names)} probabilities summing to 1, got {bb.tolist()}")
        return bb / bb.sum()

    def _z(self, x_h, b) -> np.ndarray:
        """The joint state of human state ``x_h`` and belief ``b`` with no clipping: any positive belief is
        exact in log-odds. A goal of belief exactly 0 (answered ``inf`` by the callers) is read as 1e-300
        here, which only lowers the other goals' beliefs: their TTLs can only grow (the safe side)."""
        bb = self._full(b)
        if np.any(bb <= 0.0):
            bb = np.where(bb <= 0.0, 1e-300, bb)
            bb = bb / bb.sum()
        return self.model.joint_state(x_h, bb)[None]

    def _zero_goals(self, b) -> list:
        """Goal names whose belief is exactly 0: never learnt (TTL inf)."""
        return [n for n, v in zip(self.model.goal_names, self._full(b)) if v <= 0.0]

    def _exact(self, z: np.ndarray, max_nodes: int, witness: bool) -> dict:
        """Exact TTL (s) per goal name at joint state ``z``; ``None`` for a goal beyond ``max_nodes``."""
        from ..exact import WITNESS_EXPANSIONS, FrontierBudgetExceeded, exact_ttl

        key = (tuple(float(v) for v in z[0]), int(max_nodes), bool(witness))
        if key not in self._memo:
            out = {}
            for k, name in enumerate(self.model.goal_names):
                q = self.model.query(k, self.strategy, self.threshold, self.confidence)
                try:
                    out[name] = float(exact_ttl(self.model.system, q, z, self.model.config.steps, self.model.config.tol,
                                                max_nodes=max_nodes,
                                                witness_expansions=WITNESS_EXPANSIONS if witness else 0)[0])
                except FrontierBudgetExceeded:
                    if self.strategy != "max":
                        raise
                    out[name] = None
            self._memo[key] = out
        return dict(self._memo[key])

    def ttl_bounds_s(self, x_h: Sequence[float], b) -> dict:
        """:class:`reach.TTLBounds` per goal name at human state ``x_h`` and belief ``b`` (cached)."""
        from ..bounds import TTLBounds, ttl_bounds

        z = self._z(x_h, b)
        key = tuple(float(v) for v in z[0])
        if key not in self._bounds_memo:
            c = self.model.config
            self._bounds_memo[key] = {
                name: ttl_bounds(self.model.system, self.model.query(k, self.strategy, self.threshold, self.confidence),
                                 z, c.steps, c.tol, max_nodes=self.max_nodes, time_budget_s=self.time_budget_s,
                                 beam_width=self.beam_width)
                for k, name in enumerate(self.model.goal_names)}
        out = dict(self._bounds_memo[key])
        for name in self._zero_goals(b):  # a goal of belief 0 is never learnt: no finite TTL
            out[name] = TTLBounds(math.inf, math.inf, True, -1, -1)
        n = sum(not v.exact for v in out.values())
        self.bounded_answers += n
        self.exact_overflows += int(n > 0)
        return dict(out)

    def exact_ttl_s(self, x_h: Sequence[float], b) -> dict:
        """Certified TTL (s) per goal name: exact where the search finishes, else the sound bound on the safe
        side (upper for ``max``, lower for ``min``); ``inf``: not learned within the horizon."""
        pick = (lambda t: t.upper_s) if self.strategy == "max" else (lambda t: t.lower_s)
        return {k: pick(v) for k, v in self.ttl_bounds_s(x_h, b).items()}

    def branch_time_bounded_s(self, x_h: Sequence[float], b, max_nodes: int) -> Optional[float]:
        """Exact branch time (s) if every goal's search fits in ``max_nodes`` frontier states, else ``None``
        (for replans that must be quick: :class:`contingency.planners.branching.AdaptiveTTL`)."""
        if not self.exact:
            return self.branch_time_s(x_h, b)
        out = self._exact(self._z(x_h, b), int(max_nodes), False)
        if self._zero_goals(b):
            return math.inf
        return None if any(v is None for v in out.values()) else max(out.values())

    def grid_ttl_s(self, x_h: Sequence[float], b) -> dict:
        """TTL (s) per goal name from the stored grid value functions."""
        z = self._z(x_h, b)
        zero = self._zero_goals(b)
        return {name: math.inf if name in zero else float(s.ttl(z)[0])
                for name, s in zip(self.model.goal_names, self.solutions)}

    def ttl_s(self, x_h: Sequence[float], b) -> dict:
        """TTL (s) per goal name from human state ``x_h`` and belief ``b`` (b(g1) or the full belief; 0 and 1
        allowed: a goal of belief 0 is never learnt, ``inf``; no clipping): exact or grid (see ``exact``)."""
        return self.exact_ttl_s(x_h, b) if self.exact else self.grid_ttl_s(x_h, b)

    def branch_time_s(self, x_h: Sequence[float], b) -> float:
        """max over goals of the TTL (s): the contingency branch time; inf if some goal is not learned."""
        return max(self.ttl_s(x_h, b).values())

    def best_action(self, goal: int, x_h: Sequence[float], b, step: int = 0) -> int:
        """The analysed strategy's action for true goal ``goal`` at ``step`` steps into the horizon."""
        z = self._z(x_h, b)
        sol = self.solutions[goal]
        steps_to_go = max(1, sol.steps - int(step))
        return int(sol.optimal_action(z, steps_to_go)[0])


def ttl_oracle(model: IntersectionModel, strategy: str = "max", threshold: float = 0.27,
               confidence: float = 0.9, cache: bool = True, exact: bool = True,
               max_nodes: int = ORACLE_MAX_NODES, time_budget_s: Optional[float] = None) -> TTLOracle:
    """The TTL oracle of the contingency planner's branch times (exact by default, see :class:`TTLOracle`)."""
    return TTLOracle(model, strategy, threshold, confidence, cache, exact, max_nodes, time_budget_s)


# ---- validation against exact enumeration --------------------------------------------------------
# Where the human really drives, per preset: (x range m, y range m, heading centre rad, heading
# half-width rad, b(g1) range). highway: the approach lane x in [-4, 0] m, 2-13 m before the junction;
# reference/default: the approach lane of the paper's scene (y in [0, 3.66] m, westbound) near the start.
VALIDATION_REGIONS = {
    "highway": ((-4.0, 0.0), (-27.0, -15.0), np.pi / 2, np.deg2rad(10.0), (0.1, 0.9)),
    "default": ((4.0, 7.0), (0.9, 2.75), np.pi, np.deg2rad(10.0), (0.1, 0.9)),
    "reference": ((4.0, 7.0), (0.9, 2.75), np.pi, np.deg2rad(10.0), (0.1, 0.9)),
}


def validation_samples(model: IntersectionModel, preset: str, n: int, seed: int = 0) -> np.ndarray:
    """``n`` joint states drawn uniformly from the preset's region (:data:`VALIDATION_REGIONS`)."""
    if preset not in VALIDATION_REGIONS:
        raise ValueError(f"no validation region for preset {preset!r}; choose one of {sorted(VALIDATION_REGIONS)}")
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"--samples must be a positive integer, got {n}")
    (x0, x1), (y0, y1), h, dh, (b0, b1) = VALIDATION_REGIONS[preset]
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n), np.mod(h + rng.uniform(-dh, dh, n), 2 * np.pi)])
    b = rng.uniform(b0, b1, n)
    e = model.learner.from_belief(np.column_stack([b, 1.0 - b]))
    return np.column_stack([x, e])


def solve_margin_model(model: IntersectionModel, goal: int, strategy: str = "max", threshold: float = 0.27,
                       confidence: float = 0.9, cache: bool = True):
    """:func:`reach.solve_margin` of one goal on the human model's Q grid (cached on disk)."""
    from ..margin import MarginSolution, solve_margin

    c = model.config
    q = model.query(goal, strategy, threshold, confidence)
    key = hashlib.sha256(json.dumps(["margin", c.key(), goal, strategy, float(threshold), float(confidence)])
                         .encode()).hexdigest()[:20]
    path = cache_dir() / f"intersection-H-{key}.npz"
    if cache and path.exists():
        try:
            return MarginSolution.load(path, system=model.system, query=q)
        except Exception as e:  # noqa: BLE001 - a damaged or swapped cache entry is recomputed
            warnings.warn(f"cache entry {path} does not answer ({e}); recomputing it", stacklevel=2)
            path.unlink(missing_ok=True)
    sol = solve_margin(model.system, model.human.axes, q, c.steps, tol=c.tol,
                       config={"intersection": c.to_dict(), "goal": goal, "threshold": threshold})
    if cache:
        publish(sol, path)
    return sol
