"""Plots of the driving table: efficiency vs safety per planner and prior, ours beside the paper's."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

__all__ = ["plot_efficiency_vs_safety"]


def plot_efficiency_vs_safety(table: Mapping[str, Any], path: str | Path) -> Path:
    """Efficiency (x) vs safety (y) per planner and prior, ours filled, the paper's hollow."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    markers = {"n/a": "s", "correct": "o", "incorrect": "v", "uniform": "D"}
    planners = list(dict.fromkeys(r["planner"] for r in table["rows"]))
    colors = {p: f"C{i}" for i, p in enumerate(planners)}
    fig, ax = plt.subplots(figsize=(9, 5))
    for r in table["rows"]:
        c, m = colors[r["planner"]], markers.get(r["prior"], "P")
        if r["efficiency_mean_m"] is not None:
            ax.errorbar(r["efficiency_mean_m"], r["safety_mean_m"], xerr=r["efficiency_std_m"],
                        yerr=r["safety_std_m"], fmt=m, color=c, ms=8, capsize=2, elinewidth=0.8,
                        ecolor=matplotlib.colors.to_rgba(c, 0.3), label=f"{r['planner']} / {r['prior']}")
        if r["paper_efficiency_mean_m"] is not None:
            ax.plot(r["paper_efficiency_mean_m"], r["paper_safety_mean_m"], m, mfc="none", mec=c, ms=10, mew=1.5)
    ax.axhline(0.0, color="k", lw=0.8, ls="--")
    ax.set_xlim(left=0.0)
    ax.text(0.0, 0.0, " overlap (collision) below", va="top", fontsize=8)
    ax.set_xlabel("efficiency: final distance to the robot's goal [m] (lower is better)")
    ax.set_ylabel("safety: min signed distance between cars [m]")
    ax.set_title("ours (filled, mean ± std) vs paper Table I (hollow)")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    from contingency.report.outputs import save_figure

    return save_figure(fig, path, dpi=120)
