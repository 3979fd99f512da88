"""Online gradient-based learning: which reward weights can the robot reach, and how fast, from each initialisation.

A pedestrian in the bookstore (window [-4, 4]^2 m) with reward weights theta = [1 - w, w] over a goal
feature and an obstacle feature; the robot updates w by one MaxEnt gradient step per observed action
(:mod:`reach.scenarios.gradient`). Forward reachability from (x0, w0) for w0 in {0.1, 0.25, 0.5, 0.75, 0.9}
over every physically possible action sequence gives the earliest time each w* is reachable (heatmap).

    python experiments/gradient.py [--out DIR] [--json] [--q-nodes reference|dense]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, replace

import numpy as np
from tqdm import tqdm

import reach
from reach.scenarios.gradient import MaxEntGradientLearner, gradient_system, reward_features, weight_q_values
from reach.scenarios.indoor import GridWorld, OccupancyMap, greedy_path

#: The paper's numbers (Sec. V-D, Fig. 6; see docs/reference.md, use case D).
PAPER = {"w0=0.9 -> w*=0.1 (s)": 4.7, "w0=0.25 -> any w* (s, upper bound)": 2.2, "horizon_s": 7.1605}
REFERENCE_W_NODES = (0.0, 0.5, 0.98)


@dataclass(frozen=True)
class GradientSetup:
    """Use case D. Metres and seconds; ``dt`` = node spacing / walking speed (8/54/0.6 = 0.2469 s)."""

    map_name: str = "bookstore"
    n_xy: int = 55
    extent: float = 4.0
    n_w: int = 50
    w_range: tuple[float, float] = (0.0, 0.98)
    goal: tuple[float, float] = (1.0, 2.0)
    goal_radius: float = 0.5
    padding: float = 0.3  # obstacle dilation (m)
    obstacle_feature: str = "bump"  # "bump": min(sd, 0) as the reference; "signed": sd
    stay: str = "goal"  # where standing still is allowed: "goal" (the reference) or "everywhere"
    start: tuple[float, float] = (1.0, -0.75)  # below the long bookcase: the direct path is blocked
    alpha: float = 0.01
    beta: float = 0.5
    discount: float = 0.95
    speed: float = 0.6
    steps: int = 29  # T = 7.1605 s as in the paper (the reference's 30 time points)
    w0s: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 0.9)
    q_nodes: str = "reference"  # "reference": Q at w in {0, 0.5, 0.98}; "dense": at every w node
    update: str = "paper"  # "paper" or "reference-code" (see reach.scenarios.gradient)

    def __post_init__(self) -> None:
        lo, hi = self.w_range
        if not 0.0 <= lo < hi <= 1.0:
            raise ValueError(f"w_range must satisfy 0 <= lo < hi <= 1, got {self.w_range}")
        if not all(lo <= w <= hi for w in self.w0s):
            raise ValueError(f"w0s must lie in w_range {self.w_range}, got {self.w0s}")
        if self.stay not in ("goal", "everywhere"):
            raise ValueError(f"stay must be 'goal' or 'everywhere', got {self.stay!r}")
        if self.q_nodes not in ("reference", "dense"):
            raise ValueError(f"q_nodes must be 'reference' or 'dense', got {self.q_nodes!r}")
        if self.speed <= 0 or self.steps < 1 or self.n_xy < 3 or self.n_w < 2:
            raise ValueError("speed must be > 0 m/s, steps >= 1, n_xy >= 3 and n_w >= 2")

    @property
    def dt(self) -> float:
        return (2 * self.extent / (self.n_xy - 1)) / self.speed

    @property
    def w_axis(self) -> reach.Axis:
        return reach.Axis(self.w_range[0], self.w_range[1], self.n_w, name="w")


def build(setup: GradientSetup):
    """World, joint system, grid and features."""
    ax = reach.Axis(-setup.extent, setup.extent, setup.n_xy, name="x")
    ay = reach.Axis(-setup.extent, setup.extent, setup.n_xy, name="y")
    world = GridWorld.from_map(OccupancyMap.packaged(setup.map_name), ax, ay)
    if setup.stay == "goal":
        world = world.with_stay_only_at([setup.goal])
    sx, sy = world.index(np.array([setup.start]))
    if not world.free[sx[0], sy[0]]:
        raise ValueError(f"start {setup.start} lies on an occupied node")
    phi_goal, phi_obs = reward_features(world, setup.goal, setup.goal_radius, setup.padding,
                                         setup.obstacle_feature)
    w_nodes = REFERENCE_W_NODES if setup.q_nodes == "reference" else tuple(setup.w_axis.nodes)
    learner = MaxEntGradientLearner.from_features(world, phi_goal, phi_obs, w_nodes, setup.discount,
                                                  alpha=setup.alpha, beta=setup.beta, w_range=setup.w_range,
                                                  rule=setup.update)
    system = gradient_system(world, learner, setup.dt)
    grid = reach.Grid.from_axes([ax, ay], [setup.w_axis])
    return world, system, grid, (phi_goal, phi_obs)


def run(setup: GradientSetup, progress: bool = True) -> dict:
    t0 = time.perf_counter()
    world, system, grid, feats = build(setup)
    earliest = np.full((len(setup.w0s), setup.n_w), np.inf)
    for i, w0 in enumerate(tqdm(setup.w0s, desc="forward reach per w0", disable=not progress)):
        fr = reach.forward_reachable(system, grid, np.array([setup.start[0], setup.start[1], w0]), setup.steps)
        earliest[i] = fr.earliest_by_estimate()
    return {"world": world, "system": system, "features": feats, "earliest": earliest,
            "w_nodes": setup.w_axis.nodes, "seconds": time.perf_counter() - t0}


def _num(v: float):
    return float(v) if np.isfinite(v) else None


def earliest_table(setup: GradientSetup, res: dict) -> dict:
    """``{w0: {w*: seconds or None}}`` for w* in ``setup.w0s`` (nearest w node)."""
    w = res["w_nodes"]
    col = {ws: int(np.argmin(np.abs(w - ws))) for ws in setup.w0s}
    return {f"{w0:g}": {f"{ws:g}": _num(res["earliest"][i, col[ws]]) for ws in setup.w0s}
            for i, w0 in enumerate(setup.w0s)}


def figures(setup: GradientSetup, res: dict, out) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    w = res["w_nodes"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [1.6, 1]})
    dw = w[1] - w[0]
    data = np.ma.masked_invalid(res["earliest"])
    im = a1.imshow(data, aspect="auto", origin="lower", cmap="viridis", interpolation="nearest",
                   extent=(w[0] - dw / 2, w[-1] + dw / 2, -0.5, len(setup.w0s) - 0.5))
    a1.set_facecolor("0.85")
    a1.set_yticks(range(len(setup.w0s)), [f"{v:g}" for v in setup.w0s])
    a1.set_xlabel("reachable weight w*")
    a1.set_ylabel("initial weight w0")
    a1.set_title(f"earliest time to reach w* (s); grey: not within {setup.steps * setup.dt:.2f} s "
                 f"(update: {setup.update}, Q nodes: {setup.q_nodes})", fontsize=9)
    fig.colorbar(im, ax=a1, label="s")
    world = res["world"]
    e, h = setup.extent, world.spacing / 2
    a2.imshow(~world.free.T, origin="lower", cmap="Greys", extent=(-e - h, e + h, -e - h, e + h), vmin=0, vmax=1.4)
    phi_goal, phi_obs = res["features"]
    for wv, colour, lab in ((0.1, "red", "w = 0.1 (goal-driven)"), (0.9, "blue", "w = 0.9 (obstacle-averse)")):
        q = weight_q_values(world, phi_goal, phi_obs, wv, setup.discount)
        p = greedy_path(world, q, setup.start, 3 * setup.steps)
        a2.plot(p[:, 0], p[:, 1], color=colour, lw=2, label=lab)
    a2.add_patch(plt.Circle(setup.goal, setup.goal_radius, color="green", alpha=0.5))
    a2.plot(*setup.start, "ko", ms=7)
    a2.legend(fontsize=7, loc="lower left")
    a2.set_title("bookstore window, optimal paths", fontsize=9)
    a2.set_xlabel("x (m)")
    a2.set_ylabel("y (m)")
    fig.tight_layout()
    path = str(out / f"reachable_weights_{setup.update}_{setup.q_nodes}_{setup.obstacle_feature}.png")
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return [path]


def summary(setup: GradientSetup, res: dict, paths: list[str]) -> dict:
    table = earliest_table(setup, res)
    i25 = int(np.argmin(np.abs(np.asarray(setup.w0s) - 0.25)))
    row25 = res["earliest"][i25]
    return {
        "analysis": "gradient", "earliest_time_s": table,
        "from_0.25_to_any_max_s": _num(row25.max()),  # None if some w node is not reached within the horizon
        "from_0.25_reached_fraction": float(np.isfinite(row25).mean()),
        "from_0.9_to_0.1_s": table.get("0.9", {}).get("0.1"),
        "paper": PAPER,
        "setup": {"map": setup.map_name, "window": [-setup.extent, setup.extent], "grid": [setup.n_xy, setup.n_xy, setup.n_w],
                  "dt_s": setup.dt, "steps": setup.steps, "start": list(setup.start), "goal": list(setup.goal),
                  "alpha": setup.alpha, "beta": setup.beta, "discount": setup.discount, "padding_m": setup.padding,
                  "obstacle_feature": setup.obstacle_feature, "stay": setup.stay,
                  "q_nodes": setup.q_nodes, "update": setup.update},
        "total_s": res["seconds"], "figures": paths,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/gradient", help="folder for the PNG figures")
    ap.add_argument("--json", action="store_true", help="print one JSON object of the key numbers")
    ap.add_argument("--obstacle-feature", choices=("bump", "signed"), default="bump",
                    help="phi_obs = min(sd, 0) (the reference) or the signed distance sd itself")
    ap.add_argument("--update", choices=("paper", "reference-code"), default="paper",
                    help="the paper's MaxEnt gradient, or what the reference MATLAB code computes")
    ap.add_argument("--q-nodes", choices=("reference", "dense"), default="reference",
                    help="weights at which Q is precomputed: the reference's {0, 0.5, 0.98} or every w node")
    ap.add_argument("--no-variant", action="store_true",
                    help="skip the second run with the reference code's update rule (for comparison)")
    args = ap.parse_args(argv)
    setup = GradientSetup(q_nodes=args.q_nodes, obstacle_feature=args.obstacle_feature, update=args.update)
    res = run(setup)
    paths = figures(setup, res, args.out)
    s = summary(setup, res, paths)
    if not args.no_variant and setup.update == "paper":
        vsetup = replace(setup, update="reference-code")
        vres = run(vsetup)
        vpaths = figures(vsetup, vres, args.out)
        v = summary(vsetup, vres, vpaths)
        s["variant_reference_code_rule"] = {k: v[k] for k in ("earliest_time_s", "from_0.25_to_any_max_s",
                                                               "from_0.25_reached_fraction", "from_0.9_to_0.1_s",
                                                               "total_s", "figures")}
    if args.json:
        print(json.dumps(s))
    else:
        print(f"earliest time (s) {s['earliest_time_s']}; figures: {paths}")
        if "variant_reference_code_rule" in s:
            print(f"with the reference code's rule: {s['variant_reference_code_rule']['earliest_time_s']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
