"""Receding-horizon benchmark of the nested contingency tree of several humans (planner_bench.py's keys
two_human_* and three_human_*; also runnable alone).

The closed loop of planner_bench.py with two or three humans: the robot (kinematic bicycle) on its approach,
the humans on their true routes at 6 m/s (pure pursuit), one belief per human updated by Bayes' rule with the
Gaussian heading likelihood of planner_bench.py. Two humans: the two-oncoming platoon (north approach, y0 -25 and
-35 m); three humans: the platoon and a car on the west approach (two goals, straight / left). Each human has its
own fixed branch time counted down from t = 0 (``max-ttl`` with constant per-human oracles: 0.6, 1.4, 1.0 s), so
the tree branches on the humans at different steps. ``*_tree_median_ms`` is the median wall time of
``MultiHumanPlanner.plan`` over the solves of the full tree (every leaf kept: 4 with two humans, 8 with three);
``*_single_ratio`` divides it by the same run's single-human two-branch median (planner_bench.py's
median_ms_tree, passed in). ``*_rti_*``: the same inputs replayed to a planner with ``solver="rti"`` (the
nested chain of :mod:`contingency.multi.rti`; a second pass, the chains built): ``*_rti_tree_median_ms`` over
its full-tree replans that real-time iterations planned (cold plans are Ipopt's), ``*_rti_median_steps`` SQP
steps per replan, ``*_rti_one_step_replans`` of its full-tree replans those done in one step,
``*_tree_median_iterations`` Ipopt's iterations per full-tree solve (median), ``*_tree_eval_share`` the share
of a warm full-tree plan's wall time spent in CasADi's evaluations of the NLP's functions (median; the rest:
Ipopt's linear algebra, MUMPS, and the planner), ``*_rti_fallbacks`` replans
Ipopt planned instead, ``*_rti_speedup`` the Ipopt median over the RTI median; ``*_rti_tree_qp_median_ms`` /
``*_rti_chain_qp_median_ms``: the full tree's QPs of that replay (recorded in a third, untimed pass; at most
60) solved again by the tree QP (:mod:`contingency.multi.tree_qp`) and by the chain's own stage-QP solver,
``*_rti_tree_qp_speedup`` their ratio, ``*_rti_tree_qp_objective_gap_max`` the largest relative difference
of the two optima.

    python experiments/benchmarks/multi_bench.py [--steps 40] [--no-rti] [--ipopt KEY=VALUE ...]
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import time
from dataclasses import replace

import casadi as ca
import numpy as np

from contingency.human.prediction import RouteFollowingPredictor
from contingency.multi.nlp import nested_nlp_for
from contingency.multi.planner import MultiHumanPlanner, MultiPlannerInput, RotatedPredictor
from contingency.multi.rti import nested_rti_for
from contingency.multi.tree_qp import TreeQP
from contingency.planners.contingency import ContingencyConfig
from contingency.road.bicycle import bicycle_step
from contingency.road.geometry import HYPOTHESES, wrap_angle
from reach.scenarios.approaches import to_world

SIGMA = 0.05  # rad: the heading likelihood's width (planner_bench.py's)
TIMES = (0.6, 1.4, 1.0)  # s: the humans' branch times
HUMANS = ((0, -25.0), (0, -35.0), (3, -25.0))  # (quarter turns of the approach, y0 in its own frame)
SCENARIOS = (  # (robot y0, robot speed, true goals of the humans)
    (30.0, 7.0, ("straight", "left", "straight")),
    (30.0, 7.0, ("left", "straight", "left")),
    (40.0, 5.0, ("straight", "straight", "left")),
)


class _Const:
    def __init__(self, t: float) -> None:
        self.t = t

    def branch_time_s(self, x_h, b) -> float:
        return self.t


def _planner(n_humans: int, cfg: ContingencyConfig) -> MultiHumanPlanner:
    preds = [RotatedPredictor(RouteFollowingPredictor(6.0, cfg.geometry, HYPOTHESES), k) for k, _ in HUMANS[:n_humans]]
    return MultiHumanPlanner("max-ttl", [HYPOTHESES] * n_humans, preds, [_Const(t) for t in TIMES[:n_humans]],
                             config=cfg)


class _RecordQPs:
    """Stands in for a chain's tree QP: solves with it and keeps a copy of every QP it was given."""

    def __init__(self, tree_qp: TreeQP) -> None:
        self.tree_qp, self.qps = tree_qp, []

    def solve(self, *qp):
        self.qps.append(tuple(np.array(a, dtype=float, copy=True) for a in qp))
        return self.tree_qp.solve(*qp)


