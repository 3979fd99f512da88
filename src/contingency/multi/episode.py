"""One closed-loop episode with several humans (scenes ``two-oncoming``, ``oncoming-crossing``, ``platoon-crossing``).

Per human i: its ``reach`` model on its own approach (the north preset, the frame rotated:
:mod:`reach.scenarios.approaches`), its driver, its Bayes learner (independent likelihoods: the robot
observes each car and updates that car's belief only) and its TTL oracle; the robot plans the nested tree
(:class:`~contingency.multi.planner.MultiHumanPlanner`) with the product belief and each human's branch time.
Each human's driver, learner and oracle work in that human's approach frame (turn-rate indices are the same
in every frame); the world and the planner in highway-env's. ``receding``: replan every control period and
apply the first control. ``commit``: plan once at t = 0 and execute the tree open loop: at each human's
branch step the robot decides that human's goal (argmax of its belief then) and follows the first leaf
agreeing with every decision so far (all such leaves share their controls until the next branch step).

Per-human record fields (``humans[i]``): goal, driver, prior, ``confidence_reached_s``, ``ttl_true_goal_s``
(exact worst-case TTL of its true goal from its start), ``branch_time_used_s`` (the TTL planners' branch time
of that human at the first plan), ``guarantee_held`` (its belief reached ``confidence`` on its true goal by
then), ``inside_ut_share``, ``min_distance_m`` and ``belief`` (b of its first goal per step). Top level:
``collision`` and ``min_distance_m`` over all humans, ``confidence_reached_s`` the last human's (None if one
never got there), ``guarantee_held`` every human's that has one (None for a human the tree never branches on),
``inside_ut_share`` the smallest human's,
``human_gap_min_m`` the humans' smallest distance.
"""
from __future__ import annotations

import math
import numbers
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from contingency import interrupts
from contingency.drivers.model import DriverContext
from contingency.drivers.registry import make_driver
from contingency.episode.config import TTL_PLANNERS, EpisodeConfig
from contingency.episode.execution import brake
from contingency.episode.record import EpisodeRecord, json_time, percentile
from contingency.episode.schedule import timing
from contingency.episode.setup import get_oracle, planner_belief, true_goal_ttl_s
from contingency.human.belief import BeliefTracker
from contingency.human.model import in_goal, load_human_model
from contingency.human.prediction import RouteFollowingPredictor
from contingency.multi.options import planner_options
from contingency.multi.planner import MultiHumanPlanner, MultiPlannerInput, RotatedPredictor, TreePlan, leaf_controls
from contingency.multi.registry import multi_planner_factory
from contingency.multi.scenes import scene_humans
from contingency.multi.world import MultiWorld
from contingency.human.occupancy import OccupancyPredictor
from contingency.sim.animation import write_multi_gif
from contingency.planners.base import PlannerDiagnostics, PlannerOutput
from contingency.sim.world import WorldConfig, model_step_fn
from reach.scenarios.approaches import ApproachModel, ApproachOracle, quarter_turns, to_approach, to_world

__all__ = ["run_multi_episode", "warm_multi_episode", "MultiEpisodeRecord", "advance", "episode_humans",
           "episode_world"]


@dataclass
class MultiEpisodeRecord(EpisodeRecord):
    """An :class:`EpisodeRecord` of several humans: ``humans`` (one dict per human, see the module docstring),
    ``human_gap_min_m`` (smallest footprint distance between two humans, m) and, in commit execution,
    ``decisions`` (per human: the goal the robot committed to and when)."""

    humans: list = field(default_factory=list)
    human_gap_min_m: float | None = None
    decisions: list = field(default_factory=list)


@dataclass
class _Human:
    """One human's model (its approach frame), approach, driver, learner, oracle and goal index."""

    model: Any
    approach: str
    driver: Any
    tracker: BeliefTracker
    oracle: Any
    goal_index: int
    moves_freely: bool
    keep_lane: int
    goal_time_s: float | None = None
    conf_t: float | None = None
    beliefs: list = field(default_factory=list)

    @property
    def k(self) -> int:
        """Quarter turns from the analysis' (north) frame to the world's."""
        return quarter_turns(self.approach)


