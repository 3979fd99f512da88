"""The driving results table (the paper's Table I layout) from stored sweep episodes.

Rows are (planner, prior kind); efficiency = the robot's final distance to its goal
(``goal_distance_m``, lower is better), safety = the minimum signed distance between the two
footprints (``min_distance_m``, negative = overlap). Means and sample standard deviations
(ddof = 1, as MATLAB's ``std`` used by the reference; 0 for a single episode) are over every
successful episode of the row: initial speeds, true goals, drivers and seeds. Failed episodes are
counted per row and left out of the statistics. Outputs: Markdown, CSV, JSON and a plot of
efficiency vs safety per planner, each with the paper's values beside ours.
"""
from __future__ import annotations

import argparse
import csv
import io
import math
import sys
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from contingency.report.outputs import atomic_write_text, check_output_dir, cli_error, path_arg, print_json, strict_json
from contingency.report.plots import plot_efficiency_vs_safety
from contingency.paper.values import PAPER_PLANNER_LABELS, paper_row
from contingency.sweep.store import EpisodeStore, StoredEpisode, code_version
from contingency.paper.table import (default_paper_config, paper_markdown, paper_rows, planner_comparison,
                                     plot_paper_table)
from contingency.sweep import add_sweep_arguments, expand, resolve_episode_fn, spec_from_args, sweep_command
from contingency.sweep.cli import default_out
from contingency.sweep.spec import config_path, load_spec

__all__ = [
    "ROW_KEYS",
    "PRIOR_ORDER",
    "aggregate",
    "shape_checks",
    "build_table",
    "to_markdown",
    "breakdown_markdown",
    "to_csv",
    "write_outputs",
    "add_table_arguments",
    "table_command",
]

#: Keys every row has, in CSV column order (the first eight are the published JSON contract).
ROW_KEYS = (
    "planner", "prior", "episodes", "efficiency_mean_m", "efficiency_std_m", "safety_mean_m",
    "safety_std_m", "collision_rate", "failures", "collisions", "reached_goal_rate", "time_to_goal_mean_s",
    "confidence_reached_rate",
    "branch_time_mean_s", "fallbacks_mean", "fallbacks_total", "planner_failures_total",
    "episodes_with_planner_failures",
    "paper_efficiency_mean_m", "paper_efficiency_std_m", "paper_safety_mean_m", "paper_safety_std_m",
    "inside_ut_share_mean", "guarantee_held_rate", "guarantee_determined", "branch_time_used_mean_s",
    "certified_min_distance_min_m", "certified_min_distance_mean_m", "certified_episodes",
)
PRIOR_ORDER = ("n/a", "correct", "incorrect", "uniform", "all")
#: Record fields the table needs from every successful episode.
REQUIRED_RECORD_KEYS = ("goal_distance_m", "min_distance_m", "collision")
_PLANNER_ORDER = ("safeguard-all", "heuristic", "max-ttl", "adaptive-ttl")


