"""``reach cache info|clear``: counts and sizes of the cache's own files; clear removes only those."""
import json

from reach.cli import _goal_labels, main


def _fill(folder):
    files = {"intersection-Q-aaaa.npy": 100, "intersection-Q-bbbb.npy": 50, "intersection-V-cccc.npz": 1000,
             "intersection-hit-dddd.npz": 7, "intersection-V-eeee.npz.123.456.tmp": 3}
    for name, size in files.items():
        (folder / name).write_bytes(b"x" * size)
    (folder / "notes.txt").write_text("not ours")
    (folder / "intersection-V-dir.npz").mkdir()  # a folder is never counted or removed
    return files


def test_info_counts_each_kind_and_its_bytes(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("REACH_CACHE_DIR", str(tmp_path))
    _fill(tmp_path)
    assert main(["cache", "info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["folder"] == str(tmp_path) and info["exists"]
    k = info["kinds"]
    assert (k["Q"]["files"], k["Q"]["bytes"]) == (2, 150)
    assert (k["V"]["files"], k["V"]["bytes"]) == (1, 1000)
    assert (k["hit"]["files"], k["H"]["files"], k["tmp"]["files"]) == (1, 0, 1)
    assert (info["files"], info["total_bytes"]) == (5, 1160)
    assert main(["cache", "info"]) == 0
    assert "5 files, 1.2 KB" in capsys.readouterr().out


def test_clear_by_kind_then_all_keeps_other_files(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("REACH_CACHE_DIR", str(tmp_path))
    _fill(tmp_path)
    assert main(["cache", "clear", "--kind", "V", "--dry-run"]) == 0
    assert "would remove 1 files, 1.0 KB" in capsys.readouterr().out
    assert (tmp_path / "intersection-V-cccc.npz").exists()
    assert main(["cache", "clear", "--kind", "V"]) == 0
    assert not (tmp_path / "intersection-V-cccc.npz").exists()
    assert (tmp_path / "intersection-Q-aaaa.npy").exists()
    assert main(["cache", "clear"]) == 0
    assert "removed 4 files" in capsys.readouterr().out
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == ["intersection-V-dir.npz", "notes.txt"]


def test_info_of_a_missing_folder_creates_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("REACH_CACHE_DIR", str(tmp_path / "none"))
    assert main(["cache", "info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["exists"] is False and info["files"] == 0
    assert not (tmp_path / "none").exists()


def test_goal_labels_name_what_each_goal_is():
    assert _goal_labels(["g1", "g2"], ["g1", "g2"]) == "g1 (straight), g2 (left)"
    assert _goal_labels(["g1", "g2"], ["straight", "left"]) == "g1 (straight), g2 (left)"
