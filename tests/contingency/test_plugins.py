"""Plug-ins as the docs describe them: ``examples/my_planner.py`` run verbatim from another folder,
``--import``, ``contingency list``, commit execution's capability check, the default ``--out`` and the
first error of each failing row."""
import json
import shutil
import sys
from pathlib import Path

import pytest

from contingency import cli
from contingency.report.table import build_table, to_markdown
from contingency.sweep.store import StoredEpisode

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "my_planner.py"
RUN = ["run", "--import", "my_planner", "--planner", "crawl", "--goal", "left", "--prior", "0.5",
       "--driver", "noisily-rational", "--seed", "0"]


@pytest.fixture
def elsewhere(tmp_path, monkeypatch):
    """A folder that is not the repository, holding the example file verbatim, as the current folder;
    sys.path and sys.modules are restored afterwards."""
    shutil.copy(EXAMPLE, tmp_path / "my_planner.py")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    monkeypatch.delitem(sys.modules, "my_planner", raising=False)
    return tmp_path


def test_list_shows_the_plugin_one_line_each(elsewhere, capsys):
    assert cli.main(["list", "planners", "--import", "my_planner"]) == 0
    lines = capsys.readouterr().out.splitlines()
    crawl = [ln for ln in lines if ln.split()[0] == "crawl"]
    assert len(crawl) == 1 and "Follow the robot's route at speed (m/s)" in crawl[0]
    assert {"max-ttl", "heuristic", "safeguard-all", "adaptive-ttl"} <= {ln.split()[0] for ln in lines}
    for what, names in (("drivers", {"noisily-rational", "adversarial", "idm"}), ("scenes", {"highway", "paper"})):
        assert cli.main(["list", what]) == 0
        got = capsys.readouterr().out.splitlines()
        assert names <= {ln.split()[0] for ln in got} and all(len(ln.split()) > 1 for ln in got)


def test_unknown_import_is_a_clear_error(elsewhere, capsys):
    assert cli.main(["list", "planners", "--import", "no_such_plugin"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --import: cannot import plug-in module 'no_such_plugin'") and "Traceback" not in err


def test_example_runs_as_written_under_commit_execution(elsewhere, capsys):
    assert cli.main(RUN + ["--execution", "commit", "--duration", "2", "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["config"]["planner"] == "crawl" and rec["planner_failures"] == []
    assert rec["fallbacks"] == 0 and rec["chosen_branch"] in ("straight", "left")


def test_commit_refuses_a_planner_without_a_plan_before_the_episode(elsewhere, capsys):
    from contingency.planners import register_planner
    from contingency.planners.baselines import ConstantSpeedPlanner

    register_planner("test-no-plan", lambda **kw: ConstantSpeedPlanner(speed=2.0), overwrite=True)
    args = RUN[:]
    args[args.index("crawl")] = "test-no-plan"
    assert cli.main(args + ["--execution", "commit"]) == 2
    assert ("error: planner 'test-no-plan' returns no contingency plan; commit execution needs one: "
            "use --execution receding") in capsys.readouterr().err
    assert cli.main(["run", "--planner", "constant-speed"] + args[5:] + ["--execution", "commit"]) == 2
    assert "planner 'constant-speed' returns no contingency plan" in capsys.readouterr().err


def test_sweep_refuses_it_before_the_first_episode(elsewhere, capsys):
    rc = cli.main(["table", "--quick", "--planners", "constant-speed", "--no-progress", "--workers", "0"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "planner 'constant-speed' returns no contingency plan; commit execution needs one" in err
    assert "nothing was run" in err and not (elsewhere / "results").exists()


def test_default_out_is_named_after_the_config_and_its_overrides():
    from contingency.sweep.cli import default_out

    p = cli.build_parser(["table"])
    out = lambda *a: default_out(p.parse_args(["table", *a]))  # noqa: E731
    assert out("--quick") == Path("results/driving_table_quick")
    assert out() == Path("results/driving_table")
    assert out("--config", "experiments/driving_table_3way.toml") == Path("results/driving_table_3way")
    plug = out("--quick", "--import", "my_planner", "--planners", "max-ttl,crawl")
    assert plug.parent == Path("results") and plug.name.startswith("driving_table_quick-") and len(plug.name) == 28
    assert plug == out("--quick", "--import", "my_planner", "--planners", "max-ttl,crawl")  # --from-store finds it
    assert plug != out("--quick", "--planners", "max-ttl,crawl")


def _ep(h, planner, ok=True, failures=0, error=None):
    rec = {"goal_distance_m": 5.0, "min_distance_m": 3.0, "collision": False, "fallbacks": failures,
           "planner_failures": [{"time_s": 0.2 * i, "error": f"RuntimeError: boom {i}"} for i in range(failures)]}
    key = {"planner": planner, "prior": "uniform", "goal": "left", "driver": "noisily-rational", "seed": int(h[-1])}
    return StoredEpisode(h, key, {}, "ok" if ok else "failed", rec if ok else None, error, 0.1)


def test_first_error_of_each_failing_row_below_the_table():
    eps = [_ep("a1", "max-ttl"), _ep("b1", "broken", failures=3), _ep("b2", "broken", failures=1),
           _ep("c1", "raises", ok=False, error="Traceback (most recent call last):\n  ...\nValueError: bad thing")]
    table = build_table(eps, ("max-ttl", "broken", "raises"))
    assert table["first_errors"] == [
        {"planner": "broken", "prior": "uniform", "error": "planner failure at 0.0 s: RuntimeError: boom 0"},
        {"planner": "raises", "prior": "uniform", "error": "ValueError: bad thing"}]
    md = to_markdown(table).split("First error of each row with failures:", 1)[1]
    assert "- broken, uniform: `planner failure at 0.0 s: RuntimeError: boom 0`" in md
    assert "- raises, uniform: `ValueError: bad thing`" in md
    assert "First error" not in to_markdown(build_table(eps[:1]))
