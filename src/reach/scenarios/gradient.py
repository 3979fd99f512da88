"""Online gradient-based learning of reward weights from a pedestrian's actions (MaxEnt IRL, one step per observation).

Reward of a grid-action pedestrian (:mod:`reach.scenarios.indoor`) with weights ``theta = [1 - w, w]``:

    r(x, u; w) = (1 - w) phi_goal(x') + w phi_obs(x'),   x' = x + move(u)

``phi_goal = radius - |x - goal|`` (m: minus the signed distance to the goal disc) and ``phi_obs`` from the
signed distance ``sd`` (m, positive outside) to the obstacles dilated by ``padding``: ``"bump"`` (the reference's
choice) ``min(sd, 0)``, a penalty only close to obstacles, or ``"signed"`` ``sd`` itself. ``Q(x, u; w)`` comes from discounted value
iteration at a lattice of weights ``w_j`` and is interpolated linearly in ``w`` in between (the reference
precomputes ``w_j in {0, 0.5, 0.98}``; a denser lattice follows the true, convex piecewise-linear Q(w)
more closely). The model is ``P(u | x; w) ∝ exp(beta Q(x, u; w))`` and the learner's update (paper Sec. V-D)

    w' = clip(w + alpha * d/dw [Q(x, u; w) - E_{u' ~ P(.|x;w)} Q(x, u'; w)], w_lo, w_hi)

where the expectation's weights are held fixed in the derivative, i.e. ``alpha/beta`` times the gradient
of the log-likelihood ``log P(u | x; w)``. ``d/dw Q`` is the slope of the linear interpolant.

``rule="reference-code"`` reproduces what the reference MATLAB snapshot computes instead (its expectation
loop multiplies the observed action's Q and probability in every one of the 9 terms):
``F = Q(x,u;w) (1 - 9 P(u|x;w))``, differentiated in w (here analytically). It is offered only to
quantify how much that difference moves the published numbers.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy import ndimage

from ..learners import Learner
from ..system import JointSystem
from .indoor import MOVES, GridWorld, boltzmann


OBSTACLE_FEATURES = ("bump", "signed")
UPDATES = ("paper", "reference-code")


def reward_features(world: GridWorld, goal: Sequence[float], goal_radius: float, padding: float,
                    obstacle_feature: str = "bump") -> tuple[np.ndarray, np.ndarray]:
    """``(phi_goal, phi_obs)`` at the nodes, each ``(n_x, n_y)`` in metres (see the module docstring).

    The signed distance uses Euclidean distance transforms of the node occupancy (node-to-node
    distances), so it is exact to within one node spacing.
    """
    if not (np.isfinite(goal_radius) and goal_radius >= 0):
        raise ValueError(f"goal_radius must be a finite number >= 0 m, got {goal_radius}")
    if not (np.isfinite(padding) and padding >= 0):
        raise ValueError(f"padding must be a finite number >= 0 m, got {padding}")
    if obstacle_feature not in OBSTACLE_FEATURES:
        raise ValueError(f"obstacle_feature must be one of {OBSTACLE_FEATURES}, got {obstacle_feature!r}")
    xy = world.nodes()
    d_goal = np.linalg.norm(xy - np.asarray(goal, dtype=np.float64)[None, :], axis=1)
    phi_goal = (goal_radius - d_goal).reshape(world.shape)
    h = world.spacing
    if world.free.all():
        raise ValueError("phi_obs needs at least one occupied node in the world")
    outside = ndimage.distance_transform_edt(world.free) * h  # free node -> nearest occupied node
    inside = ndimage.distance_transform_edt(~world.free) * h  # occupied node -> nearest free node
    sd = outside - inside - padding
    return phi_goal, (np.minimum(sd, 0.0) if obstacle_feature == "bump" else sd)


def weight_q_values(world: GridWorld, phi_goal: np.ndarray, phi_obs: np.ndarray, w: float,
                    discount: float, tol: float = 1e-9) -> np.ndarray:
    """Q (n_x, n_y, 9) for the reward ``(1-w) phi_goal(x') + w phi_obs(x')``; ``-inf`` where unavailable."""
    if not 0.0 < discount < 1.0:
        raise ValueError(f"discount must lie in (0, 1), got {discount}")
    feat = (1.0 - w) * phi_goal + w * phi_obs
    nx, ny = world.shape
    pad = np.zeros((nx + 2, ny + 2))
    pad[1:-1, 1:-1] = feat
    reward = np.stack([pad[1 + dx : nx + 1 + dx, 1 + dy : ny + 1 + dy] for dx, dy in MOVES], axis=2)
    reward = np.where(world.node_available(), reward, 0.0)
    return world.value_iteration(reward, discount, absorbing=None, tol=tol, max_iter=100_000)


@dataclass
class MaxEntGradientLearner(Learner):
    """Online MaxEnt gradient step on the weight ``w`` (estimate ``e = [w]``), see the module docstring.

    ``w_nodes`` (M,) increasing weights with Q tables ``q_nodes`` (M, n_x, n_y, 9); ``alpha`` the step
    size, ``beta`` the Boltzmann coefficient, ``w_range`` the clip interval of the estimate.
    """

    world: GridWorld
    w_nodes: np.ndarray
    q_nodes: np.ndarray
    alpha: float = 0.01
    beta: float = 0.5
    w_range: tuple[float, float] = (0.0, 0.98)
    rule: str = "paper"  # or "reference-code" (see the module docstring)
    estimate_dim: int = field(default=1, init=False)

    def __post_init__(self) -> None:
        self.w_nodes = np.asarray(self.w_nodes, dtype=np.float64)
        self.q_nodes = np.asarray(self.q_nodes, dtype=np.float64)
        if self.w_nodes.ndim != 1 or len(self.w_nodes) < 2 or np.any(np.diff(self.w_nodes) <= 0):
            raise ValueError(f"w_nodes must be at least 2 increasing weights, got {self.w_nodes.tolist()}")
        if self.q_nodes.shape != (len(self.w_nodes),) + self.world.shape + (len(MOVES),):
            raise ValueError(f"q_nodes must have shape {(len(self.w_nodes),) + self.world.shape + (len(MOVES),)}, "
                             f"got {self.q_nodes.shape}")
        if not (np.isfinite(self.alpha) and self.alpha > 0):
            raise ValueError(f"alpha must be a positive step size, got {self.alpha}")
        if not (np.isfinite(self.beta) and self.beta >= 0):
            raise ValueError(f"beta must be a finite number >= 0, got {self.beta}")
        if self.rule not in UPDATES:
            raise ValueError(f"rule must be one of {UPDATES}, got {self.rule!r}")
        lo, hi = self.w_range
        if not lo < hi:
            raise ValueError(f"w_range must be (lo, hi) with lo < hi, got {self.w_range}")
        self._avail = self.world.node_available()
        finite = np.where(np.isfinite(self.q_nodes), self.q_nodes, 0.0)
        self._slopes = np.diff(finite, axis=0) / np.diff(self.w_nodes)[:, None, None, None]

    @classmethod
    def from_features(cls, world: GridWorld, phi_goal: np.ndarray, phi_obs: np.ndarray, w_nodes: Sequence[float],
                      discount: float, **kw) -> "MaxEntGradientLearner":
        """Precompute Q at every lattice weight by value iteration and build the learner."""
        q = np.stack([weight_q_values(world, phi_goal, phi_obs, float(w), discount) for w in w_nodes])
        return cls(world, np.asarray(w_nodes, dtype=np.float64), q, **kw)

    def q_and_slope(self, x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated ``Q(x, u; w)`` and ``dQ/dw`` for rows ``x`` (N, 2) m, ``w`` (N,): each (N, 9).

        Unavailable actions have ``Q = -inf`` and slope 0. Outside the lattice the end segments extrapolate.
        """
        ix, iy = self.world.index(x)
        w = np.asarray(w, dtype=np.float64).reshape(-1)
        j = np.clip(np.searchsorted(self.w_nodes, w, side="right") - 1, 0, len(self.w_nodes) - 2)
        t = (w - self.w_nodes[j]) / (self.w_nodes[j + 1] - self.w_nodes[j])
        slope = self._slopes[j, ix, iy]
        q0 = np.where(np.isfinite(self.q_nodes[j, ix, iy]), self.q_nodes[j, ix, iy], 0.0)
        q = q0 + (t * (self.w_nodes[j + 1] - self.w_nodes[j]))[:, None] * slope
        avail = self._avail[ix, iy]
        return np.where(avail, q, -np.inf), np.where(avail, slope, 0.0)

    def probabilities(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``P(u | x; w)`` (N, 9)."""
        q, _ = self.q_and_slope(x, w)
        return boltzmann(q, self.beta)

    def gradient(self, x: np.ndarray, w: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``dQ(x,u;w)/dw - E_{u'~P(.|x;w)} dQ(x,u';w)/dw`` per row (N,)."""
        q, s = self.q_and_slope(x, w)
        p = boltzmann(q, self.beta)
        u = np.asarray(u, dtype=np.int64)
        rows = np.arange(len(u))
        grad_paper = s[rows, u] - np.sum(p * s, axis=1)
        if self.rule == "paper":
            return grad_paper
        # reference code: d/dw [Q_u (1 - n P_u)], dP_u/dw = beta P_u (dQ_u - E_P dQ)
        n = q.shape[1]
        qu, pu = np.where(np.isfinite(q[rows, u]), q[rows, u], 0.0), p[rows, u]
        return s[rows, u] * (1.0 - n * pu) - n * qu * self.beta * pu * grad_paper

    def update(self, e: np.ndarray, x: np.ndarray, u) -> np.ndarray:
        e = np.atleast_2d(np.asarray(e, dtype=np.float64))
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        u = np.asarray(u)
        u = np.full(e.shape[0], int(u), dtype=np.int64) if u.ndim == 0 else u.astype(np.int64)
        w = e[:, 0]
        w_new = np.clip(w + self.alpha * self.gradient(x, w, u), self.w_range[0], self.w_range[1])
        return w_new[:, None]

    def describe(self) -> dict:
        return {"type": "MaxEntGradientLearner", "w_nodes": self.w_nodes.tolist(), "alpha": self.alpha,
                "beta": self.beta, "w_range": list(self.w_range), "rule": self.rule}


def gradient_system(world: GridWorld, learner: MaxEntGradientLearner, dt: float,
                    name: str = "gradient-pedestrian") -> JointSystem:
    """Joint system ``z = [x, y, w]`` of the grid-action pedestrian and the gradient learner (``dt`` in s)."""
    return JointSystem(world.dynamics, learner, len(MOVES), 2, available=world.available, dt=dt, name=name)
