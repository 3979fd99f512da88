"""A Dubins-car human with goal-conditioned Boltzmann actions.

State ``x = (px, py, phi)`` (m, m, rad), fixed speed ``v`` (m/s), controls = turn rates (rad/s) and an
optional STOP that is only available at a goal. One step of ``dt`` seconds (the position moves along
the heading held *before* the turn, as in the paper and the reference code):

    px' = px + v dt cos(phi),  py' = py + v dt sin(phi),  phi' = phi + omega dt  (mod 2 pi)

``Q(x, u; g)`` comes from value iteration on the physical grid: reward -1 for going straight,
``turn_cost`` for a turn, ``off_road_reward`` (terminal) for leaving the grid or the road, 0 for
STOP at the goal (or, without STOP, the goal region is absorbing with value 0); discount ``gamma``.
The likelihood is ``P(u | x; g) ∝ exp(beta Q(x, u; g))`` over the controls available at ``x``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numba as nb
import numpy as np

from ..grid import Axis, mesh, stencil

OffRoadFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Goal:
    """A goal pose; ``radius`` (m) and ``heading_tol`` (rad) define its region. ``radius=0`` means the
    single physical node nearest the pose (x, y and heading), as the reference code does."""

    name: str
    x: float
    y: float
    heading: float
    radius: float = 0.0
    heading_tol: float = np.pi / 4


def wrap_angle(phi: np.ndarray) -> np.ndarray:
    return np.mod(phi, 2 * np.pi)


@dataclass
class DubinsHuman:
    """Dubins human on a physical grid with one Q table per goal (see module docstring)."""

    axes: tuple[Axis, Axis, Axis]
    speed: float
    turn_rates: Sequence[float]
    dt: float
    goals: Sequence[Goal]
    off_road: OffRoadFn
    stop_action: bool = False
    beta: float = 1.0
    gamma: float = 0.98
    turn_cost: float = float(np.sqrt(2.0))
    off_road_reward: float = -1e9
    vi_tol: float = 0.01
    vi_max_iter: int = 5000
    mode: str = "linear"
    off_road_on_node: bool = False
    q_table: Optional[np.ndarray] = field(default=None, repr=False)  # precomputed Q (cache), else solved
    q: np.ndarray = field(init=False, repr=False)  # (n_goals, n_phys, n_u)
    goal_masks: np.ndarray = field(init=False, repr=False)  # (n_goals, n_phys) bool
    vi_iterations: list = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.speed) and self.speed >= 0):
            raise ValueError(f"speed must be a finite number >= 0 m/s, got {self.speed}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be > 0 s, got {self.dt}")
        if len(self.goals) < 2:
            raise ValueError("at least two goals are needed")
        if not self.axes[2].periodic:
            raise ValueError("the heading axis must be periodic")
        self.turn_rates = tuple(float(w) for w in self.turn_rates)
        self.nodes = mesh(self.axes)
        self.goal_masks = np.stack([self._goal_mask(g) for g in self.goals])
        shape = (len(self.goals), len(self.nodes), self.n_controls)
        if self.q_table is not None and self.q_table.shape == shape:
            self.q = self.q_table
        else:
            self.q = np.stack([self._value_iteration(k) for k in range(len(self.goals))])
        self.q_table = None

    # ---- model -------------------------------------------------------------------------------
    @property
    def n_controls(self) -> int:
        return len(self.turn_rates) + (1 if self.stop_action else 0)

    @property
    def stop_index(self) -> Optional[int]:
        return len(self.turn_rates) if self.stop_action else None

    @property
    def goal_names(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.goals)

    def step(self, x: np.ndarray, u) -> np.ndarray:
        """Exact Dubins step of states ``x`` (N, 3) under control indices ``u`` (int or (N,))."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        u = np.broadcast_to(np.asarray(u, dtype=np.int64), (x.shape[0],))
        if np.any(u < 0) or np.any(u >= self.n_controls):
            raise ValueError(f"control index must be in [0, {self.n_controls - 1}]")
        omega = np.array(self.turn_rates + ((0.0,) if self.stop_action else ()))[u]
        moving = np.ones(x.shape[0]) if not self.stop_action else (u != self.stop_index).astype(float)
        out = np.empty_like(x)
        out[:, 0] = x[:, 0] + moving * self.speed * self.dt * np.cos(x[:, 2])
        out[:, 1] = x[:, 1] + moving * self.speed * self.dt * np.sin(x[:, 2])
        out[:, 2] = wrap_angle(x[:, 2] + omega * self.dt)
        return out

    def _goal_mask(self, g: Goal) -> np.ndarray:
        if g.radius == 0.0:
            m = np.zeros(len(self.nodes), dtype=bool)
            m[stencil(self.axes, np.array([[g.x, g.y, wrap_angle(g.heading)]]), "nearest")[0][0, 0]] = True
            return m
        d = np.hypot(self.nodes[:, 0] - g.x, self.nodes[:, 1] - g.y)
        dh = np.abs((self.nodes[:, 2] - g.heading + np.pi) % (2 * np.pi) - np.pi)
        m = (d <= g.radius) & (dh <= g.heading_tol)
        if not m.any():
            raise ValueError(f"goal {g.name!r}: its region contains no grid node; enlarge radius or heading_tol")
        return m

    def in_goal(self, x: np.ndarray, k: int) -> np.ndarray:
        """Whether states ``x`` (N, 3) lie in goal ``k``'s region (nearest node for point goals)."""
        idx, _, _ = stencil(self.axes, np.atleast_2d(x), "nearest")
        return self.goal_masks[k][idx[:, 0]]

    def _value_iteration(self, k: int) -> np.ndarray:
        """Q(x, u; g_k) on the physical nodes, (n_phys, n_u)."""
        n, nu = len(self.nodes), self.n_controls
        goal = self.goal_masks[k]
        idx = np.zeros((nu, n, 1 if self.mode == "nearest" else 8), dtype=np.int64)
        w = np.zeros(idx.shape)
        reward = np.zeros((nu, n))
        terminal_bad = np.zeros((nu, n), dtype=bool)
        for u in range(nu):
            if self.stop_action and u == self.stop_index:
                idx[u, :, 0], w[u, :, 0] = np.arange(n), 1.0
                continue
            nxt = self.step(self.nodes, u)
            idx[u], w[u], outside = stencil(self.axes, nxt, self.mode)
            pos = self.nodes[idx[u][:, 0]] if self.off_road_on_node else nxt
            terminal_bad[u] = outside | self.off_road(pos[:, 0], pos[:, 1])
            reward[u] = -1.0 if self.turn_rates[u] == 0.0 else -self.turn_cost
        stop = np.zeros(nu, dtype=np.bool_)
        if self.stop_action:
            stop[self.stop_index] = True
        q = np.empty((n, nu))
        it = _value_iteration(idx, w, reward, terminal_bad, goal, stop, self.stop_action, self.gamma,
                              self.off_road_reward, self.vi_tol, self.vi_max_iter, q)
        self.vi_iterations.append(int(it))
        return self._mask_unavailable(q, goal)

    def _mask_unavailable(self, q: np.ndarray, goal_mask: np.ndarray) -> np.ndarray:
        if self.stop_action:
            q[:, self.stop_index] = np.where(goal_mask, 0.0, -np.inf)
        return q

    def available(self, x: np.ndarray) -> np.ndarray:
        """(N, n_u) physically available controls: STOP only inside some goal region."""
        x = np.atleast_2d(x)
        m = np.ones((x.shape[0], self.n_controls), dtype=bool)
        if self.stop_action:
            m[:, self.stop_index] = np.any([self.in_goal(x, k) for k in range(len(self.goals))], axis=0)
        return m

    def q_values(self, x: np.ndarray) -> np.ndarray:
        """Q(x, u; g) at states ``x`` (N, 3), interpolated in the model's mode: (N, n_u, n_goals)."""
        idx, w, _ = stencil(self.axes, np.atleast_2d(x), self.mode)
        q = self.q[:, idx, :]  # (G, N, C, U)
        # -inf (unavailable STOP) must not be mixed by interpolation weights
        finite = np.isfinite(q)
        qv = np.where(finite, q, 0.0)
        val = np.einsum("gncu,nc->nug", qv, w)
        bad = np.einsum("gncu,nc->nug", (~finite).astype(float), (w > 0).astype(float)) > 0
        return np.where(bad, -np.inf, val)

    def likelihood(self, x: np.ndarray) -> np.ndarray:
        """Boltzmann ``P(u | x; g)`` (N, n_u, n_goals); STOP has probability 0 away from goal ``g``."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        q = self.q_values(x)
        if self.stop_action:
            for k in range(len(self.goals)):
                q[:, self.stop_index, k] = np.where(self.in_goal(x, k), 0.0, -np.inf)
        z = self.beta * q
        z = z - np.max(z, axis=1, keepdims=True)
        p = np.exp(z)
        return p / p.sum(axis=1, keepdims=True)

    def box_model(self) -> "DubinsBoxModel":
        """Interval extension of :meth:`step` and :meth:`likelihood` (for :func:`reach.ttl_bounds`)."""
        return DubinsBoxModel(self)

    def most_likely_rollout(self, x0: np.ndarray, goal: int, steps: int) -> np.ndarray:
        """Poses (steps+1, 3) of the most likely action sequence towards ``goal``."""
        x = np.atleast_2d(np.asarray(x0, dtype=np.float64)).copy()
        out = [x[0].copy()]
        for _ in range(int(steps)):
            u = int(np.argmax(self.likelihood(x)[0, :, goal]))
            x = self.step(x, u)
            out.append(x[0].copy())
        return np.array(out)


@nb.njit(cache=True)
def _value_iteration(idx, w, reward, bad, goal, stop, has_stop, gamma, bad_reward, tol, max_iter, q):
    """Q(x,u) = r(x,u) + gamma V(f(x,u)) (``bad_reward``, terminal, if f leaves the road/grid);
    V = max_u Q; STOP (only at the goal) gives 0; without STOP the goal is absorbing with V = 0.
    Iterates until max |V_new - V| < tol; returns the number of sweeps."""
    nu, n, nc = idx.shape
    v = np.zeros(n)
    v_new = np.empty(n)
    it = 0
    for it in range(1, max_iter + 1):
        delta = 0.0
        for s in range(n):
            best = -np.inf
            for u in range(nu):
                if stop[u]:
                    qu = 0.0 if goal[s] else -np.inf
                elif bad[u, s]:
                    qu = bad_reward
                else:
                    acc = 0.0
                    for c in range(nc):
                        acc += w[u, s, c] * v[idx[u, s, c]]
                    qu = reward[u, s] + gamma * acc
                q[s, u] = qu
                if qu > best:
                    best = qu
            if goal[s] and not has_stop:
                best = 0.0
            v_new[s] = best
            d = abs(best - v[s])
            if d > delta:
                delta = d
        v[:] = v_new
        if delta < tol:
            break
    return it


class DubinsBoxModel:
    """:class:`reach.abstraction.BoxModel` of a :class:`DubinsHuman` without STOP: boxes (N, 3) of
    ``(px, py, phi)`` (``phi`` unwrapped, ``lo <= hi``)."""

    def __init__(self, human: DubinsHuman):
        from ..abstraction import AbstractionUnavailable

        if human.stop_action:
            raise AbstractionUnavailable("no box model for a Dubins human with STOP (unavailable controls)")
        self.human = human
        self.periods = (None, None, 2 * np.pi)
        self.resolution = tuple(float(a.spacing) for a in human.axes)
        self._omega = np.array(human.turn_rates, dtype=np.float64)

    def step_box(self, lo: np.ndarray, hi: np.ndarray, u: int):
        from ..abstraction import interval_cos

        h = self.human
        d = h.speed * h.dt
        c_lo, c_hi = interval_cos(lo[:, 2], hi[:, 2])
        s_lo, s_hi = interval_cos(lo[:, 2] - np.pi / 2, hi[:, 2] - np.pi / 2)
        w = self._omega[int(u)] * h.dt
        lo2 = np.column_stack([lo[:, 0] + d * c_lo, lo[:, 1] + d * s_lo, lo[:, 2] + w])
        hi2 = np.column_stack([hi[:, 0] + d * c_hi, hi[:, 1] + d * s_hi, hi[:, 2] + w])
        return lo2, hi2

    def log_likelihood_box(self, lo: np.ndarray, hi: np.ndarray):
        from ..abstraction import softmax_log_likelihood_box

        return softmax_log_likelihood_box(self.human.q_values, self.human.axes, lo, hi, self.human.beta)
