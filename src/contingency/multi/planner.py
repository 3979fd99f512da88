"""The contingency planner of several humans (:class:`MultiHumanPlanner`): a nested tree that branches on
each human at that human's own branch time (:mod:`contingency.multi.tree`, :mod:`contingency.multi.nlp`).

Per human i: a branch-time policy (the single-human ones of :mod:`contingency.planners.branching`, each with
that human's own TTL oracle), its kept goals (belief >= ``prune_belief``) and its predictions (route
following on its approach, :class:`RotatedPredictor`). Policies by planner name (:data:`MULTI_PLANNERS`):
``safeguard-all`` (never branch), ``heuristic`` (0.3265 s for every human), ``max-ttl`` (each human's
worst-case TTL at the episode start, counted down), ``adaptive-ttl`` (re-queried every replan) and
``joint-branch`` (one branch on every human at ``max_i`` of the max-ttl times: the ablation). Leaf weights
are the product beliefs. Frame: highway-env's intersection frame; m, s, rad.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from contingency.human.occupancy import SetPrediction
from contingency.multi.nlp import NestedTreeNLP, nested_nlp_for
from contingency.multi.rti import nested_rti_for
from contingency.multi.scenes import MULTI_PLANNERS
from contingency.multi.tree import NestedTree, nested_tree
from contingency.planners.base import PlannerDiagnostics, PlannerOutput
from contingency.planners.branching import (HEURISTIC_BRANCH_TIME_S, AdaptiveTTL, BranchPolicy, FixedBranchTime,
                                            MaxTTLAtStart, SafeguardAll, steps_from_branch_time)
from contingency.planners.contingency.config import ContingencyConfig
from contingency.planners.contingency.planner import ContingencyPlanner, _shift
from reach.scenarios.approaches import to_approach, to_world

__all__ = ["MultiPlannerInput", "TreePlan", "MultiHumanPlanner", "RotatedPredictor", "MULTI_PLANNERS", "check_config"]



@dataclass(frozen=True)
class MultiPlannerInput:
    """time_s (s); robot_state (4,) [x, y, heading, speed]; human_states (H, 3) world poses; beliefs: per human
    its belief over its goals (clipped for the optimiser); beliefs_exact: as learnt (the TTL policies read it)."""

    time_s: float
    robot_state: np.ndarray
    human_states: np.ndarray
    beliefs: tuple
    beliefs_exact: tuple | None = None


@dataclass(frozen=True)
class _HumanView:
    """One human's view of a :class:`MultiPlannerInput` (what a single-human branch policy reads)."""

    time_s: float
    human_state: np.ndarray
    belief: np.ndarray
    belief_exact: np.ndarray | None


@dataclass(frozen=True)
class TreePlan:
    """A nested contingency tree: per leaf (joint hypothesis ``names[l]``) its states (N+1, 4) and controls
    (N, 2) at ``times_s`` (N+1,); ``tree`` says which leaves share which controls; ``branch_times_s`` per human
    (s from the plan's time); ``predictions[i][goal]`` the poses (N+1, 3) planned against."""

    times_s: np.ndarray
    names: tuple
    states: np.ndarray
    controls: np.ndarray
    tree: NestedTree
    branch_times_s: tuple
    predictions: tuple


class RotatedPredictor:
    """A north-approach predictor (``predict(x (3,), steps, dt)``) for a human on approach ``k`` quarter turns
    away: the pose is rotated back, predicted, and the predictions rotated to the world frame."""

    def __init__(self, base: Any, k: int) -> None:
        self.base, self.k = base, int(k)

    def predict(self, human_state: np.ndarray, steps: int, dt: float) -> dict[str, np.ndarray]:
        out = self.base.predict(to_approach(np.asarray(human_state, dtype=float), self.k), steps, dt)
        return {h: to_world(np.asarray(p, dtype=float), self.k) for h, p in out.items()}

    def predict_sets(self, human_state: np.ndarray, steps: int, dt: float) -> dict[str, Any]:
        """The base's covers (``predict_sets``) with their capsule poses rotated (inflations unchanged)."""
        out = self.base.predict_sets(to_approach(np.asarray(human_state, dtype=float), self.k), steps, dt)
        return {h: SetPrediction(to_world(np.asarray(sp.poses, dtype=float), self.k), np.asarray(sp.inflation))
                for h, sp in out.items()}


