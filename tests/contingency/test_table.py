"""Tests of the driving results table: aggregation, shape checks, outputs and the table command."""
from __future__ import annotations

import argparse
import csv
import io
import json
import random
import textwrap

import numpy as np
import pytest

from contingency.paper.values import PAPER_TABLE_I, paper_row
from contingency.sweep.store import STATUS_FAILED, STATUS_OK, EpisodeStore, StoredEpisode
from contingency.report.table import (ROW_KEYS, add_table_arguments, aggregate, build_table, shape_checks,
                                      table_command, to_csv, to_markdown)

EPISODE_FN = f"{__name__}:table_episode"  # importable the way pytest imported this module
CONTRACT_KEYS = ("planner", "prior", "episodes", "efficiency_mean_m", "efficiency_std_m", "safety_mean_m",
                 "safety_std_m", "collision_rate")


def table_episode(params: dict) -> dict:
    """Deterministic stand-in episode (pure function of its parameters)."""
    if params["planner"] == "boom":
        raise RuntimeError("solver failed on purpose")
    rng = random.Random(json.dumps(params, sort_keys=True))
    return {"collision": rng.random() < 0.3, "min_distance_m": rng.gauss(0.5, 1.0),
            "goal_distance_m": rng.uniform(0, 8), "confidence_reached_s": None, "branch_time_s": 0.3,
            "solve_ms_median": 5.0, "fallbacks": 0}


def _ep(h, planner, prior, eff, saf, col, goal="straight", ok=True) -> StoredEpisode:
    rec = {"goal_distance_m": eff, "min_distance_m": saf, "collision": col, "branch_time_s": [0.2, 0.4],
           "confidence_reached_s": 1.0, "fallbacks": 1, "time_to_goal_s": None if col else 4.0} if ok else None
    return StoredEpisode(h, {"planner": planner, "prior": prior, "goal": goal, "seed": 0}, {},
                         STATUS_OK if ok else STATUS_FAILED, rec, None if ok else "RuntimeError: x", 0.1)


def test_paper_values_match_reference_table():
    assert len(PAPER_TABLE_I) == 7
    r = paper_row("max-ttl", "incorrect")
    assert (r.efficiency_mean_m, r.efficiency_std_m, r.safety_mean_m, r.safety_std_m) == (5.25, 2.88, 0.54, 0.88)
    assert paper_row("safeguard-all", "n/a").efficiency_mean_m == 6.88
    assert paper_row("adaptive-ttl", "correct") is None


def test_aggregate_statistics_failures_and_order():
    eps = [
        _ep("a", "max-ttl", "uniform", 1.0, 0.5, False),
        _ep("b", "max-ttl", "uniform", 3.0, -0.5, True, goal="left"),
        _ep("c", "max-ttl", "uniform", 0, 0, False, ok=False),
        _ep("d", "safeguard-all", "n/a", 6.0, 1.0, False),
        _ep("e", "max-ttl", "correct", 2.0, 0.7, False),
        _ep("f", "mine", "correct", 4.0, 0.1, False),
    ]
    rows = aggregate(reversed(eps))
    assert [(r["planner"], r["prior"]) for r in rows] == [
        ("safeguard-all", "n/a"), ("max-ttl", "correct"), ("max-ttl", "uniform"), ("mine", "correct")]
    u = rows[2]
    assert set(CONTRACT_KEYS) <= set(u) and set(ROW_KEYS) <= set(u)
    assert u["episodes"] == 2 and u["failures"] == 1 and u["collisions"] == 1
    assert u["efficiency_mean_m"] == 2.0 and u["efficiency_std_m"] == pytest.approx(np.std([1, 3], ddof=1))
    assert u["safety_mean_m"] == 0.0 and u["safety_std_m"] == pytest.approx(np.std([0.5, -0.5], ddof=1))
    assert u["collision_rate"] == 0.5 and u["branch_time_mean_s"] == pytest.approx(0.3)
    assert u["reached_goal_rate"] == 0.5 and u["time_to_goal_mean_s"] == 4.0
    assert u["paper_efficiency_mean_m"] == 3.42 and rows[3]["paper_efficiency_mean_m"] is None
    assert rows[0]["efficiency_std_m"] == 0.0  # one episode
    by_goal = aggregate(eps, by=("goal",))
    assert {(r["planner"], r["prior"], r["goal"]) for r in by_goal} >= {("max-ttl", "uniform", "left")}
    all_failed = aggregate([_ep("z", "boom", "correct", 0, 0, False, ok=False)])[0]
    assert all_failed["episodes"] == 0 and all_failed["efficiency_mean_m"] is None and all_failed["failures"] == 1


