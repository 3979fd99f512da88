"""Bad command lines, in process: ``contingency run``, ``contingency table``, ``python -m contingency.sweep``
and ``reach``, with flags, ``--set`` overrides and TOML files that must be refused.

The rule of every case: exit status 2, one line ``error: ...`` naming the flag or field (argparse's own
errors: the usage, then one ``error:`` line naming the flag), no traceback, nothing run (the episode or
sweep function is replaced by one that fails the test) and nothing written (the working folder and the
test's folder are unchanged).
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.helpers.bad_input import FAKE_FN, assert_refused, listing, run_main
from contingency import cli
from contingency import sweep as sweep_mod
from reach.cli import main as reach_main

RUN = ["run", "--planner", "constant-speed", "--goal", "left", "--driver", "noisily-rational", "--seed", "0"]


@pytest.fixture
def sandbox(tmp_path, monkeypatch):
    """Work in ``tmp_path``; anything that would run an episode, a sweep or a reach solve fails the test."""
    import contingency.episode.run as episode
    import reach.scenarios.intersection as inter

    def never(*a, **k):
        raise AssertionError("bad input reached the computation")

    monkeypatch.setattr(episode, "run_episode", never)
    monkeypatch.setattr("contingency.sweep.cli.run_sweep", never)
    monkeypatch.setattr(inter.IntersectionModel, "solve", never)
    monkeypatch.chdir(tmp_path)
    return tmp_path


# ---------------------------------------------------------------------------------- contingency run
RUN_CASES = [
    (["--prior", "0"], "prior must lie in the open interval (0, 1)"),
    (["--prior", "1"], "prior must lie in the open interval (0, 1)"),
    (["--prior", "-0.5"], "prior must lie in the open interval (0, 1)"),
    (["--prior", "nan"], "prior"),
    (["--prior", "inf"], "prior"),
    (["--prior", "0.5", "--seed", "-1"], "seed must be an integer"),
    (["--prior", "0.5", "--robot-speed", "-1"], "robot_speed must be in [0.0, 20.0]"),
    (["--prior", "0.5", "--robot-speed", "1e9"], "robot_speed must be in [0.0, 20.0]"),
    (["--prior", "0.5", "--robot-speed", "nan"], "robot_speed"),
    (["--prior", "0.5", "--human-speed", "0"], "human_speed must be in (0.0, 20.0]"),
    (["--prior", "0.5", "--human-speed", "-6"], "human_speed"),
    (["--prior", "0.5", "--human-speed", "inf"], "human_speed"),
    (["--prior", "0.5", "--duration", "0"], "duration_s must be in (0.0, 120.0]"),
    (["--prior", "0.5", "--duration", "-3"], "duration_s"),
    (["--prior", "0.5", "--duration", "1e9"], "duration_s"),
    (["--prior", "0.5", "--duration", "nan"], "duration_s"),
    ([], "--prior"),
    (["--belief", "a,b"], "--belief must be comma-separated numbers"),
    (["--belief", "0.5"], "--belief takes 2 or 3 probabilities"),
    (["--belief", "0.2,0.2,0.2,0.4"], "--belief takes 2 or 3"),
    (["--belief", "0.5,0.6"], "belief0 must be 2 probabilities in (0, 1) summing to 1"),
    (["--belief", "0.2,0.2,0.61"], "belief0 must be 3 probabilities"),
    (["--belief", "0,1"], "belief0"),
    (["--belief", "0.5,0.5", "--prior", "0.5"], "give either --prior or --belief"),
    (["--belief", "0.2,0.3,0.5", "--goals", "straight,left"], "--belief has 3 numbers but --goals names 2"),
    (["--prior", "0.5", "--scene", "paper", "--goals", "straight,left,right"], "the paper scene has two goals"),
    (["--belief", "0.5,0.5", "--scene", "paper"], "--belief is for the highway scene"),
    (["--prior", "0.5", "--driver", "nope"], "unknown driver 'nope'"),
    (["--prior", "0.5", "--video", "out.mp4"], "--video out.mp4: the file name must end in .gif"),
    (["--prior", "0.5", "--video", "out"], "must end in .gif"),
    (["--prior", "0.5", "--video", "/proc/no-such-folder/e.gif"], "--video /proc/no-such-folder/e.gif"),
    (["--prior", "0.5", "--video", "no-such-folder/e.gif"], "the folder no-such-folder does not exist"),
]


@pytest.mark.parametrize("extra, needle", RUN_CASES, ids=[" ".join(c[0]) or "no-prior" for c in RUN_CASES])
def test_contingency_run_refuses(sandbox, capsys, extra, needle):
    argv = list(RUN)
    if "--goal" in extra:  # the case replaces the goal
        i = argv.index("--goal")
        del argv[i:i + 2]
    rc, out, err = run_main(cli.main, argv + extra, capsys)
    assert_refused(rc, err, needle)
    assert out == "" and listing(sandbox) == []


def test_contingency_run_unknown_planner(sandbox, capsys):
    rc, _, err = run_main(cli.main, ["run", "--planner", "nope", "--goal", "left", "--prior", "0.5", "--driver",
                                     "noisily-rational", "--seed", "0"], capsys)
    assert_refused(rc, err, "unknown planner 'nope'", "constant-speed")


USAGE_CASES = [
    (RUN + ["--prior", "0.5", "--seed", "abc"], "--seed"),
    (RUN + ["--prior", "0.5", "--seed", "1.5"], "--seed"),
    (RUN + ["--prior", "abc"], "--prior"),
    (RUN + ["--prior", "0.5", "--execution", "sideways"], "--execution"),
    (RUN + ["--prior", "0.5", "--scene", "moon"], "--scene"),
    (RUN + ["--prior", "0.5", "--goals", "left,straight"], "--goals"),
    (["run", "--goal", "left"], "required"),
    (["table", "--out", ""], "--out"),
    (["table", "--store", ""], "--store"),
    (["table", "--config", ""], "--config"),
    (["table", "--seeds", "two"], "--seeds"),
    (["table", "--workers", "many"], "--workers"),
    (["table", "--max-episodes", "lots"], "--max-episodes"),
    (["launch"], "invalid choice"),
]


@pytest.mark.parametrize("argv, needle", USAGE_CASES, ids=[" ".join(c[0][:1] + c[0][-2:]) for c in USAGE_CASES])
def test_argparse_errors_name_the_flag(sandbox, capsys, argv, needle):
    rc, out, err = run_main(cli.main, argv, capsys)
    assert_refused(rc, err, needle, usage=True)
    assert listing(sandbox) == []


@pytest.mark.parametrize("argv, needle", [
    (["run", "--planner", "constant-speed", "--goal", "up", "--prior", "0.5", "--driver", "x", "--seed", "0"],
     "--goal must be one of straight, left, right, got 'up'"),
    (["run", "--planner", "max-ttl", "--goal", "left", "--priors", "0.2,0.3", "--driver", "rational", "--seed", "0"],
     "--priors is for the scenes of several humans"),
    (["run", "--scene", "two-oncoming", "--planner", "max-ttl", "--goal", "left,left,left", "--prior", "0.5",
      "--driver", "rational", "--seed", "0"], "goal must be one value or 2 comma-separated ones"),
    (["run", "--scene", "two-oncoming", "--planner", "max-ttl", "--goal", "left", "--priors", "0.5,1.5",
      "--driver", "rational", "--seed", "0"], "priors must be 2 entries, each b('straight') in the open interval (0, 1)"),
    (["run", "--scene", "oncoming-crossing", "--planner", "max-ttl", "--goal", "left,up", "--prior", "0.5",
      "--driver", "rational", "--seed", "0"], "goal of human 1 must be one of ('straight', 'left', 'right')"),
    (["run", "--scene", "two-oncoming", "--planner", "constant-speed", "--goal", "left", "--prior", "0.5",
      "--driver", "rational", "--seed", "0"], "planner must be one of safeguard-all, heuristic, max-ttl"),
    (["run", "--scene", "two-oncoming", "--planner", "max-ttl", "--goal", "left", "--prior", "0.5",
      "--driver", "rational,nobody", "--seed", "0"], "unknown driver 'nobody'"),
    (["run", "--scene", "two-oncoming", "--planner", "max-ttl", "--goal", "left", "--prior", "0.5",
      "--driver", "rational", "--seed", "0", "--goals", "straight,left"], "--goals and --belief are for one human"),
])
def test_goal_and_several_human_flags_are_one_line(sandbox, capsys, argv, needle):
    rc, out, err = run_main(cli.main, argv, capsys)
    assert_refused(rc, err, needle)
    assert listing(sandbox) == []


# ------------------------------------------------------------------------------- table and sweep flags
def _files(tmp: Path) -> dict[str, Path]:
    fifo = tmp / "fifo.toml"
    os.mkfifo(fifo)
    big = tmp / "big.toml"
    big.write_text("# " + "x" * 1_100_000 + "\n")
    binary = tmp / "binary.toml"
    binary.write_bytes(bytes(range(256)) * 8)
    bad = tmp / "bad.toml"
    bad.write_text("name = \n")
    (tmp / "folder.toml").mkdir()
    return {"fifo": fifo, "big": big, "binary": binary, "bad": bad, "folder": tmp / "folder.toml"}


FLAG_CASES = [
    (["--seeds", "0"], "--seeds must be >= 1"),
    (["--seeds", "-3"], "--seeds must be >= 1"),
    (["--seeds", "1000000000"], "the sweep would have 160,000,000,000 episodes"),
    (["--seeds", "10000000"], "--max-episodes"),
    (["--seeds", "700", "--max-episodes", "100000"], "more than the limit of 100,000"),
    (["--max-episodes", "0"], "--max-episodes must be a positive integer"),
    (["--workers", "-1"], "--workers must be in [0, 256]"),
    (["--workers", "100000"], "--workers must be in [0, 256]"),
    (["--planners", "nope"], "unknown planner(s) ['nope']"),
    (["--planners", ","], "planners must not be empty"),
    (["--planners", "heuristic,heuristic"], "planners has duplicates"),
    (["--drivers", "reckless"], "unknown driver(s) ['reckless']"),
    (["--config", "{tmp}/missing.toml"], "does not exist"),
    (["--config", "/dev/zero"], "is not a regular file"),
    (["--config", "{fifo}"], "is not a regular file"),
    (["--config", "{big}"], "more than 1,000,000"),
    (["--config", "{binary}"], "is not UTF-8 text"),
    (["--config", "{bad}"], "is not valid TOML"),
    (["--config", "{folder}"], "is a folder"),
    (["--episode-fn", "nocolon"], "must look like 'package.module:function'"),
    (["--episode-fn", "no_such_module_xyz:f"], "cannot import"),
    (["--episode-fn", "os:no_such_function"], "has no 'no_such_function'"),
    (["--episode-fn", "os:sep"], "is not callable"),
    (["--store", "/proc/no-such-folder/s.sqlite"], "store"),
    (["--out", "/proc/no-such-folder/out"], "--out /proc/no-such-folder/out"),
]


@pytest.mark.parametrize("command", ["table", "sweep"])
@pytest.mark.parametrize("extra, needle", FLAG_CASES, ids=[" ".join(c[0]) for c in FLAG_CASES])
def test_sweep_flags_are_refused_before_anything_runs(sandbox, capsys, command, extra, needle):
    files = _files(sandbox)
    before = listing(sandbox)
    extra = [a.format(tmp=sandbox, **files) for a in extra]
    common = ["--quick", "--no-progress", "--workers", "0"]
    if "--episode-fn" not in extra and not any("planner" in a or "driver" in a for a in extra):
        common += ["--episode-fn", FAKE_FN]
    if command == "table":
        rc, out, err = run_main(cli.main, ["table", *common, *extra], capsys)
    else:
        rc, out, err = run_main(sweep_mod.main, [*common, *extra], capsys)
    assert_refused(rc, err, needle)
    assert out == "" and listing(sandbox) == before


# ------------------------------------------------------------------------------------- --set overrides
SET_CASES = [
    ("seeds=0", "seeds = 0: a count must be >= 1"),
    ("seeds=-2", "seeds"),
    ('seeds="three"', "seeds must be a count"),
    ("seeds=[1, 1]", "seeds has duplicates"),
    ("seeds=[-1]", "seeds must be a count"),
    ("seeds=[]", "seeds must be a count"),
    ("seed_base=-1", "seed_base must be an integer >= 0"),
    ("seed_base=1.5", "seed_base"),
    ("priors.correct=1.0", "priors.correct (probability on the true goal) must lie in the open interval (0, 1)"),
    ("priors.correct=0", "priors.correct"),
    ('priors.correct="high"', "priors.correct"),
    ("priors={}", "priors must be a non-empty table"),
    ("levels.robot_speed.fast=1e9", "robot_speed must be in [0.0, 20.0]"),
    ("levels.robot_speed.fast=nan", "levels.robot_speed.fast must be a finite number"),
    ("levels.robot_speed.fast=inf", "levels.robot_speed.fast must be a finite number"),
    ('levels.robot_speed.fast="quick"', "levels.robot_speed.fast must be a finite number"),
    ("levels.robot_speed.fast=[]", "levels.robot_speed.fast must be a number or a non-empty list"),
    ("levels.robot_speed={}", "levels.robot_speed must be a non-empty table"),
    ("levels.seed.a=1", "levels.seed: 'seed' is a sweep axis of its own"),
    ("levels=3", "levels must be a table"),
    ("episode.duration_s=-1", "duration_s must be in (0.0, 120.0]"),
    ('episode.execution="sideways"', "execution must be one of"),
    ("episode.stop_at_goal=3", "stop_at_goal must be true or false"),
    ('episode.background_cars="many"', "background_cars must be an integer"),
    ("episode.horizon_typo=1", "['horizon_typo'] are not EpisodeConfig fields"),
    ("episode.planner_options.nope=1", "planner_options of planner"),
    ('episode.planner_options.prediction="psychic"', "prediction must be 'route', 'boltzmann' or 'set'"),
    ("episode.planner_options.config={horizon_steps=-1}", "planner_options of planner"),
    ("episode.planner_options.config={no_such_field=1}", "no_such_field"),
    ("episode.planner_options.config={weights={lateral=-1}}", "weight lateral must be finite and >= 0"),
    ("episode.planner_options.branch_time_s=-1", "branch_time_s"),
    ("episode.seed=3", "are sweep axes"),
    ("episode=3", "episode must be a table"),
    ("planners=[]", "planners must not be empty"),
    ('planners=["safeguard-all", "safeguard-all"]', "planners has duplicates"),
    ("planners=3", "planners must be a list of non-empty strings"),
    ('drivers=[""]', "drivers must be a list of non-empty strings"),
    ('goals=["up"]', "goals ['up'] unknown"),
    ('scene.goals=["a", "b"]', "scene.goals must be"),
    ("scene.lanes=2", "scene must be a table with the key 'goals' only"),
    ("name=3", "name must be a string"),
    ("colour=3", "unknown key(s) ['colour']"),
    ('imports=["no_such_plugin_xyz"]', "cannot import plug-in module 'no_such_plugin_xyz'"),
    ("noequals", "must look like KEY=VALUE"),
    ("=3", "empty key"),
    ("levels..fast=1", "empty key"),
    ("name.x=1", "'name' is not a table"),
]


@pytest.mark.parametrize("setting, needle", SET_CASES, ids=[c[0] for c in SET_CASES])
def test_set_overrides_are_refused_before_anything_runs(sandbox, capsys, setting, needle):
    rc, out, err = run_main(cli.main, ["table", "--quick", "--no-progress", "--workers", "0", "--set", setting],
                            capsys)
    assert_refused(rc, err, needle)
    assert out == "" and listing(sandbox) == []


# ------------------------------------------------------------------------------------------ TOML files
TOML_CASES = {
    "empty": ("", "planners is required"),
    "no drivers": ('planners = ["heuristic"]', "drivers is required"),
    "planners a number": ('planners = 3\ndrivers = ["rational"]', "planners must be a list"),
    "five axes of 30 levels": ('planners = ["heuristic"]\ndrivers = ["rational"]\n' + "\n".join(
        f"[levels.f{k}]\n" + "\n".join(f"l{j} = {j}" for j in range(30)) for k in range(5)),
        "the sweep would have 145,800,000 episodes (1 seeds x 24,300,000 level combinations"),
    "a billion seeds": ('planners = ["heuristic"]\ndrivers = ["rational"]\nseeds = 1000000000',
                        "more than the limit of 100,000"),
    "priors not a table": ('planners = ["heuristic"]\ndrivers = ["rational"]\npriors = 0.5', "priors must be"),
    "levels value a string": ('planners = ["heuristic"]\ndrivers = ["rational"]\n[levels.robot_speed]\nfast = "x"',
                              "levels.robot_speed.fast must be a finite number"),
    "seeds a float": ('planners = ["heuristic"]\ndrivers = ["rational"]\nseeds = 2.5', "seeds must be a count"),
    "duplicate key": ('planners = ["heuristic"]\nplanners = ["max-ttl"]', "is not valid TOML"),
    "prior kind n/a": ('planners = ["heuristic"]\ndrivers = ["rational"]\n[priors]\n"n/a" = 0.5',
                       "reserved for prior-independent planners"),
    "unknown planner": ('planners = ["warp"]\ndrivers = ["rational"]', "unknown planner(s) ['warp']"),
    "unknown top key": ('planners = ["heuristic"]\ndrivers = ["rational"]\nworkers = 3', "unknown key(s) ['workers']"),
    "prior_independent not a list": ('planners = ["heuristic"]\ndrivers = ["rational"]\nprior_independent = 1',
                                     "prior_independent must be a list"),
}


@pytest.mark.parametrize("case", list(TOML_CASES))
def test_toml_specs_are_refused_before_anything_runs(sandbox, capsys, case):
    text, needle = TOML_CASES[case]
    cfg = sandbox / "spec.toml"
    cfg.write_text(text + "\n")
    rc, out, err = run_main(cli.main, ["table", "--config", str(cfg), "--no-progress", "--workers", "0"], capsys)
    assert_refused(rc, err, needle)
    assert listing(sandbox) == ["spec.toml"]


# ----------------------------------------------------------------------------------------------- reach
REACH_CASES = [
    (["ttl", "intersection", "--threshold", "1.5"], "--threshold must lie in [0, 1]"),
    (["ttl", "intersection", "--threshold", "nan"], "--threshold"),
    (["ttl", "intersection", "--confidence", "1"], "--confidence must lie in the open interval (0, 1)"),
    (["ttl", "intersection", "--confidence", "0"], "--confidence"),
    (["ttl", "intersection", "--prior", "0"], "--prior must lie in the open interval (0, 1)"),
    (["ttl", "intersection", "--prior", "0.5", "nan"], "--prior"),
    (["ttl", "intersection", "--human-speed", "-1"], "--human-speed must be in (0, 20] m/s"),
    (["ttl", "intersection", "--preset", "moon"], "preset"),
    (["ttl", "intersection", "--preset", "highway-3way", "--belief", "0.5,0.5"], "--belief needs 3 entries"),
    (["ttl", "intersection", "--preset", "highway-3way", "--belief", "0.333,0.333,0.333"],
     "--belief entries must sum to 1 (within 1e-6)"),
    (["ttl", "intersection", "--preset", "highway-3way", "--belief", "0.34,0.33,0.34"], "sum to 1"),
    (["ttl", "intersection", "--preset", "highway-3way", "--belief", "0,0.5,0.5"], "--belief entries must lie in (0, 1)"),
    (["ttl", "intersection", "--preset", "highway-3way", "--belief", "a,b,c"], "--belief must be 3 comma-separated"),
    (["validate", "intersection", "--samples", "0"], "--samples must be an integer in [1, 1,000,000]"),
    (["validate", "intersection", "--max-nodes", "0"], "--max-nodes must be a positive integer"),
    (["validate", "intersection", "--goal", "north"], "--goal must be one of"),
    (["validate", "intersection", "--out", ""], "--out must name a folder"),
    (["validate", "intersection", "--out", "/proc/no-such-folder/v"], "--out /proc/no-such-folder/v: cannot create"),
    (["validate", "intersection", "--out", "{file}"], "exists and is not a folder"),
    (["plot", "intersection", "--out", ""], "--out must name a folder"),
    (["plot", "intersection", "--prior", "1"], "--prior"),
    (["plot", "intersection", "--heading", "inf"], "--heading must be a finite angle"),
]


@pytest.mark.parametrize("argv, needle", REACH_CASES, ids=[" ".join(c[0][:1] + c[0][2:]) for c in REACH_CASES])
def test_reach_cli_refuses_before_solving(sandbox, capsys, argv, needle):
    (sandbox / "a-file").write_text("keep")
    before = listing(sandbox)
    argv = [a.format(file=sandbox / "a-file") for a in argv]
    rc, out, err = run_main(reach_main, argv, capsys)
    assert_refused(rc, err, needle, prefix="reach: error: ")
    assert out == "" and listing(sandbox) == before and (sandbox / "a-file").read_text() == "keep"


def test_an_empty_reach_cache_dir_is_an_error_not_the_current_folder(sandbox, capsys, monkeypatch):
    monkeypatch.setenv("REACH_CACHE_DIR", "")
    from reach.scenarios.cache import cache_dir

    with pytest.raises(ValueError, match="REACH_CACHE_DIR is set but empty"):
        cache_dir()
    rc, out, err = run_main(reach_main, ["ttl", "intersection", "--prior", "0.5"], capsys)
    assert_refused(rc, err, "REACH_CACHE_DIR is set but empty", prefix="reach: error: ")
    assert listing(sandbox) == []
    (sandbox / "f").write_text("")
    monkeypatch.setenv("REACH_CACHE_DIR", str(sandbox / "f"))
    with pytest.raises(ValueError, match="exists and is not a folder"):
        cache_dir()
