"""A stage-wise (optimal-control) QP solver: Mehrotra predictor-corrector interior point with a Riccati
recursion per iteration, in numba. Written for the real-time iterations' chain QP (:mod:`.rti`), where it
replaces HPIPM behind CasADi's ``conic`` (same QP, same answer within the tolerances, several times faster
on these sizes: no per-call interface overhead, and the sparsity of the dynamics Jacobians is used).

The QP over stages k = 0..N, stage variables y_k = [x_k; u_k] (stage N: x_N only), x_0 = 0 fixed:

    min  sum_k 1/2 y_k' H_k y_k + q_k' y_k
    s.t. x_{k+1} = A_k x_k + B_k u_k + b_k             (k < N)
         a_i' y_{s(i)} >= b_i                           (every inequality i: one-sided, on one stage s(i))

Each Newton step solves for the next iterate directly (a QP's KKT system is linear): with slacks t and
multipliers lam of the inequalities and D = lam / t, the iterate minimises 1/2 y'(H + sum D_i a_i a_i')y +
(q - sum a_i (D_i (t_i + b_i) + lam_i - rc_i / t_i))'y under the dynamics, by one backward Riccati
factorisation (shared by the predictor and the corrector) and two backward/forward vector passes.
Convergence: complementarity mu, the inequalities' residual and the stationarity residual of the controls
(the costates from a backward pass) below ``tol``.

Inequalities come as one sparse row each over their stage's local variables (CSR: ``iptr``, ``icol``,
``ival``); A_k's structural pattern (the same for every stage) as CSC (``acp``, ``arow``).

Robustness: on a few QPs in a thousand (random stage QPs of the tests' family; which ones depends on the
CPU's floating point) the interior point stalls at a degenerate vertex or hits its
iteration limit (status 1-3), or stalls at the boundary of a feasible QP and calls it infeasible (status
4; a few in ten thousand). :class:`StageQP` then solves the same QP again with HPIPM's robust mode through
CasADi's ``conic`` (``stats()["fallback"]``), so a caller sees a failure only where both fail (status 4
stays where HPIPM agrees that the QP is infeasible).
"""
from __future__ import annotations

import casadi as ca
import numpy as np
from numba import njit

__all__ = ["solve_stage_qp"]


@njit(cache=True)
def _chol_solve(L, X, j):
    """Column j of X <- (L L')^{-1} X[:, j] in place: forward, then back substitution with the lower
    Cholesky factor L."""
    n = L.shape[0]
    for c in range(n):
        acc = X[c, j]
        for e in range(c):
            acc -= L[c, e] * X[e, j]
        X[c, j] = acc / L[c, c]
    for c in range(n - 1, -1, -1):
        acc = X[c, j]
        for e in range(c + 1, n):
            acc -= L[e, c] * X[e, j]
        X[c, j] = acc / L[c, c]


@njit(cache=True)
def _pattern_t_times(M, cp, rows, P, out):
    """out[i, :] = sum_r M[r, i] P[r, :] (= M'P), over the column pattern of M (column i's rows:
    ``rows[cp[i]:cp[i+1]]``); out (n_cols, P's columns)."""
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = 0.0
        for e in range(cp[i], cp[i + 1]):
            r = rows[e]
            a = M[r, i]
            for j in range(out.shape[1]):
                out[i, j] += a * P[r, j]


