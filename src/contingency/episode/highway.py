"""The ``highway`` scene's episode: the closed loop of :mod:`contingency.episode` in highway-env's world.

:func:`run_highway_episode` reads plan -> act -> advance -> observe -> record; the planner calls and the
commit protocol are :class:`Controller`, the closed-loop step :class:`~contingency.episode.step.ClosedLoop`,
the per-step trace :class:`Trace`. Frame: highway-env's intersection frame (x right, y down); m, s, rad.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from contingency import interrupts
from contingency.drivers.model import DriverContext
from contingency.drivers.registry import make_driver
from contingency.episode.certify import certified_min_distance
from contingency.episode.config import TTL_PLANNERS, EpisodeConfig
from contingency.episode.execution import branch_len, brake, commit_tree
from contingency.episode.record import EpisodeRecord, json_time, percentile
from contingency.episode.schedule import timing
from contingency.episode.setup import (admissible_of, bounded_answers, build_planner, episode_model, get_oracle,
                                       oracle_options, planner_belief, true_goal_ttl_s)
from contingency.episode.step import ClosedLoop, LoopStep
from contingency.human.belief import BeliefTracker
from contingency.human.model import start_pose
from contingency.planners.base import Planner, PlannerInput
from contingency.sim.animation import write_gif
from contingency.sim.world import IntersectionWorld, WorldConfig, model_step_fn

__all__ = ["run_highway_episode", "warm_highway_episode", "Controller", "Trace"]


def _status(out) -> str | None:
    """The solver status of a planner output (None if there is none)."""
    return getattr(getattr(out, "diagnostics", None), "status", None)


def warm_highway_episode(cfg: EpisodeConfig) -> dict[str, Any]:
    """Build the human model and TTL oracle the episode will use (``reach`` caches them on disk, this
    process in memory)."""
    get_oracle(episode_model(cfg), threshold=cfg.threshold, confidence=cfg.confidence, **oracle_options(cfg))
    return {"human_speed": cfg.human_speed}


class Controller:
    """The robot's side: planner calls (every control period, or once at t = 0 in commit mode), the
    fallbacks (a failed or non-finite plan brakes), the commit protocol's shared segment and branch."""

    def __init__(self, planner: Planner, cfg: EpisodeConfig, period: int, dt: float, names: tuple,
                 a_min: float) -> None:
        self.planner, self.period, self.dt, self.names, self.a_min = planner, period, dt, names, a_min
        self.commit, self.planner_name = cfg.execution == "commit", cfg.planner
        self.a_cmd, self.d_cmd, self.braking = 0.0, 0.0, False
        self.tree = None  # commit: (shared controls (k_b, 2), {hypothesis: branch controls (n, 2)})
        self.chosen, self.b_branch, self.t_branch = None, None, None
        self.solve_ms, self.wall_ms, self.branch_times, self.failures = [], [], [], []
        self.fallback_kinds: dict[str, int] = {}
        self.fallback_events: list[dict] = []
        self.successes = 0

    def plan_ended(self, k: int) -> bool:
        """Commit mode: the committed plan has no control left for step ``k``."""
        if not (self.commit and self.tree is not None):
            return False
        return k // self.period >= len(self.tree[0]) + branch_len(self.tree)

    def plan(self, k: int, world: IntersectionWorld, history: list, b: np.ndarray):
        """Call the planner if step ``k`` starts a control period (commit: only at k = 0); the plan or None."""
        if k % self.period or (self.commit and k):
            return None
        self.braking, recorded, plan, out = False, False, None, None
        rs = world.robot_state
        try:
            inp = PlannerInput(time_s=world.time_s, robot_state=np.concatenate([rs[:3], [max(rs[3], 0.0)]]),
                               human_history=np.array(history), belief=planner_belief(b),
                               belief_exact=np.asarray(b, dtype=float))
            out = self.planner.plan(inp)
            self.a_cmd, self.d_cmd = float(out.acceleration), float(out.steering)
            if not (math.isfinite(self.a_cmd) and math.isfinite(self.d_cmd)):
                raise ValueError(f"planner returned a non-finite control ({self.a_cmd}, {self.d_cmd})")
            diag, plan = out.diagnostics, out.plan
            self.solve_ms.append(float(diag.solve_ms))
            self.wall_ms.append(float(diag.wall_ms))
            self.successes += bool(diag.success)
            self.branch_times.append(json_time(diag.branch_time_s))
            recorded = True
            if diag.fallback:
                self.fallback_kinds[diag.fallback] = self.fallback_kinds.get(diag.fallback, 0) + 1
                self.fallback_events.append({"time_s": world.time_s, "fallback": str(diag.fallback),
                                             "status": str(diag.status)})
            if self.commit:
                if plan is None and diag.fallback:  # the planner's own fallback: no tree to commit to
                    self.braking = True
                else:
                    self.tree = commit_tree(plan, self.period * self.dt, self.names)
        except BaseException as exc:  # noqa: BLE001 - any planner failure: record it, brake, go on
            if interrupts.is_interrupt(exc):  # SIGINT/SIGTERM, also as CasADi's SystemError: not a failure
                raise interrupts.Interrupted(interrupts.requested()) from None
            msg = f"{type(exc).__name__}: {exc}"
            if not isinstance(exc, Exception):  # SystemExit & co. of a plug-in planner
                msg = f"{type(exc).__name__}: planner {self.planner_name!r} raised {type(exc).__name__}({exc})"
            self.failures.append({"time_s": world.time_s, "error": msg})
            self.fallback_kinds["brake"] = self.fallback_kinds.get("brake", 0) + 1
            if not recorded:
                self.branch_times.append(None)
            self.braking = True
        if interrupts.requested() is not None or interrupts.is_interrupt(status=_status(out)):
            raise interrupts.Interrupted(interrupts.requested())  # a solve stopped by an interrupt
        return plan

    def act(self, k: int, rs: np.ndarray, b: np.ndarray, time_s: float) -> tuple[float, float]:
        """The control (acceleration m/s^2, steering rad) to hold for model step ``k``."""
        if self.commit and self.tree is not None and not self.braking:
            shared_u, branches_u = self.tree
            j, kb = k // self.period, len(shared_u)
            if j < kb:
                self.a_cmd, self.d_cmd = (float(v) for v in shared_u[j])
            else:
                if self.chosen is None:  # the branch instant: argmax belief (first hypothesis on a tie)
                    self.chosen, self.b_branch, self.t_branch = self.names[int(np.argmax(b))], float(b[0]), time_s
                self.a_cmd, self.d_cmd = (float(v) for v in branches_u[self.chosen][j - kb])
        a, d = brake(rs, self.dt, self.a_min) if self.braking else (self.a_cmd, self.d_cmd)
        return max(a, -max(rs[3], 0.0) / self.dt), d  # never reverse: the planners' model keeps speed >= 0


