"""The contingency optimiser: a two-hypothesis trajectory tree solved by CasADi ``Opti`` + Ipopt (MUMPS).

Tree (horizon N steps of ``dt``): one trajectory per hypothesis g over the whole horizon, all starting
at the measured robot state. Non-anticipativity is built in: branch g's controls are
``U_g[k] = U_0[k] + (1 - m_k) D_g[k]`` with the parameter mask ``m_k = 1`` for ``k < k_b``, so every
branch applies *exactly* the same first k_b controls (and reaches the same shared states); ``D_g`` has
a small penalty ``m_k |D_g[k]|^2`` so that it stays well-posed where it is masked out. Because the mask
is a parameter, the NLP is built ONCE per configuration and every branch time k_b in 1..N (incl. the
whole horizon = safeguard-all) only fills parameters.

Constraints, for k = 1..N (the state at k = 0 is measured):
- dynamics: highway-env's kinematic bicycle (:mod:`contingency.robot`), ``substeps`` Euler frames per
  planner step, so a plan executes in the simulator exactly as predicted;
- 0 <= v <= v_max, a_min <= a <= a_max, |delta| <= steer_max for every branch;
- road limits: lateral offset from the robot's route centre line |e| <= lane/2 - width/2 (one
  constraint per branch, relaxed by a big constant on the duplicated shared states of g >= 1);
- collision against hypothesis h at step k: the robot state of branch ``sel(k, h) = 0 if k <= k_b else h``
  (shared states are branch 0's) keeps each of its 3 footprint discs (r = 1.30 m, covering the 5 x 2 m
  car) ``r + r_c + margin + margin_rate t_k`` from the segment of the capsule (half-length 2 m, radius
  r_c = 1.118 m) that covers the predicted human car ``P_h[k]`` (0.5 m + 0.1 m/s: predictions get worse
  with lead time): 3 smooth-almost-everywhere constraints per step and hypothesis instead of 9 disc
  pairs (``collision="pairs"``); so the shared segment avoids every hypothesis, branch g only g.
Cost: ``sum_g w_g J(X_g, U_g)`` with ``w_g = (b_g + eps) / (1 + K eps)``; the shared part of J is thus
counted once. J = lateral offset^2 + (v - v_ref)^2 + comfort (a^2, delta^2, rate of change of a and
delta, the first against the previously applied control) - progress along the route at the end.

Prediction: by default :class:`~contingency.prediction.RouteFollowingPredictor` (constant speed along
each hypothesis' lane centre, pure pursuit from the observed pose), because it costs 0.5 ms per replan
and is what the ``highway`` Dubins human does when it holds its lane's turn rate (speed / 13 m).
``prediction="boltzmann"`` (registry) or ``predictor=BoltzmannDubinsPredictor(model)`` plans against
``reach``'s own Boltzmann model (most likely action per goal); that is the same model the simulated
human samples from, but it costs 9 ms per replan on an idle core (60 likelihood evaluations; more
than the median solve itself), and its modal left turn cuts the corner by up to 3.5 m (away from the
robot's path).

Hypotheses whose belief is below ``prune_belief`` (1e-2) are ruled out: the tree is then built over
the others only (with two hypotheses: a single trajectory, about 3x cheaper; each subset's NLP is
also built once and cached). Collision constraints carry a slack with an exact L1 penalty (Ipopt then
always has a feasible point and recognises infeasible problems in few iterations); any slack above
1e-6 m^2 counts as a failure. Warm start: the previous solution and its multipliers shifted by the
elapsed steps (Ipopt ``warm_start_init_point``, mu_init 1e-3, adaptive mu); cold start: the best of a
few constant-acceleration speed profiles along the route that clears the predictions.

Failure handling (never raises on solver failure): if Ipopt fails, the problem is infeasible (the
solve needed collision slack), or the start is already in collision with a prediction, the planner
applies the next control of the last successful plan's shared segment (safe for every hypothesis by
construction) while it lasts, else brakes (a = max(a_min, -v / dt), steering held).
``diagnostics.fallback`` records which ("shared-segment" or "brake") and ``success`` is False.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field, fields, replace
from types import SimpleNamespace
from typing import Any, Sequence

import casadi as ca
import numpy as np

from ..branching import BranchPolicy, SafeguardAll, steps_from_branch_time
from ..geometry import HYPOTHESES, IntersectionGeometry, wrap_angle
from ..prediction import Predictor, RouteFollowingPredictor
from ..robot import (VEHICLE_LENGTH, VEHICLE_WIDTH, CapsuleFootprint, DiscFootprint, bicycle_step,
                     collision_clearance)
from .base import Plan, Planner, PlannerDiagnostics, PlannerInput, PlannerOutput, Trajectory

CASADI_OPS = SimpleNamespace(sqrt=ca.sqrt, atan2=ca.atan2, cos=ca.cos, sin=ca.sin, tan=ca.tan,
                             atan=ca.atan, fmin=ca.fmin, fmax=ca.fmax, if_else=ca.if_else)
_BIG = 1.0e4  # [m^2] relaxation of masked-out road-limit constraints
_CONSTRAINT_TOL = 1.0e-6  # a solution is accepted only with max violation <= this


@dataclass(frozen=True)
class CostWeights:
    """Weights of the per-branch cost J (SI units squared)."""

    lateral: float = 1.0  # per m^2 of lateral offset, per step
    speed: float = 0.2  # per (m/s)^2 of (v - v_ref), per step
    progress: float = 1.0  # per m of route progress at the horizon's end (rewarded)
    accel: float = 0.05  # per (m/s^2)^2
    steer: float = 0.5  # per rad^2
    accel_rate: float = 0.2  # per (m/s^2)^2 change between steps
    steer_rate: float = 5.0  # per rad^2 change between steps
    branch_reg: float = 1.0  # masked-out branch offsets D (keeps them well-posed)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"weight {f.name} must be finite and >= 0, got {v!r}")


@dataclass(frozen=True)
class ContingencyConfig:
    """Optimiser configuration. Defaults: dt 0.2 s (5 Hz replanning = 2 steps of the ``highway`` human
    model's 0.1 s), 2 Euler frames of 0.1 s per step (the closed-loop world then integrates with the
    very same frames, so plans execute exactly), N = 30 (6 s: at 6-8 m/s the robot covers the 20 m
    left-turn arc plus a 20-25 m approach; the reference's 8 s would cost ~1/3 more per solve)."""

    dt: float = 0.2
    horizon_steps: int = 30
    substeps: int = 2
    v_max: float = 10.0
    v_ref: float = 8.0
    a_min: float = -5.0
    a_max: float = 3.0
    steer_max: float = math.pi / 4
    discs: int = 3
    collision: str = "capsule"  # robot discs vs human capsule | "pairs": every disc pair | "softmin" of pairs
    softmin_tau: float = 0.25  # [m^2] softmin temperature: at most tau*log(discs^2) below the true min
    margin: float = 0.5  # [m] beyond the covering shapes: prediction error, and highway-env flags a
    #                      crash already when the cars would touch within one frame at their velocities
    margin_rate: float = 0.1  # [m/s] extra clearance per second of lead time (0.6 m at 6 s)
    corridor_margin: float = 0.0  # [m] shrinks the road-limit corridor
    slack_penalty: float = 1e4  # per m^2 of collision-constraint slack; any slack > 1e-6 = failure
    belief_floor: float = 1e-3  # cost weight floor of a branch (conditioning)
    prune_belief: float = 1e-2  # hypotheses with belief below this are not planned against
    warm_start: bool = True  # shifted previous primal solution as the initial guess
    warm_duals: bool = True  # ... and its shifted multipliers (Ipopt warm_start_init_point)
    warm_mu_init: float = 1e-3
    max_iter: int = 60  # deterministic cap of warm solves (they take 3-10); failures cost at most this
    max_iter_cold: int = 200  # cap of cold solves (first call, or warm start disabled)
    max_wall_s: float = 10.0  # safety net only (a wall-clock limit would make episodes machine-dependent)
    weights: CostWeights = field(default_factory=CostWeights)
    geometry: IntersectionGeometry = field(default_factory=IntersectionGeometry)
    hypotheses: tuple[str, ...] = HYPOTHESES
    ipopt: tuple[tuple[str, Any], ...] = ()  # extra Ipopt options, e.g. (("mu_strategy", "adaptive"),)
    goal_progress_m: float | None = None  # None: reward progress; else [m] route arc length of a goal:
    #                                       cost progress * |s_N - goal| (smoothed) instead (paper scene)

    def __post_init__(self) -> None:
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ValueError(msg)
        need(np.isfinite(self.dt) and 0.01 <= self.dt <= 2.0, f"dt must be in [0.01, 2] s, got {self.dt!r}")
        need(isinstance(self.horizon_steps, int) and 2 <= self.horizon_steps <= 200,
             f"horizon_steps must be an integer in [2, 200], got {self.horizon_steps!r}")
        need(isinstance(self.substeps, int) and 1 <= self.substeps <= 20,
             f"substeps must be an integer in [1, 20], got {self.substeps!r}")
        need(0 < self.v_max <= 40 and 0 <= self.v_ref <= self.v_max,
             f"need 0 < v_max <= 40 and 0 <= v_ref <= v_max, got {self.v_max!r}, {self.v_ref!r}")
        need(self.a_min < 0 < self.a_max, f"need a_min < 0 < a_max, got {self.a_min!r}, {self.a_max!r}")
        need(0 < self.steer_max < math.pi / 2, f"steer_max must be in (0, pi/2), got {self.steer_max!r}")
        need(self.margin >= 0 and self.corridor_margin >= 0 and self.margin_rate >= 0, "margins must be >= 0")
        need(0 < self.belief_floor < 0.1, f"belief_floor must be in (0, 0.1), got {self.belief_floor!r}")
        need(0 <= self.prune_belief < 0.5, f"prune_belief must be in [0, 0.5), got {self.prune_belief!r}")
        need(isinstance(self.max_iter, int) and self.max_iter >= 1, "max_iter must be an integer >= 1")
        need(isinstance(self.max_iter_cold, int) and self.max_iter_cold >= 1, "max_iter_cold must be an integer >= 1")
        need(self.max_wall_s > 0, "max_wall_s must be > 0")
        need(len(self.hypotheses) >= 1, "hypotheses must not be empty")
        need(self.collision in ("capsule", "softmin", "pairs"),
             f"collision must be 'capsule', 'pairs' or 'softmin', got {self.collision!r}")
        need(0 < self.softmin_tau <= 2.0, f"softmin_tau must be in (0, 2] m^2, got {self.softmin_tau!r}")
        DiscFootprint(VEHICLE_LENGTH, VEHICLE_WIDTH, self.discs)  # validates discs
        self.geometry.corridor_half_width(VEHICLE_WIDTH, self.corridor_margin)  # validates the margin


class _TreeNLP:
    """The parametric NLP, built once. Decision vector = Opti's ``x``; parameters = Opti's ``p``."""

    def __init__(self, cfg: ContingencyConfig) -> None:
        N, K, dt = cfg.horizon_steps, len(cfg.hypotheses), cfg.dt
        w = cfg.weights
        fp = DiscFootprint(VEHICLE_LENGTH, VEHICLE_WIDTH, cfg.discs)
        route = cfg.geometry.robot_route()
        hw = cfg.geometry.corridor_half_width(VEHICLE_WIDTH, cfg.corridor_margin)
        cap = CapsuleFootprint()
        reach_m = fp.radius + (cap.radius if cfg.collision == "capsule" else fp.radius)  # primitives' radii
        dmin2 = (reach_m + cfg.margin) ** 2
        # clearance grows with lead time (prediction error grows): (radii + margin + rate * t_k)^2, k = 1..N
        dmin2_k = ca.DM((reach_m + cfg.margin + cfg.margin_rate * dt * np.arange(1, N + 1)) ** 2).T
        opti = ca.Opti()
        self.g_blocks: list[int] = []  # constraint rows per time step, per subject_to call, in order

        def con(c: Any, rows_per_step: int) -> None:
            opti.subject_to(c)
            self.g_blocks.append(rows_per_step)
        Xv = [opti.variable(4, N) for _ in range(K)]  # states 1..N per branch
        U0 = opti.variable(2, N)
        D = [opti.variable(2, N) for _ in range(K - 1)]
        S = opti.variable(K, N)  # collision slack (m^2), exact L1 penalty: 0 whenever feasible
        x0, u_prev = opti.parameter(4), opti.parameter(2)
        pred = [opti.parameter(3, N + 1) for _ in range(K)]
        wts = opti.parameter(K)
        shared = opti.parameter(1, N + 1)  # 1 where state k is shared (k <= k_b)
        m = shared[:, 1:]  # control k shared iff state k+1 is
        U = [U0] + [U0 + ca.repmat(1 - m, 2, 1) * Dg for Dg in D]
        X = [ca.horzcat(x0, Xg) for Xg in Xv]
        J = 0
        for g in range(K):
            nxt = bicycle_step([X[g][i, :-1] for i in range(4)], [U[g][0, :], U[g][1, :]], dt,
                               cfg.substeps, VEHICLE_LENGTH, CASADI_OPS)
            con(Xv[g] == ca.vertcat(*nxt), 4)
            con(opti.bounded(0.0, Xv[g][3, :], cfg.v_max), 1)
            con(opti.bounded(cfg.a_min, U[g][0, :], cfg.a_max), 1)
            con(opti.bounded(-cfg.steer_max, U[g][1, :], cfg.steer_max), 1)
            s, e = route.frenet(Xv[g][0, :], Xv[g][1, :], CASADI_OPS)
            relax = 0 if g == 0 else _BIG * m
            con(e**2 - relax <= hw**2, 1)
            du = ca.diff(ca.horzcat(u_prev, U[g]), 1, 1)
            prog = (-w.progress * s[-1] if cfg.goal_progress_m is None
                    else w.progress * ca.sqrt((s[-1] - cfg.goal_progress_m) ** 2 + 1e-2))
            Jg = (w.lateral * ca.sumsqr(e) + w.speed * ca.sumsqr(Xv[g][3, :] - cfg.v_ref)
                  + prog + w.accel * ca.sumsqr(U[g][0, :]) + w.steer * ca.sumsqr(U[g][1, :])
                  + w.accel_rate * ca.sumsqr(du[0, :]) + w.steer_rate * ca.sumsqr(du[1, :]))
            if g > 0:
                Jg = Jg + w.branch_reg * ca.sum2(m * ca.sum1(D[g - 1] ** 2))
            J = J + wts[g] * Jg
        # collisions: state of branch sel(k, h) against prediction h, every disc pair
        sk = shared[:, 1:]
        for h in range(K):
            rx, ry, rpsi = (sk * Xv[0][i, :] + (1 - sk) * Xv[h][i, :] for i in range(3))
            hx, hy, hpsi = pred[h][0, 1:], pred[h][1, 1:], pred[h][2, 1:]
            pairs = []
            for cx, cy in fp.centres(rx, ry, rpsi, CASADI_OPS):
                if cfg.collision == "capsule":  # robot disc to the human's capsule segment
                    pairs.append(cap.distance2(cx, cy, hx, hy, hpsi, CASADI_OPS))
                    continue
                for qx, qy in fp.centres(hx, hy, hpsi, CASADI_OPS):
                    pairs.append((cx - qx) ** 2 + (cy - qy) ** 2)
            P = ca.vertcat(*pairs)  # (pairs, N) squared distances
            relax = S[h, :]
            if cfg.collision in ("pairs", "capsule"):
                con(ca.vec(P + ca.repmat(relax, P.shape[0], 1)) >= ca.vec(ca.repmat(dmin2_k, P.shape[0], 1)),
                    len(pairs))
            else:  # smooth min: tau-log-sum-exp, shifted by the exact min for stability; <= min(P)
                lo = ca.horzcat(*[ca.mmin(P[:, k]) for k in range(N)])
                soft = lo - cfg.softmin_tau * ca.log(ca.sum1(ca.exp(-(P - ca.repmat(lo, P.shape[0], 1))
                                                                    / cfg.softmin_tau)))
                con(soft + relax >= dmin2_k, 1)
        con(ca.vec(S) >= 0, K)
        opti.minimize(J + cfg.slack_penalty * ca.sum1(ca.sum2(S)))

        self.N, self.K = N, K
        self.var_shapes = [(4, N)] * K + [(2, N)] + [(2, N)] * (K - 1) + [(K, N)]
        self.offsets = np.cumsum([0] + [r * c for r, c in self.var_shapes])
        pack = ca.Function("pack_x", Xv + [U0] + D + [S], [opti.x])
        probe = pack(*[ca.DM(np.arange(o, o + r * c).reshape((r, c), order="F"))
                       for o, (r, c) in zip(self.offsets, self.var_shapes)])
        if not np.array_equal(np.array(probe).ravel(), np.arange(self.offsets[-1])):
            raise RuntimeError("unexpected Opti variable layout")  # guards the slicing below
        self.pack_p = ca.Function("pack_p", [x0, u_prev] + pred + [wts, shared], [opti.p])
        bounds = ca.Function("bounds", [opti.p], [opti.lbg, opti.ubg])
        lbg, ubg = bounds(np.zeros(opti.p.shape[0]))
        self.lbg, self.ubg = np.array(lbg).ravel(), np.array(ubg).ravel()
        # tolerances: constraint violation 5e-7 (unscaled; the planner itself rejects > 1e-6), scaled
        # optimality 1e-5 (the last iterations only polish the objective in the 7th digit)
        ipopt = {"print_level": 0, "sb": "yes", "max_iter": cfg.max_iter_cold, "tol": 1e-5,
                 "constr_viol_tol": 5e-7, "acceptable_constr_viol_tol": 5e-7,
                 "max_wall_time": cfg.max_wall_s, "linear_solver": "mumps", "mu_strategy": "adaptive",
                 # measured 12-15% less CPU per solve on this problem, same iterations and successes:
                 "fast_step_computation": "yes", "mumps_permuting_scaling": 0, "mumps_scaling": 0,
                 "mumps_pivot_order": 0}
        if K >= 3:  # three-way trees: no gradient-based NLP scaling (planner_bench: 21 -> 16 ms, 7.5 -> 6 iterations)
            ipopt["nlp_scaling_method"] = "none"
        ipopt.update(dict(cfg.ipopt))
        warm = dict(ipopt, max_iter=cfg.max_iter, warm_start_init_point="yes", mu_init=cfg.warm_mu_init,
                    warm_start_bound_push=1e-6, warm_start_mult_bound_push=1e-6,
                    warm_start_slack_bound_push=1e-6, warm_start_bound_frac=1e-6,
                    warm_start_slack_bound_frac=1e-6)
        warm.update(dict(cfg.ipopt))
        self.g_fun = ca.Function("g", [opti.x, opti.p], [opti.g])  # all constraints, for checks
        nlp = {"x": opti.x, "p": opti.p, "f": opti.f, "g": opti.g}
        common = {"expand": True, "print_time": False, "detect_simple_bounds": True, "calc_lam_p": False}
        try:
            self.solver = ca.nlpsol("contingency", "ipopt", nlp, dict(common, ipopt=ipopt))
            self.warm_solver = ca.nlpsol("contingency_warm", "ipopt", nlp, dict(common, ipopt=warm))
        except RuntimeError as exc:  # e.g. an unknown or ill-typed entry of cfg.ipopt
            raise ValueError(f"ipopt options {dict(cfg.ipopt)} rejected by Ipopt: {str(exc).splitlines()[-1]}") from None
        self.n_x, self.n_g = int(opti.x.shape[0]), int(opti.g.shape[0])
        if sum(self.g_blocks) * N != self.n_g:
            raise RuntimeError("unexpected Opti constraint layout")
        self.footprint, self.dmin2, self.route = fp, dmin2, route

    def unpack(self, xvec: np.ndarray) -> tuple[list[np.ndarray], np.ndarray, list[np.ndarray], np.ndarray]:
        """(states per branch (4, N), shared controls (2, N), branch offsets (2, N) each, slack (K, N))."""
        parts = [np.asarray(xvec[a:b]).reshape(shape, order="F")
                 for a, b, shape in zip(self.offsets[:-1], self.offsets[1:], self.var_shapes)]
        return parts[: self.K], parts[self.K], parts[self.K + 1:-1], parts[-1]

    def shift_duals(self, lam_g: np.ndarray, lam_x: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Multipliers of the previous solve moved ``j`` steps earlier (last column repeated)."""
        def shift_blocks(vec: np.ndarray, rows: Sequence[int]) -> np.ndarray:
            out, a = [], 0
            for r in rows:
                B = vec[a:a + r * self.N].reshape((r, self.N), order="F")
                out.append(np.hstack([B[:, j:], np.repeat(B[:, -1:], j, axis=1)]).ravel(order="F"))
                a += r * self.N
            return np.concatenate(out)
        return shift_blocks(lam_g, self.g_blocks), shift_blocks(lam_x, [r for r, _ in self.var_shapes])

    def pack(self, Xs: Sequence[np.ndarray], U0: np.ndarray, Ds: Sequence[np.ndarray],
             S: np.ndarray | None = None) -> np.ndarray:
        S = np.zeros((self.K, self.N)) if S is None else S
        return np.concatenate([np.asarray(a).ravel(order="F") for a in [*Xs, U0, *Ds, S]])


_NLP_CACHE: dict[ContingencyConfig, _TreeNLP] = {}


def _nlp_for(cfg: ContingencyConfig) -> _TreeNLP:
    """The NLP for ``cfg``, built once per configuration per process (planners share it)."""
    if cfg not in _NLP_CACHE:
        _NLP_CACHE[cfg] = _TreeNLP(cfg)
    return _NLP_CACHE[cfg]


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
    lam_g: np.ndarray
    lam_x: np.ndarray
    x: np.ndarray  # the NLP's solution vector and parameter vector (for checks)
    p: np.ndarray


class ContingencyPlanner(Planner):
    """Contingency-tree optimiser with a branch-time policy (see module docstring).

    policy: a :class:`~contingency.branching.BranchPolicy` (default safeguard-all);
    predictor: a :class:`~contingency.prediction.Predictor` (default route following at ``human_speed``);
    config: :class:`ContingencyConfig`; label: the registry name reported by :meth:`name`.
    """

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
        if len(self.config.hypotheses) <= 3:  # and every sub-tree, now rather than mid-episode
            hs = self.config.hypotheses
            for r in range(1, len(hs)):
                for sub in itertools.combinations(hs, r):
                    self._nlp_for(sub)
        self.reset()

    def _nlp_for(self, hyps: tuple[str, ...]) -> _TreeNLP:
        """The NLP over the hypotheses ``hyps`` (a subset of the configured ones, order kept)."""
        if hyps == self.config.hypotheses:
            return self._nlp
        return _nlp_for(replace(self.config, hypotheses=hyps))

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
        out = []
        for h in cfg.hypotheses:
            if h not in preds:
                raise ValueError(f"predictor returned no prediction for hypothesis {h!r}")
            p = np.asarray(preds[h], dtype=float)
            if p.shape != (cfg.horizon_steps + 1, 3) or not np.all(np.isfinite(p)):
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
        best, best_key = None, None
        for a in (cfg.a_max / 2, 0.0, -1.0, -2.5, cfg.a_min * 0.8):
            v = np.clip(v0 + a * t, 0.0, cfg.v_max)
            s = float(s0) + np.cumsum(0.5 * (np.r_[v0, v[:-1]] + v) * cfg.dt)
            poses = nlp.route.pose_at(s)
            clear = min(self._clearance(poses, p[1:]) for p in preds)
            key = (clear >= 0.1, s[-1] if clear >= 0.1 else clear)
            if best_key is None or key > best_key:
                best, best_key = (poses, v), key
        poses, v = best
        poses[:, 2] = x0[2] + np.unwrap(np.r_[wrap_angle(x0[2]), poses[:, 2]])[1:] - wrap_angle(x0[2])
        X = np.vstack([poses.T, v])
        U0 = np.zeros((2, N))
        return [X.copy() for _ in range(nlp.K)], U0, [np.zeros_like(U0) for _ in range(nlp.K - 1)]

    def _clearance(self, robot: np.ndarray, human: np.ndarray) -> float:
        """min over steps of the collision model's clearance (m) with the base margin."""
        cfg = self.config
        return float(np.min(collision_clearance(robot, human, cfg.collision, cfg.discs, cfg.margin)))

    def _warm_guess(self, inp: PlannerInput, hyps: tuple[str, ...]):
        """The last solution shifted to now, restricted to ``hyps`` if hypotheses were pruned since;
        None if it is too old or a hypothesis came back (a branch that ignored it is a bad start).
        Returns (guess, shift, same_hypotheses)."""
        last, cfg = self._last, self.config
        j = int(round((inp.time_s - last.time_s) / cfg.dt))
        if j < 1 or j >= cfg.horizon_steps or not set(hyps) <= set(last.hyps):
            return None
        def shift(A: np.ndarray) -> np.ndarray:
            return np.hstack([A[:, j:], np.repeat(A[:, -1:], j, axis=1)])
        if hyps == last.hyps:
            X_old, U0, Ds = last.Xs, shift(last.U0), [shift(D) for D in last.Ds]
        else:  # hypotheses were pruned: the kept branches remain feasible for their hypotheses
            src = [last.hyps.index(h) for h in hyps]
            X_old = [last.Xs[g] for g in src]
            U0 = shift(last.Us[src[0]])
            Ds = [shift(last.Us[g]) - U0 for g in src[1:]]
        Xs = []
        for X in X_old:
            Xn = shift(X)
            for k in range(cfg.horizon_steps - j, cfg.horizon_steps):  # extend by rolling out
                Xn[:, k] = bicycle_step(Xn[:, k - 1], [0.0, U0[1, k]], cfg.dt, cfg.substeps)
            Xn[2] += 2 * np.pi * np.round((inp.robot_state[2] - Xn[2, 0]) / (2 * np.pi))
            Xn[3] = np.clip(Xn[3], 0.0, cfg.v_max)
            Xs.append(Xn)
        return (Xs, U0, Ds), j, hyps == last.hyps

    def _start_in_collision(self, x0: np.ndarray, preds: list[np.ndarray]) -> bool:
        """The covering shapes overlap now (margin not counted): row 0 of a prediction is the human now."""
        cfg = self.config
        return any(collision_clearance(x0[None, :3], p[:1], cfg.collision, cfg.discs)[0] < 0 for p in preds)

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
        cfg, nlp = self.config, self._nlp
        N, K = cfg.horizon_steps, nlp.K
        if inp.belief.shape != (K,):
            raise ValueError(f"belief must have {K} entries ordered {cfg.hypotheses}, got {inp.belief.shape}")
        x0 = np.array(inp.robot_state, dtype=float)
        x0[3] = max(x0[3], 0.0)
        tb = inp.branch_time_s if inp.branch_time_s is not None else float(self.policy.branch_time_s(inp))
        kb = steps_from_branch_time(tb, cfg.dt, N)
        preds = self._predictions(inp)
        if self._start_in_collision(x0, preds):
            return self._fallback(inp, "start-in-collision", tb, kb, 0.0, 0)
        shared = (np.arange(N + 1) <= kb).astype(float)
        # hypotheses the belief has ruled out are dropped: the tree is built over the others only
        keep = [g for g in range(K) if inp.belief[g] >= cfg.prune_belief] or list(range(K))
        hyps = tuple(cfg.hypotheses[g] for g in keep)
        nlp = self._nlp_for(hyps)
        b = inp.belief[keep] / inp.belief[keep].sum()
        w = (b + cfg.belief_floor) / (1.0 + len(keep) * cfg.belief_floor)
        kpreds = [preds[g] for g in keep]
        p = np.array(nlp.pack_p(x0, self._u_prev, *[q.T for q in kpreds], w, shared[None, :])).ravel()
        warm = self._warm_guess(inp, hyps) if (cfg.warm_start and self._last is not None) else None
        if warm is None:
            guess, solver, duals = self._cold_guess(x0, kpreds, nlp), nlp.solver, {}
        else:
            guess, j, same = warm
            solver, duals = nlp.solver, {}  # after pruning: primal guess only (other multipliers)
            if cfg.warm_duals and same:
                lam_g, lam_x = nlp.shift_duals(self._last.lam_g, self._last.lam_x, j)
                solver, duals = nlp.warm_solver, {"lam_g0": lam_g, "lam_x0": lam_x}
        t0 = time.perf_counter()
        try:
            res = solver(x0=nlp.pack(*guess), p=p, lbg=nlp.lbg, ubg=nlp.ubg, **duals)
            stats = solver.stats()
            ok = bool(stats.get("success", False))
            status = str(stats.get("return_status", "unknown"))
            iters = int(stats.get("iter_count", 0))
            xopt = np.array(res["x"]).ravel()
            g = np.array(res["g"]).ravel()
            viol = float(max(np.max(nlp.lbg - g, initial=0.0), np.max(g - nlp.ubg, initial=0.0)))
            slack = float(np.max(nlp.unpack(xopt)[3])) if np.all(np.isfinite(xopt)) else math.inf
            ok = ok and bool(np.all(np.isfinite(xopt))) and viol <= _CONSTRAINT_TOL
            if ok and slack > _CONSTRAINT_TOL:  # converged, but only by giving up clearance
                ok = False
                status = f"collision-infeasible (slack {slack:.2e} m^2)"
            elif not ok and status == "Solve_Succeeded":
                status = f"constraint-violation {viol:.2e}"
        except RuntimeError as exc:  # CasADi evaluation errors: never propagate
            ok, status, iters, xopt = False, f"error: {exc}", 0, None
        solve_ms = (time.perf_counter() - t0) * 1e3
        if not ok:
            return self._fallback(inp, status, tb, kb, solve_ms, iters)
        Xs, U0, Ds, _ = nlp.unpack(xopt)
        m = shared[1:]
        Us = [U0] + [U0 + (1 - m) * D for D in Ds]
        times = inp.time_s + cfg.dt * np.arange(N + 1)
        full = [np.hstack([x0[:, None], X]).T for X in Xs]  # (N+1, 4) per branch
        plan = Plan(
            shared=Trajectory(times[: kb + 1], full[0][: kb + 1], U0[:, :kb].T),
            branches={h: Trajectory(times[kb:], full[g][kb:], Us[g][:, kb:].T) for g, h in enumerate(hyps)},
            predictions={h: preds[g] for g, h in enumerate(cfg.hypotheses)},
        )
        out = PlannerOutput(float(U0[0, 0]), float(U0[1, 0]), plan, PlannerDiagnostics(
            solve_ms=solve_ms, status=status, success=True, iterations=iters, fallback=None,
            branch_time_s=tb, k_b=kb))
        #: the whole tree of the last successful solve: hypothesis -> (states (N+1, 4), controls (N, 2))
        self.last_tree = {h: (full[g], Us[g].T.copy()) for g, h in enumerate(hyps)}
        self._last = _LastPlan(inp.time_s, U0[:, :kb].T.copy(), plan, hyps, Xs, U0, Ds, Us,
                               np.array(res["lam_g"]).ravel(), np.array(res["lam_x"]).ravel(), xopt, p)
        self._u_prev = U0[:, 0].copy()
        return out

    def last_constraint_violation(self) -> float:
        """Largest violation of any NLP constraint (dynamics, bounds, road, collision) at the last
        accepted solution, re-evaluated by CasADi; nan if there is none."""
        if self._last is None:
            return math.nan
        nlp = self._nlp_for(self._last.hyps)
        g = np.array(nlp.g_fun(self._last.x, self._last.p)).ravel()
        return float(max(np.max(nlp.lbg - g, initial=0.0), np.max(g - nlp.ubg, initial=0.0)))

    def with_config(self, **changes: Any) -> "ContingencyPlanner":
        """A new planner with the same policy and predictor and ``config`` fields replaced."""
        return ContingencyPlanner(self.policy, self.predictor, replace(self.config, **changes), label=self._label)
