"""Benchmark of exact point TTLs and point queries: prints ONE JSON object.

Cases: the ``highway`` preset (6 m/s human, 40 steps of 0.1 s, worst case over U^t = {u : P >= 0.27},
target b >= 0.9), both goals, priors 0.2 / 0.5 / 0.8, from the lane start (-2, -25) and off the lane
centre (-1.5, -25). ``exact_ttl`` (forward frontier search, merged levels) against a plain NumPy
recursion over the game tree (``T(z) = 0`` in the target, else ``1 + max_u T(f(z, u))``, vectorised over
the siblings of each level, no merging: the style of ``tests/helpers/oracle.py``), run in the same process
on the cases whose exact search never holds more than ``--baseline-max-frontier`` states in one level
(the tree the baseline walks grows with that frontier: 2,097 states took it 19 s, so larger cases would
take many minutes). Point queries: ``Solution.ttl`` (joint grid),
``MarginSolution.ttl`` (``reach.solve_margin`` on the Q grid) and the exact oracle, per state and goal.

Branch-time answers (``TTLOracle``, the contingency planner's oracle: exact search up to
``ORACLE_MAX_NODES`` frontier states, then the sound upper bound of ``reach.ttl_bounds``): wall time of
``branch_time_s`` (both goals, a fresh oracle per call) at the same lane starts and priors, ``--repeats``
times each. Three-way (``highway-3way``, lane start, beliefs (0.34, 0.33, 0.33), (0.8, 0.1, 0.1),
(0.1, 0.8, 0.1), (0.1, 0.1, 0.8)): the same answer for all three goals, in a child process whose peak
RSS is reported, and the gap to the exact TTL where an exact search with ``--gap-max-nodes`` finishes.

    python experiments/benchmarks/exact_bench.py [--quick] [--json-out FILE]

Keys: ``exact_ttl_ms_median``, ``baseline_ms_median`` (medians over the cases both ran),
``speedup_vs_baseline`` (ratio of those medians), ``by_goal`` (the same per goal), ``cases`` (one object per case: goal, prior, start,
exact_steps, exact_ms, frontier_max, baseline_ms or null), ``point_query_us`` (per state and goal, medians
of ``--repeats`` calls on 1 state), ``solve`` (time and memory of the joint and margin solves),
``branch_answer_ms_p95`` / ``branch_answer_ms_median`` (wall, over every call; ``branch_answer_cpu_ms_*``
the same in process CPU time, which a loaded machine inflates less), ``branch_gap_steps_max`` (answer
minus exact, steps, over the highway cases), ``three_way_bound_s_max`` (slowest belief, all three goals),
``three_way_bound_peak_rss_mb``, ``three_way_bound_gap_steps_max`` (over the goals whose exact search
finished), ``three_way`` (per belief and goal: bounds, exact or null), ``load_avg_1min``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np


def baseline_ttl_steps(system, query, z, horizon, tol=0.0) -> int:
    """Plain recursion over the game tree (no merging, no early stop at a surviving branch)."""
    def rec(zs, r):
        out = np.full(zs.shape[0], np.inf)
        inside = query.target(zs, system) <= tol
        out[inside] = 0.0
        todo = ~inside
        if r == 0 or not todo.any():
            return out
        zt = zs[todo]
        adm = query.admissible(zt[:, : system.state_dim], system)
        best = np.full(zt.shape[0], -np.inf if query.strategy == "max" else np.inf)
        for u in range(system.n_controls):
            rows = adm[:, u]
            if rows.any():
                t = rec(system.step(zt[rows], u), r - 1)
                best[rows] = np.maximum(best[rows], t) if query.strategy == "max" else np.minimum(best[rows], t)
        res = 1.0 + best
        res[res > r] = np.inf
        out[todo] = res
        return out
    t = rec(np.atleast_2d(z), horizon)[0]
    return int(t) if np.isfinite(t) else -1


def _median_us(fn, repeats: int) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts) * 1e6)


THREE_WAY_BELIEFS = ((0.34, 0.33, 0.33), (0.8, 0.1, 0.1), (0.1, 0.8, 0.1), (0.1, 0.1, 0.8))


def three_way_child() -> dict:
    """Branch-time bounds of every goal of highway-3way from its lane start (run in its own process)."""
    from reach.scenarios.intersection import build_model, ttl_oracle

    model = build_model("highway-3way")
    x0 = model.config.start
    ttl_oracle(model).ttl_bounds_s(x0, np.array(THREE_WAY_BELIEFS[0]))  # compile
    rows = []
    for b in THREE_WAY_BELIEFS:
        oracle = ttl_oracle(model)
        t = time.perf_counter()
        got = oracle.ttl_bounds_s(x0, np.array(b))
        s = time.perf_counter() - t
        rows.append({"belief": list(b), "seconds": round(s, 3),
                     "goals": {g: {"lower_steps": v.lower_steps, "upper_steps": v.upper_steps, "exact": v.exact,
                                   "exact_levels": v.exact_levels, "boxes_max": v.boxes_max} for g, v in got.items()}})
    return {"rows": rows, "peak_rss_mb": _peak_rss_mb()}


def _peak_rss_mb() -> float:
    """This process's peak RSS (MB): VmHWM (reset at exec, unlike ru_maxrss, which a child started by fork
    inherits from its parent), else ru_maxrss."""
    import resource

    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        pass
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)


def branch_answers(model, starts, priors, repeats: int) -> dict:
    """Wall time (ms) of the planner oracle's branch-time answer (both goals, fresh oracle per call)."""
    from reach.scenarios.intersection import ttl_oracle

    ttl_oracle(model).branch_time_s(starts[0], priors[0])  # compile
    ms, cpu, answers = [], [], []
    for x0 in starts:
        for prior in priors:
            for r in range(repeats):
                oracle = ttl_oracle(model)
                t, c = time.perf_counter(), time.process_time()
                b = oracle.ttl_bounds_s(x0, prior)
                ms.append((time.perf_counter() - t) * 1e3)
                cpu.append((time.process_time() - c) * 1e3)
            answers.append({"start": list(x0), "prior": prior, "bounded_answers": oracle.bounded_answers,
                            "upper_steps": {g: v.upper_steps for g, v in b.items()},
                            "exact": {g: v.exact for g, v in b.items()}})
    return {"ms": ms, "cpu_ms": cpu, "answers": answers}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="lane-start cases only, short baseline budget")
    ap.add_argument("--baseline-max-frontier", type=int, default=2500,
                    help="run the baseline only on cases whose exact frontier stays at or below this")
    ap.add_argument("--repeats", type=int, default=200, help="repeats of each point query")
    ap.add_argument("--json-out", default=None)
    ap.add_argument("--gap-max-nodes", type=int, default=None,
                    help="frontier budget of the exact searches the three-way bounds are compared with "
                         "(default 300,000; --quick: 20,000)")
    ap.add_argument("--branch-repeats", type=int, default=None, help="calls per branch-time case (default 20, quick 3)")
    ap.add_argument("--three-way-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.three_way_child:
        print(json.dumps(three_way_child()))
        return 0
    if args.repeats < 1:
        raise SystemExit("--repeats must be >= 1")
    os.environ.setdefault("REACH_CACHE_DIR", tempfile.mkdtemp(prefix="reach-exact-bench-"))
    import resource

    import reach
    from reach.scenarios.intersection import build_model, solve_margin_model, ttl_oracle

    model = build_model("highway")
    c = model.config
    starts = [(-2.0, -25.0, np.pi / 2)] + ([] if args.quick else [(-1.5, -25.0, np.pi / 2)])
    cap = 400 if args.quick else args.baseline_max_frontier
    cases = []
    for g, name in enumerate(model.goal_names):
        q = model.query(g, "max")
        for x0 in starts:
            for prior in (0.2, 0.5, 0.8):
                z = model.joint_state(x0, prior)[None]
                st = reach.ExactStats([])
                t = time.perf_counter()
                k = int(reach.exact_ttl_steps(model.system, q, z, c.steps, c.tol, stats=st)[0])
                ms = (time.perf_counter() - t) * 1e3
                row = {"goal": name, "prior": prior, "start": list(x0), "exact_steps": k, "exact_ms": round(ms, 2),
                       "frontier_max": st.max_frontier, "baseline_ms": None}
                if st.max_frontier <= cap:
                    t = time.perf_counter()
                    kb = baseline_ttl_steps(model.system, q, z, c.steps, c.tol)
                    bms = (time.perf_counter() - t) * 1e3
                    if kb != k:
                        raise SystemExit(f"baseline {kb} != exact {k} for {row}")
                    row["baseline_ms"] = round(bms, 2)
                cases.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
    both = [r for r in cases if r["baseline_ms"] is not None]
    ex_med = float(np.median([r["exact_ms"] for r in both])) if both else None
    bl_med = float(np.median([r["baseline_ms"] for r in both])) if both else None
    # solves (times from the solution stats; memory = the stored value arrays) and point queries
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    joint = [model.solve(g, "max", cache=False) for g in range(2)]
    margin = [solve_margin_model(model, g, "max", cache=False) for g in range(2)]
    z1 = model.joint_state((-1.7, -23.3, np.pi / 2 + 0.05), 0.5)[None]
    oracle = ttl_oracle(model)
    pq = {"joint_grid_solution_ttl": _median_us(lambda: joint[0].ttl(z1), args.repeats),
          "margin_solution_ttl": _median_us(lambda: margin[0].ttl(z1), args.repeats),
          "exact_ttl": _median_us(lambda: reach.exact_ttl(model.system, model.query(0, "max"), z1, c.steps), 5)}
    oracle.exact_ttl_s(z1[0, :3], 0.5)
    # branch-time answers of the planner's oracle (exact or the sound upper bound)
    br = branch_answers(model, starts if not args.quick else starts[:1], (0.2, 0.5, 0.8),
                        args.branch_repeats or (3 if args.quick else 20))
    exact_of = {(r["goal"], tuple(r["start"]), r["prior"]): r["exact_steps"] for r in cases}
    gaps = [a["upper_steps"][g] - exact_of[(g, tuple(a["start"]), a["prior"])]
            for a in br["answers"] for g in model.goal_names
            if exact_of[(g, tuple(a["start"]), a["prior"])] >= 0 and a["upper_steps"][g] >= 0]
    # three-way: bounds in a child process (its peak RSS), exact searches here for the gap
    import subprocess

    from reach.scenarios.intersection import build_model as _bm

    m3 = _bm("highway-3way")  # builds (or loads) the Q tables here, so the child only loads them
    res = subprocess.run([sys.executable, os.path.abspath(__file__), "--three-way-child"], capture_output=True,
                         text=True, env=dict(os.environ))
    if res.returncode != 0:
        raise SystemExit(f"three-way child failed: {res.stderr[-2000:]}")
    tw = json.loads(res.stdout.strip().splitlines()[-1])
    gap_nodes = args.gap_max_nodes or (20_000 if args.quick else 300_000)
    tw_gaps = []
    for row in tw["rows"]:
        z = m3.joint_state(m3.config.start, np.array(row["belief"]))[None]
        for k, g in enumerate(m3.goal_names):
            info = row["goals"][g]
            if info["exact"]:
                info["exact_steps"] = info["upper_steps"]
            else:
                try:
                    info["exact_steps"] = int(reach.exact_ttl_steps(m3.system, m3.query(k), z, m3.config.steps,
                                                                    m3.config.tol, max_nodes=gap_nodes)[0])
                except reach.FrontierBudgetExceeded:
                    info["exact_steps"] = None
            e, u = info["exact_steps"], info["upper_steps"]
            if e is not None and e >= 0 and u >= 0:
                tw_gaps.append(u - e)
            print(json.dumps({"three_way": row["belief"], "goal": g, **info}), file=sys.stderr, flush=True)
    by_goal = {}
    for name in model.goal_names:
        b = [r for r in both if r["goal"] == name]
        if b:
            e_m, b_m = float(np.median([r["exact_ms"] for r in b])), float(np.median([r["baseline_ms"] for r in b]))
            by_goal[name] = {"exact_ttl_ms_median": e_m, "baseline_ms_median": b_m, "speedup_vs_baseline": b_m / e_m,
                             "cases": len(b)}
    out = {
        "exact_ttl_ms_median": ex_med, "baseline_ms_median": bl_med,
        "speedup_vs_baseline": (bl_med / ex_med) if both else None, "cases": cases,
        "cases_with_baseline": len(both), "by_goal": by_goal,
        "exact_ttl_ms_median_all": float(np.median([r["exact_ms"] for r in cases])),
        "exact_ttl_ms_max": float(max(r["exact_ms"] for r in cases)),
        "point_query_us": pq,
        "solve": {
            "joint_s": [round(s.stats.solve_s + s.stats.precompute_s, 2) for s in joint],
            "joint_values_mb": round(joint[0].values.nbytes / 2**20, 1),
            "joint_grid": list(model.grid.shape),
            "margin_s": [round(s.stats.solve_s + s.stats.precompute_s, 2) for s in margin],
            "margin_values_mb": round(margin[0].values.nbytes / 2**20, 1),
            "margin_grid": [a.n for a in margin[0].axes],
            "peak_rss_mb_before_solves": round(rss0, 1),
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        },
        "branch_answer_ms_p95": round(float(np.percentile(br["ms"], 95)), 2),
        "branch_answer_ms_median": round(float(np.median(br["ms"])), 2),
        "branch_answer_cpu_ms_p95": round(float(np.percentile(br["cpu_ms"], 95)), 2),
        "branch_answer_cpu_ms_median": round(float(np.median(br["cpu_ms"])), 2),
        "branch_answer_calls": len(br["ms"]),
        "branch_gap_steps_max": max(gaps) if gaps else None,
        "branch_answers": br["answers"],
        "three_way_bound_s_max": max(r["seconds"] for r in tw["rows"]),
        "three_way_bound_peak_rss_mb": tw["peak_rss_mb"],
        "three_way_bound_gap_steps_max": max(tw_gaps) if tw_gaps else None,
        "three_way_gap_max_nodes": gap_nodes,
        "three_way": tw["rows"],
        "load_avg_1min": os.getloadavg()[0],
    }
    text = json.dumps(out)
    print(text)
    if args.json_out:
        with open(args.json_out, "w") as fh:
            fh.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
