"""numba helpers of multilinear interpolation on a Q grid of three axes (the Dubins human's): the stencil of
one coordinate and the grid lines a box crosses. Shared by :mod:`reach.scenarios.dubins` and
:mod:`reach.scenarios.dubins_occupancy`."""
from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def _axis_stencil(v, lo, sp, n, periodic):
    """As :meth:`reach.Axis.stencil` (linear): ``(i0, i1, w)``."""
    t = (v - lo) / sp
    if periodic:
        t = t - n * np.floor(t / n)
        if t >= n:
            t -= n
        f = np.floor(t)
        i0 = int(f) % n
        return i0, (i0 + 1) % n, t - f
    if t < 0.0:
        t = 0.0
    elif t > n - 1:
        t = float(n - 1)
    i0 = min(int(np.floor(t)), n - 2)
    return i0, i0 + 1, t - i0


@nb.njit(cache=True)
def _breaks(lo, hi, alo, asp, an, aper):
    """Box ends and the grid lines strictly between (bounded axes clamped first)."""
    if not aper:
        top = alo + asp * (an - 1)
        lo = min(max(lo, alo), top)
        hi = min(max(hi, alo), top)
    if hi <= lo:
        out = np.empty(1)
        out[0] = lo
        return out
    k0 = int(np.floor((lo - alo) / asp)) + 1
    k1 = int(np.ceil((hi - alo) / asp)) - 1
    m = max(k1 - k0 + 1, 0)
    out = np.empty(m + 2)
    out[0] = lo
    for j in range(m):
        out[j + 1] = alo + (k0 + j) * asp
    out[m + 1] = hi
    return out
