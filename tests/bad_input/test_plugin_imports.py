"""A plug-in module that fails while it is imported (SyntaxError, RuntimeError, AttributeError, sys.exit) is
one line naming the module, exit 2; oversized validation runs are refused up front."""
from __future__ import annotations

import sys

import pytest

from contingency import cli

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
