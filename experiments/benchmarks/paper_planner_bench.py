"""Plan time in the paper scene: our CasADi optimiser vs the reference's spline search, same plans.

``python experiments/benchmarks/paper_planner_bench.py [--policies heuristic max-ttl safeguard-all]
[--library-robot-speeds ...] [--library-human-speeds ...] [--library-priors ...]``
plans the 27 Table I cases (robot x human initial speed x prior) per branch policy with both planners,
every plan computed from scratch (spline-search, with the table's per-row set-up from ``paper_table.toml``:
its per-process search cache cleared before each plan;
ours: planner.reset() before each plan, i.e. a cold solve; the NLP is built before timing), and prints one
JSON object: per policy and planner ("contingency": Ipopt; "contingency-rti": solver "rti", whose cold
plans are Ipopt's (rti_cold "ipopt", the default: the same plans); "contingency-rti-sqp": rti_cold "sqp",
the merit-steered Gauss-Newton SQP iterated until its steps settle (rti_cold_converge), Ipopt where it finds
no plan within the constraints;
"contingency-rti-library": rti_cold "library", the nearest entry of the paper scene's plan library
(:mod:`contingency.paper.plan_library`, grid DEFAULT_GRID or the --library-* arguments, away from the table's speeds and priors; built
once per policy before timing, its entries, failed grid points and build time reported) refined by at most
rti_library_iterations merit-steered SQP steps, Ipopt where they miss the constraints) the median /
p95 / max wall time (ms), the successes, the RTI plans and their cost gap to Ipopt's plan of the same case
((f - f_ipopt) / max(|f_ipopt|, 1), tree-NLP objective), and the ratios spline-search / ours of the
medians (the spline search is the baseline).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

LIBRARY = {"solver": "rti", "rti_cold": "library"}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policies", nargs="+", default=["safeguard-all", "heuristic", "max-ttl"])
    p.add_argument("--library-robot-speeds", nargs="+", type=float, default=None,
                   help="the plan library's grid (default: contingency.paper.plan_library.DEFAULT_GRID)")
    p.add_argument("--library-human-speeds", nargs="+", type=float, default=None)
    p.add_argument("--library-priors", nargs="+", type=float, default=None)
    a = p.parse_args(argv)
    from contingency.episode.config import EpisodeConfig
    from contingency.paper.protocol import _branch_time, _planner
    from contingency.paper.table import default_paper_config
    from contingency.paper import spline_search
    from contingency.sweep import load_spec
    from contingency.planners.base import PlannerInput
    from contingency.paper.scene import PAPER, to_highway_frame
    from contingency.paper.plan_library import DEFAULT_GRID, paper_plan_library
    grid = tuple(tuple(v) if v else d for v, d in zip((a.library_robot_speeds, a.library_human_speeds,
                                                       a.library_priors), DEFAULT_GRID))

    speeds = (0.01, 1.0, 4.0)
    # spline-search plans with the table's per-row set-up (paper_table.toml's row_config)
    rows = load_spec(default_paper_config()).episode.get("planner_options", {}).get("row_config", {})
    out: dict = {"cases_per_policy": 27, "policies": {}, "library_grid": grid,  # False: it holds a table value
                 "library_grid_avoids_table": not (set(grid[0]) | set(grid[1])) & set(speeds)
                 and not set(grid[2]) & {0.2, 0.5, 0.8}}
    for pol in a.policies:
        res = {}
        fams = (("contingency", pol, {}), ("contingency-rti", pol, {"config": {"solver": "rti"}}),
                ("contingency-rti-sqp", pol, {"config": {"solver": "rti", "rti_cold": "sqp"}}),
                ("contingency-rti-library", pol, {"config": LIBRARY}),
                ("spline-search", f"spline-search:{pol}", {"row_config": rows}))
        f_ipopt: dict = {}
        libs = {pol: paper_plan_library(pol, LIBRARY, grid)}  # built before timing (its build time reported)
        for fam, name, opts in fams:
            times, rti_plans, ok, gaps = [], 0, 0, []
            for rv in speeds:
                for hv in speeds:
                    for prior in (0.2, 0.5, 0.8):
                        cfg = EpisodeConfig(scene="paper", planner=name, prior=prior, driver="path-follower",
                                            robot_speed=rv, human_speed=hv, execution="commit")
                        tb = _branch_time(cfg, {})
                        planner, frame = _planner(cfg, hv, tb, opts)
                        if fam == "contingency-rti-library":
                            planner.plan_library = libs[pol]
                        planner.reset()
                        spline_search._TABLES.clear()
                        start = np.array([*PAPER.robot_start, rv])
                        h0 = np.asarray(PAPER.human_start, float)
                        b = np.array([prior, 1 - prior])
                        inp = (PlannerInput(0.0, to_highway_frame(start[None])[0], to_highway_frame(h0[None]), b)
                               if frame == "highway" else PlannerInput(0.0, start, h0[None], b))
                        t0 = time.perf_counter()
                        o = planner.plan(inp)
                        times.append((time.perf_counter() - t0) * 1e3)
                        rti_plans += o.diagnostics.status == "rti"
                        ok += bool(o.diagnostics.success)
                        if fam.startswith("contingency") and o.diagnostics.success:  # the plan's tree-NLP cost
                            last = planner._last
                            f = float(planner._nlp_for(last.hyps).f_fun(last.x, last.p))
                            key = (rv, hv, prior)
                            if fam == "contingency":
                                f_ipopt[key] = f
                            elif key in f_ipopt:
                                gaps.append((f - f_ipopt[key]) / max(abs(f_ipopt[key]), 1.0))
            res[fam] = {"median_ms": float(np.median(times)), "p95_ms": float(np.percentile(times, 95)),
                        "max_ms": float(np.max(times)), "success": ok}
            if fam.startswith("contingency-rti"):
                res[fam]["rti_plans"] = rti_plans  # plans by real-time iterations; the rest are Ipopt's
                res[fam]["cost_gap_vs_ipopt_median"] = float(np.median(gaps)) if gaps else None
                res[fam]["cost_gap_vs_ipopt_max"] = float(np.max(gaps)) if gaps else None
        res["contingency-rti-library"].update(library_entries=len(libs[pol]), library_failed=libs[pol].failed,
                                              library_build_s=round(libs[pol].build_s, 2))
        res["ratio_spline_over_ours_median"] = res["spline-search"]["median_ms"] / res["contingency"]["median_ms"]
        res["ratio_spline_over_rti_median"] = res["spline-search"]["median_ms"] / res["contingency-rti"]["median_ms"]
        res["ratio_spline_over_rti_sqp_median"] = (res["spline-search"]["median_ms"]
                                                   / res["contingency-rti-sqp"]["median_ms"])
        res["ratio_spline_over_rti_library_median"] = (res["spline-search"]["median_ms"]
                                                       / res["contingency-rti-library"]["median_ms"])
        out["policies"][pol] = res
    out["load_avg_1min"] = round(os.getloadavg()[0], 2)  # at the end (2 cores)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