@njit(cache=True)
def _riccati_factor(N, nx, nu, Ht, A, acp, arow, B, bcp, brow, P, St, Kf, L):
    """Backward factorisation: P_k (N+1, nx, nx), S~_k (N, nu, nx), gains K_k (N, nu, nx), chol(R~_k) L_k.
    A_k and B_k are used through their (stage-independent) sparsity patterns, P_k is symmetric. Returns
    False if some R~_k is not positive definite. (A numba kernel with its small matrix products written
    out as loops over the patterns: longer than one screen, one pass per product.)"""
    W = np.empty((nx, nx))  # A'P
    PBt = np.empty((nu, nx))  # (P B)'
    for i in range(nx):
        for j in range(nx):
            P[N, i, j] = Ht[N, i, j]
    for k in range(N - 1, -1, -1):
        Pn = P[k + 1]
        Ak = A[k]
        Bk = B[k]
        _pattern_t_times(Ak, acp, arow, Pn, W)  # W = A'P
        _pattern_t_times(Bk, bcp, brow, Pn, PBt)  # PBt = B'P = (P B)'
        Pk = P[k]
        for i in range(nx):  # Q~ = Q + (A'P) A (symmetric: the lower triangle)
            for j in range(i + 1):
                acc = Ht[k, i, j]
                for e in range(acp[j], acp[j + 1]):
                    acc += W[i, arow[e]] * Ak[arow[e], j]
                Pk[i, j] = acc
        Sk = St[k]
        for c in range(nu):  # S~ = S + (PB)' A
            for j in range(nx):
                acc = Ht[k, nx + c, j]
                for e in range(acp[j], acp[j + 1]):
                    acc += PBt[c, arow[e]] * Ak[arow[e], j]
                Sk[c, j] = acc
        Lk = L[k]
        for c in range(nu):  # R~ = R + B'(PB) (lower triangle), then its Cholesky factor in place
            for d in range(c + 1):
                acc = Ht[k, nx + c, nx + d]
                for e in range(bcp[c], bcp[c + 1]):
                    acc += Bk[brow[e], c] * PBt[d, brow[e]]
                Lk[c, d] = acc
        for c in range(nu):
            for d in range(c + 1):
                acc = Lk[c, d]
                for e in range(d):
                    acc -= Lk[c, e] * Lk[d, e]
                if c == d:
                    floor = 1e-13 * abs(Ht[k, nx + c, nx + c])  # lost to rounding (R~ >= R > 0 in exact arithmetic)
                    if not acc > floor:
                        if not floor > 0.0:
                            return False
                        acc = floor
                    Lk[c, c] = np.sqrt(acc)
                else:
                    Lk[c, d] = acc / Lk[d, d]
        Kk = Kf[k]
        for j in range(nx):  # K = -R~^{-1} S~ (column by column)
            for c in range(nu):
                Kk[c, j] = -Sk[c, j]
            _chol_solve(Lk, Kk, j)
        for c in range(nu):  # P_k = Q~ + S~'K (lower triangle), then mirrored
            for i in range(nx):
                s_ci = Sk[c, i]
                for j in range(i + 1):
                    Pk[i, j] += s_ci * Kk[c, j]
        for i in range(nx):
            for j in range(i + 1, nx):
                Pk[i, j] = Pk[j, i]
    return True


@njit(cache=True)
def _riccati_solve(N, nx, nu, gt, A, acp, arow, B, bcp, brow, b, P, St, Kf, L, y):
    """Vector passes: the minimiser y (N+1, nx+nu) of the factored problem with gradient gt."""
    p = np.empty(nx)
    v = np.empty(nx)
    kff = np.empty((N, nu))
    for i in range(nx):
        p[i] = gt[N, i]
    for k in range(N - 1, -1, -1):
        Pn = P[k + 1]
        for r in range(nx):  # v = p + P b
            acc = p[r]
            for s in range(nx):
                acc += Pn[r, s] * b[k, s]
            v[r] = acc
        Lk = L[k]
        for c in range(nu):  # kff = -R~^{-1} (r + B'v)
            acc = gt[k, nx + c]
            for e in range(bcp[c], bcp[c + 1]):
                acc += B[k, brow[e], c] * v[brow[e]]
            kff[k, c] = -acc
        _chol_solve(Lk, kff[k].reshape(nu, 1), 0)
        for i in range(nx):  # p_k = q + A'v + S~'kff
            acc = gt[k, i]
            for e in range(acp[i], acp[i + 1]):
                acc += A[k, arow[e], i] * v[arow[e]]
            for c in range(nu):
                acc += St[k, c, i] * kff[k, c]
            p[i] = acc
    for i in range(nx):
        y[0, i] = 0.0
    for k in range(N):
        for c in range(nu):
            acc = kff[k, c]
            for j in range(nx):
                acc += Kf[k, c, j] * y[k, j]
            y[k, nx + c] = acc
        for r in range(nx):
            y[k + 1, r] = b[k, r]
        for c in range(nu):
            a = y[k, nx + c]
            for e in range(bcp[c], bcp[c + 1]):
                y[k + 1, brow[e]] += B[k, brow[e], c] * a
        for j in range(nx):
            a = y[k, j]
            if a != 0.0:
                for e in range(acp[j], acp[j + 1]):
                    y[k + 1, arow[e]] += A[k, arow[e], j] * a
    for c in range(nu):
        y[N, nx + c] = 0.0


