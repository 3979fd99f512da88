"""One episode of the paper's Table I protocol in the ``paper`` scene (:mod:`contingency.paper.scene`).

Protocol (``docs/reference.md``, "Table I protocol"), paper frame (x right, y up; m, s, rad):
the human drives its true goal's predicted path open loop (the ``path-follower`` driver); the robot
plans ONCE at t = 0 from (-6, -1.83, 0, v0) with the prior as its belief, executes the shared
segment, and at the branch waypoint takes the branch of the argmax posterior (first goal on a tie);
the posterior is learnt by ``reach``'s own learner (the ``reference`` preset's Bayes learner) as the
reference's analysis script did (``observations="waypoints"``, the default: one update per step of
the human's path between waypoints 0 .. k_b - 1, the control by the reference's inverse dynamics, in
which any heading change counts as a full turn, see :func:`inverse_dynamics`), or from the
path-follower's observed actions over every model step (0.0891 s) that ends by the branch time
(``"model-steps"``), or from one step ending at the branch time
(``"one"``), or not at all (``"none"``: the prior); ``"true-goal"`` (an ablation) takes the true
goal's branch, i.e. assumes the belief was learnt by the branch time, which is what the TTL
guarantees for a human inside U^t. Safeguard-all never branches.

Planners: ``spline-search:<policy>`` (the reference's planner, :mod:`contingency.paper.spline_search`)
and our CasADi optimiser under the names ``safeguard-all``, ``heuristic``, ``max-ttl`` (planning in
highway-env's frame on :func:`~contingency.paper.scene.paper_geometry`, 49 steps of 8/49 s, v <= 6 m/s, a
goal cost instead of open-ended progress; its steering limit is highway-env's, not the spline's
1 rad/s). Branch times: heuristic 0.3265 s; max-ttl = max(TTL_g1, TTL_g2) of ``reach``'s ``reference``
preset at the human start and the prior (1.3362 s at threshold 0.27, the reference's grid);
``max-ttl-exact`` = the same from the exact search of the same model (``exact_ttl``: 1.4253 s at priors
0.5 and 0.8, 1.3362 s at 0.2), snapped to a waypoint as the others; ``planner_options``
``branch_time_s`` overrides it (the 2.0 s ablation).

Metrics at the 50 time-aligned waypoints: efficiency = |robot(8 s) - (1.83, 6.5)|; safety = min centre
distance - 2 x 1.2 m (negative = the circles overlap = ``collision``); ``footprint_min_distance_m`` =
min signed distance of highway-env's 5 m x 2 m footprints at the same waypoints; ``reached_goal`` =
within the reference's 1 m goal radius at 8 s. The record is a
:class:`~contingency.episode.record.PaperEpisodeRecord` (``goal_distance_m`` = efficiency, ``min_distance_m`` =
safety) with these declared extra fields: ``scene``, ``paper_efficiency_m``, ``paper_safety_m``,
``footprint_min_distance_m``, ``footprint_collision``, ``k_b``, ``requested_branch_time_s``,
``observations``, ``observations_used``, ``plan_ms``, ``plan_cache_hit``, ``planner_status``,
``chosen_is_true_goal``.
"""
from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from contingency.road.footprints import signed_distance
from contingency.road.geometry import HYPOTHESES
from contingency.paper.scene import PAPER, from_highway_frame, paper_geometry, to_highway_frame
from contingency.drivers.model import DriverContext
from contingency.drivers.registry import make_driver
from contingency.episode.config import EpisodeConfig
from contingency.episode.record import PaperEpisodeRecord, json_time
from contingency.paper.prediction import HighwayFramePredictor, PaperPredictor, paper_model, paper_ttl_s
from contingency.paper.spline_search import BRANCH_POLICIES  # (importing it registers the spline-search planners)
from contingency.paper.splines import SplineSearchConfig
from contingency.planners.base import PlannerInput, PlannerOutput
from contingency.planners.contingency import ContingencyConfig, CostWeights
from contingency.planners.registry import make_planner

__all__ = ["run_paper_episode", "paper_efficiency", "paper_safety", "footprint_min_distance",
           "paper_contingency_config", "spline_config", "inverse_dynamics", "OBSERVATIONS", "OURS"]

OBSERVATIONS = ("model-steps", "one", "none", "true-goal", "waypoints")
OURS = ("safeguard-all", "heuristic", "max-ttl", "max-ttl-exact")


