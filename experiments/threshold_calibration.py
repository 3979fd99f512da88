"""Calibrating delta from behaviour: how far each simulated human is from ``U^t``, and what that costs.

The worst-case TTL (the ``max-ttl`` branch time) is a guarantee only for humans whose actions stay in
``U^t = {u : P(u | x, g_true) >= delta}``. For each driver this experiment

1. runs the reduced driving table (``max-ttl``, commit execution, the quick table's robot speeds and
   human starts at the model's human speed of 6 m/s, both true goals, priors correct / incorrect /
   uniform, one seed) at the default delta = 0.27 and pools, over every observed step before the human
   reaches its goal, ``P(u_obs | x, g_true)`` (``u_obs`` = the model action the robot's
   :class:`contingency.human.belief.BeliefTracker` infers from the observed motion);
2. picks ``delta_95`` / ``delta_99``: the largest delta (rounded DOWN to 3 significant digits, the safe
   side) that keeps at least 95 % / 99 % of those steps inside ``U^t``;
3. reports the worst-case TTL from the model's start at the uniform prior (the branch time) at
   ``delta_99`` (``None`` = infinite: at that delta the analysis cannot promise learning at all, so
   ``max-ttl`` never branches), and re-runs the same driving table at ``delta_99`` (the adversarial
   driver then plays inside the wider ``U^t`` too).

    python experiments/threshold_calibration.py [--drivers a,b,...] [--json] [--out DIR] [--workers N]

JSON: ``{"drivers": {NAME: {"inside_share_at_0.27", "delta_95", "delta_99", "branch_time_s_at_delta_99",
"collision_rate_at_0.27", "collision_rate_at_delta_99", "efficiency_mean_m_at_0.27",
"efficiency_mean_m_at_delta_99", ...}}, ...}``; the figure ``threshold_calibration.png`` shows the
trade-off (delta vs branch time vs collision rate). Efficiency = the robot's final distance to its goal
(m, lower is better).
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import itertools
import json
import math
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np

DEFAULT_DRIVERS = ("idm", "late-decider", "lane-drift", "beta-mismatch", "noisily-rational", "adversarial")
BASE_DELTA = 0.27
QUANTILES = {"delta_95": 0.95, "delta_99": 0.99}
U_T_TOL = 1e-12  # as contingency.human.belief.U_T_TOL

#: The driving table of step 1 and 3: the quick table's axes at the model's human speed.
FULL = {
    "goals": ("straight", "left"),
    "priors": {"correct": 0.8, "incorrect": 0.2, "uniform": 0.5},
    "robot_speed": {"stopped": 0.0, "fast": 5.0},
    "human_start": {"far": (-2.0, -25.0, math.pi / 2), "near": (-2.0, -19.0, math.pi / 2)},
    "seeds": (0,),
}
#: A reduced table for tests (one robot speed and start, uniform prior).
REDUCED = {
    "goals": ("straight", "left"),
    "priors": {"uniform": 0.5},
    "robot_speed": {"fast": 5.0},
    "human_start": {"far": (-2.0, -25.0, math.pi / 2)},
    "seeds": (0,),
}


def round_down(x: float, digits: int = 3) -> float:
    """``x`` >= 0 rounded down to ``digits`` significant digits (0 stays 0)."""
    if not (math.isfinite(x) and x >= 0):
        raise ValueError(f"delta must be a finite number >= 0, got {x!r}")
    if x == 0:
        return 0.0
    e = math.floor(math.log10(x)) - digits + 1
    r = math.floor(x / 10.0**e) * 10.0**e
    r = float(f"{r:.{digits}g}")
    return r if r <= x else float(f"{r - 10.0**e:.{digits}g}")


def calibrated_delta(p: np.ndarray, keep: float) -> float:
    """The largest delta (3 significant digits, rounded down) with ``P >= delta`` for at least
    ``keep`` of the values ``p``."""
    p = np.sort(np.asarray(p, dtype=float))
    if p.size == 0:
        raise ValueError("no observed steps to calibrate delta from")
    if not 0.0 < keep <= 1.0:
        raise ValueError(f"keep must be in (0, 1], got {keep}")
    idx = int(math.floor((1.0 - keep) * p.size + 1e-9))
    return round_down(float(p[min(idx, p.size - 1)]))


def inside_share(p: np.ndarray, delta: float) -> float:
    """Share of the values ``p`` with ``p >= delta`` (the ``U^t`` test's tolerance)."""
    p = np.asarray(p, dtype=float)
    return float(np.mean(p >= delta - U_T_TOL)) if p.size else float("nan")


def episode_params(driver: str, delta: float, table: dict) -> list[dict]:
    """``EpisodeConfig`` keyword arguments of one driver's driving table at ``delta``."""
    out = []
    for seed, goal, (_pk, p_true), (_rk, rv), (_hk, hs) in itertools.product(
            table["seeds"], table["goals"], table["priors"].items(), table["robot_speed"].items(),
            table["human_start"].items()):
        b = p_true if goal == "straight" else 1.0 - p_true
        out.append({"planner": "max-ttl", "goal": goal, "prior": b, "driver": driver, "seed": seed,
                    "robot_speed": rv, "human_start": list(hs), "duration_s": 8.0, "execution": "commit",
                    "threshold": float(delta)})
    return out


def _warm(delta: float) -> float:
    """Build (solve or load) the TTL oracle at ``delta``; returns the branch time from the model's start
    at the uniform prior (s, inf if not learnt within the horizon)."""
    from contingency.episode import get_oracle
    from contingency.human.model import load_human_model

    model = load_human_model(None)
    try:
        oracle = get_oracle(model, threshold=float(delta), confidence=0.9)
    except FileNotFoundError:  # another process saved the same analysis at the same moment: load it
        oracle = get_oracle(model, threshold=float(delta), confidence=0.9)
    return float(oracle.branch_time_s(np.asarray(model.config.start, float), 0.5))


def _episode(params: dict) -> dict:
    from contingency.sweep import run_real_episode

    r = run_real_episode(params)
    return {k: r.get(k) for k in ("collision", "goal_distance_m", "min_distance_m", "observed_action_likelihoods",
                                  "inside_ut_share", "guarantee_held", "branch_time_used_s")}


class _Runner:
    """Runs tasks inline (workers = 0) or on a spawn process pool, results in submission order."""

    def __init__(self, workers: int) -> None:
        self.pool = (cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
                     if workers > 0 else None)

    def map(self, fn, items, desc: str, progress: bool) -> list:
        from tqdm.auto import tqdm

        items = list(items)
        bar = tqdm(total=len(items), desc=desc, unit="task", disable=not progress, file=sys.stderr)
        try:
            if self.pool is None:
                out = []
                for it in items:
                    out.append(fn(it))
                    bar.update(1)
                return out
            futs = [self.pool.submit(fn, it) for it in items]
            for _ in cf.as_completed(futs):
                bar.update(1)
            return [f.result() for f in futs]
        finally:
            bar.close()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()


def _table_stats(recs: list[dict]) -> dict:
    col = [bool(r["collision"]) for r in recs]
    eff = [float(r["goal_distance_m"]) for r in recs]
    held = [r["guarantee_held"] for r in recs if isinstance(r.get("guarantee_held"), bool)]
    return {"collision_rate": float(np.mean(col)), "efficiency_mean_m": float(np.mean(eff)),
            "safety_mean_m": float(np.mean([float(r["min_distance_m"]) for r in recs])),
            "guarantee_held_rate": (sum(held) / len(held)) if held else None, "guarantee_determined": len(held),
            "episodes": len(recs)}


def _none_if_inf(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def run(drivers: tuple[str, ...] = DEFAULT_DRIVERS, table: dict = FULL, workers: int = 2,
        progress: bool = True) -> dict:
    """The whole experiment; returns the JSON-able result (see the module docstring)."""
    from contingency.drivers.registry import available_drivers

    bad = [d for d in drivers if d not in available_drivers()]
    if bad or not drivers:
        raise ValueError(f"--drivers: unknown driver(s) {bad}; valid drivers: {', '.join(available_drivers())}")
    t0 = time.perf_counter()
    runner = _Runner(workers)
    try:
        bt_base = runner.map(_warm, [BASE_DELTA], "TTL analysis at 0.27", progress)[0]
        jobs = [p for d in drivers for p in episode_params(d, BASE_DELTA, table)]
        recs = runner.map(_episode, jobs, "driving at delta 0.27", progress)
        base: dict[str, list[dict]] = {d: [] for d in drivers}
        for p, r in zip(jobs, recs):
            base[p["driver"]].append(r)
        lik = {d: np.array([v for r in base[d] for v in r["observed_action_likelihoods"] if v is not None])
               for d in drivers}
        deltas = {d: {k: calibrated_delta(lik[d], q) for k, q in QUANTILES.items()} for d in drivers}
        new = sorted({dd["delta_99"] for dd in deltas.values()} - {BASE_DELTA})
        bts = dict(zip(new, runner.map(_warm, new, "TTL analyses at calibrated deltas", progress)))
        bts[BASE_DELTA] = bt_base
        jobs = [p for d in drivers for p in episode_params(d, deltas[d]["delta_99"], table)]
        recs = runner.map(_episode, jobs, "driving at delta_99", progress)
        cal: dict[str, list[dict]] = {d: [] for d in drivers}
        for p, r in zip(jobs, recs):
            cal[p["driver"]].append(r)
    finally:
        runner.close()
    out: dict = {"drivers": {}}
    for d in drivers:
        s0, s1 = _table_stats(base[d]), _table_stats(cal[d])
        d95, d99 = deltas[d]["delta_95"], deltas[d]["delta_99"]
        p = lik[d]
        out["drivers"][d] = {
            "inside_share_at_0.27": inside_share(p, BASE_DELTA),
            "delta_95": d95,
            "delta_99": d99,
            "branch_time_s_at_delta_99": _none_if_inf(bts[d99]),
            "collision_rate_at_0.27": s0["collision_rate"],
            "collision_rate_at_delta_99": s1["collision_rate"],
            "efficiency_mean_m_at_0.27": s0["efficiency_mean_m"],
            "efficiency_mean_m_at_delta_99": s1["efficiency_mean_m"],
            # more detail
            "inside_share_at_delta_95": inside_share(p, d95),
            "inside_share_at_delta_99": inside_share(p, d99),
            "branch_time_s_at_0.27": _none_if_inf(bts[BASE_DELTA]),
            "guarantee_held_rate_at_0.27": s0["guarantee_held_rate"],
            "guarantee_held_rate_at_delta_99": s1["guarantee_held_rate"],
            "safety_mean_m_at_0.27": s0["safety_mean_m"],
            "safety_mean_m_at_delta_99": s1["safety_mean_m"],
            "observed_steps": int(p.size),
            "likelihood_quantiles": {str(q): float(np.quantile(p, q)) for q in (0.01, 0.05, 0.25, 0.5)},
            "episodes_per_delta": s0["episodes"],
        }
    out["branch_time_s_by_delta"] = {f"{k:g}": _none_if_inf(v) for k, v in sorted(bts.items())}
    out["setting"] = {"planner": "max-ttl", "execution": "commit", "human_speed_mps": "model (6)",
                      "goals": list(table["goals"]), "priors": table["priors"],
                      "robot_speed": table["robot_speed"], "human_start": {k: list(v) for k, v in
                                                                           table["human_start"].items()},
                      "seeds": list(table["seeds"]), "branch_time_at": "model start, prior b = 0.5",
                      "confidence": 0.9}
    out["elapsed_s"] = round(time.perf_counter() - t0, 1)
    return out


def plot(result: dict, path: str | Path) -> Path:
    """The trade-off: delta vs branch time (the TTL analysis; infinite = triangles at the top), and per
    driver the max-ttl collision rate and efficiency at 0.27 (hollow) and at its delta_99 (filled)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(15, 4.4))
    bt = sorted((max(float(k), 1e-6), v) for k, v in result["branch_time_s_by_delta"].items())
    finite = [(k, v) for k, v in bt if v is not None]
    top = max([v for _k, v in finite] + [1.0]) * 1.15
    if finite:
        ax1.plot([k for k, _ in finite], [v for _, v in finite], "k.-", label="worst-case TTL")
    inf = [k for k, v in bt if v is None]
    if inf:
        ax1.plot(inf, [top] * len(inf), "k^", label="infinite (never learnt: max-ttl never branches)")
    ax1.axvline(BASE_DELTA, color="grey", ls="--", lw=0.8)
    ax1.set_xscale("log")
    ax1.set_ylim(0, top * 1.08)
    ax1.set_xlabel("delta  (U^t = {u : P(u | x, g*) >= delta})")
    ax1.set_ylabel("branch time = worst-case TTL [s]\n(model start, b = 0.5)")
    ax1.set_title("analysis: a smaller delta branches later (or never)")
    ax1.legend(fontsize=7, loc="lower left")
    for i, (name, r) in enumerate(result["drivers"].items()):
        c = f"C{i}"
        x0, x1 = BASE_DELTA, max(r["delta_99"], 1e-6)
        ax1.axvline(x1, color=c, lw=1.0, alpha=0.7)
        for ax, key in ((ax2, "collision_rate"), (ax3, "efficiency_mean_m")):
            y0, y1 = r[f"{key}_at_0.27"], r[f"{key}_at_delta_99"]
            ax.plot([x0, x1], [y0, y1], "-", color=c, alpha=0.5)
            ax.plot([x0], [y0], "o", color=c, mfc="none", ms=8)
            ax.plot([x1], [y1], "o", color=c, label=f"{name}: delta_99 = {r['delta_99']:.3g} "
                                                    f"({100 * r['inside_share_at_0.27']:.0f}% inside at 0.27)")
    for ax in (ax2, ax3):
        ax.set_xscale("log")
        ax.set_xlabel("delta")
    ax2.set_ylim(-0.02, max(0.12, 1.2 * max(max(r["collision_rate_at_0.27"], r["collision_rate_at_delta_99"])
                                             for r in result["drivers"].values())))
    ax2.set_ylabel("max-ttl collision rate")
    ax2.set_title("driving: at 0.27 (hollow) and at delta_99 (filled)")
    ax2.legend(fontsize=6.5, loc="upper left")
    ax3.set_ylabel("efficiency: distance left to the robot's goal [m]")
    ax3.set_title("cost: lower is better")
    from contingency.report.outputs import save_figure

    return save_figure(fig, path, dpi=110)


def to_markdown(result: dict) -> str:
    """The per-driver summary as a Markdown table."""
    def f(v, fmt="{:.3g}"):
        return "-" if v is None else fmt.format(v)

    def pct(v):
        return "-" if v is None else f"{100 * v:.0f}%"

    lines = ["| driver | inside U^t at 0.27 | delta_95 | delta_99 | branch time at 0.27 | at delta_99 "
             "| collisions at 0.27 | at delta_99 | efficiency at 0.27 | at delta_99 | guarantee held at 0.27 "
             "| at delta_99 |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, r in result["drivers"].items():
        bt0 = r["branch_time_s_at_0.27"]
        lines.append(
            f"| {name} | {pct(r['inside_share_at_0.27'])} | {f(r['delta_95'])} | {f(r['delta_99'])} "
            f"| {f(bt0, '{:.2f} s')} | {f(r['branch_time_s_at_delta_99'], '{:.2f} s') if r['branch_time_s_at_delta_99'] is not None else 'inf'} "
            f"| {pct(r['collision_rate_at_0.27'])} | {pct(r['collision_rate_at_delta_99'])} "
            f"| {r['efficiency_mean_m_at_0.27']:.2f} m | {r['efficiency_mean_m_at_delta_99']:.2f} m "
            f"| {pct(r['guarantee_held_rate_at_0.27'])} | {pct(r['guarantee_held_rate_at_delta_99'])} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring); bad input prints ``error: ...`` and returns 2."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--drivers", default=",".join(DEFAULT_DRIVERS), help="comma-separated driver names")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON object")
    ap.add_argument("--out", type=Path, default=Path("results") / "threshold_calibration",
                    help="output folder (JSON, Markdown, PNG)")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: CPU count; 0 = inline)")
    ap.add_argument("--reduced", action="store_true", help="one robot speed, start and prior (for tests)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    drivers = tuple(s.strip() for s in args.drivers.split(",") if s.strip())
    workers = multiprocessing.cpu_count() if args.workers is None else args.workers
    if workers < 0:
        print(f"error: --workers must be >= 0, got {workers}", file=sys.stderr)
        return 2
    try:
        result = run(drivers, REDUCED if args.reduced else FULL, workers, progress=not args.no_progress)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "threshold_calibration.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "threshold_calibration.md").write_text(to_markdown(result))
    png = plot(result, out / "threshold_calibration.png")
    if args.json:
        print(json.dumps(result))
    else:
        print(to_markdown(result))
        print(f"written: {out}/threshold_calibration.{{json,md}}, {png}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
