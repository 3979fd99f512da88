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

import hashlib
import json
import warnings
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numba as nb
import numpy as np

from .cache import cache_dir, publish, q_table_checksum
from .grid_kernels import _axis_stencil, _breaks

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
        u = np.asarray(u, dtype=np.int64)
        if u.ndim == 0 and not self.stop_action:  # one control for every row (the exact search's case)
            if not 0 <= int(u) < self.n_controls:
                raise ValueError(f"control index must be in [0, {self.n_controls - 1}]")
            out = np.empty_like(x)
            out[:, 0] = x[:, 0] + self.speed * self.dt * np.cos(x[:, 2])
            out[:, 1] = x[:, 1] + self.speed * self.dt * np.sin(x[:, 2])
            out[:, 2] = wrap_angle(x[:, 2] + self.turn_rates[int(u)] * self.dt)
            return out
        u = np.broadcast_to(u, (x.shape[0],))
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
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if self.mode == "linear" and x.shape[1] == 3 and np.all(np.isfinite(x)):
            out = np.empty((x.shape[0], self.n_controls, len(self.goals)))
            _interp_q_linear3(self.q, *self._axis_params(), x, out)
            return out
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

    def _axis_params(self):
        a = self.axes
        return (np.array([ax.lo for ax in a]), np.array([ax.spacing for ax in a]),
                np.array([ax.n for ax in a], dtype=np.int64), np.array([ax.periodic for ax in a]))

    def box_model(self) -> "DubinsBoxModel":
        """Interval extension of :meth:`step` and :meth:`likelihood` (for :func:`reach.ttl_bounds`)."""
        return DubinsBoxModel(self)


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
        """Bounds of ``log P(u | x; g)`` over boxes from the exact range of every ``Q(x, v) - Q(x, u)`` over
        the box (compiled; same method as :func:`reach.abstraction.softmax_log_likelihood_box`)."""
        h = self.human
        lo = np.ascontiguousarray(lo, dtype=np.float64)
        hi = np.ascontiguousarray(hi, dtype=np.float64)
        lp_lo = np.empty((lo.shape[0], h.n_controls, len(h.goals)))
        lp_hi = np.empty_like(lp_lo)
        _box_log_softmax_range(h.q, *h._axis_params(), lo, hi, float(h.beta), lp_lo, lp_hi)
        return lp_lo, lp_hi

    def allowed_box(self, lo: np.ndarray, hi: np.ndarray, hypothesis: int, delta: float) -> np.ndarray:
        """(N, U) controls admissible at SOME state of each box for ``U^t = {u : P(u | x; g) >= delta}``
        (with the empty-set rule's most-likely candidates): the OR, over the Q-grid cells the box meets, of
        a per-cell table of :meth:`log_likelihood_box`'s verdicts (each cell's bound is sound for its
        points, so the union is for the box's; tighter than one bound over the whole box, and a table
        look-up instead of a vertex sweep). The table is built once per (hypothesis, delta)."""
        table = self._table(int(hypothesis), float(delta))
        out = np.zeros((lo.shape[0], table.shape[3]), dtype=np.bool_)
        _cells_any(table, *self.human._axis_params(), np.ascontiguousarray(lo, dtype=np.float64),
                   np.ascontiguousarray(hi, dtype=np.float64), out)
        return out

    def occupancy(self, x0: np.ndarray, steps: int, hypothesis: int, delta: float, max_nodes: int,
                  max_boxes: int, scale: float, table_vertices: int, slack: float,
                  disc: Optional[tuple] = None, sub: int = 1) -> tuple[list, int]:
        """:func:`reach.forward_occupancy` for ``U^t = {u : P(u | x; hypothesis) >= delta}`` (``delta`` > 0)
        compiled (:mod:`reach.scenarios.dubins_occupancy`): ``(boxes per level, exact levels)``; ``disc``:
        ``(x, y, radius, control)``, the control also allowed where a state or box may lie in the disc.
        Exact levels ``< 0`` (``-1 - exact levels``): some box had no admissible control."""
        from .dubins_occupancy import dubins_occupancy

        h = self.human
        table = self._table(int(hypothesis), float(delta), int(sub))
        alo, asp, an, aper = h._axis_params()
        d = np.zeros(3) if disc is None else np.array(disc[:3], dtype=np.float64)
        return dubins_occupancy(h.q, alo, asp, an, aper, float(h.beta), float(h.speed), float(h.dt), self._omega,
                                np.asarray(x0, dtype=np.float64).reshape(3).copy(), int(steps), int(hypothesis),
                                float(delta), int(max_nodes), int(max_boxes), float(scale),
                                np.asarray(self.resolution, dtype=np.float64), table, alo, asp / int(sub), aper,
                                float(table_vertices), d, -1 if disc is None else int(disc[3]), float(slack))

    def _table(self, g: int, delta: float, sub: int = 1) -> np.ndarray:
        """(cells..., U) bool: the controls admissible at some state of each cell of the Q grid, each cell cut
        into ``sub`` parts per axis (built once per (g, delta, sub), in chunks)."""
        key = (g, delta, sub)
        tables = self.__dict__.setdefault("_tables", {})
        if key not in tables:
            tables[key] = _cached_table(self, g, delta, sub)
        return tables[key]