def paper_efficiency(robot_xy: np.ndarray, goal: tuple = PAPER.robot_goal) -> float:
    """Distance (m) from the robot's last waypoint (x, y) to the goal's (x, y)."""
    r = np.asarray(robot_xy, float).reshape(-1, np.asarray(robot_xy).shape[-1])
    return float(np.hypot(r[-1, 0] - goal[0], r[-1, 1] - goal[1]))


def paper_safety(robot_xy: np.ndarray, human_xy: np.ndarray, radius: float = PAPER.circle_radius) -> float:
    """min over time-aligned waypoints of (centre distance - 2 radius) (m); negative = overlap."""
    r, h = np.asarray(robot_xy, float), np.asarray(human_xy, float)
    if r.shape[0] != h.shape[0]:
        raise ValueError(f"robot and human need the same number of waypoints, got {r.shape[0]} and {h.shape[0]}")
    return float(np.min(np.hypot(r[:, 0] - h[:, 0], r[:, 1] - h[:, 1])) - 2.0 * radius)


def footprint_min_distance(robot: np.ndarray, human: np.ndarray) -> float:
    """min over time-aligned poses (x, y, heading) of the exact footprint signed distance (m)."""
    return float(min(signed_distance(np.asarray(a[:3]), np.asarray(b[:3])) for a, b in zip(robot, human)))


def paper_contingency_config(**changes):
    """Our optimiser's configuration for the paper scene (see the module docstring)."""
    geom = paper_geometry()
    goal_h = to_highway_frame(np.array([PAPER.robot_goal]))[0]
    s_goal, _ = geom.robot_route().frenet(goal_h[0], goal_h[1])
    base = ContingencyConfig(dt=PAPER.dt, horizon_steps=PAPER.waypoints - 1, substeps=1, v_max=PAPER.v_max,
                             v_ref=0.0, weights=CostWeights(speed=0.0, progress=2.0), geometry=geom,
                             goal_progress_m=float(s_goal), max_iter=300, max_iter_cold=300, margin=0.1,
                             margin_rate=0.0)
    return replace(base, **changes)


def _branch_time(cfg, opts: dict) -> float:
    name = cfg.planner.split(":")[-1]
    if "branch_time_s" in opts:
        return float(opts["branch_time_s"])
    if name == "heuristic":
        return PAPER.heuristic_branch_s
    if name == "max-ttl":
        return paper_ttl_s(cfg.prior, cfg.threshold, cfg.confidence)["max"]
    if name == "max-ttl-exact":
        return paper_ttl_s(cfg.prior, cfg.threshold, cfg.confidence, exact=True)["max"]
    return math.inf


_PLANNERS: dict = {}


class _StartTTL:
    """The paper scene's branch time as a TTL oracle (the protocol plans once, at the human start)."""

    def __init__(self, seconds: float) -> None:
        self.seconds = float(seconds)

    def branch_time_s(self, x_h: np.ndarray, b: np.ndarray) -> float:
        return self.seconds


def _planner(cfg, hv0: float, tb: float, opts: dict):
    """(planner, frame) for the episode; built once per (name, speed, branch time, options) per process."""
    key = (cfg.planner, hv0, tb, tuple(sorted((k, repr(v)) for k, v in opts.items())))
    if key in _PLANNERS:
        return _PLANNERS[key]
    name = cfg.planner
    if name.startswith("spline-search"):
        scfg = spline_config(name, opts)
        kw = {"predictor": PaperPredictor(hv0, scfg.prediction_grid), "config": scfg}
        if math.isfinite(tb):
            kw["branch_time_s"] = tb
        out = (make_planner(name, **kw), "paper")
    elif name in OURS:
        # the reference snaps the branch time to the nearest waypoint; our planner rounds up (ceil):
        # hand it the snapped waypoint time (minus round-off) so that both branch at the same waypoint
        if math.isfinite(tb):
            k = int(np.clip(np.argmin(np.abs(PAPER.times - tb)), 1, PAPER.waypoints - 2))
            tb = float(PAPER.times[k]) - 1e-9
        kw = {"predictor": HighwayFramePredictor(PaperPredictor(hv0)),
              "config": paper_contingency_config(**dict(opts.get("config", {})))}
        if not math.isfinite(tb):
            out = (make_planner("safeguard-all", **kw), "highway")
        elif name in ("max-ttl", "max-ttl-exact"):  # the paper's TTL at the start, as the oracle max-ttl asks
            out = (make_planner("max-ttl", oracle=_StartTTL(tb), **kw), "highway")
        else:
            out = (make_planner("heuristic", branch_time_s=tb, **kw), "highway")
    else:
        raise ValueError(f"planner {name!r} does not run in the paper scene; valid: {', '.join(OURS)}, "
                         f"spline-search:<safeguard-all|heuristic|max-ttl|max-ttl-exact>")
    if len(_PLANNERS) > 32:
        _PLANNERS.clear()
    _PLANNERS[key] = out
    return out


