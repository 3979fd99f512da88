"""Execution of plans: the brake fallback and the commit protocol's (shared, branches) controls."""
from __future__ import annotations

import numpy as np

__all__ = ["brake", "commit_tree"]


def brake(state: np.ndarray, dt: float, a_min: float) -> tuple[float, float]:
    """Steering 0 and the strongest deceleration (>= a_min) that stops without reversing within dt."""
    return max(a_min, -max(state[3], 0.0) / dt), 0.0


def commit_tree(plan, control_dt: float, names: tuple) -> tuple[np.ndarray, dict]:
    """The controls of a contingency ``plan`` for commit execution: shared (k_b, 2) and one (n, 2) array
    per hypothesis (all branches equally long). Raises ValueError when there is no plan, a hypothesis
    has no branch, or the plan's controls are not ``control_dt`` apart (they could not be executed as
    planned)."""
    if plan is None:
        raise ValueError("commit execution needs a contingency plan; the planner returned plan=None")
    missing = [h for h in names if h not in plan.branches]
    if missing:
        raise ValueError(f"commit execution: the plan has no branch for hypotheses {missing}")
    shared = np.asarray(plan.shared.controls, dtype=float).reshape(-1, 2)
    branches = {h: np.asarray(plan.branches[h].controls, dtype=float).reshape(-1, 2) for h in names}
    if len({len(v) for v in branches.values()}) != 1:
        raise ValueError("commit execution: the plan's branches have different lengths")
    times = [np.asarray(plan.shared.times_s, float)] + [np.asarray(plan.branches[h].times_s, float)
                                                         for h in names]
    for t in times:
        if len(t) > 1 and np.max(np.abs(np.diff(t) - control_dt)) > 1e-9:
            raise ValueError(f"commit execution: the plan's controls are {np.diff(t)[0]:.4g} s apart, not the "
                             f"control period {control_dt:.4g} s (a whole number of model steps)")
    if not (np.all(np.isfinite(shared)) and all(np.all(np.isfinite(v)) for v in branches.values())):
        raise ValueError("commit execution: the plan has non-finite controls")
    return shared, branches


def _branch_len(tree: tuple) -> int:
    return len(next(iter(tree[1].values()))) if tree[1] else 0
commit_tree = commit_tree
