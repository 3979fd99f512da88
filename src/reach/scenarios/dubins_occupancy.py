"""Compiled occupancy of a Dubins human (no STOP): :func:`reach.forward_occupancy` in one numba call.

The same two phases and the same rules as the generic code in :mod:`reach.occupancy` (which stays the
reference and the path for every other system):

* exact phase: ``U^t = {u : P(u | x; h) >= delta}`` at the exact state (Boltzmann ``P`` from the trilinear
  Q interpolant, admitted from ``delta - 1e-9``: rounding can only add controls), the most likely control
  where that set is empty, the disc rule (:class:`reach.occupancy.ControlInDisc`) on top; the Euler Dubins
  step; bit-equal states merged;
* box phase: per box, the bound of ``log P`` over the box where it spans at most ``table_vertices``
  grid-vertex combinations, else the per-cell table of :meth:`DubinsBoxModel.allowed_box`
  (:func:`reach.abstraction.allowed_in_boxes`' rule either way); the interval image of the step, widened by
  ``slack``; boxes merged by the cell of their centre (``scale`` x resolution), the cells doubled while
  more than ``max_boxes`` remain (as :class:`reach.abstraction._Cells`).

States are ``(x, y, heading)`` in the model's frame (m, m, rad); headings of boxes unwrapped, ``lo`` in
``[0, 2 pi)``.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from .grid_kernels import _axis_stencil, _breaks

TWO_PI = 2.0 * math.pi


@nb.njit(cache=True, inline="always")
def _interval_cos(a, b):
    """[min, max] of cos over [a, b] (a <= b), as :func:`reach.abstraction.interval_cos`."""
    ca, cb = math.cos(a), math.cos(b)
    lo, hi = min(ca, cb), max(ca, cb)
    if math.floor(b / TWO_PI) >= math.ceil(a / TWO_PI):
        hi = 1.0
    if math.floor((b - math.pi) / TWO_PI) >= math.ceil((a - math.pi) / TWO_PI):
        lo = -1.0
    return lo, hi


@nb.njit(cache=True, inline="always")
def _mod2pi(a):
    """``np.mod(a, 2 pi)`` (the Dubins step's heading wrap): in ``[0, 2 pi)``, sign of the divisor."""
    return a % TWO_PI  # numba follows Python's float modulo: fmod, then the divisor's sign (numpy's too)


@nb.njit(cache=True)
def _lexsort3(rows):
    """Indices sorting rows (n, 3) by column 0, then 1, then 2 (as ``np.lexsort(rows.T[::-1])``)."""
    order = np.argsort(rows[:, 2], kind="mergesort")
    order = order[np.argsort(rows[order, 1], kind="mergesort")]
    return order[np.argsort(rows[order, 0], kind="mergesort")]


@nb.njit(cache=True)
def _unique_rows(rows):
    """Bit-equal rows merged, sorted as :func:`reach.occupancy._unique`."""
    n = rows.shape[0]
    if n <= 1:
        return rows.copy()
    order = _lexsort3(rows)
    keep = np.ones(n, dtype=np.bool_)
    for i in range(1, n):
        a, b = order[i], order[i - 1]
        keep[i] = rows[a, 0] != rows[b, 0] or rows[a, 1] != rows[b, 1] or rows[a, 2] != rows[b, 2]
    out = np.empty((int(keep.sum()), 3))
    j = 0
    for i in range(n):
        if keep[i]:
            out[j] = rows[order[i]]
            j += 1
    return out


@nb.njit(cache=True)
def _normalise(lo, hi):
    for i in range(lo.shape[0]):
        s = math.floor(lo[i, 2] / TWO_PI) * TWO_PI
        lo[i, 2] -= s
        hi[i, 2] -= s


@nb.njit(cache=True)
def _merge(lo, hi, cell):
    """Boxes merged by the cell (``cell`` (3,)) of their centre, as :meth:`reach.abstraction._Cells.merge`."""
    n = lo.shape[0]
    key = np.empty((n, 3), dtype=np.int64)
    for i in range(n):
        for a in range(3):
            key[i, a] = np.int64(math.floor(0.5 * (lo[i, a] + hi[i, a]) / cell[a]))
    flat = np.zeros(n, dtype=np.int64)
    for a in range(3):
        kmin = key[:, a].min()
        span = key[:, a].max() - kmin + 1
        for i in range(n):
            flat[i] = flat[i] * span + (key[i, a] - kmin)
    order = np.argsort(flat, kind="mergesort")
    groups = 1
    for i in range(1, n):
        if flat[order[i]] != flat[order[i - 1]]:
            groups += 1
    lo2 = np.empty((groups, 3))
    hi2 = np.empty((groups, 3))
    g = -1
    for i in range(n):
        j = order[i]
        if i == 0 or flat[j] != flat[order[i - 1]]:
            g += 1
            lo2[g] = lo[j]
            hi2[g] = hi[j]
        else:
            for a in range(3):
                lo2[g, a] = min(lo2[g, a], lo[j, a])
                hi2[g, a] = max(hi2[g, a], hi[j, a])
    return lo2, hi2


@nb.njit(cache=True)
def _cells_any_one(table, alo, asp, aper, lo, hi, out):
    """out[u] = OR of table[cx, cy, ch, u] over the table's cells box (lo, hi) meets (the table's own
    axis parameters: cell ``i`` spans ``[alo + i asp, alo + (i + 1) asp]``)."""
    nu = table.shape[3]
    c = np.empty(6, dtype=np.int64)
    for a in range(3):
        c0 = int(math.floor((lo[a] - alo[a]) / asp[a]))
        c1 = int(math.floor((hi[a] - alo[a]) / asp[a]))
        ncell = table.shape[a]
        if aper[a]:
            if c1 - c0 >= ncell:
                c1 = c0 + ncell - 1
        else:
            c0 = min(max(c0, 0), ncell - 1)
            c1 = min(max(c1, 0), ncell - 1)
        c[2 * a], c[2 * a + 1] = c0, c1
    left = nu
    for u in range(nu):
        out[u] = False
    nh = table.shape[2]
    for cx in range(c[0], c[1] + 1):
        for cy in range(c[2], c[3] + 1):
            for ch in range(c[4], c[5] + 1):
                hh = ch % nh
                for u in range(nu):
                    if not out[u] and table[cx, cy, hh, u]:
                        out[u] = True
                        left -= 1
                if left == 0:
                    return


@nb.njit(cache=True)
def _vertices(lo, hi, res):
    v = 1.0
    for a in range(3):
        v *= math.floor((hi[a] - lo[a]) / res[a]) + 2.0
    return v


@nb.njit(cache=True, inline="always")
def _interp_goal(q, alo, asp, an, aper, h, x0, x1, x2, acc):
    """Trilinear Q(x, u; h) of one goal into ``acc`` (U,) (the arithmetic of ``dubins._interp_point``; -inf
    where a non-finite corner has weight > 0)."""
    nu = q.shape[2]
    i0x, i1x, wx = _axis_stencil(x0, alo[0], asp[0], an[0], aper[0])
    i0y, i1y, wy = _axis_stencil(x1, alo[1], asp[1], an[1], aper[1])
    i0h, i1h, wh = _axis_stencil(x2, alo[2], asp[2], an[2], aper[2])
    s0 = an[1] * an[2]
    s1 = an[2]
    bad = 0
    for u in range(nu):
        acc[u] = 0.0
    for c in range(8):
        if c & 4:
            ix, w0 = i1x, wx
        else:
            ix, w0 = i0x, 1.0 - wx
        if c & 2:
            iy, w1 = i1y, wy
        else:
            iy, w1 = i0y, 1.0 - wy
        if c & 1:
            ih, w2 = i1h, wh
        else:
            ih, w2 = i0h, 1.0 - wh
        w = w0 * w1 * w2
        idx = ix * s0 + iy * s1 + ih
        for u in range(nu):
            val = q[h, idx, u]
            if np.isfinite(val):
                acc[u] += w * val
            elif w > 0:
                bad |= 1 << u
    for u in range(nu):
        if bad & (1 << u):
            acc[u] = -np.inf


@nb.njit(cache=True)
def _allowed_over_box(q, alo, asp, an, aper, beta, h, log_delta, lo, hi, acc, dmin, dmax, lp_lo, lp_hi, out):
    """``out`` (U,): :func:`reach.abstraction.allowed_in_boxes`' rule for the box ``lo``/``hi`` (3,) from the
    exact range of every ``Q(x, v; h) - Q(x, u; h)`` over it (the extremes of the multilinear interpolant
    lie on the box ends and the grid lines between them: ``DubinsBoxModel.log_likelihood_box``'s method,
    for the one goal ``h``)."""
    nu = q.shape[2]
    bx = _breaks(lo[0], hi[0], alo[0], asp[0], an[0], aper[0])
    by = _breaks(lo[1], hi[1], alo[1], asp[1], an[1], aper[1])
    bh = _breaks(lo[2], hi[2], alo[2], asp[2], an[2], aper[2])
    for u in range(nu):
        for v in range(nu):
            dmin[u, v] = np.inf
            dmax[u, v] = -np.inf
    for a in range(bx.size):
        for b in range(by.size):
            for c in range(bh.size):
                _interp_goal(q, alo, asp, an, aper, h, bx[a], by[b], bh[c], acc)
                for u in range(nu):
                    for v in range(nu):
                        d = acc[v] - acc[u]
                        if d < dmin[u, v]:
                            dmin[u, v] = d
                        if d > dmax[u, v]:
                            dmax[u, v] = d
    for u in range(nu):
        for side in range(2):
            m = -np.inf
            for v in range(nu):
                d = beta * (dmax[u, v] if side == 0 else dmin[u, v])
                if d > m:
                    m = d
            t = 0.0
            for v in range(nu):
                t += np.exp(beta * (dmax[u, v] if side == 0 else dmin[u, v]) - m)
            if side == 0:
                lp_lo[u] = -(m + np.log(t))
            else:
                lp_hi[u] = -(m + np.log(t))
    best_lo = -np.inf
    maybe_empty = True
    for u in range(nu):
        best_lo = max(best_lo, lp_lo[u])
        if not lp_lo[u] < log_delta + 1e-9:
            maybe_empty = False
    for u in range(nu):
        out[u] = lp_hi[u] >= log_delta - 1e-9 or (maybe_empty and lp_hi[u] >= best_lo - 1e-9)


@nb.njit(cache=True, parallel=True)
def allowed_table(q, alo, asp, an, aper, beta, h, delta, origin, sp, n_cells, out):
    """``out`` (n_cells..., U) bool: :func:`_allowed_over_box` of every cell ``[origin + i sp, origin + i sp
    + sp]`` (the per-cell table of ``DubinsBoxModel._table``; parallel over the first axis)."""
    nu = q.shape[2]
    log_delta = np.log(delta)
    for i in nb.prange(n_cells[0]):
        acc = np.empty(nu)
        dmin = np.empty((nu, nu))
        dmax = np.empty((nu, nu))
        lp_lo = np.empty(nu)
        lp_hi = np.empty(nu)
        lo = np.empty(3)
        hi = np.empty(3)
        for j in range(n_cells[1]):
            for k in range(n_cells[2]):
                lo[0] = origin[0] + sp[0] * i
                lo[1] = origin[1] + sp[1] * j
                lo[2] = origin[2] + sp[2] * k
                for a in range(3):
                    hi[a] = lo[a] + sp[a]
                _allowed_over_box(q, alo, asp, an, aper, beta, h, log_delta, lo, hi, acc, dmin, dmax, lp_lo, lp_hi,
                                  out[i, j, k])


@nb.njit(cache=True)
def _in_disc(lo, hi, disc):
    dx = max(max(lo[0] - disc[0], disc[0] - hi[0]), 0.0)
    dy = max(max(lo[1] - disc[1], disc[1] - hi[1]), 0.0)
    return math.hypot(dx, dy) <= disc[2]


@nb.njit(cache=True)
def dubins_occupancy(q, alo, asp, an, aper, beta, speed, dt, omegas, x0, steps, h, delta, max_nodes, max_boxes,
                     scale, res, table, talo, tasp, taper, table_vertices, disc, disc_control, slack):
    """Boxes per level ``0..steps`` (a list of (n_k, 2, 3) arrays) and the number of exact levels. One numba
    kernel for both phases (long: the phases share their buffers and a call per level would cost more than
    the level itself).

    ``q`` (G, nodes, U) and ``alo, asp, an, aper``: the Q grid (:meth:`DubinsHuman._axis_params`);
    ``omegas`` (U,) rad/s; ``x0`` (3,); ``h``, ``delta``: the hypothesis and threshold of ``U^t``;
    ``table`` with ``talo, tasp, taper``: the per-cell table and its axes; ``disc`` (x, y, radius) and
    ``disc_control``: the control also allowed where a box may meet the disc (-1: none)."""
    nu = omegas.shape[0]
    step_len = speed * dt
    log_delta = math.log(delta)
    out = [np.empty((1, 2, 3)) for _ in range(0)]
    first = np.empty((1, 2, 3))
    first[0, 0] = x0
    first[0, 1] = x0
    out.append(first)
    front = x0.reshape(1, 3).copy()
    p = np.empty(nu)
    adm = np.empty(nu, dtype=np.bool_)
    k = 0
    while k < steps and front.shape[0] <= max_nodes:  # exact phase
        n = front.shape[0]
        kids = np.empty((n * nu, 3))
        m = 0
        for i in range(n):
            _interp_goal(q, alo, asp, an, aper, h, front[i, 0], front[i, 1], front[i, 2], p)
            zmax = -np.inf
            for u in range(nu):
                p[u] = beta * p[u]
                zmax = max(zmax, p[u])
            tot = 0.0
            for u in range(nu):
                p[u] = math.exp(p[u] - zmax)
                tot += p[u]
            anyu = False
            pmax = 0.0
            for u in range(nu):
                p[u] /= tot
                adm[u] = p[u] >= delta - 1e-9
                anyu = anyu or adm[u]
                pmax = max(pmax, p[u])
            if not anyu:
                for u in range(nu):
                    adm[u] = p[u] >= pmax - 1e-12
            if disc_control >= 0 and math.hypot(front[i, 0] - disc[0], front[i, 1] - disc[1]) <= disc[2]:
                adm[disc_control] = True
            c, s = math.cos(front[i, 2]), math.sin(front[i, 2])
            for u in range(nu):
                if adm[u]:
                    kids[m, 0] = front[i, 0] + step_len * c
                    kids[m, 1] = front[i, 1] + step_len * s
                    kids[m, 2] = _mod2pi(front[i, 2] + omegas[u] * dt)
                    m += 1
        front = _unique_rows(kids[:m])
        k += 1
        lvl = np.empty((front.shape[0], 2, 3))
        lvl[:, 0] = front
        lvl[:, 1] = front
        out.append(lvl)
    exact_steps = k
    if k == steps:
        return out, exact_steps
    lo, hi = front.copy(), front.copy()
    _normalise(lo, hi)
    lo, hi = _merge(lo, hi, res * scale)
    while lo.shape[0] > max_boxes:
        scale *= 2.0
        lo, hi = _merge(lo, hi, res * scale)
    accg = np.empty(nu)
    dmin = np.empty((nu, nu))
    dmax = np.empty((nu, nu))
    lp_lo = np.empty(nu)
    lp_hi = np.empty(nu)
    ok = np.empty(nu, dtype=np.bool_)
    while k < steps:  # box phase
        n = lo.shape[0]
        masks = np.empty((n, nu), dtype=np.bool_)
        for i in range(n):  # each box's admissible controls
            if _vertices(lo[i], hi[i], res) > table_vertices:
                _cells_any_one(table, talo, tasp, taper, lo[i], hi[i], ok)
            else:
                _allowed_over_box(q, alo, asp, an, aper, beta, h, log_delta, lo[i], hi[i], accg, dmin, dmax,
                                  lp_lo, lp_hi, ok)
            if disc_control >= 0 and _in_disc(lo[i], hi[i], disc):
                ok[disc_control] = True
            masks[i] = ok
        nlo = np.empty((n * nu, 3))
        nhi = np.empty((n * nu, 3))
        m = 0
        for u in range(nu):  # control-major, as the generic code
            w = omegas[u] * dt
            for i in range(n):
                if masks[i, u]:
                    c_lo, c_hi = _interval_cos(lo[i, 2], hi[i, 2])
                    s_lo, s_hi = _interval_cos(lo[i, 2] - 0.5 * math.pi, hi[i, 2] - 0.5 * math.pi)
                    nlo[m, 0] = lo[i, 0] + step_len * c_lo - slack
                    nlo[m, 1] = lo[i, 1] + step_len * s_lo - slack
                    nlo[m, 2] = lo[i, 2] + w - slack
                    nhi[m, 0] = hi[i, 0] + step_len * c_hi + slack
                    nhi[m, 1] = hi[i, 1] + step_len * s_hi + slack
                    nhi[m, 2] = hi[i, 2] + w + slack
                    m += 1
        if m == 0:
            return out, -1 - exact_steps  # no admissible control in any box: the caller raises
        lo, hi = nlo[:m].copy(), nhi[:m].copy()
        _normalise(lo, hi)
        lo, hi = _merge(lo, hi, res * scale)
        while lo.shape[0] > max_boxes:
            scale *= 2.0
            lo, hi = _merge(lo, hi, res * scale)
        lvl = np.empty((lo.shape[0], 2, 3))
        lvl[:, 0] = lo
        lvl[:, 1] = hi
        out.append(lvl)
        k += 1
    return out, exact_steps
