"""``reach`` command line: TTL queries and figures for the ready-made scenarios."""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Mapping, Optional, Sequence

import numpy as np


MAX_HUMAN_SPEED = 20.0
"""Largest ``--human-speed`` (m/s), as ``contingency``'s ``EpisodeConfig.human_speed``: faster, the car
crosses the 15.5 m reference box in a handful of steps and leaves the grid on every step."""


def _finite_or_none(v: float) -> Optional[float]:
    return None if not math.isfinite(v) else round(float(v), 6)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """``--help`` that shows every option's default (unless its text already names one) and keeps the
    descriptions' line breaks."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("(default" in text or "; default" in text or action.default is None
                or action.default is argparse.SUPPRESS or isinstance(action.default, bool) or action.default == []
                or not action.option_strings):
            return text
        return f"{text} (default: %(default)s)"


PRESET_NAMES = ("reference", "default", "highway", "highway-3way", "highway-long")

_INTERSECTION = """The unsignalized intersection: an oncoming human car (Dubins, fixed speed) goes straight (g1) or
turns left (g2) (highway-3way: straight, left or right); the robot learns its goal by Bayes.
Presets: reference = the paper's MATLAB set-up (paper frame, 30x30x20 grid, nearest snapping);
default = the same scene with accurate numerics; highway = highway-env's intersection-v0 frame
(x right, y down), 6 m/s human, dt 0.1 s; highway-3way = three goals (give --belief)."""


def _scenario_parser(sub, command: str, help_text: str) -> argparse.ArgumentParser:
    """``reach COMMAND intersection``: the one scenario, with its own --help."""
    p = sub.add_parser(command, help=help_text, description=f"{help_text[0].upper()}{help_text[1:]}.",
                       formatter_class=HelpFormatter)
    scen = p.add_subparsers(dest="scenario", required=True, metavar="SCENARIO",
                            title="scenarios (reach %s SCENARIO --help for its options)" % command)
    q = scen.add_parser("intersection", help="the unsignalized intersection (presets: %s)" % ", ".join(PRESET_NAMES),
                        description=f"reach {command} intersection: {help_text}.\n\n{_INTERSECTION}",
                        formatter_class=HelpFormatter)
    _add_common(q)
    return q


def finite_or_none(obj):
    """``obj`` (nested dicts/lists of JSON data) with every NaN and infinity replaced by None: strict
    JSON (RFC 8259)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    return obj


def _print_json(obj) -> None:
    """Print one strict JSON object (NaN and infinities as null)."""
    print(json.dumps(finite_or_none(obj), allow_nan=False))


