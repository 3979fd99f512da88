"""Planar pedestrian on an occupancy map with grid actions, and its Boltzmann (noisily-rational) models.

Frame: world metres, x to the right, y up. The pedestrian lives on the nodes of two uniform axes
(the physical axes of a :class:`reach.Grid`); each step it stays or moves to one of the 8 neighbouring
nodes (the reference's grid actions: straight moves are one node spacing ``h``, diagonal ones ``h*sqrt(2)``;
with ``dt = h / v`` the straight speed is ``v``). Moves into occupied nodes or off the axes are not
available. Q-functions come from value iteration on the node graph with a discount:

    Q(x, u) = c(u) + gamma * V(x + move(u)),   V(x) = max_u Q(x, u),   V(goal) = 0 (absorbing)

with ``c = -1`` per straight move or stay and ``-sqrt(2)`` per diagonal move. The model

    P(u | x; beta) = exp(beta Q(x, u)) / sum_{u' available} exp(beta Q(x, u'))

gives likelihoods over hypotheses that differ in the goal (one Q per goal) or in beta (one Q, several betas).

Map files (``reach/scenarios/maps/*.txt``): ``;`` starts a comment line, a line ``bounds: xlo xhi ylo yhi``
gives the extent in metres, then one text row per cell row, ``#`` occupied and ``.`` free; the first row
is the top (largest y), the first column the left (smallest x).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from ..grid import Axis
from ..learners import BayesLearner
from ..system import JointSystem

#: The 9 grid actions as node offsets (dx, dy): stay, then counter-clockwise from +x.
MOVES = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [-1, 1], [-1, 0], [-1, -1], [0, -1], [1, -1]], dtype=np.int64)
#: Headings (rad) of the moves (stay has none: NaN).
HEADINGS = np.concatenate([[np.nan], np.arange(8) * np.pi / 4])
STAY = 0


@dataclass(frozen=True)
class OccupancyMap:
    """A 2D occupancy map: ``occupied[r, c]``, row 0 at the top (max y), column 0 at the left (min x).

    ``bounds = (xlo, xhi, ylo, yhi)`` in metres; points outside the bounds count as occupied.
    """

    occupied: np.ndarray
    bounds: tuple[float, float, float, float]
    name: str = "map"

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupied, dtype=bool)
        if occ.ndim != 2 or min(occ.shape) < 1:
            raise ValueError(f"occupied must be a non-empty 2D array, got shape {occ.shape}")
        xlo, xhi, ylo, yhi = (float(b) for b in self.bounds)
        if not (np.isfinite([xlo, xhi, ylo, yhi]).all() and xhi > xlo and yhi > ylo):
            raise ValueError(f"bounds must be finite (xlo, xhi, ylo, yhi) with xhi > xlo and yhi > ylo, got {self.bounds}")
        object.__setattr__(self, "occupied", occ)
        object.__setattr__(self, "bounds", (xlo, xhi, ylo, yhi))

    @classmethod
    def from_text(cls, text: str, name: str = "map") -> "OccupancyMap":
        """Parse the map text format described in the module docstring."""
        bounds, rows = None, []
        for raw in text.splitlines():
            line = raw.strip()
            if not line or line.startswith(";"):
                continue
            if line.startswith("bounds:"):
                parts = line.split(":", 1)[1].split()
                if len(parts) != 4:
                    raise ValueError(f"map {name!r}: 'bounds:' needs 4 numbers (xlo xhi ylo yhi), got {parts}")
                bounds = tuple(float(p) for p in parts)
                continue
            bad = set(line) - {"#", "."}
            if bad:
                raise ValueError(f"map {name!r}: cells must be '#' (occupied) or '.' (free), found {sorted(bad)}")
            rows.append([ch == "#" for ch in line])
        if bounds is None:
            raise ValueError(f"map {name!r}: missing 'bounds: xlo xhi ylo yhi' line")
        if not rows or len({len(r) for r in rows}) != 1:
            raise ValueError(f"map {name!r}: rows must be non-empty and all of the same length")
        return cls(np.array(rows, dtype=bool), bounds, name)

    @classmethod
    def load(cls, path: str | Path) -> "OccupancyMap":
        """Load a map text file."""
        p = Path(path)
        return cls.from_text(p.read_text(), name=p.stem)

    @classmethod
    def packaged(cls, name: str) -> "OccupancyMap":
        """One of the maps shipped with the package (``"bookstore"``, ``"living_room"``)."""
        available = sorted(p.name[:-4] for p in resources.files(__package__).joinpath("maps").iterdir()
                           if p.name.endswith(".txt"))
        if name not in available:
            raise ValueError(f"unknown packaged map {name!r}; available: {available}")
        return cls.from_text(resources.files(__package__).joinpath("maps", f"{name}.txt").read_text(), name=name)

    @property
    def cell_size(self) -> tuple[float, float]:
        """(width, height) of one map cell in metres."""
        xlo, xhi, ylo, yhi = self.bounds
        return (xhi - xlo) / self.occupied.shape[1], (yhi - ylo) / self.occupied.shape[0]

    def is_occupied(self, xy: np.ndarray) -> np.ndarray:
        """Occupancy of world points ``xy`` (N, 2) in metres; outside the bounds counts as occupied."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        xlo, xhi, ylo, yhi = self.bounds
        cw, ch = self.cell_size
        col = np.floor((xy[:, 0] - xlo) / cw).astype(np.int64)
        row = np.floor((yhi - xy[:, 1]) / ch).astype(np.int64)
        nr, nc = self.occupied.shape
        # a point exactly on the upper/right bound belongs to the last cell
        col = np.where(np.isclose(xy[:, 0], xhi), nc - 1, col)
        row = np.where(np.isclose(xy[:, 1], ylo), nr - 1, row)
        inside = (col >= 0) & (col < nc) & (row >= 0) & (row < nr)
        out = np.ones(xy.shape[0], dtype=bool)
        out[inside] = self.occupied[row[inside], col[inside]]
        return out


