"""Figure for issue 14 (three-way intent): the contingency tree of one episode at t = 0 (shared segment, one
branch per goal: straight / left / right), the route predictions it avoids, and the human's actual path
(rational right-turner), with the max-ttl branch time from reach's ``highway-3way`` analysis.

    python experiments/three_way_figure.py [--out docs/figures/three_way_branches.png] [--goal right]
"""
from __future__ import annotations

import argparse
import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from contingency.episode.config import GOALS_3WAY  # noqa: E402
from contingency.episode import EpisodeConfig, run_episode
from contingency.road.geometry import IntersectionGeometry  # noqa: E402
from contingency.planners.base import PlannerInput  # noqa: E402
from contingency.sim.world import DEFAULT_ROBOT_START  # noqa: E402
from contingency.human.model import load_human_model

COLOURS = {"straight": "tab:blue", "left": "tab:orange", "right": "tab:green"}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/figures/three_way_branches.png")
    ap.add_argument("--goal", default="right", choices=GOALS_3WAY)
    ap.add_argument("--robot-speed", type=float, default=5.0)
    a = ap.parse_args(argv)
    from contingency.episode.setup import build_planner
    from contingency.episode import get_oracle

    model = load_human_model(None, preset="highway-3way")
    b0 = (1 / 3, 1 / 3, 1 / 3)
    cfg = EpisodeConfig(planner="max-ttl", goal=a.goal, goals=GOALS_3WAY, belief0=b0, driver="rational",
                        execution="commit", robot_speed=a.robot_speed, seed=0)
    planner = build_planner(cfg, model, lambda: get_oracle(model, threshold=cfg.threshold, confidence=cfg.confidence))
    planner.reset()
    x_h = np.array(model.config.start)
    x_r = np.array([*DEFAULT_ROBOT_START, a.robot_speed])
    out = planner.plan(PlannerInput(0.0, x_r, x_h[None], np.array(b0)))
    rec = run_episode(cfg, model=model)
    geo = IntersectionGeometry()
    fig, ax = plt.subplots(figsize=(7, 7))
    xs, ys = np.meshgrid(np.linspace(-30, 30, 301), np.linspace(-30, 30, 301))
    ax.contourf(xs, ys, geo.on_road(xs, ys), levels=[0.5, 1.5], colors=["0.88"])
    plan = out.plan
    ax.plot(plan.shared.states[:, 0], plan.shared.states[:, 1], "k-", lw=4, label=f"shared segment (t_b = {out.diagnostics.branch_time_s:.1f} s)")
    for h, br in plan.branches.items():
        ax.plot(br.states[:, 0], br.states[:, 1], "-", color=COLOURS[h], lw=2, label=f"robot branch if {h}")
        p = plan.predictions[h]
        ax.plot(p[:, 0], p[:, 1], ":", color=COLOURS[h], lw=2, label=f"prediction: human {h}")
    hs = np.array(rec.human_states)
    ax.plot(hs[:, 0], hs[:, 1], "--", color="crimson", lw=1.5, label=f"human's actual path (true goal {a.goal})")
    rs = np.array(rec.robot_states)
    ax.plot(rs[:, 0], rs[:, 1], "-", color="purple", lw=1, alpha=0.6, label=f"robot executed (branch {rec.chosen_branch})")
    ax.set_xlim(-30, 30)
    ax.set_ylim(30, -30)  # highway-env frame: y down
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m, down)")
    ax.set_title("Three-way contingency tree at t = 0 (max-ttl, uniform belief)")
    ax.legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    fig.savefig(a.out, dpi=110)
    info = {"out": a.out, "branch_time_s": out.diagnostics.branch_time_s, "k_b": out.diagnostics.k_b,
            "branches": sorted(plan.branches), "chosen_branch": rec.chosen_branch, "collision": rec.collision,
            "min_distance_m": round(rec.min_distance_m, 3), "solve_ms": round(out.diagnostics.solve_ms, 1)}
    print(json.dumps(info))
    return info


if __name__ == "__main__":
    main()
