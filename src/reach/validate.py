"""Validation as a feature: a solution's TTL against exact enumeration at sampled continuous states.

:func:`validate` takes any solved value function with a system and query attached (a
:class:`reach.Solution` or :class:`reach.MarginSolution`) and states ``z_samples``, computes the
solution's TTL and :func:`reach.exact_ttl` there, and reports how often they agree. A sample whose
exact search exceeds ``max_nodes`` frontier states is *undetermined*: counted, not compared. Steps beyond
the horizon count as ``steps + 1``. *Optimistic* = the solution's TTL is shorter than the exact one
(for a worst case: the unsafe direction); the error in steps is ``grid - exact``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .exact import DEFAULT_MAX_NODES, FrontierBudgetExceeded, exact_ttl_steps

UNDETERMINED = -2  # exact_steps of a sample whose exact search exceeded max_nodes
SUMMARY_KEYS = ("samples", "exact_equal", "within1", "optimistic_by_2plus", "max_optimistic_steps",
                "max_pessimistic_steps")


@dataclass
class Validation:
    """Per-sample TTLs (steps; ``steps + 1`` = not within the horizon) of the solution and of exact enumeration."""

    z: np.ndarray
    grid_steps: np.ndarray
    exact_steps: np.ndarray
    horizon: int

    @property
    def determined(self) -> np.ndarray:
        """Samples whose exact search finished within ``max_nodes`` (the others are left out of the summary)."""
        return self.exact_steps != UNDETERMINED

    @property
    def error_steps(self) -> np.ndarray:
        """``grid - exact`` per sample (negative = optimistic); meaningless where not :attr:`determined`."""
        return self.grid_steps - self.exact_steps

    def summary(self) -> dict:
        """``{"samples", "exact_equal", "within1", "optimistic_by_2plus", "max_optimistic_steps",
        "max_pessimistic_steps", "undetermined"}`` over the determined samples (fractions in [0, 1],
        steps as integers >= 0; ``undetermined`` = samples beyond the exact search's budget)."""
        return {**summarize(self.error_steps[self.determined]), "undetermined": int((~self.determined).sum())}


def summarize(err: np.ndarray) -> dict:
    """The summary keys of an array of errors ``grid - exact`` in steps."""
    err = np.asarray(err, dtype=np.int64)
    n = int(err.size)
    if n == 0:
        return {"samples": 0, "exact_equal": None, "within1": None, "optimistic_by_2plus": None,
                "max_optimistic_steps": 0, "max_pessimistic_steps": 0}
    return {"samples": n, "exact_equal": float(np.mean(err == 0)), "within1": float(np.mean(np.abs(err) <= 1)),
            "optimistic_by_2plus": float(np.mean(err <= -2)),
            "max_optimistic_steps": int(max(0, -err.min())), "max_pessimistic_steps": int(max(0, err.max()))}


def validate(solution, z_samples: np.ndarray, *, max_nodes: int = DEFAULT_MAX_NODES,
             progress: bool = False) -> Validation:
    """Compare ``solution.ttl_steps`` with :func:`reach.exact_ttl_steps` (same system, query, horizon
    and ``tol``) at every row of ``z_samples`` (joint states, (N, d))."""
    system, query = getattr(solution, "system", None), getattr(solution, "query", None)
    if system is None or query is None:
        raise ValueError("validate needs a solution with its system and query attached")
    z = np.atleast_2d(np.asarray(z_samples, dtype=np.float64))
    d = system.state_dim + system.estimate_dim
    if z.ndim != 2 or z.shape[1] != d or z.shape[0] == 0:
        raise ValueError(f"z_samples must have shape (N >= 1, {d}), got {np.shape(z_samples)}")
    if not np.all(np.isfinite(z)):
        raise ValueError("z_samples contains NaN or infinite entries")
    if isinstance(max_nodes, bool) or int(max_nodes) != max_nodes or max_nodes < 1:
        raise ValueError(f"max_nodes must be a positive integer, got {max_nodes!r}")
    T = int(solution.steps)
    g = np.asarray(solution.ttl_steps(z), dtype=np.int64)
    rows = range(z.shape[0])
    if progress:
        from tqdm import tqdm

        rows = tqdm(rows, desc="exact TTL", unit="state", leave=False)
    ex = np.array([_exact_or_undetermined(system, query, z[i], T, solution.tol, max_nodes) for i in rows],
                  dtype=np.int64)
    g = np.where(g < 0, T + 1, g)
    ex = np.where(ex == -1, T + 1, ex)
    return Validation(z, g, ex, T)


def _exact_or_undetermined(system, query, z, steps, tol, max_nodes) -> int:
    try:
        return int(exact_ttl_steps(system, query, z, steps, tol, max_nodes=max_nodes)[0])
    except FrontierBudgetExceeded:
        return UNDETERMINED
