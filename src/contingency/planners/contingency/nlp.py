"""The contingency tree as one CasADi NLP (:class:`_TreeNLP`), built once per configuration and cached
(:func:`_nlp_for`); every branch time only fills parameters (see :mod:`contingency.planners.contingency`)."""
from __future__ import annotations

from types import SimpleNamespace
from typing import Any, Sequence

import casadi as ca
import numpy as np

from contingency.road.footprints import VEHICLE_LENGTH, VEHICLE_WIDTH, CapsuleFootprint, DiscFootprint
from contingency.road.bicycle import bicycle_step

from contingency.planners.contingency.config import ContingencyConfig


CASADI_OPS = SimpleNamespace(sqrt=ca.sqrt, atan2=ca.atan2, cos=ca.cos, sin=ca.sin, tan=ca.tan,
                             atan=ca.atan, fmin=ca.fmin, fmax=ca.fmax, if_else=ca.if_else)
_BIG = 1.0e4  # [m^2] relaxation of masked-out road-limit constraints
_CONSTRAINT_TOL = 1.0e-6  # a solution is accepted only with max violation <= this


class _Evaluator:
    """A CasADi Function called through its zero-copy buffer: numpy arrays in, numpy arrays out (copies),
    inputs not given take the Function's defaults. The same numbers as ``fun(**kw)``; on the three-branch
    NLP ~0.75 ms less per solve (the dict call converts every input and output to and from DM).
    Falls back to the dict call where a port is not dense or the CasADi build has no buffer API."""

    def __init__(self, fun: ca.Function) -> None:
        self.fun = fun
        self.names_in = [fun.name_in(i) for i in range(fun.n_in())]
        self.names_out = [fun.name_out(i) for i in range(fun.n_out())]
        dense = all(fun.sparsity_in(i).is_dense() for i in range(fun.n_in())) and \
            all(fun.sparsity_out(i).is_dense() for i in range(fun.n_out()))
        self._buf = None
        if dense and hasattr(fun, "buffer"):
            self._buf, self._trigger = fun.buffer()
            self._defaults = [float(fun.default_in(i)) for i in range(fun.n_in())]
            self._in = [np.zeros(fun.nnz_in(i)) for i in range(fun.n_in())]
            self._out = [np.zeros(fun.nnz_out(i)) for i in range(fun.n_out())]
            for i, a in enumerate(self._in):
                self._buf.set_arg(i, memoryview(a))
            for i, a in enumerate(self._out):
                self._buf.set_res(i, memoryview(a))

    def __call__(self, **kw: Any) -> dict[str, np.ndarray]:
        if self._buf is None:
            return {k: np.array(v, dtype=float).ravel(order="F") for k, v in self.fun(**kw).items()}
        for i, name in enumerate(self.names_in):
            if name in kw:
                self._in[i][:] = np.asarray(kw[name], dtype=float).ravel(order="F")
            else:
                self._in[i][:] = self._defaults[i]
        self._trigger()
        return {name: a.copy() for name, a in zip(self.names_out, self._out)}

    def stats(self) -> dict:
        return self._buf.stats() if self._buf is not None else self.fun.stats()