@njit(cache=True)
def _rows(y, istage, iptr, icol, ival, ibnd, out):
    """out_i = a_i' y_{s(i)} - b_i."""
    for i in range(istage.shape[0]):
        acc = -ibnd[i]
        s = istage[i]
        for e in range(iptr[i], iptr[i + 1]):
            acc += ival[e] * y[s, icol[e]]
        out[i] = acc


@njit(cache=True)
def _step_to_boundary(t, dt, lam, dlam):
    """Largest alpha in (0, 1] with t + alpha dt >= 0 and lam + alpha dlam >= 0."""
    a = 1.0
    for i in range(t.shape[0]):
        if dt[i] < 0.0:
            a = min(a, -t[i] / dt[i])
        if dlam[i] < 0.0:
            a = min(a, -lam[i] / dlam[i])
    return a


@njit(cache=True)
def _dual_residual(N, nx, nu, H, q, A, acp, arow, B, bcp, brow, y, lam, istage, iptr, icol, ival):
    """max |d L / d u_k| (costates from a backward pass): the stationarity residual of the controls."""
    n = nx + nu
    grad = np.empty((N + 1, n))
    for k in range(N + 1):
        m = nx if k == N else n
        for i in range(m):
            acc = q[k, i]
            for j in range(m):
                acc += H[k, i, j] * y[k, j]
            grad[k, i] = acc
    for i in range(istage.shape[0]):
        s = istage[i]
        for e in range(iptr[i], iptr[i + 1]):
            grad[s, icol[e]] -= lam[i] * ival[e]
    pi = np.zeros(nx)
    pn = np.empty(nx)
    worst = 0.0
    for k in range(N - 1, -1, -1):
        for i in range(nx):  # pi_k = grad_{k+1, x} + A_{k+1}' pi_{k+1}
            acc = grad[k + 1, i]
            if k + 1 < N:
                for e in range(acp[i], acp[i + 1]):
                    acc += A[k + 1, arow[e], i] * pi[arow[e]]
            pn[i] = acc
        for i in range(nx):
            pi[i] = pn[i]
        for c in range(nu):
            acc = grad[k, nx + c]
            for e in range(bcp[c], bcp[c + 1]):
                acc += B[k, brow[e], c] * pi[brow[e]]
            worst = max(worst, abs(acc))
    return worst


@njit(cache=True)
def _modified(N, nx, nu, H, q, t, lam, rc, istage, iptr, icol, ival, ibnd, Ht, gt, hessian):
    """H~ = H + sum D_i a_i a_i' (if ``hessian``) and g~ = q - sum a_i (D_i (t_i + b_i) + lam_i - rc_i/t_i)."""
    if hessian:
        Ht[:] = H
    gt[:] = q
    for i in range(istage.shape[0]):
        s = istage[i]
        d = lam[i] / t[i]
        c = -(d * (t[i] + ibnd[i]) + lam[i] - rc[i] / t[i])
        for e in range(iptr[i], iptr[i + 1]):
            ce = icol[e]
            ve = ival[e]
            gt[s, ce] += c * ve
            if hessian:
                for f in range(iptr[i], iptr[i + 1]):
                    Ht[s, ce, icol[f]] += d * ve * ival[f]


@njit(cache=True)
def _newton_direction(N, nx, nu, gt, A, acp, arow, B, bcp, brow, b, P, St, Kf, L, y, yn, dy, t, lam, rc, r,
                      istage, iptr, icol, ival, zero, dt, dlam):
    """Direction (dy, dt, dlam) for complementarity target rc, from the factored system: dt from the
    rows of dy plus the current residual r - t (accurate near convergence, where dy is small)."""
    _riccati_solve(N, nx, nu, gt, A, acp, arow, B, bcp, brow, b, P, St, Kf, L, yn)
    for k in range(N + 1):
        for j in range(nx + nu):
            dy[k, j] = yn[k, j] - y[k, j]
    _rows(dy, istage, iptr, icol, ival, zero, dt)
    for i in range(t.shape[0]):
        dt[i] += r[i] - t[i]
        dlam[i] = -(rc[i] + lam[i] * dt[i]) / t[i]


