"""The human who realises the worst case: the exact max-game tree of ``reach``'s TTL analysis, solved backward.

:class:`WorstCaseTree` enumerates the joint states ``z = [x, e]`` (human state, learner estimate) that an
adversarial human inside ``U^t(x)`` (the query's admissible sets) can reach from ``z0`` without the robot's
belief entering the target, level by level (level ``j`` = ``j`` steps after ``z0``, bit-equal states
merged), then evaluates the recursion

    V(z) = 0 if z is in the target, else 1 + max_{u in U^t(x)} V(f(z, u))

backward over the stored levels (``V = inf`` where a state can still avoid the target at the horizon,
or where its admissible set is empty). ``V(z0)`` is the exact worst-case TTL in steps, the same number
``reach.exact_ttl_steps`` finds by frontier emptiness (tested against it and against brute-force
recursion); unlike that search, the tree also says WHICH action keeps the remaining TTL largest at every
state it holds (:meth:`WorstCaseTree.best_action`), which is what the ``worst-case`` driver plays.

Successors are ``system.step(z, u)`` (the exact dynamics and learner ``reach`` analyses), so a
human that plays these actions in the simulator moves the robot's belief exactly as in the tree.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

__all__ = ["WorstCaseTree", "WorstCaseDriver", "TreeBudgetExceeded", "INF_STEPS", "DEFAULT_MAX_NODES",
           "unique_rows"]

INF_STEPS = np.iinfo(np.int64).max // 4
"""Value of a state that can avoid the target until the horizon (``V = inf``)."""
DEFAULT_MAX_NODES = 2_000_000
"""Most distinct states one level may hold (a clear ValueError beyond it)."""
_TARGET, _BARRED = -1, -2  # successor codes: entered the target / control not admissible


class TreeBudgetExceeded(ValueError):
    """A level of the worst-case tree outgrew ``max_nodes`` states."""


def unique_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct rows of ``rows`` (value-equal rows merged, lexicographic order) and, per input row,
    the index of its distinct row (``np.unique(rows, axis=0, return_inverse=True)``, ~3x faster)."""
    if rows.shape[0] == 0:
        return rows, np.empty(0, dtype=np.int64)
    order = np.lexsort(rows.T[::-1])
    s = rows[order]
    new = np.ones(s.shape[0], dtype=bool)
    new[1:] = np.any(s[1:] != s[:-1], axis=1)
    inv = np.empty(s.shape[0], dtype=np.int64)
    inv[order] = np.cumsum(new) - 1
    return s[new], inv


