"""The closed-loop episode loop (:func:`run_episode`); see :mod:`contingency.episode` for the protocol."""
from __future__ import annotations

import math
import time

import numpy as np

from contingency.human.belief import BeliefTracker
from contingency.drivers.model import DriverContext
from contingency.drivers.registry import make_driver
from contingency.episode.config import EpisodeConfig, TTL_PLANNERS
from contingency.episode.execution import brake, _branch_len, commit_tree
from contingency.episode.record import EpisodeRecord, _json_time
from contingency.episode.schedule import timing
from contingency.episode.setup import (admissible_of, bounded_answers, build_planner, episode_model, get_oracle,
                                       oracle_options, planner_belief, true_goal_ttl_s)
from contingency.human.model import in_goal, start_pose
from contingency.sim.world import IntersectionWorld, WorldConfig, model_step_fn

__all__ = ["run_episode"]


def _percentile(xs: list, q: float) -> float | None:
    return float(np.percentile(xs, q)) if xs else None


def _bounded_delta(before: int | None, after: int | None) -> int | None:
    if after is None:
        return None
    return after - (before or 0)


def run_episode(cfg: EpisodeConfig, video: str | None = None, *, model=None, oracle=None) -> EpisodeRecord:
    """Run one closed-loop episode and return its record; ``video`` = path of a GIF to write.

    ``model``/``oracle`` override the ``reach`` human model (default ``build_model("highway")`` at
    ``cfg.human_speed``) and the TTL oracle (default ``ttl_oracle(model)``, built only if needed).
    """
    from contingency.planners.base import PlannerInput

    if not isinstance(cfg, EpisodeConfig):
        raise ValueError(f"cfg must be an EpisodeConfig, got {type(cfg).__name__}")
    if cfg.scene == "paper":
        from contingency.paper.protocol import run_paper_episode

        return run_paper_episode(cfg)
    t_start = time.perf_counter()
    if model is None:
        model = episode_model(cfg)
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
    driver = make_driver(cfg.driver, DriverContext(model, cfg.goal, cfg.seed, oracle_factory,
                                                   threshold=cfg.threshold, confidence=cfg.confidence))

    b0 = cfg.initial_belief()
    ttl_true, ttl_true_exact = true_goal_ttl_s(model, world.human_state, b0, goal_index, threshold=cfg.threshold,
                                               confidence=cfg.confidence)
    tracker = BeliefTracker(model, b0, goal_index, cfg.threshold)
    free = bool(getattr(driver, "moves_freely", False))
    x_h = world.human_state
    history = [x_h]
    times, beliefs = [0.0], [float(cfg.prior)]
    robot_states, human_states = [world.robot_state.tolist()], [x_h.tolist()]
    human_actions, seen_actions, branch_times = [], [], []
    solve_ms, wall_ms, failures, frames = [], [], [], []
    fallback_kinds: dict[str, int] = {}
    fallback_events: list[dict] = []
    successes = 0
    min_dist = world.distance()
    collision, collision_t, time_to_goal = False, None, None
    conf_t = 0.0 if b0[goal_index] >= cfg.confidence else None
    n_steps = int(round(cfg.duration_s / dt))
    a_min = wcfg.acceleration_range[0]

    a_cmd, d_cmd, braking = 0.0, 0.0, False
    human_goal_t = None
    keep_lane = int(np.argmin(np.abs(np.asarray(model.turn_rates, dtype=float))))
    commit = cfg.execution == "commit"
    names = tuple(model.goal_names)
    tree = None  # commit: (shared controls (k_b, 2), {hypothesis: branch controls (n, 2)})
    chosen, b_branch, t_branch = None, None, None
    end_reason = "duration"
    applied = []

    for k in range(n_steps):
        b = tracker.belief
        rs = world.robot_state
        plan = None
        j = k // period  # index of the control period (commit: of the plan's control)
        if commit and tree is not None and j >= len(tree[0]) + _branch_len(tree):
            end_reason = "plan-end"
            break
        if k % period == 0 and (not commit or k == 0):
            braking, recorded = False, False
            try:
                inp = PlannerInput(time_s=world.time_s, robot_state=np.concatenate([rs[:3], [max(rs[3], 0.0)]]),
                                   human_history=np.array(history), belief=planner_belief(b))
                out = planner.plan(inp)
                a_cmd, d_cmd = float(out.acceleration), float(out.steering)
                if not (math.isfinite(a_cmd) and math.isfinite(d_cmd)):
                    raise ValueError(f"planner returned a non-finite control ({a_cmd}, {d_cmd})")
                diag = out.diagnostics
                plan = out.plan
                solve_ms.append(float(diag.solve_ms))
                wall_ms.append(float(diag.wall_ms))
                successes += bool(diag.success)
                branch_times.append(_json_time(diag.branch_time_s))
                recorded = True
                if diag.fallback:
                    fallback_kinds[diag.fallback] = fallback_kinds.get(diag.fallback, 0) + 1
                    fallback_events.append({"time_s": world.time_s, "fallback": str(diag.fallback),
                                            "status": str(diag.status)})
                if commit:
                    if plan is None and diag.fallback:  # the planner's own fallback: no tree to commit to
                        braking = True
                    else:
                        tree = commit_tree(plan, period * dt, names)
            except Exception as exc:  # noqa: BLE001 - any planner failure: record it, brake, go on
                failures.append({"time_s": world.time_s, "error": f"{type(exc).__name__}: {exc}"})
                fallback_kinds["brake"] = fallback_kinds.get("brake", 0) + 1
                if not recorded:
                    branch_times.append(None)
                braking = True
        if commit and tree is not None and not braking:
            shared_u, branches_u = tree
            kb = len(shared_u)
            if j < kb:
                a_cmd, d_cmd = (float(v) for v in shared_u[j])
            else:
                if chosen is None:  # the branch instant: argmax belief (first hypothesis on a tie)
                    chosen, b_branch, t_branch = names[int(np.argmax(b))], float(b[0]), world.time_s
                a_cmd, d_cmd = (float(v) for v in branches_u[chosen][j - kb])
        a, d = brake(rs, dt, a_min) if braking else (a_cmd, d_cmd)
        a = max(a, -max(rs[3], 0.0) / dt)  # never reverse: the planners' model keeps speed >= 0
        if video is not None:
            frames.append({"time_s": world.time_s, "robot": rs.copy(), "human": x_h.copy(),
                           "plan": plan if plan is not None else (frames[-1]["plan"] if frames else None),
                           "belief": b.copy()})

        if free:  # a pose one step ahead (it keeps following its lane past its goal)
            u = driver.next_state(x_h, b, k, rs)
        else:
            u = driver.act(x_h, b, k) if human_goal_t is None else keep_lane
        step = world.advance(a, d, u)
        if human_goal_t is None:
            u_seen = tracker.observe(x_h, step.human_state).action
        else:
            u_seen = tracker.nearest_action(x_h, step.human_state)
        x_h = step.human_state
        history.append(x_h)
        b_new = tracker.belief

        times.append(step.time_s)
        beliefs.append(float(b_new[0]))
        robot_states.append(step.robot_state.tolist())
        human_states.append(x_h.tolist())
        human_actions.append(-1 if free else int(u))
        seen_actions.append(int(u_seen))
        min_dist = min(min_dist, step.min_distance_m)
        if conf_t is None and b_new[goal_index] >= cfg.confidence:
            conf_t = step.time_s
        if human_goal_t is None and in_goal(model, x_h, goal_index):
            human_goal_t = step.time_s
        applied.append([float(v) for v in step.applied_action])
        if step.crashed:
            collision, collision_t, end_reason = True, step.time_s, "collision"
            break
        if time_to_goal is None and world.reached_goal():
            time_to_goal = step.time_s
            if cfg.stop_at_goal:
                end_reason = "goal"
                break

    if video is not None:
        from contingency.sim.animation import write_gif

        frames.append({"time_s": world.time_s, "robot": world.robot_state, "human": x_h.copy(), "plan": None,
                       "belief": tracker.belief})
        write_gif(video, frames, world, beliefs=(times, beliefs), goal=cfg.goal)

    obs = tracker.summary()
    bt_used = None
    if cfg.planner in TTL_PLANNERS and branch_times:
        bt_used = branch_times[0]
    held = None
    if bt_used is not None:
        if conf_t is not None and conf_t <= bt_used + 1e-9:
            held = True
        elif world.time_s >= bt_used - 1e-9:
            held = False
    return EpisodeRecord(
        config=cfg.to_dict(),
        collision=collision,
        collision_time_s=collision_t,
        min_distance_m=float(min_dist),
        goal_distance_m=world.goal_distance(),
        reached_goal=time_to_goal is not None,
        time_to_goal_s=time_to_goal,
        confidence_reached_s=conf_t,
        branch_time_s=branch_times[0] if branch_times else None,
        branch_times_s=branch_times,
        solve_ms_median=_percentile(solve_ms, 50),
        solve_ms_p95=_percentile(solve_ms, 95),
        solve_ms_max=max(solve_ms) if solve_ms else None,
        wall_ms_median=_percentile(wall_ms, 50),
        solver_successes=successes,
        fallbacks=sum(fallback_kinds.values()),
        fallback_kinds=fallback_kinds,
        fallback_events=fallback_events,
        planner_failures=failures,
        driver_fallback_steps=int(getattr(driver, "fallback_steps", 0)),
        human_goal_reached_s=human_goal_t,
        steps=len(human_actions),
        duration_s=world.time_s,
        sim_dt_s=wcfg.sim_dt,
        control_period_s=period * dt,
        plan_exact_execution=exact,
        times_s=times,
        belief=beliefs,
        human_actions=human_actions,
        observed_actions=seen_actions,
        robot_states=robot_states,
        human_states=human_states,
        elapsed_s=time.perf_counter() - t_start,
        execution=cfg.execution,
        end_reason=end_reason,
        chosen_branch=chosen,
        belief_at_branch=b_branch,
        branch_taken_s=t_branch,
        applied_controls=applied,
        inside_ut_share=obs["inside_ut_share"],
        guarantee_held=held,
        ttl_true_goal_s=_json_time(ttl_true),
        ttl_true_goal_exact=ttl_true_exact,
        ttl_bounded_answers=_bounded_delta(bounded0[0], bounded_answers(oracle_box)),
        admissible=admissible_of(model),
        branch_time_used_s=bt_used,
        ttl_countdown_replans=getattr(getattr(planner, "policy", None), "countdown_replans", None),
        observed_exact_share=obs["observed_exact_share"],
        observation_residual_max_m=obs["observation_residual_max_m"],
        observation_residual_mean_m=obs["observation_residual_mean_m"],
        observation_residual_heading_max_rad=obs["observation_residual_heading_max_rad"],
        observed_action_likelihoods=obs["observed_action_likelihoods"],
        frames=frames,
    )
