"""Real-time iterations (``ContingencyConfig.solver = "rti"``): the contingency tree as a stage-wise chain,
solved by Gauss-Newton SQP steps whose QPs go to a structure-exploiting solver: ``rti_qp="riccati"``
(:mod:`.ocp_qp`, a numba Riccati interior point, the default) or HPIPM / OSQP through CasADi's ``conic``.

Chain (stages k = 0..N; the problem of the "compact" tree NLP of :mod:`.nlp`, without its collision
slack): the stage state ``z_k`` stacks every branch's robot state X_g[k] (4 each) and every branch's
previous control up_g[k] (2 each: makes the control-rate cost stage-wise); the stage control ``c_k`` =
(U0[k], V_1[k], ...) with branch controls ``U_g = m_k U0 + (1 - m_k) V_g`` (exactly U0 on the shared
steps, so every copy of the shared states is the same trajectory, bit for bit) and ``up_g[k+1] =
U_g[k]``. Per stage k >= 1: the road limit of every branch and the clearance rows of branch h against
hypothesis h; bounds on speed and controls. The branch time only fills the mask parameter, so one chain
serves every k_b, and the parameter vector is the tree NLP's (``_TreeNLP.pack_params``).

One SQP step (:meth:`_ChainQP.direction`, then :meth:`_ChainQP.trial`): linearise at w; QP with the Gauss-Newton Hessian of the cost
(exact for its least-squares terms; the goal term's convex outer curvature kept; constraint curvature
dropped, so the QP is convex, as HPIPM's Riccati recursion needs) plus a 1e-6 proximal term, its
clearance and road rows tightened by ``rti_backoff``; then the controls are rolled out through the
nonlinear bicycle from the measured state: the states are always exactly the dynamics' (a plan executes
as predicted), only clearance and road rows carry linearisation error, and the planner re-checks every
row on the tree NLP (:meth:`_RTI.solve`). Without slack a QP can be infeasible: the planner then falls
back to Ipopt, whose slack recognises infeasible problems.

Cold plans (no previous plan to shift) with ``rti_cold="sqp"`` (:meth:`_RTI._solve_cold`): the same
steps, damped (Levenberg-Marquardt) and shortened by a line search on an L1 merit, from the rollout of
route-tracking controls along the collision-free guess, iterated until the steps settle
(``rti_cold_converge``). The same iterations rescue a warm replan whose steps miss the constraints
(``rti_rescue``) before Ipopt takes over.
"""
from __future__ import annotations

import copy
from typing import Any

import casadi as ca
import numpy as np

from contingency.road.footprints import VEHICLE_LENGTH, VEHICLE_WIDTH, CapsuleFootprint
from contingency.road.bicycle import bicycle_step
from contingency.planners.contingency.config import ContingencyConfig
from contingency.planners.contingency.nlp import CASADI_OPS, _TreeNLP
from contingency.planners.contingency.ocp_qp import StageQP

_HPIPM = {"mode": "speed", "iter_max": 100}
_HPIPM_ROBUST = {"mode": "robust", "iter_max": 200}
_BACKTRACK = (1.0, 0.5, 0.25, 0.125)  # step lengths the merit-steered SQP tries along one QP's direction
_QP_INFEASIBLE = 4  # ocp_qp's status of a QP it found infeasible (its steps stalled)
_PROX = 1e-6  # proximal regularisation of the QP Hessian (does not move SQP fixed points)


class _BufferCall:
    """A CasADi Function called through its zero-copy buffer with nonzero vectors (sparse ports: nnz)."""

    def __init__(self, fun: ca.Function, fresh: bool = False) -> None:
        self.fun, self.fresh = fun, fresh
        self._in = [np.zeros(fun.nnz_in(i)) for i in range(fun.n_in())]
        self._out = [np.zeros(fun.nnz_out(i)) for i in range(fun.n_out())]
        self._bind()

    def _bind(self) -> None:
        self._buf, self._trigger = self.fun.buffer()
        for i, a in enumerate(self._in):
            self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self._out):
            self._buf.set_res(i, memoryview(a))

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        for a, v in zip(self._in, args):
            a[:] = v
        for a in self._out:  # CasADi's HPIPM interface adds its solution into the output buffer
            a[:] = 0.0
        if self.fresh:  # a conic's buffer writes its results only on its first call: re-point them
            for i, a in enumerate(self._out):
                self._buf.set_res(i, memoryview(a))
        self._trigger()
        return self._out  # views: copy what must outlive the next call

    def stats(self) -> dict:
        return self._buf.stats()


