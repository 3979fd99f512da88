"""Receding-horizon benchmark of the contingency optimiser on the intersection approach.

Closed loop without highway-env (so that only the planner is timed): the robot starts on its
approach lane and is moved by the kinematic bicycle (:mod:`contingency.road.bicycle`, the simulator's own
equations) with the control the planner returns; the human drives its true route at constant speed
(pure pursuit, :class:`RouteFollowingPredictor` as the simulator); the belief is updated every step by
Bayes' rule with a Gaussian likelihood (sigma 0.05 rad) of the observed heading against each
hypothesis' one-step prediction (a stand-in for reach's Boltzmann learner, which the episodes use).
Each step the warm-started planner is timed, and a second planner with warm start disabled solves
the very same input (cold: heuristic initial guess, no multipliers).

Prints ONE JSON object: solves, median_ms, p95_ms, median_iterations, success_rate (warm), the
same for cold (median_ms_cold, p95_ms_cold, median_iterations_cold, success_rate_cold),
warm_start_speedup = median_ms_cold / median_ms, fallbacks, horizon_s, dt, N, and the scenarios.
Times are wall-clock milliseconds of ``Planner.plan`` (prediction + NLP fill + Ipopt + unpacking);
``median_cpu_ms`` is the process CPU time of the same calls (what the wall time would be on an idle
machine); ``*_tree`` restrict to the solves of the full tree (all branches) (before the belief has pruned
a hypothesis, after which the planner solves a single trajectory).

    Three-way (keys three_branch_median_ms, three_branch_p95_ms, three_way): the same loop over straight /
    left / right with a fourth scenario (true goal right); --no-three-way skips it.

    Same-run reference (--ref-config JSON, e.g. '{"tree_form": "offset"}' = the original tree NLP): a
    second warm planner with those config fields replaced plans on the very same inputs each step (its
    output is not applied); keys median_ms_tree_ref, median_cpu_ms_tree_ref, cpu_ratio_tree (this
    planner's median CPU ms over the reference's) and three_branch_median_ms_ref,
    three_branch_median_cpu_ms_ref, three_branch_cpu_ratio. Robust to the load other processes put on
    the machine, unlike the absolute times.

    Set predictions (keys set_*, occupancy_*; --no-set skips them): a warm planner with
    ``prediction="set"`` (the occupancy covers of every likely human, 2 capsules per step and hypothesis)
    replays the very same inputs alone after the path planners; set_tree_median_ms over its full-tree plans,
    set_over_path_median_ratio = that over the same-run path planner's median_ms_tree (both the whole
    ``Planner.plan`` call: the covers are computed inside); occupancy_ms_median / occupancy_ms_p95 = the
    covers' own time per replan (both hypotheses); occupancy_off_centre_ms_* the same from 60 states of
    likely humans off the lane centre (six starts, ten states each along their most likely path), where
    the covers are not single points.

    Several humans (keys two_human_*, three_human_*; --no-multi skips them): the nested contingency tree of two
    and three humans in the same closed loop (multi_bench.py), its full-tree medians and their ratios to this
    run's median_ms_tree (two_human_single_ratio, three_human_single_ratio).

    stage_qp_failures: QPs of the real-time iterations (this planner's and the three-way run's, rti_qp
    "riccati") that neither the stage-QP interior point nor its HPIPM fallback solved (infeasibility
    verdicts not counted); stage_qp_fallbacks: those HPIPM solved after the interior point failed.

    python experiments/benchmarks/planner_bench.py [--steps 60] [--policy heuristic] [--horizon 30]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import sys
import time
from dataclasses import replace

import numpy as np

from contingency.planners.branching import make_policy
from contingency.road.geometry import HYPOTHESES, HYPOTHESES_3WAY, IntersectionGeometry
from contingency.planners.base import PlannerInput
from contingency.planners.contingency import ContingencyConfig, ContingencyPlanner
from contingency.human.model import load_human_model
from contingency.human.occupancy import OccupancyPredictor
from contingency.human.prediction import RouteFollowingPredictor
from contingency.road.bicycle import bicycle_step

SCENARIOS = (  # (robot y0 on x=+2 heading -pi/2, robot speed, human y0 on x=-2 heading +pi/2, true goal)
    (30.0, 7.0, -25.0, "straight"),
    (30.0, 7.0, -25.0, "left"),
    (40.0, 5.0, -20.0, "straight"),
)
SCENARIOS_3WAY = SCENARIOS + ((30.0, 7.0, -25.0, "right"),)  # three-way intent: one branch per goal


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class _ConstOracle:
    """A stand-in TTL oracle for the TTL policies (the benchmark times the optimiser, not reach)."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds

    def branch_time_s(self, x_h, b) -> float:
        return self.seconds


