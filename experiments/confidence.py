"""Confidence-aware prediction: best-case time to detect that the human is unmodelled (paper Sec. V-B).

Hypotheses beta in {low, high} (default the reference code's {0.1, 1}; the paper writes {0, 1}) for a
pedestrian walking to the door of a cluttered bookstore; the robot keeps a Bayes belief b(beta_low)
(log-odds coordinates). Target b(beta_low) >= 0.9; the human *minimises* (helps) over all its
available actions. One backward solve answers every initial state and prior:

* TTL vs prior: 8 priors x 121 initial states (mean and std),
* TTL map: every free node (>= 1,000) with a uniform prior.

    python experiments/confidence.py [--out DIR] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass

import numpy as np

import reach
from reach.scenarios.indoor import GridWorld, OccupancyMap, beta_likelihood, pedestrian_system

#: The paper's and the reference code's numbers (see docs/reference.md, use case B).
PAPER = {"ttl_min_s": 0.9, "ttl_max_s": 2.72, "n_map_states": 1010,
         "ttl_by_prior_reference_code": {"0.1": 1.818, "0.5": 0.9091}}


@dataclass(frozen=True)
class ConfidenceSetup:
    """Use case B. Lengths in metres, times in seconds; ``dt`` = node spacing / walking speed."""

    map_name: str = "bookstore"
    n_xy: int = 45
    extent: float = 6.0  # square [-extent, extent]^2
    goal: tuple[float, float] = (-5.5, -1.0)
    betas: tuple[float, float] = (0.1, 1.0)  # hypothesis 0 = low confidence, 1 = high
    discount: float = 0.98
    speed: float = 0.6
    steps: int = 15
    confidence: float = 0.9
    logodds_range: float = 6.0
    n_logodds: int = 49
    priors: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)  # b(beta_low)
    n_prior_states: int = 121
    seed: int = 0

    def __post_init__(self) -> None:
        if len(self.betas) != 2 or not all(np.isfinite(b) and b >= 0 for b in self.betas):
            raise ValueError(f"betas must be two finite values >= 0, got {self.betas}")
        if not 0.0 < self.confidence < 1.0:
            raise ValueError(f"confidence must lie in (0, 1), got {self.confidence}")
        if not all(0.0 < p < 1.0 for p in self.priors):
            raise ValueError(f"priors must lie in (0, 1), got {self.priors}")
        if self.speed <= 0 or self.steps < 1 or self.n_xy < 3:
            raise ValueError("speed must be > 0 m/s, steps >= 1 and n_xy >= 3")

    @property
    def dt(self) -> float:
        return (2 * self.extent / (self.n_xy - 1)) / self.speed


def build(setup: ConfidenceSetup):
    """World, joint system and grid of the setup."""
    ax = reach.Axis(-setup.extent, setup.extent, setup.n_xy, name="x")
    ay = reach.Axis(-setup.extent, setup.extent, setup.n_xy, name="y")
    world = GridWorld.from_map(OccupancyMap.packaged(setup.map_name), ax, ay)
    lik, q = beta_likelihood(world, setup.goal, setup.betas, setup.discount)
    system = pedestrian_system(world, lik, 2, setup.dt, name="confidence-pedestrian")
    grid = reach.Grid.from_axes([ax, ay], [reach.Axis(-setup.logodds_range, setup.logodds_range, setup.n_logodds,
                                                      name="log b(low)/b(high)")])
    return world, system, grid, q


def query(setup: ConfidenceSetup) -> reach.Query:
    return reach.Query(reach.BeliefTarget(0, setup.confidence), reach.AllControls(), "min")


def logodds(p: float) -> float:
    return float(np.log(p) - np.log1p(-p))


def run(setup: ConfidenceSetup) -> dict:
    """Solve once and extract every number and array the figures need."""
    t0 = time.perf_counter()
    world, system, grid, q = build(setup)
    sol = reach.solve(system, grid, query(setup), setup.steps, mode="linear")
    free = world.free_nodes()
    ttl_map = sol.ttl(np.column_stack([free, np.zeros(len(free))]))
    rng = np.random.default_rng(setup.seed)
    pick = free[np.sort(rng.choice(len(free), size=setup.n_prior_states, replace=False))]
    by_prior = {}
    for p in setup.priors:
        t = sol.ttl(np.column_stack([pick, np.full(len(pick), logodds(p))]))
        fin = t[np.isfinite(t)]
        tall = sol.ttl(np.column_stack([free, np.full(len(free), logodds(p))]))
        tall = tall[np.isfinite(tall)]
        by_prior[p] = {"mean": float(fin.mean()) if len(fin) else None, "std": float(fin.std()) if len(fin) else None,
                       "unreached": int((~np.isfinite(t)).sum()),
                       "map_min": float(tall.min()) if len(tall) else None}
    finite = ttl_map[np.isfinite(ttl_map)]
    return {"world": world, "solution": sol, "free": free, "ttl_map": ttl_map, "prior_states": pick,
            "by_prior": by_prior, "ttl_min_s": float(finite.min()) if len(finite) else None,
            "ttl_max_s": float(finite.max()) if len(finite) else None, "unreached": int((~np.isfinite(ttl_map)).sum()),
            "seconds": time.perf_counter() - t0}


def figures(setup: ConfidenceSetup, res: dict, out) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    pri = list(res["by_prior"])
    means = [res["by_prior"][p]["mean"] for p in pri]
    stds = [res["by_prior"][p]["std"] for p in pri]
    fig, ax = plt.subplots(figsize=(4.2, 3.4))
    ax.errorbar(pri, means, yerr=stds, color="tab:red", marker="o", capsize=3)
    ax.set_xlabel(r"prior $b(\beta_{low})$")
    ax.set_ylabel("best-case TTL (s)")
    ax.set_title(f"TTL vs prior ({setup.n_prior_states} states)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(str(out / "ttl_vs_prior.png"))
    fig.savefig(paths[-1], dpi=130)
    plt.close(fig)

    world = res["world"]
    img = np.full(world.shape, np.nan)
    ix, iy = world.index(res["free"])
    img[ix, iy] = np.where(np.isfinite(res["ttl_map"]), res["ttl_map"], np.nan)
    fig, ax = plt.subplots(figsize=(5.2, 4.4))
    e = setup.extent
    h = world.spacing / 2
    ax.imshow(~world.free.T, origin="lower", cmap="Greys", extent=(-e - h, e + h, -e - h, e + h), vmin=0, vmax=1.6)
    im = ax.imshow(img.T, origin="lower", cmap="jet", extent=(-e - h, e + h, -e - h, e + h))
    ax.add_patch(plt.Circle(setup.goal, 0.3, color="red", fill=True))
    fig.colorbar(im, ax=ax, label="best-case TTL (s), uniform prior")
    ax.set_title(f"{len(res['free'])} initial states ({setup.map_name})")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    fig.tight_layout()
    paths.append(str(out / "ttl_map.png"))
    fig.savefig(paths[-1], dpi=130)
    plt.close(fig)
    return paths


def summary(setup: ConfidenceSetup, res: dict, paths: list[str]) -> dict:
    sol = res["solution"]
    return {
        "analysis": "confidence",
        "ttl_min_s": res["ttl_min_s"], "ttl_max_s": res["ttl_max_s"],
        "n_map_states": int(len(res["free"])), "map_unreached": res["unreached"],
        "ttl_p95_s": float(np.percentile(res["ttl_map"][np.isfinite(res["ttl_map"])], 95)),
        "ttl_max_at_m": res["free"][int(np.argmax(np.where(np.isfinite(res["ttl_map"]), res["ttl_map"], -1)))].tolist(),
        "ttl_by_prior": {f"{p:g}": v["mean"] for p, v in res["by_prior"].items()},
        "ttl_std_by_prior": {f"{p:g}": v["std"] for p, v in res["by_prior"].items()},
        "ttl_map_min_by_prior": {f"{p:g}": v["map_min"] for p, v in res["by_prior"].items()},
        "paper": PAPER,
        "setup": {"map": setup.map_name, "grid": list(sol.grid.shape), "betas": list(setup.betas), "dt_s": setup.dt,
                  "steps": setup.steps, "goal": list(setup.goal), "confidence": setup.confidence,
                  "mode": sol.mode, "estimate": "log-odds"},
        "solve_s": sol.stats.solve_s, "precompute_s": sol.stats.precompute_s, "total_s": res["seconds"],
        "figures": paths,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/confidence", help="folder for the PNG figures")
    ap.add_argument("--json", action="store_true", help="print one JSON object of the key numbers")
    ap.add_argument("--betas", type=float, nargs=2, default=(0.1, 1.0), metavar=("LOW", "HIGH"),
                    help="the two rationality hypotheses (default: the reference code's 0.1 1; the paper's 0 1)")
    args = ap.parse_args(argv)
    setup = ConfidenceSetup(betas=tuple(args.betas))
    res = run(setup)
    paths = figures(setup, res, args.out)
    s = summary(setup, res, paths)
    if args.json:
        print(json.dumps(s))
    else:
        print(f"TTL over {s['n_map_states']} states: {s['ttl_min_s']} .. {s['ttl_max_s']} s "
              f"(paper 0.9 .. 2.72 s); by prior: {s['ttl_by_prior']}; figures: {paths}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
