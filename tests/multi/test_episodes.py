"""Episodes with several humans: the humans never touch each other, each human's guarantee holds against the
worst-case driver, the records carry per-human fields, and the CLI and sweep specs reach all of it."""
from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from contingency import cli
from contingency.episode.config import EpisodeConfig
from contingency.episode.run import run_episode
from contingency.multi.scenes import MULTI_SCENES
from tests.helpers.bad_input import run_main


def _pairs(scene: str) -> list[str]:
    return [",".join(p) for p in itertools.product(*[h.goals for h in MULTI_SCENES[scene]])]


def _pairwise_cover(scene: str) -> list[str]:
    """Goal tuples in which every pair of humans meets with every pair of their goals (greedy; with two humans:
    every pair). A human's motion depends on its own goal, driver, seed and belief only (these drivers do not
    see the robot or each other), so the gap between two humans depends on their two goals only."""
    tuples = [tuple(p.split(",")) for p in _pairs(scene)]
    need = {(i, j, t[i], t[j]) for t in tuples for i, j in itertools.combinations(range(len(t)), 2)}
    out = []
    while need:
        best = max(tuples, key=lambda t: len(need & {(i, j, t[i], t[j])
                                                    for i, j in itertools.combinations(range(len(t)), 2)}))
        need -= {(i, j, best[i], best[j]) for i, j in itertools.combinations(range(len(best)), 2)}
        out.append(",".join(best))
    return out


def test_the_pairwise_cover_meets_every_pair_of_goals():
    assert sorted(_pairwise_cover("two-oncoming")) == sorted(_pairs("two-oncoming"))
    cover = [g.split(",") for g in _pairwise_cover("platoon-crossing")]
    assert len(cover) == 6  # of 12 triples: 2 x 3 pairs is the least
    for i, j in itertools.combinations(range(3), 2):
        assert {(t[i], t[j]) for t in cover} == {(a, b) for a in MULTI_SCENES["platoon-crossing"][i].goals
                                                 for b in MULTI_SCENES["platoon-crossing"][j].goals}


@pytest.mark.slow
@pytest.mark.parametrize("scene", sorted(MULTI_SCENES))
@pytest.mark.parametrize("driver", ["rational", "worst-case", "noisily-rational"])
def test_the_humans_never_touch_each_other(scene, driver):
    """Every pair of goals of every pair of humans, the robot's plan made once (commit) and the humans left to
    drive."""
    for goal in _pairwise_cover(scene):
        rec = run_episode(EpisodeConfig(planner="safeguard-all", scene=scene, goal=goal, driver=driver, prior=0.5,
                                        execution="commit", stop_at_goal=False))
        assert rec.human_gap_min_m > 0.5, (scene, driver, goal, rec.human_gap_min_m)


@pytest.mark.parametrize("scene, goal", [("two-oncoming", "straight,left"), ("two-oncoming", "left,straight"),
                                         ("oncoming-crossing", "straight,straight"),
                                         ("platoon-crossing", "straight,left,right")])
def test_max_ttl_against_worst_case_drivers_holds_each_humans_guarantee(scene, goal):
    """The worst-case driver of each human realises its own certified TTL: the belief in its true goal reaches
    the confidence no later than that human's branch time, and the committed tree does not collide."""
    rec = run_episode(EpisodeConfig(planner="max-ttl", scene=scene, goal=goal, driver="worst-case",
                                    priors=(0.5,) * len(MULTI_SCENES[scene]), execution="commit")).to_dict(traces=False)
    assert not rec["collision"], rec["min_distance_m"]
    for h in rec["humans"]:
        assert h["inside_ut_share"] == 1.0
        if h["branch_time_used_s"] is not None:  # a finite branch time is certified for this human
            assert h["guarantee_held"] is True, h
            assert h["confidence_reached_s"] <= h["branch_time_used_s"] + 1e-9
        else:  # some goal is not learnt within the horizon: the tree never branches on this human
            assert h["guarantee_held"] is None
    assert [d is not None for d in rec["decisions"]] == [h["branch_time_used_s"] is not None for h in rec["humans"]]


