"""Bad input to the contingency CLIs: one-line errors naming the flag or field, exit status 2, no
traceback, nothing written, and files we did not create never modified.

One test (or parametrised test) per family: stores that are not episode stores, outputs that cannot
be written, sweep episodes that are invalid, non-boolean booleans and unnamed-field messages, an
unreachable scheduler, signals to the main process (waiting for the workers' episodes to start, not
for a fixed time), and two sweeps on one store.
"""
from __future__ import annotations

import hashlib
import os
import signal
import sqlite3
import sys
import time
from pathlib import Path

import pytest

from contingency import cli
from contingency import sweep as sweep_mod
from contingency.episode.config import EpisodeConfig
from contingency.sweep.store import EpisodeStore, StoreError

from tests.helpers.bad_input import alive, one_line, sweep_proc, wait_started

FAKE_FN = "tests.helpers.episodes:fake_episode"  # a deterministic episode function (no simulator)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def _one_line_error(err: str, *needles: str) -> None:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ") and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], (n, err)


def _bad_stores(tmp_path: Path) -> dict[str, Path]:
    rnd = tmp_path / "random.sqlite"
    rnd.write_bytes(os.urandom(4096))
    folder = tmp_path / "a-folder.sqlite"
    folder.mkdir()
    foreign = tmp_path / "foreign.sqlite"
    con = sqlite3.connect(foreign)
    con.execute("CREATE TABLE accounts (id INTEGER, owner TEXT)")
    con.execute("INSERT INTO accounts VALUES (1, 'someone')")
    con.commit()
    con.close()
    fifo = tmp_path / "fifo.sqlite"
    os.mkfifo(fifo)
    partial = tmp_path / "no-column.sqlite"  # an episode store whose episodes table lacks columns
    con = sqlite3.connect(partial)
    con.execute("CREATE TABLE meta (name TEXT PRIMARY KEY, value TEXT NOT NULL)")
    con.execute("INSERT INTO meta VALUES ('schema', '2')")
    con.execute("CREATE TABLE episodes (config_hash TEXT PRIMARY KEY, key_json TEXT, status TEXT)")
    con.commit()
    con.close()
    return {"random bytes": rnd, "a directory": folder, "a foreign database": foreign, "a FIFO": fifo,
            "a store missing columns": partial}


@pytest.mark.parametrize("kind", ["random bytes", "a directory", "a foreign database", "a FIFO",
                                  "a store missing columns"])
@pytest.mark.parametrize("command", ["table", "table --from-store", "python -m contingency.sweep"])
def test_a_store_that_is_not_an_episode_store_is_a_one_line_error(tmp_path, capsys, kind, command):
    store = _bad_stores(tmp_path)[kind]
    before = None if store.is_dir() or kind == "a FIFO" else _digest(store)
    listing = _listing(tmp_path)
    out = tmp_path / "out"
    common = ["--quick", "--store", str(store), "--no-progress", "--workers", "0", "--episode-fn", FAKE_FN]
    if command == "python -m contingency.sweep":
        rc = sweep_mod.main(common)
    else:
        rc = cli.main(["table", *common, "--out", str(out), *command.split()[1:]])
    assert rc == 2
    _one_line_error(capsys.readouterr().err, "store", str(store))
    if before is not None:
        assert _digest(store) == before  # never modified
    assert _listing(tmp_path) == listing  # nothing written: no -wal/-shm, no output folder


def test_a_symlinked_or_fifo_lock_file_is_refused_and_its_target_untouched(tmp_path, capsys):
    """The writer's lock ``<store>.lock``: through a symlink it used to overwrite the file it pointed to."""
    target = tmp_path / "precious.txt"
    target.write_text("keep me\n")
    for kind in ("symlink", "fifo"):
        folder = tmp_path / kind
        folder.mkdir()
        lock = folder / "episodes.sqlite.lock"
        if kind == "symlink":
            lock.symlink_to(target)
        else:
            os.mkfifo(lock)
        rc = cli.main(["table", "--quick", "--no-progress", "--workers", "0", "--episode-fn", FAKE_FN,
                       "--store", str(folder / "episodes.sqlite"), "--out", str(folder / "out")])
        assert rc == 2
        _one_line_error(capsys.readouterr().err, "lock file", str(lock))
        assert target.read_text() == "keep me\n"