def _cost_gap_of(pl: ContingencyPlanner, last) -> tuple[float, float]:
    """(relative, absolute) cost difference of a plan (``pl._last`` after it) to Ipopt's optimum of the very
    same problem (solved from that plan; the tree NLP's objective): (f_plan - f_opt) / max(|f_opt|, 1)."""
    nlp = pl._nlp_for(last.hyps)
    f_plan = float(nlp.f_fun(last.x, last.p))
    res = nlp.cold(x0=last.x, p=last.p, lbg=nlp.lbg, ubg=nlp.ubg)
    if not nlp.cold.stats().get("success", False):
        return math.nan, math.nan
    f_opt = float(nlp.f_fun(res["x"], last.p))
    return (f_plan - f_opt) / max(abs(f_opt), 1.0), f_plan - f_opt


def _time_rti(pl: ContingencyPlanner, inp: PlannerInput, rec: dict, done: list) -> None:
    """One RTI plan on ``inp``: wall and CPU ms, branches, success; RTI's own plans are kept in ``done``
    for their cost gaps (computed after the timed replay, so that no Ipopt solve runs between two plans)."""
    rec["cold_rti"].append(pl._last is None)  # no previous plan to shift: a cold plan (rti_cold decides how)
    c0 = time.process_time()
    o = pl.plan(inp)
    rec["cpu_rti"].append((time.process_time() - c0) * 1e3)
    rec["ms_rti"].append(o.diagnostics.wall_ms)
    rec["br_rti"].append(len(o.plan.branches) if o.plan is not None else 0)
    rec["ok_rti"].append(o.diagnostics.success)
    done.append(pl._last if o.diagnostics.success and o.diagnostics.status == "rti" else None)


def _replay(rti_pl: ContingencyPlanner, base: ContingencyPlanner, inputs: list, rec: dict) -> None:
    """The recorded inputs of every scenario, in order, planned first by a fresh warm Ipopt planner (``base``:
    the same-run baseline, ``ms_b`` / ``br_b``) and then by the RTI planner, each alone (no other solver
    runs between two of its plans, as in a controller; the interleaved loop would time both with caches
    the other planners just evicted); then the cost gaps of RTI's own plans."""
    for scen in inputs:
        base.reset()
        for inp in scen:
            o = base.plan(inp)
            rec["ms_b"].append(o.diagnostics.wall_ms)
            rec["br_b"].append(len(o.plan.branches) if o.plan is not None else 0)
    done: list = []
    for scen in inputs:
        rti_pl.reset()
        for inp in scen:
            _time_rti(rti_pl, inp, rec, done)
    for last in done:
        gap = _cost_gap_of(rti_pl, last) if last is not None else (math.nan, math.nan)
        rec["gap"].append(gap[0]), rec["gap_abs"].append(gap[1])


