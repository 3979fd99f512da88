"""Plug-ins on a real dask cluster: a `dask scheduler` and a `dask worker` started in other folders (the
worker's has no plug-in), the sweep ships the plug-in module to the worker; a scheduler with no worker is
refused in one line after the documented wait."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from contingency import cli
from contingency.sweep import executors

ROOT = Path(__file__).resolve().parents[2]
DASK = str(Path(sys.executable).with_name("dask"))


def _start(args, cwd, env):
    return subprocess.Popen([DASK, *args], cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)


def _scheduler(tmp_path, env):
    (tmp_path / "sched").mkdir()
    sfile = tmp_path / "sched" / "scheduler.json"
    proc = _start(["scheduler", "--scheduler-file", str(sfile), "--port", "0", "--host", "127.0.0.1", "--no-dashboard"], tmp_path / "sched", env)
    deadline = time.time() + 60
    while time.time() < deadline and not sfile.exists():
        time.sleep(0.2)
    assert sfile.exists(), "the dask scheduler did not start"
    time.sleep(0.5)
    return proc, json.loads(sfile.read_text())["address"], sfile


def _stop(*procs):
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, 15)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, 9)


@pytest.mark.slow
def test_a_plugin_planner_runs_on_a_worker_started_in_another_folder(tmp_path, monkeypatch, capsys):
    env = {**os.environ, "MPLBACKEND": "Agg"}
    sched, address, sfile = _scheduler(tmp_path, env)
    (tmp_path / "worker").mkdir()
    worker = _start(["worker", "--scheduler-file", str(sfile), "--nworkers", "1", "--nthreads", "1", "--host", "127.0.0.1",
                     "--no-dashboard"], tmp_path / "worker", env)
    try:
        user = tmp_path / "user"
        user.mkdir()
        shutil.copy(ROOT / "examples" / "my_planner.py", user / "my_planner.py")
        (user / "t.toml").write_text('name = "dask-plugin"\nplanners = ["crawl"]\nprior_independent = ["crawl"]\n'
                                     'drivers = ["rational"]\ngoals = ["left"]\nseeds = 1\n'
                                     '[episode]\nduration_s = 1.0\nexecution = "commit"\n')
        monkeypatch.chdir(user)
        rc = cli.main(["table", "--config", "t.toml", "--scheduler", address, "--import", "my_planner",
                       "--no-progress", "--out", str(user / "out"), "--json"])
        out = capsys.readouterr()
        assert rc == 0, out.err
        table = json.loads(out.out)
        assert table["failures"] == 0 and table["episodes_total"] == 1
        assert table["rows"][0]["planner"] == "crawl"
        assert not (tmp_path / "worker" / "my_planner.py").exists()  # shipped by dask, not copied by the test
    finally:
        _stop(worker, sched)


@pytest.mark.slow
def test_a_scheduler_without_workers_is_refused_after_the_wait(tmp_path, monkeypatch, capsys):
    env = {**os.environ}
    sched, address, _ = _scheduler(tmp_path, env)
    try:
        monkeypatch.setattr(executors, "WORKER_WAIT_S", 2.0)
        cfg = tmp_path / "t.toml"
        cfg.write_text('planners = ["safeguard-all"]\ndrivers = ["rational"]\ngoals = ["left"]\nseeds = 1\n')
        rc = cli.main(["table", "--config", str(cfg), "--scheduler", address, "--no-progress",
                       "--out", str(tmp_path / "out")])
        err = capsys.readouterr().err
        assert rc == 2, err
        assert "waiting up to 2 s for a dask worker" in err and "no dask worker joined within 2 s" in err
    finally:
        _stop(sched)


def _silent_server():
    """A TCP server on 127.0.0.1 that accepts connections and never says anything (closed by the caller)."""
    import socket
    import threading

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    held = []

    def accept():
        while True:
            try:
                held.append(srv.accept()[0])
            except OSError:
                return
    threading.Thread(target=accept, daemon=True).start()
    return srv, held


def test_an_address_that_never_speaks_or_is_malformed_is_one_line(tmp_path, monkeypatch, capsys):
    from tests.helpers.bad_input import FAKE_FN, one_line

    monkeypatch.setattr(executors, "SCHEDULER_CONNECT_TIMEOUT_S", 1.0)
    srv, held = _silent_server()
    try:
        address = f"tcp://127.0.0.1:{srv.getsockname()[1]}"
        for addr, needle in ((address, "no dask scheduler answered within 2 s"),
                             ("inproc://nothing", "cannot connect to a dask scheduler there")):
            t0 = time.monotonic()
            rc = cli.main(["table", "--quick", "--scheduler", addr, "--episode-fn", FAKE_FN, "--no-progress",
                           "--out", str(tmp_path / "out")])
            line = one_line(capsys.readouterr().err)
            assert rc == 2 and line.startswith(f"error: --scheduler {addr!r}") and needle in line, line
            assert time.monotonic() - t0 < 30
    finally:
        srv.close()
        for c in held:
            c.close()


@pytest.mark.slow
def test_a_scheduler_killed_mid_sweep_is_one_line_and_a_rerun_runs_the_rest(tmp_path):
    """The scheduler dies after some episodes: exit 2 with one line, the finished episodes stored, none of the
    pending ones stored as failed (an infrastructure failure is no episode result), a rerun resumes."""
    import sqlite3

    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": str(ROOT)}
    sched, address, sfile = _scheduler(tmp_path, env)
    (tmp_path / "worker").mkdir()
    worker = _start(["worker", "--scheduler-file", str(sfile), "--nworkers", "1", "--nthreads", "1", "--host",
                     "127.0.0.1", "--no-dashboard"], tmp_path / "worker", env)
    store = tmp_path / "s.sqlite"
    args = [sys.executable, "-m", "contingency.cli", "table", "--quick", "--episode-fn",
            "tests.helpers.bad_input:fake_episode", "--set", "episode.delay_s=0.3", "--no-progress",
            "--store", str(store), "--out", str(tmp_path / "out")]
    run = subprocess.Popen([*args, "--scheduler", address], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        done = 0
        while time.time() < deadline and done < 3:
            time.sleep(0.3)
            if store.exists():
                try:
                    with sqlite3.connect(f"file:{store}?mode=ro", uri=True) as con:
                        done = con.execute("SELECT COUNT(*) FROM episodes").fetchone()[0]
                except sqlite3.Error:
                    pass
        assert done >= 3, "the sweep did not start on the cluster"
        os.killpg(sched.pid, 9)
        _out, err = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
        _stop(worker, sched)
    lines = [ln for ln in err.strip().splitlines() if ln.strip() and "distributed" not in ln]
    assert run.returncode == 2, err
    assert "Traceback" not in err and lines[-1].startswith(f"error: --scheduler {address}: the dask scheduler went away"), err
    with sqlite3.connect(store) as con:
        stored = dict(con.execute("SELECT status, COUNT(*) FROM episodes GROUP BY status").fetchall())
    assert stored.get("failed", 0) == 0 and 3 <= stored["ok"] < 160, stored
    rerun = subprocess.run([*args, "--workers", "0"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{160 - stored['ok']} run, {stored['ok']} already stored, 0 failed" in rerun.stderr