def test_a_stored_episode_with_a_damaged_key_is_a_one_line_error(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["table", "--quick", "--no-progress", "--workers", "0", "--episode-fn", FAKE_FN, "--out", str(out)]
    assert cli.main(args) == 0
    store = out / "episodes.sqlite"
    for damage in ("'[1, 2]'", "'{\"planner\": '", "'{}'"):
        with sqlite3.connect(store) as con:
            con.execute(f"UPDATE episodes SET key_json = {damage} WHERE rowid = (SELECT MIN(rowid) FROM episodes)")
        con.close()
        capsys.readouterr()
        assert cli.main([*args, "--from-store"]) == 2, damage
        _one_line_error(capsys.readouterr().err, "store", str(store))


def test_from_store_opens_read_only_and_changes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["table", "--quick", "--no-progress", "--workers", "0", "--episode-fn", FAKE_FN, "--out", str(out)]
    assert cli.main(args) == 0
    store = out / "episodes.sqlite"
    with sqlite3.connect(store) as con:  # fold the WAL into the file so that the file alone holds the data
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    for side in (out / "episodes.sqlite-wal", out / "episodes.sqlite-shm"):
        side.unlink(missing_ok=True)
    before = _digest(store)
    os.chmod(store, 0o444)
    capsys.readouterr()
    assert cli.main([*args, "--from-store"]) == 0
    assert _digest(store) == before
    with pytest.raises(StoreError, match="does not exist"):
        EpisodeStore(tmp_path / "nothing.sqlite", read_only=True)
    assert not (tmp_path / "nothing.sqlite").exists()


@pytest.mark.parametrize("bad", ["/proc/no-such-folder/x", "existing-file"])
def test_table_output_that_cannot_be_written_fails_before_the_sweep(tmp_path, capsys, bad, monkeypatch):
    ran = []
    monkeypatch.setattr("contingency.sweep.cli.run_sweep", lambda *a, **k: ran.append(1))
    if bad == "existing-file":
        bad = str(tmp_path / "a-file")
        Path(bad).write_text("keep me")
    listing = _listing(tmp_path)
    rc = cli.main(["table", "--quick", "--no-progress", "--workers", "0", "--episode-fn", FAKE_FN, "--out", bad])
    assert rc == 2 and not ran
    _one_line_error(capsys.readouterr().err, "--out", bad)
    assert _listing(tmp_path) == listing
    if bad.endswith("a-file"):
        assert Path(bad).read_text() == "keep me"


@pytest.mark.parametrize("video", ["/proc/no-such-folder/e.gif", "{tmp}/no-such-folder/e.gif", "{tmp}"])
def test_run_video_that_cannot_be_written_fails_before_the_episode(tmp_path, capsys, monkeypatch, video):
    import contingency.episode.run as episode

    ran = []
    monkeypatch.setattr(episode, "run_episode", lambda *a, **k: ran.append(1))
    video = video.format(tmp=tmp_path)
    rc = cli.main(["run", "--planner", "max-ttl", "--goal", "left", "--prior", "0.5", "--driver", "noisily-rational",
                   "--seed", "0", "--video", video])
    assert rc == 2 and not ran
    _one_line_error(capsys.readouterr().err, "--video", video)
    assert _listing(tmp_path) == []


@pytest.mark.parametrize("setting, needle", [
    ("episode.duration_s=-1", "duration_s must be in (0.0, 120.0]"),
    ('episode.execution="sideways"', "execution must be one of"),
    ("episode.stop_at_goal=3", "stop_at_goal must be true or false"),
    ('episode.background_cars="many"', "background_cars must be an integer"),
    ("levels.robot_speed.fast=1e9", "robot_speed must be in [0.0, 20.0]"),
])
def test_every_episode_of_a_sweep_is_validated_before_anything_runs(tmp_path, capsys, setting, needle):
    out = tmp_path / "out"
    rc = cli.main(["table", "--quick", "--no-progress", "--workers", "0", "--set", setting, "--out", str(out)])
    assert rc == 2
    _one_line_error(capsys.readouterr().err, needle, "nothing was run")
    assert not out.exists()  # no store, no table


@pytest.mark.parametrize("setting, needle", [
    ("episode.planner_options.foo=1", "take config and branch_time_s, got ['foo']"),
    ("episode.planner_options.branch_time_s=-1", "branch_time_s must be >= 0 s (inf allowed"),
    ('episode.planner_options.config={solver="rti", rti_cold="library"}', "rti_cold must be 'ipopt' or 'sqp'"),
    ('episode.planner_options.config={horizon_steps=0}', "horizon_steps"),
])
def test_a_several_human_sweeps_planner_options_are_refused_before_anything_runs(tmp_path, capsys, setting, needle):
    out = tmp_path / "out"
    rc = cli.main(["table", "--config", "two-humans", "--quick", "--no-progress", "--workers", "0", "--set", setting,
                   "--out", str(out)])
    assert rc == 2
    _one_line_error(capsys.readouterr().err, "planner_options of planner", needle, "nothing was run")
    assert not out.exists()


@pytest.mark.parametrize("field, value, needle", [
    ("seed", "abc", "seed must be an integer"),
    ("seed", True, "seed must be an integer"),
    ("robot_speed", "fast", "robot_speed must be a number"),
    ("robot_speed", True, "robot_speed must be a number"),
    ("human_speed", 1e9, "human_speed must be in (0.0, 20.0]"),
    ("stop_at_goal", "yes", "stop_at_goal must be true or false"),
    ("stop_at_goal", 1, "stop_at_goal must be true or false"),
    ("n_substeps", "2", "n_substeps must be None"),
    ("prior", 1.0, "prior must lie in the open interval (0, 1)"),
    ("prior", "0.5", "prior must lie in the open interval (0, 1)"),
    ("human_start", "north", "human_start must be None or a finite"),
])
def test_episode_config_names_the_field(field, value, needle):
    with pytest.raises(ValueError) as e:
        EpisodeConfig(**{field: value})
    assert needle in str(e.value)


def test_cli_human_speed_out_of_range_names_the_range(capsys):
    rc = cli.main(["run", "--planner", "max-ttl", "--goal", "left", "--prior", "0.5", "--driver", "noisily-rational",
                   "--seed", "0", "--human-speed", "1e9"])
    assert rc == 2
    _one_line_error(capsys.readouterr().err, "human_speed must be in (0.0, 20.0]")


def test_unreachable_scheduler_fails_within_seconds(tmp_path, capsys):
    t0 = time.perf_counter()
    rc = sweep_mod.main(["--quick", "--no-progress", "--episode-fn", FAKE_FN, "--scheduler", "tcp://127.0.0.1:9",
                         "--store", str(tmp_path / "s.sqlite")])
    wall = time.perf_counter() - t0
    assert rc == 2
    _one_line_error(capsys.readouterr().err, "--scheduler", "cannot connect")
    assert wall < sweep_mod.SCHEDULER_CONNECT_TIMEOUT_S + 5.0, wall


# ------------------------------------------------------------------------------------------- processes
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_to_the_main_process_ends_its_workers(tmp_path, sig):
    proc = sweep_proc(tmp_path, tmp_path / "s.sqlite", delay=30.0)
    try:
        workers = wait_started(proc, tmp_path, 2)  # both workers are inside their (30 s) episodes
        proc.send_signal(sig)  # to the main process only, not its group
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 130, err
        assert one_line(err) == "interrupted; 0 episodes stored, run again to resume", err
        deadline = time.time() + 10
        while time.time() < deadline and any(alive(w) for w in workers):
            time.sleep(0.05)
        assert not any(alive(w) for w in workers), "workers outlived the sweep"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_two_sweeps_on_one_store_do_not_both_run(tmp_path):
    store = tmp_path / "s.sqlite"
    first = sweep_proc(tmp_path, store, delay=0.5)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and not (tmp_path / "s.sqlite.lock").exists():
            time.sleep(0.05)
        time.sleep(0.5)
        second = sweep_proc(tmp_path, store, delay=0.5)
        _, err = second.communicate(timeout=60)
        assert second.returncode == 2
        _one_line_error(err, "in use by another sweep", str(store))
        out, err1 = first.communicate(timeout=120)
        assert first.returncode == 0, err1
        assert '"ran":8' in out
    finally:
        for p in (first,):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    # the lock goes with its holder: a third sweep runs (and finds everything stored)
    third = sweep_proc(tmp_path, store, delay=0.5)
    out, err = third.communicate(timeout=60)
    assert third.returncode == 0 and '"skipped":8' in out, err
