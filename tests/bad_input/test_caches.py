"""``reach cache info|clear``: counts and sizes of the cache's own files; clear removes only those."""
import json
import os

import numpy as np

from reach.cli import _goal_labels, main


def _entry(path, meta=True):
    """A file in the format the project writes its entries in (npz with a ``meta`` record; npy arrays)."""
    if path.suffix == ".npy":
        np.save(path, np.zeros(3))
    else:
        with open(path, "wb") as fh:
            kw = {"meta": np.array(json.dumps({"config_hash": "abc"}))} if meta else {}
            np.savez(fh, values=np.zeros(4), **kw)
    return path.stat().st_size


def _fill(folder):
    files = {}
    for name in ("intersection-Q-aaaa.npy", "intersection-Q-bbbb.npz", "intersection-V-cccc.npz",
                 "intersection-hit-dddd.npz"):
        files[name] = _entry(folder / name)
    (folder / "intersection-V-eeee.npz.123.456.tmp").write_bytes(b"x" * 3)  # a writer's partial file
    files["intersection-V-eeee.npz.123.456.tmp"] = 3
    (folder / "notes.txt").write_text("not ours")
    (folder / "intersection-V-dir.npz").mkdir()  # a folder is never counted or removed
    (folder / "intersection-V-thesis.npz").write_text("the user's own file, named like an entry")
    _entry(folder / "intersection-V-nometa.npz", meta=False)  # an npz this project did not write
    (folder / "intersection-V-notes.tmp").write_text("not a writer's partial file")
    os.mkfifo(folder / "intersection-Q-fifo.npz")  # never opened (reading it would hang)
    os.symlink(folder / "notes.txt", folder / "intersection-Q-link.npz")
    return files


_FOREIGN = ["intersection-Q-fifo.npz", "intersection-Q-link.npz", "intersection-V-dir.npz",
            "intersection-V-nometa.npz", "intersection-V-notes.tmp", "intersection-V-thesis.npz", "notes.txt"]


def test_info_counts_each_kind_and_its_bytes(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("REACH_CACHE_DIR", str(tmp_path))
    files = _fill(tmp_path)
    assert main(["cache", "info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["folder"] == str(tmp_path) and info["exists"]
    k = info["kinds"]
    q = files["intersection-Q-aaaa.npy"] + files["intersection-Q-bbbb.npz"]
    assert (k["Q"]["files"], k["Q"]["bytes"]) == (2, q)  # the .npz Q tables are counted
    assert (k["V"]["files"], k["V"]["bytes"]) == (1, files["intersection-V-cccc.npz"])
    assert (k["hit"]["files"], k["H"]["files"], k["tmp"]["files"]) == (1, 0, 1)
    assert (info["files"], info["total_bytes"]) == (5, sum(files.values()))


def test_clear_by_kind_then_all_keeps_every_file_it_cannot_prove_it_wrote(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("REACH_CACHE_DIR", str(tmp_path))
    _fill(tmp_path)
    assert main(["cache", "clear", "--kind", "V", "--dry-run"]) == 0
    assert "would remove 1 files" in capsys.readouterr().out
    assert (tmp_path / "intersection-V-cccc.npz").exists()
    assert main(["cache", "clear", "--kind", "V"]) == 0
    assert not (tmp_path / "intersection-V-cccc.npz").exists()
    assert (tmp_path / "intersection-Q-aaaa.npy").exists()
    assert main(["cache", "clear"]) == 0
    assert "removed 4 files" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == _FOREIGN


def test_an_empty_or_file_cache_folder_is_refused_and_tilde_is_expanded(tmp_path, monkeypatch, capsys):
    """REACH_CACHE_DIR='' would name the current folder: refused (it once removed a user's files there)."""
    monkeypatch.chdir(tmp_path)
    _entry(tmp_path / "intersection-V-mine.npz")
    for action in (["info"], ["clear"]):
        monkeypatch.setenv("REACH_CACHE_DIR", "")
        assert main(["cache", *action]) == 2
        assert "REACH_CACHE_DIR is set but empty" in capsys.readouterr().err
        monkeypatch.setenv("REACH_CACHE_DIR", str(tmp_path / "intersection-V-mine.npz"))
        assert main(["cache", *action]) == 2
        assert "is not a folder" in capsys.readouterr().err
    assert (tmp_path / "intersection-V-mine.npz").exists()
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("REACH_CACHE_DIR", "~/cachedir")
    assert main(["cache", "info", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["folder"] == str(tmp_path / "cachedir")
    assert not (tmp_path / "~").exists()


def test_info_of_a_missing_folder_creates_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("REACH_CACHE_DIR", str(tmp_path / "none"))
    assert main(["cache", "info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["exists"] is False and info["files"] == 0
    assert not (tmp_path / "none").exists()


def test_goal_labels_name_what_each_goal_is():
    assert _goal_labels(["g1", "g2"], ["g1", "g2"]) == "g1 (straight), g2 (left)"
    assert _goal_labels(["g1", "g2"], ["straight", "left"]) == "g1 (straight), g2 (left)"