@njit(cache=True)
def solve_stage_qp(N, nx, nu, H, q, A, acp, arow, B, bcp, brow, b, istage, iptr, icol, ival, ibnd, tol, iter_max,
                   y, mu0=0.1):
    """Solve the stage QP (module docstring) into y (N+1, nx+nu). Returns (status, iterations, mu):
    status 0 converged (mu <= 10 tol, every inequality's residual <= tol, the controls' stationarity
    residual <= 1e4 tol max(1, |q|)), 1 iteration limit, 2 a Riccati factorisation failed (not convex
    enough), 3 non-finite iterates, 4 five steps in a row shorter than 0.01 (what a primal infeasible QP
    does: the iterates stall at the boundary while the multipliers grow). (Much tighter stationarity is not reachable in double precision once
    the active rows' slacks are ~1e-10: the multipliers' update then carries lam / t ~ 1e10.)
    A numba kernel: the predictor, the corrector and the update written out in one loop, allocation-free
    per iteration, hence longer than one screen."""
    n = nx + nu
    m = istage.shape[0]
    Ht = np.empty_like(H)
    gt = np.empty_like(q)
    P = np.empty((N + 1, nx, nx))
    St = np.empty((N, nu, nx))
    Kf = np.empty((N, nu, nx))
    L = np.zeros((N, nu, nu))
    yn = np.empty_like(y)
    dy = np.empty_like(y)
    r = np.empty(m)
    t = np.empty(m)
    lam = np.empty(m)
    dt = np.empty(m)
    dlam = np.empty(m)
    rc = np.empty(m)
    zero = np.zeros(m)
    y[:] = 0.0
    _rows(y, istage, iptr, icol, ival, ibnd, r)
    s0 = np.sqrt(mu0)
    for i in range(m):
        t[i] = max(r[i], s0)
        lam[i] = mu0 / t[i]
    qscale = 1.0
    for k in range(N + 1):
        for j in range(n):
            qscale = max(qscale, abs(q[k, j]))
    mu = 0.0
    for i in range(m):
        mu += t[i] * lam[i]
    mu /= max(m, 1)
    stalled = 0
    for it in range(1, iter_max + 1):
        for i in range(m):  # predictor (affine scaling)
            rc[i] = t[i] * lam[i]
        _modified(N, nx, nu, H, q, t, lam, rc, istage, iptr, icol, ival, ibnd, Ht, gt, True)
        if not _riccati_factor(N, nx, nu, Ht, A, acp, arow, B, bcp, brow, P, St, Kf, L):
            return 2, it, mu
        _newton_direction(N, nx, nu, gt, A, acp, arow, B, bcp, brow, b, P, St, Kf, L, y, yn, dy, t, lam, rc, r,
                          istage, iptr, icol, ival, zero, dt, dlam)
        a = _step_to_boundary(t, dt, lam, dlam)
        mu_aff = 0.0
        for i in range(m):
            mu_aff += (t[i] + a * dt[i]) * (lam[i] + a * dlam[i])
        mu_aff /= max(m, 1)
        sigma = (mu_aff / mu) ** 3 if mu > 0 else 0.0
        for i in range(m):  # corrector (same factorisation)
            rc[i] = t[i] * lam[i] + dt[i] * dlam[i] - sigma * mu
        _modified(N, nx, nu, H, q, t, lam, rc, istage, iptr, icol, ival, ibnd, Ht, gt, False)
        _newton_direction(N, nx, nu, gt, A, acp, arow, B, bcp, brow, b, P, St, Kf, L, y, yn, dy, t, lam, rc, r,
                          istage, iptr, icol, ival, zero, dt, dlam)
        a = min(1.0, 0.995 * _step_to_boundary(t, dt, lam, dlam))
        stalled = stalled + 1 if a < 1e-2 else 0
        if stalled >= 5:  # a primal infeasible QP: the steps stall at the boundary, the multipliers grow
            return 4, it, mu
        for k in range(N + 1):
            for j in range(n):
                y[k, j] += a * dy[k, j]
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
        if mu <= 10 * tol and rp <= tol:  # complementarity, then stationarity (relative to the gradient)
            dual = _dual_residual(N, nx, nu, H, q, A, acp, arow, B, bcp, brow, y, lam, istage, iptr, icol, ival)
            if dual <= 1e4 * tol * qscale:
                return 0, it, mu
    return 1, iter_max, mu