class _ChainQP:
    """The chain, its QP data function, the conic solver and the rollout (built once per tree NLP)."""

    def __init__(self, cfg: ContingencyConfig, nlp: _TreeNLP, qp_solver: str = "hpipm") -> None:
        self.cfg, self.nlp = cfg, nlp
        N, K = cfg.horizon_steps, nlp.K
        self.N, self.K = N, K
        self.nz, self.nc = 6 * K, 2 * K
        self.stage = self.nz + self.nc  # stride of stage k's [z_k, c_k] in w
        self.n_w = (N + 1) * self.nz + N * self.nc
        self.n_p = self._n_params()
        self.parents, self.slots = self._tree()
        w, p = ca.SX.sym("w", self.n_w), ca.SX.sym("p", self.n_p)
        self._index_maps()
        z = [w[self._z(k)] for k in range(N + 1)]
        c = [w[self._c(k)] for k in range(N)]
        par = self._params(p)
        gaps, stage_rows, lb, ub = self._constraints(z, c, par)
        f, H = self._cost(w, z, c, par)
        self.lbw, self.ubw = self._bounds()
        g = ca.vertcat(*gaps)
        self.lbg, self.ubg = np.concatenate(lb), np.concatenate(ub)
        A = ca.jacobian(g, w)
        grad = ca.gradient(f, w)
        Hs = ca.sparsify(H)
        self.h_sp, self.a_sp = Hs.sparsity(), A.sparsity()
        self.qp_data = _BufferCall(ca.Function("rti_qp_data", [w, p], [Hs, grad, A, g]))
        self._stage_rows = stage_rows
        self.qp = self._conic(qp_solver)
        self.qp_robust = self._conic(qp_solver, robust=True) if qp_solver == "hpipm" else None
        self.roll = _BufferCall(self._rollout_fun(par, p))
        self.f_fun = ca.Function("rti_f", [w, p], [f])
        self.fg = _BufferCall(ca.Function("rti_fg", [w, p], [f, g]))
        hr, hc = Hs.sparsity().get_triplet()
        self.h_diag = np.flatnonzero(np.array(hr) == np.array(hc))  # nonzeros on H's diagonal (damping)

    # ------------------------------------------------------------------ layout
    def _z(self, k: int) -> slice:
        a = k * self.stage
        return slice(a, a + self.nz)

    def _c(self, k: int) -> slice:
        a = k * self.stage + self.nz
        return slice(a, a + self.nc)

    def _index_maps(self) -> None:
        """Gather indices: w -> the tree NLP's blocks (states 1..N per branch, U0, V_g)."""
        N, K, st = self.N, self.K, self.stage
        ks = np.arange(1, N + 1)
        self.ix_X = [(ks[None, :] * st + 4 * g + np.arange(4)[:, None]) for g in range(K)]  # (4, N)
        kc = np.arange(N)
        self.ix_U = [(kc[None, :] * st + self.nz + 2 * g + np.arange(2)[:, None]) for g in range(K)]  # U0, V_g
        self.ix_ctrl = np.sort(np.concatenate([ix.ravel() for ix in self.ix_U]))

    # ------------------------------------------------------------------ the tree (hooks of the nested chain)
    def _n_params(self) -> int:
        """Length of the tree NLP's parameter vector (path predictions): x0, u_prev, K predictions, K
        weights, the shared mask (N+1,)."""
        return 6 + 3 * self.K * (self.N + 1) + self.K + (self.N + 1)

    def _tree(self) -> tuple[list[int], list[list[int]]]:
        """(parent of each branch, whose controls it applies where masked; the predictions each branch keeps
        clear of): every branch hangs from branch 0 and keeps clear of its own hypothesis."""
        return [-1] + [0] * (self.K - 1), [[h] for h in range(self.K)]

    def _params(self, p: ca.SX) -> dict[str, Any]:
        N, K = self.N, self.K
        o = 6
        preds = []
        for _ in range(K):
            preds.append(ca.reshape(p[o:o + 3 * (N + 1)], 3, N + 1))
            o += 3 * (N + 1)
        wts = p[o:o + K]
        shared = p[o + K:o + K + N + 1]
        return {"x0": p[0:4], "u_prev": p[4:6], "pred": preds, "w": wts, "m": shared[1:]}

    def _mask(self, mk: Any, g: int) -> Any:
        """Branch g's control mask at a step (1: its parent's control) from that step's ``par["m"]`` entry."""
        return mk

    def control_masks(self, p: np.ndarray) -> np.ndarray:
        """(K, N) control masks of parameter vector ``p`` (row g: 1 where branch g applies its parent's)."""
        m = np.asarray(p[-self.N:], dtype=float)
        return np.vstack([np.zeros(self.N)] + [m] * (self.K - 1))

    def _branch_controls(self, ck: ca.SX, mk: Any) -> list[ca.SX]:
        """Every branch's controls at a step: ``m_g U_parent + (1 - m_g) V_g`` (branch 0: U0)."""
        U = [ck[0:2]]
        for g in range(1, self.K):
            m = self._mask(mk, g)
            U.append(m * U[self.parents[g]] + (1 - m) * ck[2 * g:2 * g + 2])
        return U

    def _step(self, zk: ca.SX, ck: ca.SX, mk: Any) -> ca.SX:
        """z_{k+1} as a function of (z_k, c_k): bicycle per branch, previous-control copies."""
        K, cfg = self.K, self.cfg
        Us = self._branch_controls(ck, mk)
        X = [ca.vertcat(*bicycle_step([zk[4 * g + i] for i in range(4)], [Us[g][0], Us[g][1]], cfg.dt,
                                      cfg.substeps, VEHICLE_LENGTH, CASADI_OPS)) for g in range(K)]
        return ca.vertcat(*X, *Us)

    # ------------------------------------------------------------------ constraints and cost
    def _collision_rows(self, zk: ca.SX, k: int, par: dict) -> tuple[list, list, list]:
        """Stage k >= 1: branch g's discs vs each prediction it keeps clear of (``self.slots[g]``; the tree
        NLP's rows, tightened by rti_backoff)."""
        cfg, nlp, K = self.cfg, self.nlp, self.K
        fp, cap = nlp.footprint, CapsuleFootprint()
        reach_m = fp.radius + (cap.radius if cfg.collision == "capsule" else fp.radius)
        d2 = (reach_m + cfg.margin + cfg.margin_rate * cfg.dt * k) ** 2
        rows, lb, ub = [], [], []
        for g, j in ((g, j) for g in range(K) for j in self.slots[g]):
            rx, ry, rpsi = zk[4 * g], zk[4 * g + 1], zk[4 * g + 2]
            hx, hy, hpsi = par["pred"][j][0, k], par["pred"][j][1, k], par["pred"][j][2, k]
            pairs = []
            for cx, cy in fp.centres(rx, ry, rpsi, CASADI_OPS):
                if cfg.collision == "capsule":
                    pairs.append(cap.distance2(cx, cy, hx, hy, hpsi, CASADI_OPS))
                    continue
                for qx, qy in fp.centres(hx, hy, hpsi, CASADI_OPS):
                    pairs.append((cx - qx) ** 2 + (cy - qy) ** 2)
            if cfg.collision == "softmin":
                P = ca.vertcat(*pairs)
                lo = ca.mmin(P)
                pairs = [lo - cfg.softmin_tau * ca.log(ca.sum1(ca.exp(-(P - lo) / cfg.softmin_tau)))]
            rows += pairs
            lb += [d2 + cfg.rti_backoff] * len(pairs)
            ub += [np.inf] * len(pairs)
        return rows, lb, ub

    def _constraints(self, z: list, c: list, par: dict):
        """[gap_0, gap_1, rows_1, ..., gap_{N-1}, rows_{N-1}, rows_N] (HPIPM's order: gap_k, then stage k's rows)."""
        N, K, cfg = self.N, self.K, self.cfg
        hw2 = cfg.geometry.corridor_half_width(VEHICLE_WIDTH, cfg.corridor_margin) ** 2
        route = self.nlp.route
        gaps, lb, ub, stage_rows = [], [], [], [0]
        for k in range(N + 1):
            if k < N:
                gaps.append(self._step(z[k], c[k], par["m"][k]) - z[k + 1])
                lb.append(np.zeros(self.nz))
                ub.append(np.zeros(self.nz))
            if k >= 1:
                rows, lo, hi = [], [], []
                for g in range(K):
                    _, e = route.frenet(z[k][4 * g], z[k][4 * g + 1], CASADI_OPS)
                    rows.append(e ** 2)
                    lo.append(-np.inf)
                    hi.append(hw2 - cfg.rti_backoff)
                r2, l2, h2 = self._collision_rows(z[k], k, par)
                gaps += rows + r2
                lb.append(np.array(lo + l2))
                ub.append(np.array(hi + h2))
                stage_rows.append(len(rows) + len(r2))
        return gaps, stage_rows, lb, ub

    def _cost(self, w: ca.SX, z: list, c: list, par: dict) -> tuple[ca.SX, ca.SX]:
        """The tree NLP's objective f(w) and its (generalised) Gauss-Newton Hessian (+ proximal term)."""
        N, K, cfg, wt = self.N, self.K, self.cfg, self.cfg.weights
        route = self.nlp.route
        res, f_other, H_other = [], 0, ca.SX(self.n_w, self.n_w)
        for g in range(K):
            sw = ca.sqrt(par["w"][g])
            for k in range(N):
                zk, ck = z[k], c[k]
                Us = self._branch_controls(ck, par["m"][k])
                U = Us[g]
                up = zk[4 * K + 2 * g:4 * K + 2 * g + 2]
                res += [sw * np.sqrt(wt.accel) * U[0], sw * np.sqrt(wt.steer) * U[1],
                        sw * np.sqrt(wt.accel_rate) * (U[0] - up[0]), sw * np.sqrt(wt.steer_rate) * (U[1] - up[1])]
                if g > 0:  # the masked-branch regulariser: its own block pulled to its parent's controls
                    m = self._mask(par["m"][k], g)
                    d = ck[2 * g:2 * g + 2] - Us[self.parents[g]]
                    res += [sw * ca.sqrt(wt.branch_reg * m) * d[0], sw * ca.sqrt(wt.branch_reg * m) * d[1]]
                zn = z[k + 1]
                s, e = route.frenet(zn[4 * g], zn[4 * g + 1], CASADI_OPS)
                res += [sw * np.sqrt(wt.lateral) * e, sw * np.sqrt(wt.speed) * (zn[4 * g + 3] - cfg.v_ref)]
            s_end = route.frenet(z[N][4 * g], z[N][4 * g + 1], CASADI_OPS)[0]
            if cfg.goal_progress_m is None:
                f_other = f_other - par["w"][g] * wt.progress * s_end
            else:
                r = s_end - cfg.goal_progress_m
                f_other = f_other + par["w"][g] * wt.progress * ca.sqrt(r ** 2 + 1e-2)
                curv = par["w"][g] * wt.progress * 1e-2 / (r ** 2 + 1e-2) ** 1.5
                gr = ca.jacobian(s_end, w)
                H_other = H_other + curv * ca.mtimes(gr.T, gr)
        r = ca.vertcat(*res)
        f = ca.sumsqr(r) + f_other
        Jr = ca.jacobian(r, w)
        H = 2 * ca.mtimes(Jr.T, Jr) + H_other + _PROX * ca.SX.eye(self.n_w)
        return f, H

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Simple bounds on w (z_0 is fixed by the caller: its entries get lb = ub = the measured state)."""
        cfg, K = self.cfg, self.K
        lz = np.r_[np.tile([-np.inf, -np.inf, -np.inf, 0.0], K), np.full(2 * K, -np.inf)]
        uz = np.r_[np.tile([np.inf, np.inf, np.inf, cfg.v_max], K), np.full(2 * K, np.inf)]
        lc = np.tile([cfg.a_min, -cfg.steer_max], K)
        uc = np.tile([cfg.a_max, cfg.steer_max], K)
        lb = np.r_[np.tile(np.r_[lz, lc], self.N), lz]
        ub = np.r_[np.tile(np.r_[uz, uc], self.N), uz]
        return lb, ub

    def _conic(self, name: str, robust: bool = False) -> _BufferCall:
        """The QP solver. HPIPM box-bounds every variable: infinite bounds become +-1e4 (CasADi's default
        1e8 made its IPM stall at the iteration limit on half of the QPs); "osqp" is the general sparse
        alternative (~40x slower on these QPs)."""
        if name == "riccati":
            return StageQP(self.h_sp, self.a_sp, self.N, self.nz, self.nc, self._row_stages(), self.lbw, self.ubw)
        opts: dict[str, Any] = {"error_on_fail": False, "print_time": False}
        if name == "hpipm":
            opts.update(N=self.N, nx=[self.nz] * (self.N + 1), nu=[self.nc] * self.N + [0], ng=self._stage_rows,
                        inf=1e4, hpipm=dict(_HPIPM_ROBUST if robust else _HPIPM))
        elif name == "osqp":
            opts.update(osqp={"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": 20000,
                              "polish": True})
        self._qp_fun = ca.conic("rti_qp", name, {"h": self.h_sp, "a": self.a_sp}, opts)
        return _BufferCall(self._qp_fun, fresh=True)

    def _row_stages(self) -> np.ndarray:
        """Per row of the constraint vector: (stage k, 0 = dynamics gap of stage k | 1 = a row of stage k)."""
        out = []
        for k in range(self.N + 1):
            if k < self.N:
                out += [(k, 0)] * self.nz
            if k >= 1:
                out += [(k, 1)] * self._stage_rows[k]
        return np.array(out, dtype=np.int64)

    def _rollout_fun(self, par: dict, p: ca.SX) -> ca.Function:
        """w -> w with every state rolled out from the measured x0 with w's controls."""
        wi = ca.SX.sym("wi", self.n_w)
        N, K = self.N, self.K
        zk = ca.vertcat(ca.repmat(par["x0"], K, 1), ca.repmat(par["u_prev"], K, 1))
        parts = []
        for k in range(N):
            ck = wi[self._c(k)]
            parts += [zk, ck]
            zk = self._step(zk, ck, par["m"][k])
        parts.append(zk)
        return ca.Function("rti_roll", [wi, p], [ca.vertcat(*parts)])

    # ------------------------------------------------------------------ numeric
    def merit(self, w: np.ndarray, p: np.ndarray, rho: float) -> float:
        """L1 exact-penalty merit of chain point ``w``: cost + rho * (sum of every row's and bound's violation,
        the dynamics gaps included)."""
        f, g = self.fg(w, p)
        v = np.sum(np.maximum(self.lbg - g, 0.0)) + np.sum(np.maximum(g - self.ubg, 0.0))
        v += np.sum(np.maximum(self.lbw - w, 0.0)) + np.sum(np.maximum(w - self.ubw, 0.0))
        return float(f[0]) + rho * float(v)

    def direction(self, w: np.ndarray, p: np.ndarray, damping: float = 0.0) -> tuple[np.ndarray | None, bool, int]:
        """The Gauss-Newton SQP step's direction dw at ``w`` (the QP's solution; None where the QP solver
        fails), whether the QP solver succeeded, its iterations. ``damping`` > 0: Levenberg-Marquardt,
        H + damping I (shorter, safer steps)."""
        H, grad, A, g = self.qp_data(w, p)
        if damping > 0.0:
            H = H.copy()
            H[self.h_diag] += damping
        lbx, ubx = self.lbw - w, self.ubw - w
        z0 = self._z(0)
        lbx[z0] = 0.0
        ubx[z0] = 0.0
        qps = [self.qp] + ([self.qp_robust] if self.qp_robust is not None else [])
        for qp in qps:  # HPIPM's "speed" mode, and where it fails its "robust" mode
            dw = qp(H, grad, A, self.lbg - g, self.ubg - g, lbx, ubx)[0].copy()
            st = qp.stats()
            ok = bool(st.get("success", False)) and bool(np.all(np.isfinite(dw)))
            if ok:
                break
        self.qp_status = int(st.get("status", 0 if ok else -1))  # the stage-QP solver's code (ocp_qp); -1: other
        return (dw if ok else None), ok, int(st.get("iter_count", 0))

    def trial(self, w: np.ndarray, dw: np.ndarray, p: np.ndarray, alpha: float = 1.0, rollout: bool = True
              ) -> np.ndarray:
        """w + alpha dw with the controls clipped to their bounds (the QP meets them within its tolerance:
        exactly, after this), its states rolled out through the bicycle (``rollout=False``: the
        multiple-shooting point itself, whose states meet the dynamics only to first order)."""
        wn = w + dw if alpha == 1.0 else w + alpha * dw
        c = self.ix_ctrl
        wn[c] = np.clip(wn[c], self.lbw[c], self.ubw[c])
        return self.roll(wn, p)[0].copy() if rollout else wn

    def from_controls(self, U0: np.ndarray, Vs: list[np.ndarray], p: np.ndarray) -> np.ndarray:
        """A chain point from controls U0 and V_g (2, N) each: states rolled out."""
        w = np.zeros(self.n_w)
        for g, U in enumerate([U0, *Vs]):
            w[self.ix_U[g]] = U
        return self.roll(w, p)[0].copy()

    def from_guess(self, Xs: list[np.ndarray], U0: np.ndarray, Vs: list[np.ndarray], p: np.ndarray) -> np.ndarray:
        """A chain point with the given states (4, N) per branch and controls (2, N) (U0, then V_g): NOT
        rolled out (a multiple-shooting start: the gaps are the guess's dynamic inconsistency)."""
        w = np.zeros(self.n_w)
        blocks = [U0, *Vs]
        m = self.control_masks(p)
        x0, u_prev = p[0:4], p[4:6]
        Us = [np.asarray(U0, dtype=float)]  # every branch's controls: m_g U_parent + (1 - m_g) V_g
        for g in range(1, self.K):
            Us.append(m[g] * Us[self.parents[g]] + (1 - m[g]) * blocks[g])
        for g in range(self.K):
            w[self.ix_U[g]] = blocks[g]
        for k in range(self.N + 1):
            z = w[self._z(k)]
            for g in range(self.K):
                z[4 * g:4 * g + 4] = x0 if k == 0 else Xs[g][:, k - 1]
                z[4 * self.K + 2 * g:4 * self.K + 2 * g + 2] = u_prev if k == 0 else Us[g][:, k - 1]
        return w

    def to_tree(self, w: np.ndarray) -> tuple[list, np.ndarray, list, np.ndarray]:
        """(states (4, N) per branch, U0, V_g (2, N) each, zero slack (K, N)) of chain point ``w``."""
        Xs = [w[ix] for ix in self.ix_X]
        Us = [w[ix] for ix in self.ix_U]
        return Xs, Us[0], Us[1:], np.zeros((self.K, self.N))


