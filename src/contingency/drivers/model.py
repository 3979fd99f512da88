"""Simulated human drivers for the oncoming Dubins car, chosen by name.

A driver picks the human's turn-rate *index* (into ``model.turn_rates``) once per model step from the
human's exact state ``x_h = (x m, y m, phi rad)`` (intersection frame), the robot's current belief
``b`` (K,) (ordered as ``model.goal_names``) and the step index ``k`` (time ``k * model.dt`` s).

Built in:
- ``noisily-rational``: samples ``u ~ P(u | x_h, g_true)`` (the model's Boltzmann likelihood) with its own
  ``numpy.random.Generator`` seeded from the context seed;
- ``rational``: the most likely action ``argmax_u P(u | x_h, g_true)`` (lowest index on ties);
- ``adversarial``: adversarial-but-legal: inside ``U^t = {u : P(u | x_h, g_true) >= delta}`` (delta =
  ``DriverContext.threshold``, the episode's ``threshold``), the action that delays the robot's learning
  most, read from the ``reach`` TTL oracle's grid solution (``oracle.best_action(goal_index, x_h, b, k)``,
  k = steps since the start, i.e. into the oracle's horizon). Legality is checked at the exact state
  against the likelihood the robot's learner uses; where the oracle has no answer (``None``) or its
  action is not in ``U^t`` there (the grid answers at its nodes), the driver takes the most likely action
  and counts it in ``fallback_steps``.
- ``worst-case``: the human who realises the exact worst-case TTL of its true goal: inside ``U^t`` (the
  model's own set, delta = ``DriverContext.threshold``), the action whose successor keeps the remaining
  exact TTL largest (:mod:`contingency.drivers.worst_case`).

Humans the analysis did not assume (``idm``, ``late-decider``, ``lane-drift``, ``beta-mismatch``,
``beta-mismatch-3``) live in :mod:`contingency.drivers.off_model`; the first three
move freely (``moves_freely``: ``next_state(...)`` returns a pose instead of an action index).
Both are registered by name in :mod:`contingency.drivers.registry`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np
from reach.learners import clip_belief

from contingency.human.model import DEFAULT_CONFIDENCE, DEFAULT_THRESHOLD

__all__ = [
    "Driver",
    "DriverContext",
    "NoisilyRationalDriver",
    "RationalDriver",
    "AdversarialDriver",
    "PathFollowerDriver",
]


@dataclass(frozen=True)
class DriverContext:
    """What a driver may use: the ``reach`` human model, the true goal name, a seed, the TTL oracle and
    the delta of the legal set ``U^t`` (the same ``threshold`` the oracle was built with).

    ``oracle`` is either an oracle object or a zero-argument callable building one (built on first use,
    since a backward solve can be expensive and most drivers never need it).
    """

    model: Any
    goal: str
    seed: int = 0
    oracle: Any = None
    path: Any = None  # (times (n,) s, poses (n, >=3)): the path a ``path-follower`` driver drives
    threshold: float = DEFAULT_THRESHOLD  # delta of U^t (the adversary stays inside it)
    confidence: float = DEFAULT_CONFIDENCE  # belief in the true goal the analysis calls learnt (the episode's ``confidence``)

    def __post_init__(self) -> None:
        for name, lo in (("threshold", 0.0), ("confidence", 0.5)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not lo <= float(v) <= 1.0:
                raise ValueError(f"{name} must be a number in [{lo}, 1], got {v!r}")
        names = tuple(getattr(self.model, "goal_names", ()))
        if self.goal not in names:
            raise ValueError(f"goal must be one of {names}, got {self.goal!r}")
        if int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")

    @property
    def goal_index(self) -> int:
        """Index of the true goal in ``model.goal_names``."""
        return tuple(self.model.goal_names).index(self.goal)


class Driver(ABC):
    """A simulated human: ``act(x_h, b, k) -> action index``; ``reset()`` restarts its randomness."""

    name: str = "driver"

    def __init__(self, ctx: DriverContext) -> None:
        self.ctx = ctx
        self.model = ctx.model
        self.goal_index = ctx.goal_index
        self.n_actions = len(ctx.model.turn_rates)
        self.reset()

    def reset(self) -> None:
        """Restart the driver's own random stream from the context seed."""
        self.rng = np.random.default_rng(self.ctx.seed)
        self.fallback_steps = 0

    def probabilities(self, x_h: np.ndarray) -> np.ndarray:
        """``P(u | x_h, g_true)`` over the model's actions, shape (n_u,)."""
        x = np.asarray(x_h, dtype=float).reshape(1, 3)
        p = np.asarray(self.model.likelihood(x), dtype=float)[0, :, self.goal_index]
        return p

    @abstractmethod
    def act(self, x_h: np.ndarray, belief: np.ndarray, step: int) -> int:
        """Action index for the human at state ``x_h`` (3,), robot belief ``belief`` (K,), step ``step``."""


