"""Outputs are written to a temporary file and renamed: a rewrite that fails (a full disk, ``ulimit -f``)
leaves the previous table and figure as they were, and no temporary file."""
from __future__ import annotations

from pathlib import Path

import pytest

from contingency.report import outputs


def test_a_failed_rewrite_keeps_the_previous_file(tmp_path, monkeypatch):
    target = tmp_path / "table.md"
    outputs.atomic_write_text(target, "the good table\n")
    real = Path.write_text

    def full_disk(self, text, *a, **k):
        real(self, text[:3], *a, **k)  # a partial write, then the error
        raise OSError(27, "File too large", str(self))

    monkeypatch.setattr(Path, "write_text", full_disk)
    with pytest.raises(OSError):
        outputs.atomic_write_text(target, "a new table that does not fit\n")
    monkeypatch.undo()
    assert target.read_text() == "the good table\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.md"]


def test_a_failed_figure_keeps_the_previous_figure(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    target = tmp_path / "plot.png"
    outputs.save_figure(plt.figure(), target)
    good = target.read_bytes()
    fig = plt.figure()

    def full_disk(path, *a, **k):
        Path(path).write_bytes(b"\x89PNG partial")
        raise OSError(27, "File too large", str(path))

    monkeypatch.setattr(fig, "savefig", full_disk)
    with pytest.raises(OSError):
        outputs.save_figure(fig, target)
    assert target.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plot.png"]


def test_an_invalid_mplbackend_falls_back_to_agg_in_one_line(tmp_path):
    """A real process: MPLBACKEND is read when matplotlib is imported (it used to raise there, a traceback
    before any work; after a sweep, with the results unwritten). The table and its figure are written."""
    import os
    import subprocess
    import sys

    from tests.helpers.bad_input import FAKE_FN, ROOT

    env = {**os.environ, "MPLBACKEND": "no-such-backend", "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "contingency.cli", "table", "--quick", "--workers", "0", "--episode-fn",
                        FAKE_FN, "--no-progress", "--out", str(tmp_path / "out")], env=env, cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    assert r.stderr.splitlines()[0] == ("warning: MPLBACKEND='no-such-backend' is not a matplotlib backend; drawing "
                                        "with Agg (figures are files)")
    assert (tmp_path / "out" / "efficiency_vs_safety.png").stat().st_size > 0