def check_config(config: ContingencyConfig) -> ContingencyConfig:
    """``config`` if the nested tree can plan with it (ValueError otherwise: the plan library is one human's)."""
    if config.solver == "rti" and config.rti_cold == "library":
        raise ValueError("rti_cold must be 'ipopt' or 'sqp' for several humans (no plan library of nested "
                         f"trees), got {config.rti_cold!r}")
    return config


def _policies(name: str, oracles: Sequence[Any], branch_time_s: float) -> list[BranchPolicy]:
    if name == "safeguard-all":
        return [SafeguardAll() for _ in oracles]
    if name == "heuristic":
        return [FixedBranchTime(branch_time_s) for _ in oracles]
    if name in ("max-ttl", "joint-branch"):
        return [MaxTTLAtStart(o) for o in oracles]
    if name == "adaptive-ttl":
        return [AdaptiveTTL(o) for o in oracles]
    raise ValueError(f"unknown planner {name!r} for several humans; valid: {', '.join(MULTI_PLANNERS)}")


@dataclass
class _Last:
    time_s: float
    key: tuple
    Xs: list
    U0: np.ndarray
    Ds: list
    lam_g: np.ndarray
    lam_x: np.ndarray
    first: np.ndarray  # (k_min, 2): the controls every leaf shares