def _sqp_cold_keys(pl: ContingencyPlanner, inputs: list, K: int, ipopt_cold_ms: float | None) -> dict:
    """The recorded inputs replayed by a real-time planner whose cold plans are the merit-steered SQP's
    (``rti_cold="sqp"``; ``pl``): its full-tree plan times, cold-plan times and the cold plans' cost gap to
    Ipopt's optimum of the same problem (keys rti_sqp_*; cold_speedup_sqp_vs_ipopt = the main RTI planner's
    median cold plan, Ipopt's, over this one's, same run)."""
    ms, cold, tree, done = [], [], [], []
    for scen in inputs:
        pl.reset()
        for inp in scen:
            cold.append(pl._last is None)
            o = pl.plan(inp)
            ms.append(o.diagnostics.wall_ms)
            tree.append(o.plan is not None and len(o.plan.branches) >= K)
            done.append(pl._last if cold[-1] and o.diagnostics.success and o.diagnostics.status == "rti" else None)
    ms, cold, tree = np.array(ms), np.array(cold), np.array(tree)
    gaps = [_cost_gap_of(pl, last)[0] for last in done if last is not None]
    med_cold = float(np.median(ms[cold]))
    return {"rti_sqp_tree_median_ms": round(float(np.median(ms[tree])), 3),
            "rti_sqp_tree_p95_ms": round(float(np.percentile(ms[tree], 95)), 3),
            "rti_sqp_tree_warm_p95_ms": round(float(np.percentile(ms[tree & ~cold], 95)), 3),
            "rti_sqp_cold_median_ms": round(med_cold, 3), "rti_sqp_cold_max_ms": round(float(np.max(ms[cold])), 3),
            "rti_sqp_cold_from_sqp": len(gaps), "rti_sqp_cold_plans": int(cold.sum()),
            "rti_sqp_cold_cost_gap_max": round(float(np.nanmax(gaps)), 6) if gaps else None,
            "rti_sqp_fallbacks": pl.rti_fallbacks, "rti_sqp_rescues": pl.rti_rescues,
            "rti_sqp_fallback_rate": round(pl.rti_fallbacks / max(pl.rti_solves, 1), 4),
            "cold_speedup_sqp_vs_ipopt": round(ipopt_cold_ms / med_cold, 2) if ipopt_cold_ms else None}


OFF_CENTRE_STARTS = ((-3.5, -26.0, 1.7208), (-0.5, -26.0, 1.4208), (-2.0, -21.0, 1.7208),
                     (-1.679, -22.653, 1.4444), (-3.5, -16.0, 1.4208), (-0.5, -16.0, 1.7208))


def _set_keys(inputs: list, policy: str, cfg: ContingencyConfig, path_tree_ms: float | None) -> dict:
    """A warm set-prediction planner replaying the recorded inputs alone (keys set_*, occupancy_*)."""
    model = load_human_model(preset="highway")
    pred = OccupancyPredictor(model, cfg.hypotheses, capsules=2)
    pl = ContingencyPlanner(make_policy(policy, oracle=_ConstOracle(1.0)), pred,
                            replace(cfg, set_capsules=2, margin_rate=0.0))
    ms, occ, tree, ok = [], [], [], []
    for scen in inputs:
        pl.reset()
        for inp in scen:
            o = pl.plan(inp)
            ms.append(o.diagnostics.wall_ms)
            occ.append(pred.last_ms)
            tree.append(o.plan is not None and len(o.plan.branches) >= len(cfg.hypotheses))
            ok.append(o.diagnostics.success)
    off = []
    for x0 in OFF_CENTRE_STARTS:  # likely humans off the lane centre: ten states 0.5 s apart on the modal path
        x = np.array([x0])
        for _ in range(10):
            pred.occupancy(x[0], 2 * cfg.horizon_steps + 1)
            off.append(pred.last_ms)
            for _ in range(5):
                x = model.step(x, np.argmax(model.likelihood(x)[:, :, 0], axis=1))
    ms, tree = np.array(ms), np.array(tree)
    med = float(np.median(ms[tree])) if tree.any() else None
    return {"set_solves": len(ms), "set_tree_solves": int(tree.sum()),
            "set_tree_median_ms": round(med, 2) if med is not None else None,
            "set_tree_p95_ms": round(float(np.percentile(ms[tree], 95)), 2) if tree.any() else None,
            "set_success_rate": round(float(np.mean(ok)), 4),
            "set_over_path_median_ratio": round(med / path_tree_ms, 2) if med and path_tree_ms else None,
            "occupancy_ms_median": round(float(np.median(occ)), 2), "occupancy_ms_p95": round(float(np.percentile(occ, 95)), 2),
            "occupancy_off_centre_ms_median": round(float(np.median(off)), 2),
            "occupancy_off_centre_ms_p95": round(float(np.percentile(off, 95)), 2)}


