"""Exact point TTL: forward frontier search over the joint states the exact model can reach.

The learner is deterministic and only the human chooses, so the TTL game from one joint state is a
single-player path problem over exact (non-grid) joint states ``z = [x, e]``:

* ``max`` (adversarial human): ``S_0 = {z0}`` minus the target, ``S_{j+1} = {f(z, u) : z in S_j,
  u in U(x)}`` minus the target. Some admissible sequence stays outside the target for ``j`` steps
  iff ``S_j`` is not empty, so ``TTL = min{k : S_k empty}`` (``inf`` if ``S_steps`` is not empty).
* ``min`` (cooperative human): ``TTL = min{k : S_k meets the target}``, where ``S_k`` holds the
  states reachable in ``k`` steps without passing through the target first.

This is ``T(z) = 0`` in the target, else ``1 + max|min_{u in U(x)} T(f(z, u))``, the recursion of
``tests/reach/oracle.py``, evaluated breadth first. Identical rows are merged at every level
(``np.unique``), the user's functions are called once per level and control on the whole frontier,
and the search stops as soon as the answer is known. The admissible sets are the query's own
(:meth:`reach.Query.admissible`: ``snap_axes``, ``inclusive``, ``on_empty``); a state whose admissible
set is empty (only possible with a custom control set that allows it) cannot move and never reaches
the target, as in the oracle: for ``max`` the TTL is then ``inf``, for ``min`` that branch is dead.

The frontier can grow exponentially with the horizon (up to ``n_controls ** steps`` rows). Once a
frontier exceeds ``max_nodes`` rows, a ``max`` search looks depth first (farthest from the target
first, at most :data:`WITNESS_EXPANSIONS` expansions) for one admissible sequence that stays outside
the target until the horizon, which proves ``TTL = inf``; otherwise (and always for ``min``) it raises
a ``ValueError`` naming the level instead of running for hours.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .learners import BayesLearner
from .query import Query
from .system import JointSystem

DEFAULT_MAX_NODES = 2_000_000


class FrontierBudgetExceeded(ValueError):
    """A frontier of the exact search outgrew ``max_nodes`` (a ValueError: callers may catch either)."""


@dataclass
class ExactStats:
    """What one :func:`exact_ttl_steps` call explored: frontier size per level, per start row."""

    frontier_sizes: list  # list (per row of z0) of lists (per level) of frontier rows

    @property
    def max_frontier(self) -> int:
        return max((max(f) for f in self.frontier_sizes if f), default=0)


def _is_count(v) -> bool:
    """An integer value (int, or a float with an integer value), not a bool, not inf or nan, not None."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        return False
    return bool(np.isfinite(v)) and float(v).is_integer()


def _check(system: JointSystem, query: Query, z0, steps, tol, max_nodes) -> np.ndarray:
    if not isinstance(system, JointSystem):
        raise ValueError(f"system must be a reach.JointSystem, got {type(system).__name__}")
    if not isinstance(query, Query):
        raise ValueError(f"query must be a reach.Query, got {type(query).__name__}")
    if not _is_count(steps) or steps <= 0:
        raise ValueError(f"steps (horizon) must be a positive integer, got {steps!r}")
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.integer, np.floating)) or not np.isfinite(tol):
        raise ValueError(f"tol must be a finite number, got {tol!r}")
    if not _is_count(max_nodes) or max_nodes < 1:
        raise ValueError(f"max_nodes must be a positive integer, got {max_nodes!r}")
    d = system.state_dim + system.estimate_dim
    z = np.atleast_2d(np.asarray(z0, dtype=np.float64))
    if z.ndim != 2 or z.shape[1] != d:
        raise ValueError(f"z0 must have shape (N, {d}) or ({d},), got {np.shape(z0)}")
    if not np.all(np.isfinite(z)):
        raise ValueError("z0 contains NaN or infinite entries")
    return z


SUCCESSOR_CHUNK = 262_144  # frontier rows per likelihood evaluation (bounds the temporaries of big levels)


def _successors(system: JointSystem, query: Query, z: np.ndarray, maximize: bool):
    """All admissible successors of the rows of ``z`` (merged), and whether some row is stuck. Frontiers
    larger than :data:`SUCCESSOR_CHUNK` rows are expanded chunk by chunk (the same rows, merged once)."""
    if z.shape[0] > SUCCESSOR_CHUNK:
        parts, stuck = [], False
        for i in range(0, z.shape[0], SUCCESSOR_CHUNK):
            nxt, st = _successor_rows(system, query, z[i : i + SUCCESSOR_CHUNK])
            parts.append(nxt)
            stuck |= st
        return _merge(np.concatenate(parts, axis=0)), stuck
    nxt, stuck = _successor_rows(system, query, z)
    return _merge(nxt), stuck


