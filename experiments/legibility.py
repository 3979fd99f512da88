"""Legible and deceptive motion: the human data that makes the robot learn its goal fastest or slowest.

A pedestrian in a living room walks to one of two goals; the robot keeps a Bayes belief b(g1)
(log-odds) under a Boltzmann model with beta = 1. The human picks from
``U^t = {u : P(u | x, g*) > 0.15}``. Four backward solves: target b(g*) >= 0.9 for g* in {g1, g2},
human minimising (legible: helps the observer) or maximising (deceptive: delays it). The optimal
control sequences are extracted from the value functions and compared with the goal-optimal path.

    python experiments/legibility.py [--out DIR] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass

import numpy as np

import reach
from reach.scenarios.indoor import MOVES, GridWorld, OccupancyMap, goal_likelihood, greedy_path, pedestrian_system

#: The paper reports no TTL numbers for this use case, only the shape of the behaviours.
PAPER = {"ttl_s": None, "finding": "legible: veer early toward the goal's side; deceptive: zig-zag"}


@dataclass(frozen=True)
class LegibilitySetup:
    """Use case C. Metres and seconds; ``dt`` = node spacing / walking speed (12/39/0.6 = 0.513 s)."""

    map_name: str = "living_room"
    n_xy: int = 40
    extent: float = 6.0
    goals: tuple[tuple[float, float], tuple[float, float]] = ((1.5, -5.5), (-3.517, -3.1))
    start: tuple[float, float] = (-1.0, 4.0)
    prior_g1: float = 0.5
    beta: float = 1.0
    discount: float = 0.99
    speed: float = 0.6
    steps: int = 30
    threshold: float = 0.15  # U^t = {u : P(u | x, g*) > threshold}
    confidence: float = 0.9
    logodds_range: float = 8.0
    n_logodds: int = 65
    stay: str = "goals"  # where standing still is allowed: "goals" or "everywhere"

    def __post_init__(self) -> None:
        if len(self.goals) != 2:
            raise ValueError(f"goals must hold exactly 2 goals, got {len(self.goals)}")
        if not 0.0 < self.prior_g1 < 1.0:
            raise ValueError(f"prior_g1 must lie in (0, 1), got {self.prior_g1}")
        if not 0.0 <= self.threshold < 1.0:
            raise ValueError(f"threshold must lie in [0, 1), got {self.threshold}")
        if not 0.0 < self.confidence < 1.0:
            raise ValueError(f"confidence must lie in (0, 1), got {self.confidence}")
        if self.stay not in ("goals", "everywhere"):
            raise ValueError(f"stay must be 'goals' or 'everywhere', got {self.stay!r}")
        if self.speed <= 0 or self.steps < 1 or self.n_xy < 3:
            raise ValueError("speed must be > 0 m/s, steps >= 1 and n_xy >= 3")

    @property
    def dt(self) -> float:
        return (2 * self.extent / (self.n_xy - 1)) / self.speed

    @property
    def z0(self) -> np.ndarray:
        return np.array([self.start[0], self.start[1], np.log(self.prior_g1) - np.log1p(-self.prior_g1)])


def build(setup: LegibilitySetup):
    """World, joint system, grid and per-goal Q tables (2, n, n, 9)."""
    ax = reach.Axis(-setup.extent, setup.extent, setup.n_xy, name="x")
    ay = reach.Axis(-setup.extent, setup.extent, setup.n_xy, name="y")
    world = GridWorld.from_map(OccupancyMap.packaged(setup.map_name), ax, ay)
    if setup.stay == "goals":
        world = world.with_stay_only_at(setup.goals)
    lik, qs = goal_likelihood(world, setup.goals, setup.beta, setup.discount)
    system = pedestrian_system(world, lik, 2, setup.dt, name="living-room-pedestrian")
    grid = reach.Grid.from_axes([ax, ay], [reach.Axis(-setup.logodds_range, setup.logodds_range, setup.n_logodds,
                                                      name="log b(g1)/b(g2)")])
    return world, system, grid, qs


def query(setup: LegibilitySetup, goal: int, strategy: str) -> reach.Query:
    """Target b(g_goal) >= confidence; controls likely under g_goal; ``min`` legible, ``max`` deceptive."""
    return reach.Query(reach.BeliefTarget(goal, setup.confidence),
                       reach.LikelyControls(goal, setup.threshold, inclusive=False), strategy, on_empty="most-likely")


def _belief_path(system, setup: LegibilitySetup, xy: np.ndarray) -> np.ndarray:
    """Exact log-odds along a path of nodes (one observation per move)."""
    e = [setup.z0[2]]
    for a, b in zip(xy[:-1], xy[1:]):
        u = _move_index(a, b, setup)
        e.append(float(system.learner.update(np.array([[e[-1]]]), a[None, :], u)[0, 0]))
    return np.array(e)


def _move_index(a: np.ndarray, b: np.ndarray, setup: LegibilitySetup) -> int:
    h = 2 * setup.extent / (setup.n_xy - 1)
    d = np.round((b - a) / h).astype(int)
    return int(np.flatnonzero((MOVES == d).all(axis=1))[0])


def heading_changes(xy: np.ndarray) -> int:
    """How often the walking direction changes along a path (a zig-zag count)."""
    d = np.diff(xy, axis=0)
    d = d[np.linalg.norm(d, axis=1) > 1e-9]
    if len(d) < 2:
        return 0
    ang = np.arctan2(d[:, 1], d[:, 0])
    return int(np.sum(np.abs(np.angle(np.exp(1j * np.diff(ang)))) > 1e-6))


def run(setup: LegibilitySetup) -> dict:
    t0 = time.perf_counter()
    world, system, grid, qs = build(setup)
    tr = reach.build_transitions(system, grid, "linear")
    z0 = setup.z0
    out = {"world": world, "system": system, "q": qs, "runs": {}, "optimal": {}}
    for g in (0, 1):
        for strategy in ("min", "max"):
            sol = reach.solve(system, grid, query(setup, g, strategy), setup.steps, transitions=tr)
            traj = sol.trajectory(z0, setup.steps)
            out["runs"][(g, strategy)] = {"ttl_s": float(sol.ttl(z0)[0]), "trajectory": traj,
                                          "solve_s": sol.stats.solve_s}
        path = greedy_path(world, qs[g], setup.start, 4 * setup.steps)
        e = _belief_path(system, setup, path)
        b = system.learner.to_belief(e[:, None])[:, g]
        hit = np.flatnonzero(b >= setup.confidence)
        out["optimal"][g] = {"path": path, "belief": b, "ttl_s": float(hit[0] * setup.dt) if len(hit) else np.inf}
    out["seconds"] = time.perf_counter() - t0
    return out


def figures(setup: LegibilitySetup, res: dict, out) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    world, system = res["world"], res["system"]
    colours = {(0, "min"): "#ff2020", (0, "max"): "#8b0000", (1, "min"): "#1f5fff", (1, "max"): "#00108b"}
    label = {"min": "legible (min)", "max": "deceptive (max)"}
    fig = plt.figure(figsize=(10.5, 4.6))
    ax = fig.add_subplot(1, 2, 1)
    e, h = setup.extent, world.spacing / 2
    ax.imshow(~world.free.T, origin="lower", cmap="Greys", extent=(-e - h, e + h, -e - h, e + h), vmin=0, vmax=1.4)
    for g in (0, 1):
        p = res["optimal"][g]["path"]
        ax.plot(p[:, 0], p[:, 1], color="grey", lw=4, alpha=0.6, label="goal-optimal" if g == 0 else None)
        for s in ("min", "max"):
            st = res["runs"][(g, s)]["trajectory"].states
            ax.plot(st[:, 0], st[:, 1], "-" if s == "min" else "--", color=colours[(g, s)], lw=2, marker=".",
                    label=f"g{g + 1} {label[s]}")
            if s == "min":  # after the observer is confident: the goal-optimal continuation
                rest = greedy_path(world, res["q"][g], st[-1, :2], 4 * setup.steps)
                ax.plot(rest[:, 0], rest[:, 1], ":", color=colours[(g, s)], lw=1.5)
        ax.plot(*setup.goals[g], marker="*", ms=16, color="gold", mec="k")
        ax.annotate(f"g{g + 1}", setup.goals[g], xytext=(6, 6), textcoords="offset points")
    ax.plot(*setup.start, "ko", ms=8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title("living room: synthesised human data\n(dotted: goal-optimal after b(g*) >= 0.9)", fontsize=9)
    for g in (0, 1):
        a2 = fig.add_subplot(2, 2, 2 + 2 * g)
        for s in ("min", "max"):
            tr = res["runs"][(g, s)]["trajectory"]
            b = system.learner.to_belief(tr.states[:, 2:])[:, g]
            a2.plot(tr.times_s, b, "-" if s == "min" else "--", color=colours[(g, s)], label=label[s])
        ob = res["optimal"][g]["belief"]
        a2.plot(setup.dt * np.arange(len(ob)), ob, color="grey", lw=3, alpha=0.6, label="goal-optimal")
        a2.axhline(setup.confidence, color="k", ls=":", lw=1)
        a2.set_ylim(0, 1)
        a2.set_ylabel(f"b(g{g + 1})")
        a2.legend(fontsize=7, loc="lower right")
        if g == 1:
            a2.set_xlabel("time (s)")
    fig.tight_layout()
    path = str(out / "legible_deceptive.png")
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return [path]


def _num(v: float):
    return float(v) if np.isfinite(v) else None


def summary(setup: LegibilitySetup, res: dict, paths: list[str]) -> dict:
    ttl = {f"g{g + 1}": {s: _num(res["runs"][(g, s)]["ttl_s"]) for s in ("min", "max")} for g in (0, 1)}
    return {
        "analysis": "legibility", "ttl_s": ttl,
        "deceptive_belief_at_end": {f"g{g + 1}": float(res["system"].learner.to_belief(
            res["runs"][(g, "max")]["trajectory"].states[-1:, 2:])[0, g]) for g in (0, 1)},
        "goal_optimal_path_ttl_s": {f"g{g + 1}": _num(res["optimal"][g]["ttl_s"]) for g in (0, 1)},
        "heading_changes": {f"g{g + 1}": {**{s: heading_changes(res["runs"][(g, s)]["trajectory"].states[:, :2])
                                            for s in ("min", "max")},
                                         "optimal": heading_changes(res["optimal"][g]["path"])} for g in (0, 1)},
        "paper": PAPER,
        "setup": {"map": setup.map_name, "grid": [setup.n_xy, setup.n_xy, setup.n_logodds], "dt_s": setup.dt,
                  "steps": setup.steps, "goals": [list(g) for g in setup.goals], "start": list(setup.start),
                  "threshold": setup.threshold, "stay": setup.stay, "beta": setup.beta, "discount": setup.discount, "estimate": "log-odds"},
        "total_s": res["seconds"], "figures": paths,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/legibility", help="folder for the PNG figures")
    ap.add_argument("--json", action="store_true", help="print one JSON object of the key numbers")
    ap.add_argument("--stay", choices=("goals", "everywhere"), default="goals",
                    help="where the pedestrian may stand still (default: only at the goals)")
    args = ap.parse_args(argv)
    setup = LegibilitySetup(stay=args.stay)
    res = run(setup)
    paths = figures(setup, res, args.out)
    s = summary(setup, res, paths)
    if args.json:
        print(json.dumps(s))
    else:
        print(f"TTL (s) {s['ttl_s']}; goal-optimal path {s['goal_optimal_path_ttl_s']}; figures: {paths}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