def test_records_cli_and_single_human_configs(capsys):
    rc, out, err = run_main(cli.main, ["run", "--scene", "two-oncoming", "--planner", "joint-branch", "--goal",
                                       "straight,left", "--priors", "0.3,0.7", "--driver",
                                       "worst-case,noisily-rational", "--seed", "0", "--json", "--execution",
                                       "commit"], capsys)
    assert rc == 0, err
    d = json.loads(out)
    assert d["config"]["priors"] == [0.3, 0.7] and d["config"]["driver"] == "worst-case,noisily-rational"
    assert [h["driver"] for h in d["humans"]] == ["worst-case", "noisily-rational"]
    assert [h["prior"] for h in d["humans"]] == [0.3, 0.7]
    tb = [h["branch_time_used_s"] for h in d["humans"]]
    assert tb[0] == tb[1]  # joint-branch: one branch time for both, the later of the two
    assert d["min_distance_m"] == min(h["min_distance_m"] for h in d["humans"])
    one = EpisodeConfig(planner="max-ttl", goal="left", prior=0.2).to_dict()
    assert "priors" not in one  # single-human records (and their hashes) are as before
    with pytest.raises(ValueError, match="priors is for the scenes of several humans"):
        EpisodeConfig(planner="max-ttl", goal="left", prior=0.2, priors=(0.2, 0.3))


def test_a_several_human_episode_writes_its_video_and_the_same_record(tmp_path, capsys):
    import imageio.v2 as imageio

    gif = tmp_path / "two.gif"
    argv = ["run", "--scene", "two-oncoming", "--planner", "max-ttl", "--goal", "straight,left", "--priors", "0.5,0.5",
            "--driver", "noisily-rational", "--seed", "1", "--duration", "0.6", "--json"]
    rc, out, err = run_main(cli.main, argv + ["--video", str(gif)], capsys)
    assert rc == 0, err
    frames = imageio.mimread(gif)
    rec = json.loads(out)
    assert len(frames) == rec["steps"] + 1 and frames[0].ndim == 3  # one frame per model step, and the last state
    assert len({f.tobytes() for f in frames}) == len(frames)  # the scene moves
    rc, plain, err = run_main(cli.main, argv, capsys)
    keep = ("collision", "min_distance_m", "goal_distance_m", "humans", "steps")
    assert rc == 0 and {k: json.loads(plain)[k] for k in keep} == {k: rec[k] for k in keep}  # a video changes nothing


def test_the_two_human_specs_expand_and_quick_picks_the_quick_variant():
    from types import SimpleNamespace

    from contingency.sweep.cli import spec_path
    from contingency.sweep.expand import check_sweep
    from contingency.sweep.spec import load_spec

    quick = load_spec(spec_path(SimpleNamespace(config="two-humans", quick=True)))
    full = load_spec(spec_path(SimpleNamespace(config="two-humans", quick=False)))
    assert quick.name == "two-humans-quick" and full.name == "two-humans"
    eps = check_sweep(quick)
    assert len(eps) == 80
    mixed = next(e for e in eps if e.key["prior"] == "mixed" and e.key["goal"] == "left,straight"
                 and e.key["scene"] == "oncoming-crossing")
    assert np.allclose(mixed.params["priors"][0], [0.2, 0.8]) and np.allclose(mixed.params["priors"][1], [0.2, 0.4, 0.4])
    assert len(check_sweep(full)) == 720


@pytest.mark.slow
def test_a_small_two_human_table_has_rows_per_planner_prior_pair_and_scene(tmp_path, capsys):
    """The shipped two-human spec cut down (one goal pair, the worst-case driver, max-ttl and joint-branch, the
    platoon): the table's rows come per planner, prior pair and scene (``rows_by``), each counting its episode."""
    rc, out, err = run_main(cli.main, ["table", "--config", "two-humans", "--quick", "--no-progress", "--workers", "0",
                                       "--planners", "max-ttl,joint-branch", "--drivers", "worst-case",
                                       "--set", 'goals=["straight,left"]', "--set",
                                       'levels.scene={two-oncoming = "two-oncoming"}',
                                       "--out", str(tmp_path / "out"), "--json"], capsys)
    assert rc == 0, err
    table = json.loads(out)
    rows = [(r["planner"], r["prior"], r["scene"]) for r in table["rows"]]
    assert rows == [(p, k, "two-oncoming") for p in ("max-ttl", "joint-branch") for k in ("correct", "incorrect",
                                                                                          "mixed")]
    assert all(r["episodes"] == 1 and r["collisions"] == 0 for r in table["rows"])
    assert [r["scene"] for r in table["rows_by_scene"]] == ["two-oncoming"] * 6