@dataclass
class Trace:
    """Everything recorded per step, and the events (collision, goal, confidence) seen so far."""

    times: list
    beliefs: list
    robot_states: list
    human_states: list
    history: list
    min_dist: float
    conf_t: float | None
    human_actions: list
    seen_actions: list
    applied: list
    collision_t: float | None = None
    time_to_goal: float | None = None

    @classmethod
    def start(cls, world: IntersectionWorld, cfg: EpisodeConfig, b0: np.ndarray, goal_index: int) -> "Trace":
        x_h = world.human_state
        return cls([0.0], [float(cfg.prior)], [world.robot_state.tolist()], [x_h.tolist()], [x_h], world.distance(),
                   0.0 if b0[goal_index] >= cfg.confidence else None, [], [], [])

    def record(self, s: LoopStep, b: np.ndarray, cfg: EpisodeConfig, goal_index: int, world: IntersectionWorld):
        """Record one step; the end reason if the episode ends here ("collision", "goal"), else None."""
        w = s.world
        self.history.append(w.human_state)
        self.times.append(w.time_s)
        self.beliefs.append(float(b[0]))
        self.robot_states.append(w.robot_state.tolist())
        self.human_states.append(w.human_state.tolist())
        self.human_actions.append(s.human_action)
        self.seen_actions.append(s.observed_action)
        self.min_dist = min(self.min_dist, w.min_distance_m)
        if self.conf_t is None and b[goal_index] >= cfg.confidence:
            self.conf_t = w.time_s
        self.applied.append([float(v) for v in w.applied_action])
        if w.crashed:
            self.collision_t = w.time_s
            return "collision"
        if self.time_to_goal is None and world.reached_goal():
            self.time_to_goal = w.time_s
            if cfg.stop_at_goal:
                return "goal"
        return None