def _stage_qp_counts(pl: ContingencyPlanner) -> tuple[int, int]:
    """(failures, fallbacks) of the stage-QP solvers of every chain the real-time planner built."""
    fails = falls = 0
    for nlp in pl._nlps.values():
        qp = pl._rti_for(nlp).chain.qp
        fails += int(getattr(qp, "failures", 0))
        falls += int(getattr(qp, "fallbacks", 0))
    return fails, falls


def _rti_keys(rec: dict, tree: np.ndarray, pl: ContingencyPlanner, K: int) -> dict:
    """The rti_* keys of one run (tree: the full-tree solves of the RTI planner itself)."""
    t = np.array(rec["br_rti"]) >= K
    ms, cpu = np.array(rec["ms_rti"]), np.array(rec["cpu_rti"])
    cold = np.array(rec["cold_rti"], dtype=bool)
    tw = t & ~cold  # full trees replanned from the previous plan (the real-time loop)
    gap, gap_abs = np.array(rec["gap"]), np.array(rec["gap_abs"])
    tb = np.array(rec["br_b"]) >= K  # the replayed Ipopt baseline's full-tree plans
    ipopt_tree = float(np.median(np.array(rec["ms_b"])[tb])) if tb.any() else math.nan
    med = float(np.median(ms[t])) if t.any() else math.nan
    return {"rti_tree_solves": int(t.sum()), "rti_tree_median_ms": round(med, 3),
            "rti_tree_p95_ms": round(float(np.percentile(ms[t], 95)), 3) if t.any() else None,
            "rti_tree_median_cpu_ms": round(float(np.median(cpu[t])), 3) if t.any() else None,
            "rti_tree_warm_median_ms": round(float(np.median(ms[tw])), 3) if tw.any() else None,
            "rti_tree_warm_p95_ms": round(float(np.percentile(ms[tw], 95)), 3) if tw.any() else None,
            "rti_cold_plans": int(cold.sum()),
            "rti_cold_median_ms": round(float(np.median(ms[cold])), 3) if cold.any() else None,
            "rti_cold_max_ms": round(float(np.max(ms[cold])), 3) if cold.any() else None,
            "rti_median_ms": round(float(np.median(ms)), 3), "rti_p95_ms": round(float(np.percentile(ms, 95)), 3),
            "rti_fallbacks": pl.rti_fallbacks, "rti_rescues": pl.rti_rescues,
            "rti_fallback_rate": round(pl.rti_fallbacks / max(pl.rti_solves, 1), 4),
            "rti_success_rate": round(float(np.mean(rec["ok_rti"])), 4),
            "rti_cost_gap_median": round(float(np.nanmedian(gap)), 6) if np.isfinite(gap).any() else None,
            "rti_cost_gap_p95": round(float(np.nanpercentile(gap, 95)), 6) if np.isfinite(gap).any() else None,
            "rti_cost_gap_abs_median": round(float(np.nanmedian(gap_abs)), 6) if np.isfinite(gap).any() else None,
            "rti_tree_cost_gap_median": round(float(np.nanmedian(gap[t])), 6) if np.isfinite(gap[t]).any() else None,
            "rti_tree_cost_gap_p95": round(float(np.nanpercentile(gap[t], 95)), 6) if np.isfinite(gap[t]).any() else None,
            "median_ms_tree_replay": round(ipopt_tree, 3) if tb.any() else None,
            "speedup_vs_ipopt_tree": round(ipopt_tree / med, 2) if t.any() and tb.any() else None}