class WorstCaseTree:
    """The exact max-game tree of ``query`` from joint state ``z0`` over ``steps`` steps (see the module).

    ``system``: a ``reach.JointSystem``; ``query``: a ``reach.Query`` (its target, admissible sets and
    empty-set rule are used as ``reach.exact_ttl`` uses them; the strategy must be ``"max"``); ``tol``:
    ``l(z) <= tol`` counts as reached. Raises ValueError if a level exceeds ``max_nodes`` states.
    """

    def __init__(self, system, query, z0, steps: int, tol: float = 0.0, *, max_nodes: int = DEFAULT_MAX_NODES):
        if getattr(query, "strategy", None) != "max":
            raise ValueError(f"WorstCaseTree needs a 'max' query (the adversarial human), got {query.strategy!r}")
        if isinstance(steps, bool) or int(steps) != steps or steps < 1:
            raise ValueError(f"steps (horizon) must be a positive integer, got {steps!r}")
        if isinstance(max_nodes, bool) or int(max_nodes) != max_nodes or max_nodes < 1:
            raise ValueError(f"max_nodes must be a positive integer, got {max_nodes!r}")
        d = system.state_dim + system.estimate_dim
        z0 = np.asarray(z0, dtype=np.float64).reshape(-1)
        if z0.shape != (d,) or not np.all(np.isfinite(z0)):
            raise ValueError(f"z0 must be a finite joint state of {d} entries, got {np.shape(z0)}")
        self.system, self.query, self.steps, self.tol = system, query, int(steps), float(tol)
        self.z0 = z0
        self.levels: list[np.ndarray] = []  # level j: (n_j, d) states outside the target
        self.successors: list[np.ndarray] = []  # level j: (n_j, n_u) index into level j+1, _TARGET or _BARRED
        self.values: list[np.ndarray] = []  # level j: (n_j,) remaining TTL in steps (INF_STEPS = inf)
        self._index: list[Optional[dict]] = []
        if self._inside(z0[None])[0]:
            return  # already learnt: V(z0) = 0, no tree
        front = z0[None]
        for j in range(self.steps):
            self.levels.append(front)
            succ, front = self._expand(front)
            self.successors.append(succ)
            if front.shape[0] == 0:
                break
            if front.shape[0] > max_nodes:
                raise TreeBudgetExceeded(f"worst-case tree: level {j + 1} of {self.steps} has {front.shape[0]} states, more "
                                 f"than max_nodes={max_nodes}; shorten the horizon or raise max_nodes")
        else:  # states outside the target remain at the horizon: V = inf there
            self.levels.append(front)
            self.successors.append(np.full((front.shape[0], system.n_controls), _BARRED, dtype=np.int64))
        self._backward()

    # ---- construction ---------------------------------------------------------------------------------
    def _inside(self, z: np.ndarray) -> np.ndarray:
        return np.asarray(self.query.target(z, self.system), dtype=np.float64) <= self.tol

    def _expand(self, front: np.ndarray):
        sd, n_u = self.system.state_dim, self.system.n_controls
        adm = np.asarray(self.query.admissible(front[:, :sd], self.system), dtype=bool)
        succ = np.full((front.shape[0], n_u), _BARRED, dtype=np.int64)
        parts, owners = [], []
        for u in range(n_u):
            rows = np.flatnonzero(adm[:, u])
            if rows.size == 0:
                continue
            nxt = np.asarray(self.system.step(front[rows], u), dtype=np.float64)
            inside = self._inside(nxt)
            succ[rows[inside], u] = _TARGET
            parts.append(nxt[~inside])
            owners.append((rows[~inside], u))
        if not parts or sum(p.shape[0] for p in parts) == 0:
            return succ, np.empty((0, front.shape[1]))
        uniq, inv = unique_rows(np.concatenate(parts, axis=0))
        at = 0
        for rows, u in owners:
            succ[rows, u] = inv[at:at + rows.size]
            at += rows.size
        return succ, uniq

    def _backward(self) -> None:
        n = len(self.levels)
        self.values = [np.empty(0, dtype=np.int64)] * n
        nxt_v = np.empty(0, dtype=np.int64)
        for j in range(n - 1, -1, -1):
            succ = self.successors[j]
            last_open = j == self.steps  # states outside the target at the horizon
            if last_open:
                v = np.full(succ.shape[0], INF_STEPS, dtype=np.int64)
            else:
                cand = np.where(succ == _TARGET, 0, np.where(succ == _BARRED, -1, 0))
                live = succ >= 0
                if live.any():
                    cand[live] = nxt_v[succ[live]]
                best = cand.max(axis=1)
                # no admissible control (stuck outside the target): never learnt
                v = np.where(best < 0, INF_STEPS, np.where(best >= INF_STEPS, INF_STEPS, best + 1))
            self.values[j] = v
            nxt_v = v
        self._index = [None] * n

    # ---- queries --------------------------------------------------------------------------------------
    @property
    def ttl_steps(self) -> int:
        """Exact worst-case TTL from ``z0`` in steps; -1 = not within ``steps`` (as ``reach.exact_ttl_steps``)."""
        if not self.levels:
            return 0
        v = int(self.values[0][0])
        return -1 if v >= INF_STEPS else v

    @property
    def max_level_size(self) -> int:
        return max((lv.shape[0] for lv in self.levels), default=0)

    def find(self, z: np.ndarray, level: int) -> Optional[int]:
        """Row of the bit-equal state ``z`` in ``level`` (None if the tree does not hold it there)."""
        if not 0 <= level < len(self.levels):
            return None
        if self._index[level] is None:
            lv = np.ascontiguousarray(self.levels[level])
            self._index[level] = {lv[i].tobytes(): i for i in range(lv.shape[0])}
        return self._index[level].get(np.ascontiguousarray(z, dtype=np.float64).tobytes())

    def value_steps(self, level: int, row: int) -> int:
        """Remaining worst-case TTL (steps, ``INF_STEPS`` = inf) of state ``row`` of ``level``."""
        return int(self.values[level][row])

    def action_values(self, level: int, row: int) -> np.ndarray:
        """Remaining TTL (steps) after each control from state ``row`` of ``level``: 0 = enters the target,
        ``INF_STEPS`` = can avoid it to the horizon, -1 = not admissible."""
        succ = self.successors[level][row]
        out = np.where(succ == _TARGET, 0, -1).astype(np.int64)
        live = succ >= 0
        if live.any():
            out[live] = self.values[level + 1][succ[live]]
        return out

    def best_action(self, level: int, row: int, likelihood: Optional[np.ndarray] = None) -> int:
        """An admissible control whose successor keeps the remaining TTL largest (ties: the largest
        ``likelihood`` (n_u,) if given, then the lowest index)."""
        vals = self.action_values(level, row)
        best = np.flatnonzero(vals == vals.max())
        if likelihood is not None and best.size > 1:
            p = np.asarray(likelihood, dtype=float)[best]
            best = best[p == p.max()]
        return int(best[0])

    def successor(self, level: int, row: int, u: int) -> Optional[int]:
        """Row in ``level + 1`` of the successor under ``u`` (None: it entered the target or ``u`` is barred)."""
        s = int(self.successors[level][row, u])
        return s if s >= 0 else None


# ---- the driver ------------------------------------------------------------------------------------------
_TREES: dict = {}  # process cache of recent trees: the driver's path does not depend on the robot
_TREE_CACHE_SIZE = 4  # trees (or the knowledge that one outgrew max_nodes) of recent states
MATCH_ATOL = 1e-9
"""How far (abs., per joint-state entry) the observed state may be from the tree's state it is read as."""


