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


def test_sigint_while_loading_or_drawing_is_one_line_and_keeps_the_table(tmp_path, monkeypatch, capsys):
    """KeyboardInterrupt (what SIGINT raises) while the CLI's libraries load, and while the figure is drawn
    after the table was written: one line, exit 130, the table files kept."""
    from contingency import cli
    from contingency.report import outputs, table
    from tests.helpers.bad_input import FAKE_FN

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "build_parser", interrupt)
    assert cli.main(["list"]) == 130
    assert capsys.readouterr().err.strip() == "interrupted; run again to resume"
    monkeypatch.undo()
    monkeypatch.setattr(outputs, "save_figure", interrupt)
    monkeypatch.setattr(table, "save_figure", interrupt, raising=False)
    import contingency.report.plots as plots

    monkeypatch.setattr(plots, "save_figure", interrupt, raising=False)
    rc = cli.main(["table", "--quick", "--workers", "0", "--episode-fn", FAKE_FN, "--no-progress",
                   "--out", str(tmp_path / "out")])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip() and not ln.startswith("sweep ")]
    assert rc == 130 and len(err) == 1 and err[0].startswith("interrupted"), err
    assert (tmp_path / "out" / "table.md").stat().st_size > 0 and not (tmp_path / "out" / "efficiency_vs_safety.png").exists()


def test_a_gif_that_cannot_be_written_keeps_the_record_and_no_partial_file(tmp_path, monkeypatch, capsys):
    """ulimit -f on the GIF (EFBIG from the writer, no file name): the record is printed, one error line
    names the file, exit 2, no truncated GIF or temporary file stays."""
    import errno
    import json

    import imageio.v2 as imageio

    from contingency import cli

    def too_large(path, *a, **k):
        with open(path, "wb") as fh:
            fh.write(b"GIF89a partial")
        raise OSError(errno.EFBIG, "File too large")

    monkeypatch.setattr(imageio, "mimsave", too_large)
    gif = tmp_path / "ep.gif"
    rc = cli.main(["run", "--planner", "safeguard-all", "--goal", "left", "--prior", "0.5", "--driver",
                   "noisily-rational", "--seed", "0", "--duration", "0.4", "--video", str(gif), "--json"])
    out, err = capsys.readouterr()
    assert rc == 2 and json.loads(out)["config"]["planner"] == "safeguard-all"
    assert err.strip() == f"error: {gif}: File too large", err
    assert list(tmp_path.iterdir()) == []
