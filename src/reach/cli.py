"""``reach`` command line: TTL queries and figures for the ready-made scenarios."""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Optional, Sequence


def _finite_or_none(v: float) -> Optional[float]:
    return None if not math.isfinite(v) else round(float(v), 6)


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", choices=["intersection"], help="which scenario")
    p.add_argument("--preset", default="reference", help="reference | default | highway | highway-3way (default: reference)")
    p.add_argument("--threshold", type=float, default=0.27, help="control threshold delta: U = {u : P(u|x,g*) >= delta}")
    p.add_argument("--confidence", type=float, default=0.9, help="target confidence b(g*) >= this")
    p.add_argument("--strategy", choices=["max", "min"], default="max", help="max: adversarial (worst case), min: cooperative")
    p.add_argument("--human-speed", type=float, default=None, help="Dubins speed (m/s) override")
    p.add_argument("--no-cache", action="store_true", help="recompute instead of using the on-disk cache")


def _check_unit(name: str, v: float, open_interval: bool = False) -> None:
    ok = (0 < v < 1) if open_interval else (0 <= v <= 1)
    if not (math.isfinite(v) and ok):
        raise ValueError(f"{name} must lie in {'(0, 1)' if open_interval else '[0, 1]'}, got {v}")


def _model(args):
    from .scenarios.intersection import build_model

    _check_unit("--threshold", args.threshold)
    _check_unit("--confidence", args.confidence, open_interval=True)
    return build_model(args.preset, human_speed=args.human_speed)


def cmd_ttl(args) -> int:
    from .scenarios.intersection import REFERENCE_TTL_S

    if args.belief is not None or args.preset == "highway-3way":
        return _cmd_ttl_beliefs(args)
    if args.prior is None:
        args.prior = [0.2, 0.5, 0.8]
    for p in args.prior:
        _check_unit("--prior", p, open_interval=True)
    t0 = time.perf_counter()
    model = _model(args)
    sols = [model.solve(k, args.strategy, args.threshold, args.confidence, cache=not args.no_cache)
            for k in range(len(model.goal_names))]
    keys = [f"g{k + 1}" for k in range(len(sols))]
    results = []
    for p in args.prior:
        z = model.joint_state(model.config.start, p)[None]
        ttl = {k: float(s.ttl(z)[0]) for k, s in zip(keys, sols)}
        row = {"prior": p, "ttl_s": {k: _finite_or_none(v) for k, v in ttl.items()},
               "branch_time_s": _finite_or_none(max(ttl.values()))}
        if args.preset == "reference" and p in REFERENCE_TTL_S and args.strategy == "max" and args.threshold == 0.27:
            row["reference_ttl_s"] = REFERENCE_TTL_S[p]
        results.append(row)
    out = {"preset": args.preset, "dt_s": model.dt, "steps": model.config.steps, "strategy": args.strategy,
           "threshold": args.threshold, "confidence": args.confidence, "goal_names": dict(zip(keys, model.goal_names)),
           "human_start": list(model.config.start), "results": results,
           "out_of_grid": {k: s.stats.physical_out_of_grid for k, s in zip(keys, sols)},
           "wall_s": round(time.perf_counter() - t0, 3)}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"intersection TTL ({args.preset}; {args.strategy} strategy, delta {args.threshold}, "
          f"confidence {args.confidence}; dt {model.dt:.4f} s x {model.config.steps} steps)")
    names = ", ".join(f"{k} = {n}" for k, n in zip(keys, model.goal_names))
    print(f"goals: {names}; human start {tuple(round(v, 3) for v in model.config.start)}")
    fmt = lambda v: "not within horizon" if v is None else f"{v:.4f} s"
    header = f"{'prior b(g1)':>11} | " + " | ".join(f"{'TTL_' + k:>18}" for k in keys) + f" | {'branch time':>18}"
    if any("reference_ttl_s" in r for r in results):
        header += " | reference (g1, g2)"
    print(header)
    print("-" * len(header))
    for r in results:
        line = f"{r['prior']:>11} | " + " | ".join(f"{fmt(r['ttl_s'][k]):>18}" for k in keys)
        line += f" | {fmt(r['branch_time_s']):>18}"
        if "reference_ttl_s" in r:
            ref = r["reference_ttl_s"]
            line += f" | {ref['g1']:.4f} s, {ref['g2']:.4f} s"
        print(line)
    return 0


