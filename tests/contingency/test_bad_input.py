"""Bad input to the contingency CLIs: one-line errors naming the flag or field, exit status 2, no
traceback, nothing written, and files we did not create never modified.

One test (or parametrised test) per family: stores that are not episode stores, outputs that cannot
be written, sweep episodes that are invalid, non-boolean booleans and unnamed-field messages, an
unreachable scheduler, signals to the main process, and two sweeps on one store.
"""
from __future__ import annotations

import hashlib
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from contingency import cli
from contingency import sweep as sweep_mod
from contingency.episode import EpisodeConfig
from contingency.sweep.store import EpisodeStore, StoreError

HERE = Path(__file__).resolve().parent
FAKE_FN = "test_sweep:fake_episode"  # a deterministic episode function of the sweep tests (no simulator)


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
    return {"random bytes": rnd, "a directory": folder, "a foreign database": foreign}


@pytest.mark.parametrize("kind", ["random bytes", "a directory", "a foreign database"])
@pytest.mark.parametrize("command", ["table", "table --from-store", "python -m contingency.sweep"])
def test_a_store_that_is_not_an_episode_store_is_a_one_line_error(tmp_path, capsys, kind, command):
    store = _bad_stores(tmp_path)[kind]
    before = None if store.is_dir() else _digest(store)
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
    import contingency.episode as episode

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
def _sweep_proc(tmp_path: Path, store: Path, delay: float) -> subprocess.Popen:
    cfg = tmp_path / "slow.toml"
    cfg.write_text(textwrap.dedent(f"""
        name = "slow"
        planners = ["safeguard-all", "max-ttl"]
        drivers = ["noisily-rational"]
        goals = ["straight"]
        seeds = 4
        [priors]
        uniform = 0.5
        [levels.robot_speed]
        slow = 2.0
        [episode]
        delay_s = {delay}
    """))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), *sys.path])}
    cmd = [sys.executable, "-m", "contingency.sweep", "--config", str(cfg), "--episode-fn", FAKE_FN,
           "--no-progress", "--store", str(store), "--workers", "2"]
    return subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _children(pid: int) -> list[int]:
    """Child process ids of ``pid`` (from /proc: field 4 of /proc/<child>/stat is the parent's id)."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(") ", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_text(errors="replace")
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by init) counts as gone
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_to_the_main_process_ends_its_workers(tmp_path, sig):
    proc = _sweep_proc(tmp_path, tmp_path / "s.sqlite", delay=30.0)
    try:
        deadline = time.time() + 60
        workers: list[int] = []
        while time.time() < deadline and proc.poll() is None:
            workers = [c for c in _children(proc.pid) if "resource_tracker" not in _cmdline(c)]
            if len(workers) >= 2:
                break
            time.sleep(0.1)
        assert len(workers) >= 2, "the pool's workers did not start"
        time.sleep(1.0)  # the workers are now inside their (30 s) episodes
        proc.send_signal(sig)  # to the main process only, not its group
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 130, err
        assert "interrupted" in err and "Traceback" not in err, err
        deadline = time.time() + 10
        while time.time() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.1)
        assert not any(_alive(w) for w in workers), "workers outlived the sweep"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_two_sweeps_on_one_store_do_not_both_run(tmp_path):
    store = tmp_path / "s.sqlite"
    first = _sweep_proc(tmp_path, store, delay=0.5)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and not (tmp_path / "s.sqlite.lock").exists():
            time.sleep(0.05)
        time.sleep(0.5)
        second = _sweep_proc(tmp_path, store, delay=0.5)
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
    third = _sweep_proc(tmp_path, store, delay=0.5)
    out, err = third.communicate(timeout=60)
    assert third.returncode == 0 and '"skipped":8' in out, err