def _fmt(v, spec: str = ".3f") -> str:
    """A number for the text output; ``-`` for a missing one (None or NaN)."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return format(v, spec)


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="reference", metavar="PRESET",
                   help=f"one of {', '.join(PRESET_NAMES)}")
    p.add_argument("--threshold", type=float, default=0.27,
                   help="control threshold delta in [0, 1]: U = {u : P(u|x,g*) >= delta}")
    p.add_argument("--confidence", type=float, default=0.9,
                   help="target confidence in (0, 1): b(g*) >= this (below 0.99 with the reference preset, whose "
                        "band target is [confidence + 0.005, 0.995])")
    p.add_argument("--strategy", choices=["max", "min"], default="max", help="max: adversarial (worst case), min: cooperative")
    p.add_argument("--human-speed", type=float, default=None,
                   help="human car speed in (0, 20] m/s (default: the preset's)")
    p.add_argument("--no-cache", action="store_true", help="recompute instead of using the on-disk cache ($REACH_CACHE_DIR)")
    p.add_argument("--admissible", choices=["node", "state"], default=None,
                   help="where U^t = {u : P(u|x,g*) >= delta} is evaluated: the nearest Q-grid node or the exact "
                        "state (default: the preset's; state for highway, default and highway-3way)")


def _check_unit(name: str, v: float, open_interval: bool = False) -> None:
    ok = (0 < v < 1) if open_interval else (0 <= v <= 1)
    if not (math.isfinite(v) and ok):
        raise ValueError(f"{name} must lie in {'the open interval (0, 1)' if open_interval else '[0, 1]'}, got {v}")


def _model(args):
    from .scenarios.intersection import build_model

    _check_unit("--threshold", args.threshold)
    _check_unit("--confidence", args.confidence, open_interval=True)
    if args.human_speed is not None and not (math.isfinite(args.human_speed)
                                             and 0 < args.human_speed <= MAX_HUMAN_SPEED):
        raise ValueError(f"--human-speed must be in (0, {MAX_HUMAN_SPEED:g}] m/s, got {args.human_speed}")
    overrides = {}
    if getattr(args, "admissible", None) is not None:
        overrides["controls_at"] = args.admissible
    return build_model(args.preset, human_speed=args.human_speed, cache=not args.no_cache, **overrides)


def parse_state(text: str) -> list[float]:
    """``"X,Y,HEADING"`` (m, m, rad; the preset's frame) -> three finite floats; ValueError naming ``--state``."""
    try:
        v = [float(t) for t in str(text).split(",")]
    except ValueError:
        raise ValueError(f"--state must be X,Y,HEADING (three numbers: m, m, rad), got {text!r}") from None
    if len(v) != 3 or not all(math.isfinite(t) for t in v):
        raise ValueError(f"--state must be X,Y,HEADING (three finite numbers: m, m, rad), got {text!r}")
    return v


def _quarter_turns(args, model) -> int:
    """``--approach``'s quarter turns (0 without it), checked against the preset's frame."""
    name = getattr(args, "approach", None)
    if name is None:
        return 0
    from .scenarios.approaches import quarter_turns

    try:
        k = quarter_turns(name)
    except ValueError as exc:
        raise ValueError(f"--{exc}") from None
    if model.config.frame != "highway-env":
        raise ValueError(f"--approach is for highway-env's intersection (presets highway, highway-3way), not --preset "
                         f"{args.preset}")
    if k and model.config.controls_at != "state":
        raise ValueError("--approach other than north needs --admissible state (the node set snaps to the north grid)")
    return k


def _states(args, model) -> list[list[float]]:
    """The human states of ``--state`` (default: the preset's start; world poses of ``--approach``), checked
    against the model's grid (in the analysis' own frame)."""
    from .scenarios.approaches import to_approach

    k = _quarter_turns(args, model)
    if not args.state:
        return [_start(args, model)]
    out = []
    c = model.config
    for text in args.state:
        x = parse_state(text)
        xa = to_approach(np.asarray(x), k)
        for name, v, (lo, hi) in (("X", xa[0], c.x_range), ("Y", xa[1], c.y_range)):
            if not lo <= v <= hi:
                where = "" if not k else f" (in the {args.approach} approach's rotated frame)"
                raise ValueError(f"--state {text}: {name} = {v:g} m lies outside the model's grid [{lo:g}, {hi:g}] m{where}")
        out.append(x)
    return out


def _start(args, model) -> list[float]:
    """The human's lane start: the preset's, or its world pose on ``--approach``."""
    from .scenarios.approaches import to_world

    return [float(v) for v in to_world(model.config.start, _quarter_turns(args, model))]


def _analysis_state(args, model, x) -> list[float]:
    """World pose ``x`` of ``--approach`` -> the pose the (north) analysis reads (the identity without it)."""
    from .scenarios.approaches import to_approach

    k = _quarter_turns(args, model)
    return x if not k else [float(v) for v in to_approach(np.asarray(x, dtype=float), k)]


def _approach_keys(args, model) -> dict:
    """The JSON keys ``--approach`` adds: its name, quarter turns and the world goal poses."""
    if getattr(args, "approach", None) is None:
        return {}
    from .scenarios.approaches import ApproachModel

    am = ApproachModel(model, args.approach)
    return {"approach": args.approach, "quarter_turns": am.k,
            "goals_world": {n: [round(v, 9) for v in g] for n, g in am.goals.items()}}


def cmd_ttl(args) -> int:
    from .scenarios.intersection import REFERENCE_TTL_S

    if args.belief is not None or args.preset == "highway-3way":
        return _cmd_ttl_beliefs(args)
    if args.prior is None:
        args.prior = [0.2, 0.5, 0.8]
    for p in args.prior:
        _check_unit("--prior", p, open_interval=True)
    _check_exact_args(args)
    t0 = time.perf_counter()
    model = _model(args)
    states = _states(args, model)
    sols = _grid_solutions(model, args)
    keys = list(model.goal_names)  # every per-goal map of the JSON is keyed by goal name (as ttl_exact_s)
    results = []
    for x in states:
        for p in args.prior:
            z = model.joint_state(_analysis_state(args, model, x), p)[None]
            ttl = {k: math.inf if s is None else float(s.ttl(z)[0]) for k, s in zip(keys, sols)}
            row = {"state": x, "prior": p, "ttl_s": {k: _finite_or_none(v) for k, v in ttl.items()},
                   "branch_time_s": _finite_or_none(max(ttl.values()))}
            if args.exact:
                row.update(_exact_row(model, args, z))
            if (args.preset == "reference" and p in REFERENCE_TTL_S and args.strategy == "max" and args.threshold == 0.27
                    and args.human_speed is None and args.confidence == 0.9 and not args.state):
                row["reference_ttl_s"] = {name: REFERENCE_TTL_S[p][f"g{k + 1}"] for k, name in enumerate(keys)}
            results.append(row)
    out = {"preset": args.preset, "dt_s": model.dt, "steps": model.config.steps, "strategy": args.strategy,
           "threshold": args.threshold, "confidence": args.confidence, "goal_names": {f"g{k + 1}": n for k, n in enumerate(model.goal_names)},
           "admissible": model.config.controls_at, **_approach_keys(args, model),
           "human_start": _start(args, model), "results": results,
           "out_of_grid": {k: None if s is None else s.stats.physical_out_of_grid for k, s in zip(keys, sols)},
           "wall_s": round(time.perf_counter() - t0, 3)}
    if args.json:
        _print_json(out)
        return 0
    print(f"intersection TTL ({args.preset}; {args.strategy} strategy, delta {args.threshold}, "
          f"confidence {args.confidence}; dt {model.dt:.4f} s x {model.config.steps} steps)")
    labels = [f"g{k + 1}" for k in range(len(keys))]  # the text table's columns: g1, g2 (named on this line)
    print(f"goals: {_goal_labels(labels, model.goal_names)}; human start "
          f"{tuple(round(v, 3) for v in _start(args, model))}"
          + (f" ({args.approach} approach)" if getattr(args, "approach", None) else ""))
    fmt = lambda v: ("-" if args.no_grid else "not within horizon") if v is None else f"{v:.4f} s"
    header = f"{'state':>22} | {'prior b(g1)':>11} | " + " | ".join(f"{'TTL_' + k:>18}" for k in labels)
    if args.exact:
        header += " | " + " | ".join(f"{'exact TTL_' + k:>18}" for k in labels)
    header += f" | {'branch time':>18}"
    if any("reference_ttl_s" in r for r in results):
        header += " | reference (g1, g2)"
    print(header)
    print("-" * len(header))
    for r in results:
        st = ",".join(f"{v:.3f}" for v in r["state"])
        line = f"{st:>22} | {r['prior']:>11} | " + " | ".join(f"{fmt(r['ttl_s'][k]):>18}" for k in keys)
        if args.exact:
            line += " | " + " | ".join(f"{_fmt_bounds(r, n):>18}" for n in model.goal_names)
        line += f" | {fmt(r['branch_time_s']):>18}"
        if "reference_ttl_s" in r:
            ref = r["reference_ttl_s"]
            line += " | " + ", ".join(f"{ref[k]:.4f} s" for k in keys)
        print(line)
    return 0


def _goal_labels(keys: Sequence[str], names: Sequence[str]) -> str:
    """``g1 (straight), g2 (left)``: the goals as the table's columns name them, with their meaning."""
    meaning = {"g1": "straight", "g2": "left"}
    return ", ".join(f"{k} ({n if n != k else meaning.get(k, k)})" for k, n in zip(keys, names))



def _grid_solutions(model, args) -> list:
    """The grid solution per goal (the ``ttl_s`` maps), or ``None`` per goal with ``--no-grid``."""
    if args.no_grid:
        return [None] * len(model.goal_names)
    return [model.solve(k, args.strategy, args.threshold, args.confidence, cache=not args.no_cache)
            for k in range(len(model.goal_names))]


def _check_exact_args(args) -> None:
    if args.no_grid and not args.exact:
        raise ValueError("--no-grid needs --exact: without the grid maps only the certified answer is computed")
    if isinstance(args.max_nodes, bool) or args.max_nodes < 1:
        raise ValueError(f"--max-nodes must be a positive integer, got {args.max_nodes}")
    tb = args.time_budget
    if tb is not None and not (math.isfinite(tb) and tb > 0):
        raise ValueError(f"--time-budget must be a positive number of seconds, got {tb}")


def _exact_row(model, args, z) -> dict:
    """Certified TTL bounds (s) per goal name at joint state ``z`` (:func:`reach.ttl_bounds` of the model's
    own game): ``ttl_exact_s`` (null where the exact search did not finish, or not within the horizon),
    ``ttl_upper_s``, ``ttl_lower_s`` (null = inf), ``exact`` per goal, ``branch_time_s`` = max upper."""
    from .bounds import ttl_bounds

    ex, up, lo, fin = {}, {}, {}, {}
    for k, name in enumerate(model.goal_names):
        q = model.query(k, args.strategy, args.threshold, args.confidence)
        b = ttl_bounds(model.system, q, z, model.config.steps, model.config.tol, max_nodes=args.max_nodes,
                       time_budget_s=args.time_budget)
        ex[name] = _finite_or_none(b.lower_s) if b.exact else None
        up[name], lo[name], fin[name] = _finite_or_none(b.upper_s), _finite_or_none(b.lower_s), bool(b.exact)
    uppers = [math.inf if v is None else v for v in up.values()]
    return {"ttl_exact_s": ex, "ttl_upper_s": up, "ttl_lower_s": lo, "exact": fin,
            "branch_time_s": _finite_or_none(max(uppers))}


def _fmt_bounds(r: dict, name: str) -> str:
    fmt = lambda v: "never" if v is None else f"{v:.2f}"
    if r["exact"][name]:
        return "not within horizon" if r["ttl_exact_s"][name] is None else f"{r['ttl_exact_s'][name]:.4f} s"
    return f"[{fmt(r['ttl_lower_s'][name])}, {fmt(r['ttl_upper_s'][name])}] s"


MAX_VALIDATION_SAMPLES = 1_000_000
"""Largest ``reach validate --samples`` (each sample is one exact search; the default is 300)."""


def cmd_validate(args) -> int:
    """Grid TTL vs exact enumeration at sampled continuous states (JSON keys: see docs/intersection.md)."""
    from .scenarios.intersection import solve_margin_model, validation_samples
    from .validate import summarize, validate

    t0 = time.perf_counter()
    model = _model(args)
    names = list(model.goal_names)
    keys = [f"g{k + 1}" for k in range(len(names))]
    if args.goal is None:
        goals = list(range(len(names)))
    elif args.goal in names or args.goal in keys:
        goals = [names.index(args.goal) if args.goal in names else keys.index(args.goal)]
    else:
        raise ValueError(f"--goal must be one of {names + keys}, got {args.goal!r}")
    if not 1 <= args.samples <= MAX_VALIDATION_SAMPLES:
        raise ValueError(f"--samples must be an integer in [1, {MAX_VALIDATION_SAMPLES:,}], got {args.samples}")
    if args.max_nodes < 1:
        raise ValueError(f"--max-nodes must be a positive integer, got {args.max_nodes}")
    if args.out is not None:  # checked before the computation
        _check_out(args.out)
    z = validation_samples(model, args.preset, args.samples, args.seed)
    by_goal, errs, results, undetermined = {}, [], {}, {}
    for k in goals:
        if args.solver == "margin":
            sol = solve_margin_model(model, k, args.strategy, args.threshold, args.confidence, cache=not args.no_cache)
        else:
            sol = model.solve(k, args.strategy, args.threshold, args.confidence, cache=not args.no_cache)
        v = validate(sol, z, max_nodes=args.max_nodes, progress=not args.json)
        ok = v.determined
        err = v.error_steps[ok]
        by_goal[names[k]] = v.summary()
        undetermined[names[k]] = int((~ok).sum())
        errs.append(err)
        results[names[k]] = v
    all_err = np.concatenate(errs)
    out = {"preset": args.preset, **summarize(all_err), "by_goal": by_goal, "strategy": args.strategy,
           "solver": args.solver, "admissible": model.config.controls_at, "seed": args.seed, "samples_per_goal": args.samples,
           "undetermined": int(sum(undetermined.values())), "dt_s": model.dt, "steps": model.config.steps,
           "wall_s": round(time.perf_counter() - t0, 1)}
    if args.out:
        from .plots import plot_validation

        out["figure"] = str(plot_validation(model, results, Path(args.out), args.preset))
        csv = Path(args.out) / f"validation_{args.preset}.csv"
        with open(csv, "w") as fh:
            fh.write("goal,x_m,y_m,heading_rad,estimate,grid_steps,exact_steps\n")  # exact -2: undetermined
            for name, v in results.items():
                for zi, gi, ei in zip(v.z, v.grid_steps, v.exact_steps):
                    fh.write(f"{name},{zi[0]:.6f},{zi[1]:.6f},{zi[2]:.6f},{zi[3]:.6f},{gi},{ei}\n")
        out["csv"] = str(csv)
    if args.json:
        _print_json(out)
        return 0
    print(f"intersection validation ({args.preset}, {args.strategy}, {args.solver} solver): grid TTL - exact TTL "
          f"at {args.samples} sampled states per goal")
    for name, s in [("all", out)] + list(by_goal.items()):
        print(f"  {name:>10}: equal {_fmt(s['exact_equal'])}, within one step {_fmt(s['within1'])}, optimistic by >= 2 "
              f"{_fmt(s['optimistic_by_2plus'])}, max optimistic {s['max_optimistic_steps']} / pessimistic "
              f"{s['max_pessimistic_steps']} steps ({s['samples']} states)")
    if out.get("figure"):
        print(out["figure"])
    return 0


def _cmd_ttl_beliefs(args) -> int:
    """``--belief b1,b2,b3`` (full belief vectors, any number of goals): TTL per goal name."""
    from .scenarios.intersection_3way import parse_belief, ttl_rows

    if args.prior is not None:
        raise ValueError("--prior is b(g1) for two goals; with --belief or --preset highway-3way give full "
                         "belief vectors, e.g. --belief 0.34,0.33,0.33")
    from .scenarios.intersection import preset_config

    _check_exact_args(args)
    t0 = time.perf_counter()
    n = len(preset_config(args.preset).goals)
    texts = args.belief or ([",".join([f"{1 / n:.6f}"] * n)] + [",".join("0.6" if j == k else f"{0.4 / (n - 1):.6g}"
                                                                     for j in range(n)) for k in range(n)])
    beliefs = [parse_belief(t, n) for t in texts]  # bad input fails before any solve
    model = _model(args)
    states = _states(args, model)
    sols = _grid_solutions(model, args)
    rows = []
    for x in states:
        grid_rows = ([{"belief": [round(float(v), 6) for v in b], "ttl_s": {g: None for g in model.goal_names},
                       "branch_time_s": None} for b in beliefs] if args.no_grid
                     else ttl_rows(model, sols, beliefs, x_h=_analysis_state(args, model, x)))
        for r, b in zip(grid_rows, beliefs):
            r = {"state": x, **r}
            if args.exact:  # certified bounds per goal (reach.ttl_bounds); the branch time is the max upper
                r.update(_exact_row(model, args, model.joint_state(_analysis_state(args, model, x),
                                                                   np.asarray(b, dtype=float))[None]))
            rows.append(r)
    out = {"preset": args.preset, "dt_s": model.dt, "steps": model.config.steps, "strategy": args.strategy,
           "threshold": args.threshold, "confidence": args.confidence, "goal_names": list(model.goal_names),
           "admissible": model.config.controls_at, **_approach_keys(args, model),
           "human_start": _start(args, model), "results": rows,
           "wall_s": round(time.perf_counter() - t0, 3)}
    if args.json:
        _print_json(out)
        return 0
    print(f"intersection TTL ({args.preset}; {args.strategy} strategy, delta {args.threshold}, "
          f"confidence {args.confidence}; dt {model.dt:.4f} s x {model.config.steps} steps)")
    fmt = lambda v: ("-" if args.no_grid else "never") if v is None else f"{v:.2f} s"
    print("state | belief (" + ", ".join(model.goal_names) + ") | " + " | ".join(f"TTL_{g}" for g in model.goal_names)
          + (" | " + " | ".join(f"exact TTL_{g}" for g in model.goal_names) if args.exact else "") + " | branch time")
    for r in rows:
        print(",".join(f"{v:.3f}" for v in r["state"]) + " | " + ", ".join(f"{v:.3f}" for v in r["belief"]) + " | "
              + " | ".join(fmt(r["ttl_s"][g]) for g in model.goal_names)
              + (" | " + " | ".join(_fmt_bounds(r, g) for g in model.goal_names) if args.exact else "")
              + f" | {fmt(r['branch_time_s'])}")
    return 0


def cmd_plot(args) -> int:
    from .plots import plot_intersection

    _check_unit("--prior", args.prior, open_interval=True)
    if args.heading is not None and not math.isfinite(args.heading):
        raise ValueError(f"--heading must be a finite angle in rad, got {args.heading}")
    _check_out(args.out)
    model = _model(args)
    if model.config.solver in ("compact", "compact-value"):
        raise ValueError(f"reach plot supports the two-goal presets; {args.preset!r} stores first-hit maps only "
                         "(see experiments/three_way_figure.py for the three-way figure)")
    files = plot_intersection(model, Path(args.out), prior=args.prior, heading=args.heading,
                              strategy=args.strategy, threshold=args.threshold, confidence=args.confidence,
                              cache=not args.no_cache)
    for f in files:
        print(f)
    return 0


def cmd_cache(args) -> int:
    """``reach cache info|clear``: the on-disk cache's folder, entries and sizes."""
    from .scenarios.cache import cache_info, clear_cache, human_bytes

    if args.action == "info":
        info = cache_info()
        if args.json:
            _print_json(info)
            return 0
        print(f"cache folder {info['folder']}{'' if info['exists'] else ' (does not exist)'}: "
              f"{info['files']} files, {human_bytes(info['total_bytes'])}")
        for kind, v in info["kinds"].items():
            print(f"  {kind:>4}: {v['files']:4d} files {human_bytes(v['bytes']):>9}  {v['what']}")
        return 0
    kinds = tuple(args.kind) if args.kind else None
    n, size = clear_cache(kinds, dry_run=args.dry_run)
    verb = "would remove" if args.dry_run else "removed"
    print(f"{verb} {n} files, {human_bytes(size)}")
    return 0


def probe_writable(folder: Path, flag: str, path: Path) -> None:
    """Create and remove one temporary file in ``folder`` (os.access is not enough: root passes it);
    ValueError naming ``flag`` and ``path``."""
    try:
        fd, name = tempfile.mkstemp(dir=folder, prefix=".write-probe-")
        os.close(fd)
        os.unlink(name)
    except OSError as e:
        raise ValueError(f"{flag} {path}: cannot write into {folder} ({e.strerror or e})") from None


def check_output_dir(path, flag: str = "--out") -> Path:
    """Make sure ``path`` is (or can be made) a writable folder; creates it. ValueError naming ``flag``."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {path}: exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{flag} {path}: cannot create this folder ({e.strerror or e})") from None
    probe_writable(path, flag, path)
    return path


def _check_out(text: str) -> Path:
    """``--out``: a folder that exists or can be made, and that can be written (before any solve)."""
    if not str(text).strip():
        raise ValueError("--out must name a folder, got an empty string")
    return check_output_dir(text, "--out")


def cmd_occupancy(args) -> int:
    """``reach occupancy intersection``: where the likely human can be, step by step."""
    from .occupancy import forward_occupancy

    for name, v, least in (("--steps", args.steps, 1), ("--max-nodes", args.max_nodes, 1),
                           ("--max-boxes", args.max_boxes, 1)):
        if v < least:
            raise ValueError(f"{name} must be an integer >= {least}, got {v}")
    if args.steps > 10_000:
        raise ValueError(f"--steps must be at most 10000, got {args.steps}")
    if args.time_budget is not None and not (math.isfinite(args.time_budget) and args.time_budget > 0):
        raise ValueError(f"--time-budget must be a positive number of seconds, got {args.time_budget}")
    model = _model(args)
    names = list(model.goal_names)
    goals = names if args.goal is None else [args.goal]
    for g in goals:
        if g not in names:
            raise ValueError(f"--goal must be one of {', '.join(names)}, got {g!r}")
    x0 = _states(args, model)[0]
    out = {"preset": args.preset, "state": x0, "threshold": args.threshold, "steps": int(args.steps),
           "dt_s": float(model.dt), "goals": {}}
    for g in goals:
        t0 = time.perf_counter()
        occ = forward_occupancy(model.system, model.query(names.index(g), "max", args.threshold, args.confidence),
                                np.asarray(x0), int(args.steps), max_nodes=int(args.max_nodes),
                                max_boxes=int(args.max_boxes), time_budget_s=args.time_budget)
        el = time.perf_counter() - t0
        per = []
        for k, b in enumerate(occ.boxes):
            per.append({"k": k, "t_s": k * float(model.dt), "boxes": int(b.shape[0]),
                        "area_m2": occ.area(k) if k % max(1, int(args.area_every)) == 0 or k == occ.steps else None,
                        "lo": b[:, 0].min(axis=0).tolist(), "hi": b[:, 1].max(axis=0).tolist()})
        out["goals"][g] = {"exact": occ.exact, "exact_steps": occ.exact_steps, "elapsed_s": el, "per_step": per}
        if args.boxes:
            out["goals"][g]["boxes"] = occ.to_dict()["boxes"]
    if args.json:
        _print_json(out)
        return 0
    print(f"occupancy of the likely human (U^t = {{u : P(u | x; g) >= {args.threshold:g}}} at the exact state) "
          f"from x0 = {x0}, {args.steps} steps of {model.dt:g} s, preset {args.preset}")
    for g, r in out["goals"].items():
        print(f"goal {g}: exact for {r['exact_steps']} of {args.steps} steps, then boxes ({r['elapsed_s'] * 1e3:.0f} ms)")
        print("  t (s)  boxes  area (m^2)   x range (m)        y range (m)")
        for row in r["per_step"]:
            if row["k"] % max(1, int(args.area_every)) and row["k"] != args.steps:
                continue
            print(f"  {row['t_s']:5.2f}  {row['boxes']:5d}  {_fmt(row['area_m2'], '9.2f')}   "
                  f"[{row['lo'][0]:7.2f}, {row['hi'][0]:7.2f}]  [{row['lo'][1]:7.2f}, {row['hi'][1]:7.2f}]")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="reach", description="Time-to-learn reachability analysis of adaptive human models.",
                                 formatter_class=HelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True, metavar="{ttl,validate,plot,occupancy,cache}")
    p = _scenario_parser(sub, "ttl", "best/worst-case time to learn each goal, per prior")
    p.add_argument("--prior", type=float, nargs="+", default=None,
                   help="prior b(g1) values in (0, 1) (two goals; default 0.2 0.5 0.8)")
    p.add_argument("--belief", action="append", default=None, metavar="B1,B2,...",
                   help="a full belief vector over the goals (repeatable), e.g. --belief 0.6,0.2,0.2 (highway-3way)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--state", action="append", default=None, metavar="X,Y,HEADING",
                   help="human state (m, m, rad; repeatable; write --state=X,Y,HEADING so that a negative X is "
                        "not read as a flag); default: the preset's start")
    p.add_argument("--exact", action="store_true",
                   help="add certified TTLs (reach.ttl_bounds: exact search, sound bounds where it does not "
                        "finish) as ttl_exact_s / ttl_upper_s / ttl_lower_s; branch_time_s is then the max upper")
    p.add_argument("--max-nodes", type=int, default=100_000,
                   help="largest exact frontier (states) before the sound bound takes over (default 100,000: "
                        "the highway-3way lane start answers in seconds)")
    p.add_argument("--no-grid", action="store_true",
                   help="with --exact: skip the grid TTL maps (ttl_s null), answer from the certified bounds only "
                        "(no grid solve: seconds from a cold cache)")
    p.add_argument("--time-budget", type=float, default=None,
                   help="seconds of exact search per goal before the sound bound takes over (default: none)")
    p.add_argument("--approach", default=None, metavar="NAME",
                   help="the human's approach of highway-env's intersection: north (the presets' own), east, south "
                        "or west (presets highway, highway-3way); --state and the output are then world poses, and "
                        "the analysis is the north one rotated (reach.scenarios.approaches)")
    p.set_defaults(func=cmd_ttl)
    p = _scenario_parser(sub, "validate", "grid TTL vs exact enumeration at sampled continuous states")
    p.add_argument("--goal", default=None, help="goal name (or g1, g2); default: every goal")
    p.add_argument("--samples", type=int, default=300, help="sampled continuous start states per goal")
    p.add_argument("--seed", type=int, default=0, help="sampling seed")
    p.add_argument("--solver", choices=["joint", "margin"], default="joint",
                   help="joint: the preset's grid solve (what reach ttl reports); margin: reach.solve_margin")
    p.add_argument("--max-nodes", type=int, default=300_000, help="frontier budget of the exact search per state (states)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="folder for the error figure (PNG) and the per-sample CSV (default: none written)")
    p.set_defaults(func=cmd_validate)
    p = _scenario_parser(sub, "plot", "TTL map and worst-case human trajectory figures")
    p.add_argument("--prior", type=float, default=0.5, help="prior b(g1) in (0, 1)")
    p.add_argument("--heading", type=float, default=None, help="heading (rad) of the TTL map (default: the start's)")
    p.add_argument("--out", default="results/intersection", help="output folder for PNG files")
    p.set_defaults(func=cmd_plot)
    p = _scenario_parser(sub, "occupancy", "sound cover of where the likely human can be, per step")
    p.set_defaults(preset="highway")
    p.add_argument("--state", action="append", default=None, metavar="X,Y,HEADING",
                   help="human state (m, m, rad; write --state=X,Y,HEADING); default: the preset's start")
    p.add_argument("--goal", default=None, help="the human's goal (default: every goal)")
    p.add_argument("--steps", type=int, default=60, help="steps of the model's dt (default 60: 6 s for highway)")
    p.add_argument("--max-nodes", type=int, default=4096, help="largest exact frontier before the box phase")
    p.add_argument("--max-boxes", type=int, default=256, help="largest number of boxes per step of the box phase")
    p.add_argument("--time-budget", type=float, default=None,
                   help="seconds of exact enumeration before the box phase (default: none)")
    p.add_argument("--area-every", type=int, default=10, help="report the area every this many steps")
    p.add_argument("--boxes", action="store_true", help="with --json: every box of every step")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_occupancy)
    p = sub.add_parser("cache", help="show or empty the on-disk cache ($REACH_CACHE_DIR, default ~/.cache/reach)",
                       description="Show or empty the on-disk cache of Q tables and value functions "
                                   "($REACH_CACHE_DIR, default ~/.cache/reach).", formatter_class=HelpFormatter)
    acts = p.add_subparsers(dest="action", required=True, metavar="{info,clear}")
    q = acts.add_parser("info", help="the folder, and the count and size of each kind of entry",
                        description="The cache folder, and the count and size (bytes) of each kind of entry.",
                        formatter_class=HelpFormatter)
    q.add_argument("--json", action="store_true", help="print one JSON object (sizes in bytes)")
    q = acts.add_parser("clear", help="remove cache entries (only files this project writes)",
                        description="Remove cache entries (only files this project writes).",
                        formatter_class=HelpFormatter)
    q.add_argument("--kind", action="append", choices=["Q", "V", "H", "hit", "tmp"], default=None,
                   help="only entries of this kind (repeatable; default: all kinds)")
    q.add_argument("--dry-run", action="store_true", help="say what would be removed, remove nothing")
    p.set_defaults(func=cmd_cache)
    return ap


def _join_state_values(argv: list) -> list:
    """``--state -2,-25,1.57`` -> ``--state=-2,-25,1.57`` (argparse reads a value starting with ``-`` as a flag)."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a == "--state" and i + 1 < len(argv) and argv[i + 1][:1] == "-" and argv[i + 1][1:2] in "0123456789.":
            out.append(f"--state={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv: Optional[Sequence[str]] = None) -> int:
    from .mpl_backend import check_backend

    try:
        check_backend()
        argv = _join_state_values(list(sys.argv[1:] if argv is None else argv))
        args = build_parser().parse_args(argv)
    except KeyboardInterrupt:  # while the libraries load
        print("reach: interrupted; nothing partial was cached, run again to resume", file=sys.stderr)
        return 130
    def terminated(signum, frame):  # noqa: ARG001 - SIGTERM unwinds like SIGINT: no partial cache file stays
        raise KeyboardInterrupt

    main_thread = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGTERM, terminated) if main_thread else None
    try:
        return args.func(args)
    except KeyboardInterrupt:  # SIGINT / SIGTERM: cache entries are written atomically, nothing partial stays
        print("reach: interrupted; nothing partial was cached, run again to resume", file=sys.stderr)
        return 130
    except ValueError as exc:
        print(f"reach: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"reach: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, old)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
