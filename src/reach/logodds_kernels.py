"""Numba kernel of the backward recurrence for a log-odds Bayes learner over 2 estimate axes (K = 3).

For a log-odds Bayes learner the estimate update is ``e' = e + shift(x, u)``: one shift per
(physical cell, control), independent of the estimate. The estimate stencil of node ``(i, j)`` is
therefore the same offset and fractional weights for every node of a cell, except where the shifted
coordinate is clamped at an axis end. :func:`backup_logodds2` recomputes those per-axis stencils
(``n1 + n2`` numbers per (cell, control)) instead of reading per-node tables, so a 5-D solve needs
only two value layers and the first-hit map in memory.

Layout (as :mod:`reach.kernels`): joint node ``s = ix * n_e + i * n2 + j`` (physical cell ``ix``,
estimate node ``(i, j)`` with ``n_e = n1 * n2``). Stencils use the same floating-point operations
as :func:`reach.kernels.estimate_stencils` (``t = (e_i + shift - lo) / spacing``, clamped onto the
axis, base ``min(floor(t), n - 2)``), so the tables are those of the generic path.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "passive")  # see reach.kernels

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402

from .kernels import physical_plane  # noqa: E402

_BLOCK = 64
NEVER = 255  # first-hit value meaning "not within the horizon" (uint8 maps: horizons <= 254)
ARRIVAL_SCALE = 256.0  # arrival times are stored in uint16 units of 1/256 step


@nb.njit(cache=True, nogil=True)
def _candidates(layer, ix, u, pidx, pw, shifts, e1, e2, lo, sp, hi0, hi1, ratio_clamp, line, tmp, cand, b1, w1,
                b2, w2):
    """``cand[q]`` = ``layer`` interpolated at the next state of estimate node ``q`` of physical cell
    ``ix`` under control ``u`` (shared by both recurrences below). ``line``, ``tmp``: (n_e,) and
    ``b1``, ``w1``, ``b2``, ``w2``: per-axis work arrays; ``hi0``, ``hi1``: the axes' upper ends."""
    n1 = e1.shape[0]
    n2 = e2.shape[0]
    physical_plane(layer, ix, u, pidx, pw, n1 * n2, line)  # stage 1: the estimate plane W (as reach.kernels)
    # stage 2: per-axis stencils of the shifted estimate (same for every node of the cell)
    s1 = shifts[ix, u, 0]
    s2 = shifts[ix, u, 1]
    for i in range(n1):
        t = (e1[i] + s1 - lo[0]) / sp[0]
        t = min(max(t, 0.0), n1 - 1.0)
        ib = min(np.int64(np.floor(t)), n1 - 2)
        b1[i] = ib
        w1[i] = t - ib
    for j in range(n2):
        t = (e2[j] + s2 - lo[1]) / sp[1]
        t = min(max(t, 0.0), n2 - 1.0)
        jb = min(np.int64(np.floor(t)), n2 - 2)
        b2[j] = jb
        w2[j] = t - jb
    # separable multilinear gather: along axis 2 within every row, then along axis 1
    for i in range(n1):
        r0 = i * n2
        for j in range(n2):
            cj = r0 + b2[j]
            wb = w2[j]
            tmp[r0 + j] = (1.0 - wb) * line[cj] + wb * line[cj + 1]
    for i in range(n1):
        ra = b1[i] * n2
        rb = ra + n2
        wa = w1[i]
        q0 = i * n2
        for j in range(n2):
            cand[q0 + j] = (1.0 - wa) * tmp[ra + j] + wa * tmp[rb + j]
    if ratio_clamp:  # nodes whose next estimate leaves an upper end: ratio-keeping clamp
        i_s = n1
        while i_s > 0 and e1[i_s - 1] + s1 > hi0:
            i_s -= 1
        j_s = n2
        while j_s > 0 and e2[j_s - 1] + s2 > hi1:
            j_s -= 1
        if i_s < n1 or j_s < n2:
            for i in range(n1):
                j0 = 0 if i >= i_s else j_s
                for j in range(j0, n2):
                    x1 = e1[i] + s1
                    x2 = e2[j] + s2
                    m = max(x1 - hi0, x2 - hi1)
                    if m > 0.0:
                        x1 -= m
                        x2 -= m
                    t = min(max((x1 - lo[0]) / sp[0], 0.0), n1 - 1.0)
                    ib = min(np.int64(np.floor(t)), n1 - 2)
                    wa = t - ib
                    t = min(max((x2 - lo[1]) / sp[1], 0.0), n2 - 1.0)
                    jb = min(np.int64(np.floor(t)), n2 - 2)
                    wb = t - jb
                    r0 = ib * n2 + jb
                    va = (1.0 - wb) * line[r0] + wb * line[r0 + 1]
                    vb = (1.0 - wb) * line[r0 + n2] + wb * line[r0 + n2 + 1]
                    cand[i * n2 + j] = (1.0 - wa) * va + wa * vb