def _cmd_ttl_beliefs(args) -> int:
    """``--belief b1,b2,b3`` (full belief vectors, any number of goals): TTL per goal name."""
    from .scenarios.intersection_3way import parse_belief, ttl_rows

    if args.prior is not None:
        raise ValueError("--prior is b(g1) for two goals; with --belief or --preset highway-3way give full "
                         "belief vectors, e.g. --belief 0.34,0.33,0.33")
    from .scenarios.intersection import preset_config

    t0 = time.perf_counter()
    n = len(preset_config(args.preset).goals)
    texts = args.belief or ([",".join([f"{1 / n:.6f}"] * n)] + [",".join("0.6" if j == k else f"{0.4 / (n - 1):.6g}"
                                                                     for j in range(n)) for k in range(n)])
    beliefs = [parse_belief(t, n) for t in texts]  # bad input fails before any solve
    model = _model(args)
    sols = [model.solve(k, args.strategy, args.threshold, args.confidence, cache=not args.no_cache)
            for k in range(n)]
    rows = ttl_rows(model, sols, beliefs)
    out = {"preset": args.preset, "dt_s": model.dt, "steps": model.config.steps, "strategy": args.strategy,
           "threshold": args.threshold, "confidence": args.confidence, "goal_names": list(model.goal_names),
           "human_start": list(model.config.start), "results": rows, "wall_s": round(time.perf_counter() - t0, 3)}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"intersection TTL ({args.preset}; {args.strategy} strategy, delta {args.threshold}, "
          f"confidence {args.confidence}; dt {model.dt:.4f} s x {model.config.steps} steps)")
    fmt = lambda v: "never" if v is None else f"{v:.2f} s"
    print("belief (" + ", ".join(model.goal_names) + ") | " + " | ".join(f"TTL_{g}" for g in model.goal_names)
          + " | branch time")
    for r in rows:
        print(", ".join(f"{v:.3f}" for v in r["belief"]) + " | "
              + " | ".join(fmt(r["ttl_s"][g]) for g in model.goal_names) + f" | {fmt(r['branch_time_s'])}")
    return 0


def cmd_plot(args) -> int:
    from .plots import plot_intersection

    _check_unit("--prior", args.prior, open_interval=True)
    model = _model(args)
    if model.config.solver == "compact":
        raise ValueError(f"reach plot supports the two-goal presets; {args.preset!r} stores first-hit maps only "
                         "(see experiments/three_way_figure.py for the three-way figure)")
    files = plot_intersection(model, Path(args.out), prior=args.prior, heading=args.heading,
                              strategy=args.strategy, threshold=args.threshold, confidence=args.confidence,
                              cache=not args.no_cache)
    for f in files:
        print(f)
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="reach", description="Time-to-learn reachability analysis of adaptive human models.")
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("ttl", help="best/worst-case time to learn each goal, per prior")
    _add_common(p)
    p.add_argument("--prior", type=float, nargs="+", default=None, help="prior b(g1) values (two goals; default 0.2 0.5 0.8)")
    p.add_argument("--belief", action="append", default=None, metavar="B1,B2,...",
                   help="a full belief vector over the goals (repeatable), e.g. --belief 0.6,0.2,0.2 (highway-3way)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_ttl)
    p = sub.add_parser("plot", help="TTL map and worst-case human trajectory figures")
    _add_common(p)
    p.add_argument("--prior", type=float, default=0.5, help="prior b(g1)")
    p.add_argument("--heading", type=float, default=None, help="heading (rad) of the TTL map (default: the start's)")
    p.add_argument("--out", default="results/intersection", help="output folder for PNG files")
    p.set_defaults(func=cmd_plot)
    return ap


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:
        print(f"reach: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