def spline_config(planner: str, opts: dict):
    """The :class:`~contingency.paper.splines.SplineSearchConfig` of a ``spline-search:<policy>``
    episode: the defaults, then ``planner_options`` ``row_config[<policy>]`` (the per-row set-up of
    ``paper_table.toml``: the reference ran its heuristic rows on other grids and another cost function
    than its max-TTL rows), then ``planner_options`` ``config`` (changes for every row, e.g. an ablation)."""
    policy = planner.split(":", 1)[1] if ":" in planner else "max-ttl"
    rows = opts.get("row_config", {}) or {}
    if not isinstance(rows, dict):
        raise ValueError(f"planner_options row_config must be a table policy = {{field = value}}, got {rows!r}")
    bad = sorted(set(rows) - {"safeguard-all", "heuristic", "max-ttl", "max-ttl-exact"})
    if bad:
        raise ValueError(f"planner_options row_config: unknown branch policy {bad[0]!r}; valid: safeguard-all, "
                         f"heuristic, max-ttl, max-ttl-exact")
    merged = {**dict(rows.get(policy, {}) or {}), **dict(opts.get("config", {}) or {})}
    try:
        return SplineSearchConfig(**merged)
    except TypeError as e:
        raise ValueError(f"planner_options config / row_config.{policy}: {e}") from None


def _belief_at(cfg, path: np.ndarray, t_b: float, observations: str) -> tuple[np.ndarray, int]:
    """Posterior (K,) at the branch time from the path-follower's observed actions, and the count."""
    model = paper_model()
    learner = model.learner
    e = learner.from_belief(np.array([cfg.prior, 1.0 - cfg.prior]))
    gname = model.goal_names[HYPOTHESES.index(cfg.goal)]
    driver = make_driver("path-follower", DriverContext(model, gname, cfg.seed, path=(PAPER.times, path)))
    dt = float(model.dt)
    if observations == "true-goal":
        b = np.full(len(HYPOTHESES), 0.0)
        b[HYPOTHESES.index(cfg.goal)] = 1.0
        return b, 0
    if observations == "waypoints":
        return _belief_from_waypoints(model, e, path, t_b), max(_snap(t_b) - 1, 0)
    n = int(math.floor(t_b / dt + 1e-9)) if math.isfinite(t_b) else 0
    steps = {"model-steps": range(n), "one": [max(n - 1, 0)] if n else [], "none": []}[observations]
    if observations == "one" and math.isfinite(t_b) and t_b > 0:  # one step of dt ending at t_b
        t0 = max(t_b - dt, 0.0)
        x = driver.pose(t0)
        rate = (driver.pose(t_b)[2] - x[2]) / max(t_b - t0, 1e-9)
        u = int(np.argmin(np.abs(np.asarray(model.turn_rates, float) - rate)))
        e = learner.update(e, x[None], np.array([u]))
        return learner.to_belief(e)[0], 1
    b = learner.to_belief(e)[0]
    for k in steps:
        x = driver.pose(k * dt)
        u = driver.act(x, b, k)
        e = learner.update(e, x[None], np.array([u]))
        b = learner.to_belief(e)[0]
    return learner.to_belief(e)[0], len(steps)


def _snap(t_b: float) -> int:
    """The waypoint nearest ``t_b`` (the reference's ``min(abs(times - branch_t))``), 0 if infinite."""
    return int(np.argmin(np.abs(PAPER.times - t_b))) if math.isfinite(t_b) else 0


def inverse_dynamics(model, prev: np.ndarray, nxt: np.ndarray) -> int:
    """The reference's ``inv_dyn`` between two poses of the human's path (x, y, heading): STOP if
    nothing changed (all < 1e-4), straight if the heading did not change (< 1e-4 rad), otherwise the
    turn of the change's sign, however small the change (the raw difference of the path's atan2 headings,
    not wrapped). Returns an index into ``model``'s controls (turn rates, then STOP if it has one)."""
    rates = np.asarray(model.turn_rates, float)
    d = np.asarray(nxt[:3], float) - np.asarray(prev[:3], float)
    if np.all(np.abs(d) < 1e-4):
        n_ctrl = model.learner.likelihood(np.asarray(prev[:3], float)[None]).shape[1]
        if n_ctrl > len(rates):
            return len(rates)  # STOP
        return int(np.argmin(np.abs(rates)))
    if abs(d[2]) < 1e-4:
        return int(np.argmin(np.abs(rates)))
    return int(np.argmax(rates) if d[2] > 0 else np.argmin(rates))


