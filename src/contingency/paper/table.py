"""Table I in the paper's scene (``contingency table --scene paper``): rows per (planner, branch
policy, prior) for our CasADi optimiser (``contingency``) and the reference's ``spline-search``.

Pooling is the paper's: "correct" / "incorrect" = the prior's argmax is / is not the true goal
(b(true goal) = 0.8 / 0.2, i.e. priors b(g1) in {0.2, 0.8} pooled), "uniform" = 0.5; safeguard is
prior-free. Efficiency = |robot(8 s) - goal|, safety = min centre distance - 2.4 m over the 50
time-aligned waypoints; ``footprint_safety_*`` = the exact 5 m x 2 m footprint distance. Each row has
the paper's mean/std and our difference in paper standard deviations (``*_diff_paper_std`` =
(ours - paper) / paper std) and ``efficiency_agrees`` (|ours - paper| <= max(paper std, 1 m)).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from contingency.paper.values import paper_row
from contingency.sweep.store import StoredEpisode
from contingency.configs import config_path
from contingency.report.outputs import save_figure

__all__ = ["split_planner", "paper_rows", "planner_comparison", "paper_markdown", "plot_paper_table",
           "default_paper_config", "AGREEMENT_FLOOR_M"]

AGREEMENT_FLOOR_M = 1.0


def default_paper_config() -> Path:
    """The shipped ``paper_table.toml`` (package data; ``experiments/paper_table.toml`` links to it)."""
    return config_path("paper_table")


def split_planner(name: str) -> tuple[str, str]:
    """(planner family, branch policy): "spline-search:max-ttl" -> ("spline-search", "max-ttl");
    our optimiser's names -> ("contingency", name)."""
    if ":" in name:
        fam, pol = name.split(":", 1)
        return fam, pol
    return "contingency", name


def _stats(v: Sequence[float]) -> tuple[float | None, float | None]:
    if not v:
        return None, None
    a = np.asarray(v, float)
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def paper_rows(rows: Sequence[Mapping[str, Any]], episodes: Sequence[StoredEpisode]) -> list[dict[str, Any]]:
    """The table's rows with family, policy, the paper's values, differences and extra columns."""
    out = []
    for r in rows:
        fam, pol = split_planner(r["planner"])
        eps = [e.record for e in episodes if e.ok and e.record and e.key["planner"] == r["planner"]
               and e.key["prior"] == r["prior"]]
        foot = [float(x["footprint_min_distance_m"]) for x in eps if x.get("footprint_min_distance_m") is not None]
        ms = [float(x["plan_ms"]) for x in eps if x.get("plan_ms") is not None and not x.get("plan_cache_hit")]
        right = [x["chosen_is_true_goal"] for x in eps if x.get("chosen_is_true_goal") is not None]
        f_mean, f_std = _stats(foot)
        p = paper_row(pol, r["prior"])
        row = dict(r)
        row.update({
            "planner_name": r["planner"], "planner": fam, "branch_policy": pol,
            "paper_efficiency_mean_m": p.efficiency_mean_m if p else None,
            "paper_efficiency_std_m": p.efficiency_std_m if p else None,
            "paper_safety_mean_m": p.safety_mean_m if p else None,
            "paper_safety_std_m": p.safety_std_m if p else None,
            "footprint_safety_mean_m": f_mean, "footprint_safety_std_m": f_std,
            "footprint_collision_rate": (sum(v < 0 for v in foot) / len(foot)) if foot else None,
            "plan_ms_median": float(np.median(ms)) if ms else None,
            "plan_ms_p95": float(np.percentile(ms, 95)) if ms else None,
            "branch_correct_rate": (sum(map(bool, right)) / len(right)) if right else None,
        })
        for m in ("efficiency", "safety"):
            ours, pm, ps = row[f"{m}_mean_m"], row[f"paper_{m}_mean_m"], row[f"paper_{m}_std_m"]
            row[f"{m}_diff_paper_std"] = None if None in (ours, pm, ps) or ps == 0 else (ours - pm) / ps
        e, pm, ps = row["efficiency_mean_m"], row["paper_efficiency_mean_m"], row["paper_efficiency_std_m"]
        row["efficiency_agrees"] = None if None in (e, pm, ps) else bool(abs(e - pm) <= max(ps, AGREEMENT_FLOOR_M))
        s, sp = row["safety_mean_m"], row["paper_safety_mean_m"]
        row["safety_sign_agrees"] = None if None in (s, sp) else bool((s < 0) == (sp < 0))
        out.append(row)
    return out


def planner_comparison(episodes: Sequence[StoredEpisode]) -> list[dict[str, Any]]:
    """Per planner family: plan time (median, p95, ms) and both metrics over all its episodes."""
    out = []
    for fam in ("contingency", "spline-search"):
        eps = [e.record for e in episodes if e.ok and e.record and split_planner(e.key["planner"])[0] == fam]
        if not eps:
            continue
        # plan time of the searches actually computed (a cached search table is no plan time)
        ms = [float(x["plan_ms"]) for x in eps if x.get("plan_ms") is not None and not x.get("plan_cache_hit")]
        eff = [float(x["goal_distance_m"]) for x in eps]
        saf = [float(x["min_distance_m"]) for x in eps]
        out.append({"planner": fam, "episodes": len(eps),
                    "plan_ms_median": float(np.median(ms)) if ms else None,
                    "plan_ms_p95": float(np.percentile(ms, 95)) if ms else None,
                    "efficiency_mean_m": float(np.mean(eff)), "safety_mean_m": float(np.mean(saf)),
                    "collision_rate": float(np.mean([s < 0 for s in saf])),
                    "failures": sum(1 for x in eps if x.get("planner_failures"))})
    return out