def _plan_step(planners: tuple, inp: PlannerInput, rec: dict, verbose: int, where: tuple):
    """Every planner (warm, cold, reference; None = absent) on ``inp``, recorded; the warm one's output."""
    warm, cold, ref = planners
    c0 = time.process_time()
    out = warm.plan(inp)
    rec["cpu"].append((time.process_time() - c0) * 1e3)
    oc = cold.plan(inp)
    if ref is not None:
        c0 = time.process_time()
        orf = ref.plan(inp)
        rec["cpu_r"].append((time.process_time() - c0) * 1e3)
        rec["ms_r"].append(orf.diagnostics.wall_ms), rec["ok_r"].append(orf.diagnostics.success)
    goal, k, x, h, b = where
    if verbose > 1:
        print(goal, k, len(out.plan.branches) if out.plan else 0, out.diagnostics.iterations,
              round(out.diagnostics.wall_ms, 1), round(rec["cpu"][-1], 1), file=sys.stderr)
    if verbose and not out.diagnostics.success:
        print(goal, k, out.diagnostics.status, out.diagnostics.fallback, np.round(x, 2), np.round(h, 2),
              np.round(b, 4), file=sys.stderr)
    d, dc = out.diagnostics, oc.diagnostics
    rec["ms"].append(d.wall_ms), rec["it"].append(d.iterations), rec["ok"].append(d.success)
    rec["ms_c"].append(dc.wall_ms), rec["it_c"].append(dc.iterations), rec["ok_c"].append(dc.success)
    rec["fb"].append(d.fallback)
    rec["branches"].append(len(out.plan.branches) if out.plan is not None else 0)
    return out


def _advance(x, h, b, out, cfg, pred, sim_human, goal: str, sigma: float):
    """World step: robot by the bicycle with the applied control, human along its true route, Bayes belief."""
    x = np.array(bicycle_step(x, [out.acceleration, out.steering], cfg.dt, cfg.substeps))
    x[3] = max(x[3], 0.0)
    one = pred.predict(h, 1, cfg.dt)
    h = sim_human.predict(h, 1, cfg.dt)[goal][1]
    like = np.array([math.exp(-0.5 * (wrap(one[g][1, 2] - h[2]) / sigma) ** 2) for g in cfg.hypotheses])
    b = np.clip(b * like / max(float(np.sum(b * like)), 1e-300), 1e-9, 1.0)
    return x, h, b / b.sum()