_TTL = (*TTL_PLANNERS, "joint-branch")  # the planners whose branch times are worst-case TTLs


def _seed(seed: int, i: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(i)]).generate_state(1)[0])


def _models(cfg: EpisodeConfig) -> list:
    return [load_human_model(h.speed if h.speed is not None else cfg.human_speed, preset=h.preset,
                             controls_at=cfg.admissible) for h in scene_humans(cfg.scene)]


def warm_multi_episode(cfg: EpisodeConfig) -> dict[str, Any]:
    """Build every human's model and TTL oracle (cached on disk by ``reach``, in this process in memory)."""
    for m in _models(cfg):
        get_oracle(m, threshold=cfg.threshold, confidence=cfg.confidence)
    return {"human_speed": cfg.human_speed}


def episode_humans(cfg: EpisodeConfig) -> list[_Human]:
    """Every human of ``cfg``'s scene: its model, driver, learner and oracle (see :class:`_Human`)."""
    out = []
    goals, drivers, b0s = cfg.human_list("goal"), cfg.human_list("driver"), cfg.initial_beliefs()
    for i, (slot, model) in enumerate(zip(scene_humans(cfg.scene), _models(cfg))):
        oracle_box: list = []

        def oracle(model=model, box=oracle_box):
            if not box:
                box.append(get_oracle(model, threshold=cfg.threshold, confidence=cfg.confidence))
            return box[0]
        gi = tuple(model.goal_names).index(goals[i])
        ctx = DriverContext(model, goals[i], _seed(cfg.seed, i), oracle, threshold=cfg.threshold,
                            confidence=cfg.confidence)
        driver = make_driver(drivers[i], ctx)
        out.append(_Human(model, slot.approach, driver, BeliefTracker(model, b0s[i], gi, cfg.threshold),
                          oracle, gi, bool(getattr(driver, "moves_freely", False)),
                          int(np.argmin(np.abs(np.asarray(model.turn_rates, dtype=float))))))
    return out


def _planner(cfg: EpisodeConfig, humans: list[_Human]) -> MultiHumanPlanner:
    config, extra = planner_options(cfg)
    preds, oracles = [], []
    for h in humans:
        names = tuple(h.model.goal_names)
        if cfg.prediction == "set":  # every likely human of each goal (U^t at the exact state), in its frame
            base = OccupancyPredictor(h.model, names, threshold=cfg.threshold, confidence=cfg.confidence,
                                      capsules=config.set_capsules)
        else:
            routes = config.geometry.human_routes_3way() if "right" in names else None
            base = RouteFollowingPredictor(float(h.model.speed), config.geometry, names, routes=routes)
        preds.append(RotatedPredictor(base, h.k))
        oracles.append(_LazyApproachOracle(h))
    goals = tuple(tuple(h.model.goal_names) for h in humans)
    factory = multi_planner_factory(cfg.planner)
    if factory is None:
        return MultiHumanPlanner(cfg.planner, goals, preds, oracles, config, **extra)
    return PluginPlanner(cfg.planner, factory(goals=goals, predictors=preds, oracles=oracles, config=config, **extra),
                         len(humans))