def _successor_rows(system: JointSystem, query: Query, z: np.ndarray):
    """The admissible successors of the rows of ``z`` (not merged), and whether some row is stuck."""
    sd = system.state_dim
    x, e = z[:, :sd], z[:, sd:]
    learner = system.learner
    p = None
    if type(learner) is BayesLearner:  # one likelihood evaluation per level instead of one per control
        p = learner._checked_likelihood(x)
    if p is not None and learner.likelihood == system.likelihood:  # the admissible sets read the same P
        adm = query.admissible(x, system, probabilities=system._checked_probabilities(x, p))
    else:
        adm = query.admissible(x, system)
    stuck = ~adm.any(axis=1)
    parts = []
    for u in range(system.n_controls):
        rows = np.flatnonzero(adm[:, u])
        if rows.size == 0:
            continue
        xn = system.next_states(x[rows], u)
        if p is not None:
            en = learner._apply(e[rows], p[rows, u, :])
        else:
            en = np.asarray(learner.update(e[rows], x[rows], u), dtype=np.float64)
            if en.shape != (rows.size, system.estimate_dim):
                raise ValueError(f"learner update returned shape {en.shape}, expected {(rows.size, system.estimate_dim)}")
        parts.append(np.concatenate([xn, en], axis=1))
    if not parts:
        return np.empty((0, z.shape[1])), bool(stuck.any())
    nxt = np.concatenate(parts, axis=0)
    if not np.all(np.isfinite(nxt)):
        raise ValueError("dynamics or learner returned NaN or infinite states")
    return nxt, bool(stuck.any())


def _merge(rows: np.ndarray) -> np.ndarray:
    """The distinct rows of ``rows`` (bit-equal rows merged), sorted by the first column.

    Equal rows have equal first columns, so one float sort finds every candidate group; only rows
    whose first column repeats go through the (slower) full-row ``np.unique``."""
    if rows.shape[0] < 2:
        return rows
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    same = rows[1:, 0] == rows[:-1, 0]
    if not same.any():
        return rows
    dup = np.zeros(rows.shape[0], dtype=bool)
    dup[1:] |= same
    dup[:-1] |= same
    sub = rows[dup]  # np.unique(sub, axis=0), without its structured-dtype detour: lexicographic sort, first of each run
    sub = sub[np.lexsort(sub.T[::-1])]
    merged = sub[np.concatenate([[True], np.any(sub[1:] != sub[:-1], axis=1)])]
    out = np.concatenate([rows[~dup], merged], axis=0)
    return out[np.argsort(out[:, 0], kind="stable")]


WITNESS_EXPANSIONS = 2000


def _witness(system, query, front, depth, tol, budget=WITNESS_EXPANSIONS) -> bool:
    """Depth-first search for one admissible sequence of ``depth`` steps that never enters the target,
    starting from any row of ``front`` (states outside the target), farthest-from-target first. Finding
    one proves ``TTL = inf`` for the ``max`` game; ``False`` means none was found within ``budget``
    expansions (not a proof of anything)."""
    if depth <= 0:
        return front.shape[0] > 0
    order = np.argsort(-np.asarray(query.target(front, system), dtype=np.float64), kind="stable")
    stack = [(front[i], 0) for i in order[:64][::-1]]
    expansions = 0
    while stack and expansions < budget:
        z, d = stack.pop()
        if d == depth:
            return True
        nxt, stuck = _successors(system, query, z[None, :], True)
        expansions += 1
        if stuck:
            return True  # stuck outside the target: stays outside forever
        if nxt.shape[0] == 0:
            continue
        l = np.asarray(query.target(nxt, system), dtype=np.float64)
        keep = np.flatnonzero(l > tol)
        for i in keep[np.argsort(l[keep], kind="stable")]:  # largest l ends on top of the stack
            stack.append((nxt[i], d + 1))
    return False


def _one(system, query, z0, steps, tol, max_nodes, sizes, witness_expansions=WITNESS_EXPANSIONS) -> int:
    maximize = query.strategy == "max"
    front = z0[None, :]
    for k in range(steps + 1):
        inside = np.asarray(query.target(front, system), dtype=np.float64) <= tol
        if maximize:
            front = front[~inside]
            sizes.append(int(front.shape[0]))
            if front.shape[0] == 0:
                return k
        else:
            sizes.append(int(front.shape[0]))
            if inside.any():
                return k
        if k == steps or front.shape[0] == 0:
            return -1
        front, stuck = _successors(system, query, front, maximize)
        if maximize and stuck:
            return -1  # a stuck state outside the target stays outside forever
        if front.shape[0] > max_nodes:
            if maximize and witness_expansions > 0 and _witness(system, query, front, steps - (k + 1), tol,
                                                                 witness_expansions):
                return -1  # an admissible sequence provably stays outside the target to the horizon
            raise FrontierBudgetExceeded(
                f"exact_ttl: the frontier has {front.shape[0]} states after {k + 1} of {steps} steps, more than "
                f"max_nodes={max_nodes}; shorten the horizon (steps) or raise max_nodes")
    return -1