@nb.njit(cache=True, nogil=True)
def _scratch(n1, n2):
    """Work arrays of one parallel block: (n1 * n2,) line, best, tmp, cand; per-axis stencil bases and
    weights b1, w1 (n1,) and b2, w2 (n2,)."""
    n_e = n1 * n2
    return (np.empty(n_e, dtype=np.float64), np.empty(n_e, dtype=np.float64), np.empty(n_e, dtype=np.float64),
            np.empty(n_e, dtype=np.float64), np.empty(n1, dtype=np.int64), np.empty(n1, dtype=np.float64),
            np.empty(n2, dtype=np.int64), np.empty(n2, dtype=np.float64))


@nb.njit(cache=True, nogil=True)
def _combine(best, cand, first, maximize):
    """``best = cand`` if ``first`` is False (the first admissible control), else the elementwise max
    (``maximize``) or min of ``best`` and ``cand``."""
    n_e = best.shape[0]
    if not first:
        for q in range(n_e):
            best[q] = cand[q]
    elif maximize:
        for q in range(n_e):
            best[q] = max(best[q], cand[q])
    else:
        for q in range(n_e):
            best[q] = min(best[q], cand[q])


@nb.njit(parallel=True, cache=True, nogil=True)
def backup_logodds2(v_next, l_e, out, hit, arrival, k, tol, pidx, pw, shifts, e1, e2, lo, sp, adm, maximize,
                    ratio_clamp):
    """One step ``V^t = min{l, opt_{u in U(x)} V^{t+1}(f(z, u))}`` for 2 log-odds estimate axes.

    v_next, out: (n_x * n_e,) float32 layers; l_e: (n_e,) float32 target (depends on the estimate
    only); hit: (n_x * n_e,) uint8 first-hit steps, set to ``k`` where still NEVER and ``out <= tol``;
    arrival: (n_x * n_e,) uint16 arrival time in 1/256 steps where ``hit`` is set: the step at which the
    straight line through ``(k - 1, v_next - tol)`` and ``(k, out - tol)`` crosses 0 (in (k - 1, k]);
    pidx/pw: (n_x, n_u, n_c) physical stencils; shifts: (n_x, n_u, 2) log-odds shifts; e1, e2: the
    estimate axes' nodes; lo, sp: their lower ends and spacings; adm: (n_x, n_u) admissible controls.
    A cell without an admissible control cannot move and keeps ``l``. Accumulates in float64.

    ratio_clamp: a next estimate above an axis' upper end is first moved down by the same amount in
    both coordinates until it is inside (keeping ``e1 - e2 = log b1 / b2``, i.e. only the
    reference hypothesis' tiny belief is raised), then clamped per axis; False: per-axis clamping
    only (as :func:`reach.solve`), which maps every state where both hypotheses 1 and 2 dwarf the
    reference onto the corner ``b1 = b2`` and can make a goal unlearnable on the grid.
    """
    n_x, n_u, n_c = pidx.shape
    n1 = e1.shape[0]
    n2 = e2.shape[0]
    n_e = n1 * n2
    n_b = (n_x + _BLOCK - 1) // _BLOCK
    hi0 = lo[0] + (n1 - 1) * sp[0]
    hi1 = lo[1] + (n2 - 1) * sp[1]
    for b in nb.prange(n_b):
        line, best, tmp, cand, b1, w1, b2, w2 = _scratch(n1, n2)
        for ix in range(b * _BLOCK, min(n_x, (b + 1) * _BLOCK)):
            moved = False
            for u in range(n_u):
                if not adm[ix, u]:
                    continue
                _candidates(v_next, ix, u, pidx, pw, shifts, e1, e2, lo, sp, hi0, hi1, ratio_clamp, line, tmp,
                            cand, b1, w1, b2, w2)
                _combine(best, cand, moved, maximize)
                moved = True
            s0 = ix * n_e
            for q in range(n_e):
                val = l_e[q]
                if moved and best[q] < val:
                    val = best[q]
                out[s0 + q] = val
                if hit[s0 + q] == NEVER and out[s0 + q] <= tol:
                    hit[s0 + q] = k
                    a = np.float64(v_next[s0 + q]) - tol
                    c = np.float64(out[s0 + q]) - tol
                    frac = 1.0 if a <= c else a / (a - c)
                    arrival[s0 + q] = np.uint16(np.int64(np.ceil(((k - 1) + frac) * ARRIVAL_SCALE)))