def test_three_goal_rows_carry_no_paper_values():
    # Table I is a two-goal experiment: its values are shown only beside two-goal rows
    two = _ep("a", "max-ttl", "uniform", 1.0, 0.5, False)
    three = _ep("b", "max-ttl", "uniform", 1.0, 0.5, False, goal="right")
    three.params["goals"] = ["straight", "left", "right"]
    assert aggregate([two])[0]["paper_efficiency_mean_m"] == 3.42
    row = aggregate([three])[0]
    assert all(row[k] is None for k in ("paper_efficiency_mean_m", "paper_efficiency_std_m",
                                        "paper_safety_mean_m", "paper_safety_std_m"))


def _row(planner, prior, eff, col, saf=0.5):
    return {"planner": planner, "prior": prior, "episodes": 4, "efficiency_mean_m": eff,
            "safety_mean_m": saf, "collision_rate": col}


def test_record_without_required_fields_is_a_clear_error():
    ep = StoredEpisode("h", {"planner": "p", "prior": "correct"}, {}, STATUS_OK, {"collision": False}, None, 0.0)
    with pytest.raises(ValueError, match=r"record lacks \['goal_distance_m', 'min_distance_m'\]"):
        aggregate([ep])


def test_shape_checks_hold_and_fail():
    good = [_row("safeguard-all", "n/a", 6.9, 0.0),
            *[_row("heuristic", p, 5.0, c) for p, c in [("correct", 0), ("incorrect", 0.5), ("uniform", 0.25)]],
            *[_row("max-ttl", p, e, 0.0) for p, e in [("correct", 2.3), ("incorrect", 5.2), ("uniform", 3.4)]],
            *[_row("adaptive-ttl", p, e, 0.0) for p, e in [("correct", 2.0), ("incorrect", 5.0), ("uniform", 3.0)]]]
    s = shape_checks(good)
    assert all(c["holds"] is True for c in s.values()), s
    assert s["adaptive_ttl_vs_max_ttl"]["evidence"]["correct"]["efficiency_gain_m"] == pytest.approx(0.3)
    bad = [dict(r) for r in good]
    bad[4]["collision_rate"] = 0.25  # max-ttl correct collides
    bad[6]["efficiency_mean_m"] = 7.0  # max-ttl uniform slower than safeguard
    bad[2]["collision_rate"] = 0.0  # heuristic incorrect safe
    s = shape_checks(bad)
    assert not s["max_ttl_never_collides"]["holds"]
    assert not s["max_ttl_more_efficient_than_safeguard_all"]["holds"]
    assert not s["heuristic_collides_with_wrong_or_uniform_prior"]["holds"]
    assert shape_checks([])["max_ttl_never_collides"]["holds"] is None


def test_markdown_and_csv():
    table = build_table([_ep("a", "max-ttl", "uniform", 1.0, 0.5, False),
                         _ep("b", "max-ttl", "uniform", 3.0, -0.5, True),
                         _ep("c", "boom", "correct", 0, 0, False, ok=False)], missing=2)
    md = to_markdown(table)
    assert "| max-ttl | uniform | 2 | 2.00 m (1.41) | 3.42 m (3.13) | 0.00 m (0.71) " \
           "| 0.55 m (0.77) | 50% | 50% | 4.00 s | 0 |" in md
    assert "1 failed episode(s), 2 not run yet." in md and "RuntimeError: x" in md
    rows = list(csv.DictReader(io.StringIO(to_csv(table))))
    assert list(rows[0]) == list(ROW_KEYS) and rows[0]["collision_rate"] == "0.5"
    assert rows[1]["efficiency_mean_m"] == ""


def _parse(argv):
    p = argparse.ArgumentParser()
    add_table_arguments(p)
    return p.parse_args(argv)


