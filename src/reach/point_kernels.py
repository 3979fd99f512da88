"""Compiled point query of a solved joint value function (:meth:`reach.Solution.ttl_steps`)."""
from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def point_stencil(pt, lo, spacing, n, periodic, strides, nearest, i0, i1, fr, cidx, cw):
    """Corners ``cidx`` and weights ``cw`` of the multilinear (or, with ``nearest``, nearest-node) stencil
    of one point ``pt`` (d,) on the product of uniform axes (``lo``, ``spacing``, ``n``, ``periodic``),
    with the same clamping, wrapping and floating-point operations as :meth:`reach.Axis.stencil`.
    ``i0``, ``i1``, ``fr`` are (d,) work arrays; ``cidx``/``cw`` are filled in (``2**d`` corners, 1 when
    ``nearest``)."""
    d = pt.shape[0]
    n_c = 1 << d
    for k in range(d):
        t = (pt[k] - lo[k]) / spacing[k]
        if periodic[k]:
            t = t % n[k]
            if nearest:
                i0[k] = np.int64(np.floor(t + 0.5)) % n[k]
                i1[k] = i0[k]
                fr[k] = 0.0
            else:
                f = np.floor(t)
                a = np.int64(f) % n[k]
                i0[k] = a
                i1[k] = (a + 1) % n[k]
                fr[k] = t - f
        else:
            if t < 0.0:
                t = 0.0
            if t > n[k] - 1:
                t = np.float64(n[k] - 1)
            if nearest:
                a = np.int64(np.floor(t + 0.5))
                if a > n[k] - 1:
                    a = n[k] - 1
                i0[k] = a
                i1[k] = a
                fr[k] = 0.0
            else:
                a = np.int64(np.floor(t))
                if a > n[k] - 2:
                    a = n[k] - 2
                i0[k] = a
                i1[k] = a + 1
                fr[k] = t - a
    if nearest:
        ic = 0
        for k in range(d):
            ic += i0[k] * strides[k]
        cidx[0] = ic
        cw[0] = 1.0
    else:
        for c in range(n_c):
            ic = 0
            wc = 1.0
            for k in range(d):
                if (c >> (d - 1 - k)) & 1:
                    ic += i1[k] * strides[k]
                    wc *= fr[k]
                else:
                    ic += i0[k] * strides[k]
                    wc *= 1.0 - fr[k]
            cidx[c] = ic
            cw[c] = wc


@nb.njit(cache=True, nogil=True)
def grid_first_hit(values, lo, spacing, n, periodic, strides, pts, tol, nearest, near):
    """First ``k`` with the interpolated ``values[k](z) <= tol`` per row of ``pts`` (-1: none), the
    stencil formed with the floating-point operations of :meth:`reach.Axis.stencil`. Rows where some
    interpolated value lies within ``near`` of ``tol`` get -2: the caller recomputes them with the
    reference (numpy) path, so the answer never depends on the summation order."""
    n_t = values.shape[0]
    d = pts.shape[1]
    n_c = 1 if nearest else 1 << d
    m = pts.shape[0]
    res = np.full(m, -1, dtype=np.int64)
    i0 = np.empty(d, dtype=np.int64)
    i1 = np.empty(d, dtype=np.int64)
    fr = np.empty(d)
    cidx = np.empty(n_c, dtype=np.int64)
    cw = np.empty(n_c)
    for j in range(m):
        point_stencil(pts[j], lo, spacing, n, periodic, strides, nearest, i0, i1, fr, cidx, cw)
        for t_ in range(n_t):
            v = 0.0
            for c in range(n_c):
                v += np.float64(values[t_, cidx[c]]) * cw[c]
            if abs(v - tol) <= near:
                res[j] = -2
                break
            if v <= tol:
                res[j] = t_
                break
    return res
