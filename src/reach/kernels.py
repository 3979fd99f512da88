"""Numba kernels (no Python objects inside). Tested through :func:`reach.solve`.

Layout: joint node ``s = ix * n_e + ie`` (physical cell ``ix``, estimate node ``ie``). The next state
of node ``s`` under control ``u`` is interpolated as (multilinear interpolation factorises)

    V(f(s, u)) = sum_k ew[ix,u,ie,k] * W[eidx[ix,u,ie] + eoff[k]],
    W[j]       = sum_c pw[ix,u,c] * V[pidx[ix,u,c] * n_e + j]          (j = 0 .. n_e-1)

with physical corners ``c`` (shared by every estimate node of the cell) and estimate corners ``k``.
:func:`backup` computes the physically interpolated estimate line ``W`` once per (cell, control)
(contiguous loads, SIMD) and then gathers the estimate stencils from it: ``n_c + n_k`` multiply-adds
per (node, control) instead of ``n_c * n_k``. :func:`backup_plain` is the independent reference
(full joint stencils, no factorisation).
"""
from __future__ import annotations

import os

# OpenMP workers that spin at the barrier after every parallel loop steal the cores they wait for
# whenever the machine is shared (measured here: 2-thread backups 5-10x slower on small grids, 2x
# on 1 M states, with other processes running). Sleep instead; a user's own setting wins. Takes
# effect if this module is imported before the first parallel numba call loads libgomp.
os.environ.setdefault("OMP_WAIT_POLICY", "passive")

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402

# Physical cells per parallel work item: scratch lines are allocated once per block, and blocks are
# small enough to balance two threads on grids of a few thousand cells.
_BLOCK = 128


@nb.njit(cache=True, nogil=True)
def physical_plane(layer, ix, u, pidx, pw, n_e, line):
    """Stage 1 of a backup: ``line = sum_c pw_c layer[pidx_c * n_e + :]`` (float64), the value plane over
    the estimate nodes at the physical successor of cell ``ix`` under control ``u``, from contiguous
    rows (slices: no index wraparound); corners of weight 0 are skipped (no 0 * inf from an infinite
    ``l``). Shared by :func:`backup` and :mod:`reach.logodds_kernels`."""
    n_c = pidx.shape[2]
    c0 = 0
    while c0 < n_c - 1 and pw[ix, u, c0] == 0.0:
        c0 += 1
    r = pidx[ix, u, c0] * n_e
    w = np.float64(pw[ix, u, c0])
    vr = layer[r : r + n_e]
    for j in range(n_e):
        line[j] = w * vr[j]
    for c in range(c0 + 1, n_c):
        w = np.float64(pw[ix, u, c])
        if w == 0.0:
            continue
        r = pidx[ix, u, c] * n_e
        vr = layer[r : r + n_e]
        for j in range(n_e):
            line[j] += w * vr[j]


@nb.njit(parallel=True, cache=True, nogil=True)
def backup(v_next, l, out, pidx, pw, eidx, ew, eoff, adm, maximize):
    """One step of ``V^t = min{l, opt_{u in U(x)} V^{t+1}(f(z, u))}``; writes ``out``.

    Accumulates in float64 (values are float32); equals :func:`backup_plain` up to float32 rounding.
    A node without any admissible control cannot move: it keeps ``l`` (documented rule).
    """
    n_x, n_u, n_c = pidx.shape
    n_e = eidx.shape[2]
    n_k = eoff.shape[0]
    n_b = (n_x + _BLOCK - 1) // _BLOCK
    for b in nb.prange(n_b):
        line = np.empty(n_e, dtype=np.float64)
        best = np.empty(n_e, dtype=np.float64)
        for ix in range(b * _BLOCK, min(n_x, (b + 1) * _BLOCK)):
            moved = False
            for u in range(n_u):
                if not adm[ix, u]:
                    continue
                physical_plane(v_next, ix, u, pidx, pw, n_e, line)
                # stage 2: estimate stencils gathered from W, then min/max over the controls
                ei = eidx[ix, u]
                ewu = ew[ix, u]
                if n_k == 2:  # one estimate axis, multilinear
                    o1 = eoff[1]
                    if not moved:
                        for ie in range(n_e):
                            be = ei[ie]
                            best[ie] = ewu[ie, 0] * line[be] + ewu[ie, 1] * line[be + o1]
                    elif maximize:
                        for ie in range(n_e):
                            be = ei[ie]
                            best[ie] = max(best[ie], ewu[ie, 0] * line[be] + ewu[ie, 1] * line[be + o1])
                    else:
                        for ie in range(n_e):
                            be = ei[ie]
                            best[ie] = min(best[ie], ewu[ie, 0] * line[be] + ewu[ie, 1] * line[be + o1])
                else:  # nearest (n_k = 1) or several estimate axes
                    for ie in range(n_e):
                        be = ei[ie]
                        acc = 0.0
                        for k in range(n_k):
                            acc += ewu[ie, k] * line[be + eoff[k]]
                        if not moved:
                            best[ie] = acc
                        elif maximize:
                            best[ie] = max(best[ie], acc)
                        else:
                            best[ie] = min(best[ie], acc)
                moved = True
            s0 = ix * n_e
            ls = l[s0 : s0 + n_e]
            os_ = out[s0 : s0 + n_e]
            if moved:
                for ie in range(n_e):
                    os_[ie] = min(ls[ie], best[ie])
            else:
                os_[:] = ls


