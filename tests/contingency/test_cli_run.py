"""`contingency run`: flags, JSON record, GIF, clean errors (no traceback) for bad names."""

import json
import subprocess
import sys

import numpy as np
import pytest

from contingency import cli
from contingency.planners.base import Planner, PlannerDiagnostics, PlannerOutput
from contingency.planners.registry import available_planners, register_planner

TURN, DT, SPEED = 2.0, 0.1, 6.0


class StandInModel:
    """reach-interface stand-in (Dubins step, Boltzmann likelihood, reach's own BayesLearner)."""

    dt, speed, goal_names = DT, SPEED, ("straight", "left")
    turn_rates = np.array([-TURN, 0.0, TURN])

    def __init__(self):
        from reach.learners import BayesLearner

        self.learner = BayesLearner(self.likelihood, n_hypotheses=2)

    def step(self, x, u):
        x = np.atleast_2d(np.asarray(x, float))
        w = self.turn_rates[np.broadcast_to(np.asarray(u), (x.shape[0],)).astype(int)]
        return np.stack([x[:, 0] + SPEED * DT * np.cos(x[:, 2]), x[:, 1] + SPEED * DT * np.sin(x[:, 2]),
                         x[:, 2] + w * DT], axis=1)

    def likelihood(self, x):
        x = np.atleast_2d(x)
        q_s = np.broadcast_to(-np.abs(self.turn_rates)[None, :], (x.shape[0], 3))
        q_l = np.where((x[:, 1] > -12)[:, None], -np.abs(self.turn_rates + TURN)[None, :], q_s)
        p = np.exp(np.stack([q_s, q_l], axis=2))
        return p / p.sum(axis=1, keepdims=True)


class Coast(Planner):
    def name(self):
        return "test-coast"

    def compute_plan(self, inp):
        return PlannerOutput(0.0, 0.0, None, PlannerDiagnostics(solve_ms=2.0, branch_time_s=float("inf")))


@pytest.fixture
def stand_in(monkeypatch):
    import contingency.human.model as human_model

    monkeypatch.setitem(human_model._MODELS, ("highway", None), StandInModel())
    if "test-coast" not in available_planners():
        register_planner("test-coast", Coast)


ARGS = ["run", "--planner", "test-coast", "--goal", "left", "--prior", "0.5", "--driver", "noisily-rational",
        "--seed", "3", "--duration", "1.0"]