class _TreeNLP:
    """The parametric NLP, built once. Decision vector = Opti's ``x``; parameters = Opti's ``p``."""

    def __init__(self, cfg: ContingencyConfig) -> None:
        self._variables(cfg)
        J = 0
        for g in range(self.K):
            self._dynamics(cfg, g)
            self._bounds(cfg, g)
            s, e = self._road(cfg, g)
            J = J + self._w.wts[g] * self._branch_cost(cfg, g, s, e)
        self._collisions(cfg)
        v = self._w
        self._con(ca.vec(v.S) >= 0, self.K)
        v.opti.minimize(J + cfg.slack_penalty * ca.sum1(ca.sum2(v.S)))
        self._layout()
        self._solvers(cfg)

    # ------------------------------------------------------------------ building blocks (in Opti order)
    def _con(self, c: Any, rows_per_step: int) -> None:
        self._w.opti.subject_to(c)
        self.g_blocks.append(rows_per_step)

    def _variables(self, cfg: ContingencyConfig) -> None:
        """Opti, decision blocks (states, U0, D_g / V_g, slack), parameters and every branch's controls."""
        N, K = cfg.horizon_steps, len(cfg.hypotheses)
        v = self._common(cfg, N)
        opti = v.opti
        self.N, self.K = N, K
        self.compact = K >= 2 and (cfg.tree_form == "compact" or (cfg.tree_form == "auto" and K >= 3))
        v.Xv = [opti.variable(4, N) for _ in range(K)]  # states 1..N per branch
        v.U0 = opti.variable(2, N)
        v.D = [opti.variable(2, N) for _ in range(K - 1)]  # offsets D_g ("offset") or controls V_g ("compact")
        v.S = opti.variable(K, N)  # collision slack (m^2), exact L1 penalty: 0 whenever feasible
        v.x0, v.u_prev = opti.parameter(4), opti.parameter(2)
        v.M = max(1, cfg.set_capsules)  # capsules per hypothesis (1: the path prediction)
        v.pred = [opti.parameter(3, N + 1) for _ in range(K * (cfg.set_capsules or 1))]  # hypothesis-major
        v.infl = [opti.parameter(1, N + 1) for _ in range(K * cfg.set_capsules)]  # set form: inflation (m)
        v.wts = opti.parameter(K)
        v.shared = opti.parameter(1, N + 1)  # 1 where state k is shared (k <= k_b)
        m = v.m = v.shared[:, 1:]  # control k shared iff state k+1 is
        if self.compact:  # U_g = m U0 + (1 - m) V_g: exactly U0 where m = 1, exactly V_g where m = 0
            v.U = [v.U0] + [ca.repmat(m, 2, 1) * v.U0 + ca.repmat(1 - m, 2, 1) * Vg for Vg in v.D]
        else:
            v.U = [v.U0] + [v.U0 + ca.repmat(1 - m, 2, 1) * Dg for Dg in v.D]
        v.X = [ca.horzcat(v.x0, Xg) for Xg in v.Xv]

    def _common(self, cfg: ContingencyConfig, N: int) -> SimpleNamespace:
        """The symbols' namespace with the footprints, the route, the clearances and an empty Opti."""
        v = self._w = SimpleNamespace()
        v.fp = DiscFootprint(VEHICLE_LENGTH, VEHICLE_WIDTH, cfg.discs)
        v.route = cfg.geometry.robot_route()
        v.hw = cfg.geometry.corridor_half_width(VEHICLE_WIDTH, cfg.corridor_margin)
        v.cap = CapsuleFootprint()
        reach_m = v.fp.radius + (v.cap.radius if cfg.collision == "capsule" else v.fp.radius)  # primitives' radii
        v.dmin2 = (reach_m + cfg.margin) ** 2
        # clearance grows with lead time (prediction error grows): (radii + margin + rate * t_k)^2, k = 1..N
        v.dmin2_k = ca.DM((reach_m + cfg.margin + cfg.margin_rate * cfg.dt * np.arange(1, N + 1)) ** 2).T
        v.base_k = ca.DM(reach_m + cfg.margin + cfg.margin_rate * cfg.dt * np.arange(1, N + 1)).T
        v.opti = ca.Opti()
        self.g_blocks: list[int] = []  # constraint rows per time step, per subject_to call, in order
        return v

    def _dynamics(self, cfg: ContingencyConfig, g: int) -> None:
        """Branch g's states follow the bicycle under its controls (4 rows per step)."""
        v = self._w
        nxt = bicycle_step([v.X[g][i, :-1] for i in range(4)], [v.U[g][0, :], v.U[g][1, :]], cfg.dt,
                           cfg.substeps, VEHICLE_LENGTH, CASADI_OPS)
        self._con(v.Xv[g] == ca.vertcat(*nxt), 4)

    def _bounds(self, cfg: ContingencyConfig, g: int) -> None:
        """Speed, acceleration and steering bounds of branch g (compact: simple bounds on U0 and V_g)."""
        v = self._w
        self._con(v.opti.bounded(0.0, v.Xv[g][3, :], cfg.v_max), 1)
        Ub = v.U[g] if not self.compact else (v.U0 if g == 0 else v.D[g - 1])
        self._con(v.opti.bounded(cfg.a_min, Ub[0, :], cfg.a_max), 1)
        self._con(v.opti.bounded(-cfg.steer_max, Ub[1, :], cfg.steer_max), 1)

    def _road(self, cfg: ContingencyConfig, g: int) -> tuple[Any, Any]:
        """Road limits |e| <= corridor half width of branch g; returns its route (s, e) for the cost."""
        v = self._w
        s, e = v.route.frenet(v.Xv[g][0, :], v.Xv[g][1, :], CASADI_OPS)
        relax = 0 if (g == 0 or self.compact) else _BIG * v.m
        self._con(e**2 - relax <= v.hw**2, 1)
        return s, e

    def _branch_cost(self, cfg: ContingencyConfig, g: int, s: Any, e: Any) -> Any:
        """J of branch g (lateral, speed, progress, comfort and rates; the masked-branch penalty)."""
        v, w = self._w, cfg.weights
        U = v.U[g]
        du = ca.diff(ca.horzcat(v.u_prev, U), 1, 1)
        prog = (-w.progress * s[-1] if cfg.goal_progress_m is None
                else w.progress * ca.sqrt((s[-1] - cfg.goal_progress_m) ** 2 + 1e-2))
        Jg = (w.lateral * ca.sumsqr(e) + w.speed * ca.sumsqr(v.Xv[g][3, :] - cfg.v_ref)
              + prog + w.accel * ca.sumsqr(U[0, :]) + w.steer * ca.sumsqr(U[1, :])
              + w.accel_rate * ca.sumsqr(du[0, :]) + w.steer_rate * ca.sumsqr(du[1, :]))
        if g > 0:
            m, Dg = self._branch_offset(g)
            Jg = Jg + w.branch_reg * ca.sum2(m * ca.sum1(Dg ** 2))
        return Jg

    def _branch_offset(self, g: int) -> tuple[Any, Any]:
        """(mask, offset) of branch g >= 1 that the regulariser penalises where masked: its controls' block
        less the shared controls ("compact"), or its offset D_g ("offset")."""
        v = self._w
        return v.m, (v.D[g - 1] - v.U0 if self.compact else v.D[g - 1])

    def _collisions(self, cfg: ContingencyConfig) -> None:
        """State of branch sel(k, h) against prediction h, every disc (capsule / pairs / softmin rows)."""
        v = self._w
        sk = v.shared[:, 1:]
        for h in range(self.K):
            if self.compact:  # branch h's own copy of the shared states (merged after the solve)
                rx, ry, rpsi = (v.Xv[h][i, :] for i in range(3))
            else:
                rx, ry, rpsi = (sk * v.Xv[0][i, :] + (1 - sk) * v.Xv[h][i, :] for i in range(3))
            if cfg.set_capsules:
                for m in range(v.M):
                    self._capsule_rows(h * v.M + m, v.S[h, :], rx, ry, rpsi)
                continue
            self._path_rows(cfg, [v.pred[h]], v.S[h, :], rx, ry, rpsi)

    def _path_rows(self, cfg: ContingencyConfig, preds: Sequence[Any], relax: Any, rx: Any, ry: Any,
                   rpsi: Any) -> None:
        """Robot states (rx, ry, rpsi) clear of the predictions ``preds`` (3, N+1 each) with slack ``relax``
        (1, N): one row per disc pair (capsule / pairs) or one smooth-min row per step (softmin)."""
        v, N = self._w, self.N
        pairs = []
        for pr in preds:
            hx, hy, hpsi = pr[0, 1:], pr[1, 1:], pr[2, 1:]
            for cx, cy in v.fp.centres(rx, ry, rpsi, CASADI_OPS):
                if cfg.collision == "capsule":  # robot disc to the human's capsule segment
                    pairs.append(v.cap.distance2(cx, cy, hx, hy, hpsi, CASADI_OPS))
                    continue
                for qx, qy in v.fp.centres(hx, hy, hpsi, CASADI_OPS):
                    pairs.append((cx - qx) ** 2 + (cy - qy) ** 2)
        P = ca.vertcat(*pairs)  # (pairs, N) squared distances
        if cfg.collision in ("pairs", "capsule"):
            self._con(ca.vec(P + ca.repmat(relax, P.shape[0], 1))
                      >= ca.vec(ca.repmat(v.dmin2_k, P.shape[0], 1)), len(pairs))
        else:  # smooth min: tau-log-sum-exp, shifted by the exact min for stability; <= min(P)
            lo = ca.horzcat(*[ca.mmin(P[:, k]) for k in range(N)])
            soft = lo - cfg.softmin_tau * ca.log(ca.sum1(ca.exp(-(P - ca.repmat(lo, P.shape[0], 1))
                                                                / cfg.softmin_tau)))
            self._con(soft + relax >= v.dmin2_k, 1)

    def _capsule_rows(self, j: int, relax: Any, rx: Any, ry: Any, rpsi: Any) -> None:
        """Set form: every robot disc clear of capsule j (``pred[j]``) grown by its inflation ``infl[j]``:
        |disc centre - capsule segment|^2 + slack >= (radii + margin + rate t_k + rho_{j,k})^2."""
        v = self._w
        hx, hy, hpsi = v.pred[j][0, 1:], v.pred[j][1, 1:], v.pred[j][2, 1:]
        need = (v.base_k + v.infl[j][:, 1:]) ** 2
        pairs = [v.cap.distance2(cx, cy, hx, hy, hpsi, CASADI_OPS) for cx, cy in v.fp.centres(rx, ry, rpsi, CASADI_OPS)]
        P = ca.vertcat(*pairs)
        self._con(ca.vec(P + ca.repmat(relax, P.shape[0], 1) - ca.repmat(need, P.shape[0], 1)) >= 0, len(pairs))

    def _layout(self) -> None:
        """Variable and parameter layouts (checked against Opti's), the constant constraint bounds."""
        v, N, K = self._w, self.N, self.K
        opti = v.opti
        self.var_shapes = [(4, N)] * K + [(2, N)] + [(2, N)] * (K - 1) + [(K, N)]
        self.offsets = np.cumsum([0] + [r * c for r, c in self.var_shapes])
        pack = ca.Function("pack_x", v.Xv + [v.U0] + v.D + [v.S], [opti.x])
        probe = pack(*[ca.DM(np.arange(o, o + r * c).reshape((r, c), order="F"))
                       for o, (r, c) in zip(self.offsets, self.var_shapes)])
        if not np.array_equal(np.array(probe).ravel(), np.arange(self.offsets[-1])):
            raise RuntimeError("unexpected Opti variable layout")  # guards the slicing below
        ins = [v.x0, v.u_prev] + v.pred + [v.wts, v.shared] + v.infl  # numpy twin of pack_p (column-major blocks)
        self.pack_p = ca.Function("pack_p", ins, [opti.p])
        sizes = [int(a.numel()) for a in ins]
        probe = self.pack_p(*[ca.DM(np.arange(o, o + a.numel()).reshape(a.shape, order="F"))
                              for o, a in zip(np.cumsum([0] + sizes[:-1]), ins)])
        self._p_numpy = np.array_equal(np.array(probe).ravel(), np.arange(sum(sizes)))  # else pack_p
        self._shift_idx: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        bounds = ca.Function("bounds", [opti.p], [opti.lbg, opti.ubg])
        lbg, ubg = bounds(np.zeros(opti.p.shape[0]))
        self.lbg, self.ubg = np.array(lbg).ravel(), np.array(ubg).ravel()
        self.footprint, self.dmin2, self.route = v.fp, v.dmin2, v.route

    def _ipopt_options(self, cfg: ContingencyConfig) -> tuple[dict, dict]:
        """Ipopt options of cold and warm solves."""
        # tolerances: constraint violation 5e-7 (unscaled; the planner itself rejects > 1e-6), scaled
        # optimality 1e-5 (the last iterations only polish the objective in the 7th digit)
        ipopt = {"print_level": 0, "sb": "yes", "max_iter": cfg.max_iter_cold, "tol": 1e-5,
                 "constr_viol_tol": 5e-7, "acceptable_constr_viol_tol": 5e-7,
                 "max_wall_time": cfg.max_wall_s, "linear_solver": "mumps", "mu_strategy": "adaptive",
                 # measured 12-15% less CPU per solve on this problem, same iterations and successes:
                 "fast_step_computation": "yes", "mumps_permuting_scaling": 0, "mumps_scaling": 0,
                 "mumps_pivot_order": 0}
        if self.K >= 3:  # three-way trees: no gradient-based NLP scaling (planner_bench: 21 -> 16 ms, 7.5 -> 6 iterations)
            ipopt["nlp_scaling_method"] = "none"
        if self.compact:  # no second-order corrections; constraint tolerance 2e-7 (free: the last step is
            # superlinear) keeps the rolled-out controls within 1e-6 m of the planned states
            ipopt.update(max_soc=0, constr_viol_tol=2e-7)
        ipopt.update(dict(cfg.ipopt))
        warm = dict(ipopt, max_iter=cfg.max_iter, warm_start_init_point="yes", mu_init=cfg.warm_mu_init,
                    warm_start_bound_push=1e-6, warm_start_mult_bound_push=1e-6,
                    warm_start_slack_bound_push=1e-6, warm_start_bound_frac=1e-6,
                    warm_start_slack_bound_frac=1e-6)
        if self.compact:  # warm solves: LOQO's mu rule instead of the quality-function search (~10 % less CPU,
            # same median iterations); not for cold solves, where it missed 2 of 240 in planner_bench
            warm["mu_oracle"] = "loqo"
        warm.update(dict(cfg.ipopt))
        return ipopt, warm

    def _solvers(self, cfg: ContingencyConfig) -> None:
        """The constraint and objective evaluators and the two Ipopt solvers."""
        opti = self._w.opti
        ipopt, warm = self._ipopt_options(cfg)
        # all constraints, for the checks after every solve: expanded to SX (~6x faster to evaluate than the MX graph)
        self.g_fun = ca.Function("g", [opti.x, opti.p], [opti.g], ["x", "p"], ["g"]).expand()
        self.g_eval = _Evaluator(self.g_fun)
        self.f_fun = ca.Function("f", [opti.x, opti.p], [opti.f], ["x", "p"], ["f"]).expand()  # the objective
        nlp = {"x": opti.x, "p": opti.p, "f": opti.f, "g": opti.g}
        common = {"expand": True, "print_time": False, "detect_simple_bounds": True, "calc_lam_p": False}
        try:
            self.solver = ca.nlpsol("contingency", "ipopt", nlp, dict(common, ipopt=ipopt))
            self.warm_solver = ca.nlpsol("contingency_warm", "ipopt", nlp, dict(common, ipopt=warm))
        except RuntimeError as exc:  # e.g. an unknown or ill-typed entry of cfg.ipopt
            raise ValueError(f"ipopt options {dict(cfg.ipopt)} rejected by Ipopt: {str(exc).splitlines()[-1]}") from None
        self.cold, self.warm = _Evaluator(self.solver), _Evaluator(self.warm_solver)  # what the planner calls
        self.n_x, self.n_g = int(opti.x.shape[0]), int(opti.g.shape[0])
        if sum(self.g_blocks) * self.N != self.n_g:
            raise RuntimeError("unexpected Opti constraint layout")
        del self._w  # the symbols are no longer needed

    def constraints(self, xvec: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Every constraint's value (n_g,) at decision vector ``xvec`` and parameters ``p``."""
        return self.g_eval(x=xvec, p=p)["g"]

    def unpack(self, xvec: np.ndarray) -> tuple[list[np.ndarray], np.ndarray, list[np.ndarray], np.ndarray]:
        """(states per branch (4, N), shared controls (2, N), branch offsets (2, N) each, slack (K, N))."""
        parts = [np.asarray(xvec[a:b]).reshape(shape, order="F")
                 for a, b, shape in zip(self.offsets[:-1], self.offsets[1:], self.var_shapes)]
        return parts[: self.K], parts[self.K], parts[self.K + 1:-1], parts[-1]

    def pack_params(self, x0: np.ndarray, u_prev: np.ndarray, preds: Sequence[np.ndarray], w: np.ndarray,
                    shared: np.ndarray, inflation: Sequence[np.ndarray] = ()) -> np.ndarray:
        """The parameter vector, as ``pack_p(x0, u_prev, *[P.T for P in preds], w, shared[None], *inflation)``
        (predictions (N+1, 3) each, shared (N+1,); set form: K * M capsule poses, hypothesis-major, and
        their inflations (N+1,) m) without a CasADi call."""
        infl = [np.asarray(r, float).ravel() for r in inflation]
        if not self._p_numpy:
            return np.array(self.pack_p(x0, u_prev, *[np.asarray(q).T for q in preds], w,
                                        np.asarray(shared)[None, :], *[r[None, :] for r in infl])).ravel()
        return np.concatenate([np.asarray(x0, float).ravel(), np.asarray(u_prev, float).ravel(),
                               *[np.asarray(q, float).ravel() for q in preds],  # (N+1, 3) C order = (3, N+1) F
                               np.asarray(w, float).ravel(), np.asarray(shared, float).ravel(), *infl])

    def shift_duals(self, lam_g: np.ndarray, lam_x: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Multipliers of the previous solve moved ``j`` steps earlier (last column repeated)."""
        if j not in self._shift_idx:  # one gather index per shift: block (r, N) column c <- min(c + j, N - 1)
            def index(rows: Sequence[int]) -> np.ndarray:
                out, a = [], 0
                src = np.minimum(np.arange(self.N) + j, self.N - 1)
                for r in rows:
                    out.append((a + np.arange(r)[:, None] + r * src[None, :]).ravel(order="F"))
                    a += r * self.N
                return np.concatenate(out)
            self._shift_idx[j] = (index(self.g_blocks), index([r for r, _ in self.var_shapes]))
        ig, ix = self._shift_idx[j]
        return np.asarray(lam_g)[ig], np.asarray(lam_x)[ix]

    def merge_shared(self, xvec: np.ndarray, kb: int) -> np.ndarray:
        """``xvec`` with every branch's copy of the shared states 1..kb replaced by branch 0's ("compact"
        form; the copies agree with them up to the dynamics' residuals); unchanged for "offset"."""
        if not self.compact or kb <= 0:
            return xvec
        out = np.array(xvec, dtype=float)
        a0 = self.offsets[0]
        for g in range(1, self.K):
            ag = self.offsets[g]
            out[ag:ag + 4 * kb] = out[a0:a0 + 4 * kb]
        return out

    def controls(self, U0: np.ndarray, Ds: Sequence[np.ndarray], m: np.ndarray) -> list[np.ndarray]:
        """Every branch's controls (2, N) from the decision blocks, as the NLP computes them (mask m (N,))."""
        if self.compact:
            return [U0] + [m * U0 + (1 - m) * V for V in Ds]
        return [U0] + [U0 + (1 - m) * D for D in Ds]

    def branch_blocks(self, U0: np.ndarray, Us: Sequence[np.ndarray]) -> list[np.ndarray]:
        """The decision blocks of branches 1.. that give controls ``Us`` (approximately: for guesses)."""
        return [np.array(U, dtype=float) for U in Us] if self.compact else [U - U0 for U in Us]

    def pack(self, Xs: Sequence[np.ndarray], U0: np.ndarray, Ds: Sequence[np.ndarray],
             S: np.ndarray | None = None) -> np.ndarray:
        S = np.zeros((self.K, self.N)) if S is None else S
        return np.concatenate([np.asarray(a).ravel(order="F") for a in [*Xs, U0, *Ds, S]])


_NLP_CACHE: dict[ContingencyConfig, _TreeNLP] = {}


def _nlp_for(cfg: ContingencyConfig) -> _TreeNLP:
    """The NLP for ``cfg``, built once per configuration per process (planners share it)."""
    cfg = cfg.nlp_key()
    if cfg not in _NLP_CACHE:
        _NLP_CACHE[cfg] = _TreeNLP(cfg)
    return _NLP_CACHE[cfg]