@pytest.fixture()
def cfg(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text(textwrap.dedent("""
        name = "tiny"
        planners = ["safeguard-all", "heuristic", "max-ttl", "boom"]
        drivers = ["noisily-rational"]
        seeds = 2
        [levels.robot_speed]
        stopped = 0.0
        fast = 5.0
    """))
    return path


def test_table_command_runs_resumes_and_rebuilds_from_store(tmp_path, cfg, capsys):
    out = tmp_path / "out"
    common = ["--config", str(cfg), "--episode-fn", EPISODE_FN, "--no-progress",
              "--out", str(out), "--json"]
    assert table_command(_parse(common + ["--workers", "0"])) == 1  # some episodes failed: exit 1, table written
    captured = capsys.readouterr()
    first = json.loads(captured.out)
    assert "episodes failed" in captured.err
    assert [(r["planner"], r["prior"]) for r in first["rows"]][:2] == [("safeguard-all", "n/a"),
                                                                        ("heuristic", "correct")]
    assert all(set(CONTRACT_KEYS) <= set(r) for r in first["rows"])
    sg = first["rows"][0]
    # a sweep of the user's own (not Table I's episodes): no paper values beside it
    assert sg["episodes"] == 2 * 2 * 2 and sg["paper_safety_mean_m"] is None and first["paper"] is False
    assert first["failures"] == 2 * 2 * 2 * 3 and first["missing"] == 0
    assert sum(first["episode_code_versions"].values()) == first["episodes_total"]  # provenance per episode
    for name in ("table.md", "table.csv", "table.json", "efficiency_vs_safety.png", "episodes.sqlite"):
        assert (out / name).stat().st_size > 0
    by_speed = first["rows_by_robot_speed"]
    assert {r["robot_speed"] for r in by_speed} == {"stopped", "fast"}
    assert sum(r["episodes"] for r in by_speed) == sum(r["episodes"] for r in first["rows"])
    md = (out / "table.md").read_text()
    assert "## By goal" in md and "## By robot_speed" in md
    # the same sweep in a fresh store (same seeds) gives the same table; --from-store rebuilds it
    assert table_command(_parse(common + ["--workers", "2", "--store", str(tmp_path / "b.sqlite")])) == 1
    second = json.loads(capsys.readouterr().out)
    assert table_command(_parse(common + ["--from-store"])) == 1
    third = json.loads(capsys.readouterr().out)
    for other in (second, third):
        assert other["rows"] == first["rows"] and other["shape"] == first["shape"]
    # a different seed set gives a different table
    assert table_command(_parse(common + ["--workers", "0", "--set", "seed_base=5"])) == 1
    assert json.loads(capsys.readouterr().out)["rows"] != first["rows"]


def test_table_command_errors(tmp_path, cfg, capsys):
    args = _parse(["--config", str(cfg), "--episode-fn", EPISODE_FN, "--from-store",
                   "--out", str(tmp_path / "none")])
    assert table_command(args) == 2
    assert "no store" in capsys.readouterr().err
    args = _parse(["--config", str(cfg), "--episode-fn", EPISODE_FN, "--workers", "0",
                   "--no-progress", "--out", str(tmp_path / "o"), "--set", "priors.correct=2"])
    assert table_command(args) == 2
    assert "priors.correct (probability on the true goal) must lie in the open interval (0, 1), got 2" in capsys.readouterr().err
    with EpisodeStore(tmp_path / "o" / "x.sqlite"):
        pass
    args = _parse(["--config", str(cfg), "--episode-fn", EPISODE_FN, "--from-store",
                   "--store", str(tmp_path / "o" / "x.sqlite")])
    assert table_command(args) == 1
    assert "holds no episode" in capsys.readouterr().err


def test_a_table_expands_its_sweep_once(tmp_path, cfg, capsys, monkeypatch):
    """Running the table expands the sweep once (checked, run and read back from that one list);
    rebuilding from the store expands it once too."""
    import importlib

    import contingency.report.table as table_mod

    expand_mod = importlib.import_module("contingency.sweep.expand")  # contingency.sweep.expand is the function

    calls = []
    real = expand_mod.expand

    def counting(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(expand_mod, "expand", counting)
    monkeypatch.setattr(table_mod, "expand", counting)
    common = ["--config", str(cfg), "--episode-fn", EPISODE_FN, "--no-progress", "--out", str(tmp_path / "o"), "--json"]
    assert table_command(_parse(common + ["--workers", "0"])) == 1  # the config's "boom" planner fails
    assert len(calls) == 1 and json.loads(capsys.readouterr().out)["missing"] == 0
    calls.clear()
    assert table_command(_parse(common + ["--from-store"])) == 1
    assert len(calls) == 1 and json.loads(capsys.readouterr().out)["missing"] == 0


def test_paper_values_and_claims_only_beside_a_sweep_that_runs_table_i(tmp_path, capsys):
    """The quick Table I sweep (any planners, any seeds) carries the paper's columns and claims; the same
    sweep with another driver is the user's own experiment: no paper values, no claims block."""
    from contingency import cli
    from tests.helpers.bad_input import FAKE_FN

    base = ["table", "--quick", "--workers", "0", "--episode-fn", FAKE_FN, "--no-progress", "--json"]
    assert cli.main([*base, "--out", str(tmp_path / "a"), "--seeds", "2"]) == 0
    t = json.loads(capsys.readouterr().out)
    assert t["paper"] is True and t["shape"]
    assert any(r["paper_efficiency_mean_m"] is not None for r in t["rows"])
    assert cli.main([*base, "--out", str(tmp_path / "b"), "--drivers", "rational"]) == 0
    t = json.loads(capsys.readouterr().out)
    assert t["paper"] is False and t["shape"] == {}
    assert all(r["paper_efficiency_mean_m"] is None and r["paper_safety_mean_m"] is None for r in t["rows"])
    md = (tmp_path / "b" / "table.md").read_text()
    assert "paper's claim" not in md and "does not run Table I's episodes" in md