def _csc(pattern: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Column pointers and row indices of a boolean sparsity pattern."""
    ptr = np.r_[0, np.cumsum(pattern.sum(axis=0))].astype(np.int64)
    rows = [np.flatnonzero(pattern[:, j]) for j in range(pattern.shape[1])]
    return ptr, (np.concatenate(rows) if rows else np.zeros(0)).astype(np.int64)


_WARM = [False]


def _warm_up() -> None:
    """Compile (or load from numba's cache) the solver once per process on a 1-stage QP with the argument
    types StageQP passes, so that the first real-time plan does not pay for it."""
    if _WARM[0]:
        return
    i64 = np.int64
    y = np.zeros((2, 2))
    solve_stage_qp(1, 1, 1, np.eye(2)[None].repeat(2, axis=0).copy(), np.zeros((2, 2)), np.ones((1, 1, 1)),
                   np.array([0, 1], i64), np.array([0], i64), np.ones((1, 1, 1)), np.array([0, 1], i64),
                   np.array([0], i64), np.zeros((1, 1)), np.array([0], i64), np.array([0, 1], i64),
                   np.array([1], i64), np.ones(1), np.array([-1.0]), 1e-8, 5, y, 0.1)
    _WARM[0] = True


class StageQP:
    """The chain QP of :mod:`.rti` (CasADi sparsities of its Hessian and constraint Jacobian, w laid out as
    [z_0, c_0, z_1, c_1, ..., z_N]) mapped onto :func:`solve_stage_qp`; called like a CasADi ``conic``
    through its buffer: ``qp(H, g, A, lba, uba, lbx, ubx) -> [x]`` with nonzero vectors, then ``stats()``.

    rows: per constraint row of A, (stage k, 0 = dynamics gap of stage k / 1 = stage k's inequality row).
    lbw, ubw: the chain's simple bounds (which are finite is structural); z_0 is fixed (x_0 = 0).
    """

    def __init__(self, h_sp, a_sp, N: int, nx: int, nu: int, rows: np.ndarray, lbw: np.ndarray,
                 ubw: np.ndarray, tol: float = 1e-8, iter_max: int = 50, mu0: float = 0.1,
                 fallback: bool = True) -> None:
        self.N, self.nx, self.nu, self.n = N, nx, nu, nx + nu
        self.tol, self.iter_max, self.mu0 = tol, iter_max, mu0
        self.h_sp, self.a_sp, self.rows = h_sp, a_sp, np.asarray(rows)
        self.fallback = fallback
        self._hpipm = None  # built on the first failure
        self.fallbacks = 0  # QPs the interior point failed and HPIPM solved
        self.failures = 0  # QPs both failed (infeasibility verdicts not counted)
        n, stage = self.n, self.n
        n_w = N * stage + nx
        self.n_w = n_w
        kw, jw = np.minimum(np.arange(n_w) // stage, N), np.arange(n_w) - np.minimum(np.arange(n_w) // stage, N) * stage
        self.q_dst = kw * n + jw
        hr, hc = (np.array(v, dtype=np.int64) for v in h_sp.get_triplet())
        if np.any(kw[hr] != kw[hc]):
            raise ValueError("StageQP: the Hessian couples stages")
        self.h_dst = kw[hr] * n * n + jw[hr] * n + jw[hc]
        self._dynamics_and_rows(a_sp, rows, kw, jw)
        self._boxes(lbw, ubw, kw, jw)
        self.H = np.zeros((N + 1, n, n))
        self.q = np.zeros((N + 1, n))
        self.A = np.zeros((N, nx, nx))
        self.B = np.zeros((N, nx, nu))
        self.b = np.zeros((N, nx))
        self.y = np.zeros((N + 1, n))
        self._stats = {"success": False, "iter_count": 0}
        _warm_up()

    def _dynamics_and_rows(self, a_sp, rows: np.ndarray, kw: np.ndarray, jw: np.ndarray) -> None:
        """Gather maps of A's nonzeros: dynamics (A_k: CSC pattern, B_k), the -I of z_{k+1}, the rows."""
        N, nx, nu = self.N, self.nx, self.nu
        ar, ac = (np.array(v, dtype=np.int64) for v in a_sp.get_triplet())
        rk, rkind = rows[:, 0], rows[:, 1]
        local = np.zeros(len(rows), dtype=np.int64)  # row index within its stage's gap block / inequality block
        for k in range(N + 1):
            for kind in (0, 1):
                sel = np.flatnonzero((rk == k) & (rkind == kind))
                local[sel] = np.arange(len(sel))
        self._row_stage_of = rk.astype(np.int64)
        gap = rkind[ar] == 0
        k_r, k_c = rk[ar], kw[ac]
        same, nxt = gap & (k_c == k_r), gap & (k_c == k_r + 1)
        if np.any(gap & ~same & ~nxt) or np.any(~gap & (k_c != k_r)) or np.any(~gap & (jw[ac] >= nx)):
            raise ValueError("StageQP: the constraint Jacobian is not stage-wise")
        if np.any(nxt & (jw[ac] != local[ar])):
            raise ValueError("StageQP: a dynamics row does not define one next state")
        ia, ib = same & (jw[ac] < nx), same & (jw[ac] >= nx)
        self.a_src, self.a_dst = np.flatnonzero(ia), k_r[ia] * nx * nx + local[ar[ia]] * nx + jw[ac[ia]]
        self.b_src, self.b_dst = np.flatnonzero(ib), k_r[ib] * nx * nu + local[ar[ib]] * nu + (jw[ac[ib]] - nx)
        self.next_src = np.flatnonzero(nxt)
        pattern = np.zeros((nx, nx), dtype=bool)
        pattern[local[ar[ia]], jw[ac[ia]]] = True
        self.acp, self.arow = _csc(pattern)
        bpat = np.zeros((nx, nu), dtype=bool)
        bpat[local[ar[ib]], jw[ac[ib]] - nx] = True
        self.bcp, self.brow = _csc(bpat)
        gap_rows = np.flatnonzero(rkind == 0)
        self.b_rows = gap_rows
        self.b_rows_dst = rk[gap_rows] * nx + local[gap_rows]
        self.ineq_rows = np.flatnonzero(rkind == 1)
        self._row_entries = [np.flatnonzero((~gap) & (ar == r)) for r in self.ineq_rows]
        self._row_cols = [jw[ac[e]] for e in self._row_entries]

    def _boxes(self, lbw: np.ndarray, ubw: np.ndarray, kw: np.ndarray, jw: np.ndarray) -> None:
        """The simple bounds that are finite (not on z_0) as one-sided rows; stored for the CSR build."""
        free = ~((kw == 0) & (jw < self.nx))
        self.box_lo = np.flatnonzero(free & np.isfinite(lbw))
        self.box_hi = np.flatnonzero(free & np.isfinite(ubw))
        self.kw, self.jw = kw, jw
        self._csr_lower: np.ndarray | None = None  # built on the first call (which rows have finite bounds)

    def _build_csr(self, lba: np.ndarray, uba: np.ndarray) -> None:
        """CSR of every one-sided inequality: the rows' finite sides (structural: fixed at the first call),
        then the boxes."""
        lo = self.ineq_rows[np.isfinite(lba[self.ineq_rows])]
        hi = self.ineq_rows[np.isfinite(uba[self.ineq_rows])]
        pos = {r: i for i, r in enumerate(self.ineq_rows)}
        cols, src, sign = [], [], []
        for rows_, s in ((lo, 1.0), (hi, -1.0)):
            for r in rows_:
                e = self._row_entries[pos[r]]
                cols.append(self._row_cols[pos[r]])
                src.append(e)
                sign.append(np.full(len(e), s))
        self.lo_rows, self.hi_rows = lo, hi
        n_gen = len(lo) + len(hi)
        lens = [len(c) for c in cols] + [1] * (len(self.box_lo) + len(self.box_hi))
        self.iptr = np.r_[0, np.cumsum(lens)].astype(np.int64)
        self.istage = np.r_[self._rows_stage(lo), self._rows_stage(hi), self.kw[self.box_lo],
                            self.kw[self.box_hi]].astype(np.int64)
        self.icol = np.concatenate(cols + [self.jw[self.box_lo], self.jw[self.box_hi]]).astype(np.int64)
        self.val_src = np.concatenate(src).astype(np.int64) if src else np.zeros(0, np.int64)
        self.val_sign = np.concatenate(sign) if sign else np.zeros(0)
        self.n_gen_nnz = int(self.iptr[n_gen])
        self.ival = np.r_[np.zeros(self.n_gen_nnz), np.ones(len(self.box_lo)), -np.ones(len(self.box_hi))]
        self.ibnd = np.zeros(len(self.istage))
        self._csr_lower = np.r_[np.isfinite(lba), np.isfinite(uba)]

    def _rows_stage(self, rows_: np.ndarray) -> np.ndarray:
        return self._row_stage_of[rows_]

    def __call__(self, H, g, A, lba, uba, lbx, ubx) -> list[np.ndarray]:
        if self._csr_lower is None:
            self._build_csr(lba, uba)
        elif not np.array_equal(self._csr_lower, np.r_[np.isfinite(lba), np.isfinite(uba)]):
            raise ValueError("StageQP: which constraint bounds are finite changed between calls")
        if np.any(A[self.next_src] != -1.0):
            raise ValueError("StageQP: a dynamics row's next-state coefficient is not -1")
        self.H.ravel()[self.h_dst] = H
        self.q.ravel()[self.q_dst] = g
        self.A.ravel()[self.a_dst] = A[self.a_src]
        self.B.ravel()[self.b_dst] = A[self.b_src]
        self.b.ravel()[self.b_rows_dst] = -lba[self.b_rows]  # gap rows: lba = -gap
        self.ival[:self.n_gen_nnz] = self.val_sign * A[self.val_src]
        nl, nh = len(self.lo_rows), len(self.hi_rows)
        nbl = len(self.box_lo)
        self.ibnd[:nl] = lba[self.lo_rows]
        self.ibnd[nl:nl + nh] = -uba[self.hi_rows]
        self.ibnd[nl + nh:nl + nh + nbl] = lbx[self.box_lo]
        self.ibnd[nl + nh + nbl:] = -ubx[self.box_hi]
        status, iters, _ = solve_stage_qp(self.N, self.nx, self.nu, self.H, self.q, self.A, self.acp, self.arow,
                                          self.B, self.bcp, self.brow, self.b, self.istage, self.iptr, self.icol, self.ival, self.ibnd,
                                          self.tol, self.iter_max, self.y, self.mu0)
        self._stats = {"success": status == 0, "iter_count": int(iters), "status": int(status), "fallback": False}
        x = self.y.ravel()[self.q_dst].copy()
        if status in (1, 2, 3, 4):
            if self.fallback and self._hpipm_order():
                x = self._solve_hpipm(H, g, A, lba, uba, lbx, ubx, status, int(iters))
            elif status != 4:
                self.failures += 1
        return [x]

    def _hpipm_order(self) -> bool:
        """Whether the rows come in HPIPM's stage order: per stage k, its dynamics gap rows (k < N), then its
        inequality rows (k >= 1)."""
        want = []
        for k in range(self.N + 1):
            if k < self.N:
                want += [(k, 0)] * self.nx
            if k >= 1:
                want += [(k, 1)] * int(np.sum((self.rows[:, 0] == k) & (self.rows[:, 1] == 1)))
        return len(want) == len(self.rows) and bool(np.array_equal(np.array(want).reshape(-1, 2), self.rows))

    def _solve_hpipm(self, H, g, A, lba, uba, lbx, ubx, status: int, iters: int) -> np.ndarray:
        """The same QP by HPIPM (robust mode, infinite bounds as +-1e4) through CasADi's ``conic``."""
        if self._hpipm is None:
            ng = [int(np.sum((self.rows[:, 0] == k) & (self.rows[:, 1] == 1))) for k in range(self.N + 1)]
            self._hpipm = ca.conic("stage_qp_fallback", "hpipm", {"h": self.h_sp, "a": self.a_sp},
                                   {"error_on_fail": False, "print_time": False, "N": self.N,
                                    "nx": [self.nx] * (self.N + 1), "nu": [self.nu] * self.N + [0], "ng": ng,
                                    "inf": 1e4, "hpipm": {"mode": "robust", "iter_max": 200}})
        try:
            res = self._hpipm(h=ca.DM(self.h_sp, H), g=g, a=ca.DM(self.a_sp, A), lba=lba, uba=uba, lbx=lbx, ubx=ubx)
            hst = self._hpipm.stats()
            x = np.array(res["x"]).ravel()
        except RuntimeError:  # CasADi refuses an ill-posed QP (a lower bound above its upper bound)
            hst, x = {}, self.y.ravel()[self.q_dst].copy()
        ok = bool(hst.get("success", False)) and bool(np.all(np.isfinite(x)))
        self.fallbacks += int(ok)
        self.failures += int(not ok and status != 4)  # both find it infeasible: a verdict, not a failure
        self._stats = {"success": ok, "iter_count": iters + int(hst.get("iter_count", 0)),
                       "status": 0 if ok else status, "fallback": True, "ipm_status": status}
        return x

    def stats(self) -> dict:
        return self._stats