class PluginPlanner:
    """A plug-in planner of several humans (:mod:`contingency.multi.registry`) as the episode calls it: each
    ``plan`` timed (``wall_ms``) and its output checked (a PlannerOutput with finite controls; its plan None
    or a TreePlan): ValueError naming the planner otherwise (the episode records it and brakes)."""

    def __init__(self, name: str, planner: Any, n_humans: int) -> None:
        if not callable(getattr(planner, "plan", None)):
            raise ValueError(f"plug-in planner {name!r}: its factory returned {type(planner).__name__!r}, which has "
                             "no plan(MultiPlannerInput) method")
        self.name, self.inner, self.n_humans = name, planner, n_humans
        self.config = getattr(planner, "config", None)  # its dt / substeps: the episode's control period

    def plan(self, inp: MultiPlannerInput) -> PlannerOutput:
        t0 = time.perf_counter()
        out = self.inner.plan(inp)
        ms = (time.perf_counter() - t0) * 1e3
        where = f"plug-in planner {self.name!r}"
        if not isinstance(out, PlannerOutput):
            raise ValueError(f"{where}: plan() must return a PlannerOutput, got {type(out).__name__}")
        a, d = out.acceleration, out.steering
        if not all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) for v in (a, d)):
            raise ValueError(f"{where}: acceleration and steering must be finite numbers, got {a!r}, {d!r}")
        if out.plan is not None and not isinstance(out.plan, TreePlan):
            raise ValueError(f"{where}: plan must be None or a TreePlan, got {type(out.plan).__name__}")
        diag = out.diagnostics if isinstance(out.diagnostics, PlannerDiagnostics) else PlannerDiagnostics()
        return PlannerOutput(float(a), float(d), out.plan, replace(diag, wall_ms=ms))

    def branch_times(self, inp: MultiPlannerInput) -> list[float]:
        """The plug-in's own (if it has ``branch_times``), else never (inf) for every human."""
        own = getattr(self.inner, "branch_times", None)
        return list(own(inp)) if callable(own) else [math.inf] * self.n_humans


class _LazyApproachOracle:
    """The human's oracle at world poses, built on first use (only the TTL planners ask)."""

    def __init__(self, human: _Human) -> None:
        self.human, self._o = human, None

    def _get(self) -> ApproachOracle:
        if self._o is None:
            self._o = ApproachOracle(self.human.oracle(), self.human.approach)
        return self._o

    def branch_time_s(self, x_h, b) -> float:
        return self._get().branch_time_s(x_h, b)

    def branch_time_bounded_s(self, x_h, b, max_nodes: int):
        return self._get().branch_time_bounded_s(x_h, b, max_nodes)


def episode_world(cfg: EpisodeConfig, humans: list[_Human], n_sub: int = 2) -> MultiWorld:
    """The reset world of ``cfg``'s scene (the robot and every human at their starts; each human moves by its
    model's dynamics rotated to the world, :class:`~reach.scenarios.approaches.ApproachModel`)."""
    moving = [ApproachModel(h.model, h.approach) for h in humans]
    starts = [to_world(np.asarray(s.start, dtype=float), h.k) for s, h in zip(scene_humans(cfg.scene), humans)]
    wkw = {} if cfg.robot_start is None else {"robot_start": cfg.robot_start}
    wcfg = WorldConfig(robot_speed=cfg.robot_speed, model_dt=float(humans[0].model.dt), n_substeps=n_sub, **wkw)
    world = MultiWorld(wcfg, starts, [model_step_fn(m) for m in moving], [float(m.speed) for m in moving])
    world.reset(cfg.seed)
    return world


class _Commit:
    """Commit execution of a :class:`~contingency.multi.planner.TreePlan`: per human, its goal decided at its
    branch step (argmax of its belief then); the controls of the first leaf agreeing with the decisions."""

    def __init__(self, plan: Any, period: int) -> None:
        self.plan, self.period = plan, period
        self.decided: dict[int, str] = {}
        self.events: list = [None] * len(plan.tree.goals)

    def controls(self, k: int, humans: list[_Human], time_s: float) -> tuple[float, float]:
        """The control of model step ``k`` (within the plan: the episode ends with it)."""
        j = k // self.period
        for i, kb in enumerate(self.plan.tree.steps):
            if j >= kb and i not in self.decided:
                kept = self.plan.tree.goals[i]
                b = humans[i].tracker.belief
                names = tuple(humans[i].model.goal_names)
                g = max(kept, key=lambda n: (b[names.index(n)], -kept.index(n)))
                self.decided[i] = g
                self.events[i] = {"goal": g, "time_s": time_s, "belief": float(b[names.index(g)])}
        a, d = leaf_controls(self.plan, self.decided)[j]
        return float(a), float(d)