def _num(v, spec: str) -> str:
    """``v`` formatted, or ``-`` for a missing value (None or NaN)."""
    if v is None or (isinstance(v, float) and v != v):
        return "-"
    return format(v, spec)


def _ms(m, s) -> str:
    return "-" if m is None else f"{_num(m, '.2f')} ({_num(s, '.2f')})"


def paper_markdown(table: Mapping[str, Any]) -> str:
    """The paper-scene table: ours beside the paper's, per planner family."""
    lines = ["| planner | branch policy | prior | n | efficiency [m] | paper | diff [paper std] | safety [m] "
             "| paper | diff [paper std] | footprint safety [m] | collisions | plan ms (median) |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in table["rows"]:
        def d(v):
            return _num(v, "+.2f")
        pm = _num(r["plan_ms_median"], ".0f")
        lines.append(
            f"| {r['planner']} | {r['branch_policy']} | {r['prior']} | {r['episodes']} "
            f"| {_ms(r['efficiency_mean_m'], r['efficiency_std_m'])} "
            f"| {_ms(r['paper_efficiency_mean_m'], r['paper_efficiency_std_m'])} | {d(r['efficiency_diff_paper_std'])} "
            f"| {_ms(r['safety_mean_m'], r['safety_std_m'])} "
            f"| {_ms(r['paper_safety_mean_m'], r['paper_safety_std_m'])} | {d(r['safety_diff_paper_std'])} "
            f"| {_ms(r['footprint_safety_mean_m'], r['footprint_safety_std_m'])} | {r['collisions']} "
            f"| {pm} |")
    lines.append("")
    lines.append("Efficiency: distance from the robot at 8 s to (1.83, 6.5); safety: min over the 50 time-aligned "
                 "waypoints of centre distance - 2 x 1.2 m (negative = overlap). Mean (sample std) over 18 "
                 "episodes (9 speed pairs x 2 true goals). diff = (ours - paper) / paper std.")
    comp = table.get("planner_comparison") or []
    if comp:
        lines += ["", "| planner | episodes | plan ms median | plan ms p95 | efficiency mean [m] | safety mean [m] "
                      "| collision rate |", "|---|---:|---:|---:|---:|---:|---:|"]
        for c in comp:
            rate = None if c.get("collision_rate") is None else 100 * c["collision_rate"]
            lines.append(f"| {c['planner']} | {c['episodes']} | {_num(c['plan_ms_median'], '.0f')} "
                         f"| {_num(c['plan_ms_p95'], '.0f')} | {_num(c['efficiency_mean_m'], '.2f')} "
                         f"| {_num(c['safety_mean_m'], '.2f')} | {_num(rate, '.0f')}% |")
    return "\n".join(lines) + "\n"


def plot_paper_table(table: Mapping[str, Any], path: str | Path) -> Path:
    """efficiency_vs_safety.png for the paper scene: ours filled (one colour per planner and policy),
    the paper's hollow, marker = prior kind."""
    import matplotlib  # late: a heavy library, loaded only when a figure is drawn

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    markers = {"n/a": "s", "correct": "o", "incorrect": "v", "uniform": "D"}
    pols = ["safeguard-all", "heuristic", "max-ttl", "max-ttl-exact"]
    fig, ax = plt.subplots(figsize=(9.5, 5.5))
    for r in table["rows"]:
        c = f"C{pols.index(r['branch_policy']) if r['branch_policy'] in pols else 3}"
        m = markers.get(r["prior"], "P")
        if r["efficiency_mean_m"] is not None:
            ax.plot(r["efficiency_mean_m"], r["safety_mean_m"], m, color=c, ms=9,
                    mfc=c if r["planner"] == "spline-search" else "white", mew=2,
                    label=f"{r['planner']} / {r['branch_policy']} / {r['prior']}")
        if r["paper_efficiency_mean_m"] is not None and r["planner"] == "spline-search":
            ax.plot(r["paper_efficiency_mean_m"], r["paper_safety_mean_m"], m, color=c, ms=13, mfc="none",
                    mew=1.0, ls="none", alpha=0.6)
            ax.annotate("", (r["efficiency_mean_m"], r["safety_mean_m"]),
                        (r["paper_efficiency_mean_m"], r["paper_safety_mean_m"]),
                        arrowprops={"arrowstyle": "->", "color": c, "alpha": 0.4})
    ax.axhline(0.0, color="k", lw=0.8, ls="--")
    ax.set_xlim(left=0.0)
    ax.set_xlabel("efficiency: distance to the robot's goal at 8 s [m] (lower is better)")
    ax.set_ylabel("safety: min centre distance - 2.4 m [m]")
    ax.set_title("paper scene: spline-search (filled), ours (open), paper Table I (large hollow, arrow -> ours)",
                 fontsize=9)
    ax.legend(fontsize=6.5, loc="center left", bbox_to_anchor=(1.01, 0.5))

    return save_figure(fig, path, dpi=120)
