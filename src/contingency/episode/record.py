"""What one episode measured (:class:`EpisodeRecord`); distances in m, times in s."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["EpisodeRecord", "PaperEpisodeRecord", "TIMING_FIELDS", "json_time", "percentile"]

TIMING_FIELDS = ("solve_ms_median", "solve_ms_p95", "solve_ms_max", "wall_ms_median", "elapsed_s")
"""Record fields that measure wall time (they differ between otherwise identical runs)."""


def json_time(t: float | None) -> float | None:
    """``t`` (s) as JSON: None for a missing or infinite time."""
    return None if t is None or not math.isfinite(t) else float(t)


def percentile(xs: list, q: float) -> float | None:
    """The ``q``-th percentile of ``xs``, None when empty."""
    return float(np.percentile(xs, q)) if xs else None


@dataclass
class EpisodeRecord:
    """What one episode measured. Distances in m (signed: negative = footprints overlap), times in s.

    ``branch_times_s`` holds the planner's branch time at every step (``None`` = infinite: never
    branch); ``branch_time_s`` is the one used at the first step. ``belief`` is b("straight") at
    ``times_s``. Trajectories are ``robot_states`` (x, y, heading, speed) and ``human_states``
    (x, y, phi) at ``times_s``; ``human_actions``, ``observed_actions`` and ``applied_controls``
    (the robot's (acceleration m/s^2, steering rad) as the simulator applied them) per step.
    Commit execution: ``chosen_branch`` (hypothesis name, None if the plan never branched),
    ``belief_at_branch`` (b("straight") when the branch was taken) and ``branch_taken_s``.
    ``end_reason``: "collision", "goal", "duration" or "plan-end". ``fallback_events``: one
    {time_s, fallback, status} per planner call that returned its own fallback (the solver status says why).
    ``human_actions`` is -1 at every step of a driver that moves freely (no model action).
    Where the guarantee holds (:class:`contingency.human.belief.BeliefTracker`): ``inside_ut_share``,
    ``guarantee_held``, ``branch_time_used_s`` (module docstring); ``ttl_true_goal_s``: the exact worst-case
    TTL of the true goal from the start (None: infinite, i.e. not learnt within the horizon, or the exact
    search did not finish: ``ttl_true_goal_exact`` false; ``confidence_reached_s`` is when the belief got
    there); ``ttl_bounded_answers``: the branch-time answers of this episode that were the oracle's sound
    upper bound instead of the exact search's value (None: no TTL oracle was used); ``admissible``: where the
    analysis' ``U^t`` evaluates ``P`` ("state" | "node"); ``ttl_countdown_replans``: adaptive-ttl's
    replans answered by its counted-down start TTL because the exact re-query outgrew its budget (None for
    other planners); ``observed_exact_share`` (share of
    steps a model action explains exactly), ``observation_residual_max_m`` / ``_mean_m`` /
    ``observation_residual_heading_max_rad`` (distance from the observation to the nearest model
    successor at the model's speed) and ``observed_action_likelihoods`` (``P(u_obs | x, g_true)`` per
    observed step, kept with ``traces=False``). ``certified_min_distance_m`` (commit execution, highway
    scene): a sound lower bound of the signed footprint distance between the committed plan and EVERY human
    whose every action lies in ``U^t`` (exact state, true goal), at every model step
    (:mod:`contingency.episode.certify`; >= 0 certifies no overlap), with ``certified_branches`` the
    branches the robot may take for those humans; None in receding execution.
    """

    config: dict
    collision: bool
    collision_time_s: float | None
    min_distance_m: float
    goal_distance_m: float
    reached_goal: bool
    time_to_goal_s: float | None
    confidence_reached_s: float | None
    branch_time_s: float | None
    branch_times_s: list
    solve_ms_median: float | None
    solve_ms_p95: float | None
    solve_ms_max: float | None
    wall_ms_median: float | None
    solver_successes: int
    fallbacks: int
    fallback_kinds: dict
    fallback_events: list
    planner_failures: list
    driver_fallback_steps: int
    human_goal_reached_s: float | None
    steps: int
    duration_s: float
    sim_dt_s: float
    control_period_s: float
    plan_exact_execution: bool
    times_s: list
    belief: list
    human_actions: list
    observed_actions: list
    robot_states: list
    human_states: list
    elapsed_s: float
    execution: str = "receding"
    end_reason: str = "duration"
    chosen_branch: str | None = None
    belief_at_branch: float | None = None
    branch_taken_s: float | None = None
    applied_controls: list = field(default_factory=list)
    # humans the analysis did not assume (contingency.human.belief; see the module docstring)
    inside_ut_share: float | None = None
    guarantee_held: bool | None = None
    branch_time_used_s: float | None = None
    ttl_countdown_replans: int | None = None
    ttl_true_goal_s: float | None = None
    ttl_true_goal_exact: bool | None = None
    ttl_bounded_answers: int | None = None
    admissible: str | None = None
    observed_exact_share: float | None = None
    observation_residual_max_m: float | None = None
    observation_residual_mean_m: float | None = None
    observation_residual_heading_max_rad: float | None = None
    observed_action_likelihoods: list = field(default_factory=list)
    certified_min_distance_m: float | None = None
    certified_branches: list | None = None
    frames: list = field(default_factory=list, repr=False)

    def to_dict(self, traces: bool = True) -> dict:
        """JSON-able dict (no NaN/inf: an infinite or missing time is ``None``); ``traces=False`` drops
        the per-step lists except the belief."""
        d = {k: v for k, v in self.__dict__.items() if k != "frames"}
        if not traces:
            for k in ("robot_states", "human_states", "human_actions", "observed_actions", "branch_times_s",
                      "applied_controls"):
                d.pop(k)
        return d


@dataclass
class PaperEpisodeRecord(EpisodeRecord):
    """An episode of the paper scene's Table I protocol (:mod:`contingency.paper.protocol`): the record
    plus the paper's metrics. ``paper_efficiency_m`` / ``paper_safety_m``: the reference's metrics (m);
    ``footprint_min_distance_m``: the exact footprints' minimum signed distance (m); ``k_b``: the branch
    waypoint (None: no plan); ``requested_branch_time_s``: the branch time asked of the planner (None:
    never branch); ``observations`` / ``observations_used``: how the belief at the branch was learnt and
    from how many observations; ``plan_ms``: the planner call's wall time; ``chosen_is_true_goal``: None
    when the plan never branched."""

    scene: str = "paper"
    paper_efficiency_m: float | None = None
    paper_safety_m: float | None = None
    footprint_min_distance_m: float | None = None
    footprint_collision: bool | None = None
    k_b: int | None = None
    requested_branch_time_s: float | None = None
    observations: str | None = None
    observations_used: int = 0
    plan_ms: float | None = None
    plan_cache_hit: bool = False
    planner_status: str = ""
    chosen_is_true_goal: bool | None = None