class _RTI:
    """SQP iterations on the chain of one tree NLP, and the map of their result to the NLP's vector."""

    def __init__(self, cfg: ContingencyConfig, nlp: _TreeNLP, chain_type: type = _ChainQP) -> None:
        self.cfg, self.nlp = cfg, nlp
        self.chain = chain_type(cfg, nlp, cfg.rti_qp)

    def start_from_blocks(self, U0: np.ndarray, Ds: list[np.ndarray], p: np.ndarray) -> np.ndarray:
        """A chain point from the tree NLP's control blocks (U0, D_g or V_g), states rolled out."""
        Vs = [np.asarray(D, float) if self.nlp.compact else U0 + D for D in Ds]
        return self.chain.from_controls(np.asarray(U0, float), Vs, p)

    def to_nlp(self, w: np.ndarray, p: np.ndarray, kb: int) -> np.ndarray:
        """The tree NLP's decision vector of chain point ``w`` (slack 0, shared copies merged)."""
        nlp, N = self.nlp, self.cfg.horizon_steps
        Xs, U0, Vs, S = self.chain.to_tree(w)
        if nlp.compact:
            Ds = Vs
        else:
            m = p[-N:]  # the mask of the controls (shared[1:])
            Ds = [(1 - m) * (V - U0) for V in Vs]
        return nlp.merge_shared(nlp.pack(Xs, U0, Ds, S), kb)

    def violation(self, xvec: np.ndarray, p: np.ndarray) -> float:
        """Largest violation of any tree-NLP constraint at ``xvec`` (slack 0: the true clearances)."""
        g = self.nlp.constraints(xvec, p)
        return float(max(np.max(self.nlp.lbg - g, initial=0.0), np.max(g - self.nlp.ubg, initial=0.0)))

    def solve(self, w: np.ndarray, p: np.ndarray, kb: int, iterations: int, tol: float,
              converge: float | None = None, single: bool | None = None
              ) -> tuple[bool, str, int, np.ndarray | None]:
        """Warm (``converge`` None): at most ``iterations`` full SQP steps from ``w``, stopping at the first
        rolled-out plan that meets every constraint within ``tol`` and whose step moved no control by more
        than ``rti_converge``, else the last such plan. Merit-steered (``converge`` given; cold plans,
        rescues, library refinement): see :meth:`_solve_cold`. Returns (accepted, status, steps, NLP vector)."""
        if converge is not None:
            return self._solve_cold(w, p, kb, iterations, tol, converge, single)
        viol, feasible = np.inf, None
        settle = self.cfg.rti_converge
        ch = self.chain
        for done in range(1, iterations + 1):
            dw, ok, _ = ch.direction(w, p)
            if not ok:
                break
            wn = ch.trial(w, dw, p)
            if not np.all(np.isfinite(wn)):
                return False, "rti-nonfinite", done, None
            xvec = self.to_nlp(wn, p, kb)
            viol = self.violation(xvec, p)
            moved = float(np.max(np.abs(wn[ch.ix_ctrl] - w[ch.ix_ctrl])))
            w = wn
            if viol <= tol:
                feasible = (done, xvec)
                if moved <= settle:
                    return True, "rti", done, xvec
        if feasible is not None:  # within tol, the controls still moving: the last such plan
            return True, "rti", feasible[0], feasible[1]
        return False, ("rti-qp-failed" if not ok else f"rti-violation {viol:.2e}"), done, None

    def _solve_cold(self, w: np.ndarray, p: np.ndarray, kb: int, iterations: int, tol: float,
                    converge: float, single: bool | None = None) -> tuple[bool, str, int, np.ndarray | None]:
        """Cold plans and rescues: SQP with Levenberg-Marquardt damping steered by the L1 merit
        (:meth:`_ChainQP.merit`). Each QP's step is tried at full length, then at 1/2, 1/4 and 1/8 of it; the
        first that lowers the merit is taken (at full length the damping shrinks 4x); where none does, the step
        is refused and the damping grows 4x; a QP the solver finds infeasible ends the iterations (damping
        cannot change the linearised rows). Single shooting (``single``, default ``rti_cold_shooting``): the
        trial points are rolled out; multiple: w + alpha dw from the collision-free, dynamically inconsistent
        guess, checked on their rollout. The first taken step within ``tol`` that moved no entry by more than
        ``converge`` ends it, else after ``iterations`` QPs the last one within ``tol``."""
        ch, rho, lam = self.chain, self.cfg.rti_merit, self.cfg.rti_damping
        single = self.cfg.rti_cold_shooting == "single" if single is None else single
        phi = ch.merit(w, p, rho)
        feasible, viol = None, np.inf
        for done in range(1, iterations + 1):
            dw, ok, _ = ch.direction(w, p, damping=lam)
            if not ok and ch.qp_status == _QP_INFEASIBLE:  # damping cannot make the linearisation feasible
                return False, "rti-qp-infeasible", done, None
            if not ok:
                lam *= 10.0
                continue
            taken = None
            for alpha in _BACKTRACK:  # the full step, then shorter ones: the first that lowers the merit
                wn = ch.trial(w, dw, p, alpha, rollout=single)
                if not np.all(np.isfinite(wn)):
                    continue
                phin = ch.merit(wn, p, rho)
                if phin < phi:
                    taken = alpha, wn, phin
                    break
            if taken is None:  # no length lowers it: a shorter, more damped QP step next
                lam *= 4.0
                continue
            alpha, wn, phin = taken
            moved = float(np.max(np.abs(wn - w)))
            w, phi = wn, phin
            if alpha == 1.0:
                lam /= 4.0
            xvec = self.to_nlp(w if single else ch.roll(w, p)[0].copy(), p, kb)
            viol = self.violation(xvec, p)
            if viol <= tol:
                feasible = xvec
                if moved <= converge:
                    return True, "rti", done, xvec
        if feasible is not None:
            return True, "rti", iterations, feasible
        return False, f"rti-violation {viol:.2e}", iterations, None