def run_multi_episode(cfg: EpisodeConfig, video: str | None = None, *, model: Any = None,
                      oracle: Any = None) -> MultiEpisodeRecord:
    """One episode of a several-human scene (see the module docstring); ``video``: path of an animated GIF to
    write (the scene with the nested tree's leaves and each human's belief, per model step); no
    ``model``/``oracle`` override (ValueError: each human builds its own)."""
    if model is not None or oracle is not None:
        raise ValueError(f"scene {cfg.scene!r}: no model= or oracle= override (each human has its own)")
    t_start = time.perf_counter()
    humans = episode_humans(cfg)
    planner = _planner(cfg, humans)
    dt = float(humans[0].model.dt)
    period, n_sub, exact = timing(planner, dt, cfg.n_substeps)
    world = episode_world(cfg, humans, n_sub)
    ttl = [true_goal_ttl_s(h.model, to_approach(x, h.k), h.tracker.belief, h.goal_index, threshold=cfg.threshold,
                           confidence=cfg.confidence) for h, x in zip(humans, world.human_states)]
    a_min = world.config.acceleration_range[0]
    loop = _Loop(cfg, humans, planner, world, period, dt, a_min, frames=video is not None)
    loop.run()
    rec = loop.record(ttl, exact, time.perf_counter() - t_start)
    if video is not None:
        loop.frames.append({"time_s": world.time_s, "robot": world.robot_state, "humans": world.human_states,
                            "plan": None})
        try:
            write_multi_gif(video, loop.frames, world, beliefs=(loop.times, [h.beliefs for h in humans]),
                            goal_names=[tuple(h.model.goal_names) for h in humans], true_goals=cfg.human_list("goal"),
                            confidence=cfg.confidence)
        except OSError as exc:  # the episode is done: its record travels with the error (the CLI prints both)
            exc.record = rec
            raise
    return rec


def _human_actions(world: MultiWorld, humans: list[_Human], k: int) -> list:
    """Each driver's move at step ``k``, asked in its human's approach frame (an action index, or a world pose
    for a driver that moves freely; past its goal region a human keeps its lane)."""
    acts, rs = [], world.robot_state
    for h, x in zip(humans, world.human_states):
        xa = to_approach(x, h.k)
        if h.moves_freely:
            r = np.concatenate([to_approach(rs[:3], h.k), rs[3:]])
            acts.append(to_world(np.asarray(h.driver.next_state(xa, h.tracker.belief, k, r), dtype=float), h.k))
        else:
            acts.append(h.driver.act(xa, h.tracker.belief, k) if h.goal_time_s is None else h.keep_lane)
    return acts


def advance(world: MultiWorld, humans: list[_Human], a: float, d: float, k: int, confidence: float):
    """One closed-loop step of several humans (the episode's and the gymnasium env's): the drivers move, the
    world advances with the robot's (acceleration m/s^2, steering rad), each learner observes its human (in its
    approach frame; no more once the human is in its true goal's region) and the events are recorded."""
    prev = world.human_states
    step = world.advance(a, d, _human_actions(world, humans, k))
    for h, x0, x1 in zip(humans, prev, step.human_states):
        xa0, xa1 = to_approach(x0, h.k), to_approach(x1, h.k)
        if h.goal_time_s is None:
            h.tracker.observe(xa0, xa1)
            if in_goal(h.model, xa1, h.goal_index):
                h.goal_time_s = step.time_s
        b = h.tracker.belief
        h.beliefs.append(float(b[0]))
        if h.conf_t is None and b[h.goal_index] >= confidence:
            h.conf_t = step.time_s
    return step