def _belief_from_waypoints(model, e: np.ndarray, path: np.ndarray, t_b: float) -> np.ndarray:
    """The reference's ``compute_posterior``: the branch waypoint k = nearest(t_b); one Bayes update per
    step of the human's path between waypoints 0 .. k - 1 (k - 1 observations; the last step before the
    branch is left out, "at the last timestep we need to commit"), the control from
    :func:`inverse_dynamics`, the likelihood at the step's first pose."""
    learner = model.learner
    k = _snap(t_b)
    for i in range(1, k):
        x = np.array([path[i - 1, 0], path[i - 1, 1], path[i - 1, 2] % (2 * np.pi)])
        e = learner.update(e, x[None], np.array([inverse_dynamics(model, path[i - 1], path[i])]))
    return learner.to_belief(e)[0]


def _brake_states(start: np.ndarray) -> np.ndarray:
    """Waypoints of braking at 5 m/s^2 straight ahead from ``start`` (paper frame)."""
    t = PAPER.times
    v0 = max(float(start[3]), 0.0)
    ts = np.minimum(t, v0 / 5.0)
    d = v0 * ts - 2.5 * ts**2
    return np.column_stack([start[0] + d * math.cos(start[2]), start[1] + d * math.sin(start[2]),
                            np.full_like(t, start[2]), np.maximum(v0 - 5.0 * ts, 0.0)])


def warm_paper_episode(cfg: EpisodeConfig) -> dict:
    """Build the paper scene's TTL model for the episode (``reach``'s ``reference`` preset, cached)."""
    paper_ttl_s(cfg.prior, cfg.threshold, cfg.confidence)
    return {"scene": "paper"}


def _check(cfg: EpisodeConfig, opts: dict) -> str:
    """The ``observations`` option; bad speeds or options raise ValueError."""
    observations = str(opts.pop("observations", "waypoints"))
    if observations not in OBSERVATIONS:
        raise ValueError(f"planner_options observations must be one of {OBSERVATIONS}, got {observations!r}")
    if cfg.human_speed is None:
        raise ValueError("the paper scene needs human_speed (the human's initial speed, m/s)")
    for nm, v in (("robot_speed", cfg.robot_speed), ("human_speed", float(cfg.human_speed))):
        if not 0.0 <= v <= PAPER.v_max:
            raise ValueError(f"{nm} must be in [0, {PAPER.v_max}] m/s in the paper scene, got {v!r}")
    return observations


def _execute(cfg: EpisodeConfig, out: PlannerOutput, frame: str, start: np.ndarray, human: np.ndarray,
             observations: str):
    """The robot's 50 waypoints from the plan: the shared segment, then the argmax-posterior branch;
    (robot, k_b, chosen, b("straight") at the branch, branch time, observations used, failures)."""
    plan, failures = out.plan, []
    chosen, b_branch, t_branch, n_obs = None, None, None, 0
    if plan is None:
        failures.append({"time_s": 0.0, "error": f"no plan: {out.diagnostics.status}"})
        return _brake_states(start), None, chosen, b_branch, t_branch, n_obs, failures
    conv = (lambda s: from_highway_frame(s)) if frame == "highway" else (lambda s: np.asarray(s, float))
    shared = conv(plan.shared.states)
    kb = len(shared) - 1
    if kb >= PAPER.waypoints - 1:
        robot = shared[: PAPER.waypoints]
    else:
        t_branch = float(PAPER.times[kb])
        post, n_obs = _belief_at(cfg, human, t_branch, observations)
        chosen = HYPOTHESES[int(np.argmax(post))]
        b_branch = float(post[0])
        robot = np.vstack([shared, conv(plan.branches[chosen].states)[1:]])
    if len(robot) != PAPER.waypoints:
        raise ValueError(f"plan has {len(robot)} waypoints, expected {PAPER.waypoints}")
    return robot, kb, chosen, b_branch, t_branch, n_obs, failures