def _rti_for(cfg: ContingencyConfig, nlp: _TreeNLP, chain_type: type = _ChainQP) -> _RTI:
    """The real-time-iteration solver of tree NLP ``nlp`` with QP solver ``cfg.rti_qp`` (built once per
    process: kept on the cached NLP); ``chain_type``: the chain of the NLP's tree (:class:`_ChainQP` or a
    subclass with its own tree hooks)."""
    cache = nlp.__dict__.setdefault("_rti_cache", {})
    key = (cfg.rti_qp, cfg.rti_backoff, chain_type)  # what the chain is built from besides the NLP
    if key not in cache:
        cache[key] = _RTI(cfg, nlp, chain_type)
    rti = cache[key]
    if rti.cfg is not cfg:  # the same chain, this configuration's iteration settings
        rti = copy.copy(rti)
        rti.cfg = cfg
    return rti


def tracking_controls(x0: np.ndarray, poses: np.ndarray, v: np.ndarray, cfg: ContingencyConfig) -> np.ndarray:
    """(2, N) controls that make the bicycle follow a guess path (poses (N, 3), speeds (N,)) from x0: pure
    pursuit two steps ahead, acceleration to the next step's speed; a dynamically consistent cold start."""
    N, L = cfg.horizon_steps, VEHICLE_LENGTH
    x = np.array(x0, dtype=float)
    U = np.zeros((2, N))
    for k in range(N):
        tx, ty = poses[min(k + 1, N - 1), :2]
        ld = max(float(np.hypot(tx - x[0], ty - x[1])), 1e-3)
        alpha = np.arctan2(ty - x[1], tx - x[0]) - x[2]
        alpha = (alpha + np.pi) % (2 * np.pi) - np.pi
        d = float(np.clip(np.arctan(2 * L * np.sin(alpha) / max(ld, 2.0)), -cfg.steer_max, cfg.steer_max))
        a = float(np.clip((v[k] - x[3]) / cfg.dt, cfg.a_min, cfg.a_max))
        U[:, k] = (a, d)
        x = np.array(bicycle_step(x, (a, d), cfg.dt, cfg.substeps))
    return U
