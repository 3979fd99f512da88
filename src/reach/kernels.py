"""Numba kernels (no Python objects inside). Tested through :func:`reach.solve`.

Layout: joint node ``s = ix * n_e + ie`` (physical cell ``ix``, estimate node ``ie``). The next state
of node ``s`` under control ``u`` is interpolated as (multilinear interpolation factorises)

    V(f(s, u)) = sum_c pw[ix,u,c] * sum_k ew[ix,u,ie,k] * V[pidx[ix,u,c] * n_e + eidx[ix,u,ie] + eoff[k]]

with physical corners ``c`` (shared by every estimate node of the cell) and estimate corners ``k``.
"""
from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(parallel=True, cache=True, nogil=True)
def backup(v_next, l, out, pidx, pw, eidx, ew, eoff, adm, maximize):
    """One step of ``V^t = min{l, opt_{u in U(x)} V^{t+1}(f(z, u))}``; writes ``out``."""
    n_x, n_u, n_c = pidx.shape
    n_e = eidx.shape[2]
    n_k = eoff.shape[0]
    for ix in nb.prange(n_x):
        for ie in range(n_e):
            s = ix * n_e + ie
            best = -np.inf if maximize else np.inf
            moved = False
            for u in range(n_u):
                if not adm[ix, u]:
                    continue
                moved = True
                be = eidx[ix, u, ie]
                acc = 0.0
                for c in range(n_c):
                    w = pw[ix, u, c]
                    if w == 0.0:
                        continue
                    row = pidx[ix, u, c] * n_e + be
                    inner = 0.0
                    for k in range(n_k):
                        inner += ew[ix, u, ie, k] * v_next[row + eoff[k]]
                    acc += w * inner
                if maximize:
                    if acc > best:
                        best = acc
                elif acc < best:
                    best = acc
            lv = l[s]
            # A node without any admissible control cannot move: it keeps l (documented rule).
            out[s] = lv if (not moved or lv < best) else best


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