def run_paper_episode(cfg: EpisodeConfig, video: str | None = None, *, model=None, oracle=None) -> PaperEpisodeRecord:
    """Run one Table I episode (``cfg.scene == "paper"``) and return its record (see the module
    docstring). ``video``, ``model`` and ``oracle`` are the highway scene's: none applies here."""
    if video is not None or model is not None or oracle is not None:
        raise ValueError("the paper scene takes no video, model or oracle (it plays back the reference protocol)")
    t_start = time.perf_counter()
    opts = dict(cfg.planner_options)
    observations = _check(cfg, opts)
    hv0 = float(cfg.human_speed)
    tb_req = _branch_time(cfg, opts)
    spline = cfg.planner.startswith("spline-search")
    popts = {k: v for k, v in opts.items() if k != "branch_time_s" and (spline or k != "row_config")}
    planner, frame = _planner(cfg, hv0, tb_req, popts)
    planner.reset()
    # the human drives the prediction the planner was given (its grid is part of a row's set-up)
    preds = PaperPredictor(hv0, spline_config(cfg.planner, opts).prediction_grid if spline else 15).paths
    human = np.asarray(preds[cfg.goal])  # (50, 4) paper frame
    start = np.array([*PAPER.robot_start, cfg.robot_speed], float)
    h0 = np.asarray(PAPER.human_start, float)
    belief0 = np.array([cfg.prior, 1.0 - cfg.prior])
    if frame == "highway":
        inp = PlannerInput(0.0, to_highway_frame(start[None])[0], to_highway_frame(h0[None]), belief0)
    else:
        inp = PlannerInput(0.0, start, h0[None], belief0)
    out = planner.plan(inp)
    robot, kb, chosen, b_branch, t_branch, n_obs, failures = _execute(cfg, out, frame, start, human, observations)
    return _paper_record(cfg, out, robot, human, failures, (kb, chosen, b_branch, t_branch, n_obs), tb_req,
                         observations, bool(getattr(planner, "last_cache_hit", False)), time.perf_counter() - t_start)


def _paper_record(cfg: EpisodeConfig, out: PlannerOutput, robot: np.ndarray, human: np.ndarray, failures: list,
                  branch: tuple, tb_req: float, observations: str, cache_hit: bool,
                  elapsed_s: float) -> PaperEpisodeRecord:
    kb, chosen, b_branch, t_branch, n_obs = branch
    diag = out.diagnostics
    eff = paper_efficiency(robot[:, :2])
    saf = paper_safety(robot[:, :2], human[:, :2])
    foot = footprint_min_distance(robot, human)
    d = np.hypot(robot[:, 0] - human[:, 0], robot[:, 1] - human[:, 1]) - 2 * PAPER.circle_radius
    coll_idx = np.flatnonzero(d < 0)
    times = PAPER.times.tolist()
    ms = float(diag.solve_ms)
    tb = None if not math.isfinite(diag.branch_time_s) else float(diag.branch_time_s)
    return PaperEpisodeRecord(
        config=cfg.to_dict(), collision=bool(coll_idx.size),
        collision_time_s=float(times[coll_idx[0]]) if coll_idx.size else None,
        min_distance_m=saf, goal_distance_m=eff, reached_goal=eff <= 1.0,
        time_to_goal_s=None, confidence_reached_s=None, branch_time_s=tb, branch_times_s=[tb],
        solve_ms_median=ms, solve_ms_p95=ms, solve_ms_max=ms, wall_ms_median=float(diag.wall_ms),
        solver_successes=int(bool(diag.success)), fallbacks=int(diag.fallback is not None),
        fallback_kinds={str(diag.fallback): 1} if diag.fallback else {}, fallback_events=[],
        planner_failures=failures, driver_fallback_steps=0, human_goal_reached_s=None,
        steps=PAPER.waypoints - 1, duration_s=PAPER.horizon_s, sim_dt_s=PAPER.dt, control_period_s=PAPER.dt,
        plan_exact_execution=True, times_s=times,
        belief=[float(cfg.prior)] + ([b_branch] if b_branch is not None else []),
        human_actions=[], observed_actions=[], robot_states=robot.tolist(), human_states=human.tolist(),
        elapsed_s=elapsed_s, execution="commit", end_reason="plan-end",
        chosen_branch=chosen, belief_at_branch=b_branch, branch_taken_s=t_branch,
        scene="paper", paper_efficiency_m=eff, paper_safety_m=saf, footprint_min_distance_m=foot,
        footprint_collision=bool(foot < 0), k_b=kb, requested_branch_time_s=json_time(tb_req),
        observations=observations, observations_used=n_obs, plan_ms=float(diag.wall_ms), plan_cache_hit=cache_hit,
        planner_status=str(diag.status), chosen_is_true_goal=None if chosen is None else chosen == cfg.goal,
    )