TABLE_VERSION = 1


def _build_table(box: "DubinsBoxModel", g: int, delta: float, sub: int) -> np.ndarray:
    from .dubins_occupancy import allowed_table

    a = box.human.axes
    n = np.array([(ax.n - (0 if ax.periodic else 1)) * sub for ax in a], dtype=np.int64)  # (sub-)cells per axis
    out = np.ones((*n, box._omega.shape[0]), dtype=np.bool_)
    if delta > 0:
        allowed_table(box.human.q, *box.human._axis_params(), float(box.human.beta), int(g), float(delta),
                      np.array([ax.lo for ax in a]), np.array([ax.spacing / sub for ax in a]), n, out)
    return out


def _cached_table(box: "DubinsBoxModel", g: int, delta: float, sub: int) -> np.ndarray:
    """The per-cell table, cached on disk (``intersection-T-*.npz`` in the reach cache: keyed by the Q
    table's checksum, beta, the axes, ``g``, ``delta`` and ``sub``; checked on load, recomputed with a
    warning where damaged; computed in memory where the cache cannot be written)."""

    h = box.human
    spec = {"v": TABLE_VERSION, "q": box.__dict__.get("_q_sum") or q_table_checksum(h.q), "beta": float(h.beta),
            "axes": [[float(ax.lo), float(ax.hi), int(ax.n), bool(ax.periodic)] for ax in h.axes],
            "g": int(g), "delta": float(delta), "sub": int(sub)}
    box.__dict__["_q_sum"] = spec["q"]
    full = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()
    try:
        path = cache_dir() / f"intersection-T-{full[:20]}.npz"
    except (OSError, ValueError):
        return _build_table(box, g, delta, sub)
    if path.is_file() and not path.is_symlink():
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                table = np.unpackbits(data["bits"], count=int(np.prod(meta["shape"]))).astype(np.bool_)
            table = table.reshape(meta["shape"])
            if meta.get("config_hash") != full or hashlib.sha256(table.tobytes()).hexdigest() != meta.get("sha256"):
                raise ValueError("another configuration's table or damaged content")
            return table
        except Exception as e:  # noqa: BLE001 - damaged or swapped entry: recompute
            warnings.warn(f"occupancy-table cache entry {path} is damaged ({type(e).__name__}: {e}); recomputing it",
                          stacklevel=3)
    table = _build_table(box, g, delta, sub)
    try:
        publish(_PackedTable(table, full), path)
    except OSError:  # a read-only or full cache: the table is still right, only not kept
        pass
    return table