def exact_ttl_steps(system: JointSystem, query: Query, z0: np.ndarray, steps: int, tol: float = 0.0, *,
                    max_nodes: int = DEFAULT_MAX_NODES, stats: Optional[ExactStats] = None,
                    witness_expansions: int = WITNESS_EXPANSIONS) -> np.ndarray:
    """Exact TTL in steps per row of ``z0`` (joint states, (N, d) or (d,)); ``-1`` = not within ``steps``.

    ``l(z) <= tol`` counts as reached (as in :func:`reach.solve`). ``max_nodes`` bounds the number of
    distinct states of one frontier level (ValueError beyond it). Pass an :class:`ExactStats` to
    record the frontier sizes. ``witness_expansions``: depth-first expansions allowed to prove ``inf``
    once a ``max`` frontier overflows (0: raise at once).
    """
    z = _check(system, query, z0, steps, tol, max_nodes)
    out = np.empty(z.shape[0], dtype=np.int64)
    rec = [] if stats is None else stats.frontier_sizes
    for i in range(z.shape[0]):
        sizes: list = []
        out[i] = _one(system, query, z[i], int(steps), float(tol), int(max_nodes), sizes, int(witness_expansions))
        rec.append(sizes)
    return out


def exact_ttl(system: JointSystem, query: Query, z0: np.ndarray, steps: int, tol: float = 0.0, *,
              max_nodes: int = DEFAULT_MAX_NODES, stats: Optional[ExactStats] = None,
              witness_expansions: int = WITNESS_EXPANSIONS) -> np.ndarray:
    """Exact time to learn (s) from each row of ``z0``: ``dt * steps``, ``inf`` = not within ``steps``.

    ``T(z) = 0`` in the target, else ``1 + max|min_{u in U^t(x)} T(f(z, u))`` with the exact dynamics
    and learner and the query's own admissible sets (see the module docstring for the algorithm and
    ``max_nodes``).
    """
    k = exact_ttl_steps(system, query, z0, steps, tol, max_nodes=max_nodes, stats=stats,
                        witness_expansions=witness_expansions)
    return np.where(k >= 0, k * float(system.dt), np.inf)


def lookahead_ttl_steps(solution, z0: np.ndarray, lookahead: int, *, max_nodes: int = DEFAULT_MAX_NODES) -> np.ndarray:
    """TTL in steps (``-1`` = not within the horizon) of an exact search ``lookahead`` levels deep whose
    leaves are answered by a solved value function (``solution.ttl_steps``, capped to the steps left).

    ``lookahead = 0`` is the solution's own answer, ``lookahead >= solution.steps`` is
    :func:`exact_ttl_steps`. The exact levels resolve what a grid cannot near the query state (the
    admissible sets and the target boundary are exact there); deeper errors are the grid's.
    ``solution`` needs ``system``, ``query``, ``steps``, ``tol`` and ``ttl_steps`` (a
    :class:`reach.Solution` or :class:`reach.MarginSolution`).
    """
    system, query = solution.system, solution.query
    if system is None or query is None:
        raise ValueError("lookahead_ttl_steps needs a solution with its system and query attached")
    if isinstance(lookahead, bool) or int(lookahead) != lookahead or lookahead < 0:
        raise ValueError(f"lookahead must be an integer >= 0, got {lookahead!r}")
    steps = int(solution.steps)
    z = _check(system, query, z0, steps, solution.tol, max_nodes)
    depth = min(int(lookahead), steps)
    maximize = query.strategy == "max"
    out = np.empty(z.shape[0], dtype=np.int64)
    for i in range(z.shape[0]):
        out[i] = _lookahead_one(solution, system, query, z[i], steps, depth, float(solution.tol), int(max_nodes),
                                maximize)
    return out


def _lookahead_one(solution, system, query, z0, steps, depth, tol, max_nodes, maximize) -> int:
    front = z0[None, :]
    for k in range(depth + 1):
        inside = np.asarray(query.target(front, system), dtype=np.float64) <= tol
        if maximize:
            front = front[~inside]
            if front.shape[0] == 0:
                return k
        elif inside.any():
            return k
        if front.shape[0] == 0:
            return -1
        if k == depth:
            break
        front, stuck = _successors(system, query, front, maximize)
        if maximize and stuck:
            return -1
        if front.shape[0] > max_nodes:
            raise FrontierBudgetExceeded(f"lookahead: the frontier has {front.shape[0]} states after {k + 1} steps, more than "
                             f"max_nodes={max_nodes}; use a shorter lookahead")
    if depth == steps:
        return -1  # states outside the target remain at the horizon (max) / none reached it (min)
    t = np.asarray(solution.ttl_steps(front), dtype=np.int64)
    left = steps - depth
    t = np.where((t < 0) | (t > left), left + 1, t)
    best = int(t.max()) if maximize else int(t.min())
    return -1 if best > left else depth + best
