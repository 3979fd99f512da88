"""Forward reachable sets: the earliest step at which each grid node can be reached from ``z0``.

The frontier is propagated with the exact dynamics and learner; states that land in the same grid
cell (nearest node) are merged, keeping the first representative, so the work per step is bounded
by the grid size. ``earliest[node] = k`` means some admissible control sequence of length ``k``
reaches (the nearest-node cell of) that node.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .grid import Grid
from .query import AllControls, ControlSet
from .system import JointSystem


@dataclass
class ForwardReach:
    grid: Grid
    earliest: np.ndarray  # (states,) int64, -1 = not reached within the horizon
    dt: float

    def earliest_time_s(self) -> np.ndarray:
        """Earliest reach time (s) per node, shaped like the grid; ``inf`` if unreached."""
        e = self.earliest.reshape(self.grid.shape)
        return np.where(e >= 0, e * self.dt, np.inf)

    def earliest_by_estimate(self) -> np.ndarray:
        """Earliest time (s) each estimate node is reached anywhere in physical space, shape of the estimate axes."""
        t = self.earliest_time_s().reshape(self.grid.n_physical, self.grid.n_estimate)
        return t.min(axis=0).reshape(self.grid.shape[self.grid.state_dim :])


def forward_reachable(system: JointSystem, grid: Grid, z0: np.ndarray, steps: int,
                      controls: ControlSet | None = None) -> ForwardReach:
    """Earliest-reach step of every node from the joint state ``z0`` within ``steps`` steps."""
    if int(steps) != steps or steps <= 0:
        raise ValueError(f"horizon steps must be a positive integer, got {steps}")
    controls = controls or AllControls()
    z = np.atleast_2d(np.asarray(z0, dtype=np.float64))
    if z.shape != (1, grid.ndim) or not np.all(np.isfinite(z)):
        raise ValueError(f"z0 must be one finite joint state of length {grid.ndim}")
    earliest = np.full(grid.states, -1, dtype=np.int64)
    node = grid.nearest_index(z)
    earliest[node] = 0
    frontier = z
    for k in range(1, int(steps) + 1):
        x = frontier[:, : grid.state_dim]
        mask = controls.mask(x, system)
        nxt = [system.step(frontier[mask[:, u]], u) for u in range(system.n_controls) if mask[:, u].any()]
        if not nxt:
            break
        cand = np.concatenate(nxt, axis=0)
        idx = grid.nearest_index(cand)
        idx_u, first = np.unique(idx, return_index=True)
        new = earliest[idx_u] < 0
        earliest[idx_u[new]] = k
        # Keep one representative per cell reached this step (new or not) to continue from.
        frontier = cand[first]
    return ForwardReach(grid, earliest, float(system.dt))