class _Loop:
    """The closed loop of a several-human episode: plan, act, advance, observe, record."""

    def __init__(self, cfg: EpisodeConfig, humans: list[_Human], planner: MultiHumanPlanner, world: MultiWorld,
                 period: int, dt: float, a_min: float, frames: bool = False) -> None:
        self.cfg, self.humans, self.planner, self.world = cfg, humans, planner, world
        self.frames: list | None = [] if frames else None  # for a video: per step the scene and the last plan
        self.last_plan = None
        self.period, self.dt, self.a_min = period, dt, a_min
        self.commit: _Commit | None = None
        self.a_cmd, self.d_cmd, self.braking = 0.0, 0.0, False
        self.solve_ms, self.wall_ms, self.branch_times, self.failures, self.events = [], [], [], [], []
        self.fallback_kinds: dict[str, int] = {}
        self.successes = 0
        self.first_tb: list | None = None
        self.times, self.robot_states, self.human_states, self.applied = [0.0], [world.robot_state.tolist()], \
            [world.human_states.tolist()], []
        self.min_dist = world.distances()
        self.gap = world.human_gap()
        self.collision_t = self.time_to_goal = None
        self.end_reason = "duration"
        for h in humans:
            b = h.tracker.belief
            h.beliefs.append(float(b[0]))
            h.conf_t = 0.0 if b[h.goal_index] >= cfg.confidence else None

    def _plan(self, k: int) -> None:
        if k % self.period or (self.cfg.execution == "commit" and k):  # commit: plan once, at t = 0
            return
        w, rs = self.world, self.world.robot_state
        bs = [h.tracker.belief for h in self.humans]
        self.braking = False
        try:
            inp = MultiPlannerInput(w.time_s, np.concatenate([rs[:3], [max(rs[3], 0.0)]]), w.human_states,
                                    tuple(planner_belief(b) for b in bs), tuple(np.asarray(b, float) for b in bs))
            out = self.planner.plan(inp)
            diag = out.diagnostics
            self.last_plan = out.plan if out.plan is not None else self.last_plan
            self.a_cmd, self.d_cmd = float(out.acceleration), float(out.steering)
            self.solve_ms.append(float(diag.solve_ms))
            self.wall_ms.append(float(diag.wall_ms))
            self.successes += bool(diag.success)
            self.branch_times.append(json_time(diag.branch_time_s))
            if self.first_tb is None:
                self.first_tb = self.planner.branch_times(inp) if out.plan is None else list(out.plan.branch_times_s)
            if diag.fallback:
                self.fallback_kinds[diag.fallback] = self.fallback_kinds.get(diag.fallback, 0) + 1
                self.events.append({"time_s": w.time_s, "fallback": str(diag.fallback), "status": str(diag.status)})
            if self.cfg.execution == "commit":
                if out.plan is None:
                    self.braking = True
                    if not diag.fallback:  # (a plug-in's plan() without a TreePlan)
                        self.failures.append({"time_s": w.time_s, "error": "no plan to commit to (commit execution "
                                              "needs a TreePlan): braking"})
                else:
                    self.commit = _Commit(out.plan, self.period)
        except BaseException as exc:  # noqa: BLE001 - a planner failure: record it, brake, go on
            if interrupts.is_interrupt(exc):
                raise interrupts.Interrupted(interrupts.requested()) from None
            self.failures.append({"time_s": w.time_s, "error": f"{type(exc).__name__}: {exc}"})
            self.fallback_kinds["brake"] = self.fallback_kinds.get("brake", 0) + 1
            self.braking = True
        if interrupts.requested() is not None:
            raise interrupts.Interrupted(interrupts.requested())

    def _act(self, k: int) -> tuple[float, float]:
        rs = self.world.robot_state
        if self.commit is not None and not self.braking:
            self.a_cmd, self.d_cmd = self.commit.controls(k, self.humans, self.world.time_s)
        a, d = brake(rs, self.dt, self.a_min) if self.braking else (self.a_cmd, self.d_cmd)
        return max(a, -max(rs[3], 0.0) / self.dt), d

    def run(self) -> None:
        cfg = self.cfg
        for k in range(int(round(cfg.duration_s / self.dt))):
            if self.commit is not None and k // self.period >= self.commit.plan.controls.shape[1]:
                self.end_reason = "plan-end"  # the committed plan has no control left (as for one human)
                break
            self._plan(k)
            a, d = self._act(k)
            if self.frames is not None:
                w = self.world
                self.frames.append({"time_s": w.time_s, "robot": w.robot_state, "humans": w.human_states,
                                    "plan": self.last_plan})
            step = advance(self.world, self.humans, a, d, k, cfg.confidence)
            self.times.append(step.time_s)
            self.robot_states.append(step.robot_state.tolist())
            self.human_states.append(step.human_states.tolist())
            self.applied.append([float(v) for v in step.applied_action])
            self.min_dist = np.minimum(self.min_dist, step.min_distance_m)
            self.gap = min(self.gap, step.human_gap_m)
            if step.crashed:
                self.collision_t, self.end_reason = step.time_s, "collision"
                break
            if self.time_to_goal is None and self.world.reached_goal():
                self.time_to_goal = step.time_s
                if cfg.stop_at_goal:
                    self.end_reason = "goal"
                    break

    def _human_rows(self, ttl: list) -> list[dict]:
        cfg, rows = self.cfg, []
        goals, drivers = cfg.human_list("goal"), cfg.human_list("driver")
        t_end = self.world.time_s
        for i, h in enumerate(self.humans):
            bt = json_time(self.first_tb[i]) if self.first_tb is not None and cfg.planner in _TTL else None
            held = None
            if bt is not None:  # a finite branch time of a TTL planner (never branching certifies nothing)
                t_b = self.first_tb[i]
                if h.conf_t is not None and h.conf_t <= t_b + 1e-9:
                    held = True
                elif t_end >= t_b - 1e-9:
                    held = False
            obs = h.tracker.summary()
            rows.append({"goal": goals[i], "driver": drivers[i], "prior": float(cfg.initial_beliefs()[i][0]),
                         "approach": h.approach,
                         "confidence_reached_s": h.conf_t, "ttl_true_goal_s": json_time(ttl[i][0]),
                         "ttl_true_goal_exact": ttl[i][1], "branch_time_used_s": bt, "guarantee_held": held,
                         "inside_ut_share": obs["inside_ut_share"], "min_distance_m": float(self.min_dist[i]),
                         "human_goal_reached_s": h.goal_time_s, "belief": h.beliefs,
                         "driver_fallback_steps": int(getattr(h.driver, "fallback_steps", 0))})
        return rows

    def record(self, ttl: list, exact: bool, elapsed_s: float) -> MultiEpisodeRecord:
        cfg, w = self.cfg, self.world
        rows = self._human_rows(ttl)
        confs = [r["confidence_reached_s"] for r in rows]
        helds = [r["guarantee_held"] for r in rows]
        return MultiEpisodeRecord(
            config=cfg.to_dict(), collision=self.collision_t is not None, collision_time_s=self.collision_t,
            min_distance_m=float(np.min(self.min_dist)), goal_distance_m=w.goal_distance(),
            reached_goal=self.time_to_goal is not None, time_to_goal_s=self.time_to_goal,
            confidence_reached_s=None if any(c is None for c in confs) else max(confs),
            branch_time_s=self.branch_times[0] if self.branch_times else None, branch_times_s=self.branch_times,
            solve_ms_median=percentile(self.solve_ms, 50), solve_ms_p95=percentile(self.solve_ms, 95),
            solve_ms_max=max(self.solve_ms) if self.solve_ms else None, wall_ms_median=percentile(self.wall_ms, 50),
            solver_successes=self.successes, fallbacks=sum(self.fallback_kinds.values()),
            fallback_kinds=self.fallback_kinds, fallback_events=self.events, planner_failures=self.failures,
            driver_fallback_steps=sum(r["driver_fallback_steps"] for r in rows),
            human_goal_reached_s=None, steps=len(self.applied), duration_s=w.time_s, sim_dt_s=w.config.sim_dt,
            control_period_s=self.period * self.dt, plan_exact_execution=exact, times_s=self.times,
            belief=rows[0]["belief"], human_actions=[], observed_actions=[], robot_states=self.robot_states,
            human_states=self.human_states, elapsed_s=elapsed_s, execution=cfg.execution, end_reason=self.end_reason,
            applied_controls=self.applied,
            guarantee_held=None if all(v is None for v in helds) else all(v for v in helds if v is not None),
            branch_time_used_s=min((r["branch_time_used_s"] for r in rows if r["branch_time_used_s"] is not None),
                                   default=None),
            admissible="state", inside_ut_share=min((r["inside_ut_share"] for r in rows
                                                     if r["inside_ut_share"] is not None), default=None),
            humans=rows, human_gap_min_m=float(self.gap),
            decisions=list(self.commit.events) if self.commit is not None else [])