class MultiHumanPlanner:
    """The nested-tree contingency planner (see the module docstring).

    ``goals[i]``: human i's goal names; ``predictors[i]``: its predictor (world poses); ``oracles[i]``: its TTL
    oracle (``branch_time_s(x_h, b)`` at world poses; only the TTL planners read it); ``config``: the
    optimiser's :class:`ContingencyConfig` (path predictions, Ipopt). ``policies``: one branch-time policy
    per human (:class:`~contingency.planners.branching.BranchPolicy`, reading that human's view of the input)
    instead of those of planner ``name`` (then any name: a plug-in's nested tree with its own branch times).
    """

    returns_contingency_plan = True

    def __init__(self, name: str, goals: Sequence[Sequence[str]], predictors: Sequence[Any],
                 oracles: Sequence[Any] | None = None, config: ContingencyConfig | None = None,
                 branch_time_s: float = HEURISTIC_BRANCH_TIME_S, policies: Sequence[BranchPolicy] | None = None) -> None:
        self.config = check_config(config or ContingencyConfig())
        self.goals = tuple(tuple(g) for g in goals)
        if len(predictors) != len(self.goals):
            raise ValueError(f"one predictor per human: {len(self.goals)} humans, {len(predictors)} predictors")
        self.predictors = list(predictors)
        self._name = name
        oracles = list(oracles) if oracles is not None else [None] * len(self.goals)
        if policies is None:
            self.policies = _policies(name, oracles, branch_time_s)
        elif len(policies) != len(self.goals) or not all(callable(getattr(q, "branch_time_s", None)) for q in policies):
            raise ValueError(f"policies must be one branch-time policy (with branch_time_s) per human: {len(self.goals)} "
                             f"humans, got {policies!r}")
        else:
            self.policies = list(policies)
        self._guess_margins = None  # ContingencyPlanner._cold_guess reads it (path form: none)
        self._times = self.config.dt * np.arange(self.config.horizon_steps + 1)
        self._nlps: dict[tuple, NestedTreeNLP] = {}  # tree shape -> its NLP (this planner's configuration)
        self.rti_solves = 0  #: plans attempted by real-time iterations (solver "rti"), since construction
        self.rti_fallbacks = 0  #: ... of which were replaced by Ipopt's (constraint check or QP failure)
        self.rti_rescues = 0  #: ... of which were saved from that by the merit-steered SQP (``rti_rescue``)
        self.reset()

    def name(self) -> str:
        return self._name

    def reset(self) -> None:
        for p in self.policies:
            if callable(getattr(p, "reset", None)):
                p.reset()
        self._last: _Last | None = None
        self._u_prev = np.zeros(2)

    # ------------------------------------------------------------------ the tree of this call
    def branch_times(self, inp: MultiPlannerInput) -> list[float]:
        """Each human's branch time (s from now): its policy's; ``joint-branch``: the max over humans."""
        exact = inp.beliefs_exact or inp.beliefs
        t = [float(p.branch_time_s(_HumanView(inp.time_s, np.asarray(x), np.asarray(b), np.asarray(be))))
             for p, x, b, be in zip(self.policies, inp.human_states, inp.beliefs, exact)]
        if self._name == "joint-branch":
            t = [max(t)] * len(t)
        return t

    def _problem(self, inp: MultiPlannerInput, tb: list[float]):
        cfg = self.config
        N = cfg.horizon_steps
        kept, weights = [], []
        for gs, b in zip(self.goals, inp.beliefs):
            b = np.asarray(b, dtype=float)
            keep = [g for g, v in enumerate(b) if v >= cfg.prune_belief] or list(range(len(gs)))
            kept.append(keep)
            bk = b[keep] / b[keep].sum()
            weights.append(bk)
        steps = [steps_from_branch_time(t, cfg.dt, N) for t in tb]
        tree = nested_tree([[gs[g] for g in keep] for gs, keep in zip(self.goals, kept)], steps)
        nlp = self._nlps.get(tree.shape)
        if nlp is None:  # (the process-wide cache keys on the whole configuration: looked up once per shape)
            nlp = self._nlps[tree.shape] = nested_nlp_for(cfg, tree.shape)
        preds_h = [p.predict(np.asarray(x, dtype=float), N, cfg.dt) for p, x in zip(self.predictors, inp.human_states)]
        slots, infl = [], []
        M = cfg.set_capsules
        sets = [p.predict_sets(np.asarray(x, dtype=float), N, cfg.dt) for p, x in zip(self.predictors, inp.human_states)] \
            if M else None
        for i in tree.order:
            for g in kept[i]:
                name = self.goals[i][g]
                if M:  # set form: M capsules and their inflations per slot
                    sp = sets[i][name]
                    poses, r = np.asarray(sp.poses, dtype=float), np.asarray(sp.inflation, dtype=float)
                    if poses.shape != (M, N + 1, 3) or r.shape != (M, N + 1) or not (np.isfinite(poses).all()
                                                                                     and np.isfinite(r).all()):
                        raise ValueError(f"set prediction of human {i} goal {name!r} must be finite ({M}, N+1, 3) poses "
                                         f"and ({M}, N+1) inflations")
                    slots += list(poses)
                    infl += list(r)
                    continue
                p = np.asarray(preds_h[i][name], dtype=float)
                if p.shape != (N + 1, 3) or not np.isfinite(p).all():
                    raise ValueError(f"prediction of human {i} goal {name!r} must be finite (N+1, 3)")
                slots.append(p)
        self._guess_margins = np.concatenate([r[1:] for r in infl]) if M else None
        w = np.array([np.prod([weights[i][leaf[i]] for i in range(len(leaf))]) for leaf in tree.leaves])
        w = (w + cfg.belief_floor) / (1.0 + len(w) * cfg.belief_floor)
        masks = np.ones((tree.n_leaves, N + 1))
        for l in range(1, tree.n_leaves):
            masks[l] = (np.arange(N + 1) <= tree.share[l]).astype(float)
        x0 = np.array(inp.robot_state, dtype=float)
        x0[3] = max(x0[3], 0.0)
        p = nlp.pack_params(x0, self._u_prev, slots, w, masks, infl)
        key = (tree.shape, tree.order, tuple(tuple(k) for k in kept))
        return tree, nlp, slots, masks, x0, p, key, preds_h, kept

    # ------------------------------------------------------------------ solve
    def plan(self, inp: MultiPlannerInput) -> PlannerOutput:
        """Plan, time the call (``wall_ms``) and never raise on a solver failure (fallback instead)."""
        t0 = time.perf_counter()
        out = self.compute_plan(inp)
        d = out.diagnostics
        return PlannerOutput(out.acceleration, out.steering, out.plan,
                             PlannerDiagnostics(**{**d.__dict__, "wall_ms": (time.perf_counter() - t0) * 1e3}))

    def compute_plan(self, inp: MultiPlannerInput) -> PlannerOutput:
        cfg = self.config
        tb = self.branch_times(inp)
        tree, nlp, slots, masks, x0, p, key, preds_h, kept = self._problem(inp, tb)
        warm = self._warm(inp, key)
        t0 = time.perf_counter()
        # the single-human tree's solves and checks; tree.share merges each leaf's copy of its shared states
        if cfg.solver == "rti":
            ok, status, iters, xopt, lams = self._solve_rti(nlp, p, tree.share, x0, slots, warm)
        else:
            ok, status, iters, xopt, lams = self._solve_ipopt(nlp, p, tree.share,
                                                              self._ipopt_start(nlp, x0, slots, warm))
        if not ok and warm is not None:  # a shifted start can stall (set covers move between replans more than a
            # path does): Ipopt's cold solve from the collision-free guess, as the single-human planner does
            ok, st, it2, xopt, lams = self._solve_ipopt(nlp, p, tree.share, self._ipopt_start(nlp, x0, slots, None))
            status, iters = f"{status}; cold: {st}", iters + it2
        solve_ms = (time.perf_counter() - t0) * 1e3
        kmin = min(tree.steps)
        diag = dict(solve_ms=solve_ms, status=status, success=ok, iterations=iters, branch_time_s=min(tb), k_b=kmin)
        if not ok:
            return self._fallback(inp, diag)
        Xs, U0, Ds, _ = nlp.unpack(xopt)
        Us = nlp.controls(U0, Ds, masks)
        N = cfg.horizon_steps
        states = np.empty((tree.n_leaves, N + 1, 4))
        states[:, 0] = x0
        for l, X in enumerate(Xs):
            states[l, 1:] = X.T
        plan = TreePlan(inp.time_s + self._times, tuple(tree.names()), states, np.stack([U.T for U in Us]), tree,
                        tuple(tb), tuple({self.goals[i][g]: preds_h[i][self.goals[i][g]] for g in kept[i]}
                                         for i in range(len(self.goals))))
        self._last = _Last(inp.time_s, key, Xs, U0, Ds, *(lams or (None, None)), U0[:, :kmin].T.copy())
        self._u_prev = U0[:, 0].copy()
        return PlannerOutput(float(U0[0, 0]), float(U0[1, 0]), plan, PlannerDiagnostics(fallback=None, **diag))

    def _warm(self, inp: MultiPlannerInput, key: tuple):
        """((states, U0, V_l blocks), j, True): the last plan shifted by j >= 1 steps if it was of the same tree,
        else None (a cold start) (:meth:`ContingencyPlanner._ipopt_start` and ``_solve_rti`` take it)."""
        cfg, last = self.config, self._last
        if cfg.warm_start and last is not None and last.key == key:
            j = int(round((inp.time_s - last.time_s) / cfg.dt))
            if 1 <= j < cfg.horizon_steps:
                U0 = _shift(last.U0, j)
                Xs = self._shifted_states(last.Xs, U0, j, float(inp.robot_state[2]))
                return (Xs, U0, [_shift(D, j) for D in last.Ds]), j, True
        return None

    # the single-human planner's solver steps, run on the nested NLP (they read config, _last (lam_g, lam_x),
    # _guess_margins and the rti_* counters, which this planner keeps under the same names)
    _solve_ipopt = ContingencyPlanner._solve_ipopt
    _ipopt_start = ContingencyPlanner._ipopt_start
    _solve_rti = ContingencyPlanner._solve_rti
    _rti_cold_start = ContingencyPlanner._rti_cold_start
    _cold_guess = ContingencyPlanner._cold_guess
    _shifted_states = ContingencyPlanner._shifted_states

    def _rti_for(self, nlp: NestedTreeNLP):
        """The real-time iterations of the nested chain (:mod:`contingency.multi.rti`)."""
        return nested_rti_for(self.config, nlp)

    def _fallback(self, inp: MultiPlannerInput, diag: dict) -> PlannerOutput:
        """The rest of the last plan's controls every leaf shared, else brake."""
        cfg, last = self.config, self._last
        if last is not None:
            j = int(round((inp.time_s - last.time_s) / cfg.dt))
            if 0 <= j < len(last.first):
                a, d = last.first[j]
                self._u_prev = np.array([a, d])
                return PlannerOutput(float(a), float(d), None, PlannerDiagnostics(fallback="shared-segment", **diag))
        v = float(inp.robot_state[3])
        a = max(cfg.a_min, -max(v, 0.0) / cfg.dt)
        d = float(np.clip(self._u_prev[1], -cfg.steer_max, cfg.steer_max))
        self._u_prev = np.array([a, d])
        return PlannerOutput(a, d, None, PlannerDiagnostics(fallback="brake", **diag))


def leaf_controls(plan: TreePlan, decided: Mapping[int, str]) -> np.ndarray:
    """The controls (N, 2) of the first leaf whose goals agree with ``decided`` (human -> goal name)."""
    idx = {i: plan.tree.goals[i].index(g) for i, g in decided.items() if g in plan.tree.goals[i]}
    return plan.controls[plan.tree.consistent(idx)]
