"""Measured ablations of Table I in the paper's scene (spline-search's contingency rows).

``python experiments/paper_table_ablations.py [--out DIR] [--workers N] [--only NAME ...]`` runs
``contingency table --scene paper`` for each variant below (spline-search heuristic + max-ttl, 108
episodes each; each variant has its own store under DIR) and prints one JSON object: per variant,
per row, efficiency / safety mean and std, the paper's, the difference in paper stds and whether the
efficiency agrees (within one paper std or 1 m). ``DIR/ablations.md`` holds the same as a table, and
``DIR/summary.md`` one line per variant (the six rows' efficiency means, rows agreeing, collisions).
Each variant changes the shipped per-row set-up (``paper_table.toml``'s ``row_config``) in one respect
(``planner_options.config`` overrides a field for both rows).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
from pathlib import Path

from contingency.cli import main as cli_main

PLANNERS = "spline-search:heuristic,spline-search:max-ttl"
_C = "episode.planner_options.config"  # changes applied on top of every row's set-up (paper_table.toml)
VARIANTS: dict[str, list[str]] = {
    # the shipped per-row set-up (paper_table.toml's row_config: the reference's heuristic and max-TTL runs)
    "default": [],
    # the older set-up: one configuration for every row (the planner's defaults, 25 x 25 grids
    # anchored at the start, goal term on every waypoint, exact rewards), the reach prefilter and the
    # belief from the path-follower's model-step actions
    "previous-setup": ["episode.planner_options.row_config={}", f"{_C}={{reach_prefilter=true}}",
                       'episode.planner_options.observations="model-steps"'],
    "goal-reward-all": [f'{_C}={{branch_goal_reward="all"}}'],
    "goal-reward-last2-in-branch-search": [f'{_C}={{branch_goal_reward="last2"}}'],
    "grid-15": [f"{_C}={{shared_grid=15,branch_grid=15,prediction_grid=15,reward_grid=15}}"],
    "grid-25": [f"{_C}={{shared_grid=25,branch_grid=25,prediction_grid=25,reward_grid=25}}"],
    "grid-30": [f"{_C}={{shared_grid=30,branch_grid=30,prediction_grid=30,reward_grid=30}}"],
    "prediction-grid-15": [f"{_C}={{prediction_grid=15}}"],
    "shared-grid-start-anchored": [f'{_C}={{shared_anchor="start"}}'],
    "exact-rewards": [f"{_C}={{reward_grid=0}}"],
    "wrapped-heading-check": [f'{_C}={{heading_check="wrapped"}}'],
    "reach-prefilter": [f"{_C}={{reach_prefilter=true}}"],
    "max-ttl-2.0s": ["episode.planner_options.branch_time_s=2.0"],
    "observations-model-steps": ['episode.planner_options.observations="model-steps"'],
    "observations-none": ['episode.planner_options.observations="none"'],
    "observations-one": ['episode.planner_options.observations="one"'],
    "observations-true-goal": ['episode.planner_options.observations="true-goal"'],
}
KEYS = ("efficiency_mean_m", "efficiency_std_m", "safety_mean_m", "safety_std_m", "paper_efficiency_mean_m",
        "paper_safety_mean_m", "efficiency_diff_paper_std", "safety_diff_paper_std", "efficiency_agrees",
        "safety_sign_agrees", "collisions", "branch_correct_rate", "plan_ms_median")


def run_variant(name: str, out: Path, workers: int) -> dict:
    planners = "spline-search:max-ttl" if name == "max-ttl-2.0s" else PLANNERS
    args = ["table", "--scene", "paper", "--json", "--no-progress", "--workers", str(workers),
            "--out", str(out / name), "--planners", planners]
    for s in VARIANTS[name]:
        args += ["--set", s]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli_main(args)
    if rc != 0:
        raise SystemExit(f"variant {name}: contingency table exited {rc}")
    table = json.loads(buf.getvalue())
    return {f"{r['branch_policy']}/{r['prior']}": {k: r.get(k) for k in KEYS} for r in table["rows"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("results/paper_table_ablations"))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--only", nargs="*", default=None, choices=sorted(VARIANTS))
    a = p.parse_args(argv)
    res = {n: run_variant(n, a.out, a.workers) for n in (a.only or VARIANTS)}
    lines = ["| variant | row | efficiency (paper) [m] | diff [std] | agrees | safety (paper) [m] | collisions "
             "| branch correct |", "|---|---|---:|---:|---|---:|---:|---:|"]
    for n, rows in res.items():
        for k, r in rows.items():
            bc = r["branch_correct_rate"]
            lines.append(f"| {n} | {k} | {r['efficiency_mean_m']:.2f} ({r['paper_efficiency_mean_m']:.2f}) "
                         f"| {r['efficiency_diff_paper_std']:+.2f} | {'yes' if r['efficiency_agrees'] else 'no'} "
                         f"| {r['safety_mean_m']:.2f} ({r['paper_safety_mean_m']:.2f}) | {r['collisions']} "
                         f"| {'-' if bc is None else f'{bc:.2f}'} |")
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "ablations.md").write_text("\n".join(lines) + "\n")
    order = [f"{p}/{k}" for p in ("heuristic", "max-ttl") for k in ("correct", "incorrect", "uniform")]
    summ = ["| variant | heuristic eff. (paper 5.13 / 5.13 / 6.10) | max-TTL eff. (paper 2.33 / 5.25 / 3.42) "
            "| heuristic safety (paper 0.19 / -1.55 / -0.76) | max-TTL safety (paper 0.58 / 0.54 / 0.55) "
            "| rows agreeing | safety signs | collisions |", "|---|---|---|---|---|---:|---:|---:|"]
    for n, rows in res.items():
        def cell(pol: str, key: str) -> str:
            v = [rows.get(f"{pol}/{k}", {}).get(key) for k in ("correct", "incorrect", "uniform")]
            return " / ".join("-" if x is None else f"{x:.2f}" for x in v)
        rs = [rows[k] for k in order if k in rows]
        summ.append(f"| {n} | {cell('heuristic', 'efficiency_mean_m')} | {cell('max-ttl', 'efficiency_mean_m')} "
                    f"| {cell('heuristic', 'safety_mean_m')} | {cell('max-ttl', 'safety_mean_m')} "
                    f"| {sum(bool(r['efficiency_agrees']) for r in rs)} / {len(rs)} "
                    f"| {sum(bool(r['safety_sign_agrees']) for r in rs)} / {len(rs)} "
                    f"| {sum(int(r['collisions']) for r in rs)} / {18 * len(rs)} |")
    (a.out / "summary.md").write_text("\n".join(summ) + "\n")
    print(json.dumps(res))
    print("\n".join(lines + [""] + summ), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
