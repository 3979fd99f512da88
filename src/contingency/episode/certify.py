"""The certified minimum distance of a committed plan: a sound lower bound, over EVERY likely human, of the
signed distance between the robot's and the human's footprints.

The humans: the human's true goal ``g*``, its start state, and every control sequence whose every control
lies in ``U^t = {u : P(u | x; g*) >= delta}`` at the exact state (keep-lane once inside the goal region):
the humans the branch time is certified for. Their positions: :func:`reach.forward_occupancy` from the start
(boxes per model step). The robot: the committed plan's controls rolled out with the planner's own Euler
frames (what the simulator executes, bit for bit up to rounding: tested against the trace), at every
model step. Which branch the robot takes is the argmax of its belief at the branch instant, which the human
decides: the joint states (human state, belief) at that instant are enumerated exactly (bit-equal states
merged) while they fit a budget, then bounded by reach's box abstraction of the belief; if every one of
them has the true goal most likely, only that branch counts, else (or if a human may reach its goal region
first) every branch does.

The bound per model step is :func:`contingency.human.occupancy.boxes_clearance` (robot rectangle against the
capsule covering each box's footprints); the result is its minimum over the plan. >= 0 certifies that no
likely human's footprint overlaps the robot's at any model step of the plan (0.1 s apart); between steps
the cars move at most (v_robot + v_human) * dt / 2 (0.8 m at 10 + 6 m/s), which the planners' 0.5 m margin
and the capsule's slack over the rectangle partly cover: the certificate is at the model steps.
"""
from __future__ import annotations

from typing import Any, Optional

import numpy as np

from reach.abstraction import AbstractionUnavailable, worst_log_odds_after

from contingency.human.model import in_goal
from contingency.human.occupancy import OccupancyPredictor, boxes_clearance
from contingency.road.bicycle import bicycle_step

__all__ = ["certified_min_distance", "possible_branches", "robot_rollout"]

JOINT_BUDGET = 50_000
"""Largest joint frontier (states) of the branch-instant enumeration before reach's box abstraction of the
belief (:func:`reach.abstraction.worst_log_odds_after`) bounds the rest (every branch counts where it cannot
prove the true goal most likely)."""


def robot_rollout(x0: np.ndarray, controls: np.ndarray, period: int, frame_dt: float, frames: int) -> np.ndarray:
    """Robot states (1 + len(controls) * period, 4) at every model step: each control held ``period`` model
    steps, each model step ``frames`` Euler frames of ``frame_dt`` s (the planner's bicycle)."""
    out = [np.asarray(x0, dtype=float)[:4]]
    s = out[0]
    for u in np.asarray(controls, dtype=float).reshape(-1, 2):
        for _ in range(period):
            s = np.array(bicycle_step(s, u, frame_dt * frames, frames), dtype=float)
            s[3] = max(s[3], 0.0)
            out.append(s)
    return np.array(out)


def _goal_within(model: Any, x_h0: np.ndarray, steps: int) -> bool:
    """Whether a human at the model's speed could reach some goal region within ``steps`` model steps."""
    reach_m = float(model.speed) * float(model.dt) * steps
    pad = 0.5 * max(ax.spacing for ax in model.human.axes[:2]) * np.sqrt(2.0)
    return any(np.hypot(g.x - x_h0[0], g.y - x_h0[1]) - g.radius - pad <= reach_m for g in model.config.goals)


def possible_branches(model: Any, x_h0: np.ndarray, b0: np.ndarray, goal_index: int, threshold: float,
                      steps: int, names: tuple, budget: int = JOINT_BUDGET) -> tuple[str, ...]:
    """The hypotheses the robot may branch to: argmax belief after ``steps`` model steps of every likely
    human (exact joint enumeration; every name where it cannot decide)."""
    if steps <= 0:
        return (names[int(np.argmax(b0))],)
    sys_ = model.system
    q = model.query(goal_index, "max", threshold)
    z = np.concatenate([np.asarray(x_h0, float), model.learner.from_belief(np.asarray(b0, float)[None])[0]])[None]
    sd = sys_.state_dim
    goal_test = getattr(getattr(model, "human", None), "in_goal", None)
    level, pruned = 0, False
    for _ in range(steps):
        inside = goal_test(z[:, :sd], goal_index) if goal_test is not None else \
            [in_goal(model, x, goal_index) for x in z[:, :sd]]
        if np.any(inside):
            return tuple(names)  # the belief freezes there: not modelled by the enumeration
        adm = q.admissible(z[:, :sd], sys_)
        z = np.unique(np.concatenate([sys_.step(z[adm[:, u]], u) for u in range(sys_.n_controls)
                                      if adm[:, u].any()]), axis=0)
        level += 1
        # a state whose true goal leads every other by more than the remaining steps can take away is
        # proven: one admissible step moves log b_j - log b_g* by at most log(1 / delta) (P(u | x; g*) >=
        # delta, P(u | x; j) <= 1), and a frozen belief (goal region) moves not at all
        if threshold > 0:
            lb = np.log(np.maximum(model.learner.to_belief(z[:, sd:]), 1e-300))
            lead = np.delete(lb, goal_index, axis=1).max(axis=1) - lb[:, goal_index]
            keep = lead > -(steps - level) * np.log(1.0 / threshold) - 1e-9
            pruned = pruned or not keep.all()
            z = z[keep]
            if z.shape[0] == 0:
                return (model.goal_names[goal_index],)
        if z.shape[0] > budget and level < steps and not _goal_within(model, x_h0, steps):
            # the rest by reach's box abstraction of the belief (no goal region within reach: the belief
            # is updated at every step, as the abstraction assumes)
            try:
                worst = worst_log_odds_after(sys_, q, z, level, steps)
            except AbstractionUnavailable:
                return tuple(names)
            return (model.goal_names[goal_index],) if np.all(worst < 0) else tuple(names)
        if z.shape[0] > budget:
            return tuple(names)
    b = model.learner.to_belief(z[:, sd:])
    best = set(np.argmax(b, axis=1).tolist()) | ({goal_index} if pruned else set())
    gn = list(model.goal_names)
    return tuple(gn[i] for i in sorted(best))


def certified_min_distance(model: Any, x_h0: np.ndarray, b0: np.ndarray, goal: str, threshold: float,
                           robot0: np.ndarray, tree: Optional[tuple], period: int, frame_dt: float, frames: int,
                           braked: Optional[np.ndarray] = None, confidence: float = 0.9) -> tuple[float, tuple]:
    """(certified minimum signed distance m, the branches counted) of a committed plan ``tree`` = (shared
    controls (k_b, 2), {hypothesis: branch controls (n, 2)}); ``braked``: the robot's executed states when it
    braked instead (no plan: its path does not depend on the human). See the module docstring."""
    names = tuple(model.goal_names)
    g = names.index(goal)
    if tree is None:
        robots, counted = [np.asarray(braked, float)], ()
    else:
        shared, branches = tree
        kb = len(shared)
        counted = possible_branches(model, x_h0, b0, g, threshold, kb * period, tuple(branches))
        robots = [robot_rollout(robot0, np.vstack([shared.reshape(-1, 2), branches[h].reshape(-1, 2)]), period,
                                frame_dt, frames) for h in counted]
    steps = max(len(r) for r in robots) - 1
    pred = OccupancyPredictor(model, (goal,), threshold=threshold, confidence=confidence)  # the true goal's only
    occ = pred.occupancy(np.asarray(x_h0, float), steps)[goal]
    best = np.inf
    for r in robots:
        for j in range(len(r)):
            best = min(best, boxes_clearance(r[j, :3], occ.boxes[j]))
    return float(best), counted
