"""The nested chain's QP solved on its scenario tree: a tree-structured Riccati interior point (numba).

The chain QP of :mod:`contingency.multi.rti` stacks every leaf's state in one stage state (6 L numbers) and
factors dense (8 L)-sized stage blocks; but leaves that share a control are one trajectory, and leaves that
do not are coupled only through the states they came from. On the tree the same QP has one node per
(stage k, group of leaves that share controls 0..k), node variables y_j = [x_j (6: a robot state and its
previous control); u_j (2)], and children x_c = A_c x_j + B_c u_j + b_c:

    min  sum_j 1/2 y_j' H_j y_j + q_j' y_j   s.t. the dynamics,  a_i' y_{s(i)} >= b_i,  x_0 = 0 fixed.

The Riccati recursion runs from the last node to the root (children have higher indices): node j's
cost-to-go Q_j = H_j + sum_c [A_c B_c]' P_c [A_c B_c], then its gain and P_j, as in
:func:`contingency.planners.contingency.ocp_qp.solve_stage_qp` (whose interior point, predictor-corrector
and stopping rule this is, on a tree instead of a chain). Work per factorisation: (nodes) x 8^3 instead of
N x (8 L)^3. The products with [A_j B_j] are written for the chain's structure, [[A 0 B], [0 0 E]] (the
robot state follows from the robot state and the control, the previous control is the control), which
:class:`TreeQP` checks on the Jacobian's pattern (against loops over that pattern: 1.92x instead of 1.67x
the chain solver's speed on the same QPs, ``multi_bench.py``'s ``two_human_rti_tree_qp_speedup``).

:class:`TreeQP` maps the chain QP onto the tree for one set of share masks: each chain variable is one
node variable (the leaves of a group share theirs: Hessian and Jacobian entries add up); the block V_l of
a leaf that applies its parent's control is fixed by its regulariser to that control (``dV_l = du + U - V_l``:
exact, it enters nothing else); a group's dynamics rows are its first leaf's (the others' are the same
equations at the same point); the simple bounds of a group are its first leaf's. The solution maps back to
the chain's dw.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from contingency.planners.contingency.ocp_qp import _chol_solve, _modified, _rows, _step_to_boundary

__all__ = ["solve_tree_qp", "TreeQP"]

_MAPS_KEPT = 64  # maps of share masks kept per tree QP (0.3-0.5 ms to build one; ~0.2 MB each)


@njit(cache=True)
def _tree_factor(M, nx, nu, par, Ht, G, Q, P, St, Kf, L):
    """Backward over the nodes: Q_j (accumulated), chol(R~_j) L_j, S~_j, gains K_j, P_j (G[j] = [A_j B_j] of the
    structure :class:`TreeQP` checks: a node state is a robot state and the previous control). False if some
    R~_j is not positive definite."""
    n, nr = nx + nu, nx - nu
    Q[:] = Ht
    T = np.empty((nx, n))
    for j in range(M - 1, -1, -1):
        Qj = Q[j]
        Lj = L[j]
        for c in range(nu):
            for d in range(c + 1):
                acc = Qj[nx + c, nx + d]
                for e in range(d):
                    acc -= Lj[c, e] * Lj[d, e]
                if c == d:
                    floor = 1e-13 * abs(Ht[j, nx + c, nx + c])
                    if not acc > floor:
                        if not floor > 0.0:
                            return False
                        acc = floor
                    Lj[c, c] = np.sqrt(acc)
                else:
                    Lj[c, d] = acc / Lj[d, d]
        Sj, Kj, Pj = St[j], Kf[j], P[j]
        for c in range(nu):
            for i in range(nx):
                Sj[c, i] = Qj[nx + c, i]
                Kj[c, i] = -Sj[c, i]
        for i in range(nx):
            _chol_solve(Lj, Kj, i)
        for i in range(nx):  # P_j = Q_xx + S~'K
            for k in range(i + 1):
                acc = Qj[i, k]
                for c in range(nu):
                    acc += Sj[c, i] * Kj[c, k]
                Pj[i, k] = acc
                Pj[k, i] = acc
        if j == 0:
            continue
        # Q_parent += G' P_j G, G = [A_j B_j] = [[A 0 B], [0 0 E]]: the robot state (the first nr = nx - nu)
        # follows from the robot state and the control, the previous control from the control (E)
        Gj, Qp = G[j], Q[par[j]]
        for r in range(nx):  # W = P_j G over G's non-zero columns (the robot state's, the control's)
            for col in range(nr):
                acc = 0.0
                for q in range(nr):
                    acc += Pj[r, q] * Gj[q, col]
                T[r, col] = acc
            for c in range(nu):
                acc = 0.0
                for q in range(nx):
                    acc += Pj[r, q] * Gj[q, nx + c]
                T[r, nx + c] = acc
        for a in range(nr):  # G'W: the robot state's rows (their G columns: robot-state rows only) ...
            for col in range(a + 1):
                acc = 0.0
                for r in range(nr):
                    acc += Gj[r, a] * T[r, col]
                Qp[a, col] += acc
                if col != a:
                    Qp[col, a] += acc
        for c in range(nu):  # ... and the control's (every row)
            a = nx + c
            for col in range(nr):
                acc = 0.0
                for r in range(nx):
                    acc += Gj[r, a] * T[r, col]
                Qp[a, col] += acc
                Qp[col, a] += acc
            for d in range(c + 1):
                col = nx + d
                acc = 0.0
                for r in range(nx):
                    acc += Gj[r, a] * T[r, col]
                Qp[a, col] += acc
                if d != c:
                    Qp[col, a] += acc
    return True


@njit(cache=True)
def _add_gt_times(Gj, v, out, nx, nu):
    """out += G_j' v for a node's dynamics G_j = [[A 0 B], [0 0 E]] (``_tree_factor``'s structure)."""
    nr = nx - nu
    for col in range(nr):
        acc = 0.0
        for r in range(nr):
            acc += Gj[r, col] * v[r]
        out[col] += acc
    for c in range(nu):
        acc = 0.0
        for r in range(nx):
            acc += Gj[r, nx + c] * v[r]
        out[nx + c] += acc


@njit(cache=True)
def _tree_solve(M, nx, nu, par, gt, G, b, P, St, Kf, L, y, gacc, kff):
    """Vector passes: the minimiser y (M, nx+nu) of the factored problem with gradient gt."""
    gacc[:] = gt
    v = np.empty(nx)
    for j in range(M - 1, -1, -1):
        for c in range(nu):
            kff[j, c] = -gacc[j, nx + c]
        _chol_solve(L[j], kff[j].reshape(nu, 1), 0)
        if j == 0:
            continue
        for i in range(nx):  # p_j = g_x + S~'kff, then v = p_j + P_j b_j into the parent's gradient
            acc = gacc[j, i]
            for c in range(nu):
                acc += St[j, c, i] * kff[j, c]
            gacc[j, i] = acc
        for r in range(nx):
            acc = gacc[j, r]
            for s in range(nx):
                acc += P[j, r, s] * b[j, s]
            v[r] = acc
        _add_gt_times(G[j], v, gacc[par[j]], nx, nu)
    nr = nx - nu
    for j in range(M):
        if j == 0:
            for i in range(nx):
                y[0, i] = 0.0
        else:
            p = par[j]
            for r in range(nx):  # x_j = G_j y_p + b_j (the robot state's columns only for its rows)
                acc = b[j, r]
                if r < nr:
                    for s in range(nr):
                        acc += G[j, r, s] * y[p, s]
                for c in range(nu):
                    acc += G[j, r, nx + c] * y[p, nx + c]
                y[j, r] = acc
        for c in range(nu):
            acc = kff[j, c]
            for i in range(nx):
                acc += Kf[j, c, i] * y[j, i]
            y[j, nx + c] = acc


@njit(cache=True)
def _tree_dual_residual(M, nx, nu, par, H, q, G, y, lam, istage, iptr, icol, ival):
    """max |d L / d u_j| (costates from a backward pass over the nodes)."""
    n = nx + nu
    acc = np.empty((M, n))
    for j in range(M):
        for i in range(n):
            s = q[j, i]
            for k in range(n):
                s += H[j, i, k] * y[j, k]
            acc[j, i] = s
    for i in range(istage.shape[0]):
        s = istage[i]
        for e in range(iptr[i], iptr[i + 1]):
            acc[s, icol[e]] -= lam[i] * ival[e]
    worst = 0.0
    for j in range(M - 1, -1, -1):
        for c in range(nu):
            worst = max(worst, abs(acc[j, nx + c]))
        if j == 0:
            continue
        _add_gt_times(G[j], acc[j], acc[par[j]], nx, nu)  # pi_j = acc[j, :nx] (its children already added)
    return worst


@njit(cache=True)
def _tree_direction(M, nx, nu, par, gt, G, b, P, St, Kf, L, y, yn, dy, t, lam, rc, r, istage, iptr, icol, ival,
                    zero, dt, dlam, gacc, kff):
    _tree_solve(M, nx, nu, par, gt, G, b, P, St, Kf, L, yn, gacc, kff)
    for j in range(M):
        for i in range(nx + nu):
            dy[j, i] = yn[j, i] - y[j, i]
    _rows(dy, istage, iptr, icol, ival, zero, dt)
    for i in range(t.shape[0]):
        dt[i] += r[i] - t[i]
        dlam[i] = -(rc[i] + lam[i] * dt[i]) / t[i]


@njit(cache=True)
def solve_tree_qp(M, nx, nu, par, H, q, G, b, istage, iptr, icol, ival, ibnd, tol, iter_max, y, mu0=0.1):
    """Solve the tree QP (module docstring) into y (M, nx+nu); (status, iterations, mu) with the status codes
    and stopping rule of :func:`~contingency.planners.contingency.ocp_qp.solve_stage_qp` (node j's parent:
    ``par[j] < j``; x_j = G[j] y_par(j) + b[j], G[j] = [A_j B_j] = [[A 0 B], [0 0 E]]: the dynamics into node j,
    the first nx - nu states a robot state, the last nu the previous control). A numba kernel: the interior point's loop
    written out, as there."""
    n = nx + nu
    m = istage.shape[0]
    Ht, gt, Q = np.empty_like(H), np.empty_like(q), np.empty_like(H)
    P, St, Kf = np.empty((M, nx, nx)), np.empty((M, nu, nx)), np.empty((M, nu, nx))
    L = np.zeros((M, nu, nu))
    yn, dy, gacc, kff = np.empty_like(y), np.empty_like(y), np.empty_like(q), np.empty((M, nu))
    r, t, lam, dt, dlam, rc = np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    zero = np.zeros(m)
    y[:] = 0.0
    _rows(y, istage, iptr, icol, ival, ibnd, r)
    s0 = np.sqrt(mu0)
    for i in range(m):
        t[i] = max(r[i], s0)
        lam[i] = mu0 / t[i]
    qscale = 1.0
    for j in range(M):
        for i in range(n):
            qscale = max(qscale, abs(q[j, i]))
    mu = 0.0
    for i in range(m):
        mu += t[i] * lam[i]
    mu /= max(m, 1)
    stalled = 0
    for it in range(1, iter_max + 1):
        for i in range(m):  # predictor
            rc[i] = t[i] * lam[i]
        _modified(M - 1, nx, nu, H, q, t, lam, rc, istage, iptr, icol, ival, ibnd, Ht, gt, True)
        if not _tree_factor(M, nx, nu, par, Ht, G, Q, P, St, Kf, L):
            return 2, it, mu
        _tree_direction(M, nx, nu, par, gt, G, b, P, St, Kf, L, y, yn, dy, t, lam, rc, r, istage, iptr, icol, ival,
                        zero, dt, dlam, gacc, kff)
        a = _step_to_boundary(t, dt, lam, dlam)
        mu_aff = 0.0
        for i in range(m):
            mu_aff += (t[i] + a * dt[i]) * (lam[i] + a * dlam[i])
        mu_aff /= max(m, 1)
        sigma = (mu_aff / mu) ** 3 if mu > 0 else 0.0
        for i in range(m):  # corrector
            rc[i] = t[i] * lam[i] + dt[i] * dlam[i] - sigma * mu
        _modified(M - 1, nx, nu, H, q, t, lam, rc, istage, iptr, icol, ival, ibnd, Ht, gt, False)
        _tree_direction(M, nx, nu, par, gt, G, b, P, St, Kf, L, y, yn, dy, t, lam, rc, r, istage, iptr, icol, ival,
                        zero, dt, dlam, gacc, kff)
        a = min(1.0, 0.995 * _step_to_boundary(t, dt, lam, dlam))
        stalled = stalled + 1 if a < 1e-2 else 0
        if stalled >= 5:
            return 4, it, mu
        for j in range(M):
            for i in range(n):
                y[j, i] += a * dy[j, i]
        for i in range(m):
            t[i] += a * dt[i]
            lam[i] += a * dlam[i]
        _rows(y, istage, iptr, icol, ival, ibnd, r)
        rp = 0.0
        mu = 0.0
        for i in range(m):
            rp = max(rp, abs(r[i] - t[i]))
            mu += t[i] * lam[i]
        mu /= max(m, 1)
        if not (np.isfinite(mu) and np.isfinite(rp)):
            return 3, it, mu
        if mu <= 10 * tol and rp <= tol:
            dual = _tree_dual_residual(M, nx, nu, par, H, q, G, y, lam, istage, iptr, icol, ival)
            if dual <= 1e4 * tol * qscale:
                return 0, it, mu
    return 1, iter_max, mu


class TreeQP:
    """The QP of a nested chain (:class:`~contingency.multi.rti.NestedChainQP`) solved on its scenario tree
    (module docstring): ``solve(H, grad, A, lba, uba, lbx, ubx, w, masks)`` with the chain's nonzero vectors
    and bounds relative to ``w`` (as the chain's ``direction`` builds them) -> (dw, status, iterations). The
    map of one set of share masks is built once and kept."""

    def __init__(self, chain, tol: float = 1e-8, iter_max: int = 50, mu0: float = 0.1) -> None:
        self.chain, self.tol, self.iter_max, self.mu0 = chain, tol, iter_max, mu0
        self.nx, self.nu = 6, 2
        self.hr, self.hc = (np.array(v, dtype=np.int64) for v in chain.h_sp.get_triplet())
        self.ar, self.ac = (np.array(v, dtype=np.int64) for v in chain.a_sp.get_triplet())
        self.rows = chain._row_stages()
        self._maps: dict[bytes, dict] = {}
        self._ineq: dict | None = None
        self._chain_index()

    # ------------------------------------------------------------------ the map of one set of masks
    def _chain_index(self) -> None:
        """Per chain variable: stage k, whether a c entry, leaf l, local index in a node (0-5 state, 6-7 control);
        the gap rows' first index per stage; the leaves' control blocks."""
        ch = self.chain
        N, L, st = ch.N, ch.K, ch.stage
        i = np.arange(ch.n_w)
        k = np.minimum(i // st, N)
        o = i - k * st
        is_c = o >= ch.nz
        oz = np.where(is_c, 0, o)
        oc = np.where(is_c, o - ch.nz, 0)
        self.k = k
        self.is_c = is_c
        self.leaf = np.where(is_c, oc // 2, np.where(oz < 4 * L, oz // 4, (oz - 4 * L) // 2))
        self.local = np.where(is_c, self.nx + oc % 2, np.where(oz < 4 * L, oz % 4, 4 + (oz - 4 * L) % 2))
        rk, rkind = self.rows[:, 0], self.rows[:, 1]
        self.gap0 = np.array([np.flatnonzero((rk == kk) & (rkind == 0))[0] for kk in range(N)], dtype=np.int64)
        self.ix_u = np.stack(ch.ix_U)  # (L, 2, N)
        self.zloc = np.array([np.r_[4 * t + np.arange(4), 4 * L + 2 * t + np.arange(2)] for t in range(L)])

    def _map(self, masks: np.ndarray) -> dict:
        key = masks.tobytes()
        if key in self._maps:
            return self._maps[key]
        ch, nx, nu = self.chain, self.nx, self.nu
        n, N, L = nx + nu, ch.N, ch.K
        top = np.empty((N + 1, L), dtype=np.int64)
        for l in range(L):  # parents come first
            top[:N, l] = l if l == 0 else np.where(masks[l] == 0, l, top[:N, ch.parents[l]])
        top[N] = top[N - 1]
        present = np.zeros((N + 1, L), dtype=bool)
        present[np.arange(N + 1)[:, None], top] = True
        ks, ts = np.nonzero(present)  # the nodes, stage by stage (children after their parents)
        M = len(ks)
        id_of = np.full((N + 1, L), -1, dtype=np.int64)
        id_of[ks, ts] = np.arange(M)
        par = np.where(ks > 0, id_of[np.maximum(ks - 1, 0), top[np.maximum(ks - 1, 0), ts]], -1)
        k, leaf, local = self.k, self.leaf, self.local
        node = id_of[k, top[k, leaf]]
        tau = node * n + local
        primary = top[k, leaf] == leaf  # the group's own variable (masked V_l and copies are not)
        shifted = np.flatnonzero(self.is_c & ~primary)
        shift_from = self.ix_u[top[k[shifted], leaf[shifted]], local[shifted] - nx, k[shifted]]
        # Hessian entries within one node (entries across nodes are exact zeros: the masks multiply them)
        hnode = tau[self.hr] // n
        hn = hnode == tau[self.hc] // n
        h_dst = hnode * n * n + (tau[self.hr] % n) * n + tau[self.hc] % n
        # dynamics: node j's rows are its first leaf's gap rows of the stage before
        dn = np.flatnonzero(ks > 0)
        dyn_rows = (self.gap0[ks[dn] - 1][:, None] + self.zloc[ts[dn]]).ravel()
        row_pos = np.full(len(self.rows), -1, dtype=np.int64)
        row_pos[dyn_rows] = np.arange(len(dyn_rows))
        dyn_j = np.repeat(dn, nx)
        e_dyn = np.flatnonzero(row_pos[self.ar] >= 0)
        pr, col = row_pos[self.ar[e_dyn]], tau[self.ac[e_dyn]]
        keep = col // n == par[dyn_j[pr]]  # the entries on the parent node (the -1 on x_j is dropped)
        e_dyn, pr, col = e_dyn[keep], pr[keep], col[keep]
        jj, ri, cl = dyn_j[pr], pr % nx, col % n
        pattern = np.zeros((nx, n), dtype=bool)  # the entries any node's G may have (structural)
        pattern[ri, cl] = True
        nr = nx - nu
        if pattern[:, nr:nx].any() or pattern[nr:nx, :nx].any():  # what the factorisation's products assume
            raise ValueError("TreeQP: the dynamics must take the robot state and the control to the robot state, "
                             "and the control to the previous control")
        out = dict(M=M, par=par, tau=tau, shifted=shifted, shift_from=shift_from, h_keep=np.flatnonzero(hn),
                   h_dst=h_dst[hn], term=np.flatnonzero(ks == N), dyn_rows=dyn_rows,
                   g_src=e_dyn, g_dst=jj * nx * n + ri * n + cl, b_rows_dst=dyn_j * nx + np.tile(np.arange(nx), len(dn)),
                   own=primary & ~((k == 0) & ~self.is_c))
        if len(self._maps) >= _MAPS_KEPT:  # the oldest first (a countdown makes a new set of masks per replan)
            self._maps.pop(next(iter(self._maps)))
        self._maps[key] = out
        return out

    def _rows_of(self, lba: np.ndarray, uba: np.ndarray) -> None:
        """The inequality rows' finite sides (structural: fixed at the first call) and their A entries."""
        ineq = np.flatnonzero(self.rows[:, 1] == 1)
        lo, hi = ineq[np.isfinite(lba[ineq])], ineq[np.isfinite(uba[ineq])]
        order = np.argsort(self.ar, kind="stable")
        starts = np.searchsorted(self.ar[order], np.arange(len(self.rows) + 1))
        R = np.r_[lo, hi]
        cnt = starts[R + 1] - starts[R]
        first = np.cumsum(cnt) - cnt
        idx = np.repeat(starts[R], cnt) + (np.arange(int(cnt.sum())) - np.repeat(first, cnt))
        self._ineq = dict(lo=lo, hi=hi, src=order[idx], first=order[starts[R]], cnt=cnt,
                          sign=np.repeat(np.r_[np.ones(len(lo)), -np.ones(len(hi))], cnt),
                          finite=(np.isfinite(lba), np.isfinite(uba)))

    def _csr(self, mp: dict, lbx: np.ndarray, ubx: np.ndarray) -> dict:
        """One-sided rows on the nodes: every inequality row's finite sides, then the finite simple bounds of
        the groups' own variables (not the fixed z_0)."""
        n, tau, r = self.nx + self.nu, mp["tau"], self._ineq
        blo, bhi = np.flatnonzero(mp["own"] & np.isfinite(lbx)), np.flatnonzero(mp["own"] & np.isfinite(ubx))
        nb = len(blo) + len(bhi)
        return dict(blo=blo, bhi=bhi, n_gen=len(r["src"]),
                    iptr=np.r_[0, np.cumsum(np.r_[r["cnt"], np.ones(nb, dtype=np.int64)])].astype(np.int64),
                    icol=np.r_[tau[self.ac[r["src"]]] % n, tau[blo] % n, tau[bhi] % n].astype(np.int64),
                    istage=np.r_[tau[self.ac[r["first"]]] // n, tau[blo] // n, tau[bhi] // n].astype(np.int64),
                    ival=np.r_[np.zeros(len(r["src"])), np.ones(len(blo)), -np.ones(len(bhi))])

    # ------------------------------------------------------------------ one QP
    def solve(self, H, grad, A, lba, uba, lbx, ubx, w: np.ndarray, masks: np.ndarray):
        """(dw (chain), status, iterations) of the chain QP (see the class docstring)."""
        if self._ineq is None:
            self._rows_of(lba, uba)
        elif not all(np.array_equal(f, np.isfinite(v)) for f, v in zip(self._ineq["finite"], (lba, uba))):
            raise ValueError("TreeQP: which constraint bounds are finite changed between calls")
        mp = self._map(np.ascontiguousarray(masks, dtype=float))
        if "csr" not in mp:
            mp["csr"] = self._csr(mp, lbx, ubx)
        c, r = mp["csr"], self._ineq
        nx, nu, M = self.nx, self.nu, mp["M"]
        n = nx + nu
        s = np.zeros(len(w))
        s[mp["shifted"]] = w[mp["shift_from"]] - w[mp["shifted"]]
        Hs = np.bincount(self.hr, weights=H * s[self.hc], minlength=len(w))
        As = np.bincount(self.ar, weights=A * s[self.ac], minlength=len(lba))
        Ht = np.bincount(mp["h_dst"], weights=H[mp["h_keep"]], minlength=M * n * n).reshape(M, n, n)
        Ht[mp["term"], nx:, nx:] += np.eye(nu)  # terminal nodes: a dummy control, u = 0
        q = np.bincount(mp["tau"], weights=grad + Hs, minlength=M * n).reshape(M, n)
        # entries that land on one node variable add up (a masked leaf's row: its parent's control with
        # coefficient 1, its own block with 0)
        G = np.bincount(mp["g_dst"], weights=A[mp["g_src"]], minlength=M * nx * n).reshape(M, nx, n)
        bt = np.zeros(M * nx)
        bt[mp["b_rows_dst"]] = -lba[mp["dyn_rows"]] + As[mp["dyn_rows"]]  # gap rows: lba = -gap
        ival = c["ival"].copy()
        ival[:c["n_gen"]] = r["sign"] * A[r["src"]]
        ibnd = np.r_[lba[r["lo"]] - As[r["lo"]], -(uba[r["hi"]] - As[r["hi"]]), lbx[c["blo"]], -ubx[c["bhi"]]]
        y = np.zeros((M, n))
        status, iters, _ = solve_tree_qp(M, nx, nu, mp["par"], Ht, q, G, bt.reshape(M, nx), c["istage"], c["iptr"],
                                         c["icol"], ival, ibnd, self.tol, self.iter_max, y, self.mu0)
        return y.ravel()[mp["tau"]] + s, int(status), int(iters)
