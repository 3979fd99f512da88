"""Helpers of the bad-input corpus: the rules each case asserts, a fake episode function, processes."""
from __future__ import annotations

import hashlib
import json
import os
import random
import subprocess
import sys
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # on a subprocess's path, tests.helpers imports
FAKE_FN = "tests.helpers.bad_input:fake_episode"


def fake_episode(params: dict) -> dict:
    """A deterministic stand-in episode (no simulator): a pure function of the parameters; ``delay_s``
    sleeps first, planner ``nan`` returns a NaN, planner ``exit`` calls ``sys.exit(3)``."""
    if params.get("marker_dir"):  # tell the test that this episode has started (and in which process)
        (Path(params["marker_dir"]) / f"started-{os.getpid()}-{params['planner']}-{params['seed']}").touch()
    time.sleep(float(params.get("delay_s", 0.0)))
    if params["planner"] == "exit":
        sys.exit(3)
    rng = random.Random(json.dumps(params, sort_keys=True))
    rec = {"collision": rng.random() < 0.25, "min_distance_m": rng.gauss(0.8, 0.6),
           "goal_distance_m": rng.uniform(0.0, 8.0), "confidence_reached_s": rng.uniform(0.2, 2.0),
           "branch_time_s": rng.uniform(0.0, 1.5), "fallbacks": rng.randrange(3), "time_to_goal_s": None}
    if params["planner"] == "nan":
        rec["min_distance_m"] = float("nan")
    return rec


def one_line(err: str) -> str:
    """The single non-empty line of ``err`` (AssertionError if there are more or a traceback)."""
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err, err
    return lines[0]


def assert_error(err: str, *needles: str) -> None:
    """The rule of every bad input: one line, ``error: ...``, naming each of ``needles``."""
    line = one_line(err)
    assert line.startswith("error: "), err
    for n in needles:
        assert n in line, (n, err)


def listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in Path(folder).rglob("*"))


def digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# ----------------------------------------------------------------------------------------- processes
def sweep_proc(tmp_path: Path, store: Path, delay: float) -> subprocess.Popen:
    """``python -m contingency.sweep`` of 8 fake episodes of ``delay`` s each on 2 workers, own session;
    each episode touches ``tmp_path/started-<pid>-...`` when it starts (see :func:`wait_started`)."""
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
        marker_dir = "{tmp_path}"
    """))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *sys.path])}
    cmd = [sys.executable, "-m", "contingency.sweep", "--config", str(cfg), "--episode-fn", FAKE_FN,
           "--no-progress", "--store", str(store), "--workers", "2"]
    return subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def children(pid: int) -> list[int]:
    """Child process ids of ``pid`` (field 4 of /proc/<child>/stat is the parent's id)."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(") ", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_text(errors="replace")
    except OSError:
        return ""


def alive(pid: int) -> bool:
    """``pid`` exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ")[-1].split()[0] != "Z"
    except OSError:
        return False


def wait_started(proc: subprocess.Popen, folder: Path, n: int, timeout_s: float = 60.0) -> list[int]:
    """Wait until ``n`` episodes have started (marker files in ``folder``); their worker process ids."""
    deadline = time.time() + timeout_s
    while time.time() < deadline and proc.poll() is None:
        pids = sorted({int(p.name.split("-")[1]) for p in Path(folder).glob("started-*")})
        if len(pids) >= n:
            return pids
        time.sleep(0.02)
    raise AssertionError(f"{n} episodes did not start within {timeout_s} s (exit status {proc.poll()})")


# ------------------------------------------------------------------------------------------ in process
def run_main(main, argv, capsys) -> tuple[int, str, str]:
    """Call a CLI ``main(argv)`` in this process: (exit status, stdout, stderr); argparse's SystemExit
    counts as a return."""
    try:
        rc = main(list(argv))
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else 1
    out, err = capsys.readouterr()
    return rc, out, err


def assert_refused(rc: int, err: str, *needles: str, usage: bool = False, prefix: str = "error: ") -> None:
    """Exit status 2, no traceback; our errors are one line starting ``prefix``; argparse errors
    (``usage=True``) end in one ``...: error: ...`` line after the usage. Each needle is in that line."""
    assert rc == 2, (rc, err)
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert lines, "no message"
    if usage:
        assert lines[0].startswith("usage:") and ": error: " in lines[-1], err
    else:
        assert len(lines) == 1 and lines[0].startswith(prefix), err
    for n in needles:
        assert n in lines[-1], (n, err)