@nb.njit(cache=True)
def corner_max_hit(hit, idx, w, wmin):
    """Point TTL in steps from a first-hit map: max of ``hit`` over the stencil corners whose weight
    exceeds ``wmin`` (NEVER if any such corner is NEVER). ``idx``, ``w``: (N, C). An upper bound of
    the first step at which the interpolated value is ``<= tol`` (every such corner has hit then)."""
    n, n_c = idx.shape
    res = np.empty(n, dtype=np.int64)
    for p in range(n):
        m = 0
        for c in range(n_c):
            if w[p, c] > wmin:
                h = np.int64(hit[idx[p, c]])
                if h > m:
                    m = h
        res[p] = m
    return res


@nb.njit(cache=True)
def arrival_hit(hit, arrival, idx, w, wmin):
    """Point TTL in steps from the arrival-time map: ``ceil`` of the multilinear interpolation of the
    corners' arrival times (the level-set crossing of the interpolated value function, to first order);
    NEVER if a corner with weight above ``wmin`` never arrives."""
    n, n_c = idx.shape
    res = np.empty(n, dtype=np.int64)
    for p in range(n):
        acc = 0.0
        never = False
        for c in range(n_c):
            if w[p, c] > wmin:
                if hit[idx[p, c]] == NEVER:
                    never = True
                    break
                acc += w[p, c] * (arrival[idx[p, c]] / ARRIVAL_SCALE)
        if never:
            res[p] = NEVER
        else:
            res[p] = np.int64(np.ceil(acc - 1e-6))
    return res