class _PackedTable:
    """A table as a cache entry: packed bits, its shape, checksum and configuration hash (``publish``)."""

    def __init__(self, table: np.ndarray, config_hash: str) -> None:
        self.table, self.config_hash = table, config_hash

    def save(self, path) -> None:
        meta = {"config_hash": self.config_hash, "shape": list(self.table.shape),
                "sha256": hashlib.sha256(self.table.tobytes()).hexdigest()}
        with open(path, "wb") as fh:
            np.savez_compressed(fh, bits=np.packbits(self.table.ravel()), meta=np.array(json.dumps(meta)))


@nb.njit(cache=True)
def _cell_range(lo, hi, alo, sp, n, periodic):
    """First and last cell index meeting [lo, hi] (bounded: clamped to the grid's cells; periodic: unwrapped,
    the caller takes them modulo the cell count)."""
    c0 = int(np.floor((lo - alo) / sp))
    c1 = int(np.floor((hi - alo) / sp))
    if periodic:
        if c1 - c0 >= n:
            c1 = c0 + n - 1
        return c0, c1
    top = n - 2
    return min(max(c0, 0), top), min(max(c1, 0), top)


@nb.njit(cache=True)
def _cells_any(table, alo, asp, an, aper, lo, hi, out):
    """out[i, u] = OR of table[cx, cy, ch, u] over the cells box i meets."""
    nh = table.shape[2]
    nu = table.shape[3]
    for i in range(lo.shape[0]):
        x0, x1 = _cell_range(lo[i, 0], hi[i, 0], alo[0], asp[0], an[0], aper[0])
        y0, y1 = _cell_range(lo[i, 1], hi[i, 1], alo[1], asp[1], an[1], aper[1])
        h0, h1 = _cell_range(lo[i, 2], hi[i, 2], alo[2], asp[2], an[2], aper[2])
        left = nu
        for u in range(nu):
            out[i, u] = False
        for cx in range(x0, x1 + 1):
            for cy in range(y0, y1 + 1):
                for c in range(h0, h1 + 1):
                    ch = c % nh
                    for u in range(nu):
                        if not out[i, u] and table[cx, cy, ch, u]:
                            out[i, u] = True
                            left -= 1
                    if left == 0:
                        break
                if left == 0:
                    break
            if left == 0:
                break


@nb.njit(cache=True, inline="always")
def _interp_point(q, alo, asp, an, aper, x0, x1, x2, acc, bad):
    """Trilinear Q at one point into ``acc`` (U, G); ``bad`` marks non-finite corners with weight > 0."""
    ng, _, nu = q.shape
    i0x, i1x, wx = _axis_stencil(x0, alo[0], asp[0], an[0], aper[0])
    i0y, i1y, wy = _axis_stencil(x1, alo[1], asp[1], an[1], aper[1])
    i0h, i1h, wh = _axis_stencil(x2, alo[2], asp[2], an[2], aper[2])
    s0 = an[1] * an[2]
    s1 = an[2]
    for u in range(nu):
        for g in range(ng):
            acc[u, g] = 0.0
            bad[u, g] = False
    for c in range(8):
        if c & 4:
            ix, w0 = i1x, wx
        else:
            ix, w0 = i0x, 1.0 - wx
        if c & 2:
            iy, w1 = i1y, wy
        else:
            iy, w1 = i0y, 1.0 - wy
        if c & 1:
            ih, w2 = i1h, wh
        else:
            ih, w2 = i0h, 1.0 - wh
        w = w0 * w1 * w2
        idx = ix * s0 + iy * s1 + ih
        for g in range(ng):
            for u in range(nu):
                val = q[g, idx, u]
                if np.isfinite(val):
                    acc[u, g] += w * val
                elif w > 0:
                    bad[u, g] = True


