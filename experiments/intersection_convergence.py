"""Convergence study of the intersection worst-case TTL: grid resolution x interpolation mode vs exact.

The human model is fixed at every level: the ``default`` preset's scene, dt, goal regions and its
Q tables (value iteration on the 59 x 59 x 40 physical grid, multilinear), with U^t evaluated on
that Q grid's cells. Only the joint grid of the backward solve and its interpolation change.
"Exact" enumerates every admissible action sequence from the reference human start with the exact
Dubins dynamics and the exact Bayes update of that one model, so it is the same for every level.

    python experiments/intersection_convergence.py [--out DIR] [--json] [--levels 0 1 2]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from reach.scenarios.intersection import build_model

LEVELS = [  # (n_xy, n_heading, n_belief)
    (30, 20, 31),
    (45, 30, 46),
    (59, 40, 61),
]
PRIORS = (0.2, 0.5, 0.8)


def exact_steps(model, goal: int, prior: float) -> int:
    """Worst-case first-hit time by exhaustive game-tree search (no grid in the dynamics or learner)."""
    q = model.query(goal, "max", 0.27, 0.9)
    system = model.system
    z = model.joint_state(model.config.start, prior)[None]
    t = _first_hit(system, q, z, model.config.steps)
    return int(t[0]) if math.isfinite(t[0]) else -1


def _first_hit(system, query, z, r):
    out = np.full(z.shape[0], np.inf)
    inside = query.target(z, system) <= 0.0
    out[inside] = 0.0
    todo = ~inside
    if r == 0 or not todo.any():
        return out
    zt = z[todo]
    adm = query.admissible(zt[:, :3], system)
    best = np.full(zt.shape[0], -np.inf)
    for u in range(system.n_controls):
        rows = adm[:, u]
        if rows.any():
            best[rows] = np.maximum(best[rows], _first_hit(system, query, system.step(zt[rows], u), r - 1))
    res = 1.0 + best
    res[res > r] = np.inf
    out[todo] = res
    return out


def run(levels: list[int]) -> dict:
    rows = []
    exact_cache: dict = {}
    jobs = [(lv, mode) for lv in levels for mode in ("nearest", "linear")]
    for lv, mode in tqdm(jobs, desc="convergence", unit="solve-pair"):
        n_xy, n_h, n_b = LEVELS[lv]
        t0 = time.perf_counter()
        model = build_model("default", n_xy=(n_xy, n_xy), n_heading=n_h, n_belief=n_b, mode=mode,
                            q_n_xy=(59, 59), q_n_heading=40, q_mode="linear", controls_at="node")
        for k in (0, 1):
            sol = model.solve(k, "max", 0.27, 0.9)
            for p in PRIORS:
                z0 = model.joint_state(model.config.start, p)[None]
                got = int(sol.ttl_steps(z0)[0])
                key = (k, p)
                if key not in exact_cache:
                    exact_cache[key] = exact_steps(model, k, p)
                ex = exact_cache[key]
                rows.append({"level": lv, "grid": [n_xy, n_xy, n_h, n_b], "states": model.grid.states, "mode": mode,
                             "goal": f"g{k + 1}", "prior": p, "ttl_steps": got, "exact_steps": ex,
                             "ttl_s": got * model.dt if got >= 0 else None,
                             "exact_s": ex * model.dt if ex >= 0 else None,
                             "error_steps": (got - ex) if got >= 0 and ex >= 0 else None})
        rows[-1]["wall_s"] = round(time.perf_counter() - t0, 2)
    return {"dt_s": model.dt, "rows": rows}


def markdown(res: dict) -> str:
    lines = ["| grid (x, y, phi, b) | mode | goal | prior | TTL (steps) | exact (steps) | error |",
             "|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        g = "x".join(map(str, r["grid"]))
        lines.append(f"| {g} | {r['mode']} | {r['goal']} | {r['prior']} | {r['ttl_steps']} | {r['exact_steps']} | "
                     f"{r['error_steps']} |")
    return "\n".join(lines)


def plot(res: dict, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, goal in zip(axes, ("g1", "g2")):
        for j, p in enumerate(PRIORS):
            for mode, ls in (("nearest", ":"), ("linear", "-")):
                rs = [r for r in res["rows"] if r["goal"] == goal and r["prior"] == p and r["mode"] == mode]
                ax.plot([r["states"] for r in rs], [r["error_steps"] if r["error_steps"] is not None else np.nan
                                                    for r in rs], ls, marker="o", color=f"C{j}",
                        label=f"prior {p}, {mode}")
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xscale("log")
        ax.set_xlabel("grid states")
        ax.set_title(f"worst-case TTL error vs exact, true goal {goal}")
    axes[0].set_ylabel("grid TTL - exact TTL (steps of 0.0891 s)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    f = out / "convergence.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    return f


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/intersection_convergence")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--levels", type=int, nargs="+", default=list(range(len(LEVELS))))
    args = ap.parse_args(argv)
    if any(not 0 <= lv < len(LEVELS) for lv in args.levels):
        print(f"--levels must be in [0, {len(LEVELS) - 1}]", file=sys.stderr)
        return 2
    res = run(args.levels)
    out = Path(args.out)
    f = plot(res, out)
    md = markdown(res)
    (out / "convergence.md").write_text(md + "\n")
    (out / "convergence.json").write_text(json.dumps(res, indent=1))
    if args.json:
        print(json.dumps(res))
    else:
        print(md)
        print(f"figure: {f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
