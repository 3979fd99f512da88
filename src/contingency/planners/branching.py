"""Branch-time policies: when the contingency tree may split into per-hypothesis branches.

A policy answers ``branch_time_s(inp)``: the time (s, from now) until which the plan must stay safe
for every hypothesis; ``inf`` = never branch (the shared segment is the whole horizon). The planner
turns it into ``k_b = clip(ceil(t_b / dt), 1, N)`` shared control steps (the control applied now is
always shared).

- ``safeguard-all``: inf.
- ``heuristic``: a fixed 0.3265 s (the reference's 2 x planning dt) at every replan.
- ``max-ttl``: the oracle's worst-case TTL (max over goals) queried once, at the episode's first call,
  from the human's pose and the prior; it marks an absolute instant t0 + TTL, so later replans use
  the time left, ``max(TTL - (t - t0), 0)`` (the paper planned once at t0).
- ``adaptive-ttl``: re-queried at every replan from the current human pose and belief.

The oracle is injected: any object with ``branch_time_s(x_h (3,), b (K,)) -> float`` (seconds, inf if
not learnt within its horizon), e.g. ``reach.scenarios.intersection.ttl_oracle(...)``. That default
oracle answers with ``reach.exact_ttl`` of the model's own game (cached by state and belief; the model
fixes the speed): the branch time is never shorter than the time a human acting inside ``U^t`` can keep
its goal ambiguous; where enumeration exceeds the oracle's ``max_nodes`` it answers inf (never branch).
Exact queries take 2-600 ms per goal from the highway lane start; ``adaptive-ttl`` asks for them at
later replans within a smaller frontier budget and falls back to the counted-down start TTL (see
:class:`AdaptiveTTL`); the grid value functions are not used for branch times (validation shows them
optimistic by 2+ steps at 12-30 % of continuous states: see docs/intersection.md).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, Protocol

import numpy as np


class BranchInput(Protocol):
    """What a policy reads of the planner's input (``contingency.planners.base.PlannerInput`` is one):
    the time (s), the human's current pose (x, y, phi) and the belief over the hypotheses. Declared here
    so that this module depends on no planner module (the planners import it)."""

    time_s: float
    human_state: np.ndarray
    belief: np.ndarray


PlannerInput = BranchInput  # the name the policies' annotations use

HEURISTIC_BRANCH_TIME_S = 0.3265  # [s] the reference's heuristic (2 x its planning dt 0.163 s)


class TTLOracle(Protocol):
    def branch_time_s(self, x_h: np.ndarray, b: np.ndarray) -> float: ...


def _check_oracle(oracle: Any) -> Any:
    if oracle is None or not callable(getattr(oracle, "branch_time_s", None)):
        raise ValueError("oracle must provide branch_time_s(x_h, b) -> seconds "
                         "(e.g. reach.scenarios.intersection.ttl_oracle(model))")
    return oracle


def _belief(inp: PlannerInput) -> np.ndarray:
    """The belief a TTL is asked for: the unclipped one where the caller gave it (``belief_exact``)."""
    return np.asarray(inp.belief if inp.belief_exact is None else inp.belief_exact)


def _query(oracle: Any, inp: PlannerInput) -> float:
    t = float(oracle.branch_time_s(np.asarray(inp.human_state), _belief(inp)))
    if math.isnan(t) or t < 0:
        raise ValueError(f"oracle.branch_time_s returned {t!r}; expected seconds >= 0 or inf")
    return t


class BranchPolicy(ABC):
    """Maps a planner input to the branch time (s from now)."""

    name: str = ""

    def reset(self) -> None:
        """Start of an episode."""

    @abstractmethod
    def branch_time_s(self, inp: PlannerInput) -> float:
        """Seconds from ``inp.time_s`` until the tree may branch (inf = never)."""


class SafeguardAll(BranchPolicy):
    name = "safeguard-all"

    def branch_time_s(self, inp: PlannerInput) -> float:
        return math.inf


class FixedBranchTime(BranchPolicy):
    """The same branch time (s from now) at every replan; default = the reference heuristic."""

    name = "heuristic"

    def __init__(self, seconds: float = HEURISTIC_BRANCH_TIME_S) -> None:
        if math.isnan(seconds) or seconds < 0:
            raise ValueError(f"seconds must be >= 0 (inf allowed), got {seconds!r}")
        self.seconds = float(seconds)

    def branch_time_s(self, inp: PlannerInput) -> float:
        return self.seconds


class MaxTTLAtStart(BranchPolicy):
    """Worst-case TTL at the episode's first call, counted down in absolute time (see module doc)."""

    name = "max-ttl"

    def __init__(self, oracle: Any) -> None:
        self.oracle = _check_oracle(oracle)
        self.reset()

    def reset(self) -> None:
        self.t0: float | None = None
        self.ttl0: float = math.inf

    def branch_time_s(self, inp: PlannerInput) -> float:
        if self.t0 is None:
            self.t0, self.ttl0 = inp.time_s, _query(self.oracle, inp)
        return max(self.ttl0 - (inp.time_s - self.t0), 0.0)