@nb.njit(cache=True)
def _interp_q_linear3(q, alo, asp, an, aper, x, out):
    """Q(x, u; g) (N, U, G) by trilinear interpolation of ``q`` (G, nodes, U); -inf where a non-finite
    corner has weight > 0 (as :meth:`DubinsHuman.q_values`)."""
    ng, _, nu = q.shape
    acc = np.empty((nu, ng))
    bad = np.empty((nu, ng), dtype=np.bool_)
    for p in range(x.shape[0]):
        _interp_point(q, alo, asp, an, aper, x[p, 0], x[p, 1], x[p, 2], acc, bad)
        for u in range(nu):
            for g in range(ng):
                out[p, u, g] = -np.inf if bad[u, g] else acc[u, g]


@nb.njit(cache=True)
def _box_log_softmax_range(q, alo, asp, an, aper, blo, bhi, beta, lp_lo, lp_hi):
    """Bounds (N, U, G) over each box of ``log P(u | x; g) = -log sum_v exp(beta (Q_v - Q_u))`` from the
    range of every difference ``Q(x, v; g) - Q(x, u; g)``: the interpolant is multilinear on every cell, so
    its extremes lie on the product of the box ends and the grid lines between them."""
    ng, _, nu = q.shape
    acc = np.empty((nu, ng))
    bad = np.empty((nu, ng), dtype=np.bool_)
    dmin = np.empty((1, nu, nu, ng))
    dmax = np.empty((1, nu, nu, ng))
    for i in range(blo.shape[0]):
        _box_qdiff_one(q, alo, asp, an, aper, blo, bhi, i, acc, bad, dmin, dmax)
        for u in range(nu):
            for g in range(ng):
                for side in range(2):
                    d = dmax if side == 0 else dmin
                    m = -np.inf
                    for v in range(nu):
                        if beta * d[0, u, v, g] > m:
                            m = beta * d[0, u, v, g]
                    t = 0.0
                    for v in range(nu):
                        t += np.exp(beta * d[0, u, v, g] - m)
                    if side == 0:
                        lp_lo[i, u, g] = -(m + np.log(t))
                    else:
                        lp_hi[i, u, g] = -(m + np.log(t))


@nb.njit(cache=True)
def _box_qdiff_range(q, alo, asp, an, aper, blo, bhi, dmin, dmax):
    """Range over each box of ``Q(x, v; g) - Q(x, u; g)`` into ``dmin``/``dmax`` (N, U, V, G)."""
    ng, _, nu = q.shape
    acc = np.empty((nu, ng))
    bad = np.empty((nu, ng), dtype=np.bool_)
    dmi = np.empty((1, nu, nu, ng))
    dma = np.empty((1, nu, nu, ng))
    for i in range(blo.shape[0]):
        _box_qdiff_one(q, alo, asp, an, aper, blo, bhi, i, acc, bad, dmi, dma)
        dmin[i] = dmi[0]
        dmax[i] = dma[0]


@nb.njit(cache=True)
def _box_qdiff_one(q, alo, asp, an, aper, blo, bhi, i, acc, bad, dmin, dmax):
    ng, _, nu = q.shape
    if True:
        bx = _breaks(blo[i, 0], bhi[i, 0], alo[0], asp[0], an[0], aper[0])
        by = _breaks(blo[i, 1], bhi[i, 1], alo[1], asp[1], an[1], aper[1])
        bh = _breaks(blo[i, 2], bhi[i, 2], alo[2], asp[2], an[2], aper[2])
        for u in range(nu):
            for v in range(nu):
                for g in range(ng):
                    dmin[0, u, v, g] = np.inf
                    dmax[0, u, v, g] = -np.inf
        for a in range(bx.size):
            for b in range(by.size):
                for c in range(bh.size):
                    _interp_point(q, alo, asp, an, aper, bx[a], by[b], bh[c], acc, bad)
                    for u in range(nu):
                        for v in range(nu):
                            for g in range(ng):
                                d = acc[v, g] - acc[u, g]
                                if d < dmin[0, u, v, g]:
                                    dmin[0, u, v, g] = d
                                if d > dmax[0, u, v, g]:
                                    dmax[0, u, v, g] = d
