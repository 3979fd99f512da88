"""A plug-in module that fails while it is imported (SyntaxError, RuntimeError, AttributeError, sys.exit) is
one line naming the module, exit 2; oversized validation runs are refused up front."""
from __future__ import annotations

import json
import sys

import pytest

from contingency import cli
from tests.helpers.bad_input import run_main

BROKEN = {
    "plug_syntax": ("def f(:\n", "SyntaxError (line 1)"),
    "plug_runtime": ("raise RuntimeError('no licence server')\n", "RuntimeError: no licence server"),
    "plug_attr": ("import math\nmath.no_such_name\n", "AttributeError"),
    "plug_exit": ("import sys\nsys.exit(0)\n", "called sys.exit(0)"),
}


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_a_plugin_that_fails_at_import_is_one_line_naming_it(tmp_path, monkeypatch, capsys, name):
    code, needle = BROKEN[name]
    (tmp_path / f"{name}.py").write_text(code)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)
    for argv in (["list", "planners", "--import", name],
                 ["run", "--planner", "max-ttl", "--goal", "left", "--prior", "0.5", "--driver", "rational",
                  "--seed", "0", "--import", name]):
        assert cli.main(argv) == 2
        out, err = capsys.readouterr()
        lines = err.strip().splitlines()
        assert len(lines) == 1 and name in lines[0] and needle in lines[0], err
        assert out == ""


def test_reach_validate_refuses_a_sample_count_it_cannot_hold(capsys):
    from reach.cli import main

    assert main(["validate", "intersection", "--samples", "1000000000000"]) == 2
    assert "--samples must be an integer in [1, 1,000,000]" in capsys.readouterr().err


PLUGIN_RUN = ["run", "--import", "tests.helpers.bad_input_plugins", "--goal", "left", "--prior", "0.5",
              "--driver", "noisily-rational", "--seed", "0", "--duration", "0.4"]


def test_a_plugin_planner_calling_os_exit_under_run_import_is_one_line_exit_1(capsys):
    """``os._exit(0)`` in a planner used to end ``contingency run`` with status 0 and no output: with
    ``--import`` the episode runs in a child process and the parent reports its end."""
    rc, out, err = run_main(cli.main, PLUGIN_RUN + ["--planner", "bi-hard-exit", "--json"], capsys)
    assert rc == 1 and out == "", (rc, out, err)
    assert err.strip() == ("error: the episode's process ended with exit status 0 before the episode finished "
                           "(a plug-in called os._exit() or crashed); nothing was recorded"), err


def test_a_well_behaved_plugin_under_run_import_prints_its_record_and_refuses_bad_options(capsys):
    """The child process returns the record (stdout: the JSON only) and its refusals (exit 2)."""
    rc, out, err = run_main(cli.main, PLUGIN_RUN + ["--planner", "bi-print", "--json"], capsys)
    assert rc == 0, err
    rec = json.loads(out)
    assert rec["config"]["planner"] == "bi-print" and rec["config"]["duration_s"] == 0.4
    rc, out, err = run_main(cli.main, PLUGIN_RUN + ["--planner", "bi-int"], capsys)
    assert rc == 2 and out == "" and "planner 'bi-int': its factory returned" in err, (rc, err)