def _stats(values: Sequence[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    arr = np.asarray(values, dtype=float)
    std = float(np.std(arr, ddof=1)) if arr.size > 1 else 0.0
    return float(np.mean(arr)), std


def _finite(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


def _branch_time(v: Any) -> float | None:
    """A record's branch time: a number, or the mean of the finite ones in a per-step list."""
    if isinstance(v, (list, tuple)):
        vals = [f for f in (_finite(x) for x in v) if f is not None]
        return float(np.mean(vals)) if vals else None
    return _finite(v)


def _order(values: Iterable[str], preferred: Sequence[str]) -> list[str]:
    values = set(values)
    first = [v for v in preferred if v in values]
    return first + sorted(values - set(first))


def aggregate(
    episodes: Iterable[StoredEpisode],
    planner_order: Sequence[str] = _PLANNER_ORDER,
    by: Sequence[str] = (),
    pool_priors: bool = False,
    paper: bool = True,
) -> list[dict[str, Any]]:
    """One row per (planner, prior[, *by]) with our statistics and the paper's values (``paper=False``:
    none, for a sweep that does not run Table I's episodes).

    ``by`` adds key fields (e.g. ``("goal",)``) to the grouping for breakdown tables; ``pool_priors``
    puts every prior of a planner in one row (prior ``"all"``, no paper values). The row order is fixed by
    the planner and prior orders, never by the order of the episodes.
    """
    groups: dict[tuple, list[StoredEpisode]] = {}
    for ep in episodes:
        gk = (ep.key["planner"], "all" if pool_priors else ep.key["prior"], *(str(ep.key.get(b)) for b in by))
        groups.setdefault(gk, []).append(ep)
    planners = _order({g[0] for g in groups}, planner_order)
    priors = _order({g[1] for g in groups}, PRIOR_ORDER)
    rows: list[dict[str, Any]] = []
    for gk in sorted(groups, key=lambda g: (planners.index(g[0]), priors.index(g[1]), *g[2:])):
        eps = groups[gk]
        ok = [e.record for e in eps if e.ok and e.record is not None]
        for e in eps:
            missing = [k for k in REQUIRED_RECORD_KEYS if e.ok and k not in (e.record or {})]
            if missing:
                raise ValueError(f"episode {e.config_hash} ({e.key}): record lacks {missing}; an episode record "
                                 f"needs {list(REQUIRED_RECORD_KEYS)}")
        bad = sum(1 for e in eps if not e.ok)
        eff = [float(r["goal_distance_m"]) for r in ok]
        saf = [float(r["min_distance_m"]) for r in ok]
        col = [bool(r["collision"]) for r in ok]
        conf = [r.get("confidence_reached_s") for r in ok if "confidence_reached_s" in r]
        bts = [b for b in (_branch_time(r.get("branch_time_s")) for r in ok) if b is not None]
        fbs = [float(r["fallbacks"]) for r in ok if _finite(r.get("fallbacks")) is not None]
        pfs = [len(r["planner_failures"]) for r in ok if isinstance(r.get("planner_failures"), list)]
        ttg = [r.get("time_to_goal_s") for r in ok if "time_to_goal_s" in r]
        ttg_ok = [t for t in (_finite(x) for x in ttg) if t is not None]
        ins = [v for v in (_finite(r.get("inside_ut_share")) for r in ok) if v is not None]
        held = [r["guarantee_held"] for r in ok if isinstance(r.get("guarantee_held"), bool)]
        btu = [v for v in (_finite(r.get("branch_time_used_s")) for r in ok) if v is not None]
        cert = [v for v in (_finite(r.get("certified_min_distance_m")) for r in ok) if v is not None]
        e_mean, e_std = _stats(eff)
        s_mean, s_std = _stats(saf)
        # the paper's Table I is a two-goal experiment: no paper values beside rows with more hypotheses
        n_goals = max((len(e.params.get("goals") or ()) for e in eps), default=0)
        ref = paper_row(gk[0], gk[1]) if paper and n_goals <= 2 and not pool_priors else None
        row: dict[str, Any] = {
            "planner": gk[0], "prior": gk[1], "episodes": len(ok),
            "efficiency_mean_m": e_mean, "efficiency_std_m": e_std,
            "safety_mean_m": s_mean, "safety_std_m": s_std,
            "collision_rate": (sum(col) / len(col)) if col else None,
            "failures": bad, "collisions": sum(col),
            "reached_goal_rate": (len(ttg_ok) / len(ttg)) if ttg else None,
            "time_to_goal_mean_s": float(np.mean(ttg_ok)) if ttg_ok else None,
            "confidence_reached_rate": (sum(c is not None for c in conf) / len(conf)) if conf else None,
            "branch_time_mean_s": float(np.mean(bts)) if bts else None,
            "fallbacks_mean": float(np.mean(fbs)) if fbs else None,
            "fallbacks_total": int(sum(fbs)) if fbs else None,
            "planner_failures_total": int(sum(pfs)) if pfs else None,
            "episodes_with_planner_failures": sum(1 for n in pfs if n) if pfs else None,
            "paper_efficiency_mean_m": ref.efficiency_mean_m if ref else None,
            "paper_efficiency_std_m": ref.efficiency_std_m if ref else None,
            "paper_safety_mean_m": ref.safety_mean_m if ref else None,
            "paper_safety_std_m": ref.safety_std_m if ref else None,
            # where the guarantee holds (episode records of contingency.human.belief; None = not recorded)
            "inside_ut_share_mean": float(np.mean(ins)) if ins else None,
            "guarantee_held_rate": (sum(held) / len(held)) if held else None,
            "guarantee_determined": len(held),
            "branch_time_used_mean_s": float(np.mean(btu)) if btu else None,
            # commit execution: the certified minimum distance to every likely human (contingency.episode.certify)
            "certified_min_distance_min_m": float(np.min(cert)) if cert else None,
            "certified_min_distance_mean_m": float(np.mean(cert)) if cert else None,
            "certified_episodes": len(cert),
        }
        for name, value in zip(by, gk[2:]):
            row[name] = value
        rows.append(row)
    return rows


def _find(rows: Sequence[Mapping[str, Any]], planner: str, prior: str | None = None) -> list[Mapping[str, Any]]:
    return [r for r in rows if r["planner"] == planner and (prior is None or r["prior"] == prior)
            and r["episodes"] > 0]


def shape_checks(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """The paper's qualitative claims evaluated on our rows: ``{name: {"holds", "evidence"}}``.

    ``holds`` is ``None`` when the rows needed are missing.
    """
    out: dict[str, dict[str, Any]] = {}
    mt = _find(rows, "max-ttl")
    out["max_ttl_never_collides"] = {
        "holds": (all(r["collision_rate"] == 0 for r in mt)) if mt else None,
        "evidence": {r["prior"]: r["collision_rate"] for r in mt},
    }
    sg = _find(rows, "safeguard-all")
    if mt and sg:
        ref = sg[0]["efficiency_mean_m"]
        out["max_ttl_more_efficient_than_safeguard_all"] = {
            "holds": all(r["efficiency_mean_m"] < ref for r in mt),
            "evidence": {"safeguard-all": ref, **{f"max-ttl/{r['prior']}": r["efficiency_mean_m"] for r in mt}},
            "time_to_goal_s": {f"{r['planner']}/{r['prior']}": r.get("time_to_goal_mean_s") for r in sg + mt},
        }
    else:
        out["max_ttl_more_efficient_than_safeguard_all"] = {"holds": None, "evidence": {}}
    hw = _find(rows, "heuristic", "incorrect") + _find(rows, "heuristic", "uniform")
    out["heuristic_collides_with_wrong_or_uniform_prior"] = {
        "holds": all(r["collision_rate"] > 0 for r in hw) if len(hw) == 2 else None,
        "evidence": {r["prior"]: r["collision_rate"] for r in hw},
    }
    comp = {}
    for r in _find(rows, "adaptive-ttl"):
        m = _find(rows, "max-ttl", r["prior"])
        if m:
            comp[r["prior"]] = {
                "efficiency_gain_m": m[0]["efficiency_mean_m"] - r["efficiency_mean_m"],
                "collision_rate_adaptive": r["collision_rate"], "collision_rate_max": m[0]["collision_rate"],
                "safety_diff_m": r["safety_mean_m"] - m[0]["safety_mean_m"],
            }
    out["adaptive_ttl_vs_max_ttl"] = {
        "holds": (all(c["efficiency_gain_m"] >= -1e-9 and c["collision_rate_adaptive"] <= c["collision_rate_max"]
                      for c in comp.values())) if comp else None,
        "evidence": comp,
    }
    return out


def first_errors(episodes: Sequence[StoredEpisode], rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """For each row with failures (episodes that raised, or planning calls replaced by the brake
    fallback), the first error message: ``[{"planner", "prior", "error"}]`` in row order."""
    first: dict[tuple, str] = {}
    for e in sorted(episodes, key=lambda e: e.config_hash):  # deterministic: not the store's order
        gk = (e.key["planner"], e.key["prior"])
        if gk in first:
            continue
        if not e.ok:
            first[gk] = (e.error or "unknown error").strip().splitlines()[-1][:200]
        elif (e.record or {}).get("planner_failures"):
            f = e.record["planner_failures"][0]
            first[gk] = f"planner failure at {f.get('time_s', 0):.1f} s: {str(f.get('error', ''))[:200]}"
    return [{"planner": r["planner"], "prior": r["prior"], "error": first[(r["planner"], r["prior"])]}
            for r in rows if (r["planner"], r["prior"]) in first]


def build_table(episodes: Sequence[StoredEpisode], planner_order: Sequence[str] = _PLANNER_ORDER,
                missing: int = 0, name: str = "", breakdown: Sequence[str] = ("goal",),
                rows_by: Sequence[str] = (), paper: bool = True) -> dict[str, Any]:
    """The full table object: rows (split by the key fields ``rows_by`` too: then no paper columns or
    claims), shape checks, timing, bookkeeping, and for each key field in ``breakdown`` the rows split by
    that field (``rows_by_<field>``). ``paper``: the paper's values and claims (a sweep that reproduces
    Table I's episodes: :func:`reproduces_table_i`); else none."""
    rows = aggregate(episodes, planner_order, by=tuple(rows_by), paper=paper and not rows_by)
    timing = []
    for planner in _order({e.key["planner"] for e in episodes}, planner_order):
        ms = [float(e.record["solve_ms_median"]) for e in episodes
              if e.ok and e.key["planner"] == planner and _finite((e.record or {}).get("solve_ms_median")) is not None]
        timing.append({"planner": planner, "solve_ms_median": float(np.median(ms)) if ms else None})
    errors: dict[str, int] = {}
    for e in episodes:
        if not e.ok:
            head = (e.error or "unknown error").splitlines()[0][:160]
            errors[head] = errors.get(head, 0) + 1
    return {
        "sweep": name,
        "rows": rows,
        **{f"rows_by_{f}": aggregate(episodes, planner_order, by=(f,), paper=paper) for f in breakdown},
        "shape": {} if rows_by or not paper else shape_checks(rows),
        "paper": bool(paper and not rows_by),
        "row_fields": list(rows_by),
        "rows_all_priors": aggregate(episodes, planner_order, by=tuple(rows_by), pool_priors=True) if rows_by else [],
        "uncertified_set_plans": uncertified_set_plans(episodes),
        "episodes_total": len(episodes),
        "failures": sum(1 for e in episodes if not e.ok),
        "missing": missing,
        "failure_messages": dict(sorted(errors.items(), key=lambda kv: -kv[1])[:10]),
        "first_errors": first_errors(episodes, rows),
        "episode_code_versions": _count(e.code_version or "unknown" for e in episodes),
        "timing": timing,
    }


_TABLE_I_CONFIGS = ("driving_table", "driving_table_quick")


def reproduces_table_i(spec: Any) -> bool:
    """Whether ``spec`` runs Table I's episodes: a packaged Table I sweep's drivers, goals, priors, levels,
    episode settings and salt (planners, seeds and imports may differ: rows of other planners get no paper
    values anyway). A user's own sweep is compared with nothing it does not reproduce."""
    for name in _TABLE_I_CONFIGS:
        ref = load_spec(config_path(name))
        if all(getattr(spec, f) == getattr(ref, f) for f in ("drivers", "goals", "priors", "levels", "episode",
                                                              "salt", "prior_independent", "rows_by")):
            return True
    return False


def uncertified_set_plans(episodes: Sequence[StoredEpisode]) -> list[dict[str, Any]]:
    """Committed set-prediction plans whose certificate failed (``certified_min_distance_m`` < 0), grouped by
    start, goal and planner: count, the worst certificate, and the planner's first fallback status (e.g. no
    plan clears the covers from that start, so the robot braked)."""
    groups: dict[tuple, list[dict]] = {}
    for e in episodes:
        r = e.record or {}
        if not e.ok or e.params.get("prediction") != "set" or _finite(r.get("certified_min_distance_m")) is None:
            continue
        if r["certified_min_distance_m"] < 0:
            gk = (str(e.key.get("human_start", e.params.get("human_start"))), e.key["goal"], e.key["planner"])
            groups.setdefault(gk, []).append(r)
    out = []
    for (start, goal, planner), rs in sorted(groups.items()):
        events = [ev for r in rs for ev in (r.get("fallback_events") or [])]
        out.append({"human_start": start, "goal": goal, "planner": planner, "episodes": len(rs),
                    "certified_min_m": min(r["certified_min_distance_m"] for r in rs),
                    "fallback": events[0].get("fallback") if events else None,
                    "status": (events[0].get("status") or "")[:120] if events else None,
                    "branches": sorted({b for r in rs for b in (r.get("certified_branches") or [])})})
    return out


def breakdown_markdown(rows: Sequence[Mapping[str, Any]], field: str) -> str:
    """A compact table of rows split by ``field`` (ours only). ``inside U^t``: mean share of the human's
    observed steps inside ``U^t``; ``guarantee held``: share of the episodes whose outcome is known in
    which the belief was confident by the TTL branch time (max-ttl / adaptive-ttl); ``branch time``:
    mean TTL branch time used at t = 0."""
    lines = [f"| planner | prior | {field} | episodes | efficiency | safety | collision rate | inside U^t "
             f"| guarantee held | branch time | failures |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        held = _rate(r.get("guarantee_held_rate"))
        if r.get("guarantee_determined"):
            held += f" of {r['guarantee_determined']}"
        lines.append(f"| {r['planner']} | {r['prior']} | {r[field]} | {r['episodes']} "
                     f"| {_ms(r['efficiency_mean_m'], r['efficiency_std_m'])} "
                     f"| {_ms(r['safety_mean_m'], r['safety_std_m'])} | {_rate(r['collision_rate'])} "
                     f"| {_rate(r.get('inside_ut_share_mean'))} | {held} | {_sec(r.get('branch_time_used_mean_s'))} "
                     f"| {r['failures']} |")
    return "\n".join(lines) + "\n"


def _count(items: Iterable[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for it in items:
        out[it] = out.get(it, 0) + 1
    return dict(sorted(out.items()))


def _missing(v: Any) -> bool:
    return v is None or (isinstance(v, float) and not math.isfinite(v))


def _ms(mean: float | None, std: float | None) -> str:
    if _missing(mean):
        return "-"
    return f"{mean:.2f} m ({'-' if _missing(std) else f'{std:.2f}'})"


def _sec(v: float | None) -> str:
    return "-" if _missing(v) else f"{v:.2f} s"


def _rate(v: float | None) -> str:
    return "-" if _missing(v) else f"{100 * v:.0f}%"


def _count_of(n: int | None, episodes: int | None) -> str:
    if n is None:
        return "-"
    return f"{n} ({episodes})" if n else "0"


def _label(planner: str) -> str:
    return planner


def _split_rows(rows: Sequence[Mapping[str, Any]], fields: Sequence[str]) -> list[str]:
    """Markdown lines of rows split by ``fields``: ours only, with the certified distance."""
    lines = ["| planner | prior | " + " | ".join(fields) + " | episodes | efficiency | safety | collision rate "
             "| collisions | certified min distance (min / mean) | inside U^t | guarantee held | failures |",
             "|---|---|" + "---|" * len(fields) + "---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        cert = "-" if r.get("certified_min_distance_min_m") is None else \
            f"{r['certified_min_distance_min_m']:.2f} / {r['certified_min_distance_mean_m']:.2f} m"
        held = _rate(r.get("guarantee_held_rate"))
        lines.append(f"| {r['planner']} | {r['prior']} | " + " | ".join(str(r[f]) for f in fields)
                     + f" | {r['episodes']} | {_ms(r['efficiency_mean_m'], r['efficiency_std_m'])} "
                     f"| {_ms(r['safety_mean_m'], r['safety_std_m'])} | {_rate(r['collision_rate'])} "
                     f"| {r['collisions']} | {cert} | {_rate(r.get('inside_ut_share_mean'))} | {held} "
                     f"| {r['failures']} |")
    return lines


def _split_markdown(table: Mapping[str, Any]) -> str:
    """Rows split by ``row_fields`` (e.g. prediction and driver), every prior pooled first, then per prior."""
    fields = list(table["row_fields"])
    lines = []
    if table.get("rows_all_priors"):
        lines += ["All priors pooled:", ""] + _split_rows(table["rows_all_priors"], fields) + ["", "Per prior:", ""]
    lines += _split_rows(table["rows"], fields)
    lines += ["", "Efficiency: final distance from the robot to its goal (lower is better). Safety: minimum signed "
              "distance between the footprints (negative = overlap). Certified min distance: a sound lower "
              "bound of the signed distance between the committed plan and every human whose every action lies "
              "in U^t (commit execution; >= 0 certifies no overlap at the model's steps)."]
    unc = table.get("uncertified_set_plans") or []
    lines += ["", f"Set-prediction plans without a certificate: {sum(u['episodes'] for u in unc)} episodes"
              + (":" if unc else ".")]
    for u in unc:
        why = f"{u['fallback']} ({u['status']})" if u["fallback"] else f"branches counted: {', '.join(u['branches'])}"
        lines.append(f"- start {u['human_start']}, goal {u['goal']}, {u['planner']}: {u['episodes']} episodes, "
                     f"certificate {u['certified_min_m']:.2f} m; {why}")
    if table.get("first_errors"):
        lines += ["", "First error of each row with failures:"]
        lines += [f"- {e['planner']}, {e['prior']}: `{e['error']}`" for e in table["first_errors"]]
    return "\n".join(lines) + "\n"


def to_markdown(table: Mapping[str, Any]) -> str:
    """The table in the paper's layout, ours beside the paper's, plus collision rate and failures (rows
    split by ``row_fields``: :func:`_split_markdown`)."""
    if table.get("row_fields"):
        return _split_markdown(table)
    lines = [
        "| planner | prior | episodes | efficiency (ours) | efficiency (paper) | safety (ours) "
        "| safety (paper) | collision rate | reached goal | time to goal | failures | planner failures (episodes) "
        "| fallbacks |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in table["rows"]:
        lines.append(
            f"| {_label(r['planner'])} | {r['prior']} | {r['episodes']} "
            f"| {_ms(r['efficiency_mean_m'], r['efficiency_std_m'])} "
            f"| {_ms(r['paper_efficiency_mean_m'], r['paper_efficiency_std_m'])} "
            f"| {_ms(r['safety_mean_m'], r['safety_std_m'])} "
            f"| {_ms(r['paper_safety_mean_m'], r['paper_safety_std_m'])} "
            f"| {_rate(r['collision_rate'])} | {_rate(r.get('reached_goal_rate'))} "
            f"| {_sec(r.get('time_to_goal_mean_s'))} | {r['failures']} "
            f"| {_count_of(r.get('planner_failures_total'), r.get('episodes_with_planner_failures'))} "
            f"| {'-' if r.get('fallbacks_total') is None else r['fallbacks_total']} |"
        )
    lines.append("")
    lines.append("Efficiency: final distance from the robot to its goal (lower is better). Safety: minimum "
                 "signed distance between the footprints (negative = overlap). Mean (sample std). "
                 "Reached goal: share of episodes in which the robot reached its goal; time to goal: "
                 "mean over those. Failures: episodes that did not finish. Planner failures: planning calls "
                 "that raised or returned non-finite controls (in how many episodes); each was replaced by "
                 "the brake fallback, as were the steps counted under fallbacks. "
                 + ("The paper's columns are its "
                    "Table I, measured in the paper's own scene (contingency table --scene paper compares like "
                    "with like); its names: " + ", ".join(f"{k} = {v}" for k, v in PAPER_PLANNER_LABELS.items()) + "."
                    if table.get("paper", True) else
                    "This sweep does not run Table I's episodes: no paper values beside its rows."))
    shape = table.get("shape", {})
    if shape:
        lines.append("")
        lines.append("| paper's claim | holds here |")
        lines.append("|---|---|")
        for name, c in shape.items():
            verdict = {True: "yes", False: "**no**", None: "n/a (rows missing)"}[c["holds"]]
            lines.append(f"| {name.replace('_', ' ')} | {verdict} |")
    if table.get("failures") or table.get("missing"):
        lines.append("")
        lines.append(f"{table.get('failures', 0)} failed episode(s), {table.get('missing', 0)} not run yet.")
        for msg, n in table.get("failure_messages", {}).items():
            lines.append(f"- {n} x `{msg}`")
    if table.get("first_errors"):
        lines.append("")
        lines.append("First error of each row with failures:")
        for e in table["first_errors"]:
            lines.append(f"- {e['planner']}, {e['prior']}: `{e['error']}`")
    return "\n".join(lines) + "\n"


def to_csv(table: Mapping[str, Any]) -> str:
    """The rows as CSV (columns ``ROW_KEYS``; empty cell = no value)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(ROW_KEYS), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in table["rows"]:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in ROW_KEYS})
    return buf.getvalue()


def write_outputs(table: Mapping[str, Any], out: str | Path) -> dict[str, Path]:
    """Write table.md, table.csv, table.json and efficiency_vs_safety.png into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"markdown": out / "table.md", "csv": out / "table.csv", "json": out / "table.json",
             "plot": out / "efficiency_vs_safety.png"}
    head = f"# Driving table: {table.get('sweep', '')}\n"
    if table.get("code_version"):
        head += f"\nTable built at code `{table['code_version']}` from `{table.get('store', '')}`.\n"
    versions = table.get("episode_code_versions") or {}
    if versions:
        head += "Episodes computed at code: " + ", ".join(f"`{v}` ({n})" for v, n in versions.items()) + ".\n"
    parts = [head, to_markdown(table)]
    for k, rows in table.items():
        if k.startswith("rows_by_") and rows:
            parts.append(f"\n## By {k[len('rows_by_'):]}\n\n" + breakdown_markdown(rows, k[len("rows_by_"):]))
    atomic_write_text(paths["markdown"], "\n".join(parts))
    atomic_write_text(paths["csv"], to_csv(table))
    atomic_write_text(paths["json"], strict_json(table, indent=1) + "\n")
    plot_efficiency_vs_safety(table, paths["plot"])
    return paths


# ------------------------------------------------------------------------------------------ CLI
def add_table_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``contingency table`` (the sweep's own plus output options)."""
    add_sweep_arguments(parser)
    g = parser.add_argument_group("table")
    g.add_argument("--json", action="store_true", help="print the table as one JSON object")
    g.add_argument("--from-store", action="store_true", help="do not run anything: rebuild from the store")
    g.add_argument("--out", type=path_arg, default=None,
                   help="output folder (default results/<config name>, e.g. results/driving_table_quick; with "
                        "--planners/--drivers/--seeds/--set/--import a hash of them is appended)")
    g.add_argument("--scene", choices=("highway", "paper"), default="highway",
                   help="highway: highway-env's intersection; paper: Table I in the paper's own scene and "
                        "protocol (paper_table.toml, ours and the reference's spline-search; output "
                        "results/paper_table)")


def table_command(args: argparse.Namespace) -> int:
    """Run or resume the sweep (unless ``--from-store``), then print and write the table."""
    paper = getattr(args, "scene", "highway") == "paper"
    if paper and args.config is None:
        args.config = default_paper_config()
    out = args.out or default_out(args)
    args.out = out
    try:
        if args.from_store:
            spec = spec_from_args(args)
            store_path = args.store or Path(out) / "episodes.sqlite"
            if not Path(store_path).exists():
                raise ValueError(f"--from-store: no store at {store_path} (run without --from-store first)")
            with EpisodeStore(store_path, read_only=True):
                pass  # a store we can read, before the output folder is made
            check_output_dir(out, "--out")
            _fn, identity = resolve_episode_fn(args.episode_fn)
            hashes = [e.config_hash for e in expand(spec, salt=identity)]
        else:
            spec, store_path, report = sweep_command(args, default_out=out,
                                                     check_outputs=lambda: check_output_dir(out, "--out"))
            print(f"sweep {spec.name}: {report.ran} run, {report.skipped} already stored, "
                  f"{report.failed} failed, {report.elapsed_s:.1f} s", file=sys.stderr)
            hashes = list(report.hashes)  # the sweep's episodes, expanded and checked once
        with EpisodeStore(store_path, read_only=True) as store:
            episodes = store.episodes(hashes)
        for ep in episodes:  # the fields every table groups by; a hand-edited row lacks them
            lost = [f for f in ("planner", "prior", "goal", "driver") if f not in ep.key]
            if lost:
                raise ValueError(f"store {store_path}: episode {ep.config_hash!r} is damaged (its key lacks "
                                 f"{', '.join(lost)})")
    except (ValueError, OSError, KeyboardInterrupt) as e:
        return cli_error(e)
    if not episodes:
        print(f"error: the store {store_path} holds no episode of sweep {spec.name!r}", file=sys.stderr)
        return 1
    try:
        table = build_table(episodes, spec.planners, missing=len(hashes) - len(episodes), name=spec.name,
                            breakdown=("goal", *(("driver",) if len(spec.drivers) > 1 else ()), *spec.levels),
                            rows_by=spec.rows_by, paper=paper or reproduces_table_i(spec))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    table["store"] = str(store_path)
    table["code_version"] = code_version()
    if paper:  # the paper scene's rows, markdown and plot (contingency.paper.table)
        return _paper_outputs(table, episodes, out, args.json)
    paths = write_outputs(table, out)
    if args.json:
        print_json(table)
    else:
        print(to_markdown(table))
        print("written: " + ", ".join(str(p) for p in paths.values()), file=sys.stderr)
    return _exit_status(table)


def _exit_status(table: Mapping[str, Any]) -> int:
    """0: every episode fine; 1: some failed (stored, the table written, the first errors printed)."""
    if not table.get("failures"):
        return 0
    print(f"error: {table['failures']} of {table.get('episodes_total', '?')} episodes failed (stored; the table "
          "above leaves them out)", file=sys.stderr)
    for e in table.get("first_errors", [])[:3]:
        print(f"  {e['planner']}, {e['prior']}: {e['error']}", file=sys.stderr)
    return 1


def _paper_outputs(table: dict, episodes: Sequence[StoredEpisode], out: Path, as_json: bool) -> int:
    """``--scene paper``: rows per (planner, branch policy, prior) with the paper's values beside ours."""
    table["scene"] = "paper"
    table["rows"] = paper_rows(table["rows"], episodes)
    table["planner_comparison"] = planner_comparison(episodes)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md = paper_markdown(table)
    atomic_write_text(out / "table.md", f"# Table I in the paper's scene: {table.get('sweep', '')}\n\n" + md)
    atomic_write_text(out / "table.json", strict_json(table, indent=1) + "\n")
    keys = list(dict.fromkeys(["planner", "branch_policy", *ROW_KEYS, "footprint_safety_mean_m",
                               "footprint_safety_std_m", "efficiency_diff_paper_std", "safety_diff_paper_std",
                               "efficiency_agrees", "safety_sign_agrees", "plan_ms_median", "plan_ms_p95"]))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in table["rows"]:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})
    atomic_write_text(out / "table.csv", buf.getvalue())
    plot = plot_paper_table(table, out / "efficiency_vs_safety.png")
    if as_json:
        print_json(table)
    else:
        print(md)
        print(f"written: {out / 'table.md'}, {out / 'table.csv'}, {out / 'table.json'}, {plot}", file=sys.stderr)
    return _exit_status(table)