def _tree(model, query, z: np.ndarray, steps: int, tol: float, max_nodes: int, key: tuple) -> WorstCaseTree:
    full = (id(model), *key, z.tobytes(), int(steps), float(tol), int(max_nodes))
    hit = _TREES.get(full)
    if hit is not None and hit[0] is model:
        if isinstance(hit[1], TreeBudgetExceeded):
            raise hit[1]  # this start's tree is known to outgrow max_nodes
        return hit[1]
    try:
        tree = WorstCaseTree(model.system, query, z, steps, tol, max_nodes=max_nodes)
    except TreeBudgetExceeded as exc:
        tree = exc
    while len(_TREES) >= _TREE_CACHE_SIZE:
        _TREES.pop(next(iter(_TREES)))
    _TREES[full] = (model, tree)
    if isinstance(tree, TreeBudgetExceeded):
        raise tree
    return tree


from contingency.drivers.model import Driver  # noqa: E402
from reach.learners import clip_belief


class WorstCaseDriver(Driver):
    """``worst-case``: the human who realises the exact worst-case TTL of its true goal.

    At every step it plays the control of ``U^t(x) = {u : P(u | x; g*) >= delta}`` (the model's own
    admissible set: ``model.query(goal, "max", ctx.threshold, ctx.confidence)``, exact-state or
    node-snapped as the model's ``controls_at`` says) whose successor keeps the remaining exact
    worst-case TTL of its true goal largest (:class:`WorstCaseTree` from the current joint state over
    the steps left of the model's horizon; ties: the more likely control, then the lower index). The
    tree is built once and followed (rebuilt only if the observed state leaves it: ``tree_builds``).
    Once the robot's belief in the true goal has reached ``confidence`` (the game is over), or past the
    horizon, it plays the most likely control. If a level of the tree exceeds
    ``max_nodes`` states it plays the most likely control (counted in ``fallback_steps``) and tries
    again after 1, 2, 4, ... steps.

    Needs a ``reach`` intersection model (``system``, ``query``, ``learner``, ``config.steps``/``tol``).
    """

    name = "worst-case"
    max_nodes: int = 200_000

    def __init__(self, ctx) -> None:
        m = ctx.model
        if not (hasattr(m, "system") and callable(getattr(m, "query", None)) and hasattr(m, "config")):
            raise ValueError("the worst-case driver needs a reach intersection model (system, query, config)")
        super().__init__(ctx)

    def reset(self) -> None:
        super().reset()
        self._tree: WorstCaseTree | None = None
        self._at: tuple[int, int] | None = None  # (level, row) in the tree the next observation should be
        self._done = False
        self._retry_at, self._backoff = 0, 1
        self.tree_builds = 0  # trees built this episode (1 when the path never left the first one)
        self.tree_states = 0  # states they held

    def _query(self):
        return self.model.query(self.goal_index, "max", float(self.ctx.threshold), float(self.ctx.confidence))

    def _joint(self, x: np.ndarray, belief: np.ndarray) -> np.ndarray:

        b = clip_belief(np.asarray(belief, dtype=float), 1e-12, 1.0)
        return np.concatenate([x, np.asarray(self.model.learner.from_belief(b[None]), dtype=float)[0]])

    def act(self, x_h: np.ndarray, belief: np.ndarray, step: int) -> int:
        x = np.asarray(x_h, dtype=float).reshape(3)
        p = self.probabilities(x)
        horizon = int(self.model.config.steps)
        if self._done or step >= horizon:
            return int(np.argmax(p))
        z = self._joint(x, belief)
        query = self._query()
        if np.asarray(query.target(z[None], self.model.system), dtype=float)[0] <= float(self.model.config.tol):
            self._done = True  # learnt: the analysed game is over
            return int(np.argmax(p))
        at = self._at
        if at is not None and self._tree is not None:
            zt = self._tree.levels[at[0]][at[1]]
            if not np.all(np.abs(zt - z) <= MATCH_ATOL):
                at = None
        if at is None:
            if step < self._retry_at:
                self.fallback_steps += 1
                return int(np.argmax(p))
            try:
                key = (self.goal_index, float(self.ctx.threshold), float(self.ctx.confidence))
                self._tree = _tree(self.model, query, z, horizon - int(step), float(self.model.config.tol),
                                   self.max_nodes, key)
            except TreeBudgetExceeded:
                self._tree, self._at = None, None
                self._retry_at, self._backoff = int(step) + self._backoff, 2 * self._backoff
                self.fallback_steps += 1
                return int(np.argmax(p))
            self.tree_builds += 1
            self.tree_states += sum(lv.shape[0] for lv in self._tree.levels)
            at = (0, 0)
        u = self._tree.best_action(at[0], at[1], likelihood=p)
        nxt = self._tree.successor(at[0], at[1], u)
        self._at = None if nxt is None else (at[0] + 1, nxt)
        return u
