"""The planner object (:class:`ContingencyPlanner`): predictions, branch time, initial guesses (cold and
shifted warm start), the solve and the never-raise fallback."""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, replace
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from contingency.planners.branching import BranchPolicy, SafeguardAll, steps_from_branch_time
from contingency.road.geometry import wrap_angle
from contingency.human.prediction import Predictor, RouteFollowingPredictor
from contingency.road.bicycle import bicycle_step
from contingency.road.footprints import CapsuleFootprint, DiscFootprint, collision_clearance
from contingency.planners.base import Plan, Planner, PlannerDiagnostics, PlannerInput, PlannerOutput, Trajectory
from contingency.planners.contingency.config import ContingencyConfig
from contingency.planners.contingency.nlp import _CONSTRAINT_TOL, _nlp_for, _TreeNLP
from contingency.planners.contingency.library import adapted_controls, plan_features
from contingency.planners.contingency.rti import _RTI, _rti_for, tracking_controls


def _shift(A: np.ndarray, j: int) -> np.ndarray:
    """``A`` (..., n) moved ``j`` (1 <= j < n) columns earlier, its last column repeated into the freed ones
    (a new C-ordered array: the values of ``hstack([A[..., j:], repeat(A[..., -1:], j)])``)."""
    out = np.empty(A.shape)
    out[..., :-j] = A[..., j:]
    out[..., -j:] = A[..., -1:]
    return out


def _screen_radius(cfg: ContingencyConfig) -> float:
    """A distance (m) between the two cars' centres beyond which the collision model's clearance
    (:func:`collision_clearance`, margin 0) is certainly positive: the farthest a robot disc centre and the
    human's primitive reach from the centres, plus their radii, plus 1 m against any round-off."""
    fp, cap = DiscFootprint(n=cfg.discs), CapsuleFootprint()
    robot = float(np.max(np.abs(fp.offsets))) + fp.radius
    human = cap.half_segment + cap.radius if cfg.collision == "capsule" else robot
    return robot + human + 1.0


class _LazyStates(Sequence):
    """The warm start's states per branch ((4, N) arrays), computed by ``make`` on first use: the real-time
    iterations start from the controls alone, so only an Ipopt solve (the "ipopt" solver, or RTI's fallback)
    pays for the rollout."""

    def __init__(self, make: Callable[[], list[np.ndarray]], n: int) -> None:
        self._make, self._n, self._states = make, n, None

    def _get(self) -> list[np.ndarray]:
        if self._states is None:
            self._states = self._make()
        return self._states

    def __getitem__(self, i: Any) -> Any:
        return self._get()[i]

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter(self._get())


@dataclass
class _LastPlan:
    time_s: float
    shared_controls: np.ndarray  # (k_b, 2)
    plan: Plan
    hyps: tuple[str, ...]  # the hypotheses that NLP planned for
    Xs: list[np.ndarray]
    U0: np.ndarray
    Ds: list[np.ndarray]
    Us: list[np.ndarray]  # full controls (2, N) per branch
    lam_g: np.ndarray | None  # None after an RTI plan (no NLP multipliers)
    lam_x: np.ndarray | None
    x: np.ndarray  # the NLP's solution vector and parameter vector (for checks)
    p: np.ndarray


