"""``collision-seeking``: a likely human who steers, inside ``U^t``, towards the robot.

At every model step the human takes a control of ``U^t(x) = {u : P(u | x; g*) >= delta}`` at its exact
state (true goal ``g*``, ``delta`` the episode's ``threshold``): the humans the branch time and the set
predictions are certified for. Among them it picks the first control of the admissible sequence that
brings its footprint closest to the robot's over a lookahead: a beam search over admissible sequences
(``lookahead`` model steps, the ``beam`` sequences with the smallest clearance kept per level; clearance =
the planner's capsule model, :func:`contingency.road.footprints.collision_clearance`, margin 0) against the
robot's future as the robot last planned it (:meth:`observe_robot`: the shared segment, then the branch of
the hypothesis the robot believes most likely now, the one it would take). Against a committed plan that
future is the plan itself; in receding execution it is the latest replan. Before any plan, or past the
plan's end, the robot is held where it was last planned to be. Ties: the more likely control, then the
lower index. Once its goal region is reached the closed loop keeps its lane (as for every driver).
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from contingency.drivers.model import Driver
from contingency.road.footprints import collision_clearance

__all__ = ["CollisionSeekingDriver"]


class CollisionSeekingDriver(Driver):
    """See the module docstring. ``lookahead``: model steps searched (default 25: 2.5 s); ``beam``: sequences
    kept per level (default 48)."""

    name = "collision-seeking"
    lookahead: int = 25
    beam: int = 48
    sees_robot = True

    def reset(self) -> None:
        super().reset()
        self._future: dict[str, tuple[np.ndarray, np.ndarray]] | None = None

    def observe_robot(self, branches: Mapping[str, tuple[np.ndarray, np.ndarray]] | None) -> None:
        """The robot's planned future per hypothesis: ``{h: (times (n,) s, poses (n, >=3))}`` (absolute
        episode time; the shared segment followed by h's branch). None: no new plan (keep the last)."""
        if branches:
            self._future = {h: (np.asarray(t, float), np.asarray(p, float)[:, :3]) for h, (t, p) in branches.items()}

    def _robot_at(self, times: np.ndarray, belief: np.ndarray) -> np.ndarray:
        names = list(self._future)
        goals = list(self.model.goal_names)
        order = [names.index(goals[i]) for i in np.argsort(-np.asarray(belief), kind="stable") if goals[i] in names]
        t, p = self._future[names[order[0] if order else 0]]
        head = np.unwrap(p[:, 2])
        return np.column_stack([np.interp(times, t, p[:, 0]), np.interp(times, t, p[:, 1]),
                                np.interp(times, t, head)])

    def _admissible(self, x: np.ndarray) -> np.ndarray:
        p = np.asarray(self.model.likelihood(x), dtype=float)[:, :, self.goal_index]
        adm = p >= float(self.ctx.threshold) - 1e-12
        none = ~adm.any(axis=1)
        adm[none, np.argmax(p[none], axis=1)] = True  # the most likely control is always legal
        return adm

    def act(self, x_h: np.ndarray, belief: np.ndarray, step: int) -> int:
        x = np.asarray(x_h, dtype=float).reshape(1, 3)
        p0 = self.probabilities(x[0])
        adm0 = self._admissible(x)[0]
        if self._future is None or adm0.sum() == 1:
            return int(np.argmax(np.where(adm0, p0, -1.0)))
        dt = float(self.model.dt)
        robot = self._robot_at(step * dt + dt * np.arange(1, self.lookahead + 1), belief)
        front = x
        first = np.full(1, -1, dtype=np.int64)
        score = np.full(1, np.inf)
        for d in range(self.lookahead):
            adm = adm0[None] if d == 0 else self._admissible(front)
            rows, us = np.nonzero(adm)
            nxt = np.asarray(self.model.step(front[rows], us), dtype=float)
            c = collision_clearance(np.repeat(robot[d][None], len(rows), axis=0), nxt, "capsule")
            first = us if d == 0 else first[rows]
            score = np.minimum(score[rows], c)
            front = nxt
            if front.shape[0] > self.beam:
                keep = np.argsort(score, kind="stable")[: self.beam]
                front, first, score = front[keep], first[keep], score[keep]
        best = np.flatnonzero(score <= score.min() + 1e-9)
        cands = np.unique(first[best])
        return int(cands[np.argmax(p0[cands])])