def run(steps: int, policy: str, horizon: int, human_speed: float = 6.0, sigma: float = 0.05,
        verbose: int = 0, hypotheses: tuple = HYPOTHESES, scenarios: tuple = SCENARIOS,
        ref_config: dict | None = None, rti: bool = True, record: list | None = None, sets: bool = True,
        **config) -> dict:
    cfg = ContingencyConfig(horizon_steps=horizon, hypotheses=tuple(hypotheses), **config)
    pol = make_policy(policy, oracle=_ConstOracle(1.0))
    routes = IntersectionGeometry().human_routes_3way() if "right" in hypotheses else None
    pred = RouteFollowingPredictor(human_speed, hypotheses=hypotheses, routes=routes)
    warm = ContingencyPlanner(pol, pred, cfg)
    cold = ContingencyPlanner(make_policy(policy, oracle=_ConstOracle(1.0)), pred, replace(cfg, warm_start=False))
    # same-run reference: a second warm planner with ref_config's fields replaced, timed on the same inputs
    ref = (ContingencyPlanner(make_policy(policy, oracle=_ConstOracle(1.0)), pred, replace(cfg, **ref_config))
           if ref_config is not None else None)
    # same-run real-time iterations: a warm planner with solver "rti" replaying the very same inputs
    rti_pl = (ContingencyPlanner(make_policy(policy, oracle=_ConstOracle(1.0)), pred, replace(cfg, solver="rti"))
              if rti else None)
    base = ContingencyPlanner(make_policy(policy, oracle=_ConstOracle(1.0)), pred, cfg) if rti else None
    sim_human = RouteFollowingPredictor(human_speed, hypotheses=hypotheses, routes=routes)
    rec = {k: [] for k in ("ms", "it", "ok", "ms_c", "it_c", "ok_c", "fb", "cpu", "branches", "ms_r", "cpu_r",
                           "ok_r", "ms_rti", "cpu_rti", "br_rti", "ok_rti", "gap", "gap_abs", "cold_rti", "ms_b", "br_b")}
    inputs: list = []
    min_gap = math.inf
    for si, (ry, rv, hy, goal) in enumerate(scenarios):
        warm.reset()
        cold.reset()
        if ref is not None:
            ref.reset()
        inputs.append([])
        x = np.array([2.0, ry, -math.pi / 2, rv])
        h = np.array([-2.0, hy, math.pi / 2])
        b = np.full(len(hypotheses), 1.0 / len(hypotheses))
        hist = [h]
        for k in range(steps):
            inp = PlannerInput(k * cfg.dt, x, np.array(hist[-10:]), b)
            inputs[-1].append(inp)
            out = _plan_step((warm, cold, ref), inp, rec, verbose, (goal, k, x, h, b))
            last = warm._last  # the full-tree problems the warm planner solved, for a same-run peer (--peer)
            if record is not None and out.diagnostics.success and last.time_s == inp.time_s \
                    and last.hyps == cfg.hypotheses:
                record.append({"p": np.array(last.p, dtype=float), "x": np.array(last.x, dtype=float).ravel(),
                               "scenario": si, "step": k, "ms": out.diagnostics.wall_ms, "cpu": rec["cpu"][-1]})
            x, h, b = _advance(x, h, b, out, cfg, pred, sim_human, goal, sigma)
            hist.append(h)
            min_gap = min(min_gap, float(np.hypot(*(x[:2] - h[:2]))))

    def stats(ms, it, ok):
        return float(np.median(ms)), float(np.percentile(ms, 95)), float(np.median(it)), float(np.mean(ok))

    tree = np.array(rec["branches"]) >= len(hypotheses)  # solves of the full tree (before pruning)
    m, p95, it, ok = stats(rec["ms"], rec["it"], rec["ok"])
    mc, p95c, itc, okc = stats(rec["ms_c"], rec["it_c"], rec["ok_c"])
    extra = {}
    if ref is not None and tree.any():  # the reference planner on the full-tree inputs of this planner
        mr, cr = np.median(np.array(rec["ms_r"])[tree]), np.median(np.array(rec["cpu_r"])[tree])
        extra = {"ref_config": ref_config, "median_ms_tree_ref": round(float(mr), 2),
                 "median_cpu_ms_tree_ref": round(float(cr), 2),
                 "cpu_ratio_tree": round(float(np.median(np.array(rec["cpu"])[tree])) / float(cr), 3),
                 "success_rate_ref": round(float(np.mean(rec["ok_r"])), 4)}
    if rti_pl is not None:
        _replay(rti_pl, base, inputs, rec)
        extra |= _rti_keys(rec, tree, rti_pl, len(hypotheses))
        extra["stage_qp_failures"], extra["stage_qp_fallbacks"] = _stage_qp_counts(rti_pl)
        if rti_pl.config.rti_cold == "ipopt":  # the same loop with the SQP's cold plans (rti_sqp_* keys)
            sqp = ContingencyPlanner(make_policy(policy, oracle=_ConstOracle(1.0)), pred,
                                     replace(rti_pl.config, rti_cold="sqp"))
            extra |= _sqp_cold_keys(sqp, inputs, len(hypotheses), extra["rti_cold_median_ms"])
            f, b = _stage_qp_counts(sqp)
            extra["stage_qp_failures"] += f
            extra["stage_qp_fallbacks"] += b
    if sets and len(hypotheses) == 2:
        extra |= _set_keys(inputs, policy, cfg, float(np.median(np.array(rec["ms"])[tree])) if tree.any() else None)
    return extra | {
        "solves": len(rec["ms"]), "median_ms": round(m, 2), "p95_ms": round(p95, 2), "median_iterations": it,
        "success_rate": round(ok, 4), "median_ms_cold": round(mc, 2), "p95_ms_cold": round(p95c, 2),
        "median_iterations_cold": itc, "success_rate_cold": round(okc, 4),
        "warm_start_speedup": round(mc / m, 2), "median_cpu_ms": round(float(np.median(rec["cpu"])), 2),
        "fallbacks": sum(f is not None for f in rec["fb"]),
        "tree_solves": int(np.sum(tree)), "median_ms_tree": round(float(np.median(np.array(rec["ms"])[tree])), 2)
        if tree.any() else None,
        "p95_ms_tree": round(float(np.percentile(np.array(rec["ms"])[tree], 95)), 2) if tree.any() else None,
        "median_cpu_ms_tree": round(float(np.median(np.array(rec["cpu"])[tree])), 2) if tree.any() else None,
        "median_iterations_tree": float(np.median(np.array(rec["it"])[tree])) if tree.any() else None,
        "min_centre_distance_m": round(min_gap, 2),
        "policy": policy, "horizon_s": round(horizon * cfg.dt, 3), "dt": cfg.dt, "N": horizon,
        "substeps": cfg.substeps, "discs": cfg.discs, "scenarios": len(scenarios), "steps_per_scenario": steps,
        "cpu_count": os.cpu_count(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60, help="receding-horizon steps per scenario (>= 17)")
    ap.add_argument("--policy", default="heuristic", help="safeguard-all | heuristic | max-ttl | adaptive-ttl")
    ap.add_argument("--horizon", type=int, default=ContingencyConfig().horizon_steps, help="N steps")
    ap.add_argument("--verbose", action="count", default=0,
                    help="print every failed solve to stderr (twice: every solve)")
    ap.add_argument("--config", default="{}", help='JSON of ContingencyConfig fields, e.g. {"discs": 2}')
    ap.add_argument("--no-three-way", action="store_true",
                    help="skip the three-hypothesis run (keys three_branch_*)")
    ap.add_argument("--ref-config", default=None,
                    help='JSON of ContingencyConfig fields for a same-run reference planner timed on the same '
                         'inputs, e.g. {"tree_form": "offset"} (keys *_ref, cpu_ratio_tree)')
    ap.add_argument("--no-rti", action="store_true", help="skip the same-run real-time-iteration planner (rti_* keys)")
    ap.add_argument("--no-set", action="store_true", help="skip the same-run set-prediction planner (set_* keys)")
    ap.add_argument("--no-multi", action="store_true",
                    help="skip the same-run nested trees of two and three humans (two_human_*, three_human_* keys)")
    ap.add_argument("--peer", choices=["do-mpc"], default=None,
                    help="also time a peer on the same recorded problems (optional; needs the peer installed)")
    a = ap.parse_args(argv)
    if a.peer == "do-mpc" and importlib.util.find_spec("do_mpc") is None:
        ap.error("--peer do-mpc needs the do-mpc package (pip install do-mpc); it is not a dependency of this project")
    config = json.loads(a.config)
    ref_config = json.loads(a.ref_config) if a.ref_config is not None else None
    for c in (config, ref_config or {}):
        if "ipopt" in c:
            c["ipopt"] = tuple((str(k), v) for k, v in dict(c["ipopt"]).items())
    if ref_config is not None:
        config["ref_config"] = ref_config
    if a.steps * len(SCENARIOS) < 50:
        ap.error("need at least 50 solves in total: --steps >= 17")
    load0 = os.getloadavg()
    problems: list | None = [] if a.peer else None
    out = run(a.steps, a.policy, a.horizon, verbose=a.verbose, rti=not a.no_rti, record=problems,
              sets=not a.no_set, **config)
    if a.peer == "do-mpc":  # do-mpc's multi-stage MPC on the recorded full-tree problems (peer_dompc.py)
        spec = importlib.util.spec_from_file_location("peer_dompc", os.path.join(os.path.dirname(__file__),
                                                                                 "peer_dompc.py"))
        peer = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(peer)
        fields = {k: v for k, v in config.items() if k != "ref_config"}
        out.update(peer.peer_keys(problems, ContingencyConfig(horizon_steps=a.horizon, hypotheses=HYPOTHESES,
                                                              **fields)))
    if not a.no_three_way:  # the same closed loop with straight / left / right: one branch per goal
        three = run(a.steps, a.policy, a.horizon, verbose=a.verbose, hypotheses=HYPOTHESES_3WAY,
                    scenarios=SCENARIOS_3WAY, rti=not a.no_rti, **config)
        out.update({"three_branch_median_ms": three["median_ms_tree"], "three_branch_p95_ms": three["p95_ms_tree"],
                    "three_branch_solves": three["tree_solves"],
                    "three_branch_median_cpu_ms": three["median_cpu_ms_tree"],
                    "three_branch_median_iterations": three["median_iterations_tree"],
                    **({"three_branch_median_ms_ref": three["median_ms_tree_ref"],
                        "three_branch_median_cpu_ms_ref": three["median_cpu_ms_tree_ref"],
                        "three_branch_cpu_ratio": three["cpu_ratio_tree"]} if "cpu_ratio_tree" in three else {}),
                    **({"rti_three_branch_median_ms": three["rti_tree_median_ms"],
                        "rti_three_branch_p95_ms": three["rti_tree_p95_ms"],
                        "rti_three_branch_warm_median_ms": three["rti_tree_warm_median_ms"],
                        "rti_three_branch_warm_p95_ms": three["rti_tree_warm_p95_ms"],
                        "rti_three_branch_median_cpu_ms": three["rti_tree_median_cpu_ms"],
                        "rti_three_branch_fallback_rate": three["rti_fallback_rate"],
                        "rti_three_branch_cost_gap_median": three["rti_cost_gap_median"],
                        "rti_three_branch_tree_cost_gap_median": three["rti_tree_cost_gap_median"],
                        "speedup_vs_ipopt_three_branch": three["speedup_vs_ipopt_tree"],
                        **{f"rti_three_branch_sqp_{k[8:]}": three[k] for k in ("rti_sqp_tree_median_ms",
                           "rti_sqp_tree_p95_ms", "rti_sqp_cold_median_ms", "rti_sqp_fallback_rate")
                           if k in three}} if not a.no_rti else {}),
                    **({"stage_qp_failures": out["stage_qp_failures"] + three["stage_qp_failures"],
                        "stage_qp_fallbacks": out["stage_qp_fallbacks"] + three["stage_qp_fallbacks"]}
                       if "stage_qp_failures" in out and "stage_qp_failures" in three else {}),
                    "three_way": three})
    if not a.no_multi:  # the nested tree of several humans (multi_bench.py), same run: ratio to median_ms_tree
        spec = importlib.util.spec_from_file_location("multi_bench", os.path.join(os.path.dirname(__file__),
                                                                                  "multi_bench.py"))
        multi = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(multi)
        out.update(multi.multi_keys(max(10, a.steps // 2), a.horizon, out.get("median_ms_tree")))
    out["load_avg_1min"] = [round(load0[0], 2), round(os.getloadavg()[0], 2)]  # at start and end (2 cores)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
