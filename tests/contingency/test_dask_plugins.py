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
