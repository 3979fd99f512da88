"""Plug-in planners of several humans as the docs describe them: ``examples/my_multi_planner.py`` imported
verbatim from another folder, listed, run in both executions, checked before anything runs, and its bad
outputs recorded (never a crash)."""
from __future__ import annotations

import re
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from contingency import cli
from contingency.episode.config import EpisodeConfig
from contingency.episode.run import run_episode
from contingency.episode.setup import check_planner
from contingency.multi.registry import available_multi_planners, register_multi_planner
from contingency.planners.base import PlannerDiagnostics, PlannerOutput
from tests.helpers.bad_input import run_main

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "my_multi_planner.py"
GOALS = "straight,left"


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """The example copied verbatim to a folder outside the repository (the current folder), imported as a
    plug-in; sys.path and sys.modules restored afterwards."""
    shutil.copy(EXAMPLE, tmp_path / "my_multi_planner.py")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    monkeypatch.delitem(sys.modules, "my_multi_planner", raising=False)
    cli.import_plugins(["my_multi_planner"])
    return tmp_path


def _cfg(planner: str, **kw) -> EpisodeConfig:
    base = dict(planner=planner, scene="two-oncoming", goal=GOALS, driver="worst-case", priors=(0.5, 0.5),
                execution="commit", seed=0)
    return EpisodeConfig(**{**base, **kw})


def test_list_shows_the_several_human_planners_and_the_plugins(plugin, capsys):
    rc, out, err = run_main(cli.main, ["list", "planners", "--import", "my_multi_planner"], capsys)
    assert rc == 0, err
    lines = out.splitlines()
    at = next(i for i, ln in enumerate(lines) if ln.startswith("several humans"))
    multi = {ln.split()[0]: ln for ln in lines[at + 1:]}
    assert set(available_multi_planners()) == set(multi) and {"max-ttl", "joint-branch", "ttl-margin", "creep"} <= set(multi)
    assert "certified worst-case TTL" in multi["ttl-margin"] and "stop" in multi["creep"]
    assert all(ln.startswith("  ") for ln in lines[at + 1:])


def test_ttl_margin_branches_each_human_its_margin_after_max_ttl_and_commits(plugin):
    """The plug-in's nested tree: the same episode as max-ttl's but every human branched 0.5 s later (the
    first plan's branch time; the committed decision a control period later or so), no certificate claimed."""
    ref = run_episode(_cfg("max-ttl", duration_s=3.0)).to_dict(traces=False)
    rec = run_episode(_cfg("ttl-margin", duration_s=3.0, planner_options={"margin_s": 0.5})).to_dict(traces=False)
    assert rec["planner_failures"] == [] and rec["fallbacks"] == 0 and not rec["collision"]
    assert [h["branch_time_used_s"] is not None for h in ref["humans"]] == [True, False]  # the follower: never
    assert rec["branch_time_s"] == pytest.approx(ref["branch_time_s"] + 0.5, abs=1e-9)
    (d0, n0), (d1, n1) = ref["decisions"], rec["decisions"]
    assert n0 is None and n1 is None and d0["goal"] == d1["goal"] == "straight"
    assert d0["time_s"] + 0.5 - 1e-9 <= d1["time_s"] <= d0["time_s"] + 0.5 + 0.2 + 1e-9  # (0.2 s: one control period)
    assert all(h["guarantee_held"] is None and h["branch_time_used_s"] is None for h in rec["humans"])


def test_creep_runs_receding_and_commit_is_refused_before_anything_runs(plugin):
    rec = run_episode(_cfg("creep", scene="oncoming-crossing", goal="straight,left", execution="receding",
                           duration_s=1.0)).to_dict(traces=False)
    assert rec["planner_failures"] == [] and rec["steps"] == 10 and rec["solver_successes"] == 5
    with pytest.raises(ValueError, match="returns no contingency plan; commit execution needs one"):
        _cfg("creep")


