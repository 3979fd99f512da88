"""Numba kernels of the evidence-margin solve (:mod:`reach.margin`). Tested through its public API."""
from __future__ import annotations

import numba as nb
import numpy as np

from .point_kernels import point_stencil

_BLOCK = 256


@nb.njit(parallel=True, cache=True, nogil=True)
def margin_backup(h_prev, out, shift, idx, w, adm, minimize, corner_min):
    """``out[i] = max(0, opt_{u in U(x_i)} [shift[i,u] + H(f(x_i, u))])`` with ``opt = min`` if
    ``minimize`` (adversary) else max. ``H(f)`` is the multilinear interpolation of ``h_prev`` with
    the stencil ``idx/w`` or, with ``corner_min``, the smallest value over the stencil's corners of
    positive weight. A node without admissible controls cannot move: 0."""
    n_x, n_u, n_c = idx.shape
    n_b = (n_x + _BLOCK - 1) // _BLOCK
    for b in nb.prange(n_b):
        for i in range(b * _BLOCK, min(n_x, (b + 1) * _BLOCK)):
            best = np.inf if minimize else -np.inf
            moved = False
            for u in range(n_u):
                if not adm[i, u]:
                    continue
                if corner_min:
                    acc = np.inf
                    for c in range(n_c):
                        if w[i, u, c] > 0.0:
                            v = h_prev[idx[i, u, c]]
                            if v < acc:
                                acc = v
                else:
                    acc = 0.0
                    for c in range(n_c):
                        wc = w[i, u, c]
                        if wc != 0.0:
                            acc += wc * h_prev[idx[i, u, c]]
                val = shift[i, u] + acc
                moved = True
                if minimize:
                    if val < best:
                        best = val
                elif val > best:
                    best = val
            out[i] = max(0.0, best) if moved else 0.0


@nb.njit(cache=True, nogil=True)
def margin_first_hit(h, lo, spacing, n, periodic, strides, pts, need, corner_min):
    """First ``k`` with ``H_k(x) >= need`` per row of ``pts`` (N, d); -1 if none.

    ``H_k(x)`` is interpolated multilinearly on the product of uniform axes (``lo``, ``spacing``,
    ``n``, ``periodic``; the same clamping and wrapping as :meth:`reach.Axis.stencil`), or, with
    ``corner_min``, the smallest corner value of positive weight."""
    n_t = h.shape[0]
    d = pts.shape[1]
    n_c = 1 << d
    m = pts.shape[0]
    res = np.full(m, -1, dtype=np.int64)
    i0 = np.empty(d, dtype=np.int64)
    i1 = np.empty(d, dtype=np.int64)
    fr = np.empty(d)
    cidx = np.empty(n_c, dtype=np.int64)
    cw = np.empty(n_c)
    for j in range(m):
        point_stencil(pts[j], lo, spacing, n, periodic, strides, False, i0, i1, fr, cidx, cw)
        for t_ in range(n_t):
            if corner_min:
                v = np.inf
                for c in range(n_c):
                    if cw[c] > 0.0 and h[t_, cidx[c]] < v:
                        v = h[t_, cidx[c]]
            else:
                v = 0.0
                for c in range(n_c):
                    if cw[c] != 0.0:
                        v += cw[c] * h[t_, cidx[c]]
            if v >= need[j]:
                res[j] = t_
                break
    return res