def _qp_keys(chain, qps: list) -> dict:
    """The full tree's QPs of the timed replay, each solved again by the tree QP and by the chain's own
    stage-QP solver (``rti_qp="riccati"`` of one human), alternately: medians, their ratio, and the largest
    relative difference of the two objectives."""
    tree_ms, chain_ms, gap = [], [], 0.0
    for H, grad, A, lba, uba, lbx, ubx, w, masks in qps:
        t0 = time.perf_counter()
        dw, status, _ = chain._tree_qp.solve(H, grad, A, lba, uba, lbx, ubx, w, masks)
        t1 = time.perf_counter()
        ref = chain.qp(H, grad, A, lba, uba, lbx, ubx)[0].copy()
        t2 = time.perf_counter()
        tree_ms.append((t1 - t0) * 1e3)
        chain_ms.append((t2 - t1) * 1e3)
        if status == 0 and chain.qp.stats()["success"]:
            Hd = np.array(ca.DM(chain.h_sp, H))
            f = [0.5 * d @ Hd @ d + grad @ d for d in (ref, dw)]
            gap = max(gap, abs(f[1] - f[0]) / max(abs(f[0]), 1.0))
    if not qps:
        return {}
    mt, mc = float(np.median(tree_ms)), float(np.median(chain_ms))
    return {"tree_qp_median_ms": round(mt, 3), "chain_qp_median_ms": round(mc, 3), "tree_qp_speedup": round(mc / mt, 2),
            "tree_qp_objective_gap_max": float(f"{gap:.2e}"), "tree_qps": len(qps)}


_EVALS = ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")


def _eval_totals(nlp) -> tuple[float, int] | None:
    """(s in CasADi's evaluations of the NLP's functions, Hessian evaluations) of the warm-start solver so far
    (CasADi adds them up over calls), None before its first call."""
    if nlp is None:
        return None
    try:
        st = nlp.warm.stats()
    except RuntimeError:  # not called yet
        return None
    return float(sum(st.get(f"t_wall_{k}", 0.0) for k in _EVALS)), int(st.get("n_call_nlp_hess_l", 0))


def _replay_rti(inputs: list, n_humans: int, cfg: ContingencyConfig) -> dict:
    """The same inputs to a planner with solver "rti" (its own plans warm-start it): times of its full-tree
    replans (shifted plans: a cold one is Ipopt's, as ``rti_cold="ipopt"`` says), SQP steps and fallbacks."""
    rcfg = replace(cfg, solver="rti")
    planner = _planner(n_humans, rcfg)
    chain = nested_rti_for(rcfg, nested_nlp_for(rcfg, (2,) * n_humans)).chain  # the full tree's
    for run in ("build", "timed", "record"):  # the chains are built once per tree shape and process; the
        # QPs of the full tree are recorded in a third pass, untimed
        if run == "record":
            keep = (ms, steps, ok, planner.rti_fallbacks, planner.rti_rescues)
            chain._tree_qp = _RecordQPs(chain._tree_qp or TreeQP(chain))
        ms, steps, ok = [], [], []
        planner.rti_fallbacks = planner.rti_rescues = 0
        for scenario in inputs:
            planner.reset()
            for inp in scenario:
                out = planner.plan(inp)
                d = out.diagnostics
                ok.append(d.success)
                if out.plan is not None and len(out.plan.names) == 2 ** n_humans and d.status == "rti":
                    ms.append(d.wall_ms)
                    steps.append(d.iterations)
    recorder, chain._tree_qp = chain._tree_qp, chain._tree_qp.tree_qp
    ms, steps, ok, planner.rti_fallbacks, planner.rti_rescues = keep
    return {**{f"rti_{k}": v for k, v in _qp_keys(chain, recorder.qps[:60]).items()},
            "rti_tree_median_ms": round(float(np.median(ms)), 2) if ms else None,
            "rti_tree_p95_ms": round(float(np.percentile(ms, 95)), 2) if ms else None,
            "rti_tree_solves": len(ms), "rti_median_steps": float(np.median(steps)) if steps else None,
            "rti_one_step_replans": int(np.sum(np.array(steps) == 1)),
            "rti_fallbacks": planner.rti_fallbacks, "rti_rescues": planner.rti_rescues,
            "rti_success_rate": round(float(np.mean(ok)), 4)}