def _setup(cfg: EpisodeConfig, model: Any, oracle: Any):
    """(model, planner, loop, control period, exact execution, TTL facts) of the episode; the TTL facts:
    the true goal's exact worst-case TTL at the start (s, and whether the search finished), and a
    function counting the oracle's bounded (not exact) answers given during this episode."""
    model = episode_model(cfg) if model is None else model
    if tuple(model.goal_names) != cfg.goals and len(cfg.goals) != 2:
        raise ValueError(f"goals {list(cfg.goals)} do not match the model's goals {list(model.goal_names)}")
    dt = float(model.dt)
    goal_index = tuple(model.goal_names).index(cfg.goal)
    oracle_box: list = [oracle]
    bounded0: list = [bounded_answers(oracle_box)]  # the oracle's count when this episode got it

    def oracle_factory():
        if oracle_box[0] is None:
            oracle_box[0] = get_oracle(model, threshold=cfg.threshold, confidence=cfg.confidence,
                                       **oracle_options(cfg))
            bounded0[0] = bounded_answers(oracle_box)
        return oracle_box[0]

    def bounded_during() -> int | None:
        after = bounded_answers(oracle_box)
        return None if after is None else after - (bounded0[0] or 0)

    planner = build_planner(cfg, model, oracle_factory)
    planner.reset()
    period, n_sub, exact = timing(planner, dt, cfg.n_substeps)
    human_start = cfg.human_start or start_pose(model)
    wkw = {} if human_start is None else {"human_start": tuple(np.asarray(human_start, float))}
    if cfg.robot_start is not None:
        wkw["robot_start"] = cfg.robot_start
    wcfg = WorldConfig(robot_speed=cfg.robot_speed, model_dt=dt, n_substeps=n_sub,
                       background_cars=cfg.background_cars, **wkw)
    world = IntersectionWorld(wcfg, model_step_fn(model), float(model.speed))
    world.reset(cfg.seed)
    ctx = DriverContext(model, cfg.goal, cfg.seed, oracle_factory, threshold=cfg.threshold,
                        confidence=cfg.confidence)
    driver = make_driver(cfg.driver, ctx)
    b0 = cfg.initial_belief()
    ttl = true_goal_ttl_s(model, world.human_state, b0, goal_index, threshold=cfg.threshold,
                          confidence=cfg.confidence) + (bounded_during,)
    tracker = BeliefTracker(model, b0, goal_index, cfg.threshold)
    return model, planner, ClosedLoop(world, driver, tracker, model, goal_index), period, exact, ttl


def run_highway_episode(cfg: EpisodeConfig, video: str | None = None, *, model: Any = None,
                        oracle: Any = None) -> EpisodeRecord:
    """One closed-loop episode in highway-env's world (see :mod:`contingency.episode`)."""
    t_start = time.perf_counter()
    model, planner, loop, period, exact, ttl = _setup(cfg, model, oracle)
    world, tracker, dt = loop.world, loop.tracker, float(model.dt)
    ctl = Controller(planner, cfg, period, dt, tuple(model.goal_names), world.config.acceleration_range[0])
    trace = Trace.start(world, cfg, cfg.initial_belief(), loop.goal_index)
    frames: list = []
    end_reason = "duration"
    for k in range(int(round(cfg.duration_s / dt))):
        b = tracker.belief
        if ctl.plan_ended(k):
            end_reason = "plan-end"
            break
        plan = ctl.plan(k, world, trace.history, b)  # plan
        if plan is not None and getattr(loop.driver, "sees_robot", False):
            loop.driver.observe_robot(robot_future(plan))
        rs = world.robot_state
        a, d = ctl.act(k, rs, b, world.time_s)  # act
        if video is not None:
            frames.append({"time_s": world.time_s, "robot": rs.copy(), "human": world.human_state.copy(),
                           "plan": plan if plan is not None else (frames[-1]["plan"] if frames else None),
                           "belief": b.copy()})
        step = loop.step(a, d)  # advance and observe
        end = trace.record(step, tracker.belief, cfg, loop.goal_index, world)  # record
        if end is not None:
            end_reason = end
            break
    rec = _record(cfg, loop, ctl, trace, end_reason, period * dt, exact, time.perf_counter() - t_start, frames, ttl)
    if video is not None:
        frames.append({"time_s": world.time_s, "robot": world.robot_state, "human": world.human_state.copy(),
                       "plan": None, "belief": tracker.belief})
        try:
            write_gif(video, frames, world, beliefs=(trace.times, trace.beliefs), goal=cfg.goal)
        except OSError as exc:  # the episode is done: its record travels with the error (the CLI prints both)
            exc.record = rec
            raise
    return rec


def robot_future(plan) -> dict:
    """Per hypothesis, the robot's planned (times (n,) s, states (n, 4)): the shared segment, then that
    hypothesis' branch (what a driver that sees the robot's plan is shown)."""
    sh = plan.shared
    return {h: (np.r_[sh.times_s, br.times_s[1:]], np.vstack([sh.states, br.states[1:]]))
            for h, br in plan.branches.items()}


def _guarantee(cfg: EpisodeConfig, ctl: Controller, trace: Trace, t_end: float) -> tuple[float | None, bool | None]:
    """(branch time used, whether the belief reached ``confidence`` on the true goal by then)."""
    bt_used = ctl.branch_times[0] if cfg.planner in TTL_PLANNERS and ctl.branch_times else None
    held = None
    if bt_used is not None:
        if trace.conf_t is not None and trace.conf_t <= bt_used + 1e-9:
            held = True
        elif t_end >= bt_used - 1e-9:
            held = False
    return bt_used, held