@dataclass(frozen=True)
class GridWorld:
    """Free/occupied nodes of two physical axes; ``free[ix, iy]`` (x index first, as in :class:`reach.Grid`).

    ``stay``: optional ``(n_x, n_y)`` bool mask of the nodes where standing still is allowed (default:
    everywhere). A node with no available move always keeps 'stay' (so every node has an action).
    """

    x_axis: Axis
    y_axis: Axis
    free: np.ndarray
    stay: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        if self.x_axis.periodic or self.y_axis.periodic:
            raise ValueError("GridWorld axes must be bounded (periodic=False)")
        f = np.asarray(self.free, dtype=bool)
        if f.shape != (self.x_axis.n, self.y_axis.n):
            raise ValueError(f"free must have shape ({self.x_axis.n}, {self.y_axis.n}), got {f.shape}")
        if not np.isclose(self.x_axis.spacing, self.y_axis.spacing, rtol=1e-9):
            raise ValueError(f"x and y axes must have equal spacing for grid actions, got "
                             f"{self.x_axis.spacing} and {self.y_axis.spacing}")
        object.__setattr__(self, "free", f)
        if self.stay is not None:
            st = np.asarray(self.stay, dtype=bool)
            if st.shape != f.shape:
                raise ValueError(f"stay must have shape {f.shape}, got {st.shape}")
            object.__setattr__(self, "stay", st)

    def with_stay_only_at(self, points: Sequence[Sequence[float]]) -> "GridWorld":
        """A copy where standing still is allowed only at the nearest nodes of ``points`` (metres)."""
        st = np.zeros(self.shape, dtype=bool)
        ix, iy = self.index(np.asarray(points, dtype=np.float64).reshape(-1, 2))
        st[ix, iy] = True
        return GridWorld(self.x_axis, self.y_axis, self.free, st)

    @classmethod
    def from_map(cls, occ: OccupancyMap, x_axis: Axis, y_axis: Axis) -> "GridWorld":
        """Nodes of the axes are free where the map is free at the node's position."""
        X, Y = np.meshgrid(x_axis.nodes, y_axis.nodes, indexing="ij")
        free = ~occ.is_occupied(np.column_stack([X.ravel(), Y.ravel()])).reshape(X.shape)
        return cls(x_axis, y_axis, free)

    @property
    def spacing(self) -> float:
        """Node spacing h (m): the length of a straight move."""
        return self.x_axis.spacing

    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape

    def nodes(self) -> np.ndarray:
        """All nodes (n_x * n_y, 2), C order (x index major), in metres."""
        X, Y = np.meshgrid(self.x_axis.nodes, self.y_axis.nodes, indexing="ij")
        return np.column_stack([X.ravel(), Y.ravel()])

    def free_nodes(self) -> np.ndarray:
        """Free nodes (M, 2) in metres, C order."""
        return self.nodes()[self.free.ravel()]

    def index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest node indices ``(ix, iy)`` of points ``xy`` (N, 2), clamped onto the axes."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        ix = np.clip(np.floor((xy[:, 0] - self.x_axis.lo) / self.spacing + 0.5), 0, self.x_axis.n - 1).astype(np.int64)
        iy = np.clip(np.floor((xy[:, 1] - self.y_axis.lo) / self.spacing + 0.5), 0, self.y_axis.n - 1).astype(np.int64)
        return ix, iy

    def node_available(self) -> np.ndarray:
        """``(n_x, n_y, 9)`` bool: moves from a free node into a free node on the axes; stay per ``self.stay``."""
        return self._node_available

    @cached_property
    def _node_available(self) -> np.ndarray:
        nx, ny = self.shape
        avail = np.zeros((nx, ny, len(MOVES)), dtype=bool)
        pad = np.zeros((nx + 2, ny + 2), dtype=bool)
        pad[1:-1, 1:-1] = self.free
        for u, (dx, dy) in enumerate(MOVES):
            if u == STAY:
                continue
            avail[:, :, u] = pad[1 + dx : nx + 1 + dx, 1 + dy : ny + 1 + dy] & self.free
        stay = np.ones(self.shape, dtype=bool) if self.stay is None else self.stay
        avail[:, :, STAY] = stay | ~avail.any(axis=2)
        return avail

    # ---- callables for reach.JointSystem ---------------------------------------------------------
    def dynamics(self, x: np.ndarray, u: int) -> np.ndarray:
        """Next positions (N, 2) in metres: ``x + h * MOVES[u]`` (availability is a separate mask)."""
        return np.asarray(x, dtype=np.float64) + self.spacing * MOVES[int(u)]

    def available(self, x: np.ndarray) -> np.ndarray:
        """``(N, 9)`` availability mask at the nearest nodes of ``x`` (N, 2)."""
        ix, iy = self.index(x)
        return self.node_available()[ix, iy]

    def table_lookup(self, table: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """A function ``x (N, 2) -> table[ix, iy]`` reading a per-node table at the nearest node."""
        table = np.asarray(table)
        if table.shape[:2] != self.shape:
            raise ValueError(f"table must start with the node shape {self.shape}, got {table.shape}")

        def lookup(x: np.ndarray) -> np.ndarray:
            ix, iy = self.index(x)
            return table[ix, iy]

        return lookup

    # ---- models -------------------------------------------------------------------------------------
    def q_values(self, goal: Sequence[float], discount: float, tol: float = 1e-9, max_iter: int = 100_000) -> np.ndarray:
        """Q (n_x, n_y, 9) of reaching ``goal`` (metres; its nearest free node, absorbing with value 0).

        Unavailable actions get ``-inf``; occupied nodes have only 'stay'. Value iteration runs until the
        largest change is below ``tol``.
        """
        if not 0.0 < discount < 1.0:
            raise ValueError(f"discount must lie in (0, 1), got {discount}")
        gix, giy = self.index(np.asarray(goal, dtype=np.float64)[None, :])
        gix, giy = int(gix[0]), int(giy[0])
        if not self.free[gix, giy]:
            raise ValueError(f"goal {list(goal)} lies on an occupied node")
        if not self.node_available()[gix, giy, STAY]:
            raise ValueError(f"goal {list(goal)}: standing still must be allowed at the goal node (see GridWorld.stay)")
        cost = -np.where(np.abs(MOVES).sum(axis=1) == 2, np.sqrt(2.0), 1.0)
        return self.value_iteration(np.broadcast_to(cost, self.shape + (len(MOVES),)), discount,
                                     absorbing=(gix, giy), tol=tol, max_iter=max_iter)

    def value_iteration(self, reward: np.ndarray, discount: float, absorbing: tuple[int, int] | None = None,
                        tol: float = 1e-9, max_iter: int = 100_000) -> np.ndarray:
        """Q (n_x, n_y, 9) of ``Q(x,u) = reward[x,u] + discount V(x+move(u))``, ``V = max_u Q``.

        ``reward`` (n_x, n_y, 9) per step; unavailable actions get ``-inf``; an ``absorbing`` node index
        ``(ix, iy)`` has ``V = 0`` and only 'stay' (Q = 0). Iterates until the largest change < ``tol``.
        """
        nx, ny = self.shape
        avail = self.node_available()
        v = np.full((nx, ny), float(np.min(reward)) / (1.0 - discount))
        if absorbing is not None:
            v[absorbing] = 0.0
        q = np.empty((nx, ny, len(MOVES)))
        for _ in range(max_iter):
            pad = np.zeros((nx + 2, ny + 2))
            pad[1:-1, 1:-1] = v
            for u, (dx, dy) in enumerate(MOVES):
                q[:, :, u] = reward[:, :, u] + discount * pad[1 + dx : nx + 1 + dx, 1 + dy : ny + 1 + dy]
            q[~avail] = -np.inf
            if absorbing is not None:
                q[absorbing[0], absorbing[1], :] = -np.inf
                q[absorbing[0], absorbing[1], STAY] = 0.0
            v_new = q.max(axis=2)
            delta = float(np.max(np.abs(v_new - v)))
            v = v_new
            if delta < tol:
                return q
        raise ValueError(f"value iteration did not converge to tol={tol} in {max_iter} iterations")


def boltzmann(q: np.ndarray, beta: float) -> np.ndarray:
    """``P(u | x) ∝ exp(beta Q(x, u))`` over the last axis; ``-inf`` entries (unavailable) get 0."""
    if not (np.isfinite(beta) and beta >= 0):
        raise ValueError(f"beta must be a finite number >= 0, got {beta}")
    q = np.asarray(q, dtype=np.float64)
    ok = np.isfinite(q)
    qmax = np.max(np.where(ok, q, -np.inf), axis=-1, keepdims=True)
    z = np.where(ok, np.exp(beta * (np.where(ok, q, 0.0) - qmax)), 0.0)
    return z / z.sum(axis=-1, keepdims=True)


def goal_likelihood(world: GridWorld, goals: Sequence[Sequence[float]], beta: float, discount: float):
    """Likelihood ``x (N,2) -> (N, 9, K)`` over K goals, and the per-goal Q tables (K, n_x, n_y, 9)."""
    if len(goals) < 2:
        raise ValueError(f"goals must hold at least 2 goals, got {len(goals)}")
    qs = np.stack([world.q_values(g, discount) for g in goals])
    table = np.stack([boltzmann(q, beta) for q in qs], axis=-1)  # (n_x, n_y, 9, K)
    return world.table_lookup(table), qs


def beta_likelihood(world: GridWorld, goal: Sequence[float], betas: Sequence[float], discount: float):
    """Likelihood ``x (N,2) -> (N, 9, K)`` over K rationality coefficients for one goal, and its Q table."""
    if len(betas) < 2:
        raise ValueError(f"betas must hold at least 2 values, got {len(betas)}")
    q = world.q_values(goal, discount)
    table = np.stack([boltzmann(q, b) for b in betas], axis=-1)
    return world.table_lookup(table), q


def greedy_path(world: GridWorld, q: np.ndarray, start: Sequence[float], steps: int) -> np.ndarray:
    """The Q-optimal path (steps+1, 2) in metres from ``start`` (ties: lowest action index); stops at the goal."""
    x = np.asarray(start, dtype=np.float64)[None, :]
    path = [x[0].copy()]
    for _ in range(int(steps)):
        ix, iy = world.index(x)
        u = int(np.argmax(q[ix[0], iy[0]]))
        if u == STAY:
            break
        x = world.dynamics(x, u)
        path.append(x[0].copy())
    return np.array(path)


def pedestrian_system(world: GridWorld, likelihood: Callable[[np.ndarray], np.ndarray], n_hypotheses: int,
                      dt: float, name: str = "pedestrian") -> JointSystem:
    """Joint system of the grid-action pedestrian and a log-odds Bayes learner over ``n_hypotheses``.

    ``dt`` (s) is the observation period; a straight move covers ``world.spacing`` metres per ``dt``.
    """
    learner = BayesLearner(likelihood, n_hypotheses, "logodds")
    return JointSystem(world.dynamics, learner, len(MOVES), 2, likelihood=likelihood, available=world.available,
                       dt=dt, name=name)