def run(steps: int, n_humans: int, horizon: int = 30, rti: bool = True, ipopt: tuple = ()) -> dict:
    """Times of the nested tree over the scenarios (see the module docstring); ``rti``: the same inputs
    replayed to a real-time-iteration planner (keys ``rti_*``); ``ipopt``: extra Ipopt options ((key, value),
    ...; ``ContingencyConfig.ipopt``)."""
    cfg = ContingencyConfig(horizon_steps=horizon, ipopt=tuple(ipopt))
    planner = _planner(n_humans, cfg)
    preds = planner.predictors
    full = 2 ** n_humans
    ms, tree_ms, tree_it, ok, inputs, evals = [], [], [], [], [], []
    shape = (2,) * n_humans
    for ry, rv, goals in SCENARIOS:
        planner.reset()
        inputs.append([])
        x = np.array([2.0, ry, -math.pi / 2, rv])
        hs = np.array([to_world(np.array([-2.0, y0, math.pi / 2]), k) for k, y0 in HUMANS[:n_humans]])
        bs = [np.full(2, 0.5) for _ in range(n_humans)]
        for step in range(steps):
            inp = MultiPlannerInput(step * cfg.dt, x.copy(), hs.copy(), tuple(b.copy() for b in bs))
            inputs[-1].append(inp)
            e0 = _eval_totals(planner._nlps.get(shape))
            out = planner.plan(inp)
            d = out.diagnostics
            ms.append(d.wall_ms)
            ok.append(d.success)
            if out.plan is not None and len(out.plan.names) == full:
                tree_ms.append(d.wall_ms)
                tree_it.append(d.iterations)
                e1 = _eval_totals(planner._nlps.get(shape))
                if e0 is not None and e1 is not None and e1[1] > e0[1]:  # a warm Ipopt solve of the full tree
                    evals.append((e1[0] - e0[0]) * 1e3 / d.wall_ms)
            x = np.array(bicycle_step(x, [out.acceleration, out.steering], cfg.dt, cfg.substeps))
            x[3] = max(x[3], 0.0)
            for i, p in enumerate(preds):  # the human along its true route; Bayes on the observed heading
                one = p.predict(hs[i], 1, cfg.dt)
                nxt = one[goals[i]][1]
                like = np.array([math.exp(-0.5 * (wrap_angle(one[g][1, 2] - nxt[2]) / SIGMA) ** 2) for g in HYPOTHESES])
                b = np.clip(bs[i] * like / max(float(np.sum(bs[i] * like)), 1e-300), 1e-9, 1.0)
                bs[i] = b / b.sum()
                hs[i] = nxt
    med = float(np.median(tree_ms)) if tree_ms else None
    return {"solves": len(ms), "tree_solves": len(tree_ms), "leaves": full,
            "tree_median_ms": round(med, 2) if med is not None else None,
            "tree_p95_ms": round(float(np.percentile(tree_ms, 95)), 2) if tree_ms else None,
            "tree_median_iterations": float(np.median(tree_it)) if tree_it else None,
            "tree_eval_share": round(float(np.median(evals)), 3) if evals else None,
            "median_ms": round(float(np.median(ms)), 2), "success_rate": round(float(np.mean(ok)), 4),
            **(_replay_rti(inputs, n_humans, cfg) if rti else {})}


def multi_keys(steps: int, horizon: int = 30, single_tree_ms: float | None = None, rti: bool = True,
               ipopt: tuple = ()) -> dict:
    """planner_bench.py's keys of several humans (see the module docstring)."""
    two, three = run(steps, 2, horizon, rti, ipopt), run(steps, 3, horizon, rti, ipopt)
    ratio = (lambda v: round(v / single_tree_ms, 2) if v is not None and single_tree_ms else None)
    speedup = (lambda r: round(r["tree_median_ms"] / r["rti_tree_median_ms"], 2)
               if r["tree_median_ms"] and r.get("rti_tree_median_ms") else None)
    return {"two_human_tree_median_ms": two["tree_median_ms"], "two_human_tree_p95_ms": two["tree_p95_ms"],
            "two_human_tree_solves": two["tree_solves"], "two_human_success_rate": two["success_rate"],
            "two_human_tree_median_iterations": two["tree_median_iterations"],
            "two_human_tree_eval_share": two["tree_eval_share"],
            **{f"two_human_{k}": v for k, v in two.items() if k.startswith("rti_")},
            "two_human_rti_speedup": speedup(two),
            **{f"three_human_{k}": v for k, v in three.items() if k.startswith("rti_")},
            "three_human_rti_speedup": speedup(three),
            "three_human_tree_median_ms": three["tree_median_ms"], "three_human_tree_p95_ms": three["tree_p95_ms"],
            "three_human_tree_solves": three["tree_solves"], "three_human_success_rate": three["success_rate"],
            "three_human_tree_median_iterations": three["tree_median_iterations"],
            "three_human_tree_eval_share": three["tree_eval_share"],
            "two_human_single_ratio": ratio(two["tree_median_ms"]),
            "three_human_single_ratio": ratio(three["tree_median_ms"])}


def _option(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` as an Ipopt option (VALUE an int, else a float, else a string)."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise ValueError(f"--ipopt takes KEY=VALUE, got {text!r}")
    for cast in (int, float):
        try:
            return key, cast(value)
        except ValueError:
            pass
    return key, value


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=40, help="receding-horizon steps per scenario")
    ap.add_argument("--horizon", type=int, default=ContingencyConfig().horizon_steps, help="N steps")
    ap.add_argument("--no-rti", action="store_true", help="Ipopt only (no *_rti_* keys)")
    ap.add_argument("--ipopt", action="append", default=[], metavar="KEY=VALUE",
                    help="an extra Ipopt option (repeatable), e.g. --ipopt linear_solver=spral; "
                         "--ipopt print_timing_statistics=yes --ipopt print_level=3 prints Ipopt's time split per "
                         "solve before the JSON line")
    a = ap.parse_args(argv)
    try:
        ipopt = tuple(_option(t) for t in a.ipopt)
    except ValueError as exc:
        ap.error(str(exc))
    print(json.dumps(multi_keys(a.steps, a.horizon, rti=not a.no_rti, ipopt=ipopt)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