@nb.njit(parallel=True, cache=True, nogil=True)
def backup_plain(v_next, l, out, idx, w, adm, n_e, maximize):
    """Reference kernel without the physical/estimate factorisation: full joint stencils
    ``idx[s, u, c]``, ``w[s, u, c]``. Used by tests to check :func:`backup`."""
    n_s, n_u, n_c = idx.shape
    for s in nb.prange(n_s):
        ix = s // n_e
        best = -np.inf if maximize else np.inf
        moved = False
        for u in range(n_u):
            if not adm[ix, u]:
                continue
            moved = True
            acc = 0.0
            for c in range(n_c):
                acc += w[s, u, c] * v_next[idx[s, u, c]]
            if maximize:
                if acc > best:
                    best = acc
            elif acc < best:
                best = acc
        lv = l[s]
        out[s] = lv if (not moved or lv < best) else best


@nb.njit(parallel=True, cache=True, nogil=True)
def estimate_stencils(q, e_nodes, shift, lo, spacing, n, strides, linear, eidx_out, ew_out):
    """Multilinear (or nearest) stencils of next estimates on a product of bounded uniform axes.

    Next estimate of (cell ``i``, estimate node ``ie``): ``q[i, ie]`` (shape ``(cells, n_e, d)``), or,
    when ``q`` is empty, ``e_nodes[ie] + shift[i]`` (a learner that moves every estimate of a cell
    by the same amount). The same floating-point operations as :meth:`reach.Axis.stencil` and
    ``grid._stencil`` (identical tables): writes the base node ``eidx_out[i, ie]`` (corner ``c`` adds
    the ``strides`` of its set bits, highest bit = first axis) and the corner weights
    ``ew_out[i, ie, c]``. Coordinates beyond an axis are clamped onto it; returns how many
    (cell, node) pairs had one.
    """
    n_cells, n_e = eidx_out.shape
    d = e_nodes.shape[1]
    n_k = ew_out.shape[2]
    from_q = q.shape[0] > 0
    outside = 0
    if d == 1:  # one estimate axis (two hypotheses): no scratch arrays, no corner loop
        lo0, sp0, n0 = lo[0], spacing[0], n[0]
        for i in nb.prange(n_cells):
            ei = eidx_out[i]
            ewi = ew_out[i]
            for ie in range(n_e):
                qk = q[i, ie, 0] if from_q else e_nodes[ie, 0] + shift[i, 0]
                tk = (qk - lo0) / sp0
                if tk < -1e-9 or tk > n0 - 1 + 1e-9:
                    outside += 1
                tk = min(max(tk, 0.0), n0 - 1.0)
                if linear:
                    ik = min(np.int64(np.floor(tk)), n0 - 2)
                    wk = tk - ik
                    ei[ie] = ik
                    ewi[ie, 0] = 1.0 * (1.0 - wk)
                    ewi[ie, 1] = 1.0 * wk
                else:
                    ei[ie] = min(np.int64(np.floor(tk + 0.5)), n0 - 1)
                    ewi[ie, 0] = 1.0
        return outside
    for i in nb.prange(n_cells):
        t = np.empty(d, dtype=np.float64)
        i0 = np.empty(d, dtype=np.int64)
        for ie in range(n_e):
            base = 0
            out_i = False
            for k in range(d):
                qk = q[i, ie, k] if from_q else e_nodes[ie, k] + shift[i, k]
                tk = (qk - lo[k]) / spacing[k]
                if tk < -1e-9 or tk > n[k] - 1 + 1e-9:
                    out_i = True
                tk = min(max(tk, 0.0), n[k] - 1.0)
                if linear:
                    ik = min(np.int64(np.floor(tk)), n[k] - 2)
                else:
                    ik = min(np.int64(np.floor(tk + 0.5)), n[k] - 1)
                t[k] = tk
                i0[k] = ik
                base += ik * strides[k]
            if out_i:
                outside += 1
            eidx_out[i, ie] = base
            if not linear:
                ew_out[i, ie, 0] = 1.0
                continue
            for c in range(n_k):
                wc = 1.0
                for k in range(d):
                    wk = t[k] - i0[k]
                    if (c >> (d - 1 - k)) & 1:
                        wc *= wk
                    else:
                        wc *= 1.0 - wk
                ew_out[i, ie, c] = wc
    return outside


@nb.njit(cache=True)
def first_hit(values_at, tol):
    """``values_at`` (T+1, N): first k with ``values_at[k, n] <= tol``, or -1."""
    n_t, n = values_at.shape
    res = np.full(n, -1, dtype=np.int64)
    for j in range(n):
        for k in range(n_t):
            if values_at[k, j] <= tol:
                res[j] = k
                break
    return res
