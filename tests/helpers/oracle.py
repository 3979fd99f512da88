"""Exact TTL by enumerating every admissible control sequence with the exact (non-grid) dynamics.

``hit_k(z)``: the target is (for ``min``: can be; for ``max``: must be) reached within ``k`` steps:
    hit_0(z) = l(z) <= 0,   hit_k(z) = hit_0(z) or  any/all_{u in U(x)} hit_{k-1}(f(z, u)).
A state with no admissible control does not move. TTL = min{k : hit_k(z0)}.
"""
import numpy as np


def exact_ttl_steps(system, query, z0, horizon, tol=0.0):
    """First k with hit_k, per row of ``z0`` (vectorised); -1 beyond the horizon."""
    z0 = np.atleast_2d(np.asarray(z0, dtype=float))
    out = np.full(len(z0), -1)
    for k in range(horizon + 1):
        hit = _hit(system, query, z0, k, tol)
        out[(out < 0) & hit] = k
    return out


def _hit(system, query, z, k, tol):
    """Vectorised over rows of z."""
    inside = query.target(z, system) <= tol
    if k == 0:
        return inside
    adm = query.admissible(z[:, : system.state_dim], system)
    maximize = query.strategy == "max"
    res = np.full(z.shape[0], maximize)
    any_adm = adm.any(axis=1)
    for u in range(system.n_controls):
        rows = adm[:, u]
        if not rows.any():
            continue
        h = _hit(system, query, system.step(z[rows], u), k - 1, tol)
        if maximize:
            res[rows] &= h
        else:
            res[rows] |= h
    res[~any_adm] = False  # cannot move: only what is already inside counts
    return inside | res


def exact_first_hit_steps(system, query, z0, horizon, tol=0.0):
    """Same answer as :func:`exact_ttl_steps` in one traversal of the game tree:
    ``T(z) = 0`` inside the target, else ``1 + min/max_{u in U(x)} T(f(z, u))`` (inf past the horizon)."""
    z0 = np.atleast_2d(np.asarray(z0, dtype=float))
    t = _first_hit(system, query, z0, horizon, tol)
    return np.where(np.isfinite(t), t, -1).astype(int)


def _first_hit(system, query, z, r, tol):
    """Breadth first: level k holds every state reached by k admissible controls from a row of ``z`` that
    has not entered the target on the way (with the index of the state it came from); the values are then
    backed up level by level, ``T = 0`` inside, else ``1 + min/max`` over the children, inf past ``r``.
    The same tree as a depth-first recursion, with numpy calls per level instead of per node."""
    levels = []  # (inside, parent index into the previous level's todo rows) per level
    frontier, parent = z, None
    for k in range(r + 1):
        inside = query.target(frontier, system) <= tol
        todo = np.flatnonzero(~inside)
        rec = {"inside": inside, "parent": parent, "todo": todo, "has_control": None}
        levels.append(rec)
        if k == r or todo.size == 0:
            break
        zt = frontier[todo]
        adm = query.admissible(zt[:, : system.state_dim], system)
        rec["has_control"] = adm.any(axis=1)
        kids, par = [], []
        for u in range(system.n_controls):
            rows = np.flatnonzero(adm[:, u])
            if rows.size:
                kids.append(system.step(zt[rows], u))
                par.append(rows)
        if not kids:
            break
        frontier = np.concatenate(kids)
        parent = np.concatenate(par)
    maximize = query.strategy == "max"
    child_t = None  # values of the level below, aligned with its rows
    for k in range(len(levels) - 1, -1, -1):
        rec = levels[k]
        t = np.where(rec["inside"], 0.0, np.inf)
        todo = rec["todo"]
        if child_t is not None and todo.size:
            best = np.full(todo.size, -np.inf if maximize else np.inf)
            (np.maximum if maximize else np.minimum).at(best, levels[k + 1]["parent"], child_t)
            best[~rec["has_control"]] = np.inf
            res = 1.0 + best
            res[res > r - k] = np.inf
            t[todo] = res
        child_t = t
    return child_t
