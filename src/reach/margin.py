"""Belief-free TTL solve for two-hypothesis log-odds Bayes learners: the evidence margin.

With a :class:`reach.BayesLearner` in log-odds coordinates and two hypotheses, one observation shifts
the estimate by ``s(x, u) = log P(u|x;theta_0) - log P(u|x;theta_1)``, *independently of the
estimate*. For a :class:`reach.BeliefTarget` on hypothesis ``k`` write the target's margin as
``l(z) = c - sigma e`` (``sigma = +1`` for ``k = 0``, ``-1`` for ``k = 1``; ``c = logit(confidence)``).
Along a control sequence the evidence ``sigma e`` grows by the partial sums ``S_j`` of
``sigma s(x_i, u_i)``, so the target (``l <= tol``) is reached within ``k`` steps iff
``max_{j <= k} S_j >= l(z0) - tol``. The best the human can do about ``max_j S_j`` over ``k`` steps is

    H_0(x) = 0,    H_k(x) = max(0, opt_{u in U(x)} [sigma s(x, u) + H_{k-1}(f(x, u))])

(``opt = min`` for the adversarial ``max`` strategy, ``max`` for the cooperative ``min`` one), and

    TTL(x, e) = dt * min{k : H_k(x) >= l(x, e) - tol}.

This is exact (the belief axis is removed, not discretised): no belief clamping, no interpolation
across the target boundary, and ``H`` lives on the physical grid alone, so that grid can be as fine
as the human model's own Q grid at a fraction of the joint solve's memory. The only approximation
left is the multilinear interpolation of ``H`` over physical cells (``corner_min=True`` takes the
smallest corner value instead, which errs towards a later worst-case TTL). :func:`solve_margin`
refuses any other learner, estimate or target with a ``ValueError``.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from . import margin_kernels as mk
from .grid import Axis, stencil
from .learners import BayesLearner
from .query import BeliefTarget, Query
from .solve import SolveStats, Trajectory
from .system import JointSystem


def _check_applicable(system: JointSystem, query: Query) -> int:
    """The sign ``sigma`` of the analysed hypothesis, or a ValueError saying why the margin solve does not apply."""
    lr = system.learner
    if type(lr) is not BayesLearner or lr.coords != "logodds" or lr.n_hypotheses != 2:
        raise ValueError("solve_margin needs a two-hypothesis reach.BayesLearner with coords='logodds' "
                         f"(got {lr.describe()}); use reach.solve for other learners")
    if not isinstance(query.target, BeliefTarget):
        raise ValueError(f"solve_margin needs a BeliefTarget, got {type(query.target).__name__}; use reach.solve")
    if not 0 < query.target.confidence < 1:
        raise ValueError(f"solve_margin needs a target confidence in (0, 1), got {query.target.confidence}")
    if query.target.hypothesis not in (0, 1):
        raise ValueError(f"hypothesis must be 0 or 1, got {query.target.hypothesis}")
    return 1 if query.target.hypothesis == 0 else -1


def evidence_shifts(system: JointSystem, x: np.ndarray, sign: int) -> np.ndarray:
    """``sigma s(x, u)`` (N, n_controls): the log-odds shift of the learner's own update
    (:meth:`reach.BayesLearner._apply` from ``e = 0``, the same floating-point operations as
    ``update``), with the likelihood evaluated once for all controls."""
    lr = system.learner
    if type(lr) is not BayesLearner or lr.coords != "logodds" or lr.n_hypotheses != 2:
        raise ValueError("evidence shifts need a two-hypothesis log-odds BayesLearner")
    p = lr._checked_likelihood(np.atleast_2d(np.asarray(x, dtype=np.float64)))
    n = p.shape[0]
    out = np.empty((n, system.n_controls))
    zero = np.zeros((n, 1))
    for u in range(system.n_controls):
        s = lr._apply(zero, p[:, u, :])
        if not np.all(np.isfinite(s)):
            raise ValueError(f"the learner's log-odds shift is not finite (control {u})")
        out[:, u] = sign * s[:, 0]
    return out


@dataclass
class MarginSolution:
    """``H_k`` (``values[k]``, float64, shape ``(steps+1, n_physical)``) on a physical grid.

    Answers the same questions as :class:`reach.Solution` (``ttl``, ``ttl_steps``, ``ttl_map``,
    ``optimal_action``, ``trajectory``, ``save``/``load``) for any joint state ``z = [x, e]``.
    """

    axes: tuple
    values: np.ndarray
    sign: int
    dt: float
    strategy: str
    tol: float
    corner_min: bool
    stats: SolveStats
    config: dict
    system: Optional[JointSystem] = None
    query: Optional[Query] = None
    _kargs: tuple = field(default=(), repr=False)

    def __post_init__(self) -> None:
        a = self.axes
        shape = [ax.n for ax in a]
        self._kargs = (np.array([ax.lo for ax in a]), np.array([ax.spacing for ax in a]),
                       np.array(shape, dtype=np.int64), np.array([ax.periodic for ax in a]),
                       np.array([int(np.prod(shape[k + 1:])) for k in range(len(a))], dtype=np.int64))
        self.values = np.ascontiguousarray(self.values, dtype=np.float64)
        self._logit = float(np.log(self.confidence) - np.log1p(-self.confidence))

    @property
    def confidence(self) -> float:
        return float(self.config["confidence"])

    @property
    def steps(self) -> int:
        return self.values.shape[0] - 1

    @property
    def state_dim(self) -> int:
        return len(self.axes)

    def _need(self, z: np.ndarray) -> np.ndarray:
        """``l(z) - tol`` (the evidence still missing), from the estimate column."""
        return (self._logit - self.sign * z[:, self.state_dim]) - self.tol

    def ttl_steps(self, z0: np.ndarray) -> np.ndarray:
        """Steps to learn from each joint state (row of ``z0``); ``-1`` where not within the horizon."""
        z = _rows(z0, self.state_dim + 1, "z0")
        return mk.margin_first_hit(self.values, *self._kargs, np.ascontiguousarray(z[:, : self.state_dim]),
                                   self._need(z), self.corner_min)

    def ttl(self, z0: np.ndarray) -> np.ndarray:
        """Time to learn (s) from each row of ``z0``; ``inf`` where not within the horizon."""
        k = self.ttl_steps(z0)
        return np.where(k >= 0, k * self.dt, np.inf)

    def ttl_map(self, estimates: Sequence[float]) -> np.ndarray:
        """TTL (s) at every physical node for each log-odds estimate: shape ``physical shape + (len(estimates),)``."""
        e = np.asarray(estimates, dtype=np.float64).reshape(-1)
        need = (self._logit - self.sign * e) - self.tol
        h = self.values
        first = np.full((h.shape[1], e.size), -1, dtype=np.int64)
        for k in range(h.shape[0] - 1, -1, -1):  # H_k is non-decreasing in k: scan from the end
            first[h[k][:, None] >= need[None, :]] = k
        out = np.where(first >= 0, first * self.dt, np.inf)
        return out.reshape(tuple(a.n for a in self.axes) + (e.size,))

    def values_at(self, x: np.ndarray) -> np.ndarray:
        """``H_k(x)`` for every ``k`` at physical states ``x``: shape ``(steps+1, N)``."""
        x = _rows(x, self.state_dim, "x")
        idx, w, _ = stencil(self.axes, x, "linear")
        hv = self.values[:, idx]
        if self.corner_min:
            return np.where(w[None] > 0, hv, np.inf).min(axis=2)
        return np.einsum("tnc,nc->tn", hv, w)

    # ---- actions and trajectories -------------------------------------------------------------
    def _require_model(self):
        if self.system is None or self.query is None:
            raise ValueError("this solution has no system/query attached (loaded from disk?): pass system= and query= to load()")
        return self.system, self.query

    def optimal_action(self, z: np.ndarray, steps_to_go: int) -> np.ndarray:
        """The strategy's control per row with ``steps_to_go`` steps left: the adversary (``max``)
        keeps the evidence ``sigma s + H_{k-1}(f)`` smallest, the cooperative human the largest
        (ties: the lowest index)."""
        system, query = self._require_model()
        if not 1 <= steps_to_go <= self.steps:
            raise ValueError(f"steps_to_go must be in [1, {self.steps}], got {steps_to_go}")
        z = _rows(z, self.state_dim + 1, "z")
        x = z[:, : self.state_dim]
        adm = query.admissible(x, system)
        s = evidence_shifts(system, x, self.sign)
        val = np.full(adm.shape, np.nan)
        for u in range(system.n_controls):
            val[:, u] = s[:, u] + self.values_at(system.next_states(x, u))[steps_to_go - 1]
        key = np.where(adm, val if self.strategy == "max" else -val, np.inf)
        return np.argmin(key, axis=1)

    def trajectory(self, z0: np.ndarray, steps: Optional[int] = None, stop_at_target: bool = True) -> Trajectory:
        """Roll out the strategy from one joint state with the exact dynamics and learner;
        ``values`` holds ``H_k(x) - (l(z) - tol)`` (>= 0: learnt within the k steps to go)."""
        system, query = self._require_model()
        z = _rows(z0, self.state_dim + 1, "z0")
        if z.shape[0] != 1:
            raise ValueError("trajectory takes one initial state")
        n = self.steps if steps is None else int(steps)
        if not 1 <= n <= self.steps:
            raise ValueError(f"steps must be in [1, {self.steps}], got {steps}")
        states, controls, vals, reached = [z[0].copy()], [], [], None
        for j in range(n):
            if query.target(z, system)[0] <= self.tol:
                reached = j
                if stop_at_target:
                    break
            k = n - j
            vals.append(float(self.values_at(z[:, : self.state_dim])[k][0] - self._need(z)[0]))
            u = int(self.optimal_action(z, k)[0])
            controls.append(u)
            z = system.step(z, u)
            states.append(z[0].copy())
        if reached is None and query.target(z, system)[0] <= self.tol:
            reached = len(states) - 1
        k = max(0, n - len(controls))
        vals.append(float(self.values_at(z[:, : self.state_dim])[k][0] - self._need(z)[0]))
        return Trajectory(np.array(states), np.array(controls, dtype=np.int64), np.array(vals), reached, self.dt)

    # ---- storage ------------------------------------------------------------------------------
    def save(self, path) -> None:
        """Save ``H``, axes and configuration (``.npz``)."""
        meta = {"axes": [a.to_dict() for a in self.axes], "sign": self.sign, "dt": self.dt,
                "strategy": self.strategy, "tol": self.tol, "corner_min": self.corner_min,
                "stats": self.stats.to_dict(), "config": self.config}
        from .solve import sealed_meta

        meta = sealed_meta(meta, {"values": self.values})
        with open(path, "wb") as fh:
            np.savez(fh, values=self.values, meta=np.array(json.dumps(meta)))

    @classmethod
    def load(cls, path, system: Optional[JointSystem] = None, query: Optional[Query] = None) -> "MarginSolution":
        """Load a saved solution; :class:`reach.solve.SolutionFileError` if it is damaged (configuration
        hash, array checksum) or was computed for another ``query``."""
        from .solve import SolutionFileError, check_sealed

        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                values = data["values"]
        except Exception as e:  # noqa: BLE001 - truncated, empty, not an npz
            raise SolutionFileError(f"solution file {path}: damaged ({type(e).__name__}: {e})") from None
        check_sealed(str(path), meta, {"values": values}, query)
        return cls(tuple(Axis(**a) for a in meta["axes"]), values, int(meta["sign"]), float(meta["dt"]),
                   meta["strategy"], float(meta["tol"]), bool(meta["corner_min"]), SolveStats(**meta["stats"]),
                   meta["config"], system, query)


def _rows(z, d: int, name: str) -> np.ndarray:
    z = np.atleast_2d(np.asarray(z, dtype=np.float64))
    if z.ndim != 2 or z.shape[1] != d:
        raise ValueError(f"{name} must have shape (N, {d}) or ({d},), got {np.shape(z)}")
    if not np.all(np.isfinite(z)):
        raise ValueError(f"{name} contains NaN or infinite entries")
    return z


def solve_margin(system: JointSystem, axes: Sequence[Axis], query: Query, steps: int, *, tol: float = 0.0,
                 corner_min: bool = False, config: Optional[dict] = None) -> MarginSolution:
    """Solve ``H_k`` on the physical grid ``axes`` for ``steps`` steps (see the module docstring).

    axes: the physical axes (``system.state_dim`` of them); next states beyond a bounded axis are
      clamped onto it. tol: the TTL counts ``l(z) <= tol`` as reached (as :func:`reach.solve`).
    corner_min: interpolate ``H`` at next states by the smallest stencil corner instead of
      multilinearly (in the backup and in queries): later worst-case TTLs.
    Raises ValueError for systems or queries it does not apply to (see :func:`_check_applicable`).
    """
    sign = _check_applicable(system, query)
    axes = tuple(axes)
    if len(axes) != system.state_dim or not all(isinstance(a, Axis) for a in axes):
        raise ValueError(f"axes must be {system.state_dim} reach.Axis objects (the physical grid), got {len(axes)}")
    if isinstance(steps, bool) or int(steps) != steps or steps <= 0:
        raise ValueError(f"horizon steps must be a positive integer, got {steps}")
    if not np.isfinite(tol):
        raise ValueError("tol must be finite")
    t0 = time.perf_counter()
    shape = [a.n for a in axes]
    mesh = np.meshgrid(*[a.nodes for a in axes], indexing="ij")
    X = np.stack([m.ravel() for m in mesh], axis=1)
    n_x, n_u = X.shape[0], system.n_controls
    adm = np.ascontiguousarray(query.admissible(X, system), dtype=bool)
    shift = np.ascontiguousarray(evidence_shifts(system, X, sign))
    n_c = 1 << len(axes)
    idx = np.empty((n_x, n_u, n_c), dtype=np.int64)
    w = np.empty((n_x, n_u, n_c))
    outside = 0
    for u in range(n_u):
        idx[:, u], w[:, u], out = stencil(axes, system.next_states(X, u), "linear")
        outside += int((out & adm[:, u]).sum())
    t1 = time.perf_counter()
    h = np.zeros((int(steps) + 1, n_x))
    minimize = query.strategy == "max"
    for k in range(1, int(steps) + 1):
        mk.margin_backup(h[k - 1], h[k], shift, idx, w, adm, minimize, corner_min)
    t2 = time.perf_counter()
    stats = SolveStats(solve_s=t2 - t1, precompute_s=t1 - t0, backups=int(steps) * int(adm.sum()),
                       physical_out_of_grid=outside, estimate_out_of_grid=0, excluded_controls=0)
    cfg = {"system": system.describe(), "query": query.describe(), "steps": int(steps), "solver": "margin",
           "confidence": float(query.target.confidence), "shape": shape}
    if config:
        cfg["user"] = config
    return MarginSolution(axes, h, sign, float(system.dt), query.strategy, float(tol), bool(corner_min), stats,
                          cfg, system, query)
