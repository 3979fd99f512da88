"""Joint systems ``z' = f(z, u) = [f_H(x, u), f_L(e, x, u)]`` over a finite control set."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Optional, Sequence

import numpy as np

from .learners import Learner

DynamicsFn = Callable[[np.ndarray, int], np.ndarray]
LIKELIHOOD_SUM_ATOL = 1e-6
"""How far a likelihood row ``sum_u P(u | x, theta)`` may be from 1 (float32 tables, summed)."""


@dataclass
class JointSystem:
    """A human with physical dynamics and a robot learner that watches it.

    dynamics(x, u): next physical state for every row of ``x`` (N, state_dim) under control index ``u``.
    learner: the robot's learning dynamics (see :mod:`reach.learners`).
    n_controls: size of the finite control set; ``control_values`` optional labels/values (e.g. rad/s).
    likelihood(x): ``(N, n_controls, K)`` model probabilities ``P(u | x; theta_k)`` (needed by
      likelihood-based control sets and Bayes learners).
    available(x): optional ``(N, n_controls)`` bool mask of physically allowed controls
      (e.g. STOP only at the goal). Default: every control everywhere.
    dt: seconds per step (TTLs are reported in seconds).
    box_model: optional interval extension of ``dynamics`` and ``likelihood`` over boxes of physical states
      (:class:`reach.abstraction.BoxModel`), which lets :func:`reach.ttl_bounds` bound the TTL soundly
      where the exact search does not finish.
    """

    dynamics: DynamicsFn
    learner: Learner
    n_controls: int
    state_dim: int
    likelihood: Optional[Callable[[np.ndarray], np.ndarray]] = None
    available: Optional[Callable[[np.ndarray], np.ndarray]] = None
    control_values: Optional[Sequence[float]] = None
    dt: float = 1.0
    name: str = "system"
    box_model: Optional[Any] = None  # interval extension of dynamics and likelihood (reach.abstraction.BoxModel)

    def __post_init__(self) -> None:
        if int(self.n_controls) != self.n_controls or self.n_controls < 1:
            raise ValueError(f"n_controls must be a positive integer, got {self.n_controls}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {self.dt}")
        if self.state_dim < 1:
            raise ValueError(f"state_dim must be >= 1, got {self.state_dim}")

    @property
    def estimate_dim(self) -> int:
        return self.learner.estimate_dim

    # ---- checked wrappers around the user functions ----------------------------------------------
    def next_states(self, x: np.ndarray, u) -> np.ndarray:
        """Physical next states; ``u`` an int (all rows) or (N,) ints."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        u_arr = np.asarray(u)
        if u_arr.ndim == 0:
            out = self._call_dynamics(x, int(u_arr))
        else:
            out = np.empty_like(x)
            for k in np.unique(u_arr):
                rows = u_arr == k
                out[rows] = self._call_dynamics(x[rows], int(k))
        return out

    def _call_dynamics(self, x: np.ndarray, u: int) -> np.ndarray:
        if not 0 <= u < self.n_controls:
            raise ValueError(f"control index must be in [0, {self.n_controls - 1}], got {u}")
        out = np.asarray(self.dynamics(x, u), dtype=np.float64)
        if out.shape != x.shape:
            raise ValueError(f"dynamics {self.name!r} must return shape {x.shape} for input {x.shape}, got {out.shape}")
        if not np.all(np.isfinite(out)):
            raise ValueError(f"dynamics {self.name!r} returned NaN or infinite states (control {u})")
        return out

    def probabilities(self, x: np.ndarray) -> np.ndarray:
        if self.likelihood is None:
            raise ValueError(f"system {self.name!r} has no likelihood; likelihood-based queries need one")
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        return self._checked_probabilities(x, self.likelihood(x))

    def _checked_probabilities(self, x: np.ndarray, p) -> np.ndarray:
        """``p = likelihood(x)`` checked as :meth:`probabilities` does."""
        p = np.asarray(p, dtype=np.float64)
        if p.ndim != 3 or p.shape[:2] != (x.shape[0], self.n_controls):
            raise ValueError(
                f"likelihood must return shape (N, {self.n_controls}, K) for N={x.shape[0]}, got {p.shape}"
            )
        if not np.all(np.isfinite(p)) or np.any(p < 0):
            raise ValueError("likelihood returned NaN or negative probabilities")
        sums = p.sum(axis=1)
        if not np.all(np.abs(sums - 1.0) <= LIKELIHOOD_SUM_ATOL):  # np.allclose(sums, 1, rtol=0, atol=...)
            n, k = np.unravel_index(int(np.argmax(np.abs(sums - 1.0))), sums.shape)
            raise ValueError(f"likelihood of system {self.name!r}: P(u | x, theta) must sum to 1 over the "
                             f"{self.n_controls} controls for every state and hypothesis (within "
                             f"{LIKELIHOOD_SUM_ATOL:g}); row {n}, hypothesis {k} sums to {sums[n, k]:.6g}")
        return p

    def available_mask(self, x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if self.available is None:
            return np.ones((x.shape[0], self.n_controls), dtype=bool)
        m = np.asarray(self.available(x), dtype=bool)
        if m.shape != (x.shape[0], self.n_controls):
            raise ValueError(f"available(x) must return shape ({x.shape[0]}, {self.n_controls}), got {m.shape}")
        return m

    def step(self, z: np.ndarray, u) -> np.ndarray:
        """Exact joint step of states ``z`` (N, state_dim + estimate_dim)."""
        z = np.atleast_2d(np.asarray(z, dtype=np.float64))
        x, e = z[:, : self.state_dim], z[:, self.state_dim :]
        return np.concatenate([self.next_states(x, u), self.learner.update(e, x, u)], axis=1)

    def describe(self) -> dict:
        return {"name": self.name, "n_controls": int(self.n_controls), "state_dim": int(self.state_dim),
                "dt": float(self.dt), "learner": self.learner.describe(),
                "control_values": None if self.control_values is None else [float(c) for c in self.control_values]}