def test_help_lists_subcommands(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "run" in out and "table" in out
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    out = capsys.readouterr().out
    for flag in ("--planner", "--goal", "--prior", "--driver", "--seed", "--robot-speed", "--human-speed",
                 "--video", "--json", "--execution"):
        assert flag in out


def test_json_record(stand_in, capsys):
    assert cli.main(ARGS + ["--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    for key in ("collision", "min_distance_m", "goal_distance_m", "confidence_reached_s", "branch_time_s",
                "solve_ms_median", "fallbacks"):
        assert key in d
    assert d["branch_time_s"] is None and d["solve_ms_median"] == pytest.approx(2.0)
    assert d["config"]["seed"] == 3 and d["steps"] == 10


def test_text_record_and_video(stand_in, capsys, tmp_path):
    import imageio.v2 as imageio

    gif = tmp_path / "ep.gif"
    assert cli.main(ARGS + ["--video", str(gif)]) == 0
    out = capsys.readouterr().out
    assert "min_distance_m" in out and "ep.gif" in out
    frames = imageio.mimread(gif)
    assert len(frames) == 11 and frames[0].ndim == 3
    assert np.std(frames[0]) > 10  # not blank


@pytest.mark.parametrize(
    "change, message",
    [(("--planner", "nope"), "valid planners: "), (("--driver", "nope"), "valid drivers: "),
     (("--prior", "1.5"), "prior must lie in the open interval (0, 1)"), (("--seed", "-1"), "seed must be")],
)
def test_bad_input_clean_error(stand_in, capsys, change, message):
    args = list(ARGS)
    i = args.index(change[0])
    args[i + 1] = change[1]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and "Traceback" not in err


def test_console_script_bad_planner_subprocess():
    r = subprocess.run([sys.executable, "-m", "contingency.cli", "run", "--planner", "nope", "--goal", "left",
                        "--prior", "0.5", "--driver", "rational", "--seed", "0"], capture_output=True, text=True)
    assert r.returncode == 2 and "valid planners" in r.stderr and "Traceback" not in r.stderr


def test_table_subcommand_help_is_delegated(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["table", "--help"])
    assert e.value.code == 0
    assert "--from-store" in capsys.readouterr().out  # contingency.report.table's own arguments


class Tree(Planner):
    """A fixed two-branch plan with 0.1 s controls (the stand-in's model step): 3 shared, 5 per branch."""

    def name(self):
        return "test-cli-tree"

    def compute_plan(self, inp):
        from contingency.planners.base import Plan, Trajectory

        t = inp.time_s + 0.1 * np.arange(9)
        z = np.zeros((9, 4))
        plan = Plan(shared=Trajectory(t[:4], z[:4], np.zeros((3, 2))),
                    branches={h: Trajectory(t[3:], z[3:], np.full((5, 2), [a, 0.0]))
                              for h, a in (("straight", -1.0), ("left", 1.0))})
        return PlannerOutput(0.0, 0.0, plan, PlannerDiagnostics(solve_ms=2.0, branch_time_s=0.3, k_b=3))


def test_execution_commit_flag(stand_in, capsys):
    if "test-cli-tree" not in available_planners():
        register_planner("test-cli-tree", Tree)
    args = list(ARGS)
    args[args.index("--planner") + 1] = "test-cli-tree"
    assert cli.main(args + ["--execution", "commit", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["config"]["execution"] == "commit" and d["execution"] == "commit"
    assert d["end_reason"] == "plan-end" and d["steps"] == 8
    assert d["chosen_branch"] == "straight" and d["belief_at_branch"] == pytest.approx(0.5)  # tie -> first
    assert d["branch_taken_s"] == pytest.approx(0.3)
    assert cli.main(args + ["--execution", "commit"]) == 0
    out = capsys.readouterr().out
    assert "chosen_branch" in out and "straight at 0.30 s" in out
    assert cli.main(args + ["--json"]) == 0  # receding is the default
    d = json.loads(capsys.readouterr().out)
    assert d["execution"] == "receding" and d["chosen_branch"] is None and d["steps"] == 10
    with pytest.raises(SystemExit) as e:
        cli.main(args + ["--execution", "open-loop"])
    assert e.value.code == 2 and "invalid choice" in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, goals, belief0, prior",
    [(["--goal", "left", "--prior", "0.3"], ("straight", "left"), None, 0.3),
     (["--goal", "right", "--prior", "0.4"], ("straight", "left", "right"), None, 0.4),
     (["--goal", "left", "--belief", "0.2,0.2,0.6"], ("straight", "left", "right"), (0.2, 0.2, 0.6), 0.2),
     (["--goal", "left", "--goals", "straight,left,right", "--prior", "0.5"], ("straight", "left", "right"), None, 0.5),
     (["--goal", "straight", "--belief", "0.7,0.3"], ("straight", "left"), (0.7, 0.3), 0.7)],
)
def test_run_hypotheses_from_flags(extra, goals, belief0, prior):
    base = ["run", "--planner", "max-ttl", "--driver", "rational", "--seed", "0"]
    args = cli.build_parser(base + extra).parse_args(base + extra)
    assert cli._hypotheses(args) == (goals, belief0, prior)


@pytest.mark.parametrize(
    "extra, message",
    [(["--goal", "right", "--goals", "straight,left", "--prior", "0.5"], "--goal right is not one of --goals"),
     (["--goal", "left", "--belief", "0.5,0.5", "--goals", "straight,left,right"], "--belief has 2 numbers"),
     (["--goal", "left", "--belief", "0.5,x"], "--belief must be comma-separated numbers"),
     (["--goal", "left", "--belief", "0.2,0.8", "--prior", "0.2"], "either --prior or --belief"),
     (["--goal", "left"], "--prior"),
     (["--goal", "left", "--belief", "0.2,0.2,0.2"], "belief0 must be 3 probabilities"),
     (["--goal", "right", "--prior", "0.5", "--scene", "paper"], "the paper scene has two goals")],
)
def test_run_hypotheses_bad_input(capsys, extra, message):
    base = ["run", "--planner", "max-ttl", "--driver", "rational", "--seed", "0"]
    assert cli.main(base + extra) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and "Traceback" not in err


def test_run_solver_flag(stand_in, capsys):
    """--solver rti: the contingency planners plan by real-time iterations (recorded in the episode's
    planner options); a planner that takes no solver is refused before the episode starts."""
    args = list(ARGS)
    args[args.index("--planner") + 1] = "heuristic"
    assert cli.main(args + ["--solver", "rti", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["config"]["planner_options"] == {"config": {"solver": "rti"}} and d["steps"] == 10
    assert d["solver_successes"] >= 1
    assert cli.main(ARGS + ["--solver", "rti"]) == 2  # test-coast has no solver option
    err = capsys.readouterr().err
    assert err.startswith("error:") and "Traceback" not in err
