"""Determinism across processes: the same configuration in two fresh interpreters gives bit-identical
numbers (a value function; a closed-loop episode record, wall-clock timing fields aside)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

REACH_CODE = """
import hashlib, sys
sys.path.insert(0, {root!r})
import reach
from tests.helpers.systems import point_goal_system, point_grid
system, grid = point_goal_system(), point_grid()
q = reach.Query(reach.BeliefTarget(0, 0.9), reach.LikelyControls(0, 0.3), "max", on_empty="most-likely")
sol = reach.solve(system, grid, q, 5, mode="linear")
print(hashlib.sha256(sol.values.tobytes()).hexdigest())
"""

EPISODE_CODE = """
import json, sys
sys.path.insert(0, {root!r})
from contingency.episode.record import TIMING_FIELDS
from contingency.episode.config import EpisodeConfig
from contingency.episode.run import run_episode
from tests.helpers.standins import StandInModel
rec = run_episode(EpisodeConfig(planner="heuristic", goal="left", prior=0.3, seed=11, duration_s=2.0),
                  model=StandInModel()).to_dict()
for f in TIMING_FIELDS:
    rec.pop(f, None)
print(json.dumps(rec, sort_keys=True))
"""


def _run(code: str) -> str:
    env = {**os.environ, "PYTHONHASHSEED": "random"}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    return res.stdout.strip().splitlines()[-1]


def test_value_function_is_identical_in_two_processes():
    code = REACH_CODE.format(root=str(HERE.parent))
    a, b = _run(code), _run(code)
    assert len(a) == 64 and a == b


def test_episode_record_is_identical_in_two_processes():
    code = EPISODE_CODE.format(root=str(HERE.parent))
    a, b = _run(code), _run(code)
    rec = json.loads(a)
    assert rec["steps"] > 0 and rec["human_actions"]
    assert a == b