class AdaptiveTTL(BranchPolicy):
    """Worst-case TTL re-queried from the current human pose and belief at every replan.

    With an oracle that offers ``branch_time_bounded_s(x_h, b, max_nodes) -> float | None`` (the exact
    ``reach`` oracle), later replans ask for the exact answer within ``replan_max_nodes`` frontier
    states (a few to ~100 ms); where that is not enough (``None``) the first call's TTL, counted down as
    ``max-ttl`` does, is used instead: both bound the time an adversary inside ``U^t`` can stay
    ambiguous. Other oracles are simply re-queried with ``branch_time_s``.
    """

    name = "adaptive-ttl"

    def __init__(self, oracle: Any, replan_max_nodes: int = 2000) -> None:
        self.oracle = _check_oracle(oracle)
        if isinstance(replan_max_nodes, bool) or int(replan_max_nodes) != replan_max_nodes or replan_max_nodes < 1:
            raise ValueError(f"replan_max_nodes must be a positive integer, got {replan_max_nodes!r}")
        self.replan_max_nodes = int(replan_max_nodes)
        self.reset()

    def reset(self) -> None:
        self.t0: float | None = None
        self.ttl0: float = math.inf
        self.countdown_replans = 0  # replans answered by the counted-down start TTL

    def branch_time_s(self, inp: PlannerInput) -> float:
        bounded = getattr(self.oracle, "branch_time_bounded_s", None)
        if self.t0 is None or bounded is None:
            t = _query(self.oracle, inp)
            if self.t0 is None:
                self.t0, self.ttl0 = inp.time_s, t
            return t
        t = bounded(np.asarray(inp.human_state), _belief(inp), self.replan_max_nodes)
        if t is None:
            self.countdown_replans += 1
            return max(self.ttl0 - (inp.time_s - self.t0), 0.0)
        t = float(t)
        if math.isnan(t) or t < 0:
            raise ValueError(f"oracle.branch_time_bounded_s returned {t!r}; expected seconds >= 0, inf or None")
        return t


def make_policy(name: str, oracle: Any = None, seconds: float = HEURISTIC_BRANCH_TIME_S) -> BranchPolicy:
    """Policy by name: safeguard-all | heuristic | max-ttl | adaptive-ttl (the last two need ``oracle``)."""
    if name == "safeguard-all":
        return SafeguardAll()
    if name == "heuristic":
        return FixedBranchTime(seconds)
    if name == "max-ttl":
        return MaxTTLAtStart(oracle)
    if name == "adaptive-ttl":
        return AdaptiveTTL(oracle)
    raise ValueError(f"unknown branch policy {name!r}; valid: safeguard-all, heuristic, max-ttl, adaptive-ttl")


def steps_from_branch_time(t_b: float, dt: float, horizon_steps: int) -> int:
    """Shared control steps k_b = clip(ceil(t_b / dt), 1, N) (inf -> N); 1e-9 s slack against round-off."""
    if math.isnan(t_b) or t_b < 0:
        raise ValueError(f"branch time must be >= 0 or inf, got {t_b!r}")
    if math.isinf(t_b):
        return horizon_steps
    return int(min(max(math.ceil(t_b / dt - 1e-9), 1), horizon_steps))