class ContingencyPlanner(Planner):
    """Contingency-tree optimiser with a branch-time policy (see module docstring).

    policy: a :class:`~contingency.planners.branching.BranchPolicy` (default safeguard-all);
    predictor: a :class:`~contingency.human.prediction.Predictor` (default route following at ``human_speed``);
    config: :class:`ContingencyConfig`; label: the registry name reported by :meth:`name`.
    """

    returns_contingency_plan = True

    def __init__(self, policy: BranchPolicy | None = None, predictor: Predictor | None = None,
                 config: ContingencyConfig | None = None, human_speed: float = 6.0,
                 label: str | None = None) -> None:
        self.config = config or ContingencyConfig()
        if not isinstance(self.config, ContingencyConfig):
            raise ValueError(f"config must be a ContingencyConfig, got {type(self.config).__name__}")
        self.policy = policy or SafeguardAll()
        self.predictor = predictor or RouteFollowingPredictor(human_speed, self.config.geometry,
                                                              self.config.hypotheses)
        self._label = label or f"contingency[{self.policy.name}]"
        self._nlp = _nlp_for(self.config)  # the full tree
        self._nlps: dict[tuple[str, ...], _TreeNLP] = {self.config.hypotheses: self._nlp}  # by hypotheses
        self._shared: dict[int, np.ndarray] = {}  # k_b -> the read-only shared-state mask (N+1,)
        self._times = self.config.dt * np.arange(self.config.horizon_steps + 1)  # plan times from now
        self._screen = _screen_radius(self.config)
        self._sets: dict | None = None  # set form: the covers of the current plan call
        self._guess_margins: np.ndarray | None = None
        self.rti_solves = 0  #: plans attempted by real-time iterations (solver "rti"), since construction
        self.rti_fallbacks = 0  #: ... of which were replaced by Ipopt's (constraint check or QP failure)
        self.rti_rescues = 0  #: ... of which were saved from that by the merit-steered SQP (``rti_rescue``)
        #: cold plans of rti_cold="library": a :class:`~contingency.planners.contingency.library.PlanLibrary`
        self.plan_library: Any = None
        if len(self.config.hypotheses) <= 3:  # and every sub-tree, now rather than mid-episode
            hs = self.config.hypotheses
            for r in range(1, len(hs)):
                for sub in itertools.combinations(hs, r):
                    self._nlp_for(sub)
                    if self.config.solver == "rti":
                        self._rti_for(self._nlp_for(sub))
        if self.config.solver == "rti":
            self._rti_for(self._nlp)
        self.reset()

    def _nlp_for(self, hyps: tuple[str, ...]) -> _TreeNLP:
        """The NLP over the hypotheses ``hyps`` (a subset of the configured ones, order kept)."""
        nlp = self._nlps.get(hyps)
        if nlp is None:
            nlp = self._nlps[hyps] = _nlp_for(replace(self.config, hypotheses=hyps))
        return nlp

    def name(self) -> str:
        return self._label

    def reset(self) -> None:
        self.policy.reset()
        self._last: _LastPlan | None = None
        self.last_tree: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._u_prev = np.zeros(2)

    # ---------------------------------------------------------------- helpers
    def _predictions(self, inp: PlannerInput) -> list[np.ndarray]:
        cfg = self.config
        preds = self.predictor.predict(inp.human_state, cfg.horizon_steps, cfg.dt)
        out, shape = [], (cfg.horizon_steps + 1, 3)
        for h in cfg.hypotheses:
            if h not in preds:
                raise ValueError(f"predictor returned no prediction for hypothesis {h!r}")
            p = np.asarray(preds[h], dtype=float)
            if p.shape != shape or not np.isfinite(p).all():
                raise ValueError(f"prediction for {h!r} must be finite with shape "
                                 f"{(cfg.horizon_steps + 1, 3)}, got {p.shape}")
            out.append(p)
        return out

    def _cold_guess(self, x0: np.ndarray, preds: list[np.ndarray], nlp: _TreeNLP):
        """Best of a few constant-acceleration speed profiles along the route centre line: the one
        with the most progress that keeps clear of every prediction (else the largest clearance);
        controls zero. A feasible start is what makes Ipopt's cold solves reliable."""
        cfg = self.config
        N = cfg.horizon_steps
        s0, _ = nlp.route.frenet(x0[0], x0[1])
        v0 = min(max(x0[3], 0.0), cfg.v_max)
        t = cfg.dt * np.arange(1, N + 1)
        accels = np.array([cfg.a_max / 2, 0.0, -1.0, -2.5, cfg.a_min * 0.8])
        V = np.clip(v0 + accels[:, None] * t, 0.0, cfg.v_max)  # (profiles, N)
        S = float(s0) + np.cumsum(0.5 * (np.c_[np.full(len(accels), v0), V[:, :-1]] + V) * cfg.dt, axis=1)
        P = nlp.route.pose_at(S)  # (profiles, N, 3)
        H = np.stack([p[1:] for p in preds])  # (K, N, 3)
        n, K = len(accels), len(preds)  # every profile against every prediction in one call
        margin = cfg.margin if getattr(self, "_guess_margins", None) is None or len(preds) * N != \
            len(self._guess_margins) else cfg.margin + np.tile(self._guess_margins, n)  # set form: + inflation
        c = collision_clearance(np.broadcast_to(P[:, None], (n, K, N, 3)).reshape(-1, 3),
                                np.broadcast_to(H[None], (n, K, N, 3)).reshape(-1, 3), cfg.collision, cfg.discs,
                                margin).reshape(n, K * N)
        clears = c.min(axis=1)
        best, best_key = None, None
        for i in range(n):
            clear = float(clears[i])
            key = (clear >= 0.1, S[i, -1] if clear >= 0.1 else clear)
            if best_key is None or key > best_key:
                best, best_key = (P[i], V[i]), key
        poses, v = best
        poses[:, 2] = x0[2] + np.unwrap(np.r_[wrap_angle(x0[2]), poses[:, 2]])[1:] - wrap_angle(x0[2])
        X = np.vstack([poses.T, v])
        U0 = np.zeros((2, N))
        return [X.copy() for _ in range(nlp.K)], U0, [np.zeros_like(U0) for _ in range(nlp.K - 1)]

    def _warm_guess(self, inp: PlannerInput, hyps: tuple[str, ...]):
        """The last solution shifted to now, restricted to ``hyps`` if hypotheses were pruned since;
        None if it is too old or a hypothesis came back (a branch that ignored it is a bad start).
        Returns (guess, shift, same_hypotheses); the guess's states are rolled out on first use
        (:meth:`_shifted_states`)."""
        last, cfg = self._last, self.config
        N = cfg.horizon_steps
        j = int(round((inp.time_s - last.time_s) / cfg.dt))
        if j < 1 or j >= N or not set(hyps) <= set(last.hyps):
            return None
        if hyps == last.hyps:
            X_old, U0, Ds = last.Xs, _shift(last.U0, j), [_shift(D, j) for D in last.Ds]
        else:  # hypotheses were pruned: the kept branches remain feasible for their hypotheses
            src = [last.hyps.index(h) for h in hyps]
            X_old = [last.Xs[g] for g in src]
            U0 = _shift(last.Us[src[0]], j)
            Ds = self._nlp_for(hyps).branch_blocks(U0, [_shift(last.Us[g], j) for g in src[1:]])
        Xs = _LazyStates(lambda: self._shifted_states(X_old, U0, j, float(inp.robot_state[2])), len(X_old))
        return (Xs, U0, Ds), j, hyps == last.hyps

    def _shifted_states(self, X_old: list[np.ndarray], U0: np.ndarray, j: int, heading: float) -> list[np.ndarray]:
        """The last plan's states (4, N) per branch shifted ``j`` steps, the freed columns rolled out with the
        shifted steering and no acceleration, headings unwrapped to ``heading``, speeds clipped to the bounds."""
        cfg = self.config
        N = cfg.horizon_steps
        X = _shift(np.stack(X_old), j)  # (branches, 4, N)
        for Xn in X:
            for k in range(N - j, N):  # extend by rolling out
                Xn[:, k] = bicycle_step(Xn[:, k - 1], [0.0, U0[1, k]], cfg.dt, cfg.substeps)
        X[:, 2] += (2 * np.pi * np.round((heading - X[:, 2, 0]) / (2 * np.pi)))[:, None]
        X[:, 3] = np.clip(X[:, 3], 0.0, cfg.v_max)
        return list(X)

    def _start_in_collision(self, x0: np.ndarray, preds: list[np.ndarray]) -> bool:
        """The covering shapes overlap now (margin not counted): row 0 of a prediction is the human now."""
        cfg = self.config
        rx, ry = float(x0[0]), float(x0[1])
        if all(math.hypot(float(p[0, 0]) - rx, float(p[0, 1]) - ry) > self._screen for p in preds):
            return False  # every human farther than the shapes reach (see _screen_radius): clear for certain
        now = np.array([p[0] for p in preds])  # (K, 3): one row per hypothesis, checked in one call
        return bool(np.any(collision_clearance(np.repeat(x0[None, :3], len(now), axis=0), now, cfg.collision,
                                               cfg.discs) < 0))

    def _fallback(self, inp: PlannerInput, status: str, tb: float, kb: int, solve_ms: float,
                  iters: int) -> PlannerOutput:
        """Rest of the last plan's shared segment, else brake. (The relaxed, minimum-violation plan of an
        infeasible problem is NOT used: its L1 optimum may drive through an obstacle it cannot avoid.)"""
        cfg = self.config
        last = self._last
        if last is not None:
            j = int(round((inp.time_s - last.time_s) / cfg.dt))
            if 0 <= j < len(last.shared_controls):
                a, d = last.shared_controls[j]
                self._u_prev = np.array([a, d])
                return PlannerOutput(float(a), float(d), last.plan, PlannerDiagnostics(
                    solve_ms=solve_ms, status=status, success=False, iterations=iters,
                    fallback="shared-segment", branch_time_s=tb, k_b=kb))
        v = float(inp.robot_state[3])
        a = max(cfg.a_min, -max(v, 0.0) / cfg.dt)
        d = float(np.clip(self._u_prev[1], -cfg.steer_max, cfg.steer_max))
        self._u_prev = np.array([a, d])
        return PlannerOutput(a, d, None, PlannerDiagnostics(
            solve_ms=solve_ms, status=status, success=False, iterations=iters, fallback="brake",
            branch_time_s=tb, k_b=kb))

    # ---------------------------------------------------------------- main
    def compute_plan(self, inp: PlannerInput) -> PlannerOutput:
        cfg = self.config
        x0, tb, kb, preds = self._setup(inp)
        if self._start_in_collision(x0, preds):
            return self._fallback(inp, "start-in-collision", tb, kb, 0.0, 0)
        hyps, nlp, w, kpreds, shared, p = self._tree_problem(inp, x0, kb, preds)
        warm = self._warm_guess(inp, hyps) if (cfg.warm_start and self._last is not None) else None
        if cfg.solver == "rti":
            t0 = time.perf_counter()
            ok, status, iters, xopt, lams = self._solve_rti(nlp, p, kb, x0, kpreds, warm, (hyps, w))
        else:
            start = self._ipopt_start(nlp, x0, kpreds, warm)
            t0 = time.perf_counter()
            ok, status, iters, xopt, lams = self._solve_ipopt(nlp, p, kb, start)
            if not ok and warm is not None and cfg.set_capsules:  # set form: the covers move between replans
                # more than a path does, and a shifted start can stall; Ipopt's cold solve from the guess
                ok, st, it2, xopt, lams = self._solve_ipopt(nlp, p, kb, self._ipopt_start(nlp, x0, kpreds, None))
                status, iters = f"{status}; cold: {st}", iters + it2
        solve_ms = (time.perf_counter() - t0) * 1e3
        if not ok:
            return self._fallback(inp, status, tb, kb, solve_ms, iters)
        return self._accept(inp, nlp, hyps, preds, xopt, p, lams, shared, kb, tb, x0,
                            PlannerDiagnostics(solve_ms=solve_ms, status=status, success=True, iterations=iters,
                                               fallback=None, branch_time_s=tb, k_b=kb))

    def _setup(self, inp: PlannerInput) -> tuple[np.ndarray, float, int, list[np.ndarray]]:
        """(measured state with the speed clipped at 0, branch time, k_b, predictions per hypothesis)."""
        cfg, K = self.config, self._nlp.K
        if inp.belief.shape != (K,):
            raise ValueError(f"belief must have {K} entries ordered {cfg.hypotheses}, got {inp.belief.shape}")
        x0 = np.array(inp.robot_state, dtype=float)
        x0[3] = max(x0[3], 0.0)
        tb = inp.branch_time_s if inp.branch_time_s is not None else float(self.policy.branch_time_s(inp))
        kb = steps_from_branch_time(tb, cfg.dt, cfg.horizon_steps)
        preds = self._predictions(inp)
        self._sets = self._set_predictions(inp) if cfg.set_capsules else None
        return x0, tb, kb, preds

    def _set_predictions(self, inp: PlannerInput) -> dict:
        """Set form: the predictor's covers per hypothesis, (K*M capsule poses (N+1, 3), their inflations (N+1,))."""
        cfg = self.config
        fn = getattr(self.predictor, "predict_sets", None)
        if fn is None:
            raise ValueError("set_capsules >= 1 needs a predictor with predict_sets (contingency.human.occupancy."
                             "OccupancyPredictor: prediction='set')")
        sets = fn(inp.human_state, cfg.horizon_steps, cfg.dt)
        out = {}
        for h in cfg.hypotheses:
            sp = sets.get(h)
            if sp is None:
                raise ValueError(f"predictor returned no set prediction for hypothesis {h!r}")
            poses, infl = np.asarray(sp.poses, float), np.asarray(sp.inflation, float)
            M, N1 = cfg.set_capsules, cfg.horizon_steps + 1
            if poses.shape != (M, N1, 3) or infl.shape != (M, N1) or not (np.isfinite(poses).all()
                                                                          and np.isfinite(infl).all()):
                raise ValueError(f"set prediction for {h!r} must be finite poses ({M}, {N1}, 3) and inflations "
                                 f"({M}, {N1}), got {poses.shape} and {infl.shape}")
            out[h] = (list(poses), list(infl))
        return out

    def _capsules(self, hyps: tuple[str, ...]) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Set form: the capsule poses and inflations of the hypotheses ``hyps`` (hypothesis-major)."""
        poses, infl = [], []
        for h in hyps:
            p, r = self._sets[h]
            poses += p
            infl += r
        return poses, infl

    def _tree_problem(self, inp: PlannerInput, x0: np.ndarray, kb: int, preds: list[np.ndarray]):
        """(kept hypotheses, their NLP, cost weights, their predictions, shared mask, NLP parameters): the
        hypotheses the belief has ruled out are dropped, the tree is built over the others only."""
        cfg, K = self.config, self._nlp.K
        shared = self._shared_mask(kb)
        keep = [g for g, bg in enumerate(inp.belief.tolist()) if bg >= cfg.prune_belief] or list(range(K))
        hyps = tuple(cfg.hypotheses[g] for g in keep)
        nlp = self._nlp_for(hyps)
        bk = inp.belief if len(keep) == K else inp.belief[keep]
        b = bk / bk.sum()
        w = (b + cfg.belief_floor) / (1.0 + len(keep) * cfg.belief_floor)
        kpreds = [preds[g] for g in keep]
        if self._sets is not None:  # set form: the kept hypotheses' capsules stand for their predictions
            caps, infl = self._capsules(hyps)
            self._guess_margins = np.concatenate([r[1:] for r in infl])
            return hyps, nlp, w, caps, shared, nlp.pack_params(x0, self._u_prev, caps, w, shared, infl)
        self._guess_margins = None
        return hyps, nlp, w, kpreds, shared, nlp.pack_params(x0, self._u_prev, kpreds, w, shared)

    def _shared_mask(self, kb: int) -> np.ndarray:
        """1.0 where state k is shared (k <= kb), (N+1,); built once per kb, read-only."""
        m = self._shared.get(kb)
        if m is None:
            m = (np.arange(self.config.horizon_steps + 1) <= kb).astype(float)
            m.setflags(write=False)
            self._shared[kb] = m
        return m

    def _ipopt_start(self, nlp: _TreeNLP, x0: np.ndarray, kpreds: list[np.ndarray], warm: Any):
        """(initial guess blocks, Ipopt solver, dual warm start) for the tree NLP."""
        if warm is None:
            return self._cold_guess(x0, kpreds, nlp), nlp.cold, {}
        guess, j, same = warm
        solver, duals = nlp.cold, {}  # after pruning: primal guess only (other multipliers)
        if self.config.warm_duals and same and self._last.lam_g is not None:
            lam_g, lam_x = nlp.shift_duals(self._last.lam_g, self._last.lam_x, j)
            solver, duals = nlp.warm, {"lam_g0": lam_g, "lam_x0": lam_x}
        return guess, solver, duals

    def _solve_ipopt(self, nlp: _TreeNLP, p: np.ndarray, kb: int, start: tuple) -> tuple[bool, str, int, Any, Any]:
        """The tree NLP by Ipopt from ``start`` = (guess, solver, duals): (ok, status, iterations, solution
        vector, (lam_g, lam_x))."""
        guess, solver, duals = start
        try:
            res = solver(x0=nlp.pack(*guess), p=p, lbg=nlp.lbg, ubg=nlp.ubg, **duals)
            stats = solver.stats()
            ok = bool(stats.get("success", False))
            status = str(stats.get("return_status", "unknown"))
            iters = int(stats.get("iter_count", 0))
            xopt = res["x"]
            if nlp.compact:  # one shared segment: branch 0's states; every constraint re-checked on it
                xopt = nlp.merge_shared(xopt, kb)
                g = nlp.constraints(xopt, p)
            else:
                g = res["g"]
            viol = float(max(np.max(nlp.lbg - g, initial=0.0), np.max(g - nlp.ubg, initial=0.0)))
            slack = float(np.max(nlp.unpack(xopt)[3])) if np.all(np.isfinite(xopt)) else math.inf
            ok = ok and bool(np.all(np.isfinite(xopt))) and viol <= _CONSTRAINT_TOL
            if ok and slack > _CONSTRAINT_TOL:  # converged, but only by giving up clearance
                ok = False
                status = f"collision-infeasible (slack {slack:.2e} m^2)"
            elif not ok and status == "Solve_Succeeded":
                status = f"constraint-violation {viol:.2e}"
        except RuntimeError as exc:  # CasADi evaluation errors: never propagate
            return False, f"error: {exc}", 0, None, None
        return ok, status, iters, xopt, (res["lam_g"], res["lam_x"])

    def _rti_for(self, nlp: _TreeNLP) -> _RTI:
        """The real-time-iteration solver of a tree NLP (built once per process, kept on the cached NLP)."""
        return _rti_for(self.config, nlp)

    def _solve_rti(self, nlp: _TreeNLP, p: np.ndarray, kb: int, x0: np.ndarray, kpreds: list[np.ndarray],
                   warm: Any, problem: tuple | None = None) -> tuple[bool, str, int, Any, Any]:
        """Real-time iterations from the shifted last plan. Cold (no plan to shift): Ipopt's plan
        (``rti_cold="ipopt"``), the merit-steered SQP from the collision-free guess (``"sqp"``), or the warm
        iterations from the plan library's nearest entry (``"library"``, :meth:`_solve_library`;
        ``problem`` = (kept hypotheses, cost weights)). A warm replan that misses ``rti_tol`` is rescued by
        the merit-steered SQP (at most ``rti_rescue`` QPs from the same shifted plan, counted in ``rti_rescues``);
        where that fails too, or a cold SQP plan does, Ipopt plans (counted in ``rti_fallbacks``)."""
        cfg, rti = self.config, self._rti_for(nlp)
        if warm is None and cfg.rti_cold == "ipopt":
            return self._solve_ipopt(nlp, p, kb, self._ipopt_start(nlp, x0, kpreds, None))
        if warm is None and cfg.rti_cold == "library":
            return self._solve_library(nlp, p, kb, x0, kpreds, problem)
        self.rti_solves += 1
        if warm is None:
            ok, status, steps, xvec = rti.solve(self._rti_cold_start(rti, nlp, p, x0, kpreds), p, kb,
                                                cfg.rti_cold_iterations, cfg.rti_tol, cfg.rti_cold_converge)
            if ok:
                return True, status, steps, xvec, None
        else:
            (_, U0, Ds), _, _ = warm
            w0 = rti.start_from_blocks(U0, Ds, p)
            ok, status, steps, xvec = rti.solve(w0, p, kb, cfg.rti_iterations, cfg.rti_tol)
            if ok:
                return True, status, steps, xvec, None
            if cfg.rti_rescue > 0:  # the merit-steered SQP from the same start: its first plan within rti_tol
                ok, st, more, xvec = rti.solve(w0, p, kb, cfg.rti_rescue, cfg.rti_tol, cfg.rti_cold_converge,
                                               single=True)
                steps += more
                if ok:
                    self.rti_rescues += 1
                    return True, st, steps, xvec, None
                status = f"{status}; rescue: {st}"
        self.rti_fallbacks += 1
        ok, st, it, xopt, lams = self._solve_ipopt(nlp, p, kb, self._ipopt_start(nlp, x0, kpreds, warm))
        return ok, f"{status}; ipopt: {st}", steps + it, xopt, lams

    def _rti_cold_start(self, rti: _RTI, nlp: _TreeNLP, p: np.ndarray, x0: np.ndarray, kpreds: list[np.ndarray],
                        ) -> np.ndarray:
        """The chain point the SQP starts from without a previous plan: the collision-free guess
        (:meth:`_cold_guess`) followed by route-tracking controls, rolled out (``rti_cold_shooting="single"``),
        or the guess itself with those controls (``"multiple"``)."""
        cfg = self.config
        Xs, _, _ = self._cold_guess(x0, kpreds, nlp)
        U = tracking_controls(x0, np.asarray(Xs[0][:3].T), np.asarray(Xs[0][3]), cfg)
        if cfg.rti_cold_shooting == "single":
            return rti.chain.from_controls(U, [U] * (nlp.K - 1), p)
        return rti.chain.from_guess(Xs, U, [U] * (nlp.K - 1), p)

    def _solve_library(self, nlp: _TreeNLP, p: np.ndarray, kb: int, x0: np.ndarray, kpreds: list[np.ndarray],
                       problem: tuple) -> tuple[bool, str, int, Any, Any]:
        """A cold plan from the plan library (``rti_cold="library"``): the nearest entry replayed from the
        measured state (its steering, the accelerations back to its speeds: :func:`adapted_controls`), then at
        most ``rti_library_iterations`` QPs of the merit-steered SQP (done at the first plan within
        ``rti_tol`` whose step moved no entry by more than ``rti_library_converge``, else the last plan within
        ``rti_tol``); where no plan meets ``rti_tol``, the next nearest (``rti_library_candidates`` in all),
        then Ipopt's cold plan (also where no entry has these hypotheses)."""
        cfg, lib = self.config, self.plan_library
        if lib is None:
            raise ValueError("rti_cold='library' needs a plan library: set planner.plan_library "
                             "(contingency.planners.contingency.library.build_plan_library)")
        if lib.nlp_key != cfg.nlp_key():
            raise ValueError("plan_library was built for another configuration (ContingencyConfig.nlp_key())")
        hyps, w = problem
        near = lib.nearest_k(hyps, plan_features(x0, kpreds, w, kb, cfg.dt), cfg.rti_library_candidates)
        if not near:  # no entry over these hypotheses
            return self._solve_ipopt(nlp, p, kb, self._ipopt_start(nlp, x0, kpreds, None))
        rti = self._rti_for(nlp)
        self.rti_solves += 1
        total, statuses = 0, []
        for entry in near:  # nearest first; the next only where the iterations from this one fail
            Us = adapted_controls(entry, x0, cfg)
            ok, status, steps, xvec = rti.solve(rti.chain.from_controls(Us[0], Us[1:], p), p, kb,
                                                cfg.rti_library_iterations, cfg.rti_tol,
                                                converge=cfg.rti_library_converge, single=True)
            total += steps
            if ok:
                return True, status, total, xvec, None
            statuses.append(status)
        self.rti_fallbacks += 1
        ok, st, it, xopt, lams = self._solve_ipopt(nlp, p, kb, self._ipopt_start(nlp, x0, kpreds, None))
        return ok, f"{', '.join(statuses)}; ipopt: {st}", total + it, xopt, lams

    def _accept(self, inp: PlannerInput, nlp: _TreeNLP, hyps: tuple[str, ...], preds: list[np.ndarray],
                xopt: np.ndarray, p: np.ndarray, lams: Any, shared: np.ndarray, kb: int, tb: float,
                x0: np.ndarray, diag: PlannerDiagnostics) -> PlannerOutput:
        """The plan of an accepted solution; remembered for the next warm start."""
        cfg = self.config
        N = cfg.horizon_steps
        Xs, U0, Ds, _ = nlp.unpack(xopt)
        m = shared[1:]
        Us = nlp.controls(U0, Ds, m)
        times = inp.time_s + self._times
        full = np.empty((len(Xs), N + 1, 4))  # (N+1, 4) per branch: x0, then the branch's states
        full[:, 0] = x0
        for g, X in enumerate(Xs):
            full[g, 1:] = X.T
        plan = Plan(
            shared=Trajectory(times[: kb + 1], full[0][: kb + 1], U0[:, :kb].T),
            branches={h: Trajectory(times[kb:], full[g][kb:], Us[g][:, kb:].T) for g, h in enumerate(hyps)},
            predictions={h: preds[g] for g, h in enumerate(cfg.hypotheses)},
        )
        out = PlannerOutput(float(U0[0, 0]), float(U0[1, 0]), plan, diag)
        #: the whole tree of the last successful solve: hypothesis -> (states (N+1, 4), controls (N, 2))
        self.last_tree = {h: (full[g], Us[g].T.copy()) for g, h in enumerate(hyps)}
        lam_g, lam_x = lams if lams is not None else (None, None)
        self._last = _LastPlan(inp.time_s, U0[:, :kb].T.copy(), plan, hyps, Xs, U0, Ds, Us,
                               lam_g, lam_x, xopt, p)
        self._u_prev = U0[:, 0].copy()
        return out

    def last_constraint_violation(self) -> float:
        """Largest violation of any NLP constraint (dynamics, bounds, road, collision) at the last
        accepted solution, re-evaluated by CasADi; nan if there is none."""
        if self._last is None:
            return math.nan
        nlp = self._nlp_for(self._last.hyps)
        g = nlp.constraints(self._last.x, self._last.p)
        return float(max(np.max(nlp.lbg - g, initial=0.0), np.max(g - nlp.ubg, initial=0.0)))
