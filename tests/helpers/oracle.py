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
    out = np.full(z.shape[0], np.inf)
    inside = query.target(z, system) <= tol
    out[inside] = 0.0
    todo = ~inside
    if r == 0 or not todo.any():
        return out
    zt = z[todo]
    adm = query.admissible(zt[:, : system.state_dim], system)
    maximize = query.strategy == "max"
    best = np.full(zt.shape[0], -np.inf if maximize else np.inf)
    for u in range(system.n_controls):
        rows = adm[:, u]
        if not rows.any():
            continue
        t = _first_hit(system, query, system.step(zt[rows], u), r - 1, tol)
        best[rows] = np.maximum(best[rows], t) if maximize else np.minimum(best[rows], t)
    best[~adm.any(axis=1)] = np.inf
    res = 1.0 + best
    res[res > r] = np.inf
    out[todo] = res
    return out