@nb.njit(parallel=True, cache=True, nogil=True)
def backup_arrival2(tau_next, l_e, out, tol, cap, hyp, conf, pidx, pw, shifts, e1, e2, lo, sp, adm, maximize,
                    ratio_clamp):
    """One step of the **arrival-time** recurrence for 2 log-odds estimate axes (K = 3 hypotheses):

    ``tau(z) = 0`` where ``l(z) <= tol``, else ``min(cap, opt_{u in U(x)} a_u(z))`` with
    ``a_u(z) = (l(z) - tol) / (l(z) - l(z'))`` if ``z' = f(z, u)`` is in the target (``l(z') <= tol``,
    ``l`` evaluated exactly at the unclamped next estimate) and ``1 + tau_next(z')`` (multilinearly
    interpolated, estimates clamped as in :func:`backup_logodds2`) otherwise. For the exact dynamics
    ``ceil(tau(z))`` is the first-hit step: the fraction is in (0, 1] and ``ceil(1 + a) = 1 + ceil(a)``.
    ``tau`` varies smoothly along trajectories (about linearly in time), so interpolating it diffuses
    far less than interpolating the value ``V``. ``l(e) = conf - b_hyp(e)`` with
    ``b = softmax(e1, e2, 0)`` (:meth:`reach.BayesLearner.margin`). A cell without an admissible
    control cannot move: ``cap``. Accumulates in float64.
    """
    n_x, n_u, n_c = pidx.shape
    n1 = e1.shape[0]
    n2 = e2.shape[0]
    n_e = n1 * n2
    n_b = (n_x + _BLOCK - 1) // _BLOCK
    hi0 = lo[0] + (n1 - 1) * sp[0]
    hi1 = lo[1] + (n2 - 1) * sp[1]
    for b in nb.prange(n_b):
        line, best, tmp, cand, b1, w1, b2, w2 = _scratch(n1, n2)
        x1e = np.empty(n1, dtype=np.float64)
        x2e = np.empty(n2, dtype=np.float64)
        for ix in range(b * _BLOCK, min(n_x, (b + 1) * _BLOCK)):
            moved = False
            for u in range(n_u):
                if not adm[ix, u]:
                    continue
                _candidates(tau_next, ix, u, pidx, pw, shifts, e1, e2, lo, sp, hi0, hi1, ratio_clamp, line, tmp,
                            cand, b1, w1, b2, w2)
                s1 = shifts[ix, u, 0]
                s2 = shifts[ix, u, 1]
                for i in range(n1):
                    x1e[i] = np.exp(min(max(e1[i] + s1, -500.0), 500.0))
                for j in range(n2):
                    x2e[j] = np.exp(min(max(e2[j] + s2, -500.0), 500.0))
                # arrival candidates: the exact fraction where the next state is in the target
                for i in range(n1):
                    for j in range(n2):
                        q = i * n2 + j
                        den = x1e[i] + x2e[j] + 1.0
                        if hyp == 0:
                            lp = conf - x1e[i] / den
                        elif hyp == 1:
                            lp = conf - x2e[j] / den
                        else:
                            lp = conf - 1.0 / den
                        l0 = np.float64(l_e[q])
                        if lp <= tol and l0 > tol:
                            cand[q] = (l0 - tol) / (l0 - lp)
                        else:
                            cand[q] = 1.0 + cand[q]
                _combine(best, cand, moved, maximize)
                moved = True
            s0 = ix * n_e
            for q in range(n_e):
                if l_e[q] <= tol:
                    out[s0 + q] = 0.0
                elif moved:
                    out[s0 + q] = min(cap, best[q])
                else:
                    out[s0 + q] = cap


@nb.njit(parallel=True, cache=True)
def arrival_maps(tau, steps, hit, arrival):
    """First-hit (``ceil(tau)``, NEVER beyond ``steps``) and arrival (``ceil(256 tau)``, uint16, kept
    beyond the horizon too) maps of an arrival-time layer ``tau``, without temporaries of its size."""
    n = tau.shape[0]
    for s in nb.prange(n):
        t = np.float64(tau[s])
        if t <= 0.0:
            hit[s] = 0
            arrival[s] = 0
        else:
            k = np.int64(np.ceil(t - 1e-6))
            hit[s] = NEVER if k > steps else max(k, 1)
            arrival[s] = np.uint16(min(np.int64(np.ceil(t * ARRIVAL_SCALE)), 65535))


@nb.njit(cache=True)
def arrival_interp(arrival, idx, w, steps):
    """Point TTL in steps of an arrival-time solution (``scheme="arrival"``): ``ceil`` of the multilinear
    interpolation of the arrival map over the stencil (the recurrence's own interpolation), NEVER if
    it exceeds ``steps``."""
    n, n_c = idx.shape
    res = np.empty(n, dtype=np.int64)
    for p in range(n):
        acc = 0.0
        for c in range(n_c):
            acc += w[p, c] * (arrival[idx[p, c]] / ARRIVAL_SCALE)
        k = np.int64(np.ceil(acc - 1e-6))
        res[p] = NEVER if k > steps else k
    return res