def test_plugin_options_are_checked_against_the_factory_before_any_episode(plugin):
    with pytest.raises(ValueError, match=r"planner_options of planner 'ttl-margin'.*margin.*the factory's keywords"):
        check_planner(_cfg("ttl-margin", planner_options={"margin": 0.5}))
    with pytest.raises(ValueError, match=r"\['goals'\] are passed by the episode"):
        check_planner(_cfg("ttl-margin", planner_options={"goals": [1]}))
    check_planner(_cfg("ttl-margin", planner_options={"margin_s": 0.5, "config": {"solver": "rti"}}))
    with pytest.raises(ValueError, match="planner must be one of .*ttl-margin.*got 'ttl-margins'"):
        _cfg("ttl-margins")


class _Bad:
    def __init__(self, out):
        self.out = out

    def plan(self, inp):
        return self.out


@pytest.mark.parametrize("out, match", [
    (PlannerOutput(float("nan"), 0.0, None, PlannerDiagnostics()), "acceleration and steering must be finite"),
    ((0.0, 0.0), "plan\\(\\) must return a PlannerOutput, got tuple"),
    (PlannerOutput(0.0, 0.0, {"shared": 1}, PlannerDiagnostics()), "plan must be None or a TreePlan, got dict"),
])
def test_a_bad_plugin_output_is_recorded_and_the_robot_brakes(out, match):
    register_multi_planner("test-bad-output", lambda **kw: _Bad(out), overwrite=True)
    rec = run_episode(_cfg("test-bad-output", execution="receding", duration_s=0.4)).to_dict(traces=False)
    assert rec["planner_failures"] and all(re.search(match, f["error"]) for f in rec["planner_failures"])
    assert rec["fallback_kinds"] == {"brake": len(rec["planner_failures"])} and not rec["collision"]


def test_registry_refuses_builtin_names_duplicates_and_non_callables():
    with pytest.raises(ValueError, match="'max-ttl' is a built-in planner of several humans"):
        register_multi_planner("max-ttl", lambda **kw: None)
    register_multi_planner("test-dup", lambda **kw: _Bad(None), overwrite=True)
    with pytest.raises(ValueError, match="already registered"):
        register_multi_planner("test-dup", lambda **kw: _Bad(None))
    with pytest.raises(ValueError, match="must be callable"):
        register_multi_planner("test-x", 3)
    with pytest.raises(ValueError, match="non-empty string"):
        register_multi_planner("", lambda **kw: None)
    register_multi_planner("test-no-plan-method", lambda **kw: object(), overwrite=True)
    with pytest.raises(ValueError, match="has no plan\\(MultiPlannerInput\\) method"):
        run_episode(_cfg("test-no-plan-method", execution="receding", duration_s=0.2))


def test_a_sweep_of_the_two_human_spec_accepts_the_plugin(plugin):
    from types import SimpleNamespace

    from contingency.sweep.cli import spec_path
    from contingency.sweep.expand import check_sweep
    from contingency.sweep.spec import load_spec

    spec = load_spec(spec_path(SimpleNamespace(config="two-humans", quick=True)))
    spec = replace(spec, planners=("max-ttl", "ttl-margin"), imports=("my_multi_planner",))
    eps = check_sweep(spec)
    assert {e.params["planner"] for e in eps} == {"max-ttl", "ttl-margin"}
    bad = replace(spec, planners=("ttl-margins",))
    with pytest.raises(ValueError, match="ttl-margins"):
        check_sweep(bad)


def test_heuristic_branch_time_inf_is_never_branching_as_for_one_human():
    """``branch_time_s = inf`` (allowed for one human) is accepted and plans like safeguard-all: one leaf."""
    from contingency.multi.options import planner_options

    cfg = _cfg("heuristic", planner_options={"branch_time_s": float("inf")}, duration_s=0.2)
    assert planner_options(cfg)[1] == {"branch_time_s": float("inf")}
    rec, ref = run_episode(cfg), run_episode(_cfg("safeguard-all", duration_s=0.2))
    assert rec.planner_failures == [] and rec.steps == ref.steps == 2
    assert rec.applied_controls == ref.applied_controls and rec.branch_times_s == ref.branch_times_s
