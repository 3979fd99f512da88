"""Certified TTL bounds in bounded time: the exact answer where the search finishes, a sound bound otherwise.

:func:`ttl_bounds` runs the exact frontier search of :mod:`reach.exact` while the frontier stays within
``max_nodes`` states and the time budget. If it finishes, ``lower = upper = exact``. Otherwise, from the
last exact level ``j`` (its frontier ``S_j`` held completely):

* the side of the bound that a concrete sequence proves (``lower`` for ``max``, ``upper`` for ``min``)
  comes from a beam search over real admissible sequences from ``S_j`` (the ``beam_width`` states
  farthest from (``max``) or nearest to (``min``) the target are kept per level): the first level at
  which the beam is empty (``max``) or touches the target (``min``);
* the other side comes from an **over-approximation** of the remaining game (:mod:`reach.abstraction`):
  frontier states are merged into boxes in the physical state, each with the adversary-favourable corner
  of the log-odds relative to the analysed hypothesis; the dynamics, the admissible sets and the
  learner's update are bounded over each box (``system.box_model``), so every real admissible sequence
  stays inside some abstract box: an empty abstract frontier (``max``) proves every real sequence has
  reached the target; a box that cannot touch the target (``min``) proves no real sequence has.

``inf`` is returned only where the over-approximation itself does not reach the target within the
horizon (``max``) — never because a budget ran out. Where the bound path is not available (no box model,
a target other than :class:`reach.BeliefTarget`, a learner other than a log-odds
:class:`reach.BayesLearner`), the unproven side is ``inf`` (``max``) or the exact prefix (``min``), and the exact search runs up to at least
:data:`UNBOUNDED_MAX_NODES` frontier states first.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .exact import DEFAULT_MAX_NODES, _check, _is_count, _successors
from .query import Query
from .system import JointSystem

DEFAULT_BEAM_WIDTH = 32
DEFAULT_MAX_BOXES = 4096
UNBOUNDED_MAX_NODES = 200_000
"""Where no sound bound applies (no box model, e.g. a Dubins human with STOP), the exact search goes on up
to at least this many frontier states before answering ``inf`` (``max``): stopping earlier would prove nothing."""


@dataclass(frozen=True)
class TTLBounds:
    """Bounds on the TTL (s) from one joint state: ``lower_s <= TTL <= upper_s`` (``inf``: not within the
    horizon); ``exact`` when they are equal and come from the finished search. ``*_steps``: the same in
    steps (``-1`` = inf). ``exact_levels``: levels searched exactly; ``boxes_max``: the largest abstract
    frontier (0 when the exact search finished)."""

    lower_s: float
    upper_s: float
    exact: bool
    lower_steps: int
    upper_steps: int
    exact_levels: int = 0
    boxes_max: int = 0

    @property
    def exact_s(self) -> Optional[float]:
        """The exact TTL (s) where the search finished (``inf`` allowed), else ``None``."""
        return self.lower_s if self.exact else None


def _steps_to_s(k: int, dt: float) -> float:
    return math.inf if k < 0 else k * float(dt)


def _result(lo: int, hi: int, exact: bool, dt: float, levels: int, boxes: int = 0) -> TTLBounds:
    # -1 means inf; lo <= hi with inf largest
    if exact:
        hi = lo
    return TTLBounds(_steps_to_s(lo, dt), _steps_to_s(hi, dt), bool(exact or lo == hi), int(lo), int(hi),
                     int(levels), int(boxes))


def ttl_bounds(system: JointSystem, query: Query, z0: np.ndarray, steps: int, tol: float = 0.0, *,
               max_nodes: int = DEFAULT_MAX_NODES, time_budget_s: Optional[float] = None,
               beam_width: int = DEFAULT_BEAM_WIDTH, max_boxes: int = DEFAULT_MAX_BOXES) -> TTLBounds:
    """Sound bounds on the TTL from one joint state ``z0`` ((d,) or (1, d)), see the module docstring.

    ``max_nodes``: largest exact frontier (states) before the bound path takes over;
    ``time_budget_s``: wall time (s) after which the exact search stops at the next level (``None``: no
    limit); ``beam_width``: states per level of the concrete-sequence search (0: none; the proven side
    is then the exact prefix); ``max_boxes``: largest abstract frontier (boxes are merged more coarsely
    beyond it).
    """
    z = _check(system, query, z0, steps, tol, max_nodes)
    if z.shape[0] != 1:
        raise ValueError(f"ttl_bounds takes one joint state, got {z.shape[0]} rows")
    if time_budget_s is not None and (isinstance(time_budget_s, bool) or not isinstance(time_budget_s, (int, float))
                                      or not (math.isfinite(time_budget_s) and time_budget_s > 0)):
        raise ValueError(f"time_budget_s must be a positive number of seconds or None, got {time_budget_s!r}")
    for name, v, least in (("beam_width", beam_width, 0), ("max_boxes", max_boxes, 1)):
        if not _is_count(v) or v < least:
            raise ValueError(f"{name} must be an integer >= {least}, got {v!r}")
    steps, tol, dt = int(steps), float(tol), float(system.dt)
    maximize = query.strategy == "max"
    from .abstraction import available

    if not available(system, query):
        max_nodes = max(int(max_nodes), UNBOUNDED_MAX_NODES)
    t_end = None if time_budget_s is None else time.perf_counter() + float(time_budget_s)
    front = z
    for k in range(steps + 1):
        l = np.asarray(query.target(front, system), dtype=np.float64)
        inside = l <= tol
        if maximize:
            front = front[~inside]
            if front.shape[0] == 0:
                return _result(k, k, True, dt, k)
        elif inside.any():
            return _result(k, k, True, dt, k)
        if k == steps or front.shape[0] == 0:
            return _result(-1, -1, True, dt, k)
        over_time = t_end is not None and time.perf_counter() > t_end
        if front.shape[0] > max_nodes or (over_time and k > 0):
            return _bound_from(system, query, front, k, steps, tol, beam_width, max_boxes)
        nxt, stuck = _successors(system, query, front, maximize)
        if maximize and stuck:
            return _result(-1, -1, True, dt, k)  # a stuck state outside the target stays outside forever
        front = nxt
    return _result(-1, -1, True, dt, steps)  # pragma: no cover - the loop returns at k == steps


def _bound_from(system, query, front, k, steps, tol, beam_width, max_boxes) -> TTLBounds:
    """Bounds from the exact frontier ``front`` at level ``k`` (outside the target, not empty)."""
    from .abstraction import AbstractionUnavailable, abstract_ttl_steps

    dt = float(system.dt)
    maximize = query.strategy == "max"
    if beam_width > 0:  # max: a real sequence survives to; min: hits at
        concrete = _beam(system, query, front, k, steps, tol, beam_width)
    else:  # the exact prefix only: S_k is not empty (max) / does not touch the target (min)
        concrete = k + 1 if maximize else -1
    try:
        proven, boxes = abstract_ttl_steps(system, query, front, k, steps, tol, max_boxes)
    except AbstractionUnavailable:
        proven, boxes = (-1 if maximize else k + 1), 0
    if maximize:
        lo, hi = concrete, proven  # concrete: a real sequence stays outside until level lo - 1
        if lo < 0:
            return _result(-1, -1, True, dt, k, boxes)
        if hi >= 0 and hi < lo:
            raise AssertionError(f"ttl_bounds: abstraction bound {hi} below a concrete sequence's {lo}")
        return _result(lo, hi, lo == hi, dt, k, boxes)
    lo, hi = proven, concrete
    if hi >= 0 and (lo < 0 or lo > hi):  # -1 = inf
        raise AssertionError(f"ttl_bounds: abstraction bound {lo} above a concrete sequence's {hi}")
    return _result(lo, hi, lo == hi, dt, k, boxes)


def _beam(system, query, front, k, steps, tol, width) -> int:
    """Concrete admissible sequences from ``front`` (level ``k``, outside the target). ``max``: the first
    level at which no kept sequence is still outside (a real sequence survives every earlier level, so
    TTL >= that level; ``-1`` when one survives the horizon: TTL = inf). ``min``: the first level at which
    a kept sequence is inside the target (TTL <= that level; ``-1``: none within the horizon)."""
    maximize = query.strategy == "max"
    for j in range(k, steps + 1):
        l = np.asarray(query.target(front, system), dtype=np.float64)
        inside = l <= tol
        if maximize:
            front, l = front[~inside], l[~inside]
            if front.shape[0] == 0:
                return j
        elif inside.any():
            return j
        if j == steps:
            return -1
        if front.shape[0] > width:
            order = np.argsort(-l if maximize else l, kind="stable")[:width]
            front = front[order]
        front, stuck = _successors(system, query, front, maximize)
        if maximize and stuck:
            return -1
        if front.shape[0] == 0:
            return -1 if not maximize else j + 1
    return -1  # pragma: no cover
