"""Measured ablations of Table I in the paper's scene (spline-search's contingency rows).

``python experiments/paper_table_ablations.py [--out DIR] [--workers N] [--only NAME ...]`` runs
``contingency table --scene paper`` for each variant below (spline-search heuristic + max-ttl, 108
episodes each; each variant has its own store under DIR) and prints one JSON object: per variant,
per row, efficiency / safety mean and std, the paper's, the difference in paper stds and whether the
efficiency agrees (within one paper std or 1 m). ``DIR/ablations.md`` holds the same as a table.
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
VARIANTS: dict[str, list[str]] = {
    "default": [],
    "goal-reward-last2": ['episode.planner_options={config={branch_goal_reward="last2"}}'],
    "branch-grid-15": ["episode.planner_options={config={branch_grid=15}}"],
    "branch-grid-35": ["episode.planner_options={config={branch_grid=35}}"],
    "shared-grid-world-anchored": ['episode.planner_options={config={shared_anchor="world"}}'],
    "max-ttl-2.0s": ["episode.planner_options={branch_time_s=2.0}"],
    "observations-none": ['episode.planner_options={observations="none"}'],
    "observations-one": ['episode.planner_options={observations="one"}'],
    "observations-true-goal": ['episode.planner_options={observations="true-goal"}'],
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
    print(json.dumps(res))
    print("\n".join(lines), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