def _certified(cfg: EpisodeConfig, loop: ClosedLoop, ctl: Controller, trace: Trace) -> tuple:
    """(certified_min_distance_m, certified_branches) of a committed plan (None, None in receding execution
    or without a reach model)."""
    model = loop.model
    if cfg.execution != "commit" or not hasattr(model, "system") or bool(getattr(loop.driver, "moves_freely", False)):
        return None, None
    if getattr(getattr(model, "config", None), "controls_at", "state") != "state":
        return None, None  # the covers are for U^t at the exact state (the node-snapped set has none)
    pc = getattr(ctl.planner, "config", None)
    mdt = float(model.dt)
    frame_dt = float(pc.dt) / int(pc.substeps) if pc is not None and hasattr(pc, "substeps") else mdt
    frames = max(1, int(round(mdt / frame_dt)))
    tree = ctl.tree if (ctl.tree is not None and not ctl.braking) else None
    d, counted = certified_min_distance(model, np.asarray(trace.human_states[0]), cfg.initial_belief(), cfg.goal,
                                        cfg.threshold, np.asarray(trace.robot_states[0]), tree, ctl.period,
                                        frame_dt, frames, braked=np.asarray(trace.robot_states),
                                        confidence=cfg.confidence)
    return d, list(counted)


def _record(cfg: EpisodeConfig, loop: ClosedLoop, ctl: Controller, trace: Trace, end_reason: str,
            control_period_s: float, exact: bool, elapsed_s: float, frames: list, ttl: tuple) -> EpisodeRecord:
    world, obs = loop.world, loop.tracker.summary()
    cert_d, cert_b = _certified(cfg, loop, ctl, trace)
    ttl_true, ttl_true_exact, bounded_during = ttl
    bt_used, held = _guarantee(cfg, ctl, trace, world.time_s)
    return EpisodeRecord(
        config=cfg.to_dict(), collision=trace.collision_t is not None, collision_time_s=trace.collision_t,
        min_distance_m=float(trace.min_dist), goal_distance_m=world.goal_distance(),
        reached_goal=trace.time_to_goal is not None, time_to_goal_s=trace.time_to_goal,
        confidence_reached_s=trace.conf_t, branch_time_s=ctl.branch_times[0] if ctl.branch_times else None,
        branch_times_s=ctl.branch_times, solve_ms_median=percentile(ctl.solve_ms, 50),
        solve_ms_p95=percentile(ctl.solve_ms, 95), solve_ms_max=max(ctl.solve_ms) if ctl.solve_ms else None,
        wall_ms_median=percentile(ctl.wall_ms, 50), solver_successes=ctl.successes,
        fallbacks=sum(ctl.fallback_kinds.values()), fallback_kinds=ctl.fallback_kinds,
        fallback_events=ctl.fallback_events, planner_failures=ctl.failures,
        driver_fallback_steps=int(getattr(loop.driver, "fallback_steps", 0)),
        human_goal_reached_s=loop.human_goal_time_s, steps=len(trace.human_actions), duration_s=world.time_s,
        sim_dt_s=world.config.sim_dt, control_period_s=control_period_s, plan_exact_execution=exact,
        times_s=trace.times, belief=trace.beliefs, human_actions=trace.human_actions,
        observed_actions=trace.seen_actions, robot_states=trace.robot_states, human_states=trace.human_states,
        elapsed_s=elapsed_s, execution=cfg.execution, end_reason=end_reason, chosen_branch=ctl.chosen,
        belief_at_branch=ctl.b_branch, branch_taken_s=ctl.t_branch, applied_controls=trace.applied,
        inside_ut_share=obs["inside_ut_share"], guarantee_held=held, branch_time_used_s=bt_used,
        ttl_true_goal_s=json_time(ttl_true), ttl_true_goal_exact=ttl_true_exact,
        ttl_bounded_answers=bounded_during(), admissible=admissible_of(loop.model),
        ttl_countdown_replans=getattr(getattr(ctl.planner, "policy", None), "countdown_replans", None),
        observed_exact_share=obs["observed_exact_share"],
        observation_residual_max_m=obs["observation_residual_max_m"],
        observation_residual_mean_m=obs["observation_residual_mean_m"],
        observation_residual_heading_max_rad=obs["observation_residual_heading_max_rad"],
        observed_action_likelihoods=obs["observed_action_likelihoods"], frames=frames,
        certified_min_distance_m=cert_d, certified_branches=cert_b,
    )