class NoisilyRationalDriver(Driver):
    """Samples from the Boltzmann likelihood of the true goal (the model the robot assumes)."""

    name = "noisily-rational"

    def act(self, x_h: np.ndarray, belief: np.ndarray, step: int) -> int:
        p = self.probabilities(x_h)
        total = p.sum()
        if not (np.all(np.isfinite(p)) and total > 0):
            raise ValueError(f"likelihood at x_h={np.asarray(x_h).tolist()} is not a distribution: {p.tolist()}")
        return int(self.rng.choice(self.n_actions, p=p / total))


class RationalDriver(Driver):
    """Always the most likely action under the true goal."""

    name = "rational"

    def act(self, x_h: np.ndarray, belief: np.ndarray, step: int) -> int:
        return int(np.argmax(self.probabilities(x_h)))


class AdversarialDriver(Driver):
    """Adversarial-but-legal: the action of ``U^t`` that delays learning most, from the TTL oracle."""

    name = "adversarial"

    def __init__(self, ctx: DriverContext) -> None:
        if ctx.oracle is None:
            raise ValueError("the adversarial driver needs DriverContext.oracle (a reach TTL oracle or a factory)")
        self._oracle = None
        super().__init__(ctx)

    @property
    def oracle(self) -> Any:
        """The TTL oracle (built on first use when the context holds a factory)."""
        if self._oracle is None:
            o = self.ctx.oracle
            self._oracle = o() if callable(o) and not hasattr(o, "best_action") else o
        return self._oracle

    @property
    def threshold(self) -> float:
        """The legality threshold delta of ``U^t`` (the context's, i.e. the episode's ``threshold``)."""
        return float(self.ctx.threshold)

    def act(self, x_h: np.ndarray, belief: np.ndarray, step: int) -> int:
        x = np.asarray(x_h, dtype=float)
        # the oracle takes beliefs strictly inside (0, 1): a saturated float belief is nudged inside
        b = clip_belief(belief, 1e-12, 1.0)
        u = self.oracle.best_action(self.goal_index, x, b, int(step))
        p = self.probabilities(x)
        if u is not None:
            u = int(u)
            if not 0 <= u < self.n_actions:
                raise ValueError(f"oracle.best_action returned {u}, outside [0, {self.n_actions})")
            if p[u] >= self.threshold - 1e-12:
                return u
        # no answer, or an action outside U^t at this exact state (the grid evaluates U^t at its nodes):
        # the most likely action, which is always legal
        self.fallback_steps += 1
        return int(np.argmax(p))


class PathFollowerDriver(Driver):
    """Drives ``ctx.path`` open loop, never reacting (the paper's Table I human: its true goal's
    predicted path). ``pose(t)`` is the path's pose at time ``t`` s (linear in time, heading
    unwrapped, held after the end); ``act`` returns the model action nearest to the path's mean turn
    rate over model step ``step`` (what an observer of the path infers; the robot's learner reads it).
    """

    name = "path-follower"

    def __init__(self, ctx: DriverContext) -> None:
        if ctx.path is None:
            raise ValueError("the path-follower driver needs DriverContext.path = (times s, poses (n, 3))")
        times, poses = ctx.path
        t = np.asarray(times, dtype=float)
        q = np.asarray(poses, dtype=float)
        if t.ndim != 1 or q.ndim != 2 or q.shape[0] != t.size or q.shape[1] < 3 or t.size < 2 \
                or not np.all(np.diff(t) > 0) or not np.all(np.isfinite(q)):
            raise ValueError("DriverContext.path must be (increasing times (n,), finite poses (n, >=3)), n >= 2")
        self.times, self.poses = t, q[:, :3].copy()
        self.poses[:, 2] = np.unwrap(self.poses[:, 2])
        super().__init__(ctx)

    def pose(self, t: float) -> np.ndarray:
        """(x, y, heading) on the path at time ``t`` (s from the path's start)."""
        return np.array([np.interp(t, self.times, self.poses[:, i]) for i in range(3)])

    def act(self, x_h: np.ndarray, belief: np.ndarray, step: int) -> int:
        dt = float(self.model.dt)
        t0 = self.times[0] + step * dt
        rate = (self.pose(t0 + dt)[2] - self.pose(t0)[2]) / dt
        return int(np.argmin(np.abs(np.asarray(self.model.turn_rates, dtype=float) - rate)))
